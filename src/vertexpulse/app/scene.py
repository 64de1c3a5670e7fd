"""Scenes: a TOML description of one run, checked strictly, resolved, and built into objects.

A scene has the tables ``[tissue]``, ``[mechanics]``, ``[protocol]``, ``[activity]``,
``[plasticity]``, ``[expansion]``, ``[[pulses]]``, ``[solver]``, ``[t1]`` (T1 transitions:
:data:`vertexpulse.solve.T1_OPTIONS`) and ``[output]``. Every key has a
type and a default (see :data:`SCHEMA`); an unknown key, a wrong type or a value out of range
raises one :class:`~vertexpulse.errors.SceneError` naming the key (and, for a key with a set of
values, the allowed ones). The ``[solver]`` table is the scene part of the solver options'
one definition, :data:`vertexpulse.solve.OPTIONS`; ``[[pulses]]`` quantities are
:data:`vertexpulse.physics.PULSE_QUANTITIES` and ``output.shape`` the ellipse fits of
:data:`vertexpulse.physics.METHODS`. :func:`resolve` fills the
defaults; the resolved scene is stored with every run so that it can be rerun exactly.

Resources are bounded before anything is built: :func:`resolve` estimates the memory of the run's
outputs (:func:`output_size_gib`, from the output times and the tissue's vertices and cells) and
refuses a run above ``output.max_gib`` (default 4 GiB) with the estimate and that key; a tissue
file is counted when :func:`build` reads it. A Voronoi tissue of any ``tissue.cells`` gets the box
of :func:`vertexpulse.tissue.voronoi_box` (mean cell area ``3 sqrt(3) / 2``), or
``tissue.box = [Lx, Ly]``.

The embedded default scene (:data:`DEFAULT_SCENE`) is the 494-cell irregular tissue with
perimeter activity on its most central cell.
"""

from __future__ import annotations

import copy
import math
import warnings
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from vertexpulse.errors import (ParameterError, SceneError, SceneWarning, TissueError,
                                check_choice, check_number)
from vertexpulse.io.formats import read_text_input, read_tissue_json, read_tissue_netcdf
from vertexpulse.model.model import VertexModel
from vertexpulse.physics.activity import PULSE_QUANTITIES, Protocol, Pulse
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.physics.shape import METHODS as SHAPE_METHODS
from vertexpulse.solve.options import (OPTIONS, T1_OPTIONS, SolverOptions, T1Options,
                                       check_fixed_steps)
from vertexpulse.tissue.builders import hexagon, lattice_shape, regular_tissue, voronoi_tissue
from vertexpulse.tissue.voronoi import monte_carlo_move_seconds

__all__ = ["SCHEMA", "PULSE_SCHEMA", "TISSUE_KINDS", "DEFAULT_SCENE", "load_scene", "parse_scene",
           "resolve", "to_toml", "BuiltScene", "build", "build_tissue", "set_key", "set_keys",
           "output_size_gib", "check_output_size"]

_NUM = (int, float)
#: The most Monte Carlo moves (``tissue.sweeps`` x ``tissue.cells``) a Voronoi tissue is given:
#: 1e8, about 11 minutes on the project's 2-core machine with the numpy moves, 1 minute with the
#: compiled ones (:data:`vertexpulse.tissue.voronoi.MOVE_SECONDS`).
MAX_MONTE_CARLO_MOVES = 100_000_000
#: Monte Carlo moves above which building a Voronoi tissue first says how long it will take
#: (5e6: 3-30 s here, plus the disks' growth), so that a long build is not taken for a hang.
NOTICE_MONTE_CARLO_MOVES = 5_000_000
#: The largest ``|amplitude| x duration`` of a pulse: the relative change of the reference
#: it can make: 1e3 times the reference's own size.
MAX_PULSE_CHANGE = 1e3
#: The shortest ``protocol.t_final`` (model time units): 1e-9 of the relaxation time.
MIN_T_FINAL = 1e-9
#: Tissue builders of ``tissue.kind``.
TISSUE_KINDS = ("voronoi", "hexagonal", "hexagon", "file")
_SCENE_TYPES = {float: _NUM, int: int, str: str, bool: bool}


def _solver_table() -> dict[str, tuple]:
    """The ``[solver]`` table of :data:`SCHEMA`, from the options' definition."""
    return {o.name: (_SCENE_TYPES[o.kind], o.default,
                     (o.scene_choices or o.choices) or o.bound or None, o.doc)
            for o in OPTIONS if o.in_scene}

