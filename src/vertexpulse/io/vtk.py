"""Polygonal tissues over time for viewers: a ParaView time series (``.pvd`` + ``.vtu``) and a
napari layer set (two CSV files).

What each library buys us: :mod:`meshio` writes and reads VTK's XML unstructured grids (``.vtu``,
zlib-compressed base64 arrays) with polygons of any size, so we never hand-write VTK binary
data; :mod:`xml.etree.ElementTree` writes and parses the small ``.pvd`` collection that ties the
frames to their times; :mod:`csv` writes napari's CSV layout.

ParaView series
---------------
:func:`write_vtk_series` writes ``out/run.pvd`` and, in the folder ``out/run_vtu/``, one file per
frame, ``run_0000.vtu``, ``run_0001.vtu``, ... (more digits past 10 000 frames). The ``.pvd`` is a
ParaView collection::

    <VTKFile type="Collection" version="0.1" byte_order="LittleEndian">
      <Collection>
        <DataSet timestep="0.0" group="" part="0" file="run_vtu/run_0000.vtu"/>
        ...

with file paths relative to the ``.pvd``. Open the ``.pvd`` in ParaView for the animation.

Each ``.vtu`` holds only the vertices that the frame's cells use (vertices absent from a frame,
NaN rows of ``positions``, are left out), renumbered from 0 in increasing original id; 2-D
positions get z = 0. Cells are VTK_POLYGON (type 7) cells in meshio blocks of type
``"polygon"``, one block per number of corners, **blocks in increasing number of corners and,
within a block, cells in increasing cell id**; cell data follow the same order. Two fields are
always written so users can map back to the tissue:

- ``cell_id`` (cell data, int64): the cell's index in ``cells`` (its position in the frame's
  list when each frame has its own topology);
- ``vertex_id`` (point data, int64): the vertex's index in ``positions``.

:func:`mesh_cells` does that mapping for one frame. Each ``.vtu`` also carries field data
``TimeValue`` (the frame's time, which ParaView shows when a single ``.vtu`` is opened) and the
caller's ``field_data`` (numeric arrays, the same in every frame). ``time_units`` is written as a
comment in the ``.pvd`` (``<!-- time units: h -->``), which viewers ignore.

Units: given ``time_units``, ``length_units`` and ``units`` (one per field), each array of a
``.vtu`` (``Points``, ``TimeValue``, every field) carries VTK's own unit key,
``<InformationKey name="UNITS_LABEL" location="vtkDataArray">um^2</InformationKey>``, which
VTK's XML readers (ParaView's) attach to the array (checked with VTK 9.7's
``vtkXMLUnstructuredGridReader``); the ``.pvd`` lists them all in a comment. The napari layers
get a third file, ``<stem>_units.csv``.

Every file is written atomically (:func:`~vertexpulse.io.formats.atomic_path`), the ``.vtu``
files first and the ``.pvd`` last, so a series cut short never has a ``.pvd`` naming missing or
half-written files. After the ``.pvd`` is written, ``<stem>_NNNN.vtu`` files of an earlier,
longer series in the folder are removed.

napari layers
-------------
:func:`write_napari_layers` writes two CSV files from a stem (``out/run`` gives
``out/run_shapes.csv`` and ``out/run_tracks.csv``):

``<stem>_shapes.csv``
    napari's own Shapes-layer CSV layout (what napari's built-in writer writes and its reader
    reads, "File > Open" in napari gives a Shapes layer): columns
    ``index,shape-type,vertex-index,axis-0,axis-1,axis-2``, one row per polygon corner, shapes
    numbered 0, 1, ... in row order; ``shape-type`` is ``polygon``; ``axis-0`` is the frame index,
    ``axis-1`` = y (row), ``axis-2`` = x (column) (3-D positions: ``axis-1`` = z, ``axis-2`` = y,
    ``axis-3`` = x). Then property columns, repeated on every row of a shape, which napari's
    reader ignores and :func:`read_napari_layers` returns: ``cell_id``, ``frame``, ``time`` and
    each ``cell_data`` field. Shapes are in frame order, then cell id order.
``<stem>_tracks.csv``
    A napari Tracks layer: columns ``track_id,t,y,x`` (3-D: ``track_id,t,z,y,x``) then ``time``;
    one row per vertex per frame in which a cell uses it, ``track_id`` = vertex id, ``t`` = frame
    index; rows sorted by track, then frame.
``<stem>_units.csv`` (when units are given)
    Columns ``file,column,units``: the unit of each coordinate, ``time`` and field column of
    the two files above (napari's CSV layout has no place for units).

Coordinates are the physical ones of ``positions``. To overlay them on a movie of pixel size
``s`` whose pixel (0, 0) covers ``[origin, origin + s)`` (as
:func:`vertexpulse.tracking.raster.rasterise` draws it), give the image layer ``scale=(1, s, s)``
and ``translate=(0, oy + s/2, ox + s/2)``.

:func:`read_napari_layers` returns both files as napari LayerData tuples (plain numpy; napari is
not imported): ``viewer.add_layer(napari.layers.Layer.create(*t))`` adds one.

Errors
------
An output path that is not a ``.pvd``, a missing output folder or a folder given as a file
raises :class:`~vertexpulse.errors.OutputError`; data of the wrong shape, a cell naming a vertex
that is out of range or NaN in that frame, and unreadable files raise
:class:`~vertexpulse.errors.TissueError`, naming the frame (and file).
"""

