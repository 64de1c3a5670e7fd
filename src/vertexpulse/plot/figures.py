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
           "save_replay_figure", "COLOR_QUANTITIES", "color_label", "run_title"]

#: Cell quantities that :func:`plot_tissue` can colour by, with their colour-bar labels.
COLOR_QUANTITIES = {
    "area_change": "relative area change A(t) / A(t$_0$) − 1",
    "area_strain": "area strain A / A$_0$ − 1 (reference area)",
    "R": "net contraction R = (A$_{relax}$ − A) / A$_{relax}$",
    "Q": "change of anisotropy Q = (b/a)$_{relax}$ − b/a",
}
_RESPONSE_LABELS = {"R": "net contraction R (baseline: t$_{relax}$)",
                    "Q": "change of anisotropy Q (baseline: t$_{relax}$)"}
_DEFAULT_CMAP = "RdBu_r"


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
_T1_STYLE = dict(colors="#ffbf00", linewidths=3.0, zorder=5, label="T1 (new edge)")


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


def _half_range(values) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    h = float(np.max(np.abs(v))) if v.size else 0.0
    return h if h > 0 else 1e-3


def _bounds(polys, box, margin: float = 0.02):
    pts = np.concatenate(polys) if polys else np.zeros((1, 2))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if box is not None:
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, box)
    pad = margin * float(np.max(hi - lo)) if np.max(hi - lo) > 0 else 1.0
    return lo - pad, hi + pad


def _time_label(t: float) -> str:
    return f"t = {t:.6g}"


#: Axis labels with the dataset's units (the run dataset's ``length_unit``/``time_unit``).
_X_LABEL, _Y_LABEL = "x [a]", "y [a]"
_TIME_AXIS = "time [1/(k a²)]"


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
            f"{kind} tissue of {ds.sizes.get('cell', '?')} cells (seed {tissue.get('seed', '?')})"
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


# ================================================================================================
# plots
# ================================================================================================
def plot_tissue(ds, time, ax=None, color="area_change", cmap=_DEFAULT_CMAP,
                show_targets: bool = True, *, vlim: float | None = None, colorbar: bool = True,
                show_box: bool = True, show_t1: bool = True):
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
        Half-range of the colour scale, ``[-vlim, vlim]``; default the largest ``|value|`` over
        the whole run (the same scale at every time), or over the given values.
    colorbar : bool
        Add a colour bar next to ``ax``.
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
    half = float(vlim) if vlim is not None else _half_range(all_values)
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
    ax.set_title(_time_label(t))
    if colorbar:
        ax.figure.colorbar(pc, ax=ax, label=label)
    return pc


def _draw_t1(ax, segs: np.ndarray):
    """The T1 edges ``segs`` (n, 2, 2) on a 2-D axes: the line collection and the midpoint
    rings (updated by :func:`save_animation` through their gids)."""
    from matplotlib.collections import LineCollection

    lines = LineCollection(list(segs), **_T1_STYLE)
    lines.set_gid("vertexpulse-t1")
    ax.add_collection(lines, autolim=False)
    mid = segs.mean(axis=1) if len(segs) else np.zeros((0, 2))
    rings = ax.scatter(mid[:, 0], mid[:, 1], s=90, facecolors="none", edgecolors="#ff7f00",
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
        zero line are not included.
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
    ax.set_xlabel(_TIME_AXIS)
    ax.set_ylabel(_RESPONSE_LABELS[quantity])
    if len(cells) <= 10:
        ax.legend(loc="best", fontsize="small")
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
    top, bottom = fig.subfigures(2, 1, height_ratios=[1.25, 1.0])
    axes = np.atleast_1d(top.subplots(1, len(times)))
    half = _half_range(cell_color_values(ds, color))
    pc = None
    for ax, t in zip(axes, times):
        pc = plot_tissue(ds, t, ax=ax, color=color, vlim=half, colorbar=False)
    top.colorbar(pc, ax=list(axes), label=color_label(ds, color), shrink=0.85)
    ax_r, ax_q = bottom.subplots(1, 2)
    relaxed = _relax_reached(ds)
    for ax, quantity in ((ax_r, "R"), (ax_q, "Q")):
        if relaxed:
            plot_response(ds, ax=ax, quantity=quantity)
        else:                                 # e.g. a failed run that stopped before t_relax
            ax.text(0.5, 0.5, f"no output at t_relax = {ds.attrs.get('t_relax')!r}:\n"
                    f"{_RESPONSE_LABELS[quantity]} is not defined", transform=ax.transAxes,
                    ha="center", va="center")
            ax.set_xlabel(_TIME_AXIS)
            ax.set_ylabel(_RESPONSE_LABELS[quantity])
    fig.suptitle(run_title(ds) + "\nlengths in units of a (hexagon side), time in 1/(k a²)"
                 if "length_unit" in ds.attrs else run_title(ds))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi)


