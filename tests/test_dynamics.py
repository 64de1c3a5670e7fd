"""Accuracy of the dynamics against the fixed-step Euler scheme, closed forms and invariants."""

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from vertexpulse import Protocol, Pulse, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.tissue import hexagon, regular_tissue

# the oracle checks on both kernels: compiled (the default) and numpy (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("each_kernels")

TIGHT = SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-11, atol=1e-11)


@pytest.fixture(scope="module")
def small():
    """48-cell noisy regular periodic tissue, p = 0.5, j = 0.1, perimeter step on cell 20."""
    t = regular_tissue(6, 8, seed=3)
    return VertexModel(t, VertexEnergy(t, 1.0, 0.5, 0.1),
                       Protocol(t_final=2.0, t_relax=1.0, target_cells=(20,), alpha_P=0.5))


def _final(model, opt, t_final=2.0):
    tr = integrate(model, opt, [t_final])
    assert tr.success, tr.message
    return tr.states[-1]


def test_euler_converges_with_order_one(small):
    ref = _final(small, TIGHT)
    dts = np.array([0.02, 0.01, 0.005, 0.0025])
    errs = np.array([np.abs(_final(small, SolverOptions(method="euler", dt=dt)) - ref).max()
                     for dt in dts])
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - 1.0) < 0.1, (slope, errs)


def test_cvode_lies_within_euler_error_and_bdf_agrees_with_adams(small):
    e1 = _final(small, SolverOptions(method="euler", dt=0.01))
    e2 = _final(small, SolverOptions(method="euler", dt=0.005))
    euler_error = 2.0 * np.abs(e1 - e2).max()          # Richardson estimate for order 1
    runs = {m: integrate(small, SolverOptions(method=f"cvode-{m}", linear_solver="sparse",
                                              rtol=1e-8, atol=1e-8), [2.0])
            for m in ("bdf", "adams")}
    assert all(tr.success for tr in runs.values())
    bdf, adams = (runs[m].states[-1] for m in ("bdf", "adams"))
    # two methods really ran (which one is which: test_plumbing_solvers.py)
    assert runs["bdf"].counters["steps"] != runs["adams"].counters["steps"]
    assert np.abs(bdf - e1).max() <= 1.2 * euler_error
    assert np.abs(bdf - e1).max() >= 0.5 * euler_error  # Euler's error is real, not zero
    # BDF and Adams agree in tolerance units
    scale = 1e-8 + 1e-8 * np.abs(bdf)
    assert np.max(np.abs(bdf - adams) / scale) < 100


@pytest.mark.parametrize("opt", [
    SolverOptions(method="euler", dt=0.01),
    SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-8, atol=1e-10),
    SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="ilu", rtol=1e-8,
                  atol=1e-10),
    SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="none", rtol=1e-8,
                  atol=1e-10),
    SolverOptions(method="cvode-adams", linear_solver="dense", rtol=1e-8, atol=1e-10),
], ids=lambda o: o.label)
def test_energy_never_increases_without_activity(opt):
    t = regular_tissue(6, 8, seed=5)
    m = VertexModel(t, VertexEnergy(t, 1.0, 0.8, 0.05), Protocol(t_final=3.0))
    tr = integrate(m, opt, np.linspace(0, 3, 61))
    e = tr.cell_measures()["energy"]
    assert tr.success
    assert e[0] - e[-1] > 1e-3          # it relaxes (the J term keeps E itself large)
    assert np.all(np.diff(e) <= 1e-12 * e[0])


def _paper_pulse(t, t0, duration, phi):
    """The pulse shape s(t) = f(t) / (C1 X0) of the paper's Eqs. 6-7 as the model note writes
    it ("Pulse: two sine half-cycles ..."), coded here independently of the library: with
    d1 = phi dT and d2 = dT - d1, s = -sin(pi (t - t0) / d1) on [t0, t0 + d1),
    +(d1 / d2) sin(pi (t - t0 - d1) / d2) on [t0 + d1, t0 + dT], zero elsewhere."""
    d1 = phi * duration
    d2 = duration - d1
    if t0 <= t < t0 + d1:
        return -np.sin(np.pi * (t - t0) / d1)
    if t0 + d1 <= t <= t0 + duration:
        return (d1 / d2) * np.sin(np.pi * (t - t0 - d1) / d2)
    return 0.0


