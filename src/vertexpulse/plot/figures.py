"""Pictures of a run: the tissue coloured by a cell quantity, the targets' response, a movie.

Every ``plot_*`` function draws on ``ax`` (a new figure with one axes when ``ax`` is None, made
with matplotlib's object API: no pyplot state, nothing shown) and returns the artist it made; the
figure is ``artist.axes.figure``. Only :func:`save_run_figure` and :func:`save_animation` write
files, atomically: a temporary file in the destination folder, moved onto the destination with
:func:`os.replace` only once it is complete, so a failed write leaves nothing behind.

Cells are drawn from their corners ``position[vertex] + shift * box_size`` (run datasets keep
positions unwrapped), so a cell is one contiguous polygon even across the periodic boundary; in a
periodic box each whole cell is then moved by a box vector that brings its vertex centroid into
``[0, L)``, so the picture fills the box.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import numpy as np

from vertexpulse.analysis import TIME_TOL, response
from vertexpulse.io.formats import atomic_path

__all__ = ["cell_polygons", "cell_color_values", "plot_tissue", "plot_response", "plot_pj_map",
           "save_run_figure", "save_animation", "plot_tracked_cell", "plot_sphere_tissue",
           "save_replay_figure", "COLOR_QUANTITIES", "CLIP_PERCENTILE", "color_label",
           "color_half_range", "run_title", "run_identity", "response_caption"]

#: Cell quantities that :func:`plot_tissue` can colour by, with their colour-bar labels.
COLOR_QUANTITIES = {
    "area_change": "relative area change A(t) / A(t$_0$) − 1",
    "area_strain": "area strain A / A$_0$ − 1 (reference area)",
    "R": "net contraction R = (A$_{relax}$ − A) / A$_{relax}$",
    "Q": "change of anisotropy Q = (b/a)$_{relax}$ − b/a",
}
_RESPONSE_LABELS = {"R": "net contraction R = (A$_{relax}$ − A) / A$_{relax}$",
                    "Q": "change of anisotropy Q = (b/a)$_{relax}$ − b/a"}
_DEFAULT_CMAP = "RdBu_r"

#: A response (R or Q) whose size stays below this at every output is drawn as zero to
#: round-off (on a fixed axis of +-1e-9), not autoscaled.
ROUND_OFF = 1e-12
#: Percentile of the non-target cells' largest ``|value|`` over the run that sets the half-range
#: of the colour scale (:func:`color_half_range`).
CLIP_PERCENTILE = 98.0


# ================================================================================================
# geometry of the picture
# ================================================================================================
def _topology_index(ds, k: int | None) -> int | None:
    """Index into the ``topology`` dimension of the topology in force at output ``k`` (None:
    the dataset has one topology, the UGRID mesh's, or no ``k`` was given)."""
    if k is None or "topology_cell_vertices" not in ds or "time_topology" not in ds:
        return None
    return int(np.asarray(ds["time_topology"].values)[k])


def _mesh(ds, k: int | None = None):
    """Cell corner vertex ids (C, kmax), valid mask, shifts (C, kmax, 2) and box (or None), of
    the topology in force at output ``k`` (``topology_cell_vertices`` through
    ``time_topology`` when the run had T1 transitions; else the UGRID mesh, the t = 0 one)."""
    i = _topology_index(ds, k)
    var = ds["cell_vertices"] if i is None else ds["topology_cell_vertices"][i]
    raw = np.asarray(var.values)
    fill = var.attrs.get("_FillValue", var.attrs.get("padding_value",
                                                     var.encoding.get("_FillValue")))
    fill = -1 if fill is None else fill
    if np.issubdtype(raw.dtype, np.floating):
        valid = np.isfinite(raw)
        raw = np.where(valid, raw, fill)
    vid = raw.astype(np.int64)
    valid = (vid != int(fill)) & (vid >= 0)
    vid = np.where(valid, vid, 0)
    box = np.asarray(ds["box_size"].values, dtype=float) if "box_size" in ds else None
    shift_var = "cell_shifts" if i is None else "topology_cell_shifts"
    if shift_var in ds and box is not None:
        sh = ds[shift_var] if i is None else ds[shift_var][i]
        shifts = np.asarray(sh.values, dtype=float) * box
    else:
        shifts = np.zeros(vid.shape + (2,))
    return vid, valid, shifts, box


def _t1_edges_at(ds, k: int) -> list[tuple[int, int, int, int]]:
    """The edges made by T1 transitions up to output ``k`` that exist at ``k``.

    Parameters
    ----------
    ds : xarray.Dataset
        With ``t1_time``, ``t1_vertices``, ``t1_cells`` (a run or a replay with T1s); without
        them the list is empty.
    k : int
        Output time index.

    Returns
    -------
    list of (t1, cell, i, j)
        The T1's index, the first gaining cell (``t1_cells[t1, 2]``) and the corner columns
        ``i``, ``j`` of the new edge's two vertices in that cell's row of the topology in force
        at ``k`` (:func:`cell_polygons` draws that row). A T1 whose edge was swapped again
        (reversed) by ``k`` is left out.
    """
    if "t1_time" not in ds or ds.sizes.get("t1", 0) == 0:
        return []
    t = float(ds["time"].values[k])
    vid, valid, _, _ = _mesh(ds, k)
    out = []
    t1_t = np.asarray(ds["t1_time"].values, dtype=float)
    for n in np.flatnonzero(t1_t <= t + 1e-12 * max(1.0, abs(t))):
        a, b = (int(v) for v in ds["t1_vertices"].values[n])
        c = int(ds["t1_cells"].values[n][2])
        row = vid[c][valid[c]]
        ia, ib = np.flatnonzero(row == a), np.flatnonzero(row == b)
        if ia.size and ib.size and (ib[0] - ia[0]) % len(row) in (1, len(row) - 1):
            out.append((int(n), c, int(ia[0]), int(ib[0])))
    return out


def _t1_segments(ds, k: int, polys) -> np.ndarray:
    """The T1 edges existing at output ``k`` as segments (n, 2, dim) of the cell corners
    ``polys`` (the cells drawn at ``k``)."""
    segs = [(polys[c][i], polys[c][j]) for _, c, i, j in _t1_edges_at(ds, k)]
    dim = polys[0].shape[1] if polys else 2
    return np.asarray(segs, dtype=float).reshape(len(segs), 2, dim)


#: Style of the new edges of T1 transitions (:func:`plot_tissue`, :func:`plot_sphere_tissue`).
_T1_STYLE = dict(colors="#ffbf00", linewidths=3.0, zorder=5, label="T1: new edge")


def _time_index(ds, time) -> int:
    times = np.asarray(ds["time"].values, dtype=float)
    if times.size == 0:
        raise ValueError("the dataset has no output times")
    return int(np.argmin(np.abs(times - float(time))))


def cell_polygons(ds, k: int, wrap: bool = True) -> list[np.ndarray]:
    """Corner positions of every cell at output index ``k``.

    Parameters
    ----------
    ds : xarray.Dataset
        Run dataset (``position``, ``cell_vertices``, ``cell_shifts``, optional ``box_size``).
    k : int
        Output time index.
    wrap : bool
        For periodic tissues, move each whole cell by the box vector that brings its vertex
        centroid into ``[0, L)``.

    Returns
    -------
    list of ndarray of shape (k_c, 2)
        Counter-clockwise corners, one array per cell, on the topology in force at ``k``
        (``time_topology``; the UGRID mesh when the run had no T1 transitions).
    """
    vid, valid, shifts, box = _mesh(ds, k)
    pos = np.asarray(ds["position"].isel(time=k).transpose("vertex", "spatial").values,
                     dtype=float)
    corners = pos[vid] + shifts                                   # (C, kmax, 2)
    if wrap and box is not None:
        n = valid.sum(axis=1)
        centroid = np.where(valid[:, :, None], corners, 0.0).sum(axis=1) / n[:, None]
        corners = corners - np.floor(centroid / box)[:, None, :] * box
    return [c[m] for c, m in zip(corners, valid)]


def cell_color_values(ds, quantity: str = "area_change") -> np.ndarray:
    """The per-cell colour quantity at every output time, shape (T, C).

    Parameters
    ----------
    ds : xarray.Dataset
    quantity : {"area_change", "area_strain", "R", "Q"}
        ``area_change``: ``A(t) / A(t_0) - 1`` with ``t_0`` the first output time;
        ``area_strain``: ``A / A0 - 1`` with the reference area ``A0``; ``R`` and ``Q``: the
        response of :func:`vertexpulse.analysis.response` (needs ``t_relax``).
    """
    area = ds["cell_area"].transpose("time", "cell").values
    if quantity == "area_change":
        return area / area[0] - 1.0
    if quantity == "area_strain":
        return area / ds["A0"].transpose("time", "cell").values - 1.0
    if quantity in ("R", "Q"):
        return response(ds)[quantity].transpose("time", "cell").values
    raise ValueError(f"unknown colour quantity {quantity!r}; choose one of "
                     f"{', '.join(COLOR_QUANTITIES)} or pass an array of shape (n_cells,)")


def _new_axes():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(layout="constrained")
    FigureCanvasAgg(fig)
    return fig.add_subplot()


def color_half_range(values, targets=(), percentile: float = CLIP_PERCENTILE) -> float:
    """Half-range ``h`` of the diverging colour scale ``[-h, h]`` of the tissue pictures.

    Parameters
    ----------
    values : array_like of shape (T, C) or (C,)
        The colour quantity of every cell (at every output time).
    targets : sequence of int
        The target cells, left out of the scale.
    percentile : float
        ``h`` is this percentile, over the non-target cells, of each cell's largest ``|value|``.

    Returns
    -------
    float
        ``h > 0``: the largest ``|value|`` of all cells when the percentile is 0 or there are no
        non-target cells; ``1e-3`` when every value is 0 or NaN.

    Notes
    -----
    Why clipped and linear: the targets change most (a contracting target loses 40 % or more of
    its area while its neighbours change by a few per cent), so a scale set by the largest
    change paints every other cell white. A linear scale clipped at a high percentile of the
    other cells keeps colour proportional to value where a reader compares cells (the
    neighbours), and the colour bar's triangles (``extend``) say that some cells, the targets,
    lie beyond it; their own change is read from the ``R(t)`` panel. A symmetric-log scale was
    not chosen: its linear threshold is a free choice and its colour bar is harder to read
    quantitatively. One number per cell (its largest ``|value|`` over the run), so the many
    outputs where nothing has happened yet do not lower the scale.
    """
    v = np.abs(np.asarray(values, dtype=float))
    v = v.reshape(-1, v.shape[-1]) if v.ndim else v.reshape(1, 1)
    finite = np.isfinite(v)
    per_cell = np.max(np.where(finite, v, -np.inf), axis=0) if v.size else np.zeros(0)
    ok = np.isfinite(per_cell)
    others = np.ones(per_cell.shape, dtype=bool)
    targets = np.asarray(targets, dtype=np.int64).reshape(-1)
    others[targets[(targets >= 0) & (targets < per_cell.size)]] = False
    pool = per_cell[ok & others]
    h = float(np.percentile(pool, percentile)) if pool.size else 0.0
    if not h > 0:
        h = float(per_cell[ok].max()) if ok.any() else 0.0
    return h if h > 0 else 1e-3


def _extend(values, half: float) -> str:
    """The colour bar's ``extend``: which ends of ``[-half, half]`` some values lie beyond."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    below = bool(v.size) and float(v.min()) < -half * (1 + 1e-12)
    above = bool(v.size) and float(v.max()) > half * (1 + 1e-12)
    return {(True, True): "both", (True, False): "min", (False, True): "max"}.get(
        (below, above), "neither")


def _scale_note(values, half: float, targets, clipped: bool) -> str:
    """Second line of the colour-bar label: how the scale was set and what lies beyond it."""
    if not clipped:
        return f"scale ±{half:.3g}"
    v = np.asarray(values, dtype=float)
    t = np.asarray(targets, dtype=np.int64)
    n_cells = v.shape[-1] if v.ndim else 1
    if np.unique(t[(t >= 0) & (t < n_cells)]).size >= n_cells:
        return f"scale ±{half:.3g}: the cells' largest |value| (every cell is a target)"
    note = (f"scale ±{half:.3g}: {CLIP_PERCENTILE:g}th percentile of the non-target cells' "
            f"largest |value|")
    if t.size and v.ndim and v.shape[-1] > int(t.max()):
        tv = v[..., t]
        tv = tv[np.isfinite(tv)]
        if tv.size and np.max(np.abs(tv)) > half:
            lo, hi = float(tv.min()), float(tv.max())
            reach = f"{lo:.2g}" if abs(lo) >= abs(hi) else f"{hi:.2g}"
            note += f";\ntriangles: values beyond the scale (the targets reach {reach})"
    elif _extend(v, half) != "neither":
        note += ";\ntriangles: values beyond the scale"
    return note


def _bounds(polys, box, margin: float = 0.02):
    pts = np.concatenate(polys) if polys else np.zeros((1, 2))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if box is not None:
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, box)
    pad = margin * float(np.max(hi - lo)) if np.max(hi - lo) > 0 else 1.0
    return lo - pad, hi + pad


def _time_unit(ds) -> str:
    """The unit of the dataset's time, as printed: ``τ`` for runs (model units, ``tau``),
    ``h`` for replays; empty when the dataset does not say."""
    unit = str(ds["time"].attrs.get("units", ds.attrs.get("time_units", ""))) \
        if "time" in ds else ""
    return {"tau": "τ", "1": ""}.get(unit, unit)


def _time_label(t: float, unit: str = "") -> str:
    return f"t = {t:.6g}" + (f" {unit}" if unit else "")


def _time_axis(ds) -> str:
    """Label of a time axis with the dataset's unit (``τ = 1/(μ k a²)`` for model units)."""
    unit = _time_unit(ds)
    if unit == "τ":
        return "time t [τ = 1/(μ k a²)]"
    return f"time t [{unit}]" if unit else "time t"


#: Axis labels with the dataset's units (the run dataset's ``length_unit``/``time_unit``).
_X_LABEL, _Y_LABEL = "x [a]", "y [a]"
#: Colours of the T1 marks (the new edge, the ring at its midpoint).
_T1_EDGE, _T1_RING = "#ffbf00", "#ff7f00"


def _activity_text(ds) -> str:
    """``"alpha_P = 0.5"`` from the resolved scene (empty without one or without activity)."""
    try:
        act = tomllib.loads(str(ds.attrs.get("scene", ""))).get("activity", {})
    except tomllib.TOMLDecodeError:
        return ""
    return ", ".join(f"{k} = {act[k]:g}" for k in ("alpha_A", "alpha_P") if act.get(k))


def _tissue_legend_handles(ds, *, targets: bool = True, box: bool = True, t1: bool = True):
    """Legend entries of the marks :func:`plot_tissue` draws for ``ds``: the target outline,
    the periodic box, the T1 edges (each only where the dataset has them; the same list at
    every time, so a movie's legend does not change)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = []
    if targets and _target_cells(ds).size:
        act = _activity_text(ds)
        n = _target_cells(ds).size
        t_relax = ds.attrs.get("t_relax")
        when = f" from t = {float(t_relax):.3g} {_time_unit(ds)}".rstrip() \
            if t_relax is not None and act else ""
        handles.append(Patch(facecolor="none", edgecolor="k", linewidth=2.2,
                             label=f"target cell{'s' if n > 1 else ''}"
                             + (f" ({act}{when})" if act else "")))
    size = _mesh(ds)[3]
    if box and size is not None:
        handles.append(Line2D([], [], color="k", linestyle="--", linewidth=1.0,
                              label=f"periodic box {size[0]:.3g} a × {size[1]:.3g} a"))
    if t1 and ds.sizes.get("t1", 0):
        handles.append(Line2D([], [], color=_T1_EDGE, linewidth=3.0, marker="o",
                              markersize=9, markerfacecolor="none", markeredgecolor=_T1_RING,
                              markeredgewidth=1.8, label="T1: new edge (ringed)"))
    return handles


def color_label(ds, quantity: str) -> str:
    """The colour-bar label of ``quantity`` for the run ``ds``, with its baseline stated:
    ``A(t_0)`` is the area at the first output ``t_0``; ``R`` and ``Q`` are measured from
    ``t_relax`` (the dataset's attribute)."""
    base = COLOR_QUANTITIES[quantity]
    if quantity == "area_change":
        return f"{base}, t$_0$ = {float(ds['time'].values[0]):.6g} (first output)"
    if quantity in ("R", "Q"):
        t_relax = ds.attrs.get("t_relax")
        when = f"{float(t_relax):.6g}" if t_relax is not None else "undefined"
        return f"{base}, relax: t = t$_{{relax}}$ = {when}"
    return base


def run_title(ds) -> str:
    """A one-line title of a run dataset naming its scene (tissue), activity and status, from
    the resolved scene stored in the ``scene`` attribute."""
    title = ds.attrs.get("title", "vertexpulse run")
    try:
        scene = tomllib.loads(str(ds.attrs.get("scene", "")))
    except tomllib.TOMLDecodeError:
        scene = {}
    parts = []
    tissue = scene.get("tissue", {})
    if tissue:
        kind = tissue.get("kind", "?")
        what = f"{tissue.get('file', '')}" if kind == "file" else \
            f"{kind} tissue of {ds.sizes.get('cell', '?')} " \
            f"cell{'' if ds.sizes.get('cell') == 1 else 's'} (seed {tissue.get('seed', '?')})"
        parts.append(what)
    act = scene.get("activity", {})
    named = [f"{k} = {act[k]:g}" for k in ("alpha_A", "alpha_P") if act.get(k)]
    targets = [int(c) for c in _target_cells(ds)]
    if named:
        on = ", ".join(map(str, targets[:5])) + (" ..." if len(targets) > 5 else "")
        t_relax = ds.attrs.get("t_relax")
        parts.append(f"{', '.join(named)} on cell{'s' if len(targets) > 1 else ''} {on}"
                     + (f" from t = {float(t_relax):.6g}" if t_relax is not None else ""))
    n_pulses = len(scene.get("pulses", []))
    if n_pulses:
        parts.append(f"{n_pulses} pulse{'s' if n_pulses > 1 else ''}")
    if scene and not named and not n_pulses:
        parts.append("no activity")
    status = ds.attrs.get("status")
    return f"{title}: " * bool(parts) + ("; ".join(parts) if parts else title) + \
        (f" ({status})" if status else "")


def run_identity(ds, name: str | None = None) -> str:
    """Which run this is, for a movie's frames: ``name`` (default the dataset's ``scene_file``
    attribute, else the name of the file it was read from), :func:`run_title` and the
    mechanics of the resolved scene (``K_A``, ``K_P``, ``J``)."""
    if name is None:
        name = ds.attrs.get("scene_file")
    if name is None and ds.encoding.get("source"):
        name = Path(str(ds.encoding["source"])).name
    try:
        mech = tomllib.loads(str(ds.attrs.get("scene", ""))).get("mechanics", {})
    except tomllib.TOMLDecodeError:
        mech = {}
    params = ", ".join(f"{k} = {mech[k]:g}" for k in ("K_A", "K_P", "J")
                       if isinstance(mech.get(k), (int, float)))
    return (f"{name}: " if name else "") + run_title(ds) + (f"; {params}" if params else "")


def response_caption(ds) -> str:
    """What ``R`` and ``Q`` are, in words, for the figure of the run ``ds`` (the definitions of
    :func:`vertexpulse.analysis.response`; the ellipse fit named by ``cell_anisotropy``)."""
    t_relax = ds.attrs.get("t_relax")
    unit = _time_unit(ds)
    when = f" at t$_{{relax}}$ = {float(t_relax):.3g} {unit}".rstrip() if t_relax is not None \
        else " at t$_{relax}$"
    fit = ""
    if "cell_anisotropy" in ds:
        long_name = str(ds["cell_anisotropy"].attrs.get("long_name", ""))
        if "ellipse fit:" in long_name:
            fit = " (" + long_name.split("ellipse fit:")[1].strip(" )") + " method)"
    return (f"R = (A$_{{relax}}$ − A) / A$_{{relax}}$: net contraction of the cell's area A from "
            f"the relaxed state{when} (R > 0: the cell shrank).   "
            f"Q = (b/a)$_{{relax}}$ − b/a: change of anisotropy, a ≥ b the semi-axes of the "
            f"ellipse fitted to the cell{fit}, b/a = 1 for an isotropic cell "
            f"(Q > 0: the cell elongated).")


# ================================================================================================
# plots
# ================================================================================================
def plot_tissue(ds, time, ax=None, color="area_change", cmap=_DEFAULT_CMAP,
                show_targets: bool = True, *, vlim: float | None = None, colorbar: bool = True,
                show_box: bool = True, show_t1: bool = True, legend: bool = True):
    """Draw every cell at the output time nearest to ``time``, coloured by a cell quantity.

    Parameters
    ----------
    ds : xarray.Dataset
        Run dataset (:meth:`~vertexpulse.solve.result.Trajectory.to_xarray`).
    time : float
        Time to draw; the nearest output time is used (shown in the title).
    ax : matplotlib.axes.Axes, optional
    color : str or array_like of shape (C,)
        A name from :data:`COLOR_QUANTITIES` (default ``"area_change"``, the relative area
        change ``A(t) / A(t_0) - 1`` against the first output) or the values themselves.
    cmap : str or Colormap
        Diverging colormap; the colour scale is centred at 0.
    show_targets : bool
        Outline the target cells (``target == 1``) with thick black lines.
    vlim : float, optional
        Half-range of the colour scale, ``[-vlim, vlim]``; default :func:`color_half_range`:
        the :data:`CLIP_PERCENTILE` th percentile, over the non-target cells, of each cell's
        largest ``|value|`` over the whole run (the same scale at every time; for given values,
        over those), so that the neighbours of a strongly contracting target are not all
        white. Cells beyond the scale get its end colours.
    colorbar : bool
        Add a colour bar next to ``ax``, labelled with the quantity, its baseline and how the
        scale was set; triangles at its ends (``extend``) when some values lie beyond it.
    legend : bool
        A legend below the axes naming the marks drawn: the target cells' outline, the periodic
        box, the T1 edges (each where the dataset has them).
    show_box : bool
        Draw the periodic box outline (periodic tissues only).
    show_t1 : bool
        Mark the T1 transitions up to ``time`` (runs with ``t1_*`` variables): each new edge
        that still exists is drawn thick in amber (gid ``vertexpulse-t1``) with a ring at its
        midpoint (gid ``vertexpulse-t1-marks``), on the cells of the topology in force then.

    Returns
    -------
    matplotlib.collections.PolyCollection
        One polygon per cell, in cell order; ``get_array()`` holds the colour values.
    """
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import CenteredNorm
    from matplotlib.patches import Rectangle

    if ax is None:
        ax = _new_axes()
    k = _time_index(ds, time)
    t = float(ds["time"].values[k])
    n_cells = ds.sizes["cell"]
    if isinstance(color, str):
        all_values = cell_color_values(ds, color)
        values = all_values[k]
        label = color_label(ds, color)
    else:
        values = np.asarray(color, dtype=float).reshape(-1)
        if values.shape != (n_cells,):
            raise ValueError(f"color values must have shape ({n_cells},), got {values.shape}")
        all_values, label = values, None
    targets = _target_cells(ds)
    half = float(vlim) if vlim is not None else color_half_range(all_values, targets)
    polys = cell_polygons(ds, k)
    pc = PolyCollection(polys, closed=True, cmap=cmap, norm=CenteredNorm(0.0, half),
                        edgecolors="0.25", linewidths=0.5, zorder=1)
    pc.set_array(values)
    ax.add_collection(pc, autolim=False)
    box = _mesh(ds)[3]
    if show_targets and "target" in ds:
        idx = np.flatnonzero(np.asarray(ds["target"].values) != 0)
        if idx.size:
            outline = PolyCollection([polys[i] for i in idx], closed=True, facecolors="none",
                                     edgecolors="k", linewidths=2.2, zorder=3,
                                     label="target cells")
            outline.set_gid("vertexpulse-targets")
            ax.add_collection(outline, autolim=False)
    if show_t1 and ds.sizes.get("t1", 0):
        _draw_t1(ax, _t1_segments(ds, k, polys))
    if show_box and box is not None:
        ax.add_patch(Rectangle((0.0, 0.0), box[0], box[1], fill=False, edgecolor="k",
                               linestyle="--", linewidth=1.0, zorder=4,
                               gid="vertexpulse-box"))
    lo, hi = _bounds(polys, box)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel(_X_LABEL)
    ax.set_ylabel(_Y_LABEL)
    ax.set_title(_time_label(t, _time_unit(ds)))
    if legend:
        _legend_below(ax, _tissue_legend_handles(ds, targets=show_targets, box=show_box,
                                                 t1=show_t1))
    if colorbar:
        note = _scale_note(all_values, half, targets, clipped=vlim is None)
        ax.figure.colorbar(pc, ax=ax, extend=_extend(all_values, half),
                           label=f"{label}\n{note}" if label else note)
    return pc


def _legend_below(ax, handles):
    """The legend of ``handles`` under the axes' x label (nothing without handles)."""
    if not handles:
        return None
    leg = ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.11),
                    ncols=min(len(handles), 2), fontsize="small", frameon=False,
                    handlelength=2.5)
    leg.set_gid("vertexpulse-legend")
    return leg


