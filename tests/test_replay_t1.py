"""Replays through T1 transitions: the T1s and the topology over time in the tracked tissue's ids.

The synthetic case: tracks of a 40-cell cap made by the model itself (no T1s, 0..1.4 h), replayed
with two strong perimeter pulses (C1 = 1 /h, 90 % contracting, from 0.1 h) on tracked cells 4
and 15 and ``l_T1`` = 0.05, ``l_new`` = 0.1 mean edge: the contracting cells pull their
neighbourhood into three T1s (1.12, 1.13 and 1.38 h), all on edges with both ends free; the run
reaches 1.4 h. The model holds only the cells with a free vertex, so its ids are not the tracked
ones: the dataset must name the T1s and the cells' cycles in tracked ids.
"""

import numpy as np
import pytest
import xarray as xr

from vertexpulse.cli import main
from vertexpulse.io import read_dataset, write_dataset
from vertexpulse.model import VertexModel
from vertexpulse.paper import build_replay, fan_areas_perimeters, load_killifish, replay
from vertexpulse.paper import synthetic_tracks, write_tracks
from vertexpulse.physics import Protocol, Pulse, VertexEnergy
from vertexpulse.plot import plot_sphere_tissue, plot_tissue, save_animation, save_replay_figure
from vertexpulse.plot import save_run_figure
from vertexpulse.solve import SolverOptions, T1Options, integrate
from vertexpulse.tissue import regular_tissue

T_FINAL = 1.4
T1 = T1Options(threshold=0.05, new_length=0.1)
PULSES = (Pulse(4, "P", 0.1, 1.8, 1.0, 0.9), Pulse(15, "P", 0.1, 1.8, 1.0, 0.9))


@pytest.fixture(scope="module")
def tracks():
    return synthetic_tracks(t_final=2.0, n_cells=40)


@pytest.fixture(scope="module")
def run(tracks):
    rep = build_replay(tracks, t_final=T_FINAL, pulses=PULSES)
    traj, ds = replay(rep, t1=T1)
    assert traj.success, traj.message
    return rep, traj, ds


def rows(ds, i):
    """The cycles (tracked ids) of topology ``i``."""
    v = ds["topology_cell_vertices"].values[i]
    return [r[r >= 0] for r in v]


def adjacent(cycle, a, b):
    ia, ib = np.flatnonzero(cycle == a), np.flatnonzero(cycle == b)
    return bool(ia.size and ib.size and (ib[0] - ia[0]) % len(cycle) in (1, len(cycle) - 1))


def test_the_t1s_are_in_tracked_ids(run):
    rep, traj, ds = run
    n = ds.attrs["n_t1"]
    assert n == len(traj.t1_events) == 3
    np.testing.assert_allclose(ds["t1_time"].values, [1.1247, 1.1327, 1.3775], atol=2e-3)
    for k, e in enumerate(traj.t1_events):
        assert tuple(ds["t1_vertices"].values[k]) == tuple(rep.vertices[list(e.vertices)])
        assert tuple(ds["t1_cells"].values[k]) == tuple(rep.cells[list(e.cells)])
    # the model's ids differ from the tracked ones: the test sees the mapping
    assert any(tuple(ds["t1_vertices"].values[k]) != e.vertices
               for k, e in enumerate(traj.t1_events))
    # swapped edges have both ends free; every cell involved is modelled
    free = ds["free"].values.astype(bool)
    assert free[ds["t1_vertices"].values].all()
    assert ds["modelled"].values.astype(bool)[ds["t1_cells"].values].all()
    assert ds["t1_reversal"].dtype == np.int8 and ds["t1_flip_flop"].shape == (n,)
    assert ds.attrs["l_T1_um"] == pytest.approx(0.05 * rep.model.mean_edge_length())