from __future__ import annotations

import csv
import re
import xml.etree.ElementTree as ET
from numbers import Integral
from pathlib import Path

import meshio
import numpy as np

from vertexpulse.errors import OutputError, TissueError
from vertexpulse.io.formats import atomic_path

__all__ = ["write_vtk_series", "read_vtk_series", "mesh_cells", "write_napari_layers",
           "read_napari_layers"]

#: VTK cell type of a polygon, what meshio's "polygon" blocks are written as
VTK_POLYGON = 7
#: reserved field names
CELL_ID = "cell_id"
VERTEX_ID = "vertex_id"
TIME_VALUE = "TimeValue"
SHAPE_COLUMNS = ("index", "shape-type", "vertex-index")
SHAPE_PROPERTIES = ("cell_id", "frame", "time")


# ================================================================================================
# checks shared by both writers
# ================================================================================================
def _frame_cells(cells, n_frames: int, n_vertices: int) -> list[list]:
    """Per-frame lists of cycles (None for a cell absent from a frame), checked."""

    def is_cycle(item) -> bool:
        if item is None or isinstance(item, (str, bytes)):
            return False
        try:
            arr = np.asarray(item)
        except (ValueError, TypeError):  # a ragged list of cycles
            return False
        return arr.ndim == 1 and arr.size > 0 and arr.dtype.kind in "iu"

    cells = list(cells)
    if cells and all(is_cycle(c) for c in cells):
        frames = [cells] * n_frames
    else:
        if len(cells) != n_frames:
            raise TissueError(f"cells must be one list of vertex cycles for all frames or a list "
                              f"of {n_frames} such lists (one per frame), got {len(cells)} items "
                              f"that are not all cycles of integer vertex ids")
        frames = [[] if f is None else list(f) for f in cells]
    out = []
    for f, frame in enumerate(frames):
        checked = []
        for c, cycle in enumerate(frame):
            if cycle is None:
                checked.append(None)
                continue
            arr = np.asarray(cycle)
            if arr.ndim != 1 or (arr.size and arr.dtype.kind not in "iu"):
                raise TissueError(f"frame {f}: cell {c} is not a list of integer vertex ids: "
                                  f"{cycle!r}")
            if arr.size == 0:
                checked.append(None)
                continue
            if arr.size < 3:
                raise TissueError(f"frame {f}: cell {c} has {arr.size} vertices, a polygon needs "
                                  f"at least 3")
            bad = arr[(arr < 0) | (arr >= n_vertices)]
            if bad.size:
                raise TissueError(f"frame {f}: cell {c} names vertex {int(bad[0])}, outside "
                                  f"0..{n_vertices - 1}")
            checked.append(arr.astype(np.int64))
        out.append(checked)
    return out