def _draw_t1(ax, segs: np.ndarray):
    """The T1 edges ``segs`` (n, 2, 2) on a 2-D axes: the line collection and the midpoint
    rings (updated by :func:`save_animation` through their gids)."""
    from matplotlib.collections import LineCollection

    lines = LineCollection(list(segs), **_T1_STYLE)
    lines.set_gid("vertexpulse-t1")
    ax.add_collection(lines, autolim=False)
    mid = segs.mean(axis=1) if len(segs) else np.zeros((0, 2))
    rings = ax.scatter(mid[:, 0], mid[:, 1], s=90, facecolors="none", edgecolors=_T1_RING,
                       linewidths=1.8, zorder=6, gid="vertexpulse-t1-marks")
    return lines, rings


def plot_pj_map(da, ax=None, *, cmap="viridis", center=None, marks=None, hatch=None):
    """Draw a map over the p-j plane, p on a log axis (the studies' parameter maps).

    Parameters
    ----------
    da : xarray.DataArray
        With dims ``p`` and ``j`` (at least two values each).
    ax : matplotlib Axes, optional
    cmap : str
    center : float, optional
        Centre a diverging colour scale on this value.
    marks : xarray.DataArray of str, optional
        Text drawn on each point (empty strings draw nothing).
    hatch : xarray.DataArray of bool, optional
        Points hatched (e.g. degenerate parameters).

    Returns
    -------
    matplotlib.collections.QuadMesh
    """
    ax = _new_axes() if ax is None else ax
    p, j = da.p.values, da.j.values
    lp = np.log10(p)
    edges_p = 10 ** np.concatenate([[lp[0] - (lp[1] - lp[0]) / 2], (lp[1:] + lp[:-1]) / 2,
                                    [lp[-1] + (lp[-1] - lp[-2]) / 2]])
    edges_j = np.concatenate([[j[0] - (j[1] - j[0]) / 2], (j[1:] + j[:-1]) / 2,
                              [j[-1] + (j[-1] - j[-2]) / 2]])
    vals = da.transpose("j", "p").values.astype(float)
    kw = {}
    if center is not None:
        lim = np.nanmax(np.abs(vals - center)) if np.isfinite(vals).any() else 1.0
        kw = dict(vmin=center - lim, vmax=center + lim)
    mesh = ax.pcolormesh(edges_p, edges_j, vals, cmap=cmap, shading="flat", **kw)
    ax.set_xscale("log")
    if hatch is not None:
        hj, hp = np.nonzero(hatch.transpose("j", "p").values)
        for a, b in zip(hj, hp):
            ax.fill_between([edges_p[b], edges_p[b + 1]], edges_j[a], edges_j[a + 1],
                            hatch="///", facecolor="none", edgecolor="0.3", lw=0)
    if marks is not None:
        for (a, b), text in np.ndenumerate(marks.transpose("j", "p").values):
            if text:
                ax.text(p[b], j[a], text, ha="center", va="center", fontsize=6, color="w")
    ax.set_xlabel("p")
    ax.set_ylabel("j")
    return mesh