# table -> key -> (types, default, check, description)
SCHEMA: dict[str, dict[str, tuple]] = {
    "tissue": {
        "kind": (str, "voronoi", TISSUE_KINDS, "tissue builder"),
        "cells": (int, 494, "positive", "number of cells (voronoi; hexagonal: see "
                  "vertexpulse.tissue.lattice_shape)"),
        "cols": (int, 0, "nonnegative", "hexagonal: cells per row (0: from cells)"),
        "rows": (int, 0, "nonnegative", "hexagonal: rows (0: from cells)"),
        "noise": (_NUM, 0.1, "nonnegative", "hexagonal: vertex noise sigma"),
        "phi": (_NUM, 0.71, "fraction", "voronoi: hard-disk area fraction"),
        "box": (list, [], None, "voronoi: periodic box [Lx, Ly] (empty: from the cell count, "
                "mean cell area 3 sqrt(3)/2)"),
        "sweeps": (int, 1000, "nonnegative", "voronoi: Monte Carlo sweeps at fixed phi"),
        "side": (_NUM, 1.0, "positive", "hexagon: side"),
        "seed": (int, 1, "seed", "random seed (0 <= seed < 2**63: it is stored in the outputs "
                                 "as a 64-bit integer)"),
        "file": (str, "", None, "file: path of a JSON or netCDF tissue"),
    },
    "mechanics": {
        "K_A": (_NUM, 1.0, "positive", "area modulus"),
        "K_P": (_NUM, 0.5, "nonnegative", "perimeter modulus (p)"),
        "J": (_NUM, 0.1, "nonnegative", "line tension (j), each edge once"),
    },
    "protocol": {
        "t_relax": (_NUM, 5.0, "nonnegative", "time of the step activity"),
        "t_final": (_NUM, 10.0, "positive", "final time"),
        "output_dt": (_NUM, 0.1, "positive", "output interval"),
    },
    "activity": {
        "cells": ((list, str), "central", None, "target cells: a list of ids or 'central'"),
        "alpha_A": (_NUM, 0.0, "fraction", "medial activity"),
        "alpha_P": (_NUM, 0.0, "fraction", "perimeter activity"),
    },
    "plasticity": {
        "nu_A": (_NUM, 0.0, "nonnegative", "area plasticity rate"),
        "nu_P": (_NUM, 0.0, "nonnegative", "perimeter plasticity rate"),
    },
    "expansion": {
        "m_A": (_NUM, 0.0, None, "area expansion rate"),
        "m_P": (_NUM, 0.0, None, "perimeter expansion rate"),
    },
    "solver": _solver_table(),
    "t1": {o.name: (_SCENE_TYPES[o.kind], o.default, o.bound or None, o.doc)
           for o in T1_OPTIONS if o.in_scene},
    "output": {
        "shape": (str, "area", SHAPE_METHODS, "ellipse fit for anisotropy"),
        "max_gib": (_NUM, 4.0, "positive", "largest estimated memory of the run's outputs "
                    "(GiB); a larger run is refused before it starts"),
    },
}
PULSE_SCHEMA = {
    "cell": (int, None, "nonnegative", "cell id"),
    "quantity": (str, "P", PULSE_QUANTITIES, "medial (A) or perimeter (P)"),
    "t0": (_NUM, None, "nonnegative", "start"),
    "duration": (_NUM, None, "positive", "total duration dT"),
    "amplitude": (_NUM, None, None, "C1, relative rate"),
    "fraction": (_NUM, 0.5, "open_fraction", "contracting fraction phi"),
}

DEFAULT_SCENE = """\
# vertexpulse default scene: 494-cell irregular tissue, perimeter activity on the central cell.
[tissue]
kind = "voronoi"
cells = 494
seed = 1

[mechanics]
K_A = 1.0
K_P = 0.5
J = 0.1

[protocol]
t_relax = 5.0
t_final = 10.0
output_dt = 0.1

[activity]
cells = "central"
alpha_A = 0.0
alpha_P = 0.5
"""


def _type_name(types) -> str:
    if types == _NUM:
        return "a number"
    types = types if isinstance(types, tuple) else (types,)
    names = {int: "an integer", float: "a number", str: "a string", list: "a list",
             bool: "true or false"}
    return " or ".join(names.get(t, t.__name__) for t in types)