def test_the_topology_over_time_follows_the_t1s(run, tracks):
    rep, _, ds = run
    n = ds.attrs["n_t1"]
    assert ds.sizes["topology"] == n + 1
    np.testing.assert_array_equal(ds["topology_time"].values[1:], ds["t1_time"].values)
    # topology 0 is the data's (and the UGRID mesh's)
    assert all(np.array_equal(r, np.asarray(c)) for r, c in zip(rows(ds, 0), tracks.cells))
    mesh = ds["cell_vertices"].values
    assert all(np.array_equal(m[m >= 0], r) for m, r in zip(mesh, rows(ds, 0)))
    modelled = ds["modelled"].values.astype(bool)
    for k in range(n):
        a, b = ds["t1_vertices"].values[k]
        lose0, lose1, gain0, gain1 = ds["t1_cells"].values[k]
        before, after = rows(ds, k), rows(ds, k + 1)
        # before: the losing cells share (a, b); after: the gaining cells do, the losers not
        assert adjacent(before[lose0], a, b) and adjacent(before[lose1], a, b)
        assert adjacent(after[gain0], a, b) and adjacent(after[gain1], a, b)
        assert a in after[lose0] and b not in after[lose0]
        assert b in after[lose1] and a not in after[lose1]
        for c, d in ((lose0, -1), (lose1, -1), (gain0, 1), (gain1, 1)):
            assert len(after[c]) == len(before[c]) + d
        # no other cell changes; cells that are not modelled never do
        others = set(range(len(before))) - {lose0, lose1, gain0, gain1}
        assert all(np.array_equal(before[c], after[c]) for c in others)
        assert all(np.array_equal(after[c], np.asarray(tracks.cells[c]))
                   for c in np.flatnonzero(~modelled))
    # each frame names the topology in force: the T1s strictly before it
    times = ds["time"].values
    expect = np.searchsorted(ds["t1_time"].values, times, side="left")
    np.testing.assert_array_equal(ds["time_topology"].values, expect)
    assert ds["time_topology"].values[-1] == n


def test_areas_are_measured_on_each_frames_topology(run):
    _, _, ds = run
    pos = ds["position"].values
    for k in range(ds.sizes["time"]):
        i = int(ds["time_topology"].values[k])
        a, p = fan_areas_perimeters(pos[k], rows(ds, i))
        np.testing.assert_allclose(ds["area"].values[k], a, rtol=1e-12)
        np.testing.assert_allclose(ds["perimeter"].values[k], p, rtol=1e-12)
    # E1/E2 stay per cell and finite after the T1s
    assert ds.attrs["E_frames"] == "1..7"
    assert np.isfinite(ds.attrs["E1"]) and ds.attrs["E1"] > 0


def test_without_t1s_the_same_replay_stops(tracks):
    rep = build_replay(tracks, t_final=T_FINAL, pulses=PULSES)
    traj, ds = replay(rep, t1=T1Options(enabled=False))
    assert not traj.success and ds.attrs["n_t1"] == 0 and ds.sizes["topology"] == 1
    assert (ds["time_topology"].values == 0).all()


def test_a_reference_driven_through_zero_stops_the_run_naming_the_tracked_cell(tracks):
    """The same pulses, longer: cell 4's P0 goes through zero before 1.6 h (-4.9 there), and the
    run stops at that output, naming the tracked cell and keeping what it computed (before this
    check it ran on to a losing cell with three sides at ~1.60 h, a refused swap that was the
    consequence)."""
    rep = build_replay(tracks, t_final=2.0, pulses=PULSES)
    traj, ds = replay(rep, t1=T1)
    assert traj.status == "failed"
    assert traj.message.startswith("the reference P0 of cell 4 reached -")
    assert "at t = 1.6: a reference area or perimeter must stay positive" in traj.message
    assert ds.attrs["n_t1"] >= 3 and ds.sizes["time"] >= 8
    assert ds.attrs["E_frames"].startswith("1..")


def test_a_refused_swap_names_tracked_vertices():
    """Euler far above its stability limit (dt = 1 h, the limit 0.034 h) on a small synthetic
    replay: an edge reverses within a step next to the prescribed border, whose swap is
    refused; the message names the model's vertices and the tracked tissue's."""
    small = synthetic_tracks(n_cells=30, t_final=1.0, n_pulses=1, seed=2)
    rep = build_replay(small, t_final=1.0)
    with pytest.warns(RuntimeWarning, match="exceeds the stability limit"):
        traj, ds = replay(rep, SolverOptions(method="euler", dt=1.0, euler_guard=True), t1=T1)
    assert traj.status == "failed" and "refused" in traj.message
    assert "is prescribed" in traj.message and "of the tracked tissue" in traj.message


