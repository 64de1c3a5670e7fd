"""Tissue files: the JSON tissue format and the UGRID netCDF mesh.

JSON tissue format (how users bring segmented tissues)::

    {"box": [Lx, Ly] or null,
     "vertices": [[x, y], ...],
     "cells": [[v0, v1, ...], ...],          # counter-clockwise, 0-based
     "cell_shifts": [[[sx, sy], ...], ...],  # optional, integers per corner
     "prescribed": [v, ...]}                 # optional

A corner's position is ``vertex + shift * box``. ``box``, ``vertices`` and ``cells`` are required.

netCDF form: UGRID 1.0 "2D flexible mesh" (see :func:`mesh_dataset`), the same mesh that run
outputs carry.

Every reader validates the tissue (:func:`~vertexpulse.tissue.validation.check_tissue`) and fails
with one
:class:`~vertexpulse.errors.TissueError` whose message starts with the file name. Every writer
validates first and writes atomically (a temporary file in the same directory, then
:func:`os.replace`), so a failed write leaves no partial file behind.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse.errors import TissueError
from vertexpulse.tissue.tissue import Tissue
from vertexpulse.tissue.validation import check_tissue

__all__ = [
    "read_tissue_json", "write_tissue_json", "tissue_from_dict", "tissue_to_dict",
    "mesh_dataset", "tissue_from_dataset", "read_tissue_netcdf", "write_tissue_netcdf",
    "write_dataset", "read_dataset", "atomic_path", "index_attrs", "model_units",
    "output_conventions",
    "INDEX_DTYPE", "MODEL_UNITS_SYSTEM", "MODEL_UNITS_DEFINITIONS",
]

JSON_KEYS = ("box", "vertices", "cells", "cell_shifts", "prescribed")
JSON_REQUIRED = ("box", "vertices", "cells")
FILL = -1
MESH_CONVENTIONS = "CF-1.10 UGRID-1.0"

# ================================================================================================
# output conventions shared by every dataset the package writes
# ================================================================================================
#: The one integer type of every connectivity and index variable (``cell_vertices``,
#: ``topology_cell_vertices``, ``t1_vertices``, ``t1_cells``, ``time_topology``, ...), always
#: with ``_FillValue = -1`` (the padding is the fill value).
INDEX_DTYPE = np.int32

#: The model's own scales (model note, "Units"), as the symbols the ``units`` attributes of a
#: nondimensional dataset use. No unit library defines them, so a reader that parses ``units``
#: with udunits or pint fails loudly instead of taking a length for metres, or "a" for a year.
MODEL_UNITS_DEFINITIONS = {
    "a_hex": "length: the side of the regular hexagon of the reference tissue (a cell of the "
             "default tissues has mean area 3 sqrt(3)/2 a_hex^2)",
    "tau": "time: 1/(mu K_A a_hex^2), mobility mu = 1, overdamped dynamics dr/dt = -dE/dr",
    "E_hex": "energy: K_A a_hex^4 (K_A, K_P and J are in E_hex/a_hex^4, E_hex/a_hex^2 and "
             "E_hex/a_hex)",
}
#: The dataset attribute ``units_system`` of a nondimensional dataset.
MODEL_UNITS_SYSTEM = ("vertex-model units: every units attribute is a product of powers of "
                      "a_hex (length), tau (time) and E_hex (energy), defined in the attribute "
                      "units_definitions")


def model_units(ds: xr.Dataset) -> xr.Dataset:
    """Declare the vertex-model units system on a nondimensional dataset (in place).

    Sets the attributes ``units_system`` (:data:`MODEL_UNITS_SYSTEM`) and ``units_definitions``
    (one ``symbol: meaning`` per line, :data:`MODEL_UNITS_DEFINITIONS`), which say what the
    symbols ``a_hex``, ``tau`` and ``E_hex`` of the variables' ``units`` (e.g. ``"a_hex^2"``)
    stand for.

    Parameters
    ----------
    ds : xarray.Dataset

    Returns
    -------
    xarray.Dataset
        ``ds`` itself.
    """
    ds.attrs["units_system"] = MODEL_UNITS_SYSTEM
    ds.attrs["units_definitions"] = "\n".join(f"{k}: {v}" for k, v in
                                              MODEL_UNITS_DEFINITIONS.items())
    return ds


def index_attrs(long_name: str, **extra) -> dict:
    """The attributes of a connectivity or index variable: ``long_name``,
    ``_FillValue = -1`` of :data:`INDEX_DTYPE` (undecoded form: the values stay integers in
    memory, padded with -1), no ``units`` (ids are not quantities)."""
    return {"long_name": long_name, "_FillValue": INDEX_DTYPE(FILL), **extra}


def output_conventions(ds: xr.Dataset) -> xr.Dataset:
    """What :func:`write_dataset` enforces on every file: no ``_FillValue`` on coordinates
    (xarray would add ``NaN`` to float ones), and every index variable (attribute or encoding
    ``_FillValue == -1``) as :data:`INDEX_DTYPE` with -1 where it holds NaN (a sweep's outer
    join pads integers with NaN).

    Parameters
    ----------
    ds : xarray.Dataset

    Returns
    -------
    xarray.Dataset
        A shallow copy; ``ds`` is not changed.
    """
    ds = ds.copy()
    for name in ds.coords:
        if ds[name].dtype.kind in "fc":
            ds[name].encoding["_FillValue"] = None
    for name, var in ds.data_vars.items():
        fill = var.attrs.get("_FillValue", var.encoding.get("_FillValue"))
        if fill is None or var.dtype.kind not in "iuf" or not np.isfinite(fill) \
                or int(fill) != FILL:
            continue
        vals = np.asarray(var.values)
        if vals.dtype.kind == "f":
            vals = np.where(np.isnan(vals), FILL, vals)
        attrs = {**var.attrs, "_FillValue": INDEX_DTYPE(FILL)}
        enc = {k: v for k, v in var.encoding.items() if k not in ("_FillValue", "dtype")}
        ds[name] = xr.Variable(var.dims, vals.astype(INDEX_DTYPE), attrs, enc)
    return ds


# ================================================================================================
# atomic writes
# ================================================================================================
@contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path`` (same suffix, so writers that look at it pick
    the right format); move it onto ``path`` only on success, delete it on any failure.

    The temporary file is ``.NAME.XXXXXXXX.tmp.SUFFIX`` (:func:`tempfile.mkstemp`); a writer
    killed before the rename leaves it, and :func:`vertexpulse.io.locks.output_lock` removes
    it on the next write of the same target."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.",
                                   suffix=f".tmp{path.suffix}")
    except OSError as exc:
        raise _write_error(path, exc) from None
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError) and not str(exc).startswith(str(path)):
            raise _write_error(path, exc) from None
        raise


def _write_error(path: Path, exc: OSError) -> OSError:
    """An OSError of writing ``path`` as one line naming it and the cause (the temporary
    file's name is ours, not the user's): a folder that vanished, a full disk, a quota."""
    import errno
    if exc.errno == errno.ENOENT and not path.parent.is_dir():
        why = f"its folder {path.parent} vanished during the run"
    else:
        why = exc.strerror or str(exc)
    new = OSError(f"{path}: could not write it ({why}); nothing was replaced")
    new.errno = exc.errno
    return new


def _prefixed(name: str, err: TissueError) -> TissueError:
    return TissueError(f"{name}: {err}")


# ================================================================================================
# JSON
# ================================================================================================
def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _json_constant(token: str) -> float:
    """Parse the non-standard ``NaN``/``Infinity`` literals; the value checks reject them."""
    return float(token)


def _parse_box(box):
    if box is None:
        return None
    if not (isinstance(box, list) and len(box) == 2 and all(_is_number(x) for x in box)
            and all(math.isfinite(x) and x > 0 for x in box)):
        raise TissueError(f"'box' must be null or [Lx, Ly] with positive finite lengths, got "
                          f"{box!r}")
    return [float(x) for x in box]


def _parse_vertices(vertices) -> np.ndarray:
    if not isinstance(vertices, list):
        raise TissueError(f"'vertices' must be a list of [x, y] pairs, got "
                          f"{type(vertices).__name__}")
    for v, xy in enumerate(vertices):
        if not (isinstance(xy, list) and len(xy) == 2 and all(_is_number(x) for x in xy)):
            raise TissueError(f"vertex {v} must be [x, y] with two numbers, got {xy!r}")
        if not all(math.isfinite(x) for x in xy):
            raise TissueError(f"vertex {v} has a NaN or infinite coordinate: {xy!r}")
    return np.array(vertices, dtype=float).reshape(-1, 2)


def _parse_cells(cells) -> list:
    if not isinstance(cells, list):
        raise TissueError(f"'cells' must be a list of vertex-id lists, got {type(cells).__name__}")
    for c, cyc in enumerate(cells):
        if not (isinstance(cyc, list) and all(_is_int(v) for v in cyc)):
            raise TissueError(f"cell {c} must be a list of integer vertex ids, got {cyc!r}")
    return cells


def _parse_shifts(shifts, n_cells: int):
    if shifts is None:
        return None
    if not isinstance(shifts, list):
        raise TissueError(f"'cell_shifts' must be a list (one entry per cell), got "
                          f"{type(shifts).__name__}")
    if len(shifts) != n_cells:
        raise TissueError(f"'cell_shifts' has {len(shifts)} entries but there are {n_cells} "
                          "cells")
    out = []
    for c, cell in enumerate(shifts):
        ok = isinstance(cell, list) and all(
            isinstance(s, list) and len(s) == 2 and all(_is_int(x) for x in s) for s in cell)
        if not ok:
            raise TissueError(f"cell {c}: cell_shifts must be a list of [sx, sy] integer pairs, "
                              f"got {cell!r}")
        out.append(np.array(cell, dtype=np.int64).reshape(-1, 2))
    return out


def _parse_prescribed(prescribed, n_vertices: int):
    if prescribed is None:
        return None
    if not (isinstance(prescribed, list) and all(_is_int(v) for v in prescribed)):
        raise TissueError(f"'prescribed' must be a list of integer vertex ids, got {prescribed!r}")
    for v in prescribed:
        if not 0 <= v < n_vertices:
            raise TissueError(f"prescribed vertex {v} out of range 0..{n_vertices - 1}")
    return np.array(prescribed, dtype=np.int64)


def tissue_from_dict(data) -> Tissue:
    """Build and validate a tissue from the parsed JSON tissue format.

    Parameters
    ----------
    data : dict
        With keys ``box``, ``vertices``, ``cells`` and optionally ``cell_shifts``,
        ``prescribed`` (see the module docstring).

    Returns
    -------
    Tissue

    Raises
    ------
    TissueError
        An unknown or missing key, a wrong type, a non-finite coordinate, or anything
        :func:`~vertexpulse.tissue.validation.check_tissue` rejects.
    """
    if not isinstance(data, dict):
        raise TissueError(f"the top level must be a JSON object, got {type(data).__name__}")
    unknown = [k for k in data if k not in JSON_KEYS]
    if unknown:
        raise TissueError(f"unknown key {unknown[0]!r} (allowed: {', '.join(JSON_KEYS)})")
    for key in JSON_REQUIRED:
        if key not in data:
            hint = " (use null for an open patch)" if key == "box" else ""
            raise TissueError(f"missing key {key!r}{hint}")
    box = _parse_box(data["box"])
    vertices = _parse_vertices(data["vertices"])
    cells = _parse_cells(data["cells"])
    shifts = _parse_shifts(data.get("cell_shifts"), len(cells))
    prescribed = _parse_prescribed(data.get("prescribed"), len(vertices))
    return Tissue.from_cells(vertices, cells, shifts, box=box, prescribed=prescribed,
                             validate=True)


def tissue_to_dict(tissue: Tissue) -> dict:
    """The JSON tissue format of a planar tissue, with plain Python numbers.

    ``cell_shifts`` is written for a periodic tissue only, ``prescribed`` only when non-empty.
    """
    _require_planar(tissue)
    topo = tissue.topology
    data = {"box": None if tissue.box is None else [float(x) for x in tissue.box],
            "vertices": tissue.vertices.tolist(),
            "cells": [c.tolist() for c in topo.cells()]}
    if tissue.space.periodic:
        data["cell_shifts"] = [s.tolist() for s in topo.cell_shifts()]
    if tissue.prescribed.size:
        data["prescribed"] = tissue.prescribed.tolist()
    return data


def _format_json(data: dict) -> str:
    """One key per line, one vertex / cell per line; floats as ``repr`` (exact round trip)."""
    items = []
    for key, value in data.items():
        if isinstance(value, list) and value and isinstance(value[0], list):
            rows = ",\n".join("    " + json.dumps(row, allow_nan=False) for row in value)
            items.append(f"  {json.dumps(key)}: [\n{rows}\n  ]")
        else:
            items.append(f"  {json.dumps(key)}: {json.dumps(value, allow_nan=False)}")
    return "{\n" + ",\n".join(items) + "\n}\n"


#: The largest text input read (scenes, sweeps, tissue JSON): a scene is a few kB, the 50 176-cell
#: tissue's JSON about 12 MB.
MAX_TEXT_BYTES = 256 * 2 ** 20


def read_text_input(path, error: type[Exception], what: str = "file",
                    limit: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of an input file, checked before it is read: a regular file (not a FIFO
    or a device, which would block or never end) of at most ``limit`` bytes.

    Raises
    ------
    error
        ``"<path>: <problem>"``: missing, not a regular file, too large, unreadable, not UTF-8
        (naming the byte offset).
    """
    import stat as _stat

    from vertexpulse.errors import undecodable

    name = os.fspath(path)
    try:
        st = os.stat(name)
    except OSError as exc:
        raise error(f"{name}: cannot read the {what} ({exc.strerror})") from None
    if not _stat.S_ISREG(st.st_mode):
        kind = "a directory" if _stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise error(f"{name}: {kind}; the {what} must be a regular file")
    if st.st_size > limit:
        raise error(f"{name}: {st.st_size} bytes, more than the {limit // 2 ** 20} MiB a {what} "
                    f"may have")
    try:
        raw = Path(name).read_bytes()
    except OSError as exc:
        raise error(f"{name}: cannot read the {what} ({exc.strerror})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(undecodable(name, exc)) from None


def read_tissue_json(path) -> Tissue:
    """Read and validate a tissue from a JSON tissue file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Tissue

    Raises
    ------
    TissueError
        ``"<path>: <problem>"`` for a file that is not JSON, has an unknown or missing key, a
        wrong type, a NaN/infinite coordinate, or a tissue that
        :func:`~vertexpulse.tissue.validation.check_tissue` rejects.
    """
    name = os.fspath(path)
    text = read_text_input(path, TissueError, "tissue file")
    try:
        data = json.loads(text, parse_constant=_json_constant)
    except json.JSONDecodeError as err:
        raise TissueError(f"{name}: not valid JSON ({err})") from err
    except RecursionError:
        raise TissueError(f"{name}: JSON nested too deeply to be a tissue file") from None
    try:
        return tissue_from_dict(data)
    except TissueError as err:
        raise _prefixed(name, err) from err


def write_tissue_json(tissue: Tissue, path) -> None:
    """Validate a tissue and write it, atomically, as a JSON tissue file.

    Floats are written with ``repr`` so that reading the file back gives bit-identical vertex
    positions.

    Parameters
    ----------
    tissue : Tissue
    path : str or os.PathLike

    Raises
    ------
    TissueError
        If the tissue does not pass :func:`~vertexpulse.tissue.validation.check_tissue` (nothing is
        written).
    """
    check_tissue(tissue)
    text = _format_json(tissue_to_dict(tissue))
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())


