"""The tracked-tissue netCDF format: what users bring for their own tracked tissues.

:func:`write_tracks` writes it (atomically), :func:`read_tracks` reads and validates it
(:func:`~vertexpulse.tracking.tissue.validate_tracks`). Files written before the plane and the
per-frame topology existed (no ``space`` attribute, no ``frame_cell_vertices``) read as before:
one topology on a sphere, in µm and hours.

Tracked-tissue netCDF format
----------------------------
Dimensions ``time`` (F), ``vertex`` (V), ``cell`` (C), ``max_cell_vertices`` (kmax) and ``spatial``
(3, coordinate ``["x", "y", "z"]`` on the sphere; 2, ``["x", "y"]``, on the plane; a planar file
may also carry z = 0). Every variable has a ``long_name``, and every physical one ``units``.

``time(time)`` : float64, ``units`` = the global ``time_units`` (``"h"``; ``"frame"`` for an
    imported movie whose frame interval was not given)
    Frame times, strictly increasing.
``position(time, vertex, spatial)`` : float64, ``units`` = ``length_units`` (``"um"``; ``"px"``)
    Vertex positions, NaN at frames where the vertex does not exist; on the sphere, centred at
    the origin, and at the first frame every vertex of every cell lies on the sphere (within a
    relative tolerance, default 1e-3, of the mean distance from the origin).
``cell_vertices(cell, max_cell_vertices)`` : int32, ``_FillValue = -1``
    UGRID ``face_node_connectivity`` (``start_index = 0``) of the first frame: the vertices of
    each cell, counter-clockwise (seen from outside the sphere; positive shoelace area in
    ``(x, y)`` on the plane), padded at the end with -1.
``frame_cell_vertices(time, cell, max_cell_vertices)`` : int32, ``_FillValue = -1``, optional
    The cycles of every frame, when the topology changes (T1s in the data); absent: one topology.
``prescribed(vertex)`` : int8 flag (1 = the vertex follows the data, at every frame it exists)
``border(cell)`` : int8 flag, optional (1 = border cell; default: cells whose vertices are all
    prescribed)
``measured_area(time, cell)``, ``measured_perimeter(time, cell)`` : float64, optional,
    ``length_units^2`` / ``length_units``; NaN where a frame has no measurement.
``measured_area_flag(time, cell)`` : int8 flag, with ``measured_area`` (its
    ``ancillary_variables``): 1 where the measured area is not positive (kept as given).
``pixel_area(time, cell)``, ``pixel_perimeter(time, cell)`` : float64, optional
    Of an imported movie: measured on the pixels (``measured_*`` are then the polygon's).
``data_t1_frame``, ``data_t1_lost``, ``data_t1_gained``, ``data_t1_vertices_lost``,
``data_t1_vertices_gained`` (data_t1[, pair]) : int32, ``_FillValue = -1``, optional
    The T1s seen in the data (:data:`~vertexpulse.tracking.tissue.DATA_T1_DTYPE`).
``mesh`` () : int32 UGRID ``mesh_topology`` container naming ``cell_vertices``.
``pulse_cell``, ``pulse_t0``, ``pulse_duration``, ``pulse_on``, ``pulse_amplitude``,
``pulse_fraction`` (pulse) : optional pulse table (cell id, start, duration dT, on flag,
    C1 [1/time], contracting fraction of dT), the columns of the killifish ``pulsoPer.txt``;
    read back as ``pulses["perimeter"]``.

Every id and index variable is int32 with ``_FillValue = -1``; flags carry ``flag_values`` and
``flag_meanings`` and no ``units``; the ``time`` coordinate has no ``_FillValue``. Files written
before (int64 T1 tables, ``units = "1"`` on ids) read as before.

Global attributes: ``Conventions = "CF-1.10 UGRID-1.0"``, ``space`` (``"sphere"`` or
``"plane"``; absent: sphere), ``length_units``, ``time_units`` (absent: ``"um"``, ``"h"``),
``units_system`` (``"udunits"``; with ``units_definitions`` naming ``px``/``frame`` when used),
``radius`` (sphere: fitted radius, informational: it is refitted and checked on reading),
``source`` (free text; ``"killifish"`` for the paper's data set), and any ``import_*``
attributes of an importer (kept in ``TrackedTissue.attrs``).

Errors
------
Bad data raises :class:`~vertexpulse.errors.TissueError` naming the file and the vertex, cell or
frame: a vertex off the sphere, ids that do not match, a clockwise cell, non-finite coordinates.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse.errors import SceneWarning, TissueError
from vertexpulse.io.formats import INDEX_DTYPE, index_attrs, write_dataset
from vertexpulse.tracking.tissue import (
    DATA_T1_DTYPE,
    FILL,
    PULSE_DTYPE,
    RADIUS_RTOL,
    TrackedTissue,
    validate_tracks,
)

__all__ = ["tracks_dataset", "write_tracks", "read_tracks", "CONVENTIONS", "time_attrs",
           "declare_units", "add_area_flag"]

CONVENTIONS = "CF-1.10 UGRID-1.0"
_T1_FIELDS = ("lost", "gained", "vertices_lost", "vertices_gained")

#: The tracked tissues' units that udunits does not know ("um" and "h" it does), defined in a
#: dataset's ``units_definitions`` attribute when used.
UNIT_DEFINITIONS = {
    "px": "length: the side of an image pixel (the movie's pixel size was not given)",
    "frame": "time: the interval between two frames (the movie's frame interval was not given)",
}


def time_attrs(time_units: str, long_name: str) -> dict:
    """Attributes of a tracked tissue's or a replay's ``time`` coordinate: ``units``,
    ``long_name``, ``axis = "T"``, and ``standard_name = "time"`` where the units are a time
    udunits knows (not ``"frame"``)."""
    attrs = {"units": time_units, "long_name": long_name, "axis": "T"}
    if time_units not in UNIT_DEFINITIONS:
        attrs["standard_name"] = "time"
    return attrs


def declare_units(ds: xr.Dataset, length_units: str, time_units: str) -> xr.Dataset:
    """Say in ``ds.attrs`` which units system the ``units`` attributes use (in place):
    ``units_system = "udunits"`` for calibrated data (µm, h), or, with ``px``/``frame``, the
    sentence that names them and ``units_definitions`` (one ``symbol: meaning`` per line)."""
    defs = [f"{u}: {UNIT_DEFINITIONS[u]}" for u in (length_units, time_units)
            if u in UNIT_DEFINITIONS]
    if defs:
        ds.attrs["units_system"] = ("udunits, and the uncalibrated units of the tracked tissue "
                                    "defined in the attribute units_definitions")
        ds.attrs["units_definitions"] = "\n".join(defs)
    else:
        ds.attrs["units_system"] = "udunits"
    return ds


def add_area_flag(ds: xr.Dataset) -> xr.Dataset:
    """Flag the measured areas that are not positive (in place): ``measured_area_flag``
    (time, cell), int8, 0 = positive, 1 = not positive (the killifish data's polygons of some
    border cells run clockwise at some frames: their areas are negative), named in
    ``measured_area``'s ``ancillary_variables``. The areas are kept as given; E1/E2 score the
    inner cells only."""
    area = np.asarray(ds["measured_area"].values, dtype=float)
    bad = (area <= 0).astype(np.int8)       # NaN (no measurement) compares False: not flagged
    ds["measured_area_flag"] = (ds["measured_area"].dims, bad, {
        "long_name": "quality of measured_area", "flag_values": np.array([0, 1], np.int8),
        "flag_meanings": "positive not_positive", "mesh": "mesh", "location": "face",
        "comment": "a not-positive measured area (border cells whose polygon runs clockwise "
                   "in the data) is kept as given and never scored"})
    ds["measured_area"].attrs["ancillary_variables"] = "measured_area_flag"
    ds.attrs["n_measured_area_not_positive"] = int(bad.sum())
    return ds


def _padded(cells_list, n_cells):
    kmax = max(len(c) for cells in cells_list for c in cells)
    out = np.full((len(cells_list), n_cells, kmax), FILL, dtype=INDEX_DTYPE)
    for f, cells in enumerate(cells_list):
        for c, cyc in enumerate(cells):
            out[f, c, :len(cyc)] = cyc
    return out


def tracks_dataset(tracked: TrackedTissue) -> xr.Dataset:
    """The tracked tissue as an :class:`xarray.Dataset` in the format of the module docstring."""
    n_v = tracked.n_vertices
    lu, tu = tracked.length_units, tracked.time_units
    flag = np.zeros(n_v, dtype=np.int8)
    flag[tracked.prescribed] = 1
    border = np.zeros(tracked.n_cells, dtype=np.int8)
    border[tracked.border_cells] = 1
    flag_attrs = {"flag_values": np.array([0, 1], dtype=np.int8)}
    ccw = ("counter-clockwise seen from outside the sphere" if tracked.space == "sphere"
           else "counter-clockwise in (x, y)")
    all_cells = tracked.all_frame_cells()
    conn = _padded(all_cells, tracked.n_cells)
    data_vars = {
        "mesh": ((), np.int32(0), {
            "cf_role": "mesh_topology",
            "long_name": f"topology of the tracked tissue on a {tracked.space}",
            "topology_dimension": np.int32(2), "face_node_connectivity": "cell_vertices",
            "node_dimension": "vertex", "face_dimension": "cell",
            "start_index": INDEX_DTYPE(0)}),
        "position": (("time", "vertex", "spatial"), np.asarray(tracked.positions, float), {
            "long_name": "tracked vertex position" + (" (sphere centred at the origin)"
                                                      if tracked.space == "sphere" else ""),
            "units": lu}),
        "cell_vertices": (("cell", "max_cell_vertices"), conn[0], index_attrs(
            f"vertices of each cell at the first frame, {ccw}",
            cf_role="face_node_connectivity", start_index=INDEX_DTYPE(0))),
        "prescribed": ("vertex", flag, {**flag_attrs, "flag_meanings": "free prescribed",
                                        "mesh": "mesh", "location": "node",
                                        "long_name": "whether the vertex trajectory follows "
                                                     "the data"}),
        "border": ("cell", border, {**flag_attrs, "flag_meanings": "inner border",
                                    "mesh": "mesh", "location": "face",
                                    "long_name": "whether the cell is a border cell"}),
    }
    if tracked.frame_cells is not None:
        data_vars["frame_cell_vertices"] = (("time", "cell", "max_cell_vertices"), conn,
                                            index_attrs(f"vertices of each cell at each frame, "
                                                        f"{ccw}", start_index=INDEX_DTYPE(0)))
    for name, arr, unit, long in (
            ("measured_area", tracked.areas, f"{lu}^2", "measured cell area"),
            ("measured_perimeter", tracked.perimeters, lu, "measured cell perimeter"),
            ("pixel_area", tracked.pixel_areas, f"{lu}^2", "cell area measured on the pixels"),
            ("pixel_perimeter", tracked.pixel_perimeters, lu,
             "cell perimeter measured on the pixels")):
        if arr is not None:
            data_vars[name] = (("time", "cell"), np.asarray(arr, float), {
                "long_name": long, "units": unit, "mesh": "mesh", "location": "face"})
    t1 = tracked.data_t1
    if len(t1):
        data_vars["data_t1_frame"] = ("data_t1", t1["frame"].astype(INDEX_DTYPE), index_attrs(
            "frame (0-based) of the T1 seen in the data (the later of the two frames)"))
        for k in _T1_FIELDS:
            data_vars[f"data_t1_{k}"] = (("data_t1", "pair"), t1[k].astype(INDEX_DTYPE),
                                         index_attrs(f"T1 seen in the data: "
                                                     f"{k.replace('_', ' ')}"))
    table = tracked.pulses.get("perimeter")
    if table is not None and len(table):
        for name, unit, long in (("cell", None, "cell of the pulse"),
                                 ("t0", tu, "pulse start"),
                                 ("duration", tu, "pulse duration dT"),
                                 ("on", None, "pulse switched on"),
                                 ("amplitude", f"1/{tu}", "pulse amplitude C1"),
                                 ("fraction", "1", "contracting fraction of dT")):
            vals = np.asarray(table[name])
            if name == "cell":
                attrs = index_attrs(long)
                vals = vals.astype(INDEX_DTYPE)
            elif name == "on":
                attrs = {"long_name": long, "flag_values": np.array([0, 1], np.int8),
                         "flag_meanings": "off on"}
                vals = vals.astype(np.int8)
            else:
                attrs = {"units": unit, "long_name": long}
            data_vars[f"pulse_{name}"] = ("pulse", vals, attrs)
    spatial = ["x", "y", "z"][:tracked.dim]
    ds = xr.Dataset(data_vars, coords={
        "time": ("time", np.asarray(tracked.times, float),
                 time_attrs(tu, "time of the tracked frame")),
        "spatial": ("spatial", spatial, {"long_name": "spatial component"})})
    for name in ("position", "time"):
        ds[name].encoding["_FillValue"] = None
    if "measured_area" in ds:
        add_area_flag(ds)
    declare_units(ds, lu, tu)
    ds.attrs.update({"Conventions": CONVENTIONS, "space": tracked.space,
                     "length_units": lu, "time_units": tu, "source": tracked.source,
                     "title": "vertexpulse tracked tissue"})
    if tracked.space == "sphere":
        ds.attrs.update({"radius": float(tracked.radius), "radius_units": lu})
    ds.attrs.update({k: v for k, v in tracked.attrs.items()})
    return ds


def write_tracks(tracked: TrackedTissue, path) -> Path:
    """Validate and write a tracked tissue, atomically, as netCDF4 (format: module docstring).

    The perimeter pulse table (``pulses["perimeter"]``), if any, is written with it.
    """
    validate_tracks(tracked.times, tracked.positions, tracked.cells, tracked.prescribed,
                    border_cells=tracked.border_cells, areas=tracked.areas,
                    perimeters=tracked.perimeters, space=tracked.space,
                    frame_cells=tracked.frame_cells, data_t1=tracked.data_t1,
                    length_units=tracked.length_units, time_units=tracked.time_units,
                    pixel_areas=tracked.pixel_areas, pixel_perimeters=tracked.pixel_perimeters)
    return write_dataset(tracks_dataset(tracked), path)


def _cycles(conn, fill, start, name, what):
    valid = conn != fill
    gap = ~valid[:, :-1] & valid[:, 1:]
    if gap.any():
        c = int(np.flatnonzero(gap.any(axis=1))[0])
        raise TissueError(f"{name}: cell {c}{what}: fill values before its last vertex")
    return [row[ok].astype(np.int64) - start for row, ok in zip(conn, valid)]


def read_tracks(path, *, radius_rtol=RADIUS_RTOL) -> TrackedTissue:
    """Read and validate a tracked-tissue netCDF file (format: module docstring).

    Raises
    ------
    TissueError
        ``"<path>: <problem>"``: not netCDF, a missing variable, or data that
        :func:`~vertexpulse.tracking.tissue.validate_tracks` rejects.
    """
    name = os.fspath(path)
    if not Path(path).is_file():
        raise TissueError(f"{name}: missing file")
    try:
        # times are durations in time_units: never decoded to dates or timedeltas
        ds = xr.open_dataset(path, engine="netcdf4", mask_and_scale=False, decode_times=False,
                             decode_timedelta=False)
    except (OSError, ValueError) as err:
        raise TissueError(f"{name}: not a readable netCDF file ({err})") from err
    with ds:
        ds = ds.load()
    kind = ("a run dataset" if "cell_area" in ds.variables and "scene" in ds.attrs else
            "a replay" if "E1" in ds.attrs else None)
    if kind is not None and ds.attrs.get("title") != "vertexpulse tracked tissue":
        raise TissueError(f"{name}: {kind}, not a tracked tissue (write one with 'vertexpulse "
                          "tracks import', or give the tracked tissue a replay was made from)")
    for var in ("time", "position", "cell_vertices", "prescribed"):
        if var not in ds.variables:
            raise TissueError(f"{name}: missing variable {var!r}")
    space = str(ds.attrs.get("space", "sphere"))
    conn = np.asarray(ds["cell_vertices"].values)
    if conn.ndim != 2 or not np.issubdtype(conn.dtype, np.integer):
        raise TissueError(f"{name}: 'cell_vertices' must be a 2-D integer array (cell, "
                          f"max_cell_vertices), got {conn.dtype} {conn.shape}")
    fill = _int_attr(ds, "cell_vertices", "_FillValue", FILL, name)
    start = _int_attr(ds, "cell_vertices", "start_index", 0, name)
    cells = _cycles(conn, fill, start, name, "")
    frame_cells = None
    if "frame_cell_vertices" in ds.variables:
        fconn = np.asarray(ds["frame_cell_vertices"].values)
        if fconn.ndim != 3 or not np.issubdtype(fconn.dtype, np.integer):
            raise TissueError(f"{name}: 'frame_cell_vertices' must be a 3-D integer array "
                              f"(time, cell, max_cell_vertices), got {fconn.dtype} "
                              f"{fconn.shape}")
        ffill = _int_attr(ds, "frame_cell_vertices", "_FillValue", FILL, name)
        fstart = _int_attr(ds, "frame_cell_vertices", "start_index", 0, name)
        frame_cells = [_cycles(fc, ffill, fstart, name, f" at frame {f}")
                       for f, fc in enumerate(fconn)]
    flag = np.asarray(ds["prescribed"].values)
    if not _is_numeric(flag):
        raise TissueError(f"{name}: 'prescribed' must be numbers (0 or 1), got {flag.dtype}")
    position = _numbers(ds, "position", name)
    if position.ndim != 3:
        raise TissueError(f"{name}: 'position' must be (time, vertex, spatial), got shape "
                          f"{position.shape}")
    if flag.shape != position.shape[1:2]:
        raise TissueError(f"{name}: 'prescribed' has shape {flag.shape}, expected "
                          f"{position.shape[1:2]}")
    border = None
    if "border" in ds.variables:
        border = np.flatnonzero(np.asarray(ds["border"].values) != 0)

    def get(v):
        return _numbers(ds, v, name) if v in ds.variables else None

    pulses = {}
    if "pulse_cell" in ds.variables:
        cols = {}
        for k in PULSE_DTYPE.names:
            if f"pulse_{k}" not in ds.variables:
                raise TissueError(f"{name}: pulse table without 'pulse_{k}'")
            cols[k] = np.asarray(ds[f"pulse_{k}"].values)
        table = np.zeros(len(cols["cell"]), dtype=PULSE_DTYPE)
        for k, v in cols.items():
            table[k] = v
        bad = table["cell"][(table["cell"] < 0) | (table["cell"] >= len(cells))]
        if bad.size:
            raise TissueError(f"{name}: pulse on unknown cell {int(bad[0])}")
        pulses["perimeter"] = table
    data_t1 = None
    if "data_t1_frame" in ds.variables:
        frames = np.asarray(ds["data_t1_frame"].values)
        data_t1 = np.zeros(len(frames), dtype=DATA_T1_DTYPE)
        data_t1["frame"] = frames
        for k in _T1_FIELDS:
            v = f"data_t1_{k}"
            if v not in ds.variables or ds[v].shape != (len(frames), 2):
                raise TissueError(f"{name}: data T1 table without a (data_t1, 2) '{v}'")
            data_t1[k] = np.asarray(ds[v].values)
    attrs = {k: v for k, v in ds.attrs.items() if k.startswith("import_")}
    time_units = str(ds.attrs.get("time_units", "h"))
    _check_time_units(ds["time"].attrs.get("units"), time_units, name)
    tracked = validate_tracks(_numbers(ds, "time", name), position, cells,
                           np.flatnonzero(flag != 0), border_cells=border,
                           areas=get("measured_area"), perimeters=get("measured_perimeter"),
                           pulses=pulses, source=str(ds.attrs.get("source", "")),
                           radius_rtol=radius_rtol, where=name, space=space,
                           frame_cells=frame_cells, data_t1=data_t1,
                           length_units=str(ds.attrs.get("length_units", "um")),
                           time_units=time_units,
                           pixel_areas=get("pixel_area"),
                           pixel_perimeters=get("pixel_perimeter"), attrs=attrs)
    _check_stored_radius(ds.attrs.get("radius"), tracked, radius_rtol, name)
    return tracked


def _is_numeric(a: np.ndarray) -> bool:
    return np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.bool_)


def _numbers(ds: xr.Dataset, var: str, where: str) -> np.ndarray:
    """Variable ``var`` as floats; a :class:`TissueError` naming it when it holds no numbers
    (strings, dates)."""
    a = np.asarray(ds[var].values)
    if not _is_numeric(a):
        raise TissueError(f"{where}: {var!r} must hold numbers, got {a.dtype} (e.g. "
                          f"{a.flat[0]!r})" if a.size else f"{where}: {var!r} must hold numbers")
    return a.astype(float)


def _int_attr(ds: xr.Dataset, var: str, key: str, default: int, where: str) -> int:
    """Integer attribute ``key`` of ``var`` (``start_index``, ``_FillValue``), or ``default``."""
    value = ds[var].attrs.get(key, default)
    v = np.asarray(value)
    if v.ndim != 0 or not np.issubdtype(v.dtype, np.integer):
        if not (v.ndim == 0 and np.issubdtype(v.dtype, np.floating) and np.isfinite(v)
                and float(v) == int(v)):
            raise TissueError(f"{where}: attribute {key} of {var!r} must be an integer, got "
                              f"{value!r}")
    return int(v)


#: Spellings of the time units a CF ``"<unit> since <date>"`` may name, by ``time_units``.
_TIME_UNIT_NAMES = {"h": {"h", "hr", "hrs", "hour", "hours"},
                    "min": {"min", "mins", "minute", "minutes"},
                    "s": {"s", "sec", "secs", "second", "seconds"},
                    "d": {"d", "day", "days"}}


def _check_time_units(units, time_units: str, where: str) -> None:
    """A CF calendar time (``units = "hours since 2020-01-01"``) is read as durations in its
    unit, which must be the file's ``time_units``: a mismatch would scale every rate."""
    if not isinstance(units, str) or " since " not in units:
        return
    unit = units.split(" since ")[0].strip().lower()
    names = next((v for k, v in _TIME_UNIT_NAMES.items() if time_units.lower() in v | {k}),
                 {time_units.lower()})
    if unit not in names:
        raise TissueError(f"{where}: 'time' has units {units!r} but the file's time_units "
                          f"attribute is {time_units!r}: store the times in {time_units} (or "
                          f"set time_units to {unit!r})")


def _check_stored_radius(stored, tracked, rtol: float, where: str) -> None:
    """The ``radius`` attribute is informational (the sphere is refitted on reading): a value
    that is not the refitted radius within ``rtol``, or a radius on a planar file, is named in
    a :class:`~vertexpulse.errors.SceneWarning` rather than silently ignored."""
    if stored is None:
        return
    try:
        value = float(stored)
    except (TypeError, ValueError):
        value = float("nan")
    fitted = float(tracked.radius)
    shown = f"{value:g}" if np.isfinite(value) else repr(stored)
    if not np.isfinite(fitted):
        warnings.warn(f"{where}: attribute radius = {shown} is ignored: the tissue is planar "
                      "(space attribute)", SceneWarning, stacklevel=3)
    elif not (np.isfinite(value) and abs(value - fitted) <= rtol * fitted):
        warnings.warn(f"{where}: attribute radius = {shown} is not the sphere the vertices "
                      f"lie on ({fitted:.6g} {tracked.length_units}, refitted on reading): the "
                      "refitted radius is used", SceneWarning, stacklevel=3)
