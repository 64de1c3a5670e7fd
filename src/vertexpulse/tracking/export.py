"""What ParaView and napari show of a run, a replay or a tracked tissue: one frame per output
time, each with its own topology and per-cell fields.

:func:`series_of_tracks` and :func:`series_of_dataset` turn a tracked tissue or a dataset
written by ``vertexpulse run`` / ``replay`` into a :class:`Series` (plain arrays); the writers of
:mod:`vertexpulse.io.vtk` put it on disk (``vertexpulse export``).

Per-cell fields (as far as the source has them): ``area``, ``perimeter``, ``A0``, ``P0``,
``activity`` (1 while a pulse or the step activity acts on the cell, else 0), ``Q`` (the
anisotropy b/a of the cell's second-moment ellipse, :func:`vertexpulse.physics.anisotropy`),
``measured_area``, ``measured_perimeter``, ``pixel_area``, ``pixel_perimeter``, ``border``, and
``t1``: 1 at the first frame after a T1 for the four cells it involved (the model's T1s in a run
or replay, the data's in a tracked tissue), else 0. Per-vertex: ``prescribed`` (or ``free``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vertexpulse.mesh.topology import Topology
from vertexpulse.physics.shape import anisotropy
from vertexpulse.space.sphere import Sphere
from vertexpulse.tracking.tissue import TrackedTissue

__all__ = ["Series", "series_of_tracks", "series_of_dataset", "field_units"]


@dataclass(eq=False)
class Series:
    """Frames of polygons with fields.

    Attributes
    ----------
    times : ndarray, shape (F,)
    positions : ndarray, shape (F, N, 2 or 3)
        NaN for points a frame does not use.
    cells : list of F lists of int arrays
        Each frame's polygons (indices into ``positions[f]``).
    cell_data : dict of str -> ndarray (F, C)
    point_data : dict of str -> ndarray (F, N)
    time_units, length_units : str
    field_units : dict of str -> str
        The unit of each field of ``cell_data`` and ``point_data`` (``"1"`` for ratios, flags
        and ids): :func:`field_units`.
    """

    times: np.ndarray
    positions: np.ndarray
    cells: list
    cell_data: dict = field(default_factory=dict)
    point_data: dict = field(default_factory=dict)
    time_units: str = ""
    length_units: str = ""
    field_units: dict = field(default_factory=dict)


#: Fields measured in length units (the rest of the fields with a dimension are areas).
_LENGTHS = ("perimeter", "P0", "measured_perimeter", "pixel_perimeter")
_AREAS = ("area", "A0", "measured_area", "pixel_area")


def field_units(names, length_units: str, given: dict | None = None) -> dict:
    """The unit of each field name: ``given[name]`` where the source says it (a dataset
    variable's ``units``), else ``L`` for perimeters, ``L^2`` for areas (``L`` =
    ``length_units``) and ``"1"`` for the ratios, flags and ids (``Q``, ``activity``, ``t1``,
    ``border``, ``prescribed``, ``free``, ``vertex``). Unknown ``L``: the dimensional fields
    get no unit (``""``)."""
    given = given or {}
    out = {}
    for name in names:
        if given.get(name):
            out[name] = str(given[name])
        elif name in _LENGTHS:
            out[name] = length_units
        elif name in _AREAS:
            out[name] = f"{length_units}^2" if length_units else ""
        else:
            out[name] = "1"
    return out


def _anisotropy(positions, cells, radius=None):
    out = np.full((len(positions), len(cells[0])), np.nan)
    space = Sphere(radius) if radius else None
    for f, (x, cyc) in enumerate(zip(positions, cells)):
        topo = Topology.from_cells(len(x), cyc)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[f] = anisotropy(x[topo.corner_vertex], topo, space=space)
    return out


def _t1_flags(times, t1_times, t1_cells, n_cells):
    """(F, C) int8: 1 at the first frame at or after each T1 for its cells."""
    flags = np.zeros((len(times), n_cells), dtype=np.int8)
    for t, cs in zip(t1_times, t1_cells):
        k = int(np.searchsorted(times, t - 1e-12 * max(1.0, abs(t))))
        if k < len(times):
            flags[k, [c for c in cs if 0 <= c < n_cells]] = 1
    return flags


def series_of_tracks(tracked: TrackedTissue) -> Series:
    """The frames of a tracked tissue (module docstring for the fields)."""
    cells = tracked.all_frame_cells()
    data = {}
    for name, arr in (("measured_area", tracked.areas),
                      ("measured_perimeter", tracked.perimeters),
                      ("pixel_area", tracked.pixel_areas),
                      ("pixel_perimeter", tracked.pixel_perimeters)):
        if arr is not None:
            data[name] = np.asarray(arr, float)
    area, perim = tracked.frame_areas()
    data["area"], data["perimeter"] = area, perim
    radius = tracked.radius if tracked.space == "sphere" else None
    data["Q"] = _anisotropy(tracked.positions, cells, radius)
    border = np.zeros(tracked.n_cells, dtype=np.int8)
    border[tracked.border_cells] = 1
    data["border"] = np.repeat(border[None], tracked.n_frames, axis=0)
    t1 = tracked.data_t1
    data["t1"] = _t1_flags(np.arange(tracked.n_frames), t1["frame"],
                           [list(a) + list(b) for a, b in zip(t1["lost"], t1["gained"])],
                           tracked.n_cells)
    pres = np.zeros(tracked.n_vertices, dtype=np.int8)
    pres[tracked.prescribed] = 1
    points = {"prescribed": np.repeat(pres[None], tracked.n_frames, axis=0)}
    return Series(np.asarray(tracked.times, float), np.asarray(tracked.positions, float), cells,
                  data, points, tracked.time_units, tracked.length_units,
                  field_units([*data, *points], tracked.length_units))


def _rows(verts):
    return [np.asarray(r[(r >= 0) & np.isfinite(r)], dtype=np.int64) for r in verts]


def series_of_dataset(ds) -> Series:
    """The frames of a run or replay dataset (module docstring for the fields).

    A periodic run's cells are drawn unwrapped: every corner is its own point, at the vertex
    plus its cell's image shift times the box (``vertex_id`` then repeats).
    """
    times = np.asarray(ds["time"].values, dtype=float)
    pos = np.asarray(ds["position"].values, dtype=float)
    n_f = len(times)
    if "topology_cell_vertices" in ds.variables and "time_topology" in ds.variables:
        topo_v = np.asarray(ds["topology_cell_vertices"].values)
        cells = [_rows(topo_v[int(i)]) for i in np.asarray(ds["time_topology"].values)[:n_f]]
    else:
        cells = [_rows(np.asarray(ds["cell_vertices"].values))] * n_f
    n_c = len(cells[0])
    shifts = None
    if "cell_shifts" in ds.variables and "box_size" in ds.variables:
        raw = np.asarray(ds["cell_shifts"].values)
        if raw.any():
            if "topology_cell_shifts" in ds.variables and "time_topology" in ds.variables:
                ts = np.asarray(ds["topology_cell_shifts"].values)
                shifts = [ts[int(i)] for i in np.asarray(ds["time_topology"].values)[:n_f]]
            else:
                shifts = [raw] * n_f
    vertex_ids = None
    if shifts is not None:
        box = np.asarray(ds["box_size"].values, dtype=float)
        n_k = max(sum(len(c) for c in cyc) for cyc in cells)
        unwrapped = np.full((n_f, n_k, pos.shape[2]), np.nan)
        vertex_ids = np.full((n_f, n_k), -1, dtype=np.int64)
        new_cells = []
        for f in range(n_f):
            k, cyc_f = 0, []
            for c, cyc in enumerate(cells[f]):
                sh = np.asarray(shifts[f][c][:len(cyc)], dtype=float)
                unwrapped[f, k:k + len(cyc)] = pos[f, cyc] + sh * box
                vertex_ids[f, k:k + len(cyc)] = cyc
                cyc_f.append(np.arange(k, k + len(cyc)))
                k += len(cyc)
            new_cells.append(cyc_f)
        pos, cells = unwrapped, new_cells
    data, given = {}, {}
    for out, names in (("area", ("area", "cell_area")),
                       ("perimeter", ("perimeter", "cell_perimeter")),
                       ("Q", ("cell_anisotropy",)), ("A0", ("A0",)), ("P0", ("P0",)),
                       ("measured_area", ("measured_area",)),
                       ("measured_perimeter", ("measured_perimeter",))):
        for n in names:
            if n in ds.variables and ds[n].dims == ("time", "cell"):
                data[out] = np.asarray(ds[n].values, dtype=float)
                given[out] = str(ds[n].attrs.get("units", ""))
                break
    if "Q" not in data:
        radius = ds.attrs.get("sphere_radius_um") if pos.shape[2] == 3 else None
        data["Q"] = _anisotropy(pos, cells, radius)
    activity = np.zeros((n_f, n_c), dtype=np.int8)
    if "pulse_cell" in ds.variables:
        for c, t0, d in zip(np.asarray(ds["pulse_cell"].values),
                            np.asarray(ds["pulse_t0"].values),
                            np.asarray(ds["pulse_duration"].values)):
            activity[(times >= t0) & (times <= t0 + d), int(c)] = 1
    if "target" in ds.variables:
        t_relax = float(ds.attrs.get("t_relax", times[0]))
        activity[times >= t_relax] |= (np.asarray(ds["target"].values) != 0).astype(np.int8)
    data["activity"] = activity
    if "t1_time" in ds.variables:
        data["t1"] = _t1_flags(times, np.asarray(ds["t1_time"].values),
                               np.asarray(ds["t1_cells"].values), n_c)
    points = {}
    for name in ("prescribed", "free"):
        if name in ds.variables and ds[name].dims == ("vertex",):
            flag = np.asarray(ds[name].values).astype(np.int8)
            points[name] = (np.repeat(flag[None], n_f, axis=0) if vertex_ids is None
                            else np.where(vertex_ids >= 0, flag[np.maximum(vertex_ids, 0)], 0))
    if vertex_ids is not None:
        points["vertex"] = vertex_ids
    length_units = str(ds["position"].attrs.get("units", ""))
    return Series(times, pos, cells, data, points, str(ds["time"].attrs.get("units", "")),
                  length_units, field_units([*data, *points], length_units, given))