def _check_value(where: str, value, spec):
    types, _, check, _ = spec
    tt = types if isinstance(types, tuple) else (types,)
    if isinstance(value, bool) != (bool in tt) or not isinstance(value, tt):
        raise SceneError(f"{where} must be {_type_name(types)}, got {value!r}")
    if isinstance(check, tuple):
        check_choice(where, value, check, SceneError)
    elif isinstance(value, _NUM) and not isinstance(value, bool):
        check_number(where, value, check or "", SceneError)


def parse_scene(data: dict, source: str = "scene") -> dict:
    """Check a scene dictionary against :data:`SCHEMA` and return the resolved scene.

    Raises
    ------
    SceneError
        Naming ``source`` and the offending key.
    """
    try:
        return resolve(data)
    except SceneError as exc:
        raise SceneError(f"{source}: {exc}") from None


def resolve(data: dict) -> dict:
    """Fill every default; return a new dictionary (unchecked cross-references such as target
    cells are checked by :func:`build`)."""
    if not isinstance(data, dict):
        raise SceneError("a scene is a TOML table")
    out: dict = {}
    for table in data:
        if table not in SCHEMA and table != "pulses":
            raise SceneError(f"unknown table [{table}] (known: "
                             f"{', '.join(list(SCHEMA) + ['pulses'])})")
    for table, keys in SCHEMA.items():
        given = data.get(table, {})
        if not isinstance(given, dict):
            raise SceneError(f"[{table}] must be a table")
        for key in given:
            if key not in keys:
                raise SceneError(f"unknown key '{table}.{key}' (known: {', '.join(keys)})")
        res = {}
        for key, spec in keys.items():
            if key in given:
                val = given[key]
                _check_value(f"{table}.{key}", val, spec)
                if spec[0] == _NUM:
                    val = float(val)
            else:
                val = copy.deepcopy(spec[1])
            res[key] = val
        out[table] = res
    cells = out["activity"]["cells"]
    if isinstance(cells, str):
        if cells != "central":
            raise SceneError(f"activity.cells must be a list of cell ids or 'central', got "
                             f"{cells!r}")
    else:
        for c in cells:
            if isinstance(c, bool) or not isinstance(c, int) or c < 0:
                raise SceneError(f"activity.cells must hold non-negative integers, got {c!r}")
    pulses = data.get("pulses", [])
    if not isinstance(pulses, list):
        raise SceneError("pulses must be an array of tables [[pulses]]")
    out["pulses"] = []
    for i, p in enumerate(pulses):
        if not isinstance(p, dict):
            raise SceneError(f"pulses[{i}] must be a table")
        for key in p:
            if key not in PULSE_SCHEMA:
                raise SceneError(f"unknown key 'pulses[{i}].{key}' (known: "
                                 f"{', '.join(PULSE_SCHEMA)})")
        res = {}
        for key, spec in PULSE_SCHEMA.items():
            if key not in p:
                if spec[1] is None:
                    raise SceneError(f"pulses[{i}] needs '{key}'")
                res[key] = spec[1]
                continue
            _check_value(f"pulses[{i}].{key}", p[key], spec)
            res[key] = float(p[key]) if spec[0] == _NUM else p[key]
        change = abs(res["amplitude"]) * res["duration"]
        if change > MAX_PULSE_CHANGE:
            raise SceneError(
                f"pulses[{i}]: amplitude {res['amplitude']:g} over duration "
                f"{res['duration']:g} changes the reference {res['quantity']}0 by up to "
                f"{change:.3g} times its size (|C1| dT; Eq. 6: dX0/dt = C1 X0(0) s(t)), more "
                f"than {MAX_PULSE_CHANGE:g}: no cell means that")
        out["pulses"].append(res)
    t = out["tissue"]
    if t["kind"] == "file" and not t["file"]:
        raise SceneError("tissue.kind = 'file' needs tissue.file")
    t["box"] = _check_box(t["box"], t["kind"])
    for key in ("cols", "rows"):
        if t[key] and t["kind"] != "hexagonal":
            raise SceneError(f"tissue.{key} applies to kind = 'hexagonal', not {t['kind']!r}")
    pr = out["protocol"]
    if pr["t_final"] < MIN_T_FINAL:
        raise SceneError(f"protocol.t_final = {pr['t_final']:g} is below {MIN_T_FINAL:g}: the "
                         "model's time unit is the relaxation time (tau = 1), and a run of less "
                         "than a billionth of it changes nothing the solvers resolve")
    if pr["t_relax"] > pr["t_final"]:
        raise SceneError(f"protocol.t_relax ({pr['t_relax']}) is after protocol.t_final "
                         f"({pr['t_final']})")
    so = out["solver"]
    try:
        check_fixed_steps(so["method"], so["dt"], so["max_steps"], 0.0, pr["t_final"])
    except ParameterError as exc:
        raise SceneError(str(exc)) from None
    size = _tissue_size(t)
    if size is not None:
        check_output_size(out, *size)
    if t["kind"] == "voronoi" and t["sweeps"] * t["cells"] > MAX_MONTE_CARLO_MOVES:
        moves = t["sweeps"] * t["cells"]
        raise SceneError(
            f"tissue.sweeps = {t['sweeps']}: {moves:.3g} Monte Carlo moves for {t['cells']} "
            f"cells (about {moves * monte_carlo_move_seconds() / 60:.3g} min here), more than the "
            f"{MAX_MONTE_CARLO_MOVES:.0e} a tissue is given; the default 1000 sweeps equilibrate "
            "the hard disks (model note), or build the tissue once and give it as "
            "tissue.kind = 'file'")
    return out


