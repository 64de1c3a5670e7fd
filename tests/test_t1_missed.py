"""T1s that a solver's own event detection cannot see, made by the driver (issue 20, item 3).

- **Junctions closing together.** In the noise-free 16-cell regular tissue, the row of cells
  4-7 contracting its perimeters (``alpha_P = 0.9`` at t = 0) closes its four junctions at the
  same time, t = 0.2319 (by symmetry). After the first located swap the other three are at or
  below ``l_T1``, never positive again, so no solver reports them: before this rule CVODE at its
  default tolerance ran on until an edge collapsed (the run failed at t = 0.240 with an edge of
  2.6e-7), Euler at dt = 1e-3 made the other swaps 21, 23 and 50 steps late, and Euler at
  dt = 0.01 failed at t = 0.24 with the energy rising.
- **An edge that reverses within one Euler step.** ``studies/examples/t1.toml`` with Euler at
  dt = 0.01: edge 15-91 shrinks to ~0.013 (l_T1 = 0.0101) and then turns by more than a right
  angle between two step ends without either end below l_T1; it was never swapped (2 T1s
  instead of CVODE's 3, edge 15-91 at t = 1.20937).
- **Edges short at t = 0** are swapped before the first step.
"""

import numpy as np
import pytest

from vertexpulse.app import build, load_scene, set_keys
from vertexpulse.errors import T1Warning
from vertexpulse.io import read_dataset, write_dataset
from vertexpulse.model import VertexModel
from vertexpulse.physics import Protocol, VertexEnergy
from vertexpulse.solve import SolverOptions, T1Options, integrate
from vertexpulse.solve.driver import _T1Book, _t1_step
from vertexpulse.tissue import (BUILD_MIN_EDGE, edge_lengths, regular_tissue,
                                spherical_cap_tissue, swappable_edges, t1_swap, voronoi_tissue)

from conftest import repository_root

OUTS = np.linspace(0.0, 1.0, 11)
ROW = (4, 5, 6, 7)
#: the four junctions of the row's cells with their neighbours above/below (vertex pairs)
ROW_EDGES = {(0, 17), (6, 18), (10, 20), (14, 22)}


def row_model():
    t = regular_tissue(4, 4, noise=0.0)
    pr = Protocol(t_final=1.0, t_relax=0.0, target_cells=ROW, alpha_P=0.9)
    return VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0), pr)


@pytest.fixture(scope="module")
def row_reference():
    """One junction's T1 time, tight (DOP853 rtol 1e-12): the row's symmetry makes it every
    junction's time."""
    tr = integrate(row_model(), SolverOptions(method="scipy-dop853", rtol=1e-12, atol=1e-12),
                   OUTS)
    assert tr.success, tr.message
    return tr


def _swept(tr):
    last = tr.topologies[-1][1]
    return last.geometry(last.positions(tr.times[-1], tr.states[-1]))


def test_four_junctions_closing_together_are_all_swapped_by_cvode_at_its_defaults(
        row_reference):
    tr = integrate(row_model(), SolverOptions(method="cvode-bdf", linear_solver="sparse"), OUTS)
    assert tr.success, tr.message
    assert {e.vertices for e in tr.t1_events} == ROW_EDGES
    times = np.array([e.time for e in tr.t1_events])
    t_ref = np.array([e.time for e in row_reference.t1_events])
    assert len(t_ref) == 4 and np.ptp(t_ref) < 1e-9
    assert np.ptp(times) == 0.0                     # the first located, the others at once
    assert abs(times[0] - t_ref[0]) < 1e-4          # rtol 1e-6
    # the cells stay as the reference's: no junction passed through zero on the way
    np.testing.assert_allclose(_swept(tr).area, _swept(row_reference).area, rtol=1e-4)
    assert _swept(tr).length.min() > 0.4


