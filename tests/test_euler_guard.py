"""Euler's guard: a warning before running above 2/lambda_max, and a clear stop when the energy
rises without activity."""

import re
import warnings

import numpy as np
import pytest

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.solve import T1Options
from vertexpulse.tissue import regular_tissue


@pytest.fixture(scope="module")
def stiff():
    t = regular_tissue(6, 8, seed=1)
    return VertexModel(t, VertexEnergy(t, 1.0, 8.0, 0.1), Protocol(t_final=5.0))


def test_lanczos_estimate_matches_the_dense_spectrum(stiff):
    y = stiff.initial_state()
    dense = np.linalg.eigvalsh((-stiff.jacobian_matrix(0.0, y)).toarray()).max()
    assert stiff.max_hessian_eigenvalue(0.0, y) == pytest.approx(dense, rel=1e-4)


def test_no_warning_below_the_limit(stiff):
    lam = stiff.max_hessian_eigenvalue(0.0, stiff.initial_state())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = integrate(stiff, SolverOptions(method="euler", dt=0.9 * 2 / lam), [5.0])
    assert tr.success


def test_warns_above_the_limit_and_stops_when_energy_rises(stiff):
    lam = stiff.max_hessian_eigenvalue(0.0, stiff.initial_state())
    dt = 1.05 * 2 / lam
    with pytest.warns(RuntimeWarning, match=r"exceeds the stability limit 2/lambda_max = 0\.02"):
        tr = integrate(stiff, SolverOptions(method="euler", dt=dt), np.linspace(0, 5, 11))
    assert tr.status == "failed"
    assert "energy rose" in tr.message and "without any activity" in tr.message
    assert 0 < tr.times[-1] < 5.0                       # kept what it computed
    # with the guard (and the T1s) off the same run "succeeds": bounded, finite, and wrong, with
    # forces far from equilibrium -- the failure users do not notice
    off = integrate(stiff, SolverOptions(method="euler", dt=dt, euler_guard=False), [5.0],
                    t1=T1Options(enabled=False))
    ref = integrate(stiff, SolverOptions(method="cvode-bdf", rtol=1e-9, atol=1e-9), [5.0])
    assert off.success and np.all(np.isfinite(off.states))
    assert np.abs(off.states[-1] - ref.states[-1]).max() > 0.1
    assert np.abs(stiff.rhs(5.0, off.states[-1])).max() > 1.0
    assert np.abs(stiff.rhs(5.0, ref.states[-1])).max() < 0.05
    # with the T1s on (the default) the oscillation is not passed over: an edge that reverses
    # within one step is a missed T1, and its swap in the oscillating tissue is refused, with
    # the step named
    on = integrate(stiff, SolverOptions(method="euler", dt=dt, euler_guard=False), [5.0])
    assert on.status == "failed"
    assert re.search(r"the edge reversed within the solver's step from t = [\d.]+ to [\d.]+ "
                     r"\(for explicit Euler: a dt too long", on.message), on.message


def test_guard_ignores_energy_changes_from_activity():
    t = regular_tissue(6, 8, seed=1)
    m = VertexModel(t, VertexEnergy(t, 1.0, 0.5, 0.1),
                    Protocol(t_final=3.0, t_relax=1.0, target_cells=(3,), alpha_P=0.5, nu_A=1.0))
    tr = integrate(m, SolverOptions(method="euler", dt=0.01), [3.0])
    assert tr.success


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
def test_round_off_at_an_exact_minimum_is_not_a_rise(kernels):
    """A tissue at an exact minimum (every cell at its reference area and perimeter, no line
    tension) has an energy of round-off size, ~1e-29, that wanders up and down by its own size
    from step to step: the guard's floor, 1e-13 of the energy scale
    (1/2) sum (K_A A^2 + K_P P^2), lets it run. Found by studies/t1/run.py on this tissue (the T1
    scene before its pulse, Euler dt = 0.005, 25 times below the limit) with the compiled
    kernels, which a relative test alone stopped at the second step with "the energy rose from
    1.10440526731e-29 to 1.11426602862e-29"."""
    if kernels == "numba":
        pytest.importorskip("numba")
    t = regular_tissue(6, 8, noise=0.1, seed=1)
    model = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0, kernels=kernels),
                        Protocol(t_final=1.0))
    assert np.abs(model.rhs(0.0, model.initial_state())).max() < 1e-12   # an exact minimum
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = integrate(model, SolverOptions(method="euler", dt=0.005), [1.0],
                       t1=T1Options(enabled=False))
    assert tr.success, tr.message


def test_a_rise_below_the_limit_says_the_limit_fell():
    """The message of a stop does not claim dt is above the limit when it was below it at the
    start (it names the limit measured there and says the limit fell)."""
    from vertexpulse.solve.solvers import EulerSolver
    s = EulerSolver(SolverOptions(method="euler", dt=0.01))
    s.dt_max, s._e_prev = 0.1, 1.0
    msg = s._rise_message(2.0)
    assert "was below the stability limit 2/lambda_max = 0.1" in msg and "fallen" in msg
    s.dt_max = 0.005
    assert "dt = 0.01 is above the stability limit 2/lambda_max = 0.005" in s._rise_message(2.0)


def test_the_limit_is_checked_again_on_every_new_topology():
    """``studies/examples/t1.toml`` at Euler dt = 0.011: below the limit at t = 0 (0.125), above
    it once the first T1's short new edge stiffens the tissue (limit 0.0107 at t = 1.14): one
    warning, naming that time (before, the limit was checked at t = 0 only, and said nothing)."""
    from pathlib import Path

    from vertexpulse.app.scene import build, load_scene

    built = build(load_scene(Path(__file__).resolve().parents[1] / "studies" / "examples"
                             / "t1.toml"))
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        tr = integrate(built.model, SolverOptions(method="euler", dt=0.011), built.output_times,
                       t1=built.t1)
    stab = [str(w.message) for w in seen if "stability limit" in str(w.message)]
    assert len(stab) == 1, stab
    t = float(re.search(r"of the Hessian at t = ([\d.]+)", stab[0])[1])
    assert 1.1 < t < 1.2 and len(tr.t1_events) >= 1
    assert float(re.search(r"2/lambda_max = ([\d.]+)", stab[0])[1]) < 0.011