def _check_box(box: list, kind: str) -> list:
    """``tissue.box``: empty, or two positive finite lengths (voronoi only)."""
    if not box:
        return []
    if kind != "voronoi":
        raise SceneError(f"tissue.box applies to kind = 'voronoi', not {kind!r}")
    if len(box) != 2 or not all(isinstance(x, _NUM) and not isinstance(x, bool)
                                and np.isfinite(x) and x > 0 for x in box):
        raise SceneError(f"tissue.box must be two positive lengths [Lx, Ly], got {box!r}")
    return [float(x) for x in box]


#: Bytes of a run per vertex and per cell at every output time: the recorded state (2 floats per
#: vertex, A0 and P0 per cell), its copy in the dataset (positions; area, perimeter, anisotropy,
#: A0, P0 per cell), 8 bytes each.
_BYTES_PER_VERTEX, _BYTES_PER_CELL = 4 * 8, 7 * 8
#: Bytes per cell that do not grow with the output times (topology, Jacobian pattern and
#: factorisation, tissue checks): a generous estimate.
_STATIC_BYTES_PER_CELL = 4096


def _tissue_size(spec: dict) -> tuple[int, int] | None:
    """``(vertices, cells)`` of a resolved ``[tissue]`` table without building it (None for a
    tissue file: counted when read). Periodic tissues with three-fold vertices have
    ``V = 2 C``."""
    kind = spec["kind"]
    if kind == "hexagon":
        return 6, 1
    if kind == "file":
        return None
    cells = spec["cells"]
    if kind == "hexagonal" and spec["cols"] and spec["rows"]:
        cells = spec["cols"] * spec["rows"]
    return 2 * cells, cells


def output_size_gib(scene: dict, n_vertices: int, n_cells: int) -> float:
    """Estimated memory of a run of a resolved scene, in GiB (``2**30`` bytes).

    ``T (32 V + 56 C) + 4096 C`` bytes: ``T = t_final / output_dt + 2`` output times (one more
    than the grid has, for the rounding of the last one), each
    holding the recorded state and its copy in the dataset (:data:`_BYTES_PER_VERTEX`,
    :data:`_BYTES_PER_CELL`), plus the per-cell structures of the model and the solver.
    """
    pr = scene["protocol"]
    n_times = pr["t_final"] / pr["output_dt"] + 2.0
    per_time = _BYTES_PER_VERTEX * float(n_vertices) + _BYTES_PER_CELL * float(n_cells)
    return (n_times * per_time + _STATIC_BYTES_PER_CELL * float(n_cells)) / 2.0 ** 30


def check_output_size(scene: dict, n_vertices: int, n_cells: int) -> None:
    """Refuse a run whose estimated memory (:func:`output_size_gib`) exceeds
    ``output.max_gib``, before anything is allocated.

    Raises
    ------
    SceneError
        Giving the estimate, the output times, vertices and cells, and the key that raises the
        limit.
    """
    gib = output_size_gib(scene, n_vertices, n_cells)
    limit = scene["output"]["max_gib"]
    if gib > limit:
        pr = scene["protocol"]
        n_times = pr["t_final"] / pr["output_dt"] + 2.0        # as output_size_gib counts them
        raise SceneError(
            f"the run would need about {gib:.3g} GiB ({n_times:.4g} output times of "
            f"{n_vertices} vertices and {n_cells} cells), more than output.max_gib = {limit:g}; "
            "raise output.max_gib, or make protocol.output_dt larger, protocol.t_final smaller "
            "or the tissue smaller")


