"""Solver-side tables and blocks checked against their definitions, built here by hand:

- how a constrained model is held on its manifold (``SolverOptions.drift_control``) and the
  Baumgarte rate the options give it, for every method and ``constraint`` choice, against the
  table of the ``constraint`` option's documentation: Euler projects after every step whatever
  ``constraint`` says (so it never stabilises), ``"auto"`` stabilises with IDA and projects
  otherwise, an explicit choice is kept by CVODE, DOP853 and IDA;
- the block-Jacobi preconditioner's blocks: the state indices of each free vertex's
  ``dim x dim`` block, vertex 0 included, and every other state, on a hand-written layout; and
  its solve ``z = P^-1 r`` against ``P = blockdiag(I - gamma J)`` built densely from the
  assembled Jacobian of a flower.
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel
from vertexpulse.model import StateLayout
from vertexpulse.solve import stabilisation_rate
from vertexpulse.solve.options import METHODS
from vertexpulse.solve.solvers import CVODESolver
from vertexpulse.tissue import flower


def expected_drift_control(method: str, constraint: str) -> str:
    """The ``constraint`` option's table."""
    if method == "euler":
        return "project-every-step"
    if constraint == "auto":
        return "stabilise" if method == "ida" else "project"
    return constraint


@pytest.mark.parametrize("constraint", ["auto", "project", "stabilise"])
@pytest.mark.parametrize("method", METHODS)
def test_drift_control_and_stabilisation_rate_follow_the_option_table(method, constraint):
    opt = SolverOptions(method=method, constraint=constraint, stabilisation=37.0)
    want = expected_drift_control(method, constraint)
    assert opt.drift_control == want
    assert stabilisation_rate(opt) == (37.0 if want == "stabilise" else 0.0)


def test_the_methods_cover_euler_cvode_dop853_and_ida():
    assert {"euler", "ida", "scipy-dop853", "cvode-bdf", "cvode-adams"} <= set(METHODS)


def test_block_indices_of_a_hand_written_layout():
    """5 vertices, 1, 2 and 4 free (so vertex 0 is prescribed) and then 0, 1, 3 free (vertex 0
    free: its block is dofs 0, 1), two cells with A0 evolving."""
    lay = StateLayout(5, np.array([1, 2, 4]), 2, evolve_A0=True)
    blocks, rest = CVODESolver.block_indices(lay)
    np.testing.assert_array_equal(blocks, [[0, 1], [2, 3], [4, 5]])
    np.testing.assert_array_equal(rest, [6, 7])
    lay = StateLayout(5, np.array([0, 1, 3]), 2, evolve_A0=True, evolve_P0=True)
    blocks, rest = CVODESolver.block_indices(lay)
    np.testing.assert_array_equal(blocks, [[0, 1], [2, 3], [4, 5]])
    np.testing.assert_array_equal(rest, [6, 7, 8, 9])


def flower_block_diagonal(M):
    """The 2 x 2 blocks of the flower's 24 free vertices and the diagonal of its other states
    (the 7 cells' A0), cut out of the dense ``M``."""
    n = M.shape[0]
    P = np.zeros((n, n))
    for v in range(24):
        s = slice(2 * v, 2 * v + 2)
        P[s, s] = M[s, s]
    for i in range(48, n):
        P[i, i] = M[i, i]
    return P


def test_block_jacobi_solve_against_the_dense_block_diagonal():
    """On the noisy flower with A0 evolving (24 free vertices, 7 cells) at gamma = 0.3: the
    preconditioner's solve is ``P^-1 r`` with ``P`` the 2 x 2 vertex blocks and the A0 diagonal
    of ``I - gamma J``, cut out of the dense Jacobian here."""
    tissue = flower(noise=0.05, seed=3)
    model = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.1),
                        Protocol(t_final=1.0, nu_A=0.5))
    y = model.initial_state()
    y[model.layout.positions] *= 1.03
    J = model.jacobian_matrix(0.1, y)
    n = model.layout.size
    assert n == 48 + 7
    gamma = 0.3
    P = flower_block_diagonal(np.eye(n) - gamma * J.toarray())
    solver = CVODESolver(SolverOptions(method="cvode-bdf", preconditioner="block-jacobi",
                                       jtimes="lagged"))
    solve = solver._block_jacobi(model, {"J": J, "blocks": None}, gamma)
    r = np.random.default_rng(0).standard_normal(n)
    np.testing.assert_allclose(solve(r), np.linalg.solve(P, r), rtol=1e-12, atol=1e-12)
    assert np.abs(P[0, 1]) > 1e-3               # vertex 0's block is a real 2 x 2 block


@pytest.mark.parametrize("kind", ["block-jacobi", "lu"])
def test_the_preconditioner_set_up_applies_the_kind_asked_for(kind):
    """Through CVODE's set-up and solve callbacks (``CVODESolver._preconditioner``) on the same
    flower: ``block-jacobi`` solves with the dense block diagonal ``P`` of ``I - gamma J``,
    ``lu`` with the whole matrix (both cut out of the dense Jacobian here)."""
    tissue = flower(noise=0.05, seed=3)
    model = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.1),
                        Protocol(t_final=1.0, nu_A=0.5))
    y = model.initial_state()
    y[model.layout.positions] *= 1.03
    solver = CVODESolver(SolverOptions(method="cvode-bdf", preconditioner=kind))
    solver.model, solver.seg = model, model.switches(0.0, 1.0)
    J = model.jacobian_matrix(0.1, y).toarray()
    n, gamma = model.layout.size, 0.3
    M = np.eye(n) - gamma * J
    P = flower_block_diagonal(M) if kind == "block-jacobi" else M

    def guard(work, out):
        work(out)

    pc = solver._preconditioner(model, guard)
    pc.setupfn(0.1, y, None, False, np.zeros(1, dtype=int), gamma)
    r = np.random.default_rng(1).standard_normal(n)
    z = np.empty(n)
    pc.solvefn(0.1, y, None, r, z, gamma, 0.0, 1)
    np.testing.assert_allclose(z, np.linalg.solve(P, r), rtol=1e-10, atol=1e-12)