# ================================================================================================
# UGRID netCDF
# ================================================================================================
def _require_planar(tissue: Tissue) -> None:
    if tissue.space.dim != 2:
        raise TissueError(f"only planar tissues (2 coordinates per vertex) can be written, got "
                          f"{tissue.space.dim}")


def _padded(tissue: Tissue) -> tuple[np.ndarray, np.ndarray]:
    """Cell vertices padded with -1, shape (C, kmax), and shifts padded with 0, (C, kmax, 2)."""
    topo = tissue.topology
    kmax = int(topo.cell_sizes.max())
    row = topo.corner_cell
    col = np.arange(topo.n_corners) - topo.corner_first
    vertices = np.full((topo.n_cells, kmax), FILL, dtype=INDEX_DTYPE)
    vertices[row, col] = topo.corner_vertex
    shifts = np.zeros((topo.n_cells, kmax, 2), dtype=np.int32)
    if tissue.space.dim == 2:
        shifts[row, col] = topo.corner_shift
    return vertices, shifts


def mesh_dataset(tissue: Tissue, length_units: str = "a_hex") -> xr.Dataset:
    """The tissue mesh as a UGRID 1.0 "2D flexible mesh" dataset.

    Parameters
    ----------
    tissue : Tissue
        A planar tissue (open plane or periodic box) or a tissue on a sphere.
    length_units : str
        The ``units`` of the node coordinates and ``box_size``: the model's ``"a_hex"``
        (the dataset then declares the units system, :func:`model_units`), or a replay's
        ``"um"``/``"px"``.

    Returns
    -------
    xarray.Dataset
        Dimensions ``vertex`` (V), ``cell`` (C), ``max_cell_vertices`` (kmax) and ``spatial``
        (coordinate ``["x", "y"]``, or ``["x", "y", "z"]`` on the sphere), with variables

        - ``mesh`` () : int32 topology container, ``cf_role = "mesh_topology"``;
        - ``node_x``, ``node_y`` (and ``node_z`` on the sphere) (vertex) : float64 vertex
          positions (never wrapped);
        - ``cell_vertices`` (cell, max_cell_vertices) : int32 counter-clockwise vertex ids
          (seen from outside on the sphere), padded with ``_FillValue = -1``, UGRID
          ``start_index = 0``;
        - ``cell_shifts`` (cell, max_cell_vertices, spatial) : int32 periodic image shift of each
          corner, padded with 0 (``cell_vertices`` tells the padding); planar tissues only;
        - ``box_size`` (spatial) : float64, periodic tissues only;
        - ``prescribed`` (vertex) : int8 flag, 1 for a prescribed vertex.

        On the sphere the attribute ``sphere_radius`` holds the radius. ``_FillValue`` is kept in
        ``attrs`` (the undecoded form), so the dataset is written as is and read back as integers
        with ``mask_and_scale=False`` (:func:`read_dataset`); a plain ``xarray.open_dataset``
        masks the padding to NaN in float64, as CF decoding does to every integer variable with
        a ``_FillValue``. Lengths carry ``units = length_units``; flags, ids and shifts carry
        no ``units``.
    """
    dim = tissue.space.dim
    sphere = dim == 3
    if dim not in (2, 3):
        raise TissueError(f"a mesh has 2 or 3 coordinates per vertex, got {dim}")
    cell_vertices, cell_shifts = _padded(tissue)
    prescribed = np.zeros(tissue.n_vertices, dtype=np.int8)
    prescribed[tissue.prescribed] = 1
    axes = ["x", "y", "z"][:dim]
    mesh_attrs = {
        "cf_role": "mesh_topology",
        "long_name": "topology of the tissue mesh on a sphere" if sphere
        else "topology of the 2D tissue mesh",
        "topology_dimension": np.int32(2),
        "node_coordinates": " ".join(f"node_{a}" for a in axes),
        "face_node_connectivity": "cell_vertices", "node_dimension": "vertex",
        "face_dimension": "cell", "start_index": np.int32(0),
    }
    data_vars = {"mesh": ((), np.int32(0), mesh_attrs)}
    for k, a in enumerate(axes):
        data_vars[f"node_{a}"] = ("vertex", tissue.vertices[:, k].copy(), {
            "long_name": f"{a}-coordinate of mesh nodes (cell vertices)",
            "units": length_units})
    data_vars["cell_vertices"] = (("cell", "max_cell_vertices"), cell_vertices, index_attrs(
        "vertices of each cell, counter-clockwise"
        + (" seen from outside the sphere" if sphere else ""),
        cf_role="face_node_connectivity", start_index=INDEX_DTYPE(0)))
    if not sphere:
        data_vars["cell_shifts"] = (("cell", "max_cell_vertices", "spatial"), cell_shifts, {
            "long_name": "periodic image shift of each cell corner "
                         "(corner = vertex + shift * box_size), 0 in padding"})
    data_vars["prescribed"] = ("vertex", prescribed, {
        "flag_values": np.array([0, 1], dtype=np.int8), "flag_meanings": "free prescribed",
        "mesh": "mesh", "location": "node",
        "long_name": "whether the vertex trajectory is prescribed"})
    if tissue.space.periodic:
        data_vars["box_size"] = ("spatial", np.asarray(tissue.box, dtype=float),
                                 {"long_name": "periodic box size", "units": length_units})
    ds = xr.Dataset(data_vars, coords={
        "spatial": ("spatial", axes, {"long_name": "spatial component"})})
    for name in ("node_x", "node_y", "node_z", "box_size"):
        if name in ds:
            ds[name].encoding["_FillValue"] = None
    ds.attrs["Conventions"] = MESH_CONVENTIONS
    if length_units == "a_hex":
        model_units(ds)
    if sphere:
        ds.attrs["sphere_radius"] = float(tissue.space.radius)
    return ds