def load_scene(path: str | Path | None) -> dict:
    """Read and resolve a TOML scene; ``None`` gives the embedded default."""
    if path is None:
        return parse_scene(tomllib.loads(DEFAULT_SCENE), "default scene")
    path = Path(path)
    text = read_text_input(path, SceneError, "scene")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise SceneError(f"{path}: TOML nested too deeply to be a scene") from None
    scene = parse_scene(data, str(path))
    if scene["tissue"]["kind"] == "file":
        f = Path(scene["tissue"]["file"])
        if not f.is_absolute():
            scene["tissue"]["file"] = str((path.parent / f).resolve())
    return scene


def set_keys(scene: dict, values: dict, what: str = "key") -> dict:
    """A copy of a resolved scene with dotted keys set (``{"mechanics.K_P": 1.0}``), checked
    once: all keys are set before the scene is resolved, so that keys checked together
    (``t_relax`` and ``t_final``) can change together.

    Raises
    ------
    SceneError
        A key not of the form TABLE.KEY (``what`` names where it came from), an unknown table or
        key, a wrong type or a value out of range.
    """
    data = copy.deepcopy(scene)
    for dotted, value in values.items():
        table, _, key = dotted.partition(".")
        if table not in SCHEMA or not key or "." in key:
            raise SceneError(f"{what} {dotted!r}: expected TABLE.KEY with TABLE one of "
                             f"{', '.join(SCHEMA)}")
        data[table][key] = copy.deepcopy(value)
    return resolve(data)


def set_key(scene: dict, dotted: str, value) -> dict:
    """A copy of a resolved scene with ``table.key`` set to ``value`` (checked again)."""
    return set_keys(scene, {dotted: value})


def to_toml(scene: dict) -> str:
    """The resolved scene as TOML text."""
    data = {k: v for k, v in scene.items() if not (k == "pulses" and not v)}
    return tomli_w.dumps(data)


@dataclass
class BuiltScene:
    """Objects built from a resolved scene."""

    scene: dict
    tissue: object
    model: object
    options: object
    output_times: np.ndarray
    t1: T1Options = T1Options()


def build_tissue(spec: dict):
    """The tissue of a resolved ``[tissue]`` table."""
    kind = spec["kind"]
    if kind == "hexagon":
        return hexagon(spec["side"])
    if kind == "hexagonal":
        cols, rows = spec["cols"], spec["rows"]
        if not cols or not rows:
            shape = lattice_shape(spec["cells"])
            if shape is None:
                raise SceneError(f"tissue.cells = {spec['cells']}: no hexagonal lattice of that "
                                 "many cells (3 or more columns, an even number of 4 or more "
                                 "rows) is nearly square; give tissue.cols and tissue.rows")
            cols, rows = shape
        return regular_tissue(cols, rows, noise=spec["noise"], seed=spec["seed"])
    if kind == "voronoi":
        moves = spec["sweeps"] * spec["cells"]
        if moves > NOTICE_MONTE_CARLO_MOVES:
            minutes = moves * monte_carlo_move_seconds() / 60
            warnings.warn(
                f"building a Voronoi tissue of {spec['cells']} cells: {moves:.3g} Monte Carlo "
                f"moves after the disks' growth, at least {minutes:.2g} min here;"
                " build it once and give it as tissue.kind = 'file' to skip this",
                SceneWarning, stacklevel=2)
        return voronoi_tissue(spec["cells"], box=spec["box"] or None, phi=spec["phi"],
                              seed=spec["seed"], sweeps=spec["sweeps"])
    path = spec["file"]
    if not Path(path).is_file():
        raise SceneError(f"tissue.file: {path} does not exist or is not a file")
    return read_tissue_netcdf(path) if path.endswith(".nc") else read_tissue_json(path)