@pytest.mark.parametrize("phi", [0.3, 0.5, 0.6])
def test_pulse_shape_is_the_papers_two_half_cycles(phi):
    """The library's pulse shape equals the hand-coded Eqs. 6-7 at points in and around both
    half-cycles; its integral is zero, and phi = 0.5 gives -sin(2 pi (t - t0) / dT)."""
    from vertexpulse.physics import pulse_shape

    t0, dur = 1.5, 2.0
    ts = np.concatenate([np.linspace(0.0, 4.5, 181), [t0, t0 + phi * dur, t0 + dur]])
    np.testing.assert_allclose(pulse_shape(ts, t0, dur, phi),
                               [_paper_pulse(t, t0, dur, phi) for t in ts], rtol=0, atol=1e-15)
    kink = t0 + phi * dur
    total = (quad(lambda t: float(pulse_shape(t, t0, dur, phi)), t0, kink)[0]
             + quad(lambda t: float(pulse_shape(t, t0, dur, phi)), kink, t0 + dur)[0])
    assert abs(total) < 1e-12
    if phi == 0.5:
        inside = ts[(ts >= t0) & (ts <= t0 + dur)]
        np.testing.assert_allclose(pulse_shape(inside, t0, dur, phi),
                                   -np.sin(2 * np.pi * (inside - t0) / dur), rtol=0, atol=1e-15)


def _hexagon_scalar_rhs(k_a, k_p, j, pr, a0_init, p0_init):
    """The regular hexagon stays regular; its side s obeys
    ds/dt = -[K_A (A - A0) (sqrt(3)/2) s + K_P (P - P0) + J] (each vertex's force is radial)."""
    c_a = 1.5 * np.sqrt(3.0)

    def f(t, y):
        s, a0, p0 = y
        area, perim = c_a * s * s, 6 * s
        act = 1.0 if t > pr.t_relax else 0.0
        ds = -(k_a * (area - a0) * np.sqrt(3.0) / 2 * s + k_p * (perim - p0) + j)
        da = act * (pr.nu_A * (area - a0) + pr.m_A * a0_init)
        dp = act * (pr.nu_P * (perim - p0) + pr.m_P * p0_init)
        for pu in pr.pulses:
            rate = pu.amplitude * _paper_pulse(t, pu.t0, pu.duration, pu.fraction)
            if pu.quantity == "A":
                da += rate * a0_init
            else:
                dp += rate * p0_init
        return [ds, da, dp]
    return f


