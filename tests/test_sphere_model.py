"""Numbers from the sphere constraint of the one model (vertexpulse.model.constraint) and the
constrained solvers: the exact DAE iteration matrix
against central differences, consistent initial values, the ODE against the DAE, drift off
``|r| = R`` (Baumgarte decay included), energy decrease without activity, convergence of projected
Euler / CVODE / IDA to one trajectory, the planar limit R -> inf, clear errors for bad
configurations, and the dataset of a sphere run.

The measured numbers behind each bound are in the comments (the 47-cell cap of radius 3 and a
19-hexagon planar patch); every bound leaves a margin of at least 3 and is tight enough to fail on
a real error.
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.tissue import builders
from vertexpulse.physics import Protocol, Pulse
from vertexpulse.solve import integrate
from vertexpulse.physics import VertexEnergy
from vertexpulse.io import read_dataset, write_dataset
from vertexpulse.model import VertexModel
from vertexpulse.solve import SolverOptions
from vertexpulse.space import Sphere
from vertexpulse.tissue import spherical_cap_tissue
from vertexpulse.tissue import Tissue

# the oracle checks on both kernels: compiled (the default) and numpy (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("each_kernels")

SQRT3 = np.sqrt(3.0)
R_CAP = 3.0

#: a pulse protocol with plasticity and expansion: A0 and P0 are both states
PULSES = Protocol(t_final=2.0, nu_A=0.5, m_A=0.05,
                  pulses=(Pulse(3, "P", 0.2, 1.0, 0.3), Pulse(10, "A", 0.5, 1.0, 0.5)))
#: shorter, for the convergence study
PULSES_1 = Protocol(t_final=1.0, nu_A=0.5, m_A=0.05,
                    pulses=(Pulse(3, "P", 0.1, 0.8, 0.5), Pulse(10, "A", 0.2, 0.6, 0.5)))


def ida(rtol=1e-6, **kw):
    return SolverOptions(method="ida", linear_solver="sparse", rtol=rtol, atol=rtol, **kw)


@pytest.fixture(scope="module")
def cap():
    """47 cells, 32 free vertices, mean edge 0.38 on the sphere of radius 3."""
    return spherical_cap_tissue(60, radius=R_CAP, cap_angle=0.9, seed=1)


@pytest.fixture(scope="module")
def energy(cap):
    return VertexEnergy(cap, K_A=1.0, K_P=1.0, J=0.0)


def radial_drift(tr):
    """Per output, the largest ``| |r_i| - R | / R`` over the free vertices, shape (T,)."""
    r = np.linalg.norm(tr.positions[:, tr.model.tissue.free], axis=2)
    R = tr.model.constraint.radius
    return np.abs(r - R).max(axis=1) / R


def perturbed_state(model, eps=0.05, seed=3):
    """The initial state with every free vertex moved tangentially by ``eps`` times a Gaussian,
    then projected back onto the sphere: out of equilibrium (J = 0 and A0, P0 the initial areas
    and perimeters make the initial tissue a zero-energy minimum)."""
    y = model.initial_state()
    r = y[model.layout.positions].reshape(-1, 3)
    d = np.random.default_rng(seed).standard_normal(r.shape)
    d -= (np.einsum("ia,ia->i", d, r) / np.einsum("ia,ia->i", r, r))[:, None] * r
    r += eps * d
    return model.project(y)


# -- 1. DAE residual, iteration matrix, consistent state, ODE ------------------------------------
@pytest.fixture(scope="module")
def off_sphere(cap, energy):
    """A model with A0 and P0 evolving under pulses, plasticity and expansion, the switches of a
    pulse segment with Baumgarte rate 7, and a state pushed off the sphere (1e-2 noise) with A0,
    P0 off their initial values."""
    pr = Protocol(t_final=1.0, nu_A=0.5, nu_P=0.3, m_A=0.05, m_P=0.02,
                  pulses=(Pulse(2, "A", 0.0, 1.0, 0.3), Pulse(3, "P", 0.0, 1.0, 0.3)))
    m = VertexModel(cap, VertexEnergy(cap, K_A=1.0, K_P=0.7, J=0.2), pr)
    assert m.constrained and m.constraint.radius == R_CAP
    seg, y = m.segment(0.0, 0.3, m.initial_state(), stabilisation=7.0)
    lay = m.layout
    rng = np.random.default_rng(0)
    y[lay.positions] += 1e-2 * rng.standard_normal(lay.positions.stop)
    y[lay.A0] *= 0.95
    y[lay.P0] *= 1.05
    assert m.drift(y) > 1e-3
    return m, seg, 0.13, y


def test_residual_jacobian_matches_central_differences(off_sphere):
    m, seg, t, y = off_sphere
    dl = m.dae_layout
    assert dl.size == m.layout.size + len(m.tissue.free)
    Y, Yp, _ = m.consistent_state(t, y, seg)
    rng = np.random.default_rng(1)
    Y = Y + 1e-2 * rng.standard_normal(dl.size)            # not consistent any more
    Yp = Yp + 1e-1 * rng.standard_normal(dl.size)
    cj, h = 3.7, 1e-6
    J = m.residual_jacobian_matrix(t, Y, Yp, cj, seg).toarray()
    fd = np.empty_like(J)
    for k in range(dl.size):
        e = np.zeros(dl.size)
        e[k] = h
        fd[:, k] = (m.residual(t, Y + e, Yp + cj * e, seg)
                    - m.residual(t, Y - e, Yp - cj * e, seg)) / (2 * h)
    # measured: max |J - FD| = 2e-9 against max |J| = 13 (FD round-off ~ eps / h)
    assert np.abs(J - fd).max() <= 1e-7 * np.abs(J).max()
    # every nonzero of the true Jacobian is inside the assembled pattern (measured: exactly 0)
    outside = m.residual_pattern.toarray() == 0
    assert np.abs(fd[outside]).max() <= 1e-9
    # the multiplier block is really there: dF_lambda / dlambda = |r|^2 on the diagonal
    r = Y[dl.positions].reshape(-1, 3)
    lam = np.arange(dl.multipliers.start, dl.multipliers.stop)
    np.testing.assert_allclose(np.diag(J)[lam], np.einsum("ia,ia->i", r, r), rtol=1e-14)


def test_consistent_state_zeroes_the_residual(off_sphere):
    m, seg, t, y = off_sphere
    Y, Yp, n_evals = m.consistent_state(t, y, seg)
    assert n_evals == 2
    F = m.residual(t, Y, Yp, seg)
    # measured: 6e-17
    assert np.abs(F).max() <= 1e-12
    # the multipliers are not trivial and the algebraic equation carries the Baumgarte term
    dl = m.dae_layout
    assert np.abs(Y[dl.multipliers]).max() > 1e-2
    np.testing.assert_array_equal(Yp[dl.multipliers], 0.0)
    np.testing.assert_array_equal(Y[:m.layout.size], y)


def test_ode_rhs_is_the_dae_velocity(off_sphere):
    """r_i . rdot_i = -gamma/2 (|r_i|^2 - R^2) and the tangential part of rdot is -grad E
    projected; the ODE rhs equals IDA's consistent r'."""
    m, seg, t, y = off_sphere
    lay = m.layout
    f = m.rhs(t, y, seg)
    r = y[lay.positions].reshape(-1, 3)
    v = f[lay.positions].reshape(-1, 3)
    rr = np.einsum("ia,ia->i", r, r)
    assert seg.stabilisation == 7.0
    target = -0.5 * seg.stabilisation * (rr - R_CAP ** 2)
    assert np.abs(target).max() > 1e-2                      # off the sphere indeed
    # measured: 6e-17
    assert np.abs(np.einsum("ia,ia->i", r, v) - target).max() <= 1e-12
    grad = m.energy.gradient(m.positions(t, y), *m.references(y, seg))[m.tissue.free]
    n = r / np.sqrt(rr)[:, None]

    def tangential(w):
        return w - np.einsum("ia,ia->i", w, n)[:, None] * n

    np.testing.assert_allclose(tangential(v), -tangential(grad), rtol=0,
                               atol=1e-12 * np.abs(grad).max())
    # A0/P0 rates are the unconstrained ones, untouched by the constraint: minus the DAE
    # residual at Y' = 0 on those rows
    Y, Yp, _ = m.consistent_state(t, y, seg)
    F0 = m.residual(t, Y, np.zeros_like(Yp), seg)
    np.testing.assert_array_equal(f[lay.positions.stop:], -F0[lay.positions.stop:lay.size])
    np.testing.assert_array_equal(Yp[:lay.size], f)
    # without stabilisation (the default switches) the velocity is exactly tangential
    v0 = m.rhs(t, y, m.segment(0.0, 0.3, y)[0])[lay.positions].reshape(-1, 3)
    assert np.abs(np.einsum("ia,ia->i", r, v0)).max() <= 1e-12 * R_CAP * np.abs(v0).max()


# -- 2. drift off the sphere ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def pulse_model(cap, energy):
    return VertexModel(cap, energy, PULSES)


def test_ida_stabilised_drift_bounded_and_shrinks_with_rtol(pulse_model):
    """Bound: with Baumgarte rate gamma the drift obeys e' = -gamma e + s, with s the radial part
    of the integration error per unit time (<~ rtol), so e <~ rtol / gamma = 1e-8 at rtol 1e-6.
    Measured (max_drift / per-output): rtol 1e-4: 1.7e-11 / 4.9e-11; 1e-6: 3.0e-12 / 2.7e-12;
    1e-8: 1.2e-13 / 1.1e-13."""
    outs = np.linspace(0, 2, 21)
    drifts, out_drifts = [], []
    for rtol in (1e-4, 1e-6, 1e-8):
        opt = ida(rtol)
        assert opt.drift_control == "stabilise"              # IDA's default
        tr = integrate(pulse_model, opt, outs)
        assert tr.success, tr.message
        bound = rtol / opt.stabilisation
        d = radial_drift(tr)
        assert 0 < tr.max_drift <= bound
        assert d.max() <= bound
        # the output state is IDA's own (not projected): per-output drift is what to_xarray says
        # (atol: the two norms round differently, by a few eps)
        np.testing.assert_allclose(d, [pulse_model.drift(y) for y in tr.states], rtol=1e-12,
                                   atol=1e-15)
        drifts.append(tr.max_drift)
        out_drifts.append(d.max())
    # measured ratios 5.7 and 26 (max_drift), 18 and 25 (outputs)
    for a, b in ((drifts[0], drifts[1]), (drifts[1], drifts[2]),
                 (out_drifts[0], out_drifts[1]), (out_drifts[1], out_drifts[2])):
        assert b < a / 2


def test_ida_baumgarte_decay_of_an_off_sphere_start(pulse_model):
    """Started 1e-3 off the sphere (stabilise never projects y0), e = |r|^2 - R^2 decays as
    exp(-gamma t) on every vertex. Measured at gamma = 10, rtol 1e-8: relative deviation from the
    exponential <= 1.5e-5 up to t = 0.5 (where e has fallen by e^-5)."""
    gamma, d0 = 10.0, 1e-3
    y0 = pulse_model.initial_state()
    y0[pulse_model.layout.positions] *= 1 + d0
    outs = np.linspace(0, 0.5, 6)
    tr = integrate(pulse_model, ida(1e-8, stabilisation=gamma), outs, y0=y0)
    assert tr.success, tr.message
    r = np.linalg.norm(tr.positions[:, pulse_model.tissue.free], axis=2)
    e = (r / R_CAP) ** 2 - 1                                   # (T, Vf)
    e0 = (1 + d0) ** 2 - 1
    expected = e0 * np.exp(-gamma * outs)[:, None]
    assert np.abs(e / expected - 1).max() <= 2e-4
    # max_drift is the first steps' drift, just below d0 (measured 0.9999982 d0)
    assert 0.999 * d0 <= tr.max_drift <= d0


@pytest.mark.parametrize("opt, min_drift", [
    (SolverOptions(method="euler", dt=0.01), 1e-13),   # dt below 2/lambda_max = 0.2
    (SolverOptions(method="cvode-bdf"), 1e-13),
    (SolverOptions(method="cvode-adams"), 1e-13),
    (SolverOptions(method="scipy-dop853"), 0.0),       # 8th order: drift at round-off level
    (ida(constraint="project"), 1e-13),
], ids=["euler", "cvode-bdf", "cvode-adams", "dop853", "ida-project"])
def test_projected_outputs_are_on_the_sphere(pulse_model, opt, min_drift):
    """Measured: output drift <= 3e-16 (round-off of the projection); before projection
    max_drift 4.7e-12 (Euler), 4.9e-11 (CVODE BDF), 1.8e-11 (Adams), 3e-16 (DOP853), 7.3e-11
    (IDA, gamma = 0): the solvers do leave the sphere between projections, and it is recorded."""
    assert opt.drift_control in ("project", "project-every-step")
    tr = integrate(pulse_model, opt, np.linspace(0, 2, 21))
    assert tr.success, tr.message
    assert radial_drift(tr).max() <= 1e-12
    assert min_drift <= tr.max_drift <= 1e-8
    # prescribed (rim) vertices never move
    rim = pulse_model.tissue.prescribed
    np.testing.assert_array_equal(tr.positions[:, rim], np.broadcast_to(
        pulse_model.tissue.vertices[rim], tr.positions[:, rim].shape))


# -- 3. energy decreases without activity ---------------------------------------------------------
@pytest.mark.parametrize("opt", [ida(), SolverOptions(method="euler", dt=0.01)],
                         ids=lambda o: o.label)
def test_energy_decreases_monotonically_without_activity(cap, energy, opt):
    """Measured (IDA and Euler alike): E falls from 0.184 to 0.0014 by t = 2, every output step
    by at least 5e-5."""
    m = VertexModel(cap, energy, Protocol(t_final=2.0))
    y0 = perturbed_state(m)
    assert m.drift(y0) <= 1e-15
    tr = integrate(m, opt, np.linspace(0, 2, 41), y0=y0)
    assert tr.success, tr.message
    E = tr.cell_measures()["energy"]
    np.testing.assert_allclose(tr.to_xarray().energy.values, E, rtol=1e-14)
    assert E[0] > 0.1
    assert np.all(np.diff(E) < 0)
    assert E[-1] < 0.02 * E[0]


# -- 4. convergence to one trajectory -------------------------------------------------------------
@pytest.fixture(scope="module")
def convergence(cap, energy):
    m = VertexModel(cap, energy, PULSES_1)
    y0 = perturbed_state(m)
    outs = np.linspace(0, 1, 11)
    # gamma = 0 and projection at restarts: robust at tight tolerance (measured 488 steps; the
    # stabilised run at 1e-10 differs from it by 9e-10)
    ref = integrate(m, ida(1e-10, constraint="project"), outs, y0=y0)
    assert ref.success, ref.message
    return m, y0, outs, ref


def test_projected_euler_converges_to_ida_at_first_order(convergence):
    """Measured max position error against IDA(1e-10): dt 0.02: 1.11e-3, 0.01: 5.40e-4,
    0.005: 2.67e-4 (ratios 2.05, 2.02)."""
    m, y0, outs, ref = convergence
    errs = []
    for dt in (0.02, 0.01, 0.005):          # 2/lambda_max ~ 0.2: stable, the guard stays quiet
        tr = integrate(m, SolverOptions(method="euler", dt=dt), outs, y0=y0)
        assert tr.success, tr.message
        errs.append(np.abs(tr.positions - ref.positions).max())
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((1.6 < ratios) & (ratios < 2.5)), ratios
    assert errs[-1] < 1e-3


@pytest.mark.parametrize("method, rtol", [("cvode-bdf", 1e-6), ("cvode-bdf", 1e-8),
                                          ("ida", 1e-6), ("ida", 1e-8)])
def test_cvode_and_ida_agree_with_reference_to_tolerance_scale(convergence, method, rtol):
    """Measured error / rtol: CVODE BDF (gmres, dq) 18 at 1e-6, 14 at 1e-8; IDA (stabilised)
    2.4 at 1e-6, 4.3 at 1e-8 (positions are ~3, so a local error weight is ~4 rtol)."""
    m, y0, outs, ref = convergence
    opt = ida(rtol) if method == "ida" else SolverOptions(method=method, rtol=rtol, atol=rtol)
    tr = integrate(m, opt, outs, y0=y0)
    assert tr.success, tr.message
    assert np.abs(tr.positions - ref.positions).max() <= 100 * rtol


# -- 5. planar limit ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def planar_patch():
    """19 noisy hexagons of side 1 (two rings around a centre) on the open plane, the vertices
    of border edges prescribed (24 free of 54), and a planar CVODE BDF reference with a medial
    and a perimeter pulse on the centre cell and perimeter plasticity."""
    ang = np.pi / 2 + np.arange(6) * np.pi / 3
    hexa = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    centres = [np.array([SQRT3 * (i + 0.5 * j), 1.5 * j])
               for i in range(-3, 4) for j in range(-3, 4)]
    centres = [c for c in centres if np.linalg.norm(c) < 2 * SQRT3 + 0.1]
    grid = builders.from_polygons([c + hexa for c in centres])
    verts = grid.vertices + 0.1 * np.random.default_rng(2).standard_normal(grid.vertices.shape)
    edges = grid.topology.edges
    border = np.unique(edges.vertices[edges.is_border])
    flat = Tissue.from_cells(verts, grid.topology.cells(), prescribed=border)
    assert (flat.n_cells, len(flat.free)) == (19, 24)
    cc = flat.central_cell()
    pr = Protocol(t_final=2.0, nu_P=0.3, pulses=(Pulse(cc, "A", 0.2, 1.0, 0.5, 0.4),
                                                 Pulse(cc, "P", 0.5, 1.0, 0.3)))
    moduli = dict(K_A=1.0, K_P=0.5, J=0.1)
    outs = np.linspace(0, 2, 21)
    pm = VertexModel(flat, VertexEnergy(flat, **moduli), pr)
    ref = integrate(pm, SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-10,
                                      atol=1e-10), outs)
    assert ref.success, ref.message
    # the vertices really move (measured 0.078)
    assert np.abs(ref.positions - ref.positions[0]).max() > 0.05
    return flat, pr, moduli, outs, ref


def test_planar_limit_of_the_sphere_dynamics(planar_patch):
    """The patch lifted to (x, y, sqrt(R^2 - x^2 - y^2)) (counter-clockwise from +z = from
    outside): IDA's x, y follow the planar run with an error O((L/R)^2) (L ~ 4, cell side 1).
    Measured max |dx, dy|: R = 1e2: 4.2e-5, 1e3: 4.2e-7, 1e4: 9.6e-9 (tolerance floor)."""
    flat, pr, moduli, outs, ref = planar_patch
    x = flat.vertices
    errs = []
    for R in (1e2, 1e3, 1e4):
        v3 = np.column_stack([x, np.sqrt(R * R - np.einsum("ia,ia->i", x, x))])
        st = Tissue(flat.topology, v3, Sphere(R), flat.prescribed)
        sm = VertexModel(st, VertexEnergy(st, **moduli), pr)
        # constraint = "project": at R = 1e4 and atol 1e-10 the stabilised DAE takes 96011 steps
        # (23 s) and is 200x less accurate: the round-off gamma eps / 2 ~ 1e-14 of the multipliers
        # from gamma (|r|^2 - R^2) / 2 reaches their atol = atol / R = 1e-14; gamma = 0 does not
        tr = integrate(sm, ida(1e-10, constraint="project"), outs)
        assert tr.success, tr.message
        errs.append(np.abs(tr.positions[:, :, :2] - ref.positions).max())
    assert errs[0] < 2e-4
    assert errs[1] < errs[0] / 10 and errs[2] < errs[1] / 10
    assert errs[2] < 1e-7


# -- 6. bad configurations ------------------------------------------------------------------------
def test_ida_on_a_planar_model_fails_with_one_clear_message():
    flat = builders.flower(0.05, seed=1)
    m = VertexModel(flat, VertexEnergy(flat, 1.0, 1.0, 0.0), Protocol(t_final=1.0))
    tr = integrate(m, ida(), np.linspace(0, 1, 3))
    # integrate does not raise: it returns the failed run with the message
    assert tr.status == "failed" and not tr.success
    assert "ida" in tr.message and "constrained" in tr.message and "CVODE" in tr.message
    assert len(tr.times) == 1 and tr.times[0] == 0.0            # only the initial output
    assert tr.segments[-1].reason == "failed"


@pytest.mark.parametrize("opt", [
    SolverOptions(method="cvode-bdf", linear_solver="sparse"),
    SolverOptions(method="cvode-adams", linear_solver="dense"),
    SolverOptions(method="cvode-bdf", linear_solver="gmres", jtimes="exact"),
], ids=lambda o: o.label)
def test_cvode_with_an_assembled_jacobian_on_the_sphere_fails_clearly(pulse_model, opt):
    tr = integrate(pulse_model, opt, np.linspace(0, 1, 3))
    assert tr.status == "failed"
    assert "constrained" in tr.message and "gmres" in tr.message and "ida" in tr.message
    assert opt.label in tr.message
    assert len(tr.times) == 1


def test_planar_model_has_no_constraint_and_no_dae_form():
    flat = builders.flower()
    m = VertexModel(flat, VertexEnergy(flat), Protocol(t_final=1.0))
    assert m.constraint is None and not m.constrained and m.dae_layout is None
    assert m.drift(m.initial_state()) == 0.0
    np.testing.assert_array_equal(m.project(m.initial_state()), m.initial_state())
    seg, y = m.segment(0.0, 1.0, m.initial_state())
    with pytest.raises(TypeError, match="constrained model"):
        m.consistent_state(0.0, y, seg)
    with pytest.raises(TypeError, match="constrained model"):
        m.residual(0.0, y, y, seg)


# -- 7. the dataset of a sphere run ---------------------------------------------------------------
def test_sphere_dataset_and_netcdf_round_trip(pulse_model, tmp_path):
    opt = ida()
    tr = integrate(pulse_model, opt, np.linspace(0, 2, 11))
    assert tr.success, tr.message
    ds = tr.to_xarray()
    assert list(ds.spatial.values) == ["x", "y", "z"]
    assert ds.sizes["spatial"] == 3
    np.testing.assert_array_equal(ds.node_z.values, pulse_model.tissue.vertices[:, 2])
    assert ds.attrs["sphere_radius"] == R_CAP
    assert ds.attrs["drift_control"] == "stabilise"
    assert ds.attrs["stabilisation"] == opt.stabilisation
    assert ds.attrs["max_constraint_drift"] == tr.max_drift
    assert ds.position.shape == (11, pulse_model.tissue.n_vertices, 3)
    np.testing.assert_allclose(ds.constraint_drift.values, radial_drift(tr), rtol=1e-12,
                               atol=1e-15)
    assert 0 < ds.constraint_drift.values.max() <= 1e-8
    path = write_dataset(ds, tmp_path / "run.nc")
    back = read_dataset(path)
    np.testing.assert_array_equal(back.position.values, tr.positions)
    np.testing.assert_array_equal(back.node_z.values, ds.node_z.values)
    np.testing.assert_array_equal(back.constraint_drift.values, ds.constraint_drift.values)
    assert back.attrs["drift_control"] == "stabilise"
    assert back.attrs["max_constraint_drift"] == tr.max_drift


def test_euler_dataset_records_project_every_step(pulse_model):
    tr = integrate(pulse_model, SolverOptions(method="euler", dt=0.01), np.linspace(0, 1, 6))
    ds = tr.to_xarray()
    assert ds.attrs["drift_control"] == "project-every-step"
    assert "stabilisation" not in ds.attrs
    assert ds.constraint_drift.values.max() <= 1e-12