def scene_notices(scene: dict) -> list[str]:
    """What a resolved scene asks for that does nothing: one message each (:func:`build` warns
    them as :class:`~vertexpulse.errors.SceneWarning`)."""
    pr, act = scene["protocol"], scene["activity"]
    out = []
    if pr["output_dt"] > pr["t_final"]:
        out.append(f"protocol.output_dt = {pr['output_dt']:g} is longer than t_final = "
                   f"{pr['t_final']:g}: only the first and the last state are written")
    step = act["alpha_A"] or act["alpha_P"]
    if step and not act["cells"]:
        out.append("activity.alpha_A/alpha_P are set but activity.cells is empty: the step "
                   "activity acts on no cell")
    if pr["t_relax"] >= pr["t_final"] and (step or any(
            scene[t][k] for t, k in (("plasticity", "nu_A"), ("plasticity", "nu_P"),
                                     ("expansion", "m_A"), ("expansion", "m_P")))):
        out.append(f"protocol.t_relax = {pr['t_relax']:g} is not before t_final: the step "
                   "activity, plasticity and expansion, which act from t_relax, never act")
    if isinstance(act["cells"], list) and len(set(act["cells"])) < len(act["cells"]):
        out.append(f"activity.cells = {act['cells']} names a cell more than once: the step "
                   "acts on each cell once")
    t1 = scene["t1"]
    if not t1["enabled"] and any(t1[k] != SCHEMA["t1"][k][1] for k in t1 if k != "enabled"):
        out.append("t1.enabled = false: the other [t1] keys do nothing")
    if isinstance(act["cells"], list) and act["cells"] and not step:
        out.append(f"activity.cells = {act['cells']} but alpha_A = alpha_P = 0: the step "
                   "activity does nothing")
    for i, p in enumerate(scene["pulses"]):
        if p["t0"] >= pr["t_final"]:
            out.append(f"pulses[{i}] starts at t0 = {p['t0']:g}, not before t_final = "
                       f"{pr['t_final']:g}: it never acts")
        elif p["amplitude"] == 0:
            out.append(f"pulses[{i}] has amplitude 0: it never acts")
        elif p["duration"] < 1e-6 * pr["t_final"]:
            out.append(f"pulses[{i}] lasts {p['duration']:g}, less than a millionth of the run "
                       f"(t_final = {pr['t_final']:g}): its effect on the tissue is "
                       "negligible")
    if scene["mechanics"]["K_P"] == 0:
        acts_on_p = [name for name, on in (
            ("activity.alpha_P", act["alpha_P"] and act["cells"]),
            ("plasticity.nu_P", scene["plasticity"]["nu_P"]),
            ("expansion.m_P", scene["expansion"]["m_P"]),
            ("perimeter pulses", any(p["quantity"] == "P" for p in scene["pulses"]))) if on]
        if acts_on_p:
            out.append(f"mechanics.K_P = 0: no force reads the reference perimeter P0, so "
                       f"{', '.join(acts_on_p)} "
                       f"{'does' if len(acts_on_p) == 1 else 'do'} nothing (give "
                       "mechanics.K_P > 0)")
    so = scene["solver"]
    if so["method"] != "euler" and so["dt"] != SCHEMA["solver"]["dt"][1]:
        out.append(f"solver.dt = {so['dt']:g} is the Euler step; method {so['method']!r} "
                   "chooses its own steps and ignores it")
    out += _unused_keys("tissue", scene["tissue"], scene["tissue"]["kind"], TISSUE_KEY_KINDS,
                        "kind")
    tis = scene["tissue"]
    if (tis["kind"] == "hexagonal" and tis["cols"] and tis["rows"]
            and tis["cells"] != SCHEMA["tissue"]["cells"][1]):
        out.append(f"tissue.cells = {tis['cells']} is ignored: tissue.cols and tissue.rows give "
                   f"{tis['cols'] * tis['rows']} cells")
    out += _unused_keys("solver", so, so["method"], SOLVER_KEY_METHODS, "method")
    if so["method"].startswith("cvode") and so["linear_solver"] != "gmres":
        for key in ("preconditioner", "jtimes"):
            if so[key] != SCHEMA["solver"][key][1]:
                out.append(f"solver.{key} = {so[key]!r} applies to linear_solver = 'gmres', "
                           f"not {so['linear_solver']!r}: it is ignored")
    return out


#: The tissue kinds each ``[tissue]`` key acts on (``kind`` itself on all).
TISSUE_KEY_KINDS = {
    "cells": ("voronoi", "hexagonal"), "cols": ("hexagonal",), "rows": ("hexagonal",),
    "noise": ("hexagonal",), "phi": ("voronoi",), "box": ("voronoi",),
    "sweeps": ("voronoi",), "side": ("hexagon",), "seed": ("voronoi", "hexagonal"),
    "file": ("file",)}