@pytest.mark.parametrize("dt, late", [(1e-3, 2e-3), (1e-2, 2e-2)])
def test_euler_swaps_every_junction_that_crossed_in_the_same_step(row_reference, dt, late):
    """(At dt = 0.01 the four new edges set the stability limit to 0.0097 after the swaps, which
    the run says once: Euler's limit is checked on every new topology.)"""
    if dt > 0.005:
        with pytest.warns(RuntimeWarning, match=r"exceeds the stability limit .* at t = 0\.23"):
            tr = integrate(row_model(), SolverOptions(method="euler", dt=dt), OUTS)
    else:
        tr = integrate(row_model(), SolverOptions(method="euler", dt=dt), OUTS)
    assert tr.success, tr.message
    assert {e.vertices for e in tr.t1_events} == ROW_EDGES
    times = np.array([e.time for e in tr.t1_events])
    assert np.ptp(times) == 0.0                      # the same step end
    assert times[0] == pytest.approx(dt * round(times[0] / dt), abs=1e-12)
    assert abs(row_reference.t1_events[0].time - times[0]) < late
    np.testing.assert_allclose(_swept(tr).area, _swept(row_reference).area, rtol=20 * dt)


def t1_scene(**keys):
    sc = load_scene(repository_root() / "studies" / "examples" / "t1.toml")
    return build(set_keys(sc, keys))


@pytest.fixture(scope="module")
def t1_cvode():
    b = t1_scene(**{"solver.rtol": 1e-9, "solver.atol": 1e-9})
    tr = integrate(b.model, b.options, b.output_times, t1=b.t1)
    assert tr.success
    return tr


def test_an_edge_that_reverses_within_an_euler_step_is_swapped(t1_cvode):
    """Euler dt = 0.01 on the example T1 scene: edge 15-91 turns by more than a right angle
    between two step ends (it shrinks to ~0.013 and passes l_T1 = 0.0101 inside the step); the
    driver locates the crossing on Euler's straight path and swaps it there."""
    b = t1_scene(**{"solver.method": "euler", "solver.dt": 0.01})
    path = []
    tr = integrate(b.model, b.options, b.output_times, t1=b.t1,
                   on_step=lambda s: path.append((s.t, s.y.copy())))
    assert tr.success, tr.message
    ref = {e.vertices: e.time for e in t1_cvode.t1_events}
    got = {e.vertices: e.time for e in tr.t1_events}
    assert set(got) == set(ref) == {(11, 12), (15, 91), (52, 53)}
    for edge, t_ref in ref.items():
        assert abs(got[edge] - t_ref) < 0.02, (edge, got[edge], t_ref)
    # the located time lies strictly inside an Euler step (not at a multiple of dt), and the
    # edge reversed over that step without either end below l_T1
    t15 = got[(15, 91)]
    assert abs(t15 / 0.01 - round(t15 / 0.01)) > 1e-3
    m = tr.topologies[[e.vertices for e in tr.t1_events].index((15, 91))][1]
    k = [tuple(e) for e in m.t1_edges].index((15, 91))
    t0, before = [(t, y) for t, y in path if t < t15][-1]
    cut = [y for t, y in path if t == t15][0]           # the observers see the step end at t*
    l_t1 = b.t1.threshold * b.model.mean_edge_length()
    v0, vc = (m.t1_edge_vectors(m.positions(0.0, y), np.array([k]))[0] for y in (before, cut))
    assert np.linalg.norm(v0) > l_t1 > 0.75 * np.linalg.norm(v0)
    assert vc @ v0 / np.linalg.norm(v0) == pytest.approx(l_t1, rel=1e-9)
    # the whole Euler step (the straight path continued to t0 + dt) ends reversed and longer
    # than l_T1: no solver event
    v1 = v0 + (vc - v0) * 0.01 / (t15 - t0)
    assert v0 @ v1 < 0 and np.linalg.norm(v1) > l_t1


