"""T1 transitions as located solver events, through the one driver.

The planar scene: a 16-cell regular periodic tissue (``regular_tissue(4, 4, noise=0)``) in which
two neighbouring cells (5, 6) contract their perimeter (step activity ``alpha_P = 0.9`` at t = 0):
their shared junction collapses and swaps at t = 0.39652270 (CVODE BDF, rtol 1e-10), cells 5 and
6 losing it and 2 and 10 gaining it.
"""

import numpy as np
import pytest

from vertexpulse.app import SCHEMA, build, load_scene, set_keys
from vertexpulse.errors import ParameterError, SceneError, SolverError
from vertexpulse.io import read_dataset, write_dataset
from vertexpulse.model import T1Model, VertexModel
from vertexpulse.physics import PrescribedMotion, Protocol, VertexEnergy
from vertexpulse.solve import SolverOptions, T1Options, integrate
from vertexpulse.solve.driver import _T1Book, _t1_step
from vertexpulse.tissue import Tissue, regular_tissue, spherical_cap_tissue

OUTS = np.linspace(0.0, 1.0, 11)
TARGETS = (5, 6)


def planar_model(targets=TARGETS, alpha_P=0.9, prescribed=None, motion=None):
    t = regular_tissue(4, 4, noise=0.0)
    if prescribed is not None:
        t = Tissue(t.topology, t.vertices, t.space, np.asarray(prescribed))
    e = VertexEnergy(t, 1.0, 1.0, 0.0)
    pr = Protocol(t_final=float(OUTS[-1]), t_relax=0.0, target_cells=targets, alpha_P=alpha_P)
    return VertexModel(t, e, pr, motion)


def t1_time(options, model=None, outs=OUTS, **kw):
    tr = integrate(model or planar_model(), options, outs, **kw)
    assert tr.success, tr.message
    assert len(tr.t1_events) == 1, tr.t1_events
    return tr.t1_events[0].time, tr


def cvode(method="cvode-bdf", rtol=1e-7):
    kw = dict(linear_solver="sparse") if method == "cvode-bdf" else {}
    return SolverOptions(method=method, rtol=rtol, atol=rtol, **kw)


@pytest.fixture(scope="module")
def reference():
    return t1_time(cvode(rtol=1e-10))


def test_the_vertex_model_is_a_t1_model():
    m = planar_model()
    assert isinstance(m, T1Model)
    assert (m.t1_edges[:, 0] <= m.t1_edges[:, 1]).all()
    # a regular periodic tissue: every edge (those across the seam included) alike
    assert len(m.t1_edges) == m.topology.edges.n_edges
    np.testing.assert_allclose(m.t1_edge_lengths(0.0, m.initial_state()), m.mean_edge_length(),
                               rtol=1e-12)


def test_options_are_checked():
    assert T1Options().new_length == 1.5 * T1Options().threshold
    with pytest.raises(ParameterError, match="t1.new_length"):
        T1Options(threshold=0.02, new_length=0.01)
    with pytest.raises(ParameterError, match="t1.threshold"):
        T1Options(threshold=-1.0)


@pytest.mark.parametrize("method", ["cvode-bdf", "cvode-adams"])
def test_located_t1_time_converges_with_rtol(method, reference):
    t_ref = reference[0]
    times = [t1_time(cvode(method, rtol))[0] for rtol in (1e-5, 1e-7, 1e-9)]
    err = np.abs(np.array(times) - t_ref)
    assert err[0] < 1e-3
    d = np.abs(np.diff(times))
    assert d[1] < 0.5 * d[0] or d[1] < 1e-9, (times, t_ref)
    assert err[2] < 1e-6


def test_the_event_is_at_l_T1_and_the_new_edge_at_l_new(reference):
    t_star, tr = reference
    m0 = tr.topologies[0][1]
    m1 = tr.topologies[1][1]
    assert tr.topologies[1][0] == t_star
    ev = tr.t1_events[0]
    y = tr.states[np.searchsorted(tr.times, t_star)]       # first output after the T1
    # on the new topology the swapped vertices share an edge of length about l_new (it grows)
    k = np.flatnonzero((m1.t1_edges == sorted(ev.vertices)).all(axis=1))
    assert k.size == 1
    assert m1.t1_edge_lengths(0.0, y)[k[0]] > 0.015 * m0.mean_edge_length()
    assert m1.mean_edge_length() == m0.mean_edge_length()
    assert set(ev.cells[:2]) == set(TARGETS)       # the contracting cells lose their junction


def test_dop853_locates_the_same_time(reference):
    t, _ = t1_time(SolverOptions(method="scipy-dop853", rtol=1e-9, atol=1e-9))
    assert abs(t - reference[0]) < 1e-6