def test_isolated_hexagon_plasticity_pulse_expansion_against_independent_integrator():
    tissue = hexagon(1.0)
    pr = Protocol(t_final=6.0, t_relax=1.0, target_cells=(0,), alpha_A=0.3, nu_A=0.7, nu_P=0.4,
                  m_A=0.05, m_P=-0.02,
                  pulses=(Pulse(0, "P", t0=1.5, duration=2.0, amplitude=0.3, fraction=0.3),))
    k_a, k_p, j = 1.0, 0.6, 0.05
    m = VertexModel(tissue, VertexEnergy(tissue, k_a, k_p, j), pr)
    times = np.linspace(0, 6, 25)
    tr = integrate(m, TIGHT, times)
    assert tr.success, tr.message
    a0i, p0i = m.A0_init[0], m.P0_init[0]
    f = _hexagon_scalar_rhs(k_a, k_p, j, pr, a0i, p0i)
    y = np.array([1.0, a0i, p0i])
    # independent integrator, segment by segment (step activity at t_relax)
    ref = []
    bounds = [0.0, 1.0, 1.5, 1.5 + 0.6, 3.5, 6.0]
    out_t = list(times)
    for a, b in zip(bounds[:-1], bounds[1:]):
        if a == pr.t_relax:
            y[1] = (1 - pr.alpha_A) * a0i
        ts = [t for t in out_t if a <= t <= b and (not ref or t > ref[-1][0])]
        sol = solve_ivp(f, (a, b), y, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
        ref.extend((t, sol.sol(t)) for t in ts)
        y = sol.y[:, -1].copy()
    ref = np.array([r for _, r in ref])
    meas = tr.cell_measures()
    side = meas["perimeter"][:, 0] / 6
    A0, P0 = tr.references
    assert np.allclose(side, ref[:, 0], rtol=0, atol=1e-8)
    assert np.allclose(A0[:, 0], ref[:, 1], rtol=0, atol=1e-8)
    assert np.allclose(P0[:, 0], ref[:, 2], rtol=0, atol=5e-8)
    assert np.allclose(meas["anisotropy"][:, 0], 1.0, atol=1e-9)   # stays regular


def test_reference_dynamics_of_a_clamped_cell_against_closed_form_and_quadrature():
    """All vertices prescribed (fixed): A is constant, so A0 obeys a linear ODE with a closed form
    (step + plasticity + expansion) and P0 a quadrature (pulse + plasticity)."""
    base = hexagon(1.0)
    tissue = type(base)(base.topology, base.vertices, base.space, np.arange(6))
    nu_a, nu_p, m_a = 0.8, 0.5, 0.1
    pulse = Pulse(0, "P", t0=2.0, duration=1.5, amplitude=0.4, fraction=0.6)
    pr = Protocol(t_final=5.0, t_relax=1.0, target_cells=(0,), alpha_A=0.5, nu_A=nu_a, nu_P=nu_p,
                  m_A=m_a, pulses=(pulse,))
    m = VertexModel(tissue, VertexEnergy(tissue, 1.0, 1.0, 0.0), pr)
    assert m.layout.size == 2            # no free vertex: A0 and P0 only
    times = np.linspace(0, 5, 21)
    tr = integrate(m, TIGHT, times)
    A0, P0 = tr.references
    area, perim = m.A0_init[0], m.P0_init[0]
    tau = np.clip(times - 1.0, 0, None)
    a_exact = np.where(times <= 1.0, area,
                       area + ((0.5 * area - area) - m_a * area / nu_a) * np.exp(-nu_a * tau)
                       + m_a * area / nu_a)
    assert np.allclose(A0[:, 0], a_exact, rtol=0, atol=1e-8)

    def p_exact(t):
        if t <= 1.0:
            return perim
        g = lambda s: np.exp(-nu_p * (t - s)) * pulse.amplitude * perim * (  # noqa: E731
            _paper_pulse(s, pulse.t0, pulse.duration, pulse.fraction))
        pts = [p for p in pulse.breakpoints() if 1.0 < p < t]
        return perim + quad(g, 1.0, t, points=pts or None, limit=200, epsabs=1e-13)[0]
    assert np.allclose(P0[:, 0], [p_exact(t) for t in times], rtol=0, atol=1e-8)


@pytest.mark.parametrize("free", [False, True], ids=["clamped", "flower"])
def test_perimeter_expansion_on_its_own(free):
    """m_P with m_A = 0 and no plasticity (killifish model, paper Eq. 7): P0 is a state and
    dP0/dt = m_P P0(0) on every cell from t_relax on, 0 before; A0 stays a constant. With every
    vertex clamped P0(t) = P0(0) (1 + m_P (t - t_relax)) exactly."""
    m_p, t_relax = 0.05, 0.5
    base = _flower() if free else hexagon(1.0)
    prescribed = np.array([], dtype=int) if free else np.arange(6)
    tissue = type(base)(base.topology, base.vertices, base.space, prescribed)
    m = VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.6, 0.05),
                    Protocol(t_final=2.0, t_relax=t_relax, m_P=m_p))
    lay = m.layout
    assert lay.evolve_P0 and not lay.evolve_A0
    assert lay.size == 2 * len(tissue.free) + tissue.n_cells
    assert np.allclose(m.breakpoints(0.0, 2.0), [t_relax])
    y = m.initial_state()
    p0 = np.array([np.sum(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1))
                   for c in (base.vertices[cyc] for cyc in base.topology.cells())])
    np.testing.assert_allclose(y[lay.P0], p0, rtol=1e-14)      # P0(0) = the initial perimeter
    for t, rate in ((0.2, 0.0), (1.0, m_p)):
        seg, y_seg = m.segment(t, t + 0.1, y)
        np.testing.assert_allclose(m.rhs(t, y_seg, seg)[lay.P0], rate * p0, rtol=1e-14,
                                   atol=1e-15, err_msg=f"t = {t}")
    if not free:
        times = np.array([0.0, 0.25, 0.5, 1.0, 2.0])
        tr = integrate(m, TIGHT, times)
        assert tr.success, tr.message
        _, P0 = tr.references
        np.testing.assert_allclose(P0[:, 0], p0[0] * (1 + m_p * np.clip(times - t_relax, 0, None)),
                                   rtol=1e-10)