def _target_cells(ds) -> np.ndarray:
    if "target" not in ds:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.asarray(ds["target"].values) != 0)


def plot_response(ds, ax=None, quantity: str = "R", *, cells=None, t_relax: float | None = None):
    """``R(t)`` or ``Q(t)`` of the target cells against time, with ``t_relax`` marked.

    Parameters
    ----------
    ds : xarray.Dataset
        Run dataset.
    ax : matplotlib.axes.Axes, optional
    quantity : {"R", "Q"}
        See :func:`vertexpulse.analysis.response`.
    cells : sequence of int, optional
        Cells to draw; default the targets (``target == 1``).
    t_relax : float, optional
        Default ``ds.attrs["t_relax"]``.

    Returns
    -------
    list of matplotlib.lines.Line2D
        One line per cell (empty when there are no such cells); the ``t_relax`` marker and the
        zero line are not included. The y label is the quantity's definition (``R = (A_relax -
        A) / A_relax``, ``Q = (b/a)_relax - b/a``); :func:`response_caption` says it in words.
    """
    if quantity not in _RESPONSE_LABELS:
        raise ValueError(f"quantity must be 'R' or 'Q', got {quantity!r}")
    if ax is None:
        ax = _new_axes()
    resp = response(ds, t_relax)
    cells = _target_cells(ds) if cells is None else np.asarray(cells, dtype=np.int64)
    times = resp["time"].values
    ax.axhline(0.0, color="0.6", linewidth=0.8, zorder=0)
    ax.axvline(resp.attrs["t_relax"], color="0.3", linestyle=":", linewidth=1.2, zorder=0,
               label="$t_{relax}$")
    lines = []
    for c in cells:
        (line,) = ax.plot(times, resp[quantity].isel(cell=int(c)).values, label=f"cell {c}")
        lines.append(line)
    drawn = np.array([ln.get_ydata() for ln in lines], dtype=float)
    drawn = np.abs(drawn[np.isfinite(drawn)])
    if drawn.size and drawn.max() < ROUND_OFF:
        # (a regular hexagon's Q: round-off, which autoscaling would blow up to a full axis)
        ax.set_ylim(-1e3 * ROUND_OFF, 1e3 * ROUND_OFF)
        ax.text(0.02, 0.04, f"|{quantity}| < {ROUND_OFF:g} at every time: zero to round-off",
                transform=ax.transAxes, fontsize="small", color="0.3")
    ax.set_xlabel(_time_axis(ds))
    ax.set_ylabel(_RESPONSE_LABELS[quantity])
    if len(cells) <= 10:
        targets = set(int(c) for c in _target_cells(ds))
        ax.legend(loc="best", fontsize="small",
                  title="target cells" if targets and set(map(int, cells)) <= targets else None,
                  title_fontsize="small")
    return lines


