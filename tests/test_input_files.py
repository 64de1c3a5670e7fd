"""Input files that would hang, exhaust memory or crash the parser end in one clear error
(issue 23, items 2 and 3): a FIFO or a device as a scene, sweep or tissue file, a file larger
than the limit, TOML or JSON nested beyond Python's recursion limit, a seed that does not fit
the 64-bit integer the outputs store."""

from __future__ import annotations

import os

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
