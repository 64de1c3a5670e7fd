"""Input files that would hang, exhaust memory or crash the parser end in one clear error
(issue 23, items 2 and 3): a FIFO or a device as a scene, sweep or tissue file, a file larger
than the limit, TOML or JSON nested beyond Python's recursion limit, a seed that does not fit
the 64-bit integer the outputs store."""

from __future__ import annotations

import os
import re

import pytest

from vertexpulse.app.scene import load_scene, set_keys
from vertexpulse.app.sweep import load_sweep
from vertexpulse.cli import main
from vertexpulse.errors import SceneError, TissueError
from vertexpulse.io.formats import read_text_input, read_tissue_json


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
@pytest.mark.parametrize("reader, error", [(load_scene, SceneError), (load_sweep, SceneError),
                                           (read_tissue_json, TissueError)])
def test_a_fifo_is_refused_without_blocking(tmp_path, reader, error):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(error, match="not a regular file"):
        reader(fifo)


def test_a_device_is_refused(capsys):
    assert main(["run", "/dev/zero"]) == 2
    assert "/dev/zero: not a regular file" in capsys.readouterr().err


def test_a_file_over_the_limit_is_refused(tmp_path):
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * 2048)
    with pytest.raises(SceneError, match=r"big\.toml: 2048 bytes, more than"):
        read_text_input(big, SceneError, "scene", limit=1024)
    assert read_text_input(big, SceneError, "scene", limit=4096).startswith("#")


def test_deeply_nested_inputs_are_one_error(tmp_path):
    scene = tmp_path / "deep.toml"
    scene.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(SceneError, match="nested too deeply"):
        load_scene(scene)
    tissue = tmp_path / "deep.json"
    tissue.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(TissueError, match="nested too deeply"):
        read_tissue_json(tissue)


@pytest.mark.parametrize("seed, ok", [(0, True), (2 ** 63 - 1, True), (2 ** 63, False),
                                      (-1, False)])
def test_the_seed_must_fit_a_64_bit_integer(seed, ok):
    if ok:
        assert set_keys(load_scene(None), {"tissue.seed": seed})["tissue"]["seed"] == seed
    else:
        with pytest.raises(SceneError, match=r"tissue\.seed must be in \[0, 2\*\*63\)"):
            set_keys(load_scene(None), {"tissue.seed": seed})


@pytest.mark.parametrize("keys, notice", [
    ({"protocol.output_dt": 20.0}, "only the first and the last state are written"),
    ({"activity.cells": []}, "acts on no cell"),
    ({"protocol.t_relax": 10.0}, "never act"),
    ({"pulses": None}, "pulses[0] starts at t0 = 12, not before t_final = 10: it never acts"),
])
def test_a_legal_key_that_does_nothing_gets_a_warning(keys, notice):
    """(issue 23, item 1: "a legal input that does nothing gets a warning line, not silence")"""
    from vertexpulse.app.scene import scene_notices
    from vertexpulse.errors import SceneWarning

    scene = load_scene(None)
    assert scene_notices(scene) == []                  # the default scene does what it says
    if "pulses" in keys:
        scene["pulses"] = [{"cell": 0, "quantity": "P", "t0": 12.0, "duration": 1.0,
                            "amplitude": 0.1, "fraction": 0.5}]
    else:
        scene = set_keys(scene, keys)
    msgs = scene_notices(scene)
    assert len(msgs) == 1 and notice in msgs[0]
    from vertexpulse.app.scene import build

    with pytest.warns(SceneWarning, match=re.escape(notice[:20])):
        try:
            build(scene, tissue=_small())
        except SceneError:
            pass


def _small():
    from vertexpulse.tissue import regular_tissue

    return regular_tissue(6, 8)


def test_the_cli_prints_the_warning_as_one_line(tmp_path):
    """Run as a user runs it (a process of its own, no pytest warning capture): the warning is
    one line on stderr, not Python's two with the source line, and the run goes on."""
    import subprocess
    import sys

    scene = tmp_path / "s.toml"
    scene.write_text('[tissue]\nkind = "hexagonal"\ncells = 48\n[protocol]\nt_relax = 1.0\n'
                     't_final = 2.0\noutput_dt = 5.0\n')
    res = subprocess.run([sys.executable, "-m", "vertexpulse.cli", "run", str(scene), "-o",
                          str(tmp_path / "s.nc")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if "SceneWarning" in ln]
    assert lines == ["vertexpulse: warning (SceneWarning): protocol.output_dt = 5 is longer "
                     "than t_final = 2: only the first and the last state are written"]
    assert "warnings.warn" not in res.stderr


@pytest.mark.parametrize("key", ["output", "combined"])
def test_a_sweep_with_an_empty_output_is_refused(tmp_path, key):
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'{key} = ""\n[product]\n"mechanics.K_P" = [0.5, 1.0]\n')
    with pytest.raises(SceneError, match=f"{key} is empty"):
        load_sweep(sweep)