def _mesh_variable(ds: xr.Dataset) -> xr.DataArray:
    for var in ds.variables.values():
        if var.attrs.get("cf_role") == "mesh_topology":
            return var
    raise TissueError("no mesh: no variable has cf_role = 'mesh_topology'")


def _variable(ds: xr.Dataset, name: str) -> np.ndarray:
    if name not in ds.variables:
        raise TissueError(f"missing variable {name!r}")
    return np.asarray(ds[name].values)


def _connectivity(ds: xr.Dataset, name: str, start_index: int) -> tuple[np.ndarray, np.ndarray]:
    """Valid-entry mask and 0-based vertex ids of the face-node connectivity, shapes (C, kmax).

    Accepts the undecoded form (integers with ``_FillValue``) and the decoded one (floats with
    NaN in the padding, as xarray gives with ``mask_and_scale=True``).
    """
    raw = _variable(ds, name)
    var = ds[name]
    if raw.ndim != 2:
        raise TissueError(f"{name!r} must have 2 dimensions (cell, max_cell_vertices), got "
                          f"{raw.ndim}")
    fill = var.attrs.get("_FillValue", var.encoding.get("_FillValue", FILL))
    if np.issubdtype(raw.dtype, np.floating):
        valid = np.isfinite(raw)
        filled = np.where(valid, raw, fill)
        nonint = filled != np.round(filled)
        if nonint.any():
            c = int(np.flatnonzero(nonint.any(axis=1))[0])
            raise TissueError(f"cell {c}: {name!r} holds a non-integer vertex id")
        vals = filled.astype(np.int64)
    elif np.issubdtype(raw.dtype, np.integer):
        vals = raw.astype(np.int64)
    else:
        raise TissueError(f"{name!r} must hold integers, got {raw.dtype}")
    valid = vals != int(fill)
    gap = ~valid[:, :-1] & valid[:, 1:]
    if gap.any():
        c = int(np.flatnonzero(gap.any(axis=1))[0])
        raise TissueError(f"cell {c}: {name!r} has fill values before its last vertex")
    return valid, vals - int(start_index)


