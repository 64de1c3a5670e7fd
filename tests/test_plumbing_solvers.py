"""The solver options reach the solver that runs (issue 24): the method CVODE runs is the one
asked for, DOP853 gets the tolerances it is given, and Euler's steps and output interpolation
are the closed forms of the scheme.

The reference problem is a cell whose six vertices are all prescribed (they never move, so
``A = 3 sqrt(3)/2 s^2`` is constant) with area plasticity ``nu_A = 1`` from ``t = 0``: the only
state is ``A0``, and its deviation ``d = A0 - A`` obeys ``d' = -d``. So

- the exact solution is ``d(t) = d(0) exp(-t)``;
- explicit Euler with ``n`` equal steps ``h`` gives ``d_n = (1 - h)^n d(0)``, and between two
  steps the output is the straight line between them (computed here by hand);
- SUNDIALS CVODE on the same scalar ODE, built here directly with scikit-sundae, takes a number
  of steps that depends on the linear multistep method (Adams reaches order 12, BDF at most 5:
  at rtol = 1e-10 Adams needs well under half BDF's steps); the package's step count must be
  the direct count of the method asked for, and not the other one's;
- SciPy's DOP853 on the same ODE (``solve_ivp``) with the same rtol and atol takes the same
  steps and right-hand side evaluations as the package's DOP853 run.

scikit-sundae 1.2 reports neither the method nor the order reached (its results carry ``nfev``
and ``njev`` only), so the step count of a direct build is the solver's own statistic used.
"""

from __future__ import annotations

import numpy as np
import pytest
import sksundae
from scipy.integrate import solve_ivp

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.tissue import flower, hexagon

D0 = 1.0                           # A0(0) - A


def clamped_cell(side: float = 1.0, t_final: float = 10.0):
    """A hexagon of side ``side`` with every vertex prescribed and ``nu_A = 1`` from t = 0: the
    state is ``A0`` alone and ``d = A0 - A`` obeys ``d' = -d``. Returns the model and ``A``."""
    base = hexagon(side)
    tissue = type(base)(base.topology, base.vertices, base.space, np.arange(6))
    area = 1.5 * np.sqrt(3.0) * side ** 2
    model = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0),
                        Protocol(t_final=t_final, t_relax=0.0, nu_A=1.0),
                        A0_init=np.array([area + D0]))
    assert model.layout.size == 1 and model.layout.evolve_A0
    return model, area


# ---------------------------------------------------------------------------- CVODE's method
def _direct_cvode_steps(method: str, area: float, rtol: float, atol: float, t_final: float,
                        linsolver: str) -> int:
    """Steps of scikit-sundae's CVODE, built here, on ``A0' = -(A0 - A)`` from ``A + 1``."""
    def rhs(t, y, yp):
        yp[0] = -(y[0] - area)

    def jac(t, y, yp, jj):
        jj[0, 0] = -1.0

    kw = dict(krylov_dim=20) if linsolver == "gmres" else dict(jacfn=jac)
    cv = sksundae.cvode.CVODE(rhs, method=method, rtol=rtol, atol=np.array([atol]),
                              linsolver=linsolver, max_num_steps=10 ** 6, **kw)
    cv.init_step(0.0, np.array([area + D0]))
    n, t = 0, 0.0
    while t < t_final:
        res = cv.step(t_final, method="onestep", tstop=t_final)
        assert res.success, res.message
        t = float(np.ravel(res.t)[0])
        n += 1
    return n


@pytest.mark.parametrize("linear_solver", ["dense", "sparse", "gmres"])
def test_cvode_runs_the_method_asked_for(linear_solver):
    """Adams and BDF take the steps of a direct CVODE build of that method (and not of the
    other: Adams' step count is well under half BDF's here), and both reach the closed form."""
    model, area = clamped_cell()
    tol = 1e-10
    atol = float(model.atol(tol)[0])        # atol on A0 is scaled by the mean initial A0
    direct_ls = {"dense": "lapackdense", "sparse": "lapackdense", "gmres": "gmres"}[
        linear_solver]
    direct = {m: _direct_cvode_steps(m, area, tol, atol, 10.0, direct_ls)
              for m in ("Adams", "BDF")}
    assert direct["Adams"] < 0.5 * direct["BDF"], direct     # the methods are told apart
    for method, name in (("cvode-adams", "Adams"), ("cvode-bdf", "BDF")):
        tr = integrate(model, SolverOptions(method=method, linear_solver=linear_solver,
                                            rtol=tol, atol=tol), [10.0])
        assert tr.success, tr.message
        assert tr.counters["steps"] == direct[name], (method, tr.counters, direct)
        d = tr.states[-1, 0] - area
        assert d == pytest.approx(D0 * np.exp(-10.0), rel=1e-3), method


# ---------------------------------------------------------------------------- DOP853's tolerances
@pytest.mark.parametrize("rtol, atol", [(1e-3, 1e-12), (1e-10, 1e-6)])
def test_dop853_gets_rtol_and_atol(rtol, atol):
    """On a small cell whose A0 decays to ~2e-9 (A = 2.6e-6) by t = 20, atol governs the late
    steps: the package's DOP853 takes exactly the steps and evaluations of SciPy's DOP853
    with the same (rtol, atol), and with atol = 1e-12 reaches exp(-20) to 1 %; with the two
    tolerances mixed up (atol = rtol) the counts differ (10 -> 7 and 12 -> 28 steps) and the
    first case is 500 times off."""
    model, area = clamped_cell(side=1e-3, t_final=20.0)
    tr = integrate(model, SolverOptions(method="scipy-dop853", rtol=rtol, atol=atol), [20.0])
    assert tr.success, tr.message
    ref = solve_ivp(lambda t, y: -(y - area), (0.0, 20.0), [area + D0], method="DOP853",
                    rtol=rtol, atol=atol)
    assert tr.counters["steps"] == len(ref.t) - 1
    assert tr.counters["rhs_evals"] == ref.nfev
    assert tr.states[-1, 0] == pytest.approx(ref.y[0, -1], rel=1e-12, abs=1e-20)
    if atol < rtol:
        assert tr.states[-1, 0] - area == pytest.approx(D0 * np.exp(-20.0), rel=1e-2)


