"""IDA's residual and iteration matrix bound once per segment (issue 22, the replay's speed):
``VertexModel.residual_evaluator`` and ``residual_jacobian_evaluator`` on the compiled kernels
(:func:`~vertexpulse.physics.kernels.sphere_dae_residual`,
:func:`~vertexpulse.physics.kernels.sphere_dae_jacobian`) against the model's own
``evaluate_residual`` and ``residual_jacobian`` and against the numpy path, on spherical caps
with pulses of both kinds, plasticity, expansion and a prescribed border that moves (linear and
cubic) or stays, or without any prescribed vertex; a model with its own pulse rates; the
fallbacks (numpy kernels, a replaced method); the drift and the positions kernels; and an IDA
run with either linear solver that is the same on both paths to the bit or within tolerance."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from vertexpulse import Protocol, Pulse, SolverOptions, Tissue, VertexEnergy, VertexModel, \
    integrate
from vertexpulse.physics import PrescribedMotion
from vertexpulse.physics.sparse import dense_positions
from vertexpulse.tissue import spherical_cap_tissue

pytest.importorskip("vertexpulse.physics.kernels")

#: relative agreement with the numpy path (round-off of another sum order in the energy)
REL = 1e-12
GAMMA = 100.0
PROTOCOL = dict(t_final=2.0, nu_A=0.5, nu_P=0.3, m_A=0.05, m_P=0.02,
                pulses=(Pulse(3, "P", 0.1, 0.8, 0.5), Pulse(10, "A", 0.2, 0.6, 0.5, 0.3),
                        Pulse(3, "P", 0.5, 0.5, -0.2)))


@functools.cache
def cap() -> Tissue:
    return spherical_cap_tissue(60, radius=3.0, cap_angle=0.9, seed=1)


def motion_of(tissue: Tissue, kind: str):
    """Border motion over five frames: none, linear or cubic."""
    if kind == "fixed":
        return None
    r0 = tissue.vertices[tissue.prescribed]
    times = np.array([0.0, 0.3, 0.7, 1.0, 1.6])
    angles = 0.05 * np.sin(3.0 * times)
    c, s = np.cos(angles), np.sin(angles)
    rot = np.zeros((len(times), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    return PrescribedMotion(times, np.einsum("fij,vj->fvi", rot, r0), interpolation=kind)


def model_of(kind: str, kernels: str = "numba", all_free: bool = False,
             cls=VertexModel) -> VertexModel:
    t = cap()
    if all_free:
        t = Tissue(t.topology, t.vertices, t.space, np.zeros(0, dtype=np.int64))
    return cls(t, VertexEnergy(t, 1.0, 0.7, 0.2, kernels=kernels), Protocol(**PROTOCOL),
               None if all_free else motion_of(t, kind))


def unknowns(model: VertexModel, t: float, seed: int = 0):
    """Consistent DAE unknowns at ``t`` from a perturbed initial state, then perturbed again
    (every residual row non-zero)."""
    rng = np.random.default_rng(seed)
    seg, y = model.segment(t, t + 0.1, model.initial_state(), GAMMA)
    y = y + 1e-3 * rng.standard_normal(len(y))
    Y, Yp, _ = model.consistent_state(t, y, seg)
    return seg, Y + 1e-4 * rng.standard_normal(len(Y)), Yp + 1e-3 * rng.standard_normal(len(Y))


CASES = [("fixed", False), ("linear", False), ("cubic", False), ("fixed", True)]
IDS = ["border-fixed", "border-linear", "border-cubic", "all-free"]
#: inside a pulse, at a frame, on a pulse's kink, after the pulses
TIMES = (0.15, 0.7, 0.38, 1.9)


@pytest.mark.parametrize("kind, all_free", CASES, ids=IDS)
def test_compiled_residual_is_the_models(kind, all_free):
    """The bound residual is ``evaluate_residual`` (the same compiled energy: equal to the
    bit where numpy sums the three-term dot products as the kernel does, and to 1e-14 of the
    residual's scale anyway) and the numpy path's to round-off; its energy state is the one
    evaluated."""
    model = model_of(kind, all_free=all_free)
    ref_model = model_of(kind, "numpy", all_free=all_free)
    for t in TIMES:
        seg, Y, Yp = unknowns(model, t)
        F = model.residual_evaluator(seg)
        got, want, ref = np.empty(len(Y)), np.empty(len(Y)), np.empty(len(Y))
        st = F(t, Y, Yp, got)
        model.evaluate_residual(t, Y, Yp, seg, want)
        ref_model.evaluate_residual(t, Y, Yp, seg, ref)
        scale = np.abs(want).max()
        assert np.abs(got - want).max() <= 1e-14 * scale
        assert np.abs(got - ref).max() <= REL * scale
        r = model.positions(t, Y[:model.layout.size])
        np.testing.assert_allclose(st.gradient, model.energy.evaluate(
            r, *model.references(Y[:model.layout.size], seg)).gradient, rtol=0, atol=1e-14)


@pytest.mark.parametrize("kind, all_free", CASES, ids=IDS)
def test_compiled_jacobian_is_the_models(kind, all_free):
    """The bound iteration matrix is ``residual_jacobian`` (CSC data) and, dense, its scatter
    into the matrix: on a first call into an array of garbage (zeroed) and again into the same
    array (only the pattern written)."""
    model = model_of(kind, all_free=all_free)
    ref_model = model_of(kind, "numpy", all_free=all_free)
    flat = dense_positions(model.residual_pattern)
    for t in TIMES:
        seg, Y, Yp = unknowns(model, t, seed=1)
        for cj in (0.0, 37.5):
            want = model.residual_jacobian(t, Y, Yp, cj, seg)
            ref = ref_model.residual_jacobian(t, Y, Yp, cj, seg)
            scale = np.abs(want).max()
            got = np.full(len(want), np.nan)
            model.residual_jacobian_evaluator(seg)(t, Y, Yp, cj, got)
            assert np.abs(got - want).max() <= 1e-14 * scale
            assert np.abs(got - ref).max() <= REL * scale
            n = len(Y)
            dense = np.zeros((n, n))
            np.put(dense, flat, want)
            J = model.residual_jacobian_evaluator(seg, dense=True)
            out = np.full((n, n), 7.0)
            for _ in range(2):
                J(t, Y, Yp, cj, out)
                assert np.abs(out - dense).max() <= 1e-14 * scale


def test_own_pulse_rates_are_added():
    """A model whose pulse rates are its own (``_pulse_rates`` replaced, as the authors-code
    emulation does) gets them in the compiled residual."""
    class Doubled(VertexModel):
        def _pulse_rates(self, t, q, x0):
            return 2.0 * super()._pulse_rates(t, q, x0) + (0.01 if q == "A" else -0.02) * x0

    model = model_of("cubic", cls=Doubled)
    for t in TIMES:
        seg, Y, Yp = unknowns(model, t)
        got, want = np.empty(len(Y)), np.empty(len(Y))
        model.residual_evaluator(seg)(t, Y, Yp, got)
        model.evaluate_residual(t, Y, Yp, seg, want)
        assert np.abs(got - want).max() <= 1e-14 * np.abs(want).max()
        plain = np.empty(len(Y))
        model_of("cubic").evaluate_residual(t, Y, Yp, seg, plain)
        assert np.abs(plain - want).max() > 1e-6                  # the rates differ


def test_fallbacks_evaluate_through_the_model():
    """On the numpy path, with ``evaluate_residual`` replaced on the instance, and for arrays
    that are not C-contiguous float64, the evaluators call the model's own methods."""
    model = model_of("linear", "numpy")
    seg, Y, Yp = unknowns(model, 0.4)
    want = np.empty(len(Y))
    model.evaluate_residual(0.4, Y, Yp, seg, want)
    got = np.empty(len(Y))
    model.residual_evaluator(seg)(0.4, Y, Yp, got)
    np.testing.assert_array_equal(got, want)
    jac = model.residual_jacobian(0.4, Y, Yp, 3.0, seg)
    out = np.empty(len(jac))
    model.residual_jacobian_evaluator(seg)(0.4, Y, Yp, 3.0, out)
    np.testing.assert_array_equal(out, jac)

    compiled = model_of("linear")
    calls = []

    def spy(t, Y, Yp, seg, out):
        calls.append(t)
        return VertexModel.evaluate_residual(compiled, t, Y, Yp, seg, out)

    compiled.evaluate_residual = spy
    compiled.residual_evaluator(seg)(0.4, Y, Yp, np.empty(len(Y)))
    assert calls == [0.4]
    strided = np.empty(2 * len(Y))[::2]
    F = model_of("linear").residual_evaluator(seg)
    F(0.4, Y, Yp, strided)
    np.testing.assert_allclose(strided, want, rtol=0, atol=REL * np.abs(want).max())


def test_drift_and_positions_kernels():
    """The compiled drift is the constraint's; the positions written by the compiled pass are
    the model's (prescribed rows from the motion, at and between frames)."""
    model = model_of("cubic")
    rng = np.random.default_rng(3)
    for t in (0.0, 0.3, 0.55, 2.5):
        y = model.initial_state() + 1e-2 * rng.standard_normal(model.layout.size)
        assert model.drift(y) == model.constraint.drift(model.layout, y) > 0
        r = model.positions(t, y)
        ref = np.array(model.tissue.vertices, dtype=float)
        ref[model.tissue.free] = model.layout.free_positions(y)
        ref[model.tissue.prescribed] = model.motion(t)
        np.testing.assert_array_equal(r, ref)
        assert r is not model.positions(t, y)                     # a fresh array each call


@pytest.mark.parametrize("linear_solver", ["dense", "sparse"])
def test_ida_run_is_the_numpy_paths(linear_solver):
    """IDA (rtol = atol = 1e-6) on the cap with a moving border and pulses: the compiled
    evaluators' run agrees with the numpy path within the solver's tolerance, and with the
    compiled energy evaluated through the model's own methods (the evaluators bypassed by a
    replaced ``evaluate_residual``/``residual_jacobian``) to round-off (here: to the bit)."""
    opt = SolverOptions(method="ida", linear_solver=linear_solver)
    times = np.linspace(0.0, 1.6, 5)
    runs = {}
    for name in ("numba", "numpy", "bypass"):
        model = model_of("cubic", "numpy" if name == "numpy" else "numba")
        if name == "bypass":
            model.evaluate_residual = functools.partial(VertexModel.evaluate_residual, model)
            model.residual_jacobian = functools.partial(VertexModel.residual_jacobian, model)
        tr = integrate(model, opt, times)
        assert tr.success, tr.message
        runs[name] = np.asarray(tr.states)
    ref = runs["numpy"]
    err = np.abs(runs["numba"] - ref) / (opt.atol + opt.rtol * np.abs(ref))
    assert err.max() <= 1.0, err.max()
    assert np.abs(ref[-1] - ref[0]).max() > 1e-3
    by = np.abs(runs["numba"] - runs["bypass"]) / (opt.atol + opt.rtol * np.abs(ref))
    assert by.max() <= 1e-3, by.max()


def test_replay_options_take_ida_s_linear_solver():
    from vertexpulse.errors import ReplayError
    from vertexpulse.tracking.replay import REPLAY_OPTIONS, replay_options

    assert replay_options().linear_solver == REPLAY_OPTIONS.linear_solver == "dense"
    assert replay_options(linear_solver="sparse").linear_solver == "sparse"
    with pytest.raises(ReplayError, match="linear_solver = 'sparse' is IDA's"):
        replay_options("euler", linear_solver="sparse")
    with pytest.raises(ReplayError, match="linear_solver"):
        replay_options(linear_solver="gmres")