#: The methods each ``[solver]`` key acts on (keys not named act on every method).
SOLVER_KEY_METHODS = {
    "linear_solver": ("cvode-bdf", "cvode-adams"),
    "preconditioner": ("cvode-bdf", "cvode-adams"),
    "jtimes": ("cvode-bdf", "cvode-adams"),
    "rtol": ("cvode-bdf", "cvode-adams", "scipy-dop853"),
    "atol": ("cvode-bdf", "cvode-adams", "scipy-dop853"),
    "dt": ("euler",),                         # (its own notice above)
}


def _unused_keys(table: str, values: dict, chosen: str, applies: dict, by: str) -> list[str]:
    """Notices for the keys of ``table`` given a value other than their default that do nothing
    for ``values[by] = chosen`` (a tissue key of another kind, a solver key of another
    method)."""
    out = []
    for key, kinds in applies.items():
        if key == "dt" or chosen in kinds or key not in values:
            continue
        default = SCHEMA[table][key][1]
        if values[key] != default:
            out.append(f"{table}.{key} = {values[key]!r} applies to {by} = "
                       f"{' or '.join(repr(k) for k in kinds)}, not {chosen!r}: it is ignored")
    return out


#: The non-stiff methods, whose step is bounded by their stability, ``h lambda_max`` of order 1,
#: whatever the tolerance, and the bound used for the estimate (Adams-Moulton's and DOP853's
#: stability intervals on the negative real axis are of about 1-3.3; 2 errs on the side of
#: fewer steps, so only clearly hopeless runs are refused).
NON_STIFF = {"cvode-adams": 2.0, "scipy-dop853": 2.0}
#: A non-stiff run estimated to need more steps than this gets a warning with the estimate
#: (the default scene needs ~70).
STIFF_NOTICE_STEPS = 1e4
#: With the default ``solver.max_steps``, a non-stiff run estimated to need more steps than
#: this is refused with the estimate (1e5 DOP853 steps on the 494-cell tissue, 12 RHS each,
#: take minutes; a stiff method takes about a hundred); a ``solver.max_steps`` set above the
#: estimate runs it anyway.
NON_STIFF_REFUSE_STEPS = 1e5


def _check_stiffness(model, options, t_final: float) -> None:
    """Refuse, before it starts, a run that its stiffness makes hopeless: moduli whose Hessian
    overflows (any method), or a non-stiff run whose step the stiffness bounds: with
    ``lambda_max`` the Hessian's largest eigenvalue at t = 0 (a few Lanczos iterations, 3 ms on
    the 494-cell default), the method needs at least ``lambda_max t_final / c`` steps
    (:data:`NON_STIFF`); more than :data:`NON_STIFF_REFUSE_STEPS` with the default
    ``solver.max_steps``, or than a larger ``solver.max_steps`` given (a modulus of 1e8, say,
    which makes the tissue 1e8 times stiffer than the model's units), is a SceneError naming
    the estimate and the stiff method to use. The default scene: lambda_max 13.9, at least 70 steps (64 taken)."""
    c = NON_STIFF.get(options.method)
    try:
        with np.errstate(all="ignore"):
            lam = float(model.max_hessian_eigenvalue(0.0, model.initial_state()))
    except (ArithmeticError, ValueError, RuntimeError):
        lam = math.inf
    if not math.isfinite(lam):
        lam = math.inf
    if c is None and math.isfinite(lam):
        return                                  # a stiff method: only an overflow is hopeless
    n = lam * t_final / (c or 1.0)
    # plasticity relaxes A0 and P0 at the rates nu_A, nu_P (eigenvalues -nu of their block,
    # model.py's Jacobian) from t_relax on: a bound of its own on a non-stiff method's step
    pr = model.protocol
    nu = max(abs(pr.nu_A), abs(pr.nu_P))
    n_plastic = nu * max(t_final - pr.t_relax, 0.0) / (c or 1.0)
    what, fix = "the Hessian's largest eigenvalue at t = 0", "moduli in the model's units " \
        "(mechanics.K_A = 1)"
    if n_plastic > n:
        n, lam = n_plastic, nu
        what, fix = (f"the plasticity rate {'nu_A' if abs(pr.nu_A) >= abs(pr.nu_P) else 'nu_P'} "
                     f"from t_relax = {pr.t_relax:g}"), "a smaller plasticity rate"
    default_budget = options.max_steps == SCHEMA["solver"]["max_steps"][1]
    # (a budget below the default is the user's own: the run stops at it, as asked)
    limit = max(options.max_steps, SCHEMA["solver"]["max_steps"][1])
    if c is not None and default_budget:
        limit = NON_STIFF_REFUSE_STEPS
    if c is not None and STIFF_NOTICE_STEPS < n <= limit:
        warnings.warn(f"solver.method = {options.method!r} is a non-stiff method and "
                      f"{what} is {lam:.3g}: at least {n:.3g} "
                      f"steps to t_final = {t_final:g} (a stiff method, solver.method = "
                      "'cvode-bdf', takes far fewer)", SceneWarning, stacklevel=3)
    if n > limit:
        why = ("the Hessian's largest eigenvalue at t = 0 overflows (moduli too large for "
               "double precision)" if not math.isfinite(n) else
               f"{what} is {lam:.3g}, so it would take at "
               f"least {n:.3g} steps to t_final = {t_final:g}, more than "
               + (f"{NON_STIFF_REFUSE_STEPS:.0e} (a non-stiff run's limit with the default "
                  "solver.max_steps; one set above the estimate runs it anyway)"
                  if c is not None and default_budget
                  else f"solver.max_steps = {options.max_steps}"))
        if c is None:
            raise SceneError(f"{why}: no method integrates it; give moduli in the model's units "
                             "(mechanics.K_A = 1)")
        raise SceneError(
            f"solver.method = {options.method!r} is a non-stiff method and this tissue is stiff: "
            f"{why}; use solver.method = 'cvode-bdf' (stiff), or {fix}")


