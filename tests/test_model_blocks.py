"""Small pieces of the one vertex model (vertexpulse.model.model) checked against references
built here, each on a tissue of one to seven cells:

- the watched T1 edges are the edges shared by two cells with at least one free end, counted
  by hand from the cells' vertex cycles;
- a segment is a gradient flow exactly when no pulse's support ``(t0, t0 + dT)`` (where the
  closed-form pulse shape is non-zero) overlaps it, with no plasticity, expansion or motion;
- the largest Hessian eigenvalue is 0 without a free vertex (and explicit Euler with its
  stability guard runs on such a model), and for one free vertex it is the larger eigenvalue of
  the 2 x 2 central-difference Hessian of the energy;
- the exact Jacobian-vector products (the numpy formula and the compiled kernel) equal central
  differences of the right-hand side, with prescribed vertices and both reference blocks;
- a NaN in the state is reported with the vertex coordinate, ``A0`` or ``P0`` entry it is in,
  as the layout (positions, then A0, then P0) places it.
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse import Protocol, Pulse, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.tissue import flower, hexagon

SQRT3 = np.sqrt(3.0)


def with_prescribed(tissue, prescribed):
    return type(tissue)(tissue.topology, tissue.vertices, tissue.space,
                        np.asarray(prescribed, dtype=np.int64))


# ---------------------------------------------------------------------------- T1 edges
def test_watched_edges_are_the_shared_edges_with_a_free_end():
    """On the seven-hexagon flower with the two ends of one inner edge (vertices 0, 1) and one
    border vertex prescribed, the watched edges are those that two cells share and that have a
    free end, counted from the cells' vertex cycles: border edges and the inner edge between
    two prescribed vertices are not watched."""
    base = flower()
    prescribed = [0, 1, 12]
    tissue = with_prescribed(base, prescribed)
    model = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0), Protocol(t_final=1.0))
    uses: dict[tuple[int, int], int] = {}
    for cyc in tissue.topology.cells():
        cyc = [int(v) for v in cyc]
        for a, b in zip(cyc, cyc[1:] + cyc[:1]):
            key = (min(a, b), max(a, b))
            uses[key] = uses.get(key, 0) + 1
    fixed = set(prescribed)
    expected = {e for e, n in uses.items() if n == 2 and not set(e) <= fixed}
    assert (0, 1) in uses and uses[(0, 1)] == 2          # the inner edge left out
    assert len(expected) == 11 and sum(n == 1 for n in uses.values()) == 18
    watched = [tuple(int(v) for v in e) for e in model.t1_edges]
    assert len(watched) == len(set(watched))
    assert set(watched) == expected
    assert all(a <= b for a, b in watched)


# ---------------------------------------------------------------------------- switches
def _support_overlaps(t_start, t_end, t0, dur):
    """Whether the pulse shape ``-sin(pi (t - t0) / d1)`` / ``(d1/d2) sin(...)`` (phi = 0.5:
    ``-sin(2 pi (t - t0) / dT)``), non-zero exactly on ``(t0, t0 + dT)`` minus its midpoint,
    is non-zero somewhere in ``(t_start, t_end)``: sampled densely."""
    t = np.linspace(t_start, t_end, 4001)[1:-1]
    s = np.where((t > t0) & (t < t0 + dur), -np.sin(2 * np.pi * (t - t0) / dur), 0.0)
    return bool(np.any(np.abs(s) > 1e-12))


@pytest.mark.parametrize("t_start, t_end", [
    (0.0, 2.0),       # ends where the pulse starts
    (3.0, 5.0),       # starts where the pulse ends
    (0.0, 1.9),
    (3.1, 4.0),
    (1.5, 2.5),       # overlaps its start
    (2.5, 2.7),       # inside
    (2.5, 4.0),       # overlaps its end (starts after t0 + dT / 2)
    (2.9, 10.0),
    (1.0, 6.0),       # covers it
])
def test_gradient_flow_exactly_off_the_pulse_support(t_start, t_end):
    """A medial pulse from t0 = 2 of duration 1 and no plasticity, expansion or motion: the
    segment is a gradient flow exactly when the pulse shape vanishes on it (touching the
    support's ends does not count), and the activity is on (t_relax = 0)."""
    tissue = hexagon()
    pr = Protocol(t_final=10.0, pulses=(Pulse(0, "A", 2.0, 1.0, 0.4),))
    model = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0), pr)
    seg = model.switches(t_start, t_end)
    assert seg.active
    assert seg.gradient_flow == (not _support_overlaps(t_start, t_end, 2.0, 1.0))


# ---------------------------------------------------------------------------- Hessian
def clamped_cell():
    """A hexagon with all six vertices prescribed and A0 evolving (nu_A = 1): no free vertex."""
    tissue = with_prescribed(hexagon(), np.arange(6))
    return VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0),
                       Protocol(t_final=1.0, nu_A=1.0),
                       A0_init=np.array([1.5 * SQRT3 + 1.0]))