def _check_series(times, positions, cells):
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size == 0:
        raise TissueError(f"times must be a non-empty 1-D array (F,), got shape {times.shape}")
    bad = np.flatnonzero(~np.isfinite(times))
    if bad.size:
        raise TissueError(f"frame {bad[0]}: time is {times[bad[0]]}, not finite")
    positions = np.asarray(positions, dtype=float)
    n_frames = times.size
    if positions.ndim != 3 or positions.shape[0] != n_frames or positions.shape[2] not in (2, 3):
        raise TissueError(f"positions must have shape (F, V, 2) or (F, V, 3) with F = "
                          f"{n_frames} frames, got {positions.shape}")
    frames = _frame_cells(cells, n_frames, positions.shape[1])
    n_cells = max((len(f) for f in frames), default=0)
    for f, frame in enumerate(frames):
        if not any(c is not None for c in frame):
            raise TissueError(f"frame {f}: no cells")
        for c, cycle in enumerate(frame):
            if cycle is None:
                continue
            nan = cycle[~np.all(np.isfinite(positions[f, cycle]), axis=1)]
            if nan.size:
                raise TissueError(f"frame {f}: cell {c} uses vertex {int(nan[0])}, whose position "
                                  f"is not finite in that frame")
    return times, positions, frames, n_cells


def _check_fields(fields, what: str, n_frames: int, n_items: int, reserved: tuple,
                  scalar: bool = False) -> dict:
    out = {}
    for name, values in (fields or {}).items():
        if not isinstance(name, str) or not name or name in reserved:
            raise TissueError(f"{what} name {name!r} is empty, not a string or reserved "
                              f"({', '.join(reserved)})")
        arr = np.asarray(values)
        if arr.dtype.kind not in "biuf":
            raise TissueError(f"{what} {name!r} must be numeric, got dtype {arr.dtype}")
        if arr.dtype.kind == "b":
            arr = arr.astype(np.uint8)
        ok = arr.ndim == 2 or (arr.ndim == 3 and not scalar)
        if not ok or arr.shape[:2] != (n_frames, n_items):
            shape = f"({n_frames}, {n_items})" + ("" if scalar else " or (F, N, k)")
            raise TissueError(f"{what} {name!r} must have shape {shape}, got {arr.shape}")
        out[name] = arr
    return out


def _check_folder(path: Path, what: str) -> None:
    if path.is_dir():
        raise OutputError(f"{path}: {what} is a folder")
    if not path.parent.is_dir():
        raise OutputError(f"{path}: folder {path.parent} does not exist")


def _number(x) -> str:
    return str(int(x)) if isinstance(x, (Integral, np.integer)) else repr(float(x))


# ================================================================================================
# ParaView
# ================================================================================================
def _field_xml(field_data: dict) -> str:
    rows = []
    for name, arr in field_data.items():
        kind = "Int64" if arr.dtype.kind in "iu" else "Float64"
        text = " ".join(_number(v) for v in arr.ravel())
        rows.append(f'<DataArray type="{kind}" Name="{name}" NumberOfTuples="{arr.size}" '
                    f'format="ascii">{text}</DataArray>')
    return "<FieldData>" + "".join(rows) + "</FieldData>"


def _units_key(unit: str) -> str:
    """VTK's own element for an array's unit (``vtkDataArray::UNITS_LABEL()``, VTK's "XML
    Reader/Writer Information Format"), which VTK's XML readers attach to the array."""
    text = unit.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return f'<InformationKey name="UNITS_LABEL" location="vtkDataArray">{text}</InformationKey>'