def tissue_from_dataset(ds: xr.Dataset, *, validate: bool = True) -> Tissue:
    """Rebuild a tissue from a UGRID mesh dataset (as made by :func:`mesh_dataset`).

    Parameters
    ----------
    ds : xarray.Dataset
        Holds a ``cf_role = "mesh_topology"`` variable whose ``node_coordinates`` and
        ``face_node_connectivity`` name the vertex positions and the cells; optionally
        ``cell_shifts`` (cell, max_cell_vertices, spatial), ``box_size`` (spatial) and
        ``prescribed`` (vertex). The connectivity may be undecoded (``mask_and_scale=False``) or
        decoded to floats with NaN padding.
    validate : bool
        Run :func:`~vertexpulse.tissue.validation.check_tissue`.

    Returns
    -------
    Tissue

    Raises
    ------
    TissueError
        A missing variable or attribute, inconsistent shapes, or a tissue that does not validate.
    """
    mesh = _mesh_variable(ds)
    coords = str(mesh.attrs.get("node_coordinates", "")).split()
    if len(coords) != 2:
        raise TissueError(f"mesh attribute node_coordinates must name 2 variables, got "
                          f"{mesh.attrs.get('node_coordinates')!r}")
    conn_name = mesh.attrs.get("face_node_connectivity")
    if not conn_name:
        raise TissueError("mesh has no face_node_connectivity attribute")
    if conn_name not in ds.variables:
        raise TissueError(f"missing variable {conn_name!r}")
    x, y = (_variable(ds, name).astype(float) for name in coords)
    if x.ndim != 1 or x.shape != y.shape:
        raise TissueError(f"node coordinates {coords[0]!r} and {coords[1]!r} must be 1-D of equal "
                          f"length, got shapes {x.shape} and {y.shape}")
    start = ds[conn_name].attrs.get("start_index", mesh.attrs.get("start_index", 0))
    valid, vals = _connectivity(ds, conn_name, int(start))
    sizes = valid.sum(axis=1)
    splits = np.cumsum(sizes)[:-1]
    cells = np.split(vals[valid], splits)
    shifts = None
    if "cell_shifts" in ds.variables:
        sh = np.asarray(ds["cell_shifts"].values)
        if sh.shape != valid.shape + (2,):
            raise TissueError(f"'cell_shifts' has shape {sh.shape}, expected {valid.shape + (2,)}")
        shifts = np.split(sh[valid], splits)
    box = None
    if "box_size" in ds.variables:
        box = _variable(ds, "box_size").astype(float)
        if box.shape != (2,) or not np.all(np.isfinite(box) & (box > 0)):
            raise TissueError(f"'box_size' must be two positive finite lengths, got {box}")
    prescribed = None
    if "prescribed" in ds.variables:
        flag = _variable(ds, "prescribed")
        if flag.shape != x.shape:
            raise TissueError(f"'prescribed' has shape {flag.shape}, expected {x.shape}")
        prescribed = np.flatnonzero(flag != 0)
    return Tissue.from_cells(np.stack([x, y], axis=1), cells, shifts, box=box,
                             prescribed=prescribed, validate=validate)