def test_netcdf_round_trip_and_figures_mark_the_t1s(run, tmp_path):
    _, _, ds = run
    path = tmp_path / "replay_t1.nc"
    write_dataset(ds, path)
    back = read_dataset(path)
    for name in ("t1_time", "t1_vertices", "t1_cells", "t1_reversal", "topology_time",
                 "topology_cell_vertices", "time_topology"):
        np.testing.assert_array_equal(np.asarray(back[name].values), np.asarray(ds[name].values))
    assert back.attrs["n_t1"] == ds.attrs["n_t1"]
    coll0 = plot_sphere_tissue(back, 0.0)
    assert not [c for c in coll0.axes.collections if c.get_gid() == "vertexpulse-t1"]
    coll = plot_sphere_tissue(back, T_FINAL)
    # the last frame is drawn on the last topology, with the new edges that still exist (a
    # later T1 next to an earlier one can take its edge away); projected on draw
    last = rows(ds, ds.attrs["n_t1"])
    alive = sum(adjacent(last[c[2]], *v) for v, c in zip(ds["t1_vertices"].values,
                                                          ds["t1_cells"].values))
    assert alive >= 1
    coll.axes.figure.canvas.draw()
    lines = [c for c in coll.axes.collections if c.get_gid() == "vertexpulse-t1"]
    assert len(lines) == 1 and len(lines[0].get_segments()) == alive
    out = tmp_path / "replay_t1.png"
    save_replay_figure(back, out)
    assert out.stat().st_size > 0


def test_replay_figure_legend_names_every_line_band_and_colour(run):
    from vertexpulse.plot import figures
    from vertexpulse.plot.figures import plot_tracked_cell

    _, _, ds = run
    labels = [h.get_label() for h in figures._replay_legend_handles(ds)]
    assert labels[:4] == ["area A simulated", "area A measured", "perimeter P simulated",
                          "perimeter P measured"]
    assert "pulse window t$_0$ .. t$_0$ + dT" in labels and "T1 of this cell" in labels
    assert {"sphere: modelled cell", "sphere: pulsing cell (in the pulse table)",
            "sphere: other cell", "sphere: T1 new edge (ringed)"} <= set(labels)
    # a pulsing cell's own legend has its pulse band; a cell of a T1 its dashed line
    lines = plot_tracked_cell(ds, PULSES[0].cell, legend=True)
    texts = [t.get_text() for t in lines[0].axes.get_legend().get_texts()]
    assert "pulse window t$_0$ .. t$_0$ + dT" in texts
    cell = int(ds["t1_cells"].values[0][0])
    lines = plot_tracked_cell(ds, cell, legend=True)
    texts = [t.get_text() for t in lines[0].axes.get_legend().get_texts()]
    assert texts.count("T1 of this cell") == 1


def test_cli_replay_t1_flags(tracks, tmp_path, capsys):
    data = write_tracks(tracks, tmp_path / "synth.nc")
    table = tmp_path / "pulses.txt"
    np.savetxt(table, [[p.cell, p.t0, p.duration, 1, p.amplitude, p.fraction] for p in PULSES],
               fmt="%g")
    base = ["killifish", "replay", "--data", str(data), "--pulses", str(table), "--t-final",
            str(T_FINAL)]
    out = tmp_path / "r.nc"
    rc = main(base + ["--t1-threshold", "0.05", "--t1-new-length", "0.1", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 0 and "3 T1 transition(s)" in err and "gain it" in err
    with xr.open_dataset(out) as ds:
        assert ds.attrs["n_t1"] == 3 and ds.attrs["t1_threshold"] == 0.05
    assert main(["killifish", "plot", str(out), "-o", str(tmp_path / "r.png")]) == 0
    rc = main(base + ["--no-t1", "-o", str(tmp_path / "n.nc")])
    err = capsys.readouterr().err
    assert rc == 1 and "failed" in err and "T1 transition(s)" not in err
    rc = main(base + ["--t1-new-length", "0.005", "-o", str(tmp_path / "bad.nc")])
    err = capsys.readouterr().err
    assert rc == 2 and "--t1-new-length" in err and not (tmp_path / "bad.nc").exists()


# ------------------------------------------------------------------------------------------------
# a planar run with a T1: plot and animate draw each frame on its own topology
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def planar():
    """16-cell periodic tissue, cells 5 and 6 contract their perimeter: their junction swaps
    near t = 0.4 (cells 5, 6 lose it, 2, 10 gain it)."""
    t = regular_tissue(4, 4, noise=0.0)
    pr = Protocol(t_final=1.0, t_relax=0.0, target_cells=(5, 6), alpha_P=0.9)
    model = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0), pr)
    traj = integrate(model, SolverOptions(method="cvode-bdf", rtol=1e-7, atol=1e-7,
                                          linear_solver="sparse"), np.linspace(0, 1, 11))
    assert traj.success and len(traj.t1_events) == 1, traj.message
    return traj.to_xarray()