# ---------------------------------------------------------------------------- Euler
def _euler(dt, outputs, t_final=None):
    model, area = clamped_cell(t_final=outputs[-1] if t_final is None else t_final)
    # euler_guard off: its stability estimate needs a free vertex (there is none here)
    tr = integrate(model, SolverOptions(method="euler", dt=dt, euler_guard=False), outputs)
    assert tr.success, tr.message
    return tr, tr.states[:, 0] - area


@pytest.mark.parametrize("dt, n", [(0.1, 3), (0.05, 5), (0.3, 1), (0.125, 2)])
def test_euler_cuts_a_segment_into_equal_steps(dt, n):
    """A segment of 0.25 with dt = 0.1 is 3 steps of h = 0.25/3 (not 0.1, 0.1, 0.05):
    d = (1 - h)^3; a whole number of steps stays whole (dt = 0.05: 5 steps, 0.25/0.05 is not
    exactly 5 in binary) and a segment shorter than dt is one step of its own length."""
    tr, d = _euler(dt, [0.25])
    h = 0.25 / n
    assert tr.counters["steps"] == n and tr.counters["rhs_evals"] == n
    assert d[-1] == pytest.approx(D0 * (1.0 - h) ** n, rel=1e-14)


def test_euler_restarts_at_a_breakpoint_with_equal_steps_on_each_side():
    """An area step of the target at t_relax = 0.13 splits [0, 0.25] into 0.13 (2 steps of
    0.065) and 0.12 (2 steps of 0.06) at dt = 0.1; A0 is set to (1 - alpha_A) A0(0) at the
    break, and nothing happens before it (plasticity is off before t_relax)."""
    base = hexagon(1.0)
    tissue = type(base)(base.topology, base.vertices, base.space, np.arange(6))
    area = 1.5 * np.sqrt(3.0)
    a0 = area + D0
    m = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0),
                    Protocol(t_final=0.25, t_relax=0.13, target_cells=(0,), alpha_A=0.2,
                             nu_A=1.0), A0_init=np.array([a0]))
    tr = integrate(m, SolverOptions(method="euler", dt=0.1, euler_guard=False), [0.13, 0.25])
    assert tr.success, tr.message
    assert tr.counters["steps"] == 4
    assert tr.states[0, 0] == pytest.approx(a0, rel=1e-15)
    d_break = 0.8 * a0 - area
    assert tr.states[1, 0] - area == pytest.approx(d_break * (1 - 0.06) ** 2, rel=1e-13)


def test_euler_output_between_steps_is_the_straight_line_between_them():
    """Outputs at 0.05 and 0.1 fall inside the first and second steps of h = 0.25/3: the
    output is (1 - w) y_k + w y_(k+1), computed here from the closed-form step states."""
    h = 0.25 / 3
    tr, d = _euler(0.1, [0.05, 0.1, 0.25])
    steps = D0 * (1.0 - h) ** np.arange(4)          # d at 0, h, 2h, 3h
    w1 = 0.05 / h
    w2 = (0.1 - h) / h
    expect = [(1 - w1) * steps[0] + w1 * steps[1], (1 - w2) * steps[1] + w2 * steps[2],
              steps[3]]
    np.testing.assert_allclose(d, expect, rtol=1e-14)
    assert abs(d[0] - D0 * np.exp(-0.05)) > 1e-4    # an interpolant, not the exact solution


def test_euler_output_on_a_moving_tissue_interpolates_the_recorded_steps():
    """Seven free hexagons relaxing at dt = 0.01: every output strictly between two steps is
    the linear interpolation of the two step states seen by ``on_step``, by hand."""
    tissue = flower(noise=0.05, seed=3)
    m = VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.5, 0.1), Protocol(t_final=0.05))
    steps_t, steps_y = [0.0], [m.initial_state()]

    def keep(info):
        steps_t.append(info.t)
        steps_y.append(np.array(info.y))
    outs = np.array([0.0032, 0.0171, 0.0299, 0.0405, 0.05])
    tr = integrate(m, SolverOptions(method="euler", dt=0.01), outs, on_step=keep)
    assert tr.success, tr.message
    steps_t = np.array(steps_t)
    np.testing.assert_allclose(steps_t, np.linspace(0, 0.05, 6), rtol=0, atol=1e-15)
    for t, y in zip(outs, tr.states):
        k = min(int(np.searchsorted(steps_t, t, side="right")) - 1, len(steps_t) - 2)
        w = (t - steps_t[k]) / (steps_t[k + 1] - steps_t[k])
        by_hand = (1 - w) * steps_y[k] + w * steps_y[k + 1]
        np.testing.assert_allclose(y, by_hand, rtol=0, atol=1e-14, err_msg=f"t = {t}")
    # the outputs are not step states (the test is not vacuous)
    assert np.abs(tr.states[1] - steps_y[1]).max() > 1e-4