def read_tissue_netcdf(path) -> Tissue:
    """Read and validate a tissue from a UGRID netCDF file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Tissue

    Raises
    ------
    TissueError
        ``"<path>: <problem>"`` for a file that is not netCDF, lacks the mesh, or holds a tissue
        that does not validate.
    """
    name = os.fspath(path)
    if not Path(path).exists():
        raise FileNotFoundError(name)
    try:
        ds = xr.open_dataset(path, engine="netcdf4", mask_and_scale=False)
    except (OSError, ValueError) as err:
        raise TissueError(f"{name}: not a readable netCDF file ({err})") from err
    with ds:
        try:
            return tissue_from_dataset(ds.load())
        except TissueError as err:
            raise _prefixed(name, err) from err


def write_tissue_netcdf(tissue: Tissue, path) -> None:
    """Validate a tissue and write its mesh, atomically, as a UGRID netCDF4 file.

    Parameters
    ----------
    tissue : Tissue
    path : str or os.PathLike

    Raises
    ------
    TissueError
        If the tissue does not pass :func:`~vertexpulse.tissue.validation.check_tissue` (nothing is
        written).
    """
    check_tissue(tissue)
    ds = output_conventions(mesh_dataset(tissue))
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, mode="w", engine="netcdf4", format="NETCDF4")