def test_an_edge_short_at_the_start_is_swapped_before_the_first_step():
    t = regular_tissue(4, 4, noise=0.0)
    r = t.vertices.copy()
    a, b = (int(v) for v in t.topology.edges.vertices[10])
    mid = 0.5 * (r[a] + r[b])
    r[a], r[b] = mid + 0.004 * (r[a] - mid), mid + 0.004 * (r[b] - mid)   # 0.4 % of the edge
    t = t.with_vertices(r)
    m = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0), Protocol(t_final=0.5))
    for opt in (SolverOptions(method="cvode-bdf", linear_solver="sparse"),
                SolverOptions(method="euler", dt=1e-3)):
        tr = integrate(m, opt, [0.0, 0.1])
        assert tr.success, tr.message
        assert [(e.time, e.vertices) for e in tr.t1_events] == [(0.0, (min(a, b), max(a, b)))]
        # the output at t = 0 is the state given (before the swap); the topology from t = 0 on
        # is the swapped one
        assert [tt for tt, _ in tr.topologies] == [0.0, 0.0]
        assert list(tr.time_topology) == [0, 1]
    # with the T1s off the short edge stays (and the run is the plain gradient flow)
    off = integrate(m, SolverOptions(method="cvode-bdf"), [0.0, 0.1], t1=T1Options(enabled=False))
    assert off.success and not off.t1_events


def test_package_built_tissues_have_no_edge_at_l_T1():
    """The builders swap edges shorter than BUILD_MIN_EDGE = 0.02 of the mean edge (the top of
    the model note's l_T1 range): the default 494-cell tissue had one of 7.6e-4 of the mean, the
    sphere study's 200-cell cap one of 1.7e-5 of it."""
    for tissue in (voronoi_tissue(494, seed=1), voronoi_tissue(48, seed=1),
                   regular_tissue(19, 26, noise=0.1, seed=1)):
        lengths = edge_lengths(tissue)
        assert lengths.min() > BUILD_MIN_EDGE * lengths.mean()
    cap = spherical_cap_tissue(200, radius=5.0, cap_angle=1.6, seed=1)
    lengths = edge_lengths(cap)
    ev = cap.topology.edges.vertices
    ok = {tuple(e) for e in swappable_edges(cap)}
    swappable = np.array([tuple(e) in ok for e in ev])
    assert lengths[swappable].min() > BUILD_MIN_EDGE * lengths.mean()
    # what is shorter lies on the prescribed border, where no T1 is made
    assert lengths.min() > T1Options().threshold * lengths.mean()


def test_default_tissue_stability_limit_is_set_by_the_cells():
    """The 7.6e-4 edge of the unswapped default tissue set the Hessian's largest eigenvalue of
    the default scene to 257.9 (2/lambda_max = 0.0078: Euler at dt = 0.01 unstable at t = 0);
    swapped at build time it is 13.9 (2/lambda_max = 0.144)."""
    b = build(load_scene(None))
    lam = b.model.max_hessian_eigenvalue(0.0, b.model.initial_state())
    assert lam == pytest.approx(13.92, rel=1e-2)


@pytest.fixture(scope="module")
def near_fourfold():
    """The default 494-cell tissue as the Voronoi construction gives it, before the builder's
    swap: its 7.6e-4-of-the-mean edge restored (the builder's swap undone by a swap of the new
    edge, which gives back the original topology). Without line tension (J = 0) the four cells
    there relax towards the four-fold point whichever way the edge is swapped: a real run that
    flip-flops (the sphere study's cap did the same before the cap builder swapped its 1.7e-5
    edge)."""
    t = voronoi_tissue(494, seed=1)
    lengths = edge_lengths(t)
    mean = lengths.mean()
    k = int(np.argmin(np.abs(lengths - 1.5 * BUILD_MIN_EDGE * mean)))
    a, b = (int(v) for v in t.topology.edges.vertices[k])
    raw, _, _ = t1_swap(t, t.vertices, a, b, 7.6e-4 * mean)
    return VertexModel(raw, VertexEnergy(raw, 1.0, 1.0, 0.0), Protocol(t_final=0.4)), (a, b)


