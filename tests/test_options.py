"""One definition of every option: SolverOptions, the scene's [solver] table and the command
line's choices all come from vertexpulse.solve.OPTIONS; every enum is checked with a message
that names the key and the allowed values; library errors name parameters, not flags."""

import ast
import dataclasses
import itertools
import re
from pathlib import Path

import numpy as np
import pytest

from vertexpulse.app import PULSE_SCHEMA, SCHEMA, TISSUE_KINDS, load_scene, resolve, to_toml
from vertexpulse.cli import main, make_parser
from vertexpulse.errors import ParameterError, ReplayError, SceneError
from vertexpulse.paper import (
    ACTIVITIES,
    FREE_MODES,
    GRADIENTS,
    PAPER_PARAMETERS,
    REPLAY_METHODS,
    REPLAY_OPTIONS,
    build_replay,
    replay_options,
    validate_tracks,
    write_tracks,
)
from vertexpulse.physics import METHODS as SHAPE_METHODS
from vertexpulse.physics import PULSE_QUANTITIES, Pulse
from vertexpulse.solve import (
    JTIMES,
    LINEAR_SOLVERS,
    METHODS,
    OPTION,
    OPTIONS,
    PRECONDITIONERS,
    SolverOptions,
)
from vertexpulse.tissue import spherical_cap_tissue

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "vertexpulse"


def _choices_text(choices) -> str:
    return re.escape(", ".join(map(repr, choices)))


# ---------------------------------------------------------------------- the definition
def test_the_dataclass_is_the_definition():
    fields = dataclasses.fields(SolverOptions)
    assert [f.name for f in fields] == [o.name for o in OPTIONS]
    for f in fields:
        o = OPTION[f.name]
        assert f.default == o.default and type(f.default) is o.kind, f.name
        assert f.type == o.kind.__name__, f.name
        assert o.numpydoc.splitlines()[0] in SolverOptions.__doc__
    assert (METHODS, LINEAR_SOLVERS, PRECONDITIONERS, JTIMES) == tuple(
        OPTION[k].choices for k in ("method", "linear_solver", "preconditioner", "jtimes"))


def test_the_scene_solver_table_is_the_definition():
    table = SCHEMA["solver"]
    assert list(table) == [o.name for o in OPTIONS if o.in_scene]
    for key, (types, default, check, doc) in table.items():
        o = OPTION[key]
        assert default == o.default and doc == o.doc
        assert types == {float: (int, float), int: int, str: str}[o.kind]
        assert check == ((o.scene_choices or o.choices) or o.bound or None)
    assert set(table["method"][2]) == set(METHODS) - {"ida"}
    assert PULSE_SCHEMA["quantity"][2] == PULSE_QUANTITIES
    assert SCHEMA["output"]["shape"][2] == SHAPE_METHODS
    assert SCHEMA["tissue"]["kind"][2] == TISSUE_KINDS
    # a scene without [solver] builds the dataclass defaults
    s = resolve({})["solver"]
    assert SolverOptions(**s) == SolverOptions()


def test_resolved_solver_table_is_unchanged():
    """The resolved TOML of a scene is stored with every run and compared when a sweep resumes:
    the [solver] table keeps its keys, order and defaults; the T1 transitions add a [t1] table
    of their own (so a sweep written before them recomputes its points on resume), and its
    flip-flop limit became a key of it on 2026-12-25 (the same again for older sweeps)."""
    text = to_toml(load_scene(None))
    start = text.index("[solver]")
    table = text[start:text.index("\n[", start) + 1]
    assert table == ('[solver]\nmethod = "cvode-adams"\nlinear_solver = "gmres"\n'
                     'preconditioner = "none"\njtimes = "dq"\nrtol = 1e-06\natol = 1e-06\n'
                     'dt = 0.01\nmax_steps = 1000000\n\n')
    start = text.index("[t1]")
    assert text[start:].split("\n\n")[0] == ("[t1]\nenabled = true\nthreshold = 0.01\n"
                                             "new_length = 0.015\nmax_flip_flops = 5")


# ---------------------------------------------------------------------- labels
@pytest.mark.parametrize("method, ls, pc, jt",
                         list(itertools.product(METHODS, LINEAR_SOLVERS, PRECONDITIONERS, JTIMES)))
def test_from_label_round_trip(method, ls, pc, jt):
    o = SolverOptions(method=method, linear_solver=ls, preconditioner=pc, jtimes=jt, rtol=1e-7,
                      atol=1e-9, dt=0.02)
    back = SolverOptions.from_label(o.label, o.rtol, o.atol)
    assert back.label == o.label
    # what the label names comes back; every other option is the definition's default
    named = SolverOptions(**{k: getattr(o, k) for k in o.label_fields}, rtol=o.rtol, atol=o.atol)
    assert back == named
    unnamed = {"linear_solver", "preconditioner", "jtimes", "dt"} - set(o.label_fields)
    if all(getattr(o, k) == OPTION[k].default for k in unnamed):
        assert back == o