def test_split_run_matches_straight_run_with_tstop(small):
    whole = integrate(small, TIGHT, [0.5, 1.0, 1.5, 2.0])
    first = integrate(small, TIGHT, [0.5, 1.0])
    second = integrate(small, TIGHT, [1.5, 2.0], t_start=1.0, y0=first.states[-1])
    assert np.allclose(whole.states[:2], first.states, rtol=0, atol=1e-12)
    assert np.allclose(whole.states[2:], second.states, rtol=0, atol=1e-12)
    # and the breakpoint really is stopped at: the run has two segments ending at 1 and 2
    assert [s.t_end for s in whole.segments] == [1.0, 2.0]


def test_pulse_kinks_are_breakpoints():
    t = regular_tissue(6, 8, seed=2)
    pr = Protocol(t_final=4.0, t_relax=0.0, pulses=(Pulse(7, "A", 1.0, 2.0, 0.3, 0.25),
                                                    Pulse(9, "P", 0.5, 1.0, 0.2)))
    m = VertexModel(t, VertexEnergy(t, 1.0, 0.5, 0.1), pr)
    assert np.allclose(m.breakpoints(0.0, 4.0), [0.5, 1.0, 1.5, 3.0])
    assert m.layout.evolve_A0 and m.layout.evolve_P0
    assert m.layout.size == 2 * t.n_vertices + 2 * t.n_cells


def test_positions_alone_without_plasticity_pulses_or_expansion(small):
    assert small.layout.size == 2 * small.tissue.n_vertices
    assert not small.layout.evolve_A0 and not small.layout.evolve_P0


def test_exception_inside_rhs_under_sparse_solver_stops_cleanly(small, monkeypatch):
    m = VertexModel(small.tissue, small.energy, small.protocol)
    real = m.energy.evaluate

    def broken(r, A0, P0):
        if broken.calls > 40:
            raise FloatingPointError("injected")
        broken.calls += 1
        return real(r, A0, P0)
    broken.calls = 0
    monkeypatch.setattr(m.energy, "evaluate", broken)
    tr = integrate(m, SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-8,
                                 atol=1e-8),
                   np.linspace(0, 2, 21))
    assert tr.status == "failed"
    assert "injected" in tr.message and "t = " in tr.message
    assert 0 < len(tr.times) < 21          # what was computed is kept
    assert np.all(np.isfinite(tr.states))


def test_too_much_work_is_reported(small):
    tr = integrate(small, SolverOptions(method="euler", dt=0.01, max_steps=50), [2.0])
    assert tr.status == "failed" and "too much work" in tr.message
    assert tr.times[-1] == pytest.approx(0.5)


def test_collapsing_edge_and_inverted_cell_are_named(small):
    y = small.initial_state().copy()
    topo = small.topology
    a, b = topo.corner_vertex[0], topo.corner_vertex[1]
    pos = small.layout.free_positions(y)
    pos[b] = pos[a] + small.tissue.corner_offsets[0] - small.tissue.corner_offsets[1] + 1e-9
    msg = small.check_state(1.0, y, min_edge=1e-6)
    assert msg is not None and f"vertices {a} and {b}" in msg and "t = 1" in msg
    y2 = small.initial_state().copy()
    y2[0] = np.nan
    assert "NaN" in small.check_state(0.5, y2, 1e-6)


def test_jacobian_of_full_rhs_against_finite_differences():
    t = regular_tissue(6, 8, seed=4)
    pr = Protocol(t_final=3.0, t_relax=0.0, nu_A=0.7, nu_P=0.3, m_A=0.1,
                  pulses=(Pulse(3, "P", 0.0, 2.0, 0.3),))
    m = VertexModel(t, VertexEnergy(t, 1.0, 0.5, 0.1), pr)
    seg, y = m.segment(0.0, 1.0, m.initial_state())
    rng = np.random.default_rng(0)
    y = y + 0.02 * rng.standard_normal(y.size)
    jac = m.jacobian_matrix(0.3, y, seg).toarray()
    h = 1e-6
    fd = np.empty_like(jac)
    for i in range(y.size):
        yp, ym = y.copy(), y.copy()
        yp[i] += h
        ym[i] -= h
        fd[:, i] = (m.rhs(0.3, yp, seg) - m.rhs(0.3, ym, seg)) / (2 * h)
    assert np.abs(fd - jac).max() / np.abs(jac).max() < 1e-6
    assert np.count_nonzero(jac[m.jacobian_pattern.toarray() == 0]) == 0


