"""The solver contract: evaluations are pure functions of ``(t, y, seg)``, nothing writes into a
model, the base class's counters equal the calls made, ``max_steps`` stops every solver, and the
driver's hooks see every accepted step and every output."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vertexpulse import PrescribedMotion, Protocol, Pulse, SolverOptions, VertexEnergy
from vertexpulse.model import DAEModel, ODEModel, SegmentedModel, Switches, VertexModel
from vertexpulse.solve import OutputInfo, StepInfo, integrate
from vertexpulse.tissue import Tissue, flower, spherical_cap_tissue

PULSES = Protocol(t_final=1.0, t_relax=0.0, nu_A=0.5, nu_P=0.3, m_A=0.05,
                  pulses=(Pulse(0, "P", 0.2, 0.5, 0.3), Pulse(2, "A", 0.1, 0.6, 0.4)))


@pytest.fixture(scope="module")
def plane():
    """Seven hexagons with five prescribed, moving border vertices (positions are assembled
    from the state and the motion), A0 and P0 evolving."""
    base = flower(0.05, seed=2)
    border = np.flatnonzero(base.topology.vertex_valence < 3)[:5]
    tissue = Tissue(base.topology, base.vertices, base.space, border)
    motion = PrescribedMotion(np.array([0.0, 1.0]),
                              np.stack([base.vertices[border], 1.05 * base.vertices[border]]))
    return VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.6, 0.08), PULSES, motion=motion)


@pytest.fixture(scope="module")
def sphere():
    cap = spherical_cap_tissue(40, radius=3.0, cap_angle=0.9, seed=1)
    return VertexModel(cap, VertexEnergy(cap, K_A=1.0, K_P=0.7, J=0.1), PULSES)


def snapshot(model) -> dict:
    """A deep copy of the model's attributes' values (arrays by value)."""
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(model).items()}


def assert_unchanged(model, before):
    after = vars(model)
    assert after.keys() == before.keys()
    for k, v in before.items():
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(after[k], v, err_msg=k)
        else:
            assert after[k] is v, k


def noisy(model, seg_bounds=(0.2, 0.3), scale=0.02, stabilisation=0.0):
    seg, y = model.segment(*seg_bounds, model.initial_state(), stabilisation)
    return seg, y + scale * np.random.default_rng(5).standard_normal(y.size)


# -- contract and purity --------------------------------------------------------------------------
def test_vertex_model_satisfies_the_declared_contract(plane, sphere):
    for m in (plane, sphere):
        assert isinstance(m, SegmentedModel) and isinstance(m, ODEModel)
    # the DAE form comes with the constraint
    assert isinstance(sphere, DAEModel) and sphere.constrained
    assert not isinstance(plane, DAEModel) and not plane.constrained


def test_switches_are_immutable(plane):
    seg, _ = plane.segment(0.2, 0.3, plane.initial_state())
    assert isinstance(seg, Switches) and seg.active and not seg.gradient_flow
    with pytest.raises(dataclasses.FrozenInstanceError):
        seg.active = False
    with pytest.raises(ValueError):
        seg.A0[0] = 1.0
    # the same segment twice gives equal switches; another segment different ones
    again, _ = plane.segment(0.2, 0.3, plane.initial_state())
    assert (again.active, again.gradient_flow) == (seg.active, seg.gradient_flow)
    np.testing.assert_array_equal(again.A0, seg.A0)
    early = Protocol(t_final=2.0, t_relax=1.0, target_cells=(0,), alpha_A=0.5)
    m = VertexModel(plane.tissue, plane.energy, early)
    before, after = m.switches(0.0, 1.0), m.switches(1.0, 2.0)
    assert not before.active and after.active and before.gradient_flow
    assert after.A0[0] == pytest.approx(0.5 * m.A0_init[0]) and before.A0[0] == m.A0_init[0]


@pytest.mark.parametrize("which", ["plane", "sphere"])
def test_evaluations_are_pure_functions_of_their_arguments(which, plane, sphere):
    m = plane if which == "plane" else sphere
    seg, y = noisy(m, stabilisation=7.0 if m.constrained else 0.0)
    # lazily built caches (the Jacobian's index and assembler) are allowed to appear: built
    # first, so that the check does not depend on which test used the module's model before
    m.jacobian(0.25, y, seg)
    if m.constrained:
        Y, Yp, _ = m.consistent_state(0.25, y, seg)
        m.residual_jacobian(0.25, Y, Yp, 2.0, seg)
    before = snapshot(m)
    f1 = m.rhs(0.25, y, seg)
    # other states and segments in between change nothing
    m.rhs(0.7, y + 0.1, m.segment(0.6, 0.7, y)[0])
    m.jacobian(0.9, y - 0.05, seg)
    f2 = m.rhs(0.25, y, seg)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(m.jacobian(0.25, y, seg), m.jacobian(0.25, y, seg))
    if m.constrained:
        Y, Yp, _ = m.consistent_state(0.25, y, seg)
        r1 = m.residual(0.25, Y, Yp, seg)
        m.residual(0.5, Y + 0.1, Yp, seg)
        np.testing.assert_array_equal(r1, m.residual(0.25, Y, Yp, seg))
        np.testing.assert_array_equal(m.residual_jacobian(0.25, Y, Yp, 2.0, seg),
                                      m.residual_jacobian(0.25, Y, Yp, 2.0, seg))
        # the Baumgarte rate enters through the switches only
        g0 = m.rhs(0.25, y, dataclasses.replace(seg, stabilisation=0.0))
        assert np.abs(g0 - f1).max() > 1e-6
    else:
        jv = m.jtimes_setup(0.25, y, seg)
        v = np.random.default_rng(1).standard_normal(y.size)
        np.testing.assert_array_equal(m.jtimes(jv, v), m.jtimes(jv, v))
    assert_unchanged(m, before)


@pytest.mark.parametrize("opt", [
    SolverOptions(method="euler", dt=0.01),
    SolverOptions(method="cvode-bdf", linear_solver="gmres", jtimes="exact", rtol=1e-8,
                  atol=1e-8),
    SolverOptions(method="scipy-dop853", rtol=1e-8, atol=1e-8),
], ids=lambda o: o.label)
def test_integration_writes_nothing_into_the_model(plane, opt):
    before = snapshot(plane)
    tr = integrate(plane, opt, np.linspace(0, 1, 5))
    assert tr.success, tr.message
    assert_unchanged(plane, before)


def test_ida_writes_nothing_into_the_model(sphere):
    before = snapshot(sphere)
    tr = integrate(sphere, SolverOptions(method="ida", linear_solver="sparse"), [0.5, 1.0])
    assert tr.success, tr.message
    assert_unchanged(sphere, before)


# -- counters -------------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["plane", "sphere"])
def test_the_bound_evaluator_equals_evaluate_bit_for_bit(which, plane, sphere):
    """A solver's right-hand side (``VertexModel.evaluator``: arguments bound once, the
    compiled energy writing into the same arrays every call) gives ``evaluate``'s numbers
    exactly, with pulses, evolving references, prescribed motion and the sphere's constraint,
    and leaves the model untouched; its state is overwritten by the next call."""
    m = plane if which == "plane" else sphere
    seg, y = noisy(m, stabilisation=7.0 if m.constrained else 0.0)
    before = snapshot(m)
    f = m.evaluator(seg)
    for t, z in ((0.25, y), (0.45, y + 1e-3), (0.25, y)):
        expected, got = np.empty_like(z), np.empty_like(z)
        st = m.evaluate(t, z, seg, expected)
        bound = f(t, z, got)
        np.testing.assert_array_equal(got, expected)
        assert bound.energy == st.energy
        np.testing.assert_array_equal(bound.geometry.area, st.geometry.area)
        np.testing.assert_array_equal(bound.geometry.length, st.geometry.length)
    # a y that is not a contiguous float64 array goes through evaluate itself
    wide = np.repeat(y, 2)[::2]
    out, expected = np.empty_like(y), np.empty_like(y)
    f(0.25, wide, out)
    m.evaluate(0.25, wide, seg, expected)
    np.testing.assert_array_equal(out, expected)
    assert_unchanged(m, before)


class CountingModel:
    """A model that counts the evaluations solvers ask of it, delegating the rest."""

    def __init__(self, model):
        self._m = model
        self.calls = {"rhs": 0, "jac": 0}

    def __getattr__(self, name):
        return getattr(self._m, name)

    def evaluate(self, *a):
        self.calls["rhs"] += 1
        return self._m.evaluate(*a)

    def evaluate_residual(self, *a):
        self.calls["rhs"] += 1
        return self._m.evaluate_residual(*a)

    def consistent_state(self, *a):
        Y, Yp, n = self._m.consistent_state(*a)
        self.calls["rhs"] += n
        return Y, Yp, n

    def _jac(self, name, *a):
        self.calls["jac"] += 1
        return getattr(self._m, name)(*a)

    def jacobian(self, *a):
        return self._jac("jacobian", *a)

    def jacobian_matrix(self, *a):
        return self._jac("jacobian_matrix", *a)

    def residual_jacobian(self, *a):
        return self._jac("residual_jacobian", *a)

    def residual_jacobian_matrix(self, *a):
        return self._jac("residual_jacobian_matrix", *a)


@pytest.mark.parametrize("opt", [
    SolverOptions(method="euler", dt=0.02),
    SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-8, atol=1e-8),
    SolverOptions(method="cvode-adams", linear_solver="dense", rtol=1e-8, atol=1e-8),
    SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="ilu", rtol=1e-8,
                  atol=1e-8),
    SolverOptions(method="cvode-bdf", linear_solver="gmres", rtol=1e-8, atol=1e-8),
    SolverOptions(method="scipy-dop853", rtol=1e-8, atol=1e-8),
], ids=lambda o: o.label)
def test_counters_equal_the_calls_made(plane, opt):
    m = CountingModel(plane)
    tr = integrate(m, opt, np.linspace(0, 1, 5))
    assert tr.success, tr.message
    assert tr.counters["rhs_evals"] == m.calls["rhs"] > 0
    assert tr.counters["jac_evals"] == m.calls["jac"]
    assert tr.counters["steps"] == sum(s.steps for s in tr.segments) > 0
    if opt.method == "euler":
        assert tr.counters["rhs_evals"] == tr.counters["steps"]       # one per step
    if opt.linear_solver in ("sparse", "dense") or opt.preconditioner != "none":
        assert m.calls["jac"] > 0


@pytest.mark.parametrize("linear_solver", ["sparse", "dense"])
def test_ida_counters_equal_the_calls_made(sphere, linear_solver):
    m = CountingModel(sphere)
    tr = integrate(m, SolverOptions(method="ida", linear_solver=linear_solver), [0.5, 1.0])
    assert tr.success, tr.message
    assert tr.counters["rhs_evals"] == m.calls["rhs"] > 0
    assert tr.counters["jac_evals"] == m.calls["jac"] > 0


def test_dense_jacobian_scatter_equals_the_sparse_matrix(plane, sphere):
    """The dense linear solvers get the Jacobian as the model's CSC values scattered through
    precomputed flat positions (no scipy matrix per update): the same matrix as scipy's
    ``toarray`` of those values on the real patterns (CVODE's ``df/dy``, IDA's iteration
    matrix), entry for entry."""
    import scipy.sparse as sp

    from vertexpulse.solve.solvers import _dense_positions

    rng = np.random.default_rng(3)
    for pattern in (plane.jacobian_pattern, sphere.residual_pattern):
        data = rng.standard_normal(pattern.nnz)
        dense = np.zeros(pattern.shape)
        np.put(dense, _dense_positions(pattern), data)
        expected = sp.csc_matrix((data, pattern.indices, pattern.indptr),
                                 shape=pattern.shape).toarray()
        np.testing.assert_array_equal(dense, expected)
        assert np.count_nonzero(dense) == pattern.nnz


def test_sundials_blas_runs_one_thread(sphere):
    """Once a direct linear solver is built, the OpenBLAS and the OpenMP runtime bundled in
    scikit-sundae (SUNDIALS' LAPACK dense and SuperLU_MT) run one thread, and numpy's own BLAS
    is left as it was; IDA dense (LAPACK) and sparse (SuperLU_MT) give the same trajectory to
    the tolerance."""
    threadpoolctl = pytest.importorskip("threadpoolctl")

    def threads():
        return {i["filepath"]: i["num_threads"] for i in threadpoolctl.threadpool_info()
                if i["user_api"] in ("blas", "openmp")}

    # start from two threads and a fresh limiter, whatever earlier tests of this process did
    from vertexpulse.solve.solvers import sundials_blas_single_threaded

    for lib in threadpoolctl.ThreadpoolController().lib_controllers:
        if lib.user_api in ("blas", "openmp") and "scikit_sundae" in str(lib.filepath):
            lib.set_num_threads(2)
    sundials_blas_single_threaded.cache_clear()
    before = threads()
    runs = {ls: integrate(sphere, SolverOptions(method="ida", linear_solver=ls, rtol=1e-9,
                                                atol=1e-9), [0.5, 1.0])
            for ls in ("dense", "sparse")}
    after = threads()
    bundled = [f for f in after if "scikit_sundae" in f]
    assert any("gomp" in f for f in bundled) and any("openblas" in f for f in bundled)
    assert all(after[f] == 1 for f in bundled)
    assert all(after[f] == n for f, n in before.items() if "scikit_sundae" not in f)
    np.testing.assert_allclose(runs["dense"].states, runs["sparse"].states, rtol=0, atol=1e-7)


# -- max_steps ------------------------------------------------------------------------------------
@pytest.mark.parametrize("opt", [
    SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-8, atol=1e-8, max_steps=7),
    SolverOptions(method="cvode-adams", max_steps=7),
    SolverOptions(method="scipy-dop853", max_steps=7),
], ids=lambda o: o.label)
def test_max_steps_stops_cvode_and_dop853(plane, opt):
    tr = integrate(plane, opt, np.linspace(0, 1, 5))
    assert tr.status == "failed" and "too much work: 7 steps" in tr.message
    assert tr.counters["steps"] == 7
    assert tr.times[-1] < 1.0


@pytest.mark.parametrize("constraint", ["stabilise", "project"])
def test_max_steps_stops_ida(sphere, constraint):
    opt = SolverOptions(method="ida", linear_solver="sparse", constraint=constraint,
                        max_steps=4)
    tr = integrate(sphere, opt, [0.5, 1.0])
    assert tr.status == "failed" and "too much work: 4 steps" in tr.message
    assert tr.counters["steps"] == 4


# -- hooks ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("which, opt", [
    ("plane", SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-7, atol=1e-7)),
    ("plane", SolverOptions(method="euler", dt=0.05)),
    ("sphere", SolverOptions(method="euler", dt=0.02)),
    ("sphere", SolverOptions(method="ida", linear_solver="sparse", constraint="project")),
], ids=lambda x: x if isinstance(x, str) else x.label)
def test_hooks_see_every_accepted_step_and_every_output(which, opt, plane, sphere):
    m = plane if which == "plane" else sphere
    steps: list[StepInfo] = []
    outputs: list[OutputInfo] = []
    outs = np.linspace(0, 1, 7)
    tr = integrate(m, opt, outs, on_step=steps.append, on_output=outputs.append)
    assert tr.success, tr.message
    assert len(steps) == tr.counters["steps"]
    t_steps = np.array([s.t for s in steps])
    assert np.all(np.diff(t_steps) > 0) and t_steps[-1] == 1.0
    # every breakpoint is a step end, and each step reports its segment's switches
    for b in m.breakpoints(0.0, 1.0):
        assert b in t_steps
    assert all(s.seg.t_start < s.t <= s.seg.t_end for s in steps)
    assert [o.t for o in outputs] == list(tr.times)
    np.testing.assert_array_equal(np.array([o.y for o in outputs]), tr.states)
    assert all(o.seg.t_start <= o.t <= o.seg.t_end for o in outputs)
    with pytest.raises(ValueError):
        outputs[0].y[0] = 0.0                              # observers cannot change the run
    drifts = np.array([s.drift for s in steps])
    if m.constrained:
        assert drifts.max() == tr.max_drift > 0
    else:
        assert np.all(drifts == 0)


def test_hooks_do_not_change_the_run(plane):
    opt = SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-8, atol=1e-8)
    plain = integrate(plane, opt, np.linspace(0, 1, 5))
    hooked = integrate(plane, opt, np.linspace(0, 1, 5), on_step=lambda s: None,
                       on_output=lambda o: None)
    np.testing.assert_array_equal(plain.states, hooked.states)
    assert plain.counters == hooked.counters
