"""A fluid tissue runs through its T1 transitions: ``studies/examples/fluid.toml`` (the 494-cell
Voronoi tissue of a dilute hard-disk fluid, mean shape index 3.98, above the rigidity transition
~3.81, with 120 random perimeter pulses) on the default solver, to its end, with tens of T1s and
flip-flops; the flip-flop limit is the scene key ``t1.max_flip_flops`` and the stop message
names it; and the second placement of a new edge (across the losing cells, where the rule's
perpendicular would fold a cell: ``vertexpulse.tissue.t1._across``) is what lets this tissue
run: without it the run stops at a refused swap."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from vertexpulse.app.scene import build, load_scene, set_keys
from vertexpulse.cli import main
from vertexpulse.errors import T1Warning
from vertexpulse.solve.driver import integrate

# the runs warn of their first flip-flop (checked once, in the fixture)
pytestmark = pytest.mark.filterwarnings("ignore::vertexpulse.errors.T1Warning")
SCENE = Path(__file__).resolve().parents[1] / "studies" / "examples" / "fluid.toml"


@pytest.fixture(scope="module")
def fluid_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fluid") / "fluid.nc"
    with pytest.warns(T1Warning, match="T1 flip-flop at t = .* the run goes on"):
        code = main(["run", str(SCENE), "-o", str(out)])
    with xr.open_dataset(out) as ds:
        return code, ds.load()


def test_the_scene_is_fluid():
    built = build(load_scene(SCENE))
    p0 = built.model.P0_init / np.sqrt(built.model.A0_init)
    assert p0.mean() > 3.9 and np.mean(p0 > 3.81) > 0.85          # 3.98 and 0.90
    assert built.t1.max_flip_flops == 10 and built.options.method == "cvode-adams"


def test_a_fluid_tissue_runs_to_its_end_through_its_t1s(fluid_run):
    """Measured 2026-12-25: 30 T1s, 7 flip-flops, t = 20 reached (the solid default tissue
    with the same pulses: 2 T1s)."""
    code, ds = fluid_run
    assert code == 0 and ds.attrs["status"] == "success"
    assert float(ds["time"][-1]) == pytest.approx(20.0)
    assert ds.attrs["n_t1"] >= 20
    assert ds.attrs["n_flip_flops"] == int(ds["t1_flip_flop"].sum()) >= 1
    # the tissue rearranged: more than one topology, every cell still simple and positive
    assert int(ds["time_topology"].max()) >= 20
    assert float(ds["cell_area"].min()) > 0


def test_the_flip_flop_limit_is_a_scene_key_and_its_message_names_it(tmp_path, capsys):
    scene = set_keys(load_scene(SCENE), {"t1.max_flip_flops": 0})
    built = build(scene)
    traj = integrate(built.model, built.options, built.output_times, t1=built.t1)
    assert traj.status == "failed"
    assert "more than max_flip_flops = 0" in traj.message
    assert "a larger t1.max_flip_flops lets the run go on" in traj.message


def test_without_the_second_placement_the_fluid_tissue_stops(monkeypatch):
    """The new edge only perpendicular to the old one (the rule alone): a swap around folded
    cells is refused, and the message says no shorter l_new would help."""
    monkeypatch.setattr("vertexpulse.tissue.t1._across", lambda *args: None)
    built = build(load_scene(SCENE))
    traj = integrate(built.model, built.options, built.output_times, t1=built.t1)
    assert traj.status == "failed"
    assert "would not be simple" in traj.message
    assert "the cells around the edge are folded there" in traj.message
    assert traj.times[-1] < 10.0