def build(scene: dict, tissue=None) -> BuiltScene:
    """Build tissue, model, solver options and output times from a resolved scene.

    The ``"central"`` target is replaced by the id of the cell nearest the box centre in the
    returned (resolved) scene.
    """
    scene = copy.deepcopy(scene)
    for notice in scene_notices(scene):
        warnings.warn(notice, SceneWarning, stacklevel=2)
    if tissue is None:
        try:
            tissue = build_tissue(scene["tissue"])
        except TissueError as exc:
            raise SceneError(f"tissue: {exc}") from None
    check_output_size(scene, tissue.n_vertices, tissue.n_cells)
    if tissue.free.size == 0:
        raise SceneError(f"tissue: every one of the {tissue.n_vertices} vertices is prescribed: "
                         "nothing moves, nothing to integrate (leave some vertices out of "
                         "'prescribed')")
    act = scene["activity"]
    if act["cells"] == "central":
        act["cells"] = [tissue.central_cell()]
    C = tissue.n_cells
    for c in act["cells"]:
        if c >= C:
            raise SceneError(f"activity.cells: cell {c} is out of range (the tissue has {C} "
                             f"cells, 0..{C - 1})")
    for i, p in enumerate(scene["pulses"]):
        if p["cell"] >= C:
            raise SceneError(f"pulses[{i}].cell: cell {p['cell']} is out of range (the tissue "
                             f"has {C} cells)")
    mech, pr = scene["mechanics"], scene["protocol"]
    energy = VertexEnergy(tissue, mech["K_A"], mech["K_P"], mech["J"])
    protocol = Protocol(
        t_final=pr["t_final"], t_relax=pr["t_relax"], target_cells=tuple(act["cells"]),
        alpha_A=act["alpha_A"], alpha_P=act["alpha_P"], nu_A=scene["plasticity"]["nu_A"],
        nu_P=scene["plasticity"]["nu_P"], m_A=scene["expansion"]["m_A"],
        m_P=scene["expansion"]["m_P"],
        pulses=tuple(Pulse(**p) for p in scene["pulses"]))
    model = VertexModel(tissue, energy, protocol)
    options = SolverOptions(**scene["solver"])
    _check_stiffness(model, options, pr["t_final"])
    try:
        t1 = T1Options(**scene["t1"])
    except ValueError as exc:
        raise SceneError(str(exc)) from None
    n = max(1, int(round(pr["t_final"] / pr["output_dt"])))
    times = np.linspace(0.0, pr["t_final"], n + 1)
    if pr["t_relax"] > 0 and not np.isclose(times, pr["t_relax"], atol=1e-12, rtol=0).any():
        times = np.unique(np.concatenate([times, [pr["t_relax"]]]))
    return BuiltScene(scene, tissue, model, options, times, t1)
