"""Tracked tissues: vertex trajectories measured on a sphere, and the goodness of fit against them.

A :class:`TrackedTissue` holds tracked vertex positions over time, the cells as vertex cycles
(counter-clockwise seen from outside the sphere, 0-based), which vertices are prescribed (their
trajectories follow the data, interpolated linearly between frames), the fitted sphere radius and,
when available, the measured cell areas and perimeters. It carries no physics: the caller builds
the sphere space (``vertexpulse.space.sphere.Sphere(tracked.radius)``) and the tissue from it.

Two ways in, one validation (:func:`validate_tracks`) behind both:

- :func:`load_killifish` reads the text files of the killifish EVL data set (1-based ids, z stored
  negated, cells stored clockwise); see that directory's README.
- :func:`read_tracks` reads the netCDF tracked-tissue format below, which is what users bring for
  their own tracked tissues; :func:`write_tracks` writes it (atomically).

Tracked-tissue netCDF format
----------------------------
Dimensions ``time`` (F), ``vertex`` (V), ``cell`` (C), ``max_cell_vertices`` (kmax) and ``spatial``
(3, coordinate ``["x", "y", "z"]``). Every variable has ``units`` and ``long_name``.

``time(time)`` : float64, ``units = "h"``
    Frame times, strictly increasing.
``position(time, vertex, spatial)`` : float64, ``units = "um"``
    Vertex positions; the sphere is centred at the origin. At the first frame every vertex of
    every cell must lie on the sphere (within a relative tolerance, default 1e-3, of the mean
    distance from the origin).
``cell_vertices(cell, max_cell_vertices)`` : int32, ``_FillValue = -1``
    UGRID ``face_node_connectivity`` (``start_index = 0``): the vertices of each cell,
    counter-clockwise seen from outside the sphere, padded at the end with -1.
``prescribed(vertex)`` : int8 flag (1 = the vertex follows the data)
``border(cell)`` : int8 flag, optional (1 = border cell; default: cells whose vertices are all
    prescribed)
``measured_area(time, cell)``, ``measured_perimeter(time, cell)`` : float64, optional,
    ``units = "um2"`` / ``"um"``; NaN where a frame has no measurement.
``mesh`` () : int32 UGRID ``mesh_topology`` container naming ``cell_vertices``.
``pulse_cell``, ``pulse_t0``, ``pulse_duration``, ``pulse_on``, ``pulse_amplitude``,
``pulse_fraction`` (pulse) : optional pulse table (cell id, start [h], duration dT [h], on flag,
    C1 [1/h], contracting fraction of dT), the columns of the killifish ``pulsoPer.txt``; read
    back as ``pulses["perimeter"]``.

Global attributes: ``Conventions = "CF-1.10 UGRID-1.0"``, ``radius`` (fitted sphere radius in µm,
informational: it is refitted and checked on reading), ``source`` (free text; ``"killifish"`` for
the data set of :func:`load_killifish`).

Errors
------
Bad data raises :class:`~vertexpulse.errors.TissueError` naming the file (and line for the text
files) and the vertex, cell or frame: a vertex off the sphere, a missing or duplicated frame, ids
that do not match, a clockwise cell, non-finite coordinates.

References
----------
Pérez-Verdugo, Reig, Cerda, Concha & Soto, "Modelling of active contraction pulses in epithelial
cells using the vertex model", J. R. Soc. Interface 19:20210851 (2022), Section V.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse.errors import TissueError, undecodable
from vertexpulse.io.formats import atomic_path
from vertexpulse.mesh.topology import Topology
from vertexpulse.space.sphere import fan_vector_areas, sphere_geometry

__all__ = [
    "TrackedTissue", "load_killifish", "read_pulse_table", "read_tracks", "write_tracks",
    "validate_tracks",
    "goodness_of_fit", "fan_areas_perimeters", "border_cells_from_edges",
    "KILLIFISH_BORDER_CELLS", "KILLIFISH_A_BAR", "KILLIFISH_P_BAR", "KILLIFISH_RADIUS",
    "PULSE_DTYPE",
]

#: Border cells (0-based) listed in the killifish data README.
KILLIFISH_BORDER_CELLS = (0, 1, 2, 3, 4, 5, 6, 9, 10, 16, 18, 26, 27, 34, 35, 45, 46, 52, 55, 58,
                          59, 60, 61, 62, 63, 64, 65, 66, 67)
#: README values: mean area / perimeter of all 68 cells at frame 1, and the sphere radius.
KILLIFISH_A_BAR = 7658.7728
KILLIFISH_P_BAR = 334.5
KILLIFISH_RADIUS = 593.566615
#: Frame spacing of the killifish data [h].
KILLIFISH_DT = 0.2

#: One row of a pulse table (pulsoPer.txt / pulso.txt).
PULSE_DTYPE = np.dtype([("cell", np.int64), ("t0", float), ("duration", float), ("on", bool),
                        ("amplitude", float), ("fraction", float)])

FILL = -1
CONVENTIONS = "CF-1.10 UGRID-1.0"
RADIUS_RTOL = 1e-3

POS_FILE = "pos_time_sindrift_esfera.txt"
CELL_FILE = "celdas_mauricio"
AP_FILE = "APinicial_m_3.txt"
EXP_DIR = "datos_exp_celulas"
PULSE_PER_FILE = "pulsoPer.txt"
PULSE_AREA_FILE = "pulso.txt"


# ================================================================================================
# geometry (vectorised over frames)
# ================================================================================================
def fan_areas_perimeters(positions, cells, *, definition="projected"):
    """Cell areas and perimeters of vertex positions on a sphere, from the sphere space's
    geometry (:func:`~vertexpulse.space.sphere_geometry`, the model's own measure).

    Parameters
    ----------
    positions : ndarray, shape (F, V, 3) or (V, 3)
    cells : list of int arrays
        Vertex cycles; the fan starts at each cell's first vertex.
    definition : {"projected", "fan"}
        ``"projected"`` (the data README's definition, and the sphere space's area ``n . S``):
        the signed area of the fan of triangles ``(v0, v_k, v_{k+1})`` from the cell's first
        vertex, projected on the unit vector ``n`` through the cell's vertex centroid (positive
        for a counter-clockwise cell seen from outside). It reproduces the killifish files of
        frames 2..56 (``K_dat_exp_cel.txt``, K >= 1) to ~2e-9 relative for the inner cells.
        ``"fan"``: the sum of the unsigned areas of that fan's triangles
        (:func:`~vertexpulse.space.fan_vector_areas`), unprojected; this is what the frame-1
        files (``APinicial_m_3.txt``, ``0_dat_exp_cel.txt``) hold, reproduced to ~2e-10
        relative (``"projected"`` is up to 0.36 % below them at frame 1).

    Returns
    -------
    areas, perimeters : ndarray, shape (F, C) (or (C,) for a single frame)
        Perimeters are sums of straight (chord) edge lengths.
    """
    if definition not in ("projected", "fan"):
        raise ValueError(f"definition must be 'projected' or 'fan', got {definition!r}")
    x = np.asarray(positions, dtype=float)
    single = x.ndim == 2
    if single:
        x = x[None]
    topo = Topology.from_cells(x.shape[1], cells)
    starts = topo.cell_offsets[:-1]
    areas = np.empty((x.shape[0], topo.n_cells))
    perimeters = np.empty_like(areas)
    for f, frame in enumerate(x):
        p = frame[topo.corner_vertex]
        # tracked vertices may coincide (killifish frame 19, vertices 1 and 2): the unit edge
        # vectors and derivatives are then undefined, but areas and perimeters are not
        with np.errstate(invalid="ignore", divide="ignore"):
            g = sphere_geometry(p, topo)
        perimeters[f] = g.perimeter
        if definition == "projected":
            areas[f] = g.area
        else:
            areas[f] = np.add.reduceat(np.linalg.norm(fan_vector_areas(p, topo), axis=-1),
                                       starts)
    if single:
        return areas[0], perimeters[0]
    return areas, perimeters


def border_cells_from_edges(cells):
    """Cells that touch the tissue border: cells with a vertex on an edge used by only one cell.

    Returns
    -------
    border_cells : ndarray of int, sorted
    border_vertices : ndarray of int, sorted (the vertices of border edges)
    """
    count: dict = {}
    for cyc in cells:
        cyc = np.asarray(cyc)
        for a, b in zip(cyc, np.roll(cyc, -1)):
            key = (min(a, b), max(a, b))
            count[key] = count.get(key, 0) + 1
    bverts = sorted({v for e, n in count.items() if n == 1 for v in e})
    bset = set(bverts)
    bcells = [c for c, cyc in enumerate(cells) if bset.intersection(np.asarray(cyc).tolist())]
    return np.array(bcells, dtype=np.int64), np.array(bverts, dtype=np.int64)


# ================================================================================================
# the tracked tissue
# ================================================================================================
@dataclass(eq=False)
class TrackedTissue:
    """Tracked vertex trajectories on a sphere (no physics).

    Attributes
    ----------
    times : ndarray, shape (F,)
        Frame times [h], strictly increasing.
    positions : ndarray, shape (F, V, 3)
        Vertex positions [µm], true geometry (z not negated), sphere centred at the origin.
    cells : list of ndarray of int
        0-based vertex cycles, counter-clockwise seen from outside the sphere.
    prescribed : ndarray of int
        Vertices whose trajectories follow the data (the vertices of the border cells).
    border_cells, inner_cells : ndarray of int
    radius : float
        Fitted sphere radius [µm]: the mean distance from the origin of the frame-0 vertices.
    areas, perimeters : ndarray, shape (F, C), or None
        Measured areas [µm²] and perimeters [µm]; NaN at frames without a measurement.
    pulses : dict of str -> structured ndarray (:data:`PULSE_DTYPE`)
        ``"perimeter"`` and ``"area"`` pulse tables when the data carry them.
    source : str
    """

    times: np.ndarray
    positions: np.ndarray
    cells: list
    prescribed: np.ndarray
    border_cells: np.ndarray
    inner_cells: np.ndarray
    radius: float
    areas: np.ndarray | None = None
    perimeters: np.ndarray | None = None
    pulses: dict = field(default_factory=dict)
    source: str = ""

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def n_vertices(self) -> int:
        return self.positions.shape[1]

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    def positions_at(self, t) -> np.ndarray:
        """Vertex positions (V, 3) at time ``t`` [h], linear between frames (exact at frames).

        Raises
        ------
        ValueError
            ``t`` outside ``[times[0], times[-1]]``.
        """
        t = float(t)
        t0, t1 = self.times[0], self.times[-1]
        if not t0 <= t <= t1:
            raise ValueError(f"time {t} h outside the tracked range [{t0}, {t1}] h")
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        if i >= self.n_frames - 1:
            return self.positions[-1].copy()
        w = (t - self.times[i]) / (self.times[i + 1] - self.times[i])
        if w == 0.0:
            return self.positions[i].copy()
        return (1.0 - w) * self.positions[i] + w * self.positions[i + 1]

    def frame_areas(self, *, definition="projected"):
        """Areas and perimeters (F, C) of every frame, see :func:`fan_areas_perimeters`."""
        return fan_areas_perimeters(self.positions, self.cells, definition=definition)

    def cell_vertex_array(self) -> np.ndarray:
        """Cells padded with -1, shape (C, kmax), int32."""
        kmax = max(len(c) for c in self.cells)
        out = np.full((self.n_cells, kmax), FILL, dtype=np.int32)
        for c, cyc in enumerate(self.cells):
            out[c, :len(cyc)] = cyc
        return out


# ================================================================================================
# validation (shared by the loader and the netCDF reader)
# ================================================================================================
def validate_tracks(times, positions, cells, prescribed, *, border_cells=None, areas=None,
                    perimeters=None, pulses=None, source="", radius_rtol=RADIUS_RTOL,
                    where="") -> TrackedTissue:
    """Validate tracked data and build a :class:`TrackedTissue`.

    Parameters
    ----------
    times : array (F,); positions : array (F, V, 3); cells : list of int sequences (0-based,
    counter-clockwise seen from outside); prescribed : int array of vertex ids
    border_cells : int array or None
        Default: the cells whose vertices are all prescribed.
    radius_rtol : float
        Every frame-0 vertex of a cell must lie within ``radius_rtol * R`` of R, the median
        distance from the origin (the fitted radius returned is the mean).
    where : str
        Prefix of error messages (a file name).

    Raises
    ------
    TissueError
        Naming the frame, vertex or cell at fault.
    """
    pre = f"{where}: " if where else ""

    def fail(msg):
        raise TissueError(pre + msg)

    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if times.ndim != 1 or len(times) < 1:
        fail(f"time must be 1-D with at least one frame, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        fail(f"time of frame {int(np.flatnonzero(~np.isfinite(times))[0])} is not finite")
    if np.any(np.diff(times) <= 0):
        f = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        fail(f"times must increase strictly: frame {f} at {times[f]} h follows {times[f - 1]} h")
    if positions.ndim != 3 or positions.shape[0] != len(times) or positions.shape[2] != 3:
        fail(f"position must have shape (time={len(times)}, vertex, 3), got {positions.shape}")
    n_f, n_v, _ = positions.shape
    bad = ~np.isfinite(positions).all(axis=2)
    if bad.any():
        f, v = (int(i) for i in np.argwhere(bad)[0])
        fail(f"vertex {v} has a non-finite coordinate at frame {f}: {positions[f, v].tolist()}")
    cells = [np.asarray(c, dtype=np.int64).ravel() for c in cells]
    if not cells:
        fail("no cells")
    for c, cyc in enumerate(cells):
        if len(cyc) < 3:
            fail(f"cell {c} has {len(cyc)} vertices, needs at least 3")
        out = cyc[(cyc < 0) | (cyc >= n_v)]
        if out.size:
            fail(f"cell {c} refers to unknown vertex {int(out[0])} (vertices are 0..{n_v - 1})")
        if len(np.unique(cyc)) != len(cyc):
            u, k = np.unique(cyc, return_counts=True)
            fail(f"cell {c} lists vertex {int(u[k > 1][0])} more than once")
    used = np.unique(np.concatenate(cells))
    r0 = np.linalg.norm(positions[0], axis=1)
    # outliers are judged against the median (one bad vertex must not shift the reference);
    # the fitted radius is the mean of the frame-0 distances
    ref = float(np.median(r0[used]))
    if not ref > 0:
        fail("the vertices of frame 0 are all at the origin: no sphere")
    off = np.abs(r0 - ref) > radius_rtol * ref
    radius = float(r0[used].mean())
    for c, cyc in enumerate(cells):
        if off[cyc].any():
            v = int(cyc[off[cyc]][0])
            fail(f"cell {c}: vertex {v} is not on the sphere at frame 0 (|r| = {r0[v]:.6g} um, "
                 f"sphere radius {ref:.6g} um, tolerance {radius_rtol:g} relative)")
    signed, _ = fan_areas_perimeters(positions[0], cells, definition="projected")
    cw = np.flatnonzero(~(signed > 0))
    if cw.size:
        fail(f"cell {int(cw[0])} is not counter-clockwise seen from outside the sphere at frame 0 "
             f"(projected area {signed[cw[0]]:.6g}); clockwise cells: {cw.tolist()}")
    prescribed = np.unique(np.asarray(prescribed, dtype=np.int64).ravel())
    bad_p = prescribed[(prescribed < 0) | (prescribed >= n_v)]
    if bad_p.size:
        fail(f"prescribed vertex {int(bad_p[0])} out of range 0..{n_v - 1}")
    pset = np.zeros(n_v, dtype=bool)
    pset[prescribed] = True
    if border_cells is None:
        border_cells = [c for c, cyc in enumerate(cells) if pset[cyc].all()]
    border_cells = np.unique(np.asarray(border_cells, dtype=np.int64).ravel())
    bad_b = border_cells[(border_cells < 0) | (border_cells >= len(cells))]
    if bad_b.size:
        fail(f"border cell {int(bad_b[0])} out of range 0..{len(cells) - 1}")
    inner = np.setdiff1d(np.arange(len(cells)), border_cells)
    for name, arr in (("measured_area", areas), ("measured_perimeter", perimeters)):
        if arr is None:
            continue
        arr = np.asarray(arr, dtype=float)
        if arr.shape != (n_f, len(cells)):
            fail(f"{name} must have shape (time={n_f}, cell={len(cells)}), got {arr.shape}")
        if np.isinf(arr).any():
            f, c = (int(i) for i in np.argwhere(np.isinf(arr))[0])
            fail(f"{name} of cell {c} at frame {f} is infinite")
    return TrackedTissue(
        times=times, positions=positions, cells=cells, prescribed=prescribed,
        border_cells=border_cells, inner_cells=inner, radius=radius,
        areas=None if areas is None else np.asarray(areas, dtype=float),
        perimeters=None if perimeters is None else np.asarray(perimeters, dtype=float),
        pulses=dict(pulses or {}), source=source)


# ================================================================================================
# the killifish text files
# ================================================================================================
def _read_rows(path: Path, ncols: int, int_cols=()):
    """Parse a whitespace table -> (float array (N, ncols), 1-based line numbers (N,))."""
    if not path.is_file():
        raise TissueError(f"{path}: missing file")
    rows, lines = [], []
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TissueError(undecodable(path, exc)) from None
    for lineno, line in enumerate(io.StringIO(text, newline=None), 1):   # as a text file
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != ncols:
            raise TissueError(f"{path} line {lineno}: expected {ncols} columns, got "
                              f"{len(parts)}: {line.strip()!r}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise TissueError(f"{path} line {lineno}: not a number in {line.strip()!r}") \
                from None
        for k in int_cols:
            if not (np.isfinite(vals[k]) and vals[k] == int(vals[k])):
                raise TissueError(f"{path} line {lineno}: column {k + 1} must be an integer "
                                  f"id, got {parts[k]!r}")
        rows.append(vals)
        lines.append(lineno)
    if not rows:
        raise TissueError(f"{path}: no data rows")
    return np.array(rows, dtype=float), np.array(lines)


def _read_positions(path: Path):
    data, lines = _read_rows(path, 5, int_cols=(0, 1))
    vid, frame = data[:, 0].astype(np.int64), data[:, 1].astype(np.int64)
    bad = np.flatnonzero(~np.isfinite(data[:, 2:]).all(axis=1))
    if bad.size:
        i = bad[0]
        raise TissueError(f"{path} line {lines[i]}: vertex {vid[i]} frame {frame[i]} has a "
                          f"non-finite coordinate {data[i, 2:].tolist()}")
    for name, ids in (("vertex id", vid), ("frame", frame)):
        if ids.min() < 1:
            i = int(np.argmin(ids))
            raise TissueError(f"{path} line {lines[i]}: {name} {ids[i]} < 1 (ids are 1-based)")
    n_v, n_f = int(vid.max()), int(frame.max())
    missing_v = np.setdiff1d(np.arange(1, n_v + 1), vid)
    if missing_v.size:
        raise TissueError(f"{path}: vertex ids are not 1..{n_v}: vertex {missing_v[0]} is missing")
    pos = np.full((n_f, n_v, 3), np.nan)
    seen = np.zeros((n_f, n_v), dtype=np.int64)
    key = (frame - 1) * n_v + (vid - 1)
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(np.diff(key[order]) == 0)
    if dup.size:
        i, j = order[dup[0]], order[dup[0] + 1]
        raise TissueError(f"{path} line {lines[j]}: duplicate row for vertex {vid[j]} frame "
                          f"{frame[j]} (first at line {lines[i]})")
    seen[frame - 1, vid - 1] = 1
    pos[frame - 1, vid - 1] = data[:, 2:]
    if not seen.all():
        f, v = (int(i) for i in np.argwhere(seen == 0)[0])
        raise TissueError(f"{path}: vertex {v + 1} has no row for frame {f + 1} (frames 1..{n_f})")
    pos[..., 2] *= -1.0  # the file stores -z
    return pos, lines[order].reshape(n_f, n_v)


def _read_cells(path: Path, n_v: int):
    data, lines = _read_rows(path, 2, int_cols=(0, 1))
    cid, vid = data[:, 0].astype(np.int64), data[:, 1].astype(np.int64)
    bad = np.flatnonzero((vid < 1) | (vid > n_v))
    if bad.size:
        i = bad[0]
        raise TissueError(f"{path} line {lines[i]}: cell {cid[i]} refers to unknown vertex id "
                          f"{vid[i]} (vertex ids are 1..{n_v})")
    if cid.min() < 1:
        i = int(np.argmin(cid))
        raise TissueError(f"{path} line {lines[i]}: cell id {cid[i]} < 1 (ids are 1-based)")
    n_c = int(cid.max())
    starts = np.flatnonzero(np.r_[True, cid[1:] != cid[:-1]])
    block_ids = cid[starts]
    if len(np.unique(block_ids)) != len(block_ids):
        u, k = np.unique(block_ids, return_counts=True)
        c = int(u[k > 1][0])
        i = starts[block_ids == c][1]
        raise TissueError(f"{path} line {lines[i]}: the rows of cell {c} are not contiguous")
    missing = np.setdiff1d(np.arange(1, n_c + 1), block_ids)
    if missing.size:
        raise TissueError(f"{path}: cell ids are not 1..{n_c}: cell {missing[0]} is missing")
    cells, cell_lines = [None] * n_c, [None] * n_c
    for s, e in zip(starts, np.r_[starts[1:], len(cid)]):
        c = cid[s] - 1
        cyc = vid[s:e] - 1
        u, k = np.unique(cyc, return_counts=True)
        if (k > 1).any():
            j = s + int(np.flatnonzero(cyc == u[k > 1][0])[1])
            raise TissueError(f"{path} line {lines[j]}: duplicate row: cell {cid[s]} lists vertex "
                              f"{vid[j]} twice")
        # stored clockwise (z negated): reverse, keeping the stored first vertex first
        cells[c] = np.roll(cyc[::-1], 1)
        cell_lines[c] = lines[s:e]
    return cells, cell_lines


def _read_cell_table(path: Path, ncols: int, n_c: int):
    data, lines = _read_rows(path, ncols, int_cols=(0,))
    cid = data[:, 0].astype(np.int64)
    bad = np.flatnonzero((cid < 0) | (cid >= n_c))
    if bad.size:
        i = bad[0]
        raise TissueError(f"{path} line {lines[i]}: unknown cell id {cid[i]} (0-based ids "
                          f"0..{n_c - 1})")
    order = np.argsort(cid, kind="stable")
    dup = np.flatnonzero(np.diff(cid[order]) == 0)
    if dup.size:
        j = order[dup[0] + 1]
        raise TissueError(f"{path} line {lines[j]}: duplicate row for cell {cid[j]}")
    if len(cid) != n_c:
        missing = np.setdiff1d(np.arange(n_c), cid)
        raise TissueError(f"{path}: cell {missing[0]} has no row ({len(cid)} rows, {n_c} cells)")
    out = np.empty((n_c, ncols - 1))
    out[cid] = data[:, 1:]
    # area and perimeter must be finite (the centre columns of the K files hold NaN for cell 66)
    bad = np.flatnonzero(~np.isfinite(out[:, :2]).all(axis=1))
    if bad.size:
        i = int(np.flatnonzero(cid == bad[0])[0])
        raise TissueError(f"{path} line {lines[i]}: cell {bad[0]} has a non-finite area or "
                          "perimeter")
    return out


def _read_pulses(path: Path, n_c: int):
    data, lines = _read_rows(path, 6, int_cols=(0, 3))
    out = np.zeros(len(data), dtype=PULSE_DTYPE)
    for i, row in enumerate(data):
        if not 0 <= row[0] < n_c:
            raise TissueError(f"{path} line {lines[i]}: unknown cell id {int(row[0])} (0-based "
                              f"ids 0..{n_c - 1})")
        if row[3] not in (0, 1):
            raise TissueError(f"{path} line {lines[i]}: on/off must be 0 or 1, got {row[3]:g}")
        if not np.isfinite(row).all() or row[2] <= 0:
            raise TissueError(f"{path} line {lines[i]}: cell {int(row[0])}: non-finite value or "
                              f"duration <= 0")
        out[i] = (int(row[0]), row[1], row[2], bool(row[3]), row[4], row[5])
    return out


def read_pulse_table(path, n_cells: int) -> np.ndarray:
    """A pulse table in the killifish text format (one pulse per line: cell id (0-based),
    t0 [h], dT [h], on (1) / off (0), C1 [1/h], fraction of dT contracting), as a structured
    array of :data:`PULSE_DTYPE`.

    Raises
    ------
    TissueError
        Naming the file and line: a missing file, a malformed row, an unknown cell.
    """
    return _read_pulses(Path(path), int(n_cells))


def load_killifish(path, *, radius_rtol=RADIUS_RTOL, dt=KILLIFISH_DT) -> TrackedTissue:
    """Load the killifish EVL tracks (README in that directory) into a :class:`TrackedTissue`.

    Parameters
    ----------
    path : str or os.PathLike
        The data directory (``pos_time_sindrift_esfera.txt``, ``celdas_mauricio``,
        ``APinicial_m_3.txt``, ``datos_exp_celulas/K_dat_exp_cel.txt``, ``pulsoPer.txt``,
        ``pulso.txt``).
    radius_rtol : float
        Tolerance of the frame-1 sphere check.
    dt : float
        Frame spacing [h]; frame k (1-based) is at ``(k - 1) * dt``.

    Returns
    -------
    TrackedTissue
        z un-negated, cells counter-clockwise (stored order reversed, stored first vertex kept
        first), the README's 29 border cells (checked against the mesh border, see Notes),
        prescribed = their vertices, measured areas and
        perimeters at frames K+1 (NaN elsewhere), both pulse tables.

    Notes
    -----
    Border cells: the README lists 29. Derived from the mesh (cells with a vertex on an edge used
    by only one cell) the data give 26 of them; cells 60, 62 and 63 have no border edge. The
    README's 29 are used (they are what the paper prescribes), and loading fails if the derived
    border cells are not all among them.

    Raises
    ------
    TissueError
        Naming the file, the line and the id: a missing file, a missing or duplicated row, a cell
        referring to an unknown vertex, ids that are not 1..V, a vertex off the sphere at frame 1,
        a non-finite coordinate.
    """
    root = Path(path)
    if not root.is_dir():
        raise TissueError(f"{root}: missing killifish data directory")
    pos_path = root / POS_FILE
    positions, pos_lines = _read_positions(pos_path)
    n_f, n_v, _ = positions.shape
    cells, cell_lines = _read_cells(root / CELL_FILE, n_v)
    n_c = len(cells)
    # the sphere check, with file lines (validate_tracks repeats it with 0-based ids)
    r0 = np.linalg.norm(positions[0], axis=1)
    used = np.unique(np.concatenate(cells))
    radius = np.median(r0[used])
    for c, cyc in enumerate(cells):
        off = np.abs(r0[cyc] - radius) > radius_rtol * radius
        if off.any():
            k = int(np.flatnonzero(off)[0])
            v = int(cyc[k])
            raise TissueError(
                f"{pos_path} line {pos_lines[0, v]}: vertex {v + 1} (cell {c + 1}, "
                f"{root / CELL_FILE} line {cell_lines[c][k]}) is not on the sphere at frame 1: "
                f"|r| = {r0[v]:.6g} um, sphere radius {radius:.6g} um "
                f"(tolerance {radius_rtol:g} relative)")
    # The mesh border (cells with a vertex on an edge of one cell) gives 26 of the README's 29
    # cells; 60, 62 and 63 have every edge shared with two cells, yet the paper prescribes them.
    # The README's list is used; the derived border must lie inside it.
    derived, _ = border_cells_from_edges(cells)
    border = np.array(KILLIFISH_BORDER_CELLS, dtype=np.int64)
    if border.max() >= n_c or not np.isin(derived, border).all():
        outside = derived[~np.isin(derived, border)].tolist()
        raise TissueError(
            f"{root / CELL_FILE}: cells {outside} touch the mesh border but are not among the "
            f"README's 29 border cells ({list(KILLIFISH_BORDER_CELLS)}); derived border cells: "
            f"{derived.tolist()}")
    prescribed = np.unique(np.concatenate([cells[c] for c in border]))
    areas = np.full((n_f, n_c), np.nan)
    perims = np.full((n_f, n_c), np.nan)
    ap = _read_cell_table(root / AP_FILE, 3, n_c)
    exp_dir = root / EXP_DIR
    if not exp_dir.is_dir():
        raise TissueError(f"{exp_dir}: missing directory")
    ks = sorted(int(p.name.split("_")[0]) for p in exp_dir.glob("*_dat_exp_cel.txt")
                if p.name.split("_")[0].isdigit())
    if not ks:
        raise TissueError(f"{exp_dir}: no K_dat_exp_cel.txt files")
    missing_k = np.setdiff1d(np.arange(ks[-1] + 1), ks)
    if missing_k.size:
        raise TissueError(f"{exp_dir / f'{missing_k[0]}_dat_exp_cel.txt'}: missing file (frame "
                          f"{missing_k[0] + 1}; files 0..{ks[-1]} expected)")
    if ks[-1] + 1 > n_f:
        raise TissueError(f"{exp_dir}: measurements up to frame {ks[-1] + 1} but the tracks have "
                          f"{n_f} frames")
    for k in ks:
        tab = _read_cell_table(exp_dir / f"{k}_dat_exp_cel.txt", 5, n_c)
        areas[k], perims[k] = tab[:, 0], tab[:, 1]
    if not (np.allclose(areas[0], ap[:, 0], rtol=1e-9, atol=0)
            and np.allclose(perims[0], ap[:, 1], rtol=1e-9, atol=0)):
        c = int(np.argmax(np.abs(areas[0] - ap[:, 0]) + np.abs(perims[0] - ap[:, 1])))
        raise TissueError(f"{root / AP_FILE}: cell {c}: frame-1 area/perimeter "
                          f"{ap[c].tolist()} differ from {exp_dir / '0_dat_exp_cel.txt'} "
                          f"({[areas[0, c], perims[0, c]]})")
    pulses = {"perimeter": _read_pulses(root / PULSE_PER_FILE, n_c),
              "area": _read_pulses(root / PULSE_AREA_FILE, n_c)}
    times = np.arange(n_f) * float(dt)
    return validate_tracks(times, positions, cells, prescribed, border_cells=border, areas=areas,
                           perimeters=perims, pulses=pulses, source="killifish",
                           radius_rtol=radius_rtol, where=os.fspath(root))


# ================================================================================================
# netCDF
# ================================================================================================
def tracks_dataset(tracked: TrackedTissue) -> xr.Dataset:
    """The tracked tissue as an :class:`xarray.Dataset` in the format of the module docstring."""
    n_v = tracked.n_vertices
    flag = np.zeros(n_v, dtype=np.int8)
    flag[tracked.prescribed] = 1
    border = np.zeros(tracked.n_cells, dtype=np.int8)
    border[tracked.border_cells] = 1
    flag_attrs = {"flag_values": np.array([0, 1], dtype=np.int8), "units": "1"}
    data_vars = {
        "mesh": ((), np.int32(0), {
            "cf_role": "mesh_topology", "long_name": "topology of the tracked tissue on a sphere",
            "topology_dimension": np.int32(2), "face_node_connectivity": "cell_vertices",
            "node_dimension": "vertex", "face_dimension": "cell", "start_index": np.int32(0),
            "units": "1"}),
        "position": (("time", "vertex", "spatial"), np.asarray(tracked.positions, float), {
            "long_name": "tracked vertex position (sphere centred at the origin)",
            "units": "um"}),
        "cell_vertices": (("cell", "max_cell_vertices"), tracked.cell_vertex_array(), {
            "cf_role": "face_node_connectivity", "start_index": np.int32(0),
            "_FillValue": np.int32(FILL), "units": "1",
            "long_name": "vertices of each cell, counter-clockwise seen from outside the sphere"}),
        "prescribed": ("vertex", flag, {**flag_attrs, "flag_meanings": "free prescribed",
                                        "mesh": "mesh", "location": "node",
                                        "long_name": "whether the vertex trajectory follows "
                                                     "the data"}),
        "border": ("cell", border, {**flag_attrs, "flag_meanings": "inner border",
                                    "mesh": "mesh", "location": "face",
                                    "long_name": "whether the cell is a border cell"}),
    }
    if tracked.areas is not None:
        data_vars["measured_area"] = (("time", "cell"), np.asarray(tracked.areas, float), {
            "long_name": "measured cell area", "units": "um2", "mesh": "mesh",
            "location": "face"})
    if tracked.perimeters is not None:
        data_vars["measured_perimeter"] = (("time", "cell"), np.asarray(tracked.perimeters, float),
                                           {"long_name": "measured cell perimeter", "units": "um",
                                            "mesh": "mesh", "location": "face"})
    table = tracked.pulses.get("perimeter")
    if table is not None and len(table):
        for name, unit, long in (("cell", "1", "cell of the pulse"), ("t0", "h", "pulse start"),
                                 ("duration", "h", "pulse duration dT"),
                                 ("on", "1", "pulse switched on"),
                                 ("amplitude", "1/h", "pulse amplitude C1"),
                                 ("fraction", "1", "contracting fraction of dT")):
            vals = np.asarray(table[name])
            vals = vals.astype(np.int8) if name == "on" else vals
            data_vars[f"pulse_{name}"] = ("pulse", vals, {"units": unit, "long_name": long})
    ds = xr.Dataset(data_vars, coords={
        "time": ("time", np.asarray(tracked.times, float),
                 {"long_name": "time of the tracked frame", "units": "h"}),
        "spatial": ("spatial", ["x", "y", "z"], {"long_name": "spatial component", "units": "1"})})
    for name in ("position", "time"):
        ds[name].encoding["_FillValue"] = None
    ds.attrs.update({"Conventions": CONVENTIONS, "radius": float(tracked.radius),
                     "radius_units": "um", "source": tracked.source,
                     "title": "vertexpulse tracked tissue"})
    return ds


def write_tracks(tracked: TrackedTissue, path) -> Path:
    """Validate and write a tracked tissue, atomically, as netCDF4 (format: module docstring).

    The perimeter pulse table (``pulses["perimeter"]``), if any, is written with it.
    """
    validate_tracks(tracked.times, tracked.positions, tracked.cells, tracked.prescribed,
                    border_cells=tracked.border_cells, areas=tracked.areas,
                    perimeters=tracked.perimeters)
    ds = tracks_dataset(tracked)
    path = Path(path)
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, mode="w", engine="netcdf4", format="NETCDF4")
    return path


def read_tracks(path, *, radius_rtol=RADIUS_RTOL) -> TrackedTissue:
    """Read and validate a tracked-tissue netCDF file (format: module docstring).

    Raises
    ------
    TissueError
        ``"<path>: <problem>"``: not netCDF, a missing variable, or data that
        :func:`validate_tracks` rejects.
    """
    name = os.fspath(path)
    if not Path(path).is_file():
        raise TissueError(f"{name}: missing file")
    try:
        ds = xr.open_dataset(path, engine="netcdf4", mask_and_scale=False)
    except (OSError, ValueError) as err:
        raise TissueError(f"{name}: not a readable netCDF file ({err})") from err
    with ds:
        ds = ds.load()
    for var in ("time", "position", "cell_vertices", "prescribed"):
        if var not in ds.variables:
            raise TissueError(f"{name}: missing variable {var!r}")
    conn = np.asarray(ds["cell_vertices"].values)
    if conn.ndim != 2 or not np.issubdtype(conn.dtype, np.integer):
        raise TissueError(f"{name}: 'cell_vertices' must be a 2-D integer array (cell, "
                          f"max_cell_vertices), got {conn.dtype} {conn.shape}")
    fill = int(ds["cell_vertices"].attrs.get("_FillValue", FILL))
    start = int(ds["cell_vertices"].attrs.get("start_index", 0))
    valid = conn != fill
    gap = ~valid[:, :-1] & valid[:, 1:]
    if gap.any():
        c = int(np.flatnonzero(gap.any(axis=1))[0])
        raise TissueError(f"{name}: cell {c}: 'cell_vertices' has fill values before its last "
                          "vertex")
    cells = [row[ok].astype(np.int64) - start for row, ok in zip(conn, valid)]
    flag = np.asarray(ds["prescribed"].values)
    position = np.asarray(ds["position"].values, dtype=float)
    if flag.shape != position.shape[1:2]:
        raise TissueError(f"{name}: 'prescribed' has shape {flag.shape}, expected "
                          f"{position.shape[1:2]}")
    border = None
    if "border" in ds.variables:
        border = np.flatnonzero(np.asarray(ds["border"].values) != 0)

    def get(v):
        return np.asarray(ds[v].values, dtype=float) if v in ds.variables else None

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

    return validate_tracks(np.asarray(ds["time"].values, dtype=float), position, cells,
                           np.flatnonzero(flag != 0), border_cells=border,
                           areas=get("measured_area"), perimeters=get("measured_perimeter"),
                           pulses=pulses,
                           source=str(ds.attrs.get("source", "")), radius_rtol=radius_rtol,
                           where=name)


# ================================================================================================
# goodness of fit
# ================================================================================================
def goodness_of_fit(sim_areas, sim_perimeters, tracked: TrackedTissue, frames=range(1, 56),
                    cells=None, *, check_reference=None):
    """The paper's goodness of fit E1 (areas) and E2 (perimeters).

    Parameters
    ----------
    sim_areas, sim_perimeters : ndarray, shape (F_sim, C)
        Simulated areas/perimeters at the tracked frames: row ``k - 1`` is frame ``k`` (1-based),
        as in ``tracked.areas``.
    tracked : TrackedTissue
        With measured ``areas`` and ``perimeters``.
    frames : iterable of int
        1-based frames (the paper: 1..55).
    cells : iterable of int or None
        Default ``tracked.inner_cells`` (the 39 inner cells).
    check_reference : bool or None
        Check Ā, P̄ against the README's 7658.7728 µm² and 334.5 µm (default: when
        ``tracked.source == "killifish"``).

    Returns
    -------
    E1, E2 : float

    Notes
    -----
    E1 = Σ_{frames} Σ_{cells} (A_sim − A_exp)² / (N_f · N_c · Ā²), Ā the mean measured area of
    all cells at frame 1; E2 the same with perimeters and P̄.
    """
    if tracked.areas is None or tracked.perimeters is None:
        raise ValueError("the tracked tissue carries no measured areas/perimeters")
    f_idx = np.asarray(list(frames), dtype=np.int64) - 1
    c_idx = np.asarray(tracked.inner_cells if cells is None else list(cells), dtype=np.int64)
    a_bar = float(np.mean(tracked.areas[0]))
    p_bar = float(np.mean(tracked.perimeters[0]))
    if check_reference is None:
        check_reference = tracked.source == "killifish"
    if check_reference and not (abs(a_bar / KILLIFISH_A_BAR - 1) < 1e-6
                                and abs(p_bar / KILLIFISH_P_BAR - 1) < 1e-4):
        raise ValueError(f"mean frame-1 area {a_bar} / perimeter {p_bar} differ from the README's "
                         f"{KILLIFISH_A_BAR} / {KILLIFISH_P_BAR}")
    out = []
    for sim, exp, bar in ((sim_areas, tracked.areas, a_bar),
                          (sim_perimeters, tracked.perimeters, p_bar)):
        sim = np.asarray(sim, dtype=float)
        if sim.ndim != 2 or sim.shape[1] != tracked.n_cells or sim.shape[0] <= f_idx.max():
            raise ValueError(f"simulated values must have shape (>= {f_idx.max() + 1}, "
                             f"{tracked.n_cells}), got {sim.shape}")
        d = sim[np.ix_(f_idx, c_idx)] - exp[np.ix_(f_idx, c_idx)]
        if not np.isfinite(d).all():
            raise ValueError("no measurement (NaN) at some requested frame/cell")
        out.append(float(np.sum(d * d) / (len(f_idx) * len(c_idx) * bar * bar)))
    return out[0], out[1]
