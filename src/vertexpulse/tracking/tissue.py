"""Tracked tissues: vertex trajectories measured on a plane or a sphere, a topology per frame,
and the goodness of fit against them.

A :class:`TrackedTissue` holds tracked vertex positions over time, the cells as vertex cycles
(0-based, counter-clockwise: seen from outside the sphere, or with a positive shoelace area in
``(x, y)`` on the plane), which vertices are prescribed (their trajectories follow the data) and
which cells are border cells, and, when available, the measured cell areas and perimeters. Cells
keep their ids over the whole movie and vertices keep theirs; a vertex may exist at some frames
only (its positions are NaN elsewhere), and every frame may have its own cycles
(``frame_cells``): a T1 seen in the data between two frames changes the cycles of four cells and
replaces two vertices by two others. It carries no physics: the caller builds the space (a
``Plane`` or ``Sphere(tracked.radius)``) and the tissue from it.

Units are the data's: ``length_units`` (``"um"`` for physical data, ``"px"`` for an image whose
pixel size was not given) and ``time_units`` (``"h"``, or ``"frame"`` when the frame interval was
not given). Every rate of a model of these data is per ``time_units``.

:func:`validate_tracks` is the one validation behind every way in (the killifish loader of
:mod:`vertexpulse.paper.tracks`, the netCDF reader of :mod:`vertexpulse.tracking.format`, the
importer of segmented movies of :mod:`vertexpulse.tracking.movie`).

References
----------
Pérez-Verdugo, Reig, Cerda, Concha & Soto, "Modelling of active contraction pulses in epithelial
cells using the vertex model", J. R. Soc. Interface 19:20210851 (2022), Section V.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vertexpulse.errors import TissueError
from vertexpulse.mesh.topology import Topology
from vertexpulse.space.polygon import polygon_geometry
from vertexpulse.space.sphere import fan_vector_areas, sphere_geometry
from vertexpulse.tissue.validation import check_no_overlap, check_simple

__all__ = [
    "TrackedTissue", "validate_tracks", "goodness_of_fit", "fan_areas_perimeters",
    "polygon_areas_perimeters", "frame_areas_perimeters", "border_cells_from_edges",
    "PULSE_DTYPE", "DATA_T1_DTYPE", "SPACES", "FILL", "RADIUS_RTOL",
]

#: One row of a pulse table (the killifish ``pulsoPer.txt`` / ``pulso.txt`` columns).
PULSE_DTYPE = np.dtype([("cell", np.int64), ("t0", float), ("duration", float), ("on", bool),
                        ("amplitude", float), ("fraction", float)])
#: One T1 seen in the data: at ``frame`` (the later of the two frames) cells ``lost`` stop being
#: neighbours and cells ``gained`` become neighbours; vertices ``vertices_lost`` vanish and
#: ``vertices_gained`` appear.
DATA_T1_DTYPE = np.dtype([("frame", np.int64), ("lost", np.int64, (2,)),
                          ("gained", np.int64, (2,)), ("vertices_lost", np.int64, (2,)),
                          ("vertices_gained", np.int64, (2,))])
#: The spaces a tracked tissue may live in.
SPACES = ("sphere", "plane")
FILL = -1
RADIUS_RTOL = 1e-3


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


def polygon_areas_perimeters(positions, cells):
    """Shoelace areas and straight-edge perimeters of planar polygons, from the plane space's
    geometry (:func:`~vertexpulse.space.polygon.polygon_geometry`, the model's own measure).

    Parameters
    ----------
    positions : ndarray, shape (F, V, 2) or (V, 2)
    cells : list of int arrays
        Vertex cycles.

    Returns
    -------
    areas, perimeters : ndarray, shape (F, C) (or (C,) for a single frame)
        Signed areas (positive for a counter-clockwise cycle in ``(x, y)``).

    Notes
    -----
    ``A = 1/2 sum_i (p_i - p_0) x (p_{i+1} - p_0)``, ``P = sum_i |p_{i+1} - p_i|`` (paper
    Sec. II).
    """
    x = np.asarray(positions, dtype=float)
    single = x.ndim == 2
    if single:
        x = x[None]
    topo = Topology.from_cells(x.shape[1], cells)
    areas = np.empty((x.shape[0], topo.n_cells))
    perimeters = np.empty_like(areas)
    for f, frame in enumerate(x):
        with np.errstate(invalid="ignore", divide="ignore"):
            g = polygon_geometry(frame[topo.corner_vertex], topo)
        areas[f], perimeters[f] = g.area, g.perimeter
    if single:
        return areas[0], perimeters[0]
    return areas, perimeters


def frame_areas_perimeters(positions, frame_cells, space: str):
    """Areas and perimeters (F, C) of every frame on that frame's own cycles.

    Parameters
    ----------
    positions : ndarray, shape (F, V, 3) (sphere) or (F, V, 2) (plane)
        NaN allowed for vertices that no cycle of the frame uses.
    frame_cells : list of F lists of C int arrays
    space : {"sphere", "plane"}
        The sphere's projected fan (:func:`fan_areas_perimeters`) or the shoelace polygon
        (:func:`polygon_areas_perimeters`).

    Returns
    -------
    areas, perimeters : ndarray, shape (F, C)
    """
    x = np.asarray(positions, dtype=float)
    n_f = x.shape[0]
    n_c = len(frame_cells[0])
    areas = np.empty((n_f, n_c))
    perims = np.empty_like(areas)
    measure = fan_areas_perimeters if space == "sphere" else polygon_areas_perimeters
    groups: dict = {}
    for f, cyc in enumerate(frame_cells):
        groups.setdefault(tuple(tuple(int(v) for v in c) for c in cyc), []).append(f)
    for key, frames in groups.items():
        cells = [np.asarray(c, dtype=np.int64) for c in key]
        areas[frames], perims[frames] = measure(x[frames], cells)
    return areas, perims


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
    """Tracked vertex trajectories on a plane or a sphere (no physics).

    Attributes
    ----------
    times : ndarray, shape (F,)
        Frame times [``time_units``], strictly increasing.
    positions : ndarray, shape (F, V, 3) (sphere) or (F, V, 2) (plane)
        Vertex positions [``length_units``], true geometry (sphere centred at the origin); NaN
        at frames where the vertex does not exist.
    cells : list of ndarray of int
        The first frame's vertex cycles (0-based, counter-clockwise).
    prescribed : ndarray of int
        Vertices whose trajectories follow the data (the vertices of the border cells).
    border_cells, inner_cells : ndarray of int
    radius : float
        Fitted sphere radius [``length_units``] (mean distance from the origin of the frame-0
        vertices); NaN on the plane.
    areas, perimeters : ndarray, shape (F, C), or None
        Measured areas and perimeters; NaN at frames without a measurement.
    pulses : dict of str -> structured ndarray (:data:`PULSE_DTYPE`)
        ``"perimeter"`` and ``"area"`` pulse tables when the data carry them.
    source : str
    space : {"sphere", "plane"}
    frame_cells : list of F lists of C int arrays, or None
        Each frame's cycles; None: ``cells`` at every frame (one topology).
    data_t1 : structured ndarray (:data:`DATA_T1_DTYPE`)
        The T1s seen in the data (between consecutive frames).
    length_units, time_units : str
    pixel_areas, pixel_perimeters : ndarray, shape (F, C), or None
        Of an imported movie: each cell's area (pixel count) and perimeter measured on the
        pixels, in ``length_units``; ``areas``/``perimeters`` are then the polygon's.
    attrs : dict
        Free metadata kept in the file (e.g. the importer's settings).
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
    space: str = "sphere"
    frame_cells: list | None = None
    data_t1: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=DATA_T1_DTYPE))
    length_units: str = "um"
    time_units: str = "h"
    pixel_areas: np.ndarray | None = None
    pixel_perimeters: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def n_vertices(self) -> int:
        return self.positions.shape[1]

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @property
    def dim(self) -> int:
        """2 on the plane, 3 on the sphere."""
        return self.positions.shape[2]

    def cells_at(self, frame: int) -> list:
        """The vertex cycles of ``frame`` (0-based index)."""
        if self.frame_cells is None:
            return self.cells
        return self.frame_cells[int(frame)]

    def all_frame_cells(self) -> list:
        """The cycles of every frame, a list of F lists."""
        if self.frame_cells is None:
            return [self.cells] * self.n_frames
        return self.frame_cells

    def present(self) -> np.ndarray:
        """Which vertex exists at which frame, bool (F, V)."""
        return np.isfinite(self.positions).all(axis=2)

    def positions_at(self, t) -> np.ndarray:
        """Vertex positions (V, dim) at time ``t``, linear between frames (exact at frames; NaN
        for a vertex missing at either frame).

        Raises
        ------
        ValueError
            ``t`` outside ``[times[0], times[-1]]``.
        """
        t = float(t)
        t0, t1 = self.times[0], self.times[-1]
        if not t0 <= t <= t1:
            raise ValueError(f"time {t} {self.time_units} outside the tracked range "
                             f"[{t0}, {t1}] {self.time_units}")
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        if i >= self.n_frames - 1:
            return self.positions[-1].copy()
        w = (t - self.times[i]) / (self.times[i + 1] - self.times[i])
        if w == 0.0:
            return self.positions[i].copy()
        return (1.0 - w) * self.positions[i] + w * self.positions[i + 1]

    def frame_areas(self, *, definition="projected"):
        """Areas and perimeters (F, C) of every frame on its own cycles (the sphere's projected
        fan, see :func:`fan_areas_perimeters`, or ``definition="fan"``; the plane's polygon)."""
        if self.space == "sphere" and self.frame_cells is None:
            return fan_areas_perimeters(self.positions, self.cells, definition=definition)
        if self.space == "sphere" and definition != "projected":
            raise ValueError("definition='fan' needs one topology")
        return frame_areas_perimeters(self.positions, self.all_frame_cells(), self.space)

    def cell_vertex_array(self, frame: int | None = None) -> np.ndarray:
        """Cells (of the first frame, or of ``frame``) padded with -1, shape (C, kmax), int32."""
        cells = self.cells if frame is None else self.cells_at(frame)
        kmax = max(len(c) for c in cells)
        out = np.full((self.n_cells, kmax), FILL, dtype=np.int32)
        for c, cyc in enumerate(cells):
            out[c, :len(cyc)] = cyc
        return out


