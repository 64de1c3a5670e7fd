"""Property tests of the command line's boundary contract (hypothesis; derandomised by the
``fixed`` profile of tests/conftest.py, ``--hypothesis-profile=explore`` draws fresh ones):
mutated scenes run with ``vertexpulse run``, and replays of a small tracked tissue with drawn
flag values, end with exit 0, 1 or 2; stderr never holds "internal error" or a traceback; an
exit 2 is one error line and leaves nothing behind (no output, no lock, no temporary file); an
exit 0 writes the output.

The mutations are of the values a user types (the ``--set`` spellings of numbers, strings,
lists, booleans and tables of ``tests/test_properties.py``), on keys of every table of the
scene and on the replay's numeric flags, so that every check of the boundary is met, not only
the parser's."""

from __future__ import annotations

import warnings

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vertexpulse.cli import main
from vertexpulse.tracking.format import write_tracks
from vertexpulse.tracking.replay import synthetic_tracks

SETTINGS = settings(deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

#: Values a user may type for a key (TOML spellings).
VALUES = ["0", "-1", "1e400", "nan", "inf", "-inf", "1e-300", "0.5", "3", "48", "1e9", "2.5",
          '"x"', '""', '"euler"', '"ida"', '"central"', "[]", "[1, 2]", "[-3]", "[1e9]",
          "true", "false", "{}"]

#: A small scene that runs in ~0.1 s (48 hexagonal cells, to t = 1.5).
SCENE = {
    "tissue": {"kind": '"hexagonal"', "cells": "48", "noise": "0.1", "seed": "2"},
    "mechanics": {"K_A": "1.0", "K_P": "0.5", "J": "0.1"},
    "protocol": {"t_relax": "1.0", "t_final": "1.5", "output_dt": "0.25"},
    "activity": {"cells": "[5]", "alpha_P": "0.5"},
    "plasticity": {"nu_A": "0.0"},
    "expansion": {"m_P": "0.0"},
    "solver": {"method": '"cvode-bdf"', "rtol": "1e-6", "dt": "0.01", "max_steps": "100000"},
    "t1": {"threshold": "0.01", "new_length": "0.015", "max_flip_flops": "5"},
    "output": {"shape": '"area"', "max_gib": "4.0"},
}
KEYS = [(t, k) for t, keys in SCENE.items() for k in keys] + [
    ("tissue", "cols"), ("tissue", "phi"), ("tissue", "sweeps"), ("tissue", "box"),
    ("activity", "alpha_A"), ("plasticity", "nu_P"), ("expansion", "m_A"),
    ("solver", "linear_solver"), ("solver", "atol"), ("t1", "enabled"), ("mechanics", "nope")]


def _toml(scene: dict) -> str:
    return "\n".join(f"[{t}]\n" + "\n".join(f"{k} = {v}" for k, v in keys.items())
                     for t, keys in scene.items()) + "\n"


def _contract(code: int, err: str, folder, out) -> None:
    """The boundary contract of one command (module docstring)."""
    assert code in (0, 1, 2), (code, err)
    assert "internal error" not in err and "Traceback" not in err, err
    if code == 2:
        errors = [ln for ln in err.splitlines() if ln.startswith("vertexpulse: error:")]
        assert len(errors) == 1, err
        left = sorted(p.name for p in folder.iterdir() if p.name != "in")
        assert left == [], (left, err)
    elif code == 0:
        assert out.is_file(), err


def _run(argv, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")       # the CLI prints its own warnings as one line
        try:
            code = main(argv)
        except SystemExit as exc:             # argparse's own checks (types, choices): exit 2
            code = exc.code
    return code, capsys.readouterr().err


@SETTINGS
@given(edits=st.lists(st.tuples(st.sampled_from(KEYS), st.sampled_from(VALUES + [None])),
                      min_size=1, max_size=3))
def test_a_mutated_scene_keeps_the_boundary_contract(tmp_path_factory, capsys, edits):
    folder = tmp_path_factory.mktemp("run")
    (folder / "in").mkdir()
    scene = {t: dict(keys) for t, keys in SCENE.items()}
    for (table, key), value in edits:
        if value is None:
            scene[table].pop(key, None)
        else:
            scene[table][key] = value
    path = folder / "in" / "scene.toml"
    path.write_text(_toml(scene))
    out = folder / "run.nc"
    code, err = _run(["run", str(path), "-o", str(out)], capsys)
    _contract(code, err, folder, out)


@pytest.fixture(scope="module")
def tracks(tmp_path_factory):
    path = tmp_path_factory.mktemp("tracks") / "tracks.nc"
    return write_tracks(synthetic_tracks(n_cells=30, t_final=1.0, n_pulses=1, seed=2), path)


FLAG_VALUES = ["0", "-1", "1e400", "nan", "inf", "1e-300", "0.5", "1", "3", "1e9", "x", ""]
FLAGS = ["--t-final", "--rtol", "--dt", "--only-cell", "--t1-threshold", "--t1-new-length"]


@SETTINGS
@given(flags=st.lists(st.tuples(st.sampled_from(FLAGS), st.sampled_from(FLAG_VALUES)),
                      min_size=1, max_size=2, unique_by=lambda f: f[0]),
       method=st.sampled_from([None, "euler", "cvode-bdf", "ida"]),
       param=st.sampled_from([None, "K_P=2", "K_P=-1", "l0=0", "nu_A=nan", "J=1e400", "x=1",
                              "K_P"]))
def test_replay_flags_keep_the_boundary_contract(tmp_path_factory, capsys, tracks, flags, method,
                                                 param):
    folder = tmp_path_factory.mktemp("replay")
    (folder / "in").mkdir()
    out = folder / "rep.nc"
    argv = ["replay", "--data", str(tracks), "-o", str(out)]
    for flag, value in flags:
        argv += [flag, value]
    if method:
        argv += ["--method", method]
    if param:
        argv += ["--param", param]
    code, err = _run(argv, capsys)
    _contract(code, err, folder, out)
