"""Lagged sparse Jacobian products (``jtimes = "lagged"``) and the block-Jacobi preconditioner
of CVODE with GMRES (:class:`vertexpulse.solve.solvers.CVODESolver`)."""

import numpy as np
import pytest

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.errors import ParameterError
from vertexpulse.solve.solvers import CVODESolver, _Guard
from vertexpulse.tissue import Tissue, spherical_cap_tissue, voronoi_tissue

@pytest.fixture(scope="module")
def plane():
    """Twelve Voronoi cells, four vertices held fixed, A0 and P0 evolving under a perimeter
    step (the state has vertex blocks and scalar A0/P0 entries)."""
    base = voronoi_tissue(12, seed=2)
    held = np.array([0, 5, 9, 14])
    tissue = Tissue(base.topology, base.vertices, base.space, held)
    return VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.6, 0.08),
                       Protocol(t_final=1.0, t_relax=0.0, nu_A=0.5, nu_P=0.3, alpha_P=0.3,
                                target_cells=(1,)))


@pytest.fixture(scope="module")
def protocol48():
    """The work-precision study's 48-cell protocol (relax to 5, perimeter step 0.5 to 10)."""
    tissue = voronoi_tissue(48, seed=1)
    return VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.5, 0.1),
                       Protocol(t_final=10.0, t_relax=5.0, target_cells=(tissue.central_cell(),),
                                alpha_P=0.5))


def _solver(model, **kw):
    s = CVODESolver(SolverOptions(**kw))
    s.model = model
    s.seg, y = model.segment(0.0, 1.0, model.initial_state())
    return s, y


def test_lagged_product_is_the_exact_product_right_after_an_assembly(plane):
    s, y = _solver(plane, jtimes="lagged")
    y = y + 0.02 * np.random.default_rng(3).standard_normal(y.size)
    jt = s._lagged_jactimes(_Guard(s))
    jt.setupfn(0.4, y, np.zeros_like(y))
    exact = plane.jtimes_setup(0.4, y, s.seg)
    for v in np.random.default_rng(4).standard_normal((3, y.size)):
        got = np.empty_like(y)
        jt.solvefn(0.4, y, None, v, got)
        want = plane.jtimes(exact, v)
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
    assert s.error is None
    assert (s.counters["jac_evals"], s.counters["jtimes_setups"], s.counters["jtimes"]) == (1, 1, 3)


def test_block_jacobi_inverts_the_block_diagonal_of_the_iteration_matrix(plane):
    s, y = _solver(plane, preconditioner="block-jacobi")
    J = plane.jacobian_matrix(0.4, y, s.seg)
    gamma = 0.37
    blocks, rest = CVODESolver.block_indices(plane.layout)
    assert blocks.shape[1] == 2 and rest.size == plane.layout.size - blocks.size > 0
    mask = np.zeros((y.size, y.size), bool)
    for b in blocks:
        mask[np.ix_(b, b)] = True
    mask[rest, rest] = True
    M = np.eye(y.size) - gamma * J.toarray()
    assert np.abs(M[~mask]).max() > 0           # the preconditioner drops coupling terms
    solve = s._block_jacobi(plane, {"J": J, "blocks": None}, gamma)
    PinvM = np.column_stack([solve(col) for col in np.where(mask, M, 0.0).T])
    np.testing.assert_allclose(PinvM, np.eye(y.size), rtol=0, atol=1e-13)


@pytest.mark.parametrize("pc", ["none", "block-jacobi", "ilu"])
def test_lagged_runs_agree_with_the_default_solver(protocol48, pc):
    """Scaled difference max |y - y_default| / (atol + rtol |y_default|) at both outputs
    (t = 5 and 10, every state): measured 0.42 (none), 1.97 (block-jacobi), 0.93 (ilu)."""
    dflt = integrate(protocol48, SolverOptions(), [5.0, 10.0])
    o = SolverOptions(jtimes="lagged", preconditioner=pc)
    tr = integrate(protocol48, o, [5.0, 10.0])
    scaled = np.abs(tr.states - dflt.states) / (o.atol + o.rtol * np.abs(dflt.states))
    assert scaled.max() <= 10.0
    c = tr.counters
    # products instead of RHS evaluations: fewer RHS than the difference quotients need
    assert c["jtimes"] > 0 and c["rhs_evals"] < dflt.counters["rhs_evals"]
    # one assembly at least per segment, then one per LAG_SETUPS product setups (plus the
    # preconditioner's Jacobian updates, at most one per preconditioner setup)
    lo = max(c["segments"], -(-c["jtimes_setups"] // CVODESolver.LAG_SETUPS))
    hi = c["segments"] + c["jtimes_setups"] // CVODESolver.LAG_SETUPS + c["prec_setups"]
    assert lo <= c["jac_evals"] <= hi
    assert (c["prec_setups"] > 0) == (c["prec_solves"] > 0) == (pc != "none")
    assert "jtimes_setups" not in dflt.counters


def test_labels_of_the_new_options_round_trip():
    o = SolverOptions(method="cvode-bdf", preconditioner="block-jacobi", jtimes="lagged",
                      rtol=1e-7, atol=1e-7)
    assert o.label == "cvode-bdf/gmres+block-jacobi/lagged"
    assert SolverOptions.from_label(o.label, 1e-7) == o
    assert SolverOptions().label == "cvode-adams/gmres+none/dq"     # the default is unchanged


@pytest.mark.parametrize("kw", [dict(jtimes="lagged"), dict(preconditioner="block-jacobi")])
def test_lagged_and_block_jacobi_are_refused_on_the_sphere(kw):
    cap = spherical_cap_tissue(40, radius=3.0, cap_angle=0.9, seed=1)
    m = VertexModel(cap, VertexEnergy(cap, K_A=1.0, K_P=0.7, J=0.1), Protocol(t_final=1.0))
    with pytest.raises(ParameterError, match="jtimes = 'dq'") as info:
        integrate(m, SolverOptions(method="cvode-bdf", **kw), [0.1])
    assert "preconditioner = 'none'" in str(info.value)


def test_lagged_is_unused_by_the_direct_solvers(plane):
    """As ``exact``/``dq``: the products only exist for GMRES; a direct solver ignores them."""
    tr = integrate(plane, SolverOptions(method="cvode-bdf", linear_solver="sparse",
                                        jtimes="lagged"), [0.5])
    assert tr.counters["jtimes"] == 0 and "jtimes_setups" not in tr.counters