def test_euler_t1_time_is_first_order_in_dt(reference):
    """Euler swaps at the end of the first step past l_T1: the gap is the scheme's O(dt) error
    plus a detection delay in [0, dt). Measured (Euler early): 8.5e-3, 2.5e-3, 1.5e-3, 1.02e-3,
    5.2e-4, 2.7e-4 at dt = 4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4: first order (gap ~ 2 dt)
    once dt <= 5e-4, where halving dt halves the gap within a factor 1.2."""
    t_ref = reference[0]
    dts = np.array([0.0005, 0.00025, 0.000125])
    gaps = []
    for dt in dts:
        t, _ = t1_time(SolverOptions(method="euler", dt=dt, euler_guard=False), outs=OUTS[:5])
        gaps.append(t - t_ref)
    gaps = np.abs(gaps)          # Euler's own error (it reaches l_T1 early here) dominates
    assert np.all(gaps < 2.5 * dts), gaps / dts
    ratios = gaps[:-1] / gaps[1:]
    assert np.all((ratios > 1.6) & (ratios < 2.4)), ratios


def test_dataset_has_the_t1_and_the_topologies(reference):
    t_star, tr = reference
    ds = tr.to_xarray()
    assert ds.attrs["n_t1"] == 1 and ds.attrs["n_flip_flops"] == 0
    assert ds.sizes["t1"] == 1 and ds.sizes["topology"] == 2
    assert ds.t1_time.values[0] == t_star
    ev = tr.t1_events[0]
    np.testing.assert_array_equal(ds.t1_vertices.values[0], ev.vertices)
    np.testing.assert_array_equal(ds.t1_cells.values[0], ev.cells)
    assert ds.t1_reversal.values[0] == 0
    np.testing.assert_array_equal(ds.topology_time.values, [0.0, t_star])
    np.testing.assert_array_equal(ds.time_topology.values, (ds.time.values > t_star).astype(int))
    # each topology is the model's: cycles padded with -1, shifts of the periodic box
    for i, (_, m) in enumerate(tr.topologies):
        for c, cyc in enumerate(m.topology.cells()):
            row = ds.topology_cell_vertices.values[i, c]
            np.testing.assert_array_equal(row[: len(cyc)], cyc)
            assert (row[len(cyc):] == -1).all()
            np.testing.assert_array_equal(ds.topology_cell_shifts.values[i, c, : len(cyc)],
                                          m.topology.cell_shifts()[c])
    # corner counts: -1 for the losing cells, +1 for the gaining ones
    n0 = (ds.topology_cell_vertices.values[0] >= 0).sum(axis=1)
    n1 = (ds.topology_cell_vertices.values[1] >= 0).sum(axis=1)
    change = np.zeros_like(n0)
    change[list(ev.cells[:2])] = -1
    change[list(ev.cells[2:])] = 1
    np.testing.assert_array_equal(n1 - n0, change)
    # the areas still tile the box at every output (measured on the topology in force)
    box = tr.model.tissue.box
    np.testing.assert_allclose(ds.cell_area.sum("cell").values, box[0] * box[1], rtol=1e-10)
    # the UGRID mesh is the t = 0 mesh; the old variables are all there
    for name in ("position", "cell_area", "cell_perimeter", "cell_anisotropy", "A0", "P0",
                 "energy", "segment_start", "target"):
        assert name in ds


def test_disabled_t1_keeps_the_collapse_check():
    tr = integrate(planar_model(), cvode(), OUTS, t1=T1Options(enabled=False))
    assert tr.status == "failed" and "no T1 transition swaps it" in tr.message
    assert tr.t1_events == [] and tr.to_xarray().attrs["n_t1"] == 0


def test_flip_flops_are_counted_and_do_not_chatter():
    """Forced: the driver's T1 step applied again and again to the edge it has just made (still
    at l_new, never grown): every repeat is a flip-flop and a reversal on the same four cells,
    and the one after max_flip_flops stops the run with a message naming them. (A scene that
    chatters by itself is not in this file.)"""
    m = planar_model()
    book = _T1Book(T1Options(max_flip_flops=2), m.mean_edge_length())
    y = m.initial_state()
    k0 = 0
    a, b = m.t1_edges[k0]
    for n in range(3):
        k = int(np.flatnonzero((m.t1_edges == [min(a, b), max(a, b)]).all(axis=1))[0])
        m, y = _t1_step(m, book, k, 0.1 * n, y)
        assert len(y) == m.layout.size
    assert [e.flip_flop for e in book.events] == [False, True, True]
    assert [e.reversal for e in book.events] == [False, True, True]
    assert book.n_flip_flops == 2
    cells = set(book.events[0].cells)
    assert all(set(e.cells) == cells for e in book.events)
    # a growth past l_new forgets the edge: the next T1 there is no flip-flop
    k = int(np.flatnonzero((m.t1_edges == [min(a, b), max(a, b)]).all(axis=1))[0])
    with pytest.raises(SolverError, match="flip-flop.*max_flip_flops = 2"):
        _t1_step(m, book, k, 0.3, y)
    book.fresh.clear()
    m, y = _t1_step(m, book, k, 0.4, y)
    assert book.events[-1].reversal and not book.events[-1].flip_flop


