"""Property-based tests (hypothesis): random mutations of valid inputs give either a valid object or
one of the package's own errors (:mod:`vertexpulse.errors`), never another exception.

Inputs: scene TOML files (:func:`vertexpulse.app.load_scene`, then :func:`~vertexpulse.app.build`
for the scenes that build quickly), tissue JSON files (:func:`vertexpulse.io.read_tissue_json`),
tracked-tissue netCDF files (:func:`vertexpulse.paper.read_tracks`) and pulse tables in the
killifish text format (:func:`vertexpulse.paper.read_pulse_table`).
"""

from __future__ import annotations

import copy
import json
import re
import warnings

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vertexpulse.app import DEFAULT_SCENE, build, load_scene
from vertexpulse.errors import VertexPulseError
from vertexpulse.io import read_tissue_json, write_tissue_json
from vertexpulse.paper import (fan_areas_perimeters, read_pulse_table, read_tracks,
                               validate_tracks, write_tracks)
from vertexpulse.tissue import Tissue, builders

#: The profile (tests/conftest.py) decides whether examples are fixed ("fixed", the default) or
#: freshly drawn ("explore": ``--hypothesis-profile=explore``, 500 examples).
SETTINGS = settings(deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

#: Values a mutation may put in place of a value (TOML/JSON spellings).
ODD_VALUES = ["0", "-1", "1e400", "-1e400", "nan", "inf", "1e-300", "3.5", "7", "494", "1e9",
              '"x"', '""', '"central"', '"file"', "[]", "[1, 2]", "[-3]", "true", "false", "{}",
              "null", '"\\u00e9"', "[[]]"]

SCENE = DEFAULT_SCENE + """
[solver]
method = "cvode-bdf"
rtol = 1e-6

[[pulses]]
cell = 3
quantity = "P"
t0 = 1.0
duration = 2.0
amplitude = 0.3
"""


def _mutate_text(text: str, ops) -> str:
    """Apply edit operations (drawn by :func:`text_ops`) to a text."""
    for op, a, b in ops:
        n = max(len(text), 1)
        if op == "replace":
            i = a % n
            text = text[:i] + b + text[i + 1:]
        elif op == "insert":
            i = a % n
            text = text[:i] + b + text[i:]
        elif op == "delete":
            i = a % n
            text = text[:i] + text[i + 1 + len(b):]
        elif op == "value":                   # replace the value of one `key = value` line
            lines = text.split("\n")
            k = a % len(lines)
            if "=" in lines[k]:
                lines[k] = lines[k].split("=")[0] + "= " + b
            text = "\n".join(lines)
        elif op == "line":                    # duplicate or drop a line
            lines = text.split("\n")
            k = a % len(lines)
            lines = lines[:k] + ([lines[k]] * 2 if b else []) + lines[k + 1:]
            text = "\n".join(lines)
        elif op == "number":                  # replace one number (JSON/TOML/table)
            nums = list(re.finditer(r"-?\d+(\.\d+)?([eE][-+]?\d+)?", text))
            if nums:
                m = nums[a % len(nums)]
                text = text[:m.start()] + b + text[m.end():]
    return text


def text_ops(max_ops: int = 4):
    small = st.text(alphabet='=[]{}",.:#-\n 0123456789aeflnrstux\\', max_size=6)
    op = st.one_of(
        st.tuples(st.just("replace"), st.integers(0, 10 ** 6), small),
        st.tuples(st.just("insert"), st.integers(0, 10 ** 6), small),
        st.tuples(st.just("delete"), st.integers(0, 10 ** 6), small),
        st.tuples(st.just("value"), st.integers(0, 10 ** 6), st.sampled_from(ODD_VALUES)),
        st.tuples(st.just("line"), st.integers(0, 10 ** 6), st.booleans()),
        st.tuples(st.just("number"), st.integers(0, 10 ** 6), st.sampled_from(ODD_VALUES)),
    )
    return st.lists(op, min_size=1, max_size=max_ops)


def _clean(call):
    """Run ``call``; a vertexpulse error is a clean refusal, anything else fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")             # numerical warnings of odd values are fine
        try:
            return call()
        except VertexPulseError as exc:
            assert str(exc) and "\n" not in str(exc).strip(), repr(exc)
            return exc


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("properties")


# -- scenes ---------------------------------------------------------------------------------------
def _quick_to_build(scene: dict) -> bool:
    t = scene["tissue"]
    return t["kind"] == "hexagon" or (t["kind"] == "voronoi" and builders.embedded_centres_key(
        t["cells"], t["box"] or builders.voronoi_box(t["cells"]), t["phi"], t["seed"],
        t["sweeps"]) is not None)


@SETTINGS
@given(ops=text_ops(), bad_byte=st.booleans())
def test_mutated_scene_is_a_scene_or_a_scene_error(folder, ops, bad_byte):
    data = _mutate_text(SCENE, ops).encode()
    if bad_byte:
        data = data[:len(data) // 2] + b"\xff\xfe" + data[len(data) // 2:]
    path = folder / "scene.toml"
    path.write_bytes(data)
    scene = _clean(lambda: load_scene(path))
    if isinstance(scene, dict) and _quick_to_build(scene):
        _clean(lambda: build(scene))


# -- tissue JSON ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tissue_json(folder):
    path = folder / "valid.json"
    write_tissue_json(builders.flower(noise=0.05, seed=1), path)
    return path.read_text()


@SETTINGS
@given(ops=text_ops(), bad_byte=st.booleans())
def test_mutated_tissue_json_text_is_a_tissue_or_a_tissue_error(folder, tissue_json, ops,
                                                                bad_byte):
    data = _mutate_text(tissue_json, ops).encode()
    if bad_byte:
        data = b"\xff" + data
    path = folder / "tissue.json"
    path.write_bytes(data)
    out = _clean(lambda: read_tissue_json(path))
    assert isinstance(out, (Tissue, VertexPulseError))


_JSON_VALUES = st.sampled_from([0, -1, 1, 2.5, 1e308, -1e308, "x", None, [], [0], [[0, 1]], {},
                                True, 10 ** 20, [0.0, float("nan")]])


@SETTINGS
@given(edits=st.lists(st.tuples(st.integers(0, 10 ** 6), st.integers(0, 10 ** 6), _JSON_VALUES,
                                st.sampled_from(["set", "del", "swap", "dup"])),
                      min_size=1, max_size=3))
def test_structurally_mutated_tissue_json_is_a_tissue_or_a_tissue_error(folder, tissue_json,
                                                                        edits):
    data = json.loads(tissue_json)
    for i, j, value, how in edits:
        # a fresh copy: the sampled values are shared objects, and a 'swap' of a value set
        # by an earlier edit into itself made a circular structure (json.dumps failed)
        value = copy.deepcopy(value)
        keys = sorted(data) if isinstance(data, dict) else []
        if not keys:
            break
        key = keys[i % len(keys)]
        entry = data[key]
        if how == "del":
            del data[key]
        elif how == "set" or not isinstance(entry, list) or not entry:
            data[key] = value
        elif how == "swap":
            k = j % len(entry)
            entry[k], entry[0] = entry[0], value if isinstance(entry[k], list) else entry[k]
        else:
            entry.append(entry[j % len(entry)])
    path = folder / "tissue.json"
    path.write_text(json.dumps(data))
    out = _clean(lambda: read_tissue_json(path))
    assert isinstance(out, (Tissue, VertexPulseError))


# -- tracked tissues ------------------------------------------------------------------------------
def _tracked():
    """A fan of six triangles on a sphere of radius 100, three frames (as tests/test_tracks.py)."""
    ang = np.arange(6) * np.pi / 3
    xy = np.vstack([[0, 0], 20 * np.column_stack([np.cos(ang), np.sin(ang)])])
    frames = []
    for f in range(3):
        p = xy * (1 + 0.1 * f)
        frames.append(np.column_stack([p, np.sqrt(100.0 ** 2 - (p ** 2).sum(axis=1))]))
    positions = np.stack(frames)
    cells = [np.array([0, 1 + k, 1 + (k + 1) % 6]) for k in range(6)]
    areas, perims = fan_areas_perimeters(positions, cells)
    return validate_tracks(0.2 * np.arange(3), positions, cells, np.arange(1, 7),
                           border_cells=[0, 1], areas=areas, perimeters=perims)


@pytest.fixture(scope="module")
def tracks_ds(folder):
    path = write_tracks(_tracked(), folder / "valid_tracks.nc")
    with xr.open_dataset(path, mask_and_scale=False) as ds:
        return ds.load()


_NUMBERS = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -1.0, 1e300, -5.0, 7.0, 100.0, 3.0])


@SETTINGS
@given(edits=st.lists(st.tuples(st.integers(0, 10 ** 6), st.integers(0, 10 ** 6), _NUMBERS,
                                st.sampled_from(["value", "drop", "float", "attrs", "cut"])),
                      min_size=1, max_size=3))
def test_mutated_tracks_file_is_a_tracked_tissue_or_a_tissue_error(folder, tracks_ds, edits):
    ds = tracks_ds.copy(deep=True)
    for i, j, value, how in edits:
        names = sorted(v for v in ds.data_vars if ds[v].size)
        if not names:
            break
        name = names[i % len(names)]
        var = ds[name]
        if how == "drop":
            ds = ds.drop_vars(name)
        elif how == "float":
            ds[name] = var.astype(float)
        elif how == "attrs":
            ds[name].attrs = {}
        elif how == "cut" and "time" in var.dims and ds.sizes["time"] > 1:
            ds = ds.isel(time=slice(0, -1))
        else:
            flat = np.array(var.values, copy=True).reshape(-1)
            if np.issubdtype(flat.dtype, np.integer):
                value = int(np.clip(np.nan_to_num(value), -10, 10))
            elif not np.issubdtype(flat.dtype, np.floating):
                continue
            flat[j % flat.size] = value
            ds[name] = (var.dims, flat.reshape(var.shape), var.attrs)
    path = folder / "tracks.nc"
    path.unlink(missing_ok=True)
    ds.to_netcdf(path, engine="netcdf4")
    _clean(lambda: read_tracks(path))


PULSES = "\n".join(["# cell t0 dT on C1 fraction", "0 0.0 1.0 1 0.5 0.5", "3 0.4 2.0 0 -0.2 0.3",
                    "4 1.0 0.5 1 0.1 0.7"]) + "\n"


@SETTINGS
@given(ops=text_ops())
def test_mutated_pulse_table_is_a_table_or_a_tissue_error(folder, ops):
    path = folder / "pulses.txt"
    path.write_text(_mutate_text(PULSES, ops), encoding="utf-8")
    out = _clean(lambda: read_pulse_table(path, 5))
    assert isinstance(out, (np.ndarray, VertexPulseError))