def _add_units(text: str, units: dict) -> str:
    """Each ``<DataArray Name="X">`` of ``text`` whose name has a unit in ``units`` gets a
    UNITS_LABEL information key, after its data (a reader of inline data reads from the end of
    the start tag, so the key cannot come first; ElementTree's ``.text``, which meshio reads,
    is unchanged)."""
    def one(m):
        unit = units.get(m.group(2))
        return m.group(1) + m.group(3) + (_units_key(unit) if unit else "") + m.group(4)

    return re.sub(r'(<DataArray\b[^>]*\bName="([^"]*)"[^>]*>)(.*?)(</DataArray>)', one, text,
                  flags=re.DOTALL)


def _write_vtu(target: Path, mesh: meshio.Mesh, field_data: dict, where: str,
               units: dict | None = None) -> None:
    """meshio's VTU writer ignores field data and units: add the FieldData element and the
    arrays' UNITS_LABEL keys to its output."""
    with atomic_path(target) as tmp:
        meshio.write(tmp, mesh, file_format="vtu")
        text = Path(tmp).read_text(encoding="ascii")
        marker = "<UnstructuredGrid>"
        at = text.find(marker)
        if at < 0:
            raise OutputError(f"{target}: {where}: meshio wrote no <UnstructuredGrid> element")
        at += len(marker)
        text = text[:at] + _field_xml(field_data) + text[at:]
        if units:
            text = _add_units(text, units)
        Path(tmp).write_text(text, encoding="ascii")