def test_no_free_vertex_has_hessian_eigenvalue_zero_and_euler_guard_runs():
    """Nothing moves without a free vertex: lambda_max = 0 (any dt is stable), and Euler with
    its stability guard on integrates ``d' = -d`` to the closed form of its steps,
    ``(1 - h)^n``."""
    model = clamped_cell()
    assert model.layout.positions.stop == 0
    assert model.max_hessian_eigenvalue(0.0, model.initial_state()) == 0.0
    tr = integrate(model, SolverOptions(method="euler", dt=0.1, euler_guard=True), [1.0])
    assert tr.success, tr.message
    d = tr.states[-1, 0] - 1.5 * SQRT3
    assert d == pytest.approx(0.9 ** 10, rel=1e-12)


def test_one_free_vertex_hessian_eigenvalue_against_central_differences():
    """The flower with every vertex but vertex 0 prescribed (a 2 x 2 Hessian, the dense branch):
    lambda_max is the larger eigenvalue of the central-difference Hessian of the energy."""
    base = flower(noise=0.05, seed=2)
    tissue = with_prescribed(base, np.arange(1, base.n_vertices))
    en = VertexEnergy(tissue, 1.3, 0.7, 0.1)
    model = VertexModel(tissue, en, Protocol(t_final=1.0),
                        A0_init=0.9 * np.full(7, 1.5 * SQRT3), P0_init=np.full(7, 5.5))
    y = model.initial_state() + np.array([0.03, -0.02])
    seg = model.switches(0.0, 0.0)

    def energy(p):
        r = model.positions(0.0, p)
        return en.evaluate(r, seg.A0, seg.P0).energy

    h = 1e-4
    H = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * h, np.eye(2)[j] * h
            H[i, j] = (energy(y + ei + ej) - energy(y + ei - ej) - energy(y - ei + ej)
                       + energy(y - ei - ej)) / (4 * h * h)
    ref = np.linalg.eigvalsh(0.5 * (H + H.T)).max()
    assert ref > 1.0
    assert model.max_hessian_eigenvalue(0.0, y, seg) == pytest.approx(ref, rel=1e-5)


# ---------------------------------------------------------------------------- Jacobian products
@pytest.mark.parametrize("kernels", ["numpy", "numba"])
@pytest.mark.parametrize("prescribed", [(), (12, 13, 20)])
def test_exact_jacobian_products_equal_central_differences(kernels, prescribed):
    """``jtimes`` (numpy formula or compiled kernel) on the noisy flower with plasticity on A0
    and P0 and a medial pulse, in an active segment, all vertices free or three prescribed:
    equal to the central difference ``(f(y + h v) - f(y - h v)) / 2h`` of the right-hand side
    (measured: 1e-9 of max |Jv| = 10, round-off and h^2 terms)."""
    tissue = with_prescribed(flower(noise=0.05, seed=1), prescribed)
    pr = Protocol(t_final=1.0, nu_A=0.7, nu_P=0.4, pulses=(Pulse(1, "A", 0.0, 1.0, 0.3),))
    model = VertexModel(tissue, VertexEnergy(tissue, 1.3, 0.8, 0.1, kernels=kernels), pr)
    lay = model.layout
    assert lay.evolve_A0 and lay.evolve_P0
    rng = np.random.default_rng(0)
    y = model.initial_state()
    y[lay.positions] += 0.05 * rng.standard_normal(lay.positions.stop)
    y[lay.A0] *= 1.1
    y[lay.P0] *= 0.9
    seg = model.switches(0.1, 0.5)
    assert seg.active
    jv = model.jtimes_setup(0.2, y, seg)
    assert (jv.state is not None) == (kernels == "numba")
    h = 1e-6
    for _ in range(2):
        v = rng.standard_normal(lay.size)
        fd = (model.rhs(0.2, y + h * v, seg) - model.rhs(0.2, y - h * v, seg)) / (2 * h)
        got = model.jtimes(jv, v)
        assert np.abs(fd).max() > 1.0
        np.testing.assert_allclose(got, fd, rtol=0, atol=1e-7 * np.abs(fd).max())


# ---------------------------------------------------------------------------- health messages
def test_nan_entries_are_named_by_their_block():
    """The flower with A0 and P0 evolving (7 cells, 24 free vertices: positions 0-47, A0 48-54,
    P0 55-61): a NaN at each block's first and last entry is named as that block's vertex
    coordinate or cell."""
    tissue = flower()
    model = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0),
                        Protocol(t_final=1.0, nu_A=0.5, nu_P=0.5))
    lay = model.layout
    assert (lay.positions.stop, lay.A0.start, lay.P0.start, lay.size) == (48, 48, 55, 62)
    cases = {0: "coordinate x of vertex 0", 47: "coordinate y of vertex 23",
             48: "A0 of cell 0", 54: "A0 of cell 6", 55: "P0 of cell 0", 61: "P0 of cell 6"}
    for i, what in cases.items():
        y = model.initial_state()
        y[i] = np.nan
        msg = model.check_state(0.5, y, 1e-6)
        assert msg is not None and msg.startswith(f"{what} (state entry {i})"), (i, msg)