def test_labels_name_what_the_method_uses():
    labels = {SolverOptions(method=m, linear_solver=ls, preconditioner=pc, jtimes=jt).label
              for m, ls, pc, jt in itertools.product(METHODS, LINEAR_SOLVERS, PRECONDITIONERS,
                                                     JTIMES)}
    # Euler (its step), DOP853, CVODE x (2 direct + 4 preconditioners x 3 products), IDA x 3
    assert len(labels) == 1 + 1 + 2 * (2 + 4 * 3) + 3
    assert SolverOptions().label == "cvode-adams/gmres+none/dq"
    # the studies' labels keep their meaning: no "/dq" is exact products
    assert SolverOptions.from_label("cvode-bdf/gmres+none", 1e-8).jtimes == "exact"
    # what a label omits is the dataclass default (once "exact"/"sparse", now the defaults)
    assert SolverOptions.from_label("cvode-bdf/sparse", 1e-8) == SolverOptions(
        method="cvode-bdf", linear_solver="sparse", rtol=1e-8, atol=1e-8)
    assert SolverOptions.from_label("scipy-dop853") == SolverOptions(method="scipy-dop853")
    for dt in (0.01, 0.0123456789, 1e-5):
        o = SolverOptions(method="euler", dt=dt)
        assert SolverOptions.from_label(o.label) == o
    assert SolverOptions(method="euler", dt=0.01).label == "euler(dt=0.01)"


@pytest.mark.parametrize("label", ["rk4", "cvode-bdf", "cvode-bdf/gmres", "ida/gmres+ilu",
                                   "scipy-dop853/sparse", "euler(dt=x)"])
def test_unknown_labels_are_refused(label):
    with pytest.raises(ParameterError, match="solver label"):
        SolverOptions.from_label(label, 1e-6)


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize("name", [o.name for o in OPTIONS if o.choices])
def test_every_solver_enum_names_the_key_and_the_choices(name):
    with pytest.raises(ParameterError, match=rf"solver\.{name} must be one of "
                                             rf"{_choices_text(OPTION[name].choices)}, got 'x'"):
        SolverOptions(**{name: "x"})


@pytest.mark.parametrize("kw, match", [
    (dict(rtol=-1e-8), r"solver\.rtol must be in \[1e-15, 1\): .* got -1e-08"),
    (dict(rtol=1e-300), r"solver\.rtol must be in \[1e-15, 1\): below 1e-15 is finer than "
                        r"double precision resolves, 1 or more asks for no accuracy, got 1e-300"),
    (dict(atol=0.0), r"solver\.atol must be in \[1e-15, 1\)"),
    (dict(atol=1e300), r"solver\.atol must be in \[1e-15, 1\): .* got 1e\+300"),
    (dict(dt=float("nan")), r"solver\.dt must be finite"),
    (dict(rtol="1e-6"), r"solver\.rtol must be a number"),
    (dict(max_steps=1.5), r"solver\.max_steps must be an integer"),
    (dict(max_steps=0), r"solver\.max_steps must be > 0"),
    (dict(krylov_dim=True), r"solver\.krylov_dim must be an integer"),
    (dict(euler_guard="yes"), r"solver\.euler_guard must be true or false"),
    (dict(stabilisation=-1.0), r"solver\.stabilisation must be >= 0"),
])
def test_bad_solver_numbers(kw, match):
    with pytest.raises(ParameterError, match=match):
        SolverOptions(**kw)


@pytest.mark.parametrize("table, key", [("solver", "method"), ("solver", "linear_solver"),
                                        ("solver", "preconditioner"), ("solver", "jtimes"),
                                        ("tissue", "kind"), ("output", "shape")])
def test_every_scene_enum_names_the_key_and_the_choices(table, key):
    choices = SCHEMA[table][key][2]
    with pytest.raises(SceneError, match=rf"{table}\.{key} must be one of "
                                         rf"{_choices_text(choices)}, got 'x'"):
        resolve({table: {key: "x"}})
    with pytest.raises(SceneError, match=r"solver\.method .*got 'ida'"):
        resolve({"solver": {"method": "ida"}})     # a scene's tissue is planar


def test_scene_pulse_quantity_is_checked():
    pulse = {"cell": 0, "t0": 0.0, "duration": 1.0, "amplitude": 0.1}
    assert resolve({"pulses": [{**pulse, "quantity": "A"}]})["pulses"][0]["quantity"] == "A"
    with pytest.raises(SceneError, match=r"pulses\[0\]\.quantity must be one of 'A', 'P', got 'p'"):
        resolve({"pulses": [{**pulse, "quantity": "p"}]})