def write_vtk_series(path, times, positions, cells, *, cell_data=None, point_data=None,
                     time_units="", field_data=None, length_units="",
                     units=None) -> list[Path]:
    """Write a ParaView time series of polygonal cells: a ``.pvd`` and one ``.vtu`` per frame.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.pvd`` file; the frames go in the folder ``<stem>_vtu/`` beside it.
    times : array_like, shape (F,)
        Frame times (finite).
    positions : array_like, shape (F, V, 2) or (F, V, 3)
        Vertex positions; 2-D ones get z = 0. Rows of vertices absent from a frame may be NaN
        (no cell of that frame may use them).
    cells : sequence of C vertex cycles, or sequence of F such sequences
        One topology for every frame, or each frame its own. Cell ``c`` of frame ``f`` is
        ``cells[f][c]``; ``None`` (or an empty cycle, or a list shorter than another frame's)
        marks a cell absent from that frame. Each cycle has at least 3 vertex ids.
    cell_data : dict of str -> array_like, shape (F, C) or (F, C, k), optional
        Per-cell fields (area, perimeter, A0, P0, activity, ...), C = the largest number of
        cells of a frame; values of absent cells are ignored.
    point_data : dict of str -> array_like, shape (F, V) or (F, V, k), optional
        Per-vertex fields; values of absent vertices are ignored.
    time_units : str, optional
        The unit of ``times``: the ``TimeValue`` field's unit, and in the ``.pvd``'s comment.
    field_data : dict of str -> array_like of numbers, optional
        Written (flattened) as field data in every ``.vtu``, beside ``TimeValue``.
    length_units : str, optional
        The unit of ``positions``: the ``Points`` array's unit.
    units : dict of str -> str, optional
        The unit of each ``cell_data``, ``point_data`` and ``field_data`` field (``"1"`` for
        a ratio, a flag or an id). Each unit given (and ``time_units``, ``length_units``) is
        written as VTK's ``UNITS_LABEL`` information key of its array in every ``.vtu``, and
        all of them in a comment of the ``.pvd``, ``<!-- units: time h; coordinates um;
        area um^2, ... -->``.

    Returns
    -------
    list of pathlib.Path, length F + 1
        The ``.pvd``, then the ``.vtu`` files in frame order.

    Raises
    ------
    OutputError
        ``path`` is not a ``.pvd``, is a folder, its folder is missing, or ``<stem>_vtu`` is a
        file.
    TissueError
        Arrays of the wrong shape, a cell with an out-of-range or NaN vertex, a frame without
        cells, a reserved or non-numeric field.
    """
    path = Path(path)
    if path.suffix.lower() != ".pvd":
        raise OutputError(f"{path}: a ParaView series is written to a .pvd file, got suffix "
                          f"{path.suffix or '(none)'!r}")
    _check_folder(path, "the .pvd")
    times, positions, frames, n_cells = _check_series(times, positions, cells)
    n_frames, n_vertices = positions.shape[:2]
    cell_data = _check_fields(cell_data, "cell_data", n_frames, n_cells, (CELL_ID,))
    point_data = _check_fields(point_data, "point_data", n_frames, n_vertices, (VERTEX_ID,))
    fields = {}
    for name, values in (field_data or {}).items():
        arr = np.atleast_1d(np.asarray(values))
        if not isinstance(name, str) or not name or name == TIME_VALUE \
                or not re.fullmatch(r"[^<>&\"]+", name) or arr.dtype.kind not in "biuf":
            raise TissueError(f"field_data {name!r}: names must be non-empty strings other than "
                              f"{TIME_VALUE!r} without <>&\", values numbers")
        fields[name] = arr.astype(np.int64) if arr.dtype.kind in "bui" else arr

    array_units = {name: str(u) for name, u in (units or {}).items() if u}
    if units is not None:
        array_units.update({CELL_ID: "1", VERTEX_ID: "1"})
    if time_units:
        array_units[TIME_VALUE] = str(time_units)
    if length_units:
        array_units["Points"] = str(length_units)
    folder = path.with_name(f"{path.stem}_vtu")
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{folder}: the frames' folder exists and is not a folder")
    folder.mkdir(exist_ok=True)
    digits = max(4, len(str(n_frames - 1)))
    written = []
    for f in range(n_frames):
        target = folder / f"{path.stem}_{f:0{digits}d}.vtu"
        present = [(len(cyc), c) for c, cyc in enumerate(frames[f]) if cyc is not None]
        present.sort()
        used = np.unique(np.concatenate([frames[f][c] for _, c in present]))
        points = positions[f, used]
        if points.shape[1] == 2:
            points = np.column_stack([points, np.zeros(len(points))])
        blocks, ids = [], []
        for k in sorted({k for k, _ in present}):
            block_ids = np.array([c for n, c in present if n == k], dtype=np.int64)
            conn = np.searchsorted(used, np.stack([frames[f][c] for c in block_ids]))
            blocks.append(("polygon", conn.astype(np.int64)))
            ids.append(block_ids)
        mesh = meshio.Mesh(
            points, blocks,
            point_data={VERTEX_ID: used.astype(np.int64),
                        **{n: v[f, used] for n, v in point_data.items()}},
            cell_data={CELL_ID: ids,
                       **{n: [v[f, b] for b in ids] for n, v in cell_data.items()}})
        _write_vtu(target, mesh, {TIME_VALUE: np.array([times[f]]), **fields}, f"frame {f}",
                   array_units)
        written.append(target)

    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    if time_units:
        root.append(ET.Comment(f" time units: {time_units} "))
    named = [f"{n} {array_units[n]}" for n in (*cell_data, *point_data, *fields)
             if n in array_units]
    if length_units or named:
        root.append(ET.Comment(" units: " + "; ".join(
            [*([f"time {time_units}"] if time_units else []),
             *([f"coordinates {length_units}"] if length_units else []),
             *([", ".join(named)] if named else [])]) + " "))
    collection = ET.SubElement(root, "Collection")
    for f, target in enumerate(written):
        ET.SubElement(collection, "DataSet", timestep=repr(float(times[f])), group="", part="0",
                      file=f"{folder.name}/{target.name}")
    ET.indent(root)
    with atomic_path(path) as tmp:
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    pattern = re.compile(rf"{re.escape(path.stem)}_\d{{4,}}\.vtu")
    keep = {t.name for t in written}
    for old in folder.iterdir():
        if pattern.fullmatch(old.name) and old.name not in keep and old.is_file():
            old.unlink()
    return [path, *written]