def test_a_prescribed_vertex_refuses_the_swap_and_keeps_the_partial_run(reference):
    t_star, tr0 = reference
    ev = tr0.t1_events[0]
    # the vertex follows its free trajectory (frames of the reference run up to the T1)
    v = ev.vertices[0]
    fine = integrate(planar_model(), cvode(), np.linspace(0.0, t_star, 41))
    motion = PrescribedMotion(fine.times, fine.positions[:, [v]])
    m = planar_model(prescribed=[v], motion=motion)
    tr = integrate(m, cvode(), OUTS)
    assert tr.status == "failed"
    assert "prescribed" in tr.message and "t = " in tr.message
    assert f"vertices {ev.vertices[0]}" in tr.message or f"vertex {ev.vertices[0]}" in tr.message
    assert len(tr.times) >= 4 and tr.times[-1] <= 1.0
    assert tr.to_xarray().attrs["status"] == "failed"


def test_a_swap_on_the_sphere_through_ida_keeps_the_radius():
    cap = spherical_cap_tissue(60, radius=3.0, cap_angle=0.9, seed=1)
    m0 = VertexModel(cap, VertexEnergy(cap, 1.0, 1.0, 0.0), Protocol(t_final=1.0, t_relax=0.0))
    inner = m0.t1_edges[[m0.t1_refusal(a, b) is None for a, b in m0.t1_edges]]
    assert len(inner)
    # contract the two cells that share the first swappable edge
    edges = cap.topology.edges
    e = np.flatnonzero((edges.vertices == inner[0]).all(axis=1))[0]
    targets = tuple(int(c) for c in edges.cells[e])
    pr = Protocol(t_final=0.08, t_relax=0.0, target_cells=targets, alpha_P=0.9)
    m = VertexModel(cap, VertexEnergy(cap, 1.0, 1.0, 0.0), pr)
    tr = integrate(m, SolverOptions(method="ida", linear_solver="sparse", rtol=1e-6, atol=1e-6),
                   np.linspace(0.0, 0.08, 5))       # the T1 is at t = 0.0533
    assert tr.t1_events, tr.message
    assert tr.success, tr.message
    assert set(tr.t1_events[0].cells[:2]) == set(targets)
    assert tr.max_drift < 1e-5
    ds = tr.to_xarray()
    assert ds.attrs["n_t1"] == len(tr.t1_events)
    r = np.linalg.norm(tr.positions[-1][cap.free], axis=1)
    np.testing.assert_allclose(r, 3.0, rtol=1e-5)


def test_the_dataset_round_trips_through_netcdf(reference, tmp_path):
    _, tr = reference
    ds = tr.to_xarray()
    back = read_dataset(write_dataset(ds, tmp_path / "run.nc"))
    for name in ("t1_time", "t1_vertices", "t1_cells", "t1_reversal", "topology_time",
                 "topology_cell_vertices", "topology_cell_shifts", "time_topology"):
        np.testing.assert_array_equal(back[name].values, ds[name].values, err_msg=name)
    # a run without T1s: an empty t1 dimension and one topology
    quiet = integrate(planar_model(alpha_P=0.1), cvode(), OUTS[:3]).to_xarray()
    back = read_dataset(write_dataset(quiet, tmp_path / "quiet.nc"))
    assert back.sizes["t1"] == 0 and back.sizes["topology"] == 1
    assert back.attrs["n_t1"] == 0 and (back.time_topology.values == 0).all()


def test_a_would_be_triangle_is_refused_with_the_time_edge_and_cells():
    """Cell 5 loses one side per T1 on its edges (6 -> 3); the next one would leave it two."""
    m = planar_model()
    book = _T1Book(T1Options(), m.mean_edge_length())
    y = m.initial_state()
    for n in range(4):
        tp = m.topology
        edges = tp.edges
        mine = np.flatnonzero((edges.cells == 5).any(axis=1) & (edges.cells[:, 1] >= 0))
        watched = [int(np.flatnonzero((m.t1_edges == edges.vertices[e]).all(axis=1))[0])
                   for e in mine]
        if n < 3:
            ok = [k for k in watched if m.t1_refusal(*m.t1_edges[k]) is None]
            m, y = _t1_step(m, book, ok[0], 0.1 * n, y)
            assert 5 in book.events[-1].cells[:2]
        else:
            assert tp.cell_sizes[5] == 3
            a, b = m.t1_edges[watched[0]]
            with pytest.raises(SolverError, match=r"at t = 0.3 .*vertices .*cell 5 has 3 sides"):
                _t1_step(m, book, watched[0], 0.3, y)


def test_the_scene_t1_table():
    assert list(SCHEMA["t1"]) == ["enabled", "threshold", "new_length", "max_flip_flops"]
    scene = set_keys(load_scene(None), {"tissue.kind": "hexagonal", "tissue.cells": 48,
                                        "t1.threshold": 0.02, "t1.new_length": 0.04})
    built = build(scene)
    assert built.t1 == T1Options(threshold=0.02, new_length=0.04)
    with pytest.raises(SceneError, match="t1.new_length"):
        build(set_keys(scene, {"t1.new_length": 0.01}))
    # the flip-flop limit is a scene key (a fluid tissue needs more than the default 5)
    assert build(set_keys(scene, {"t1.max_flip_flops": 40})).t1.max_flip_flops == 40
    with pytest.raises(SceneError, match="t1.max_flip_flops"):
        set_keys(scene, {"t1.max_flip_flops": -1})
