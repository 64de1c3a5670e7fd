"""Edges of the integration driver (vertexpulse.solve.driver) against its documented rules, on
a hexagon whose six vertices are all prescribed (nothing moves, so every edge keeps its
length 1 exactly) and the seven-hexagon flower:

- the default collapse threshold is ``1e-6`` times the mean initial edge: with the model's
  mean edge set to ``1 / 1.005e-6`` the edges of length 1 are 1.005e-6 of it, above the
  threshold (the run succeeds), and at ``1 / 0.995e-6`` they are below it (the run stops naming
  the edge);
- an edge at ``l_T1`` at the start, or within ``DUE_RTOL = 1e-9`` above it, is swapped at
  ``t = 0`` before the first step (and one 1e-6 above is not).
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.solve import T1Options
from vertexpulse.tissue import flower, hexagon

SQRT3 = np.sqrt(3.0)


def clamped_hexagon(mean_edge):
    base = hexagon()
    tissue = type(base)(base.topology, base.vertices, base.space, np.arange(6))
    return VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0),
                       Protocol(t_final=0.2, nu_A=1.0),
                       A0_init=np.array([1.5 * SQRT3 + 1.0]), mean_edge=mean_edge)


@pytest.mark.parametrize("ratio, ok", [(1.005e-6, True), (0.995e-6, False)])
def test_default_min_edge_is_a_millionth_of_the_mean_edge(ratio, ok):
    model = clamped_hexagon(1.0 / ratio)
    tr = integrate(model, SolverOptions(method="euler", dt=0.05, euler_guard=False),
                   [0.0, 0.1, 0.2], t1=T1Options(enabled=False))
    assert tr.success == ok, tr.message
    if not ok:
        assert "shrank to 1" in tr.message
    else:
        assert tr.states[-1, 0] - 1.5 * SQRT3 == pytest.approx(0.95 ** 4, rel=1e-12)


def flower_with_short_edge(length):
    """The flower with the inner edge 0-1 (between cells 0 and 3, both ends three-fold and
    free) shortened to ``length`` symmetrically about its midpoint."""
    tissue = flower()
    model = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0), Protocol(t_final=0.01))
    r = tissue.vertices.copy()
    mid, u = 0.5 * (r[0] + r[1]), (r[1] - r[0]) / np.linalg.norm(r[1] - r[0])
    r[0], r[1] = mid - 0.5 * length * u, mid + 0.5 * length * u
    y = model.layout.pack(r)
    assert (0, 1) in {tuple(e) for e in model.t1_edges.tolist()}
    return model, y


@pytest.mark.parametrize("above, swapped", [(0.0, True), (5e-10, True), (1e-6, False)])
def test_an_edge_at_l_t1_at_the_start_is_swapped_at_once(above, swapped):
    """``l_T1 = 0.05``, the edge at ``l_T1 (1 + above)``: swapped at t = 0 (the first T1 event)
    when within 1e-9 of it."""
    model, y = flower_with_short_edge(0.05 * (1.0 + above))
    scale = model.mean_edge_length()
    t1 = T1Options(threshold=0.05 / scale, new_length=0.08 / scale)
    tr = integrate(model, SolverOptions(method="euler", dt=1e-3, euler_guard=False), [1e-3],
                   y0=y, t1=t1)
    assert tr.success, tr.message
    at_start = [e for e in tr.t1_events if e.time == 0.0]
    assert bool(at_start) == swapped, tr.t1_events
    if swapped:
        assert at_start[0].vertices == (0, 1)