def test_a_real_run_that_flip_flops_warns_once_and_flags_what_it_counts(near_fourfold, tmp_path):
    m, edge = near_fourfold
    opt = SolverOptions(method="cvode-bdf", linear_solver="sparse")
    with pytest.warns(T1Warning) as caught:
        tr = integrate(m, opt, [0.0, 0.2, 0.4])
    assert tr.success, tr.message
    ev = tr.t1_events
    # swapped at t = 0 (below l_T1 there), then back and forth on the same edge and cells
    assert [e.vertices for e in ev] == [edge] * len(ev) and ev[0].time == 0.0
    assert [e.flip_flop for e in ev] == [False] + [True] * (len(ev) - 1)
    assert tr.n_flip_flops == len(ev) - 1 >= 2
    assert len(caught) == 1
    first = ev[1]
    msg = str(caught[0].message)
    assert msg.startswith(f"T1 flip-flop at t = {first.time:.6g}: the edge between vertices "
                          f"{edge[0]} and {edge[1]} (cells "
                          f"{', '.join(map(str, sorted(first.cells)))})")
    ds = tr.to_xarray()
    assert ds.attrs["warnings"] == msg
    assert int(ds["t1_flip_flop"].sum()) == ds.attrs["n_flip_flops"] == tr.n_flip_flops
    write_dataset(ds, tmp_path / "ff.nc")
    assert read_dataset(tmp_path / "ff.nc").attrs["warnings"] == msg
    # the limit: one flip-flop allowed, the run stops at the second, counting what it flagged
    with pytest.warns(T1Warning):
        stop = integrate(m, opt, [0.0, 0.2, 0.4], t1=T1Options(max_flip_flops=1))
    assert stop.status == "failed" and "max_flip_flops = 1" in stop.message
    assert stop.n_flip_flops == 1 == sum(e.flip_flop for e in stop.t1_events)


def test_a_run_without_flip_flops_has_no_warning():
    tr = integrate(row_model(), SolverOptions(method="cvode-bdf", linear_solver="sparse"), OUTS)
    assert tr.n_flip_flops == 0 and tr.warnings == []
    assert tr.to_xarray().attrs["warnings"] == ""


def test_flip_flop_bookkeeping_counts_every_set_and_forgets_grown_edges():
    """The driver's T1 step applied to fresh edges of two different sets of cells: each set's
    repeats are flip-flops, counted over all sets; an edge that grew past l_new is forgotten."""
    m = row_model()
    book = _T1Book(T1Options(max_flip_flops=5), m.mean_edge_length())
    y = m.initial_state()

    def index(m, a, b):
        return int(np.flatnonzero((m.t1_edges == [a, b]).all(axis=1))[0])

    first, second = sorted(ROW_EDGES)[:2]
    for n in range(2):
        for a, b in (first, second):
            m, y = _t1_step(m, book, index(m, a, b), 0.1 * n, y)
    assert [e.flip_flop for e in book.events] == [False, False, True, True]
    assert book.n_flip_flops == 2 and len(book.flip_flops) == 2
    assert len(book.warnings) == 1 and "at t = 0.1:" in book.warnings[0]
    # grown past l_new (book.grow at a state where the fresh edge is long): forgotten
    r = m.positions(0.0, y).copy()
    a, b = first
    mid = 0.5 * (r[a] + r[b])
    r[a], r[b] = mid + 10 * (r[a] - mid), mid + 10 * (r[b] - mid)
    y2 = y.copy()
    m.layout.free_positions(y2)[:] = r[m.tissue.free]
    book.grow(m, 0.2, y2)
    assert (min(a, b), max(a, b)) not in book.fresh and len(book.fresh) == 1
    m, y = _t1_step(m, book, index(m, a, b), 0.3, y2)
    assert not book.events[-1].flip_flop and book.n_flip_flops == 2