def test_plot_tissue_uses_the_frames_topology_and_marks_the_t1(planar):
    ds = planar
    sizes0 = [len(p) for p in plot_tissue(ds, 0.0).get_paths()]
    pc = plot_tissue(ds, 1.0)
    sizes1 = [len(p) for p in pc.get_paths()]
    lose, gain = ds["t1_cells"].values[0][:2], ds["t1_cells"].values[0][2:]
    # closed paths hold one vertex more than the cell's corners
    assert all(sizes1[c] == sizes0[c] - 1 for c in lose)
    assert all(sizes1[c] == sizes0[c] + 1 for c in gain)
    lines = [c for c in pc.axes.collections if c.get_gid() == "vertexpulse-t1"]
    assert len(lines) == 1 and len(lines[0].get_segments()) == 1
    # the segment is the new edge: its two vertices at the frame (minimum image in the box)
    seg = lines[0].get_segments()[0]
    a, b = ds["t1_vertices"].values[0]
    box = ds["box_size"].values
    d = ds["position"].values[-1, b] - ds["position"].values[-1, a]
    d -= box * np.round(d / box)
    assert np.linalg.norm(seg[1] - seg[0]) == pytest.approx(np.linalg.norm(d), rel=1e-9)
    pc0 = plot_tissue(ds, 0.0)
    assert all(len(c.get_segments()) == 0 for c in pc0.axes.collections
               if c.get_gid() == "vertexpulse-t1")


def test_run_figure_and_animation_through_a_t1(planar, tmp_path):
    save_run_figure(planar, tmp_path / "run.png", times=[0.0, 1.0])
    assert (tmp_path / "run.png").stat().st_size > 0
    assert save_animation(planar, tmp_path / "run.gif") == 11


# ------------------------------------------------------------------------------------------------
# the killifish replay (real data)
# ------------------------------------------------------------------------------------------------
@pytest.mark.data
@pytest.mark.slow
def test_killifish_replay_reaches_11_h_through_a_t1_on_edge_21_0(killifish_data):
    """The paper's final parameters, every inner vertex free, IDA rtol 1e-6: one T1, on the
    edge between tracked vertices 0 and 21 at 7.0892 h (cells 14 and 7 lose it, 17 and 8 gain
    it), then on to 11 h (without T1s the edge collapses at 7.126 h). 25-50 s here."""
    tracked = load_killifish(killifish_data)
    traj, ds = replay(build_replay(tracked))
    assert traj.success, traj.message
    assert ds.attrs["n_t1"] == 1 and ds.attrs["E_frames"] == "1..55"
    assert set(ds["t1_vertices"].values[0]) == {0, 21}
    assert set(ds["t1_cells"].values[0][:2]) == {7, 14}
    assert set(ds["t1_cells"].values[0][2:]) == {8, 17}
    assert abs(float(ds["t1_time"].values[0]) - 7.0892) < 1e-3
    np.testing.assert_array_equal(ds["time_topology"].values,
                                  (ds["time"].values > ds["t1_time"].values[0]).astype(int))
    np.testing.assert_allclose([ds.attrs["E1"], ds.attrs["E2"]], [0.017927, 0.0028325],
                               rtol=1e-3)
    assert ds.attrs["max_constraint_drift"] < 1e-8
