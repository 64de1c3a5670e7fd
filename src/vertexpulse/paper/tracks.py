"""The paper's tracked tissue: the killifish EVL data set (paper Sec. V) and its goodness of fit.

The tracked-tissue type, its validation and the netCDF format are not the paper's alone: they
live in :mod:`vertexpulse.tracking` (:class:`~vertexpulse.tracking.TrackedTissue`,
:func:`~vertexpulse.tracking.validate_tracks`, :func:`~vertexpulse.tracking.read_tracks`,
:func:`~vertexpulse.tracking.write_tracks`) and are re-exported here for the paper's code.
What is the paper's:

- :func:`load_killifish` reads the text files of the killifish EVL data set (1-based ids, z stored
  negated, cells stored clockwise); see that directory's README.
- :func:`read_pulse_table` reads a pulse table in the authors' text format.
- :func:`goodness_of_fit` is E1/E2 with the paper's frames 1..55 as default and, on the killifish
  data, the README's Ā and P̄ checked.

Errors
------
Bad data raises :class:`~vertexpulse.errors.TissueError` naming the file and line and the vertex,
cell or frame: a vertex off the sphere, a missing or duplicated frame, ids that do not match, a
clockwise cell, non-finite coordinates.

References
----------
Pérez-Verdugo, Reig, Cerda, Concha & Soto, "Modelling of active contraction pulses in epithelial
cells using the vertex model", J. R. Soc. Interface 19:20210851 (2022), Section V.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from vertexpulse.errors import TissueError, undecodable
from vertexpulse.io.formats import atomic_path
from vertexpulse.tracking.format import read_tracks, tracks_dataset, write_tracks
from vertexpulse.tracking.tissue import (
    FILL,
    PULSE_DTYPE,
    RADIUS_RTOL,
    TrackedTissue,
    border_cells_from_edges,
    fan_areas_perimeters,
    validate_tracks,
)
from vertexpulse.tracking.tissue import goodness_of_fit as _goodness_of_fit

__all__ = [
    "TrackedTissue", "load_killifish", "read_pulse_table", "write_pulse_table", "read_tracks",
    "write_tracks",
    "validate_tracks", "tracks_dataset",
    "goodness_of_fit", "fan_areas_perimeters", "border_cells_from_edges",
    "KILLIFISH_BORDER_CELLS", "KILLIFISH_A_BAR", "KILLIFISH_P_BAR", "KILLIFISH_RADIUS",
    "PULSE_DTYPE", "FILL",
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

POS_FILE = "pos_time_sindrift_esfera.txt"
CELL_FILE = "celdas_mauricio"
AP_FILE = "APinicial_m_3.txt"
EXP_DIR = "datos_exp_celulas"
PULSE_PER_FILE = "pulsoPer.txt"
PULSE_AREA_FILE = "pulso.txt"


# ================================================================================================
# the killifish text files
# ================================================================================================
def _read_rows(path: Path, ncols: int, int_cols=(), allow_empty: bool = False):
    """Parse a whitespace table -> (float array (N, ncols), 1-based line numbers (N,)); a table
    without rows is an error unless ``allow_empty``."""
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
        if allow_empty:
            return np.zeros((0, ncols)), np.zeros(0, dtype=np.int64)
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


def _read_pulses(path: Path, n_c: int, allow_empty: bool = False):
    data, lines = _read_rows(path, 6, int_cols=(0, 3), allow_empty=allow_empty)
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

    A table with no rows (only comments, as ``vertexpulse tracks pulses`` writes when it finds
    no pulse) is an empty table: a replay without pulses.

    Raises
    ------
    TissueError
        Naming the file and line: a missing file, a malformed row, an unknown cell.
    """
    return _read_pulses(Path(path), int(n_cells), allow_empty=True)


def write_pulse_table(table, path, *, comment: str = "") -> Path:
    """Write a pulse table (:data:`PULSE_DTYPE`) in the text format of
    :func:`read_pulse_table`, atomically: ``comment`` lines (``#``), a header, one pulse a line
    (values to 6 significant digits)."""
    lines = [f"# {c}" for c in comment.splitlines() if c.strip()]
    lines.append("# cell t0 duration on C1 fraction")
    lines += [f"{int(r['cell'])} {r['t0']:.6g} {r['duration']:.6g} {int(r['on'])} "
              f"{r['amplitude']:.6g} {r['fraction']:.6g}" for r in table]
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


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
    # the README's frame-1 means, which E1/E2 divide by (checked here, where the files are
    # named, so that every replay and fit of these data scores against them)
    a_bar, p_bar = float(np.mean(areas[0])), float(np.mean(perims[0]))
    if not (abs(a_bar / KILLIFISH_A_BAR - 1) < 1e-6 and abs(p_bar / KILLIFISH_P_BAR - 1) < 1e-4):
        raise TissueError(f"{exp_dir / '0_dat_exp_cel.txt'}: mean frame-1 area {a_bar} / "
                          f"perimeter {p_bar} differ from the README's {KILLIFISH_A_BAR} / "
                          f"{KILLIFISH_P_BAR}")
    pulses = {"perimeter": _read_pulses(root / PULSE_PER_FILE, n_c),
              "area": _read_pulses(root / PULSE_AREA_FILE, n_c)}
    times = np.arange(n_f) * float(dt)
    return validate_tracks(times, positions, cells, prescribed, border_cells=border, areas=areas,
                           perimeters=perims, pulses=pulses, source="killifish",
                           radius_rtol=radius_rtol, where=os.fspath(root))


# ================================================================================================
# goodness of fit
# ================================================================================================
def goodness_of_fit(sim_areas, sim_perimeters, tracked: TrackedTissue, frames=range(1, 56),
                    cells=None, *, check_reference=None):
    """The paper's goodness of fit E1 (areas) and E2 (perimeters): the arguments, result and
    formula of :func:`vertexpulse.tracking.tissue.goodness_of_fit`, with the paper's frames
    1..55 by default and, when ``check_reference`` (default: on the killifish data), the frame-1
    means Ā, P̄ checked against the README's 7658.7728 µm² and 334.5 µm.
    """
    if check_reference is None:
        check_reference = tracked.source == "killifish"
    ref = (KILLIFISH_A_BAR, KILLIFISH_P_BAR, "README") if check_reference else None
    return _goodness_of_fit(sim_areas, sim_perimeters, tracked, frames, cells, reference=ref)