def save_animation(ds, path, fps: float = 10, max_frames: int = 200, *,
                   color: str = "area_change", dpi: int = 100) -> int:
    """Write an animated GIF of the tissue over the run (matplotlib's ``PillowWriter``); each
    frame is drawn on its own topology, with the T1 transitions up to it marked
    (:func:`plot_tissue`).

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
    if int(max_frames) < 1:
        raise ValueError(f"max_frames must be at least 1, got {max_frames!r}")
    times = np.asarray(ds["time"].values, dtype=float)
    n = min(len(times), int(max_frames))
    if n == 0:
        raise ValueError("the dataset has no output times")
    frames = np.unique(np.round(np.linspace(0, len(times) - 1, n)).astype(np.int64))

    values = cell_color_values(ds, color)
    half = _half_range(values)
    box = _mesh(ds)[3]
    all_polys = [cell_polygons(ds, int(k)) for k in frames]
    bounds = [_bounds(p, box) for p in all_polys]
    lo = np.min([b[0] for b in bounds], axis=0)
    hi = np.max([b[1] for b in bounds], axis=0)

    fig = _new_figure(figsize=(6.4, 6.4 * min(max((hi[1] - lo[1]) / (hi[0] - lo[0]), 0.5), 2.0)))
    ax = fig.add_subplot()
    pc = plot_tissue(ds, times[frames[0]], ax=ax, color=color, vlim=half)

    def by_gid(gid):
        return next((c for c in ax.collections if c.get_gid() == gid), None)

    outline = by_gid("vertexpulse-targets")
    t1_lines, t1_rings = by_gid("vertexpulse-t1"), by_gid("vertexpulse-t1-marks")
    targets = _target_cells(ds)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_title(_time_label(float(times[frames[-1]])))
    fig.canvas.draw()                    # lay out once, then keep the layout for every frame
    fig.set_layout_engine("none")
    writer = PillowWriter(fps=fps)
    with atomic_path(path) as tmp:
        with writer.saving(fig, tmp, dpi):
            for k, polys in zip(frames, all_polys):
                pc.set_verts(polys)
                pc.set_array(values[k])
                if outline is not None:
                    outline.set_verts([polys[i] for i in targets])
                if t1_lines is not None:
                    segs = _t1_segments(ds, int(k), polys)
                    t1_lines.set_segments(list(segs))
                    t1_rings.set_offsets(segs.mean(axis=1) if len(segs) else np.zeros((0, 2)))
                ax.set_title(_time_label(float(times[k])))
                writer.grab_frame()
    return len(frames)


# ================================================================================================
# replays of tracked tissues (vertexpulse.tracking.replay)
# ================================================================================================
def _new_3d_axes():
    fig = _new_figure(figsize=(5, 5))
    return fig.add_subplot(projection="3d")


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
        lines only where the data have measurements). The pulse window is shaded; a T1 that
        involves the cell is a dashed amber line at its time (gid ``vertexpulse-t1``).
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
        for k in np.flatnonzero(np.asarray(ds["pulse_cell"].values) == cell):
            t0 = float(ds["pulse_t0"].values[k])
            ax.axvspan(t0, t0 + float(ds["pulse_duration"].values[k]), color="0.9", zorder=0)
    t1_here = []
    if ds.sizes.get("t1", 0):
        t1_cells = np.asarray(ds["t1_cells"].values)
        t1_here = np.flatnonzero((t1_cells == cell).any(axis=1))
        for n in t1_here:
            ax.axvline(float(ds["t1_time"].values[n]), color="#ff7f00", ls="--", lw=1.0,
                       zorder=0, gid="vertexpulse-t1")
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

    colors = np.where(flag("modelled"), "#c7e9c0", "white").astype(object)
    colors[flag("border")] = "0.75"
    colors[flag("pulsing")] = "#ef3b2c"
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
                   edgecolors="#ff7f00", linewidths=1.8, depthshade=False,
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
    the T1s marked (:func:`plot_sphere_tissue`, :func:`plot_tracked_cell`, listed in the title).
    Written atomically (PNG, or any format matplotlib infers from the suffix).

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
    for i, c in enumerate(cells):
        ax = fig.add_subplot(grid[i // ncol, i % ncol])
        plot_tracked_cell(ds, c, ax, legend=(i == 0))
        if i // ncol == nrow - 1:
            ax.set_xlabel("t [h]", fontsize=8)
        if i % ncol == 0:
            ax.set_ylabel("X(t) / X(0)", fontsize=8)
    times = np.asarray(ds["time"].values, dtype=float)
    side = grid[:, ncol:].subgridspec(2, 1)
    for j, t in enumerate((times[0], times[-1])):
        plot_sphere_tissue(ds, t, fig.add_subplot(side[j], projection="3d"))
    e1, e2 = ds.attrs.get("E1", np.nan), ds.attrs.get("E2", np.nan)
    status = ds.attrs.get("status", "")
    fig.suptitle(f"replay ({ds.attrs.get('source', '')}, {ds.attrs.get('solver', '')}): "
                 f"E1 = {e1:.4g}, E2 = {e2:.4g} over frames {ds.attrs.get('E_frames', '')}"
                 + ("" if status in ("", "success") else f" — run {status} at "
                    f"t = {times[-1]:.3g} h") + _t1_caption(ds), fontsize=10)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