def _flower():
    """Seven hexagons on the open plane: a central cell and its six neighbours."""
    from vertexpulse.tissue import flower

    return flower()


def test_prescribed_vertices_follow_their_frames_and_free_ones_match_an_independent_integrator():
    from vertexpulse import PrescribedMotion
    from vertexpulse.tissue import check_tissue

    base = _flower()
    border = np.flatnonzero(base.topology.vertex_valence < 3)
    tissue = type(base)(base.topology, base.vertices, base.space, border)
    check_tissue(tissue)
    frames = np.array([0.0, 1.0, 2.5])
    scale = np.array([1.0, 1.1, 1.05])
    motion = PrescribedMotion(frames, scale[:, None, None] * base.vertices[border][None])
    pr = Protocol(t_final=2.5, t_relax=0.5, target_cells=(0,), alpha_P=0.3)
    m = VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.4, 0.05), pr, motion=motion)
    assert m.layout.size == 2 * len(tissue.free) == 12
    assert np.allclose(m.breakpoints(0.0, 2.5), [0.5, 1.0])
    times = np.linspace(0, 2.5, 11)
    tr = integrate(m, TIGHT, times)
    assert tr.success
    pos = tr.positions
    s = np.interp(times, frames, scale)
    assert np.allclose(pos[:, border], s[:, None, None] * base.vertices[border][None], atol=1e-14)
    # independent integrator on the same right-hand side, segment by segment
    y = m.initial_state()
    ref = [y[:12].copy()]
    for a, b in zip([0.0, 0.5, 1.0], [0.5, 1.0, 2.5]):
        seg, y = m.segment(a, b, y)
        ts = times[(times > a) & (times <= b)]
        sol = solve_ivp(lambda t, z: m.rhs(t, z, seg), (a, b), y, method="DOP853", rtol=1e-12,
                        atol=1e-12, t_eval=ts)
        ref.extend(sol.y.T)
        y = sol.y[:, -1]
    assert np.allclose(tr.states, np.array(ref), rtol=0, atol=1e-8)
    area = tr.cell_measures()["area"][:, 0]
    assert area[-1] < 0.95 * area[0]       # the perimeter step contracts the central cell


@pytest.mark.parametrize("with_refs", [False, True])
def test_matrix_free_jtimes_equals_the_assembled_jacobian(with_refs):
    from vertexpulse import PrescribedMotion

    base = _flower()
    border = np.flatnonzero(base.topology.vertex_valence < 3)[:5]     # some prescribed
    tissue = type(base)(base.topology, base.vertices, base.space, border)
    pr = (Protocol(t_final=2.0, t_relax=0.0, nu_A=0.7, nu_P=0.4, m_A=0.1,
                   pulses=(Pulse(2, "P", 0.0, 1.0, 0.3),)) if with_refs
          else Protocol(t_final=2.0))
    motion = PrescribedMotion(np.array([0.0, 2.0]),
                              np.stack([base.vertices[border], 1.1 * base.vertices[border]]))
    m = VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.6, 0.08), pr, motion=motion)
    rng = np.random.default_rng(3)
    seg, y = m.segment(0.0, 1.0, m.initial_state())
    y = y + 0.03 * rng.standard_normal(m.layout.size)
    jac = m.jacobian_matrix(0.4, y, seg)
    jv = m.jtimes_setup(0.4, y, seg)
    for _ in range(3):
        v = rng.standard_normal(y.size)
        np.testing.assert_allclose(m.jtimes(jv, v), jac @ v, rtol=0,
                                   atol=1e-13 * np.abs(jac @ v).max())


def test_exact_and_difference_quotient_jtimes_agree(small):
    opts = [SolverOptions(linear_solver="gmres", jtimes=jt, rtol=1e-9, atol=1e-9)
            for jt in ("exact", "dq")]
    a, b = (integrate(small, o, [2.0]) for o in opts)
    assert a.counters["jtimes"] > 0 and b.counters["jtimes"] == 0
    assert np.abs(a.states[-1] - b.states[-1]).max() < 1e-7