# ================================================================================================
# validation (shared by every way in)
# ================================================================================================
def _check_cycles(cells, n_v, fail, at=""):
    out = []
    for c, cyc in enumerate(cells):
        cyc = np.asarray(cyc, dtype=np.int64).ravel()
        if len(cyc) < 3:
            fail(f"cell {c}{at} has {len(cyc)} vertices, needs at least 3")
        bad = cyc[(cyc < 0) | (cyc >= n_v)]
        if bad.size:
            fail(f"cell {c}{at} refers to unknown vertex {int(bad[0])} (vertices are "
                 f"0..{n_v - 1})")
        if len(np.unique(cyc)) != len(cyc):
            u, k = np.unique(cyc, return_counts=True)
            fail(f"cell {c}{at} lists vertex {int(u[k > 1][0])} more than once")
        out.append(cyc)
    return out


def _check_planar_frame(r, cells, n_v: int, frame: int, fail) -> None:
    """Cells of a planar frame must be simple polygons that do not overlap (the rule the tissue
    files obey, :func:`~vertexpulse.tissue.validation.check_no_overlap`): a cell folded over its
    neighbour, in a movie, is a segmentation or tracking error the model would integrate."""
    cycles = [np.asarray(c, dtype=np.int64) for c in cells]
    used = np.zeros(n_v, dtype=bool)
    used[np.concatenate(cycles)] = True
    r = np.array(np.asarray(r, dtype=float)[:, :2])
    # a vertex no cycle uses at this frame (absent, NaN) is set far outside every cell, so that
    # the checks' vertex ids stay the file's
    lo, hi = r[used].min(axis=0), r[used].max(axis=0)
    r[~used] = hi + 10.0 * (hi - lo).max() + 1.0
    try:
        topo = Topology.from_cells(n_v, cycles)
        check_simple(r[topo.corner_vertex], topo)             # corner positions
        check_no_overlap(r, topo)
    except TissueError as exc:
        fail(f"at frame {frame}: {exc}")