@pytest.mark.parametrize("kw, match", [
    (dict(quantity="p"), r"pulse\.quantity must be one of 'A', 'P', got 'p'"),
    (dict(quantity="perimeter"), r"pulse\.quantity must be one of 'A', 'P'"),
    (dict(cell=-1), r"pulse\.cell must be >= 0"),
    (dict(cell=1.5), r"pulse\.cell must be an integer"),
    (dict(duration=0.0), r"pulse\.duration must be > 0"),
    (dict(fraction=1.0), r"pulse\.fraction must be in \(0, 1\)"),
    (dict(t0=float("inf")), r"pulse\.t0 must be finite"),
])
def test_bad_pulses(kw, match):
    args = {"cell": 3, "quantity": "P", "t0": 0.5, "duration": 1.0, "amplitude": 0.3, **kw}
    with pytest.raises(ParameterError, match=match):
        Pulse(**args)


def test_pulse_accepts_numpy_scalars():
    p = Pulse(np.int64(2), "A", np.float64(0.5), 1.0, 0.2, np.float64(0.4))
    assert p.breakpoints() == (0.5, 0.9, 1.5)


# ---------------------------------------------------------------------- the command line
def _subparser(parser, *path):
    for name in path:
        action = next(a for a in parser._actions if a.dest.endswith("command"))
        parser = action.choices[name]
    return {a.dest: a for a in parser._actions}


def test_cli_choices_are_the_definitions():
    rep = _subparser(make_parser(), "killifish", "replay")
    assert tuple(rep["method"].choices) == REPLAY_METHODS and set(REPLAY_METHODS) <= set(METHODS)
    assert rep["method"].default == REPLAY_OPTIONS.method
    assert rep["rtol"].default is None and rep["dt"].default is None   # REPLAY_OPTIONS' own
    assert tuple(rep["free"].choices) == FREE_MODES
    assert tuple(rep["activity"].choices) == ACTIVITIES
    assert rep["activity"].default == PAPER_PARAMETERS.activity
    f = _subparser(make_parser(), "fit")
    assert tuple(f["gradient"].choices) == GRADIENTS
    assert tuple(f["free"].choices) == FREE_MODES and tuple(f["activity"].choices) == ACTIVITIES
    for method in REPLAY_METHODS:
        o = replay_options(method)
        assert o.method == method and o.rtol == o.atol == REPLAY_OPTIONS.rtol
        assert o.dt == REPLAY_OPTIONS.dt
    assert replay_options() == REPLAY_OPTIONS
    with pytest.raises(ReplayError, match=r"method must be one of 'ida', "):
        replay_options("scipy-dop853")


@pytest.mark.parametrize("key", ["method", "linear_solver", "preconditioner", "jtimes"])
def test_cli_set_bad_solver_enum_exits_2_naming_key_and_choices(tmp_path, capsys, key):
    out = tmp_path / "o.nc"
    assert main(["run", "-o", str(out), "--set", f"solver.{key}='bogus'"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"solver.{key} must be one of" in err
    assert all(repr(c) in err for c in SCHEMA["solver"][key][2])
    assert not out.exists()


@pytest.fixture(scope="module")
def still_tracks(tmp_path_factory):
    """A tracked-tissue file of a cap that does not move (no replay needed to make it)."""
    tissue = spherical_cap_tissue(30, radius=600.0, cap_angle=0.45, seed=0)
    times = np.array([0.0, 0.5, 1.0])
    pos = np.repeat(tissue.vertices[None], 3, axis=0)
    tracks = validate_tracks(times, pos, tissue.topology.cells(), tissue.prescribed,
                             source="still")
    return tracks, write_tracks(tracks, tmp_path_factory.mktemp("tracks") / "still.nc")


def test_replay_errors_name_the_parameter_and_the_cli_its_flag(still_tracks, tmp_path, capsys):
    tracks, path = still_tracks
    with pytest.raises(ReplayError, match=r"^only_cell = 10000: no such cell"):
        build_replay(tracks, t_final=1.0, only_cell=10_000)
    out = tmp_path / "r.nc"
    argv = ["killifish", "replay", "--data", str(path), "-o", str(out), "--t-final", "1"]
    assert main(argv + ["--only-cell", "10000"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--only-cell 10000: no such cell" in err
    assert main(argv + ["--rtol", "-1"]) == 2
    assert "--rtol must be in [1e-15, 1)" in capsys.readouterr().err
    assert main(argv[:-1] + ["99"]) == 2
    assert "--t-final 99.0 h outside the tracked frames" in capsys.readouterr().err
    assert not out.exists()


def test_library_errors_name_no_cli_flags():
    """No ``raise`` outside cli.py carries a string naming a ``--flag``."""
    flag = re.compile(r"(^|[\s'\"(])--[a-z]")
    found = []
    for path in PACKAGE.rglob("*.py"):
        if path.name == "cli.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and node.exc is not None:
                for c in ast.walk(node.exc):
                    if isinstance(c, ast.Constant) and isinstance(c.value, str) \
                            and flag.search(c.value):
                        found.append(f"{path.relative_to(PACKAGE)}:{node.lineno}: {c.value!r}")
    assert found == []