# ================================================================================================
# files
# ================================================================================================
def _new_figure(**kwargs):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(layout="constrained", **kwargs)
    FigureCanvasAgg(fig)
    return fig


def _default_times(ds) -> list[float]:
    times = np.asarray(ds["time"].values, dtype=float)
    mid = float(ds.attrs.get("t_relax", np.nan))
    if not times[0] <= mid <= times[-1]:       # no t_relax, or a run that stopped before it
        mid = float(times[len(times) // 2])
    return [float(times[0]), mid, float(times[-1])]


def _relax_reached(ds) -> bool:
    if "t_relax" not in ds.attrs:
        return False
    times = np.asarray(ds["time"].values, dtype=float)
    return bool(times.size) and bool(np.min(np.abs(times - float(ds.attrs["t_relax"])))
                                     <= TIME_TOL)


def save_run_figure(ds, path, times=None, *, color: str = "area_change", dpi: int = 150) -> None:
    """Write a figure of a run: the tissue at a few times (each on its own topology, T1s marked:
    :func:`plot_tissue`) and the targets' ``R(t)`` and ``Q(t)``.

    Parameters
    ----------
    ds : xarray.Dataset
        Run dataset, with the ``t_relax`` attribute for the response panels.
    path : str or os.PathLike
        Destination; its suffix (``.png``, ``.pdf``, ``.svg``, ...) chooses the format.
    times : sequence of float, optional
        Times of the tissue panels (nearest output times); default the first output,
        ``t_relax`` and the last output.
    color : str
        Colour quantity of the tissue panels (see :func:`plot_tissue`), one scale for all.
    dpi : int

    Notes
    -----
    The tissue panels share one colour scale (:func:`color_half_range`, clipped at the
    :data:`CLIP_PERCENTILE` th percentile of the non-target cells, triangles on the colour bar
    where values lie beyond it) and one legend (target outline, periodic box, T1 edges); the
    caption under the ``R`` and ``Q`` panels defines them (:func:`response_caption`).

    When no output time matches ``t_relax`` (a run that failed before it, or no ``t_relax``
    attribute), the ``R`` and ``Q`` panels say so instead of drawing lines.

    Raises
    ------
    ValueError
        No suffix or one matplotlib cannot write (nothing is written).
    OSError
        The folder does not exist or is not writable (nothing is left behind).
    """
    path = Path(path)
    fig = _new_figure(figsize=(13.0, 8.5))
    fmt = path.suffix[1:].lower()
    if fmt not in fig.canvas.get_supported_filetypes():
        raise ValueError(f"{os.fspath(path)}: cannot tell a supported figure format from the "
                         f"suffix {path.suffix!r} (supported: "
                         f"{', '.join(sorted(fig.canvas.get_supported_filetypes()))})")
    times = _default_times(ds) if times is None else [float(t) for t in times]
    if not times:
        raise ValueError("times must hold at least one time")
    # one panel per output drawn: a run that stopped at t_relax, or --times 0.5 0.52 on an
    # output every 0.1, would draw the same state twice
    first = {}
    for t in times:
        first.setdefault(_time_index(ds, t), t)
    times = list(first.values())
    top, bottom = fig.subfigures(2, 1, height_ratios=[1.3, 1.0])
    axes = np.atleast_1d(top.subplots(1, len(times)))
    values = cell_color_values(ds, color)
    targets = _target_cells(ds)
    half = color_half_range(values, targets)
    pc = None
    for ax, t in zip(axes, times):
        pc = plot_tissue(ds, t, ax=ax, color=color, vlim=half, colorbar=False, legend=False)
    # one frame for every panel (a shrinking open patch, or a single cell, would otherwise be
    # drawn at a new scale each time and seem not to change)
    lims = np.array([[*ax.get_xlim(), *ax.get_ylim()] for ax in axes])
    for ax in axes:
        ax.set_xlim(lims[:, 0].min(), lims[:, 1].max())
        ax.set_ylim(lims[:, 2].min(), lims[:, 3].max())
    top.colorbar(pc, ax=list(axes), extend=_extend(values, half), shrink=0.85,
                 label=f"{color_label(ds, color)}\n{_scale_note(values, half, targets, True)}")
    handles = _tissue_legend_handles(ds)
    if handles:
        top.legend(handles=handles, loc="outside lower center", ncols=len(handles),
                   fontsize="small", frameon=False).set_gid("vertexpulse-legend")
    ax_r, ax_q = bottom.subplots(1, 2)
    relaxed = _relax_reached(ds)
    for ax, quantity in ((ax_r, "R"), (ax_q, "Q")):
        if relaxed:
            plot_response(ds, ax=ax, quantity=quantity)
        else:                                 # e.g. a failed run that stopped before t_relax
            ax.text(0.5, 0.5, f"no output at t_relax = {ds.attrs.get('t_relax')!r}:\n"
                    f"{_RESPONSE_LABELS[quantity]} is not defined", transform=ax.transAxes,
                    ha="center", va="center")
            ax.set_xlabel(_time_axis(ds))
            ax.set_ylabel(_RESPONSE_LABELS[quantity])
    import textwrap

    bottom.supxlabel("\n".join(textwrap.wrap(response_caption(ds), 170)), fontsize="small")
    fig.suptitle(run_title(ds) + "\nlengths in units of a (hexagon side), time in "
                 "τ = 1/(μ k a²)" if "length_unit" in ds.attrs else run_title(ds))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi)


def save_animation(ds, path, fps: float = 10, max_frames: int = 200, *,
                   color: str = "area_change", dpi: int = 100, name: str | None = None) -> int:
    """Write an animated GIF of the tissue over the run (matplotlib's ``PillowWriter``); each
    frame is drawn on its own topology, with the T1 transitions up to it marked
    (:func:`plot_tissue`), the time with its unit in the axes title, and the run's identity
    (:func:`run_identity`), the legend and the colour bar fixed on every frame.

    Parameters
    ----------
    ds : xarray.Dataset
        Run dataset.
    path : str or os.PathLike
        Destination, with suffix ``.gif``.
    fps : float
        Frames per second.
    max_frames : int
        At most this many frames: the output times, evenly subsampled when there are more.
    color : str
        Colour quantity (see :func:`plot_tissue`), one scale for the whole movie.
    dpi : int
    name : str, optional
        The run's name in the frames' title (default: the dataset's ``scene_file`` attribute,
        else the file it was read from).

    Returns
    -------
    int
        Number of frames written.

    Raises
    ------
    ValueError
        A suffix other than ``.gif``, ``fps <= 0`` or ``max_frames < 1`` (nothing is written).
    OSError
        The folder does not exist or is not writable (nothing is left behind).
    """
    from matplotlib.animation import PillowWriter

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"{os.fspath(path)}: animations are written as GIF, the suffix must be "
                         f"'.gif', got {path.suffix!r}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    fig, frames, draw = _animation(ds, max_frames, color=color, name=name)
    writer = PillowWriter(fps=fps)
    with atomic_path(path) as tmp:
        with writer.saving(fig, tmp, dpi):
            for i in range(len(frames)):
                draw(i)
                writer.grab_frame()
    return len(frames)


def _animation(ds, max_frames: int = 200, *, color: str = "area_change",
               name: str | None = None):
    """The movie of :func:`save_animation`, not written: its figure, the output indices of its
    frames, and ``draw(i)`` that puts frame ``i`` on the figure (cells, targets, T1s, title).

    Returns
    -------
    fig : matplotlib.figure.Figure
    frames : ndarray of int
    draw : callable
        ``draw(i)`` for ``0 <= i < len(frames)``; returns the tissue's PolyCollection.
    """
    import textwrap

    if int(max_frames) < 1:
        raise ValueError(f"max_frames must be at least 1, got {max_frames!r}")
    times = np.asarray(ds["time"].values, dtype=float)
    n = min(len(times), int(max_frames))
    if n == 0:
        raise ValueError("the dataset has no output times")
    frames = np.unique(np.round(np.linspace(0, len(times) - 1, n)).astype(np.int64))

    values = cell_color_values(ds, color)
    targets = _target_cells(ds)
    half = color_half_range(values, targets)
    box = _mesh(ds)[3]
    all_polys = [cell_polygons(ds, int(k)) for k in frames]
    bounds = [_bounds(p, box) for p in all_polys]
    lo = np.min([b[0] for b in bounds], axis=0)
    hi = np.max([b[1] for b in bounds], axis=0)

    aspect = min(max((hi[1] - lo[1]) / (hi[0] - lo[0]), 0.5), 2.0)
    fig = _new_figure(figsize=(7.2, 5.0 * aspect + 1.6))
    ax = fig.add_subplot()
    pc = plot_tissue(ds, times[frames[0]], ax=ax, color=color, colorbar=False)
    fig.colorbar(pc, ax=ax, extend=_extend(values, half), shrink=0.8,
                 label=f"{color_label(ds, color)}\n{_scale_note(values, half, targets, True)}")
    fig.suptitle("\n".join(textwrap.wrap(run_identity(ds, name), 80)), fontsize="medium")
    unit = _time_unit(ds)

    def by_gid(gid):
        return next((c for c in ax.collections if c.get_gid() == gid), None)

    outline = by_gid("vertexpulse-targets")
    t1_lines, t1_rings = by_gid("vertexpulse-t1"), by_gid("vertexpulse-t1-marks")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_title(_time_label(float(times[frames[-1]]), unit))
    fig.canvas.draw()                    # lay out once, then keep the layout for every frame
    fig.set_layout_engine("none")

    def draw(i: int):
        k, polys = int(frames[i]), all_polys[i]
        pc.set_verts(polys)
        pc.set_array(values[k])
        if outline is not None:
            outline.set_verts([polys[c] for c in targets])
        if t1_lines is not None:
            segs = _t1_segments(ds, k, polys)
            t1_lines.set_segments(list(segs))
            t1_rings.set_offsets(segs.mean(axis=1) if len(segs) else np.zeros((0, 2)))
        ax.set_title(_time_label(float(times[k]), unit))
        return pc

    return fig, frames, draw


# ================================================================================================
# replays of tracked tissues (vertexpulse.tracking.replay)
# ================================================================================================
def _new_3d_axes():
    fig = _new_figure(figsize=(5, 5))
    return fig.add_subplot(projection="3d")


_PULSE_COLOR = "0.88"
_PULSE_LABEL = "pulse window t$_0$ .. t$_0$ + dT"
_T1_LINE_LABEL = "T1 of this cell"
#: Face colours of :func:`plot_sphere_tissue` and what they mean (the dataset's flags).
_SPHERE_COLORS = (("border", "0.75", "border cell (vertices follow the data)"),
                  ("modelled", "#c7e9c0", "modelled cell"),
                  ("pulsing", "#ef3b2c", "pulsing cell (in the pulse table)"),
                  ("other", "white", "other cell"))


def _replay_legend_handles(ds, sphere: bool = True):
    """Legend entries of a replay figure: the four lines of :func:`plot_tracked_cell`, the
    pulse window, the T1 line, and (``sphere``) the colours of :func:`plot_sphere_tissue`."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color="tab:red", lw=1.5, label="area A simulated"),
               Line2D([], [], color="tab:orange", lw=0, marker="o", ms=3,
                      label="area A measured"),
               Line2D([], [], color="tab:blue", lw=1.5, label="perimeter P simulated"),
               Line2D([], [], color="tab:cyan", lw=0, marker="o", ms=3,
                      label="perimeter P measured")]
    if "pulse_cell" in ds:
        handles.append(Patch(color=_PULSE_COLOR, label=_PULSE_LABEL))
    if ds.sizes.get("t1", 0):
        handles.append(Line2D([], [], color=_T1_RING, ls="--", lw=1.0, label=_T1_LINE_LABEL))
    if sphere:
        handles += [Patch(facecolor=c, edgecolor="k", linewidth=0.4, label=f"sphere: {text}")
                    for name, c, text in _SPHERE_COLORS if name == "other" or name in ds]
        if ds.sizes.get("t1", 0):
            handles.append(Line2D([], [], color=_T1_EDGE, linewidth=3.0, marker="o",
                                  markersize=8, markerfacecolor="none",
                                  markeredgecolor=_T1_RING, markeredgewidth=1.8,
                                  label="sphere: T1 new edge (ringed)"))
    return handles


def plot_tracked_cell(ds, cell: int, ax=None, *, legend: bool = False):
    """Normalised area and perimeter of one cell of a replay, simulated against measured.

    Parameters
    ----------
    ds : xarray.Dataset
        Written by :func:`vertexpulse.tracking.replay.replay` (``area``, ``perimeter``,
        ``measured_area``, ``measured_perimeter``, optional ``pulse_*``).
    cell : int
        Tracked cell id.
    ax : matplotlib Axes, optional
    legend : bool

    Returns
    -------
    list of Line2D
        Simulated area, measured area, simulated perimeter, measured perimeter (the measured
        lines only where the data have measurements). The pulse window is shaded (gid
        ``vertexpulse-pulse``); a T1 that involves the cell is a dashed amber line at its time
        (gid ``vertexpulse-t1``); with ``legend`` both are in the legend with the lines.
    """
    if ax is None:
        ax = _new_figure(figsize=(4, 3)).add_subplot()
    t = np.asarray(ds["time"].values, dtype=float)
    lines = []
    for q, color_sim, color_exp, label in (("area", "tab:red", "tab:orange", "A"),
                                           ("perimeter", "tab:blue", "tab:cyan", "P")):
        sim = np.asarray(ds[q].values[:, cell], dtype=float)
        lines += ax.plot(t, sim / sim[0], color=color_sim, lw=1.5, label=f"{label} simulated")
        name = f"measured_{q}"
        if name in ds:
            exp = np.asarray(ds[name].values[:, cell], dtype=float)
            ok = np.isfinite(exp)
            if ok.any():
                lines += ax.plot(t[ok], exp[ok] / exp[ok][0], color=color_exp, lw=0, marker="o",
                                 ms=2.5, label=f"{label} measured")
    if "pulse_cell" in ds:
        for i, k in enumerate(np.flatnonzero(np.asarray(ds["pulse_cell"].values) == cell)):
            t0 = float(ds["pulse_t0"].values[k])
            ax.axvspan(t0, t0 + float(ds["pulse_duration"].values[k]), color=_PULSE_COLOR,
                       zorder=0, gid="vertexpulse-pulse",
                       label=_PULSE_LABEL if i == 0 else "_nolegend_")
    t1_here = []
    if ds.sizes.get("t1", 0):
        t1_cells = np.asarray(ds["t1_cells"].values)
        t1_here = np.flatnonzero((t1_cells == cell).any(axis=1))
        for i, n in enumerate(t1_here):
            ax.axvline(float(ds["t1_time"].values[n]), color=_T1_RING, ls="--", lw=1.0,
                       zorder=0, gid="vertexpulse-t1",
                       label=_T1_LINE_LABEL if i == 0 else "_nolegend_")
    when = ", ".join(f"{float(ds['t1_time'].values[n]):.3g}" for n in t1_here)
    ax.set_title(f"cell {cell}" + (f" (T1 at {when} h)" if when else ""), fontsize=9)
    ax.tick_params(labelsize=7)
    if legend:
        ax.legend(fontsize=6, loc="best")
    return lines


def plot_sphere_tissue(ds, time: float = 0.0, ax=None, *, elev: float | None = None,
                       azim: float | None = None):
    """The tissue of a replay on its sphere at ``time``, in 3-D: border cells grey, modelled
    cells light green, pulsing cells red, other cells white (following the data); the cells on
    the topology in force at ``time``, with the new edges of the T1s up to then in amber, ringed.

    Parameters
    ----------
    ds : xarray.Dataset
        With ``position`` (time, vertex, spatial), ``cell_vertices`` and the flags
        ``modelled``, ``border``, ``pulsing`` (any may be missing).
    time : float
        Nearest output time is drawn.
    ax : mpl_toolkits.mplot3d Axes3D, optional
    elev, azim : float, optional
        View; default: looking down the tissue's mean direction.

    Returns
    -------
    mpl_toolkits.mplot3d.art3d.Poly3DCollection
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if ax is None:
        ax = _new_3d_axes()
    k = _time_index(ds, time)
    pos = np.asarray(ds["position"].values[k], dtype=float)
    vid, valid, _, _ = _mesh(ds, k)
    polys = [pos[row[ok]] for row, ok in zip(vid, valid)]
    n_c = len(polys)

    def flag(name):
        return np.asarray(ds[name].values, dtype=bool) if name in ds else np.zeros(n_c, bool)

    face = {name: c for name, c, _ in _SPHERE_COLORS}
    colors = np.where(flag("modelled"), face["modelled"], face["other"]).astype(object)
    colors[flag("border")] = face["border"]
    colors[flag("pulsing")] = face["pulsing"]
    coll = Poly3DCollection(polys, facecolors=list(colors), edgecolors="k", linewidths=0.4)
    ax.add_collection3d(coll)
    segs = _t1_segments(ds, k, polys) if ds.sizes.get("t1", 0) else np.zeros((0, 2, 3))
    if len(segs):
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        # drawn in zorder over the cells (mplot3d's depth sort would hide them), lifted a
        # little off the sphere
        ax.computed_zorder = False
        lift = 1.002
        ax.add_collection3d(Line3DCollection(list(segs * lift), gid="vertexpulse-t1",
                                             **_T1_STYLE))
        mid = segs.mean(axis=1) * lift
        ax.scatter(mid[:, 0], mid[:, 1], mid[:, 2], s=70, facecolors="none",
                   edgecolors=_T1_RING, linewidths=1.8, depthshade=False,
                   gid="vertexpulse-t1-marks")
    # frame the cells that are not border cells at the first output (the same box at every
    # time; tracked border vertices can stray far off the sphere)
    first = np.asarray(ds["position"].values[0], dtype=float)
    inner = ~flag("border") if flag("border").any() and not flag("border").all() \
        else np.ones(n_c, bool)
    ref = np.concatenate([first[row[ok]] for row, ok, keep in zip(vid, valid, inner) if keep])
    c, half = ref.mean(axis=0), 0.75 * np.ptp(ref, axis=0).max()
    for setter, x in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), c):
        setter(x - half, x + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_clip_on(True)
    if elev is None or azim is None:
        d = c / np.linalg.norm(c)
        elev = float(np.degrees(np.arcsin(d[2]))) if elev is None else elev
        azim = float(np.degrees(np.arctan2(d[1], d[0]))) if azim is None else azim
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    ax.set_title(f"t = {float(ds['time'].values[k]):.3g} h", fontsize=9)
    return coll


def _t1_caption(ds) -> str:
    """``"; T1: edge a-b at t h, ..."`` for a dataset with T1s (empty without)."""
    if not ds.sizes.get("t1", 0):
        return ""
    return "\nT1: " + "; ".join(
        f"edge {v[0]}-{v[1]} at {t:.4g} h (cells {c[0]}, {c[1]} lose it, {c[2]}, {c[3]} gain it)"
        for t, v, c in zip(ds["t1_time"].values, ds["t1_vertices"].values,
                           ds["t1_cells"].values))


def save_replay_figure(ds, path, *, cells=None, dpi: int = 150) -> None:
    """One figure of a replay: normalised area and perimeter, simulated against measured, of the
    pulsing cells (3 x 5 panels for the killifish's 15 pulses; more rows when there are more),
    and the tissue on the sphere at the first and last output, each on its own topology, with
    the T1s marked (:func:`plot_sphere_tissue`, :func:`plot_tracked_cell`, listed in the title);
    one legend under the panels names every line, band and colour, and a caption defines the
    panels and ``E1``, ``E2``. Written atomically (PNG, or any format matplotlib infers from the
    suffix).

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`vertexpulse.tracking.replay.replay`.
    path : str or Path
    cells : sequence of int, optional
        Default: the cells of the pulse table, in table order (each once).
    """
    if cells is None:
        if "pulse_cell" in ds:
            cells = list(dict.fromkeys(int(c) for c in ds["pulse_cell"].values))
        else:
            cells = [int(c) for c in np.flatnonzero(np.asarray(ds["modelled"].values))][:15]
    ncol = 5
    nrow = max(1, -(-len(cells) // ncol))
    fig = _new_figure(figsize=(3.0 * ncol + 5.0, 2.2 * nrow + 0.6))
    grid = fig.add_gridspec(nrow, ncol + 2)
    unit = _time_unit(ds) or "h"
    for i, c in enumerate(cells):
        ax = fig.add_subplot(grid[i // ncol, i % ncol])
        plot_tracked_cell(ds, c, ax, legend=False)
        if i // ncol == nrow - 1:
            ax.set_xlabel(f"time t [{unit}]", fontsize=8)
        if i % ncol == 0:
            ax.set_ylabel("A(t) / A(0), P(t) / P(0)", fontsize=8)
    times = np.asarray(ds["time"].values, dtype=float)
    side = grid[:, ncol:].subgridspec(2, 1)
    for j, t in enumerate((times[0], times[-1])):
        plot_sphere_tissue(ds, t, fig.add_subplot(side[j], projection="3d"))
    e1, e2 = ds.attrs.get("E1", np.nan), ds.attrs.get("E2", np.nan)
    status = ds.attrs.get("status", "")
    fig.suptitle(f"replay ({ds.attrs.get('source', '')}, {ds.attrs.get('solver', '')}): "
                 f"E1 = {e1:.4g}, E2 = {e2:.4g} over frames {ds.attrs.get('E_frames', '')}"
                 + ("" if status in ("", "success") else f" — run {status} at "
                    f"t = {times[-1]:.3g} h") + _t1_caption(ds)
                 + "\nE1 = Σ (A$_{sim}$ − A$_{exp}$)² / (N$_f$ N$_c$ Ā²) over the frames and "
                 "the modelled cells, Ā the mean measured area at frame 1; E2 the same with "
                 "perimeters. Each panel: one pulsing cell, A(t)/A(0) and P(t)/P(0).",
                 fontsize=10)
    fig.legend(handles=_replay_legend_handles(ds), loc="outside lower center", ncols=6,
               fontsize=8, frameon=False).set_gid("vertexpulse-legend")
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