def validate_tracks(times, positions, cells, prescribed, *, border_cells=None, areas=None,
                    perimeters=None, pulses=None, source="", radius_rtol=RADIUS_RTOL,
                    where="", space="sphere", frame_cells=None, data_t1=None,
                    length_units="um", time_units="h", pixel_areas=None,
                    pixel_perimeters=None, attrs=None) -> TrackedTissue:
    """Validate tracked data and build a :class:`TrackedTissue`.

    Parameters
    ----------
    times : array (F,)
    positions : array (F, V, 3) on the sphere; (F, V, 2) or (F, V, 3) with z = 0 on the plane
        NaN allowed (with ``frame_cells``) for a vertex at frames where no cycle uses it.
    cells : list of int sequences
        The first frame's cycles (0-based, counter-clockwise); ignored when ``frame_cells`` is
        given (its first frame is used).
    prescribed : int array of vertex ids
    border_cells : int array or None
        Default: the cells whose vertices are all prescribed.
    radius_rtol : float
        Sphere: every frame-0 vertex of a cell must lie within ``radius_rtol * R`` of R, the
        median distance from the origin (the fitted radius returned is the mean).
    where : str
        Prefix of error messages (a file name).
    space : {"sphere", "plane"}
    frame_cells : list of F lists of C int sequences, optional
        A topology per frame (cells keep their ids: every frame has the same number of cells).
    data_t1 : structured array (:data:`DATA_T1_DTYPE`), optional
    length_units, time_units : str
    pixel_areas, pixel_perimeters : array (F, C), optional
    attrs : dict, optional

    Raises
    ------
    TissueError
        Naming the frame, vertex or cell at fault.
    """
    pre = f"{where}: " if where else ""

    def fail(msg):
        raise TissueError(pre + msg)

    if space not in SPACES:
        fail(f"space must be one of {', '.join(SPACES)}, got {space!r}")
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if times.ndim != 1 or len(times) < 1:
        fail(f"time must be 1-D with at least one frame, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        fail(f"time of frame {int(np.flatnonzero(~np.isfinite(times))[0])} is not finite")
    if np.any(np.diff(times) <= 0):
        f = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        fail(f"times must increase strictly: frame {f} at {times[f]} {time_units} follows "
             f"{times[f - 1]} {time_units}")
    dims = (3,) if space == "sphere" else (2, 3)
    if positions.ndim != 3 or positions.shape[0] != len(times) or positions.shape[2] not in dims:
        want = "3" if space == "sphere" else "2 or 3"
        fail(f"position must have shape (time={len(times)}, vertex, {want}), got "
             f"{positions.shape}")
    if space == "plane" and positions.shape[2] == 3:
        z = positions[..., 2]
        if np.any(np.abs(z[np.isfinite(z)]) > 0):
            f, v = (int(i) for i in np.argwhere(np.isfinite(z) & (z != 0))[0])
            fail(f"planar tracks must have z = 0: vertex {v} has z = {z[f, v]:g} at frame {f}")
        positions = np.ascontiguousarray(positions[..., :2])
    n_f, n_v, _ = positions.shape
    if frame_cells is not None:
        if len(frame_cells) != n_f:
            fail(f"frame_cells has {len(frame_cells)} frames, the positions {n_f}")
        frame_cells = [_check_cycles(fc, n_v, fail, f" at frame {f}")
                       for f, fc in enumerate(frame_cells)]
        for f, fc in enumerate(frame_cells):
            if len(fc) != len(frame_cells[0]):
                fail(f"frame {f} has {len(fc)} cells, frame 0 has {len(frame_cells[0])} (cells "
                     "keep their ids over the movie)")
        cells = frame_cells[0]
    else:
        cells = _check_cycles(cells, n_v, fail)
    if not cells:
        fail("no cells")
    partial = np.isnan(positions).any(axis=2) & ~np.isnan(positions).all(axis=2)
    if partial.any() or np.isinf(positions).any():
        f, v = (int(i) for i in np.argwhere(partial | np.isinf(positions).any(axis=2))[0])
        fail(f"vertex {v} has a non-finite coordinate at frame {f}: {positions[f, v].tolist()}")
    finite = np.isfinite(positions).all(axis=2)
    for f, fc in enumerate(frame_cells if frame_cells is not None else [cells] * n_f):
        used_f = np.unique(np.concatenate(fc))
        bad = used_f[~finite[f, used_f]]
        if bad.size:
            v = int(bad[0])
            owner = next(c for c, cyc in enumerate(fc) if v in cyc)
            fail(f"vertex {v} has a non-finite coordinate at frame {f}: "
                 f"{positions[f, v].tolist()} (cell {owner} uses it there)")
    used = np.unique(np.concatenate(cells))
    radius = float("nan")
    if space == "sphere":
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
                fail(f"cell {c}: vertex {v} is not on the sphere at frame 0 (|r| = {r0[v]:.6g} "
                     f"{length_units}, sphere radius {ref:.6g} {length_units}, tolerance "
                     f"{radius_rtol:g} relative)")
        signed, _ = fan_areas_perimeters(positions[0], cells, definition="projected")
        side = "seen from outside the sphere"
    else:
        signed, _ = polygon_areas_perimeters(positions[0], cells)
        side = "in (x, y) (positive shoelace area)"
    cw = np.flatnonzero(~(signed > 0))
    if cw.size:
        fail(f"cell {int(cw[0])} is not counter-clockwise {side} at frame 0 "
             f"(area {signed[cw[0]]:.6g}); clockwise cells: {cw.tolist()}")
    if space == "plane":
        _check_planar_frame(positions[0], cells, n_v, 0, fail)
    if frame_cells is not None and space == "plane":
        for f in range(1, n_f):
            a, _ = polygon_areas_perimeters(positions[f], frame_cells[f])
            cw = np.flatnonzero(~(a > 0))
            if cw.size:
                fail(f"cell {int(cw[0])} is not counter-clockwise {side} at frame {f} "
                     f"(area {a[cw[0]]:.6g})")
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
    checked = {}
    for name, arr in (("measured_area", areas), ("measured_perimeter", perimeters),
                      ("pixel_area", pixel_areas), ("pixel_perimeter", pixel_perimeters)):
        if arr is None:
            checked[name] = None
            continue
        arr = np.asarray(arr, dtype=float)
        if arr.shape != (n_f, len(cells)):
            fail(f"{name} must have shape (time={n_f}, cell={len(cells)}), got {arr.shape}")
        if np.isinf(arr).any():
            f, c = (int(i) for i in np.argwhere(np.isinf(arr))[0])
            fail(f"{name} of cell {c} at frame {f} is infinite")
        checked[name] = arr
    t1 = np.zeros(0, dtype=DATA_T1_DTYPE) if data_t1 is None else np.asarray(data_t1)
    if t1.dtype != DATA_T1_DTYPE:
        t1 = t1.astype(DATA_T1_DTYPE)
    if len(t1) and ((t1["frame"] < 1).any() or (t1["frame"] >= n_f).any()):
        fail(f"data T1 at frame {int(t1['frame'][0])} outside frames 1..{n_f - 1}")
    if frame_cells is not None and all(
            [tuple(c) for c in fc] == [tuple(c) for c in cells] for fc in frame_cells):
        frame_cells = None
    return TrackedTissue(
        times=times, positions=positions, cells=cells, prescribed=prescribed,
        border_cells=border_cells, inner_cells=inner, radius=radius,
        areas=checked["measured_area"], perimeters=checked["measured_perimeter"],
        pulses=dict(pulses or {}), source=source, space=space, frame_cells=frame_cells,
        data_t1=t1, length_units=length_units, time_units=time_units,
        pixel_areas=checked["pixel_area"], pixel_perimeters=checked["pixel_perimeter"],
        attrs=dict(attrs or {}))


# ================================================================================================
# goodness of fit
# ================================================================================================
def goodness_of_fit(sim_areas, sim_perimeters, tracked: TrackedTissue, frames=None,
                    cells=None, *, reference=None):
    """The paper's goodness of fit E1 (areas) and E2 (perimeters).

    Parameters
    ----------
    sim_areas, sim_perimeters : ndarray, shape (F_sim, C)
        Simulated areas/perimeters at the tracked frames: row ``k - 1`` is frame ``k`` (1-based),
        as in ``tracked.areas``.
    tracked : TrackedTissue
        With measured ``areas`` and ``perimeters``.
    frames : iterable of int, optional
        1-based frames (default: every frame the simulation has; the paper: 1..55).
    cells : iterable of int or None
        Default ``tracked.inner_cells`` (the killifish data's 39 inner cells).
    reference : (float, float, str), optional
        Expected ``(Ā, P̄, where they come from)``: raise if the data's differ (relative 1e-6 /
        1e-4).

    Returns
    -------
    E1, E2 : float

    Notes
    -----
    E1 = Σ_{frames} Σ_{cells} (A_sim − A_exp)² / (N_f · N_c · Ā²), Ā the mean measured area of
    all cells at frame 1; E2 the same with perimeters and P̄ (paper Sec. V, "goodness of fit").
    """
    if tracked.areas is None or tracked.perimeters is None:
        raise ValueError("the tracked tissue carries no measured areas/perimeters")
    if frames is None:
        frames = range(1, min(len(sim_areas), tracked.n_frames) + 1)
    f_idx = np.asarray(list(frames), dtype=np.int64) - 1
    c_idx = np.asarray(tracked.inner_cells if cells is None else list(cells), dtype=np.int64)
    a_bar = float(np.nanmean(tracked.areas[0]))
    p_bar = float(np.nanmean(tracked.perimeters[0]))
    if reference is not None and not (abs(a_bar / reference[0] - 1) < 1e-6
                                      and abs(p_bar / reference[1] - 1) < 1e-4):
        raise ValueError(f"mean frame-1 area {a_bar} / perimeter {p_bar} differ from the "
                         f"{reference[2]}'s {reference[0]} / {reference[1]}")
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