def read_vtk_series(path) -> list[tuple[float, meshio.Mesh]]:
    """Read a ParaView series: the ``.pvd``'s data sets, in the order listed, with meshio.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.pvd`` file.

    Returns
    -------
    list of (float, meshio.Mesh), length F
        Each frame's time (``timestep``) and mesh; ``mesh.point_data["vertex_id"]`` and
        ``mesh.cell_data["cell_id"]`` map back to the tissue (:func:`mesh_cells`).

    Raises
    ------
    TissueError
        The ``.pvd`` is missing or not a collection, a data set lacks ``file`` or
        ``timestep``, a ``.vtu`` is missing or unreadable; the message names the file.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError as exc:
        raise TissueError(f"{path}: no such file") from exc
    except (ET.ParseError, OSError) as exc:
        raise TissueError(f"{path}: not a readable XML file: {exc}") from exc
    if root.tag != "VTKFile" or root.get("type") != "Collection":
        raise TissueError(f"{path}: not a ParaView collection (<VTKFile type=\"Collection\">)")
    out = []
    for k, entry in enumerate(root.iter("DataSet")):
        name, stamp = entry.get("file"), entry.get("timestep")
        if name is None or stamp is None:
            raise TissueError(f"{path}: DataSet {k} lacks its 'file' or 'timestep' attribute")
        try:
            time = float(stamp)
        except ValueError as exc:
            raise TissueError(f"{path}: DataSet {k} has timestep {stamp!r}, not a number") \
                from exc
        target = path.parent / name
        if not target.is_file():
            raise TissueError(f"{path}: DataSet {k} (time {time}) names {target}, which does not "
                              f"exist")
        try:
            mesh = meshio.read(target, file_format="vtu")
        except Exception as exc:  # meshio raises ReadError, ValueError, zlib errors, ...
            raise TissueError(f"{target}: frame {k} of {path} cannot be read: {exc}") from exc
        out.append((time, mesh))
    return out


def mesh_cells(mesh: meshio.Mesh) -> dict[int, np.ndarray]:
    """The polygons of one frame written by :func:`write_vtk_series`, in the tissue's ids.

    Parameters
    ----------
    mesh : meshio.Mesh
        One frame, as :func:`read_vtk_series` returns it.

    Returns
    -------
    dict of int -> ndarray of int, shape (k,)
        Cell id -> its vertex cycle in original vertex ids.

    Raises
    ------
    TissueError
        The mesh lacks the ``cell_id`` or ``vertex_id`` field.
    """
    if CELL_ID not in mesh.cell_data or VERTEX_ID not in mesh.point_data:
        raise TissueError(f"mesh lacks the {CELL_ID!r} cell field or the {VERTEX_ID!r} point "
                          f"field of write_vtk_series")
    vertex_id = np.asarray(mesh.point_data[VERTEX_ID]).astype(np.int64)
    out = {}
    for block, ids in zip(mesh.cells, mesh.cell_data[CELL_ID]):
        for cycle, c in zip(block.data, np.asarray(ids).ravel()):
            out[int(c)] = vertex_id[np.asarray(cycle, dtype=np.int64)]
    return out


# ================================================================================================
# napari
# ================================================================================================
def _axis_names(dim: int) -> list[str]:
    return ["y", "x"] if dim == 2 else ["z", "y", "x"]


def _write_csv(target: Path, header: list[str], rows) -> None:
    with atomic_path(target) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as stream:
            writer = csv.writer(stream)
            writer.writerow(header)
            writer.writerows(rows)


def write_napari_layers(stem, times, positions, cells, *, cell_data=None, time_units="",
                        length_units="", units=None) -> list[Path]:
    """Write the tissue over time as napari Shapes and Tracks layers (two CSV files).

    Parameters
    ----------
    stem : str or os.PathLike
        Path prefix: ``<stem>_shapes.csv`` and ``<stem>_tracks.csv`` are written.
    times : array_like, shape (F,)
        Frame times, written as the ``time`` property.
    positions : array_like, shape (F, V, 2) or (F, V, 3)
        Vertex positions (x, y[, z]); NaN rows for vertices absent from a frame.
    cells : sequence of C vertex cycles, or sequence of F such sequences
        As in :func:`write_vtk_series`.
    cell_data : dict of str -> array_like, shape (F, C), optional
        Per-cell scalar fields, written as shape properties (names must not start with
        ``axis-`` nor be one of ``index``, ``shape-type``, ``vertex-index``, ``cell_id``,
        ``frame``, ``time``).
    time_units, length_units : str, optional
        The units of ``times`` and ``positions``.
    units : dict of str -> str, optional
        The unit of each ``cell_data`` field.

    Returns
    -------
    list of pathlib.Path, length 2 or 3
        The shapes file, the tracks file, and, when any unit is given, ``<stem>_units.csv``:
        columns ``file,column,units``, one row per column of the two layer files that has a
        unit (napari's CSV layout has no place for units, and napari's reader rejects extra
        header lines).

    Raises
    ------
    OutputError
        The folder of ``stem`` is missing or a target is a folder.
    TissueError
        As :func:`write_vtk_series`.
    """
    stem = Path(stem)
    shapes_path = stem.with_name(stem.name + "_shapes.csv")
    tracks_path = stem.with_name(stem.name + "_tracks.csv")
    units_path = stem.with_name(stem.name + "_units.csv")
    with_units = bool(time_units or length_units or any((units or {}).values()))
    for target in (shapes_path, tracks_path, *([units_path] if with_units else [])):
        _check_folder(target, "the napari layer file")
    times, positions, frames, n_cells = _check_series(times, positions, cells)
    n_frames, _, dim = positions.shape
    reserved = SHAPE_COLUMNS + SHAPE_PROPERTIES
    cell_data = _check_fields(cell_data, "cell_data", n_frames, n_cells, reserved, scalar=True)
    for name in cell_data:
        if name.startswith("axis-"):
            raise TissueError(f"cell_data name {name!r} starts with 'axis-' (napari's "
                              f"coordinate columns)")
    axes = [f"axis-{k}" for k in range(dim + 1)]

    def reversed_xy(xyz):  # (x, y[, z]) -> napari's (y, x) / (z, y, x)
        return [_number(v) for v in xyz[::-1]]

    shape_rows, track_rows = [], []
    index = 0
    for f in range(n_frames):
        for c, cycle in enumerate(frames[f]):
            if cycle is None:
                continue
            props = [str(c), str(f), _number(times[f])]
            props += [_number(v[f, c]) for v in cell_data.values()]
            for k, v in enumerate(cycle):
                shape_rows.append([str(index), "polygon", str(k), str(f),
                                   *reversed_xy(positions[f, v]), *props])
            index += 1
    visits = sorted((int(v), f) for f in range(n_frames)
                    for v in np.unique(np.concatenate([c for c in frames[f] if c is not None])))
    for v, f in visits:
        track_rows.append([str(v), str(f), *reversed_xy(positions[f, v]), _number(times[f])])
    _write_csv(shapes_path, [*SHAPE_COLUMNS, *axes, *SHAPE_PROPERTIES, *cell_data], shape_rows)
    _write_csv(tracks_path, ["track_id", "t", *_axis_names(dim), "time"], track_rows)
    if not with_units:
        return [shapes_path, tracks_path]
    rows = []
    for path, coords in ((shapes_path, axes[1:]), (tracks_path, _axis_names(dim))):
        rows += [[path.name, c, length_units] for c in coords if length_units]
        rows += [[path.name, "time", time_units]] if time_units else []
    rows += [[shapes_path.name, n, str(u)] for n, u in (units or {}).items()
             if u and n in cell_data]
    _write_csv(units_path, ["file", "column", "units"], rows)
    return [shapes_path, tracks_path, units_path]


def _read_csv(path: Path, required: list[str]) -> tuple[list[str], np.ndarray]:
    try:
        with open(path, newline="", encoding="utf-8") as stream:
            rows = list(csv.reader(stream))
    except FileNotFoundError as exc:
        raise TissueError(f"{path}: no such file") from exc
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise TissueError(f"{path}: cannot be read as CSV: {exc}") from exc
    if not rows:
        raise TissueError(f"{path}: empty file, no header")
    header = rows[0]
    missing = [c for c in required if c not in header]
    if missing:
        raise TissueError(f"{path}: missing column(s) {', '.join(missing)}")
    width = len(header)
    for k, row in enumerate(rows[1:], start=2):
        if len(row) != width:
            raise TissueError(f"{path}: line {k} has {len(row)} fields, the header {width}")
    return header, np.array(rows[1:], dtype=object).reshape(-1, width)


def _floats(path: Path, column: str, values) -> np.ndarray:
    try:
        return np.asarray(values, dtype=str).astype(float)
    except ValueError as exc:
        raise TissueError(f"{path}: column {column}: {exc}") from exc


def read_napari_layers(stem) -> list[tuple]:
    """Read the files of :func:`write_napari_layers` as napari LayerData tuples.

    Parameters
    ----------
    stem : str or os.PathLike
        The stem given to :func:`write_napari_layers`.

    Returns
    -------
    list of tuple, length 2
        ``(shapes, {"shape_type": "polygon", "name": ..., "properties": {...}}, "shapes")``
        with ``shapes`` a list of S arrays of shape (k, 3) (frame, y, x) or (k, 4) (frame, z,
        y, x) and properties of shape (S,) (``cell_id``, ``frame``: int; ``time`` and the cell
        fields: float); then ``(tracks, {"name": ..., "properties": {"time": ...}}, "tracks")``
        with ``tracks`` of shape (N, 4) (track_id, t, y, x) or (N, 5) (track_id, t, z, y, x).

    Raises
    ------
    TissueError
        A file is missing, lacks a column, has a ragged line, a non-number, or shapes whose
        rows are not contiguous; the message names the file.
    """
    stem = Path(stem)
    shapes_path = stem.with_name(stem.name + "_shapes.csv")
    tracks_path = stem.with_name(stem.name + "_tracks.csv")
    header, table = _read_csv(shapes_path, [*SHAPE_COLUMNS, "axis-0", "axis-1"])
    axes = sorted((h for h in header if h.startswith("axis-")), key=lambda h: int(h[5:]))
    coords = np.column_stack([_floats(shapes_path, a, table[:, header.index(a)])
                              for a in axes]) if len(table) else np.zeros((0, len(axes)))
    index = _floats(shapes_path, "index", table[:, 0]).astype(np.int64)
    starts = np.flatnonzero(np.diff(index, prepend=-1) != 0)
    if not np.array_equal(index[starts], np.arange(len(starts))):
        raise TissueError(f"{shapes_path}: shape indices are not 0, 1, 2, ... in contiguous "
                          f"rows")
    ends = [*starts[1:], len(index)]
    shapes = [coords[a:b] for a, b in zip(starts, ends)]
    properties = {}
    for col, name in enumerate(header):
        if name in SHAPE_COLUMNS or name.startswith("axis-"):
            continue
        values = _floats(shapes_path, name, table[starts, col])
        properties[name] = values.astype(np.int64) if name in ("cell_id", "frame") else values
    types = [str(t) for t in table[starts, header.index("shape-type")]]
    shape_type = types if len(set(types)) > 1 else (types[0] if types else "polygon")
    shapes_layer = (shapes, {"shape_type": shape_type, "name": f"{stem.name} cells",
                             "properties": properties}, "shapes")

    header, table = _read_csv(tracks_path, ["track_id", "t", "y", "x"])
    columns = ["track_id", "t", *(["z"] if "z" in header else []), "y", "x"]
    tracks = np.column_stack([_floats(tracks_path, c, table[:, header.index(c)])
                              for c in columns]) if len(table) else np.zeros((0, len(columns)))
    meta = {"name": f"{stem.name} vertices", "properties": {}}
    for col, name in enumerate(header):
        if name not in columns:
            meta["properties"][name] = _floats(tracks_path, name, table[:, col])
    return [shapes_layer, (tracks, meta, "tracks")]