# ================================================================================================
# run datasets
# ================================================================================================
def write_dataset(ds: xr.Dataset, path) -> Path:
    """Write a run (or any) dataset as netCDF4, atomically: a failed write leaves no file and
    the previous one, if any, as it was.

    Every file gets the package's output conventions on the way: coordinates without
    ``_FillValue``, and every index variable (``_FillValue == -1``) as int32 with -1 in place
    of any NaN (README, "Output").

    Raises
    ------
    OSError
        Naming the file: the system's error, or the netCDF library's failure to write (a full
        disk shows as its ``RuntimeError``).

    Parameters
    ----------
    ds : xarray.Dataset
    path : str or os.PathLike

    Returns
    -------
    pathlib.Path
        The path written.
    """
    path = Path(path)
    ds = output_conventions(ds)
    with atomic_path(path) as tmp:
        try:
            ds.to_netcdf(tmp, mode="w", engine="netcdf4", format="NETCDF4")
        except RuntimeError as exc:
            # netCDF4 reports a full disk or a lost folder as RuntimeError ("NetCDF: HDF
            # error"), not OSError: name the file and the likely cause
            raise OSError(f"{path}: the netCDF library could not write it ({exc}); nothing was "
                          "replaced (is the disk full, or the folder gone?)") from None
    return path


def read_dataset(path) -> xr.Dataset:
    """Open a run dataset written by :func:`write_dataset` (loaded into memory, file closed).

    Raises
    ------
    OSError
        Naming the file when it is missing or not netCDF.
    """
    path = Path(path)
    try:
        with xr.open_dataset(path, engine="netcdf4", mask_and_scale=False) as ds:
            return ds.load()
    except (OSError, ValueError) as exc:
        raise OSError(f"{path}: cannot read a netCDF run dataset ({exc})") from None
