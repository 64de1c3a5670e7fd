"""Numbers from vertexpulse.paper.single_cell (paper Sec. III): the affine-mode energy against
VertexEnergy on the actual hexagon, exact derivatives against finite differences, the rotation
gauge, the closed-form isotropic branch and instability threshold against the minimiser, the
exactly degenerate orientation of the anisotropic minimum, and the study's --quick run."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from vertexpulse.tissue import builders
from vertexpulse.physics import VertexEnergy
from vertexpulse.paper import (
    MODES,
    SingleCell,
    anisotropic_branch,
    closed_form_minimum,
    deformation_gradient,
    instability_threshold,
    isotropic_branch,
    isotropic_cubic,
    minimise,
    minimise_all_modes,
    mode_amplitudes,
    orientation_scan,
    polar_gauge,
    principal_stretches,
    right_polar,
    stretch_matrix,
)

STUDY = Path(__file__).resolve().parents[1] / "studies" / "single_cell"
MEDIAL = dict(alpha_A=0.5, alpha_P=0.0)
PERIMETER = dict(alpha_A=0.0, alpha_P=0.5)
P_GRID = np.geomspace(0.01, 2.0, 9)
J_GRID = np.linspace(0.0, 0.5, 6)


def rotation(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


# -- the energy -----------------------------------------------------------------------------------
@pytest.mark.parametrize("side,K_A", [(1.0, 1.0), (1.3, 2.5)])
@pytest.mark.parametrize("act", [MEDIAL, PERIMETER, dict(alpha_A=0.2, alpha_P=0.3)])
def test_energy_equals_vertex_energy_on_the_hexagon(side, K_A, act):
    """e(v) = [E(deformed) - E(undeformed)] / (K_A A_ref^2 / 2), E from VertexEnergy with the
    active references, J over the six edges once."""
    rng = np.random.default_rng(3)
    tissue = builders.hexagon(side)
    r0 = np.array(tissue.vertices)
    for p, j in [(0.1, 0.0), (1.0, 0.3), (2.0, 0.05)]:
        cell = SingleCell(p, j, side=side, K_A=K_A, **act)
        ve = VertexEnergy(tissue, K_A=K_A, K_P=p * side ** 2 * K_A, J=j * side ** 3 * K_A)
        A0, P0 = np.array([cell.A0]), np.array([cell.P0])
        E_ref = ve.energy(r0, A0, P0)
        for _ in range(5):
            v = rng.uniform(-0.3, 0.3, 4)
            r = r0 @ deformation_gradient(v).T
            e_ve = (ve.energy(r, A0, P0) - E_ref) / (0.5 * K_A * cell.A_ref ** 2)
            assert abs(cell.energy(v) - e_ve) < 1e-12
            assert np.allclose(cell.vertices(v), r, rtol=0, atol=1e-15)
    assert np.isclose(cell.A_ref, 1.5 * math.sqrt(3) * side ** 2, rtol=1e-15)
    assert cell.P_ref == 6 * side


def test_gradient_and_hessian_against_finite_differences():
    cell = SingleCell(0.7, 0.2, **MEDIAL)
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(4):
        v = rng.uniform(-0.25, 0.25, 4)
        g = cell.gradient(v)
        H = cell.hessian(v)
        eye = np.eye(4)
        g_fd = np.array([(cell.energy(v + h * d) - cell.energy(v - h * d)) / (2 * h) for d in eye])
        H_fd = np.array([(cell.gradient(v + h * d) - cell.gradient(v - h * d)) / (2 * h)
                         for d in eye])
        assert np.allclose(g, g_fd, rtol=1e-7, atol=1e-8)
        assert np.allclose(H, H_fd, rtol=1e-6, atol=1e-7)
        assert np.allclose(H, H.T, atol=1e-14)


def test_modes_span_and_invert():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(7, 4))
    assert np.allclose(mode_amplitudes(deformation_gradient(v)), v, atol=1e-15)
    assert np.allclose(deformation_gradient([0, 0, 0, 0.25]), 0.75 * np.eye(2))
    assert MODES.shape == (4, 2, 2)


# -- the rotation gauge ---------------------------------------------------------------------------
def test_rotation_is_a_gauge():
    """E(Q F) = E(F) for every rotation Q; the polar-gauged amplitudes (v3 = 0) have the same
    energy and describe a congruent cell."""
    rng = np.random.default_rng(7)
    for act in (MEDIAL, PERIMETER):
        cell = SingleCell(0.8, 0.15, **act)
        for _ in range(10):
            v = rng.uniform(-0.3, 0.3, 4)
            F = deformation_gradient(v)
            e = cell.energy(v)
            for theta in (0.3, -1.1, 2.5, np.pi):
                assert abs(cell.energy_F(rotation(theta) @ F) - e) < 1e-12
            vs, theta = polar_gauge(v)
            assert vs[2] == 0.0
            assert abs(cell.energy(vs) - e) < 1e-12
            # congruent: the deformed cell is the gauge-fixed one rotated by theta
            assert np.allclose(cell.vertices(v), cell.vertices(vs) @ rotation(theta).T,
                               atol=1e-13)
            Q, S = right_polar(F)
            assert np.allclose(Q @ S, F, atol=1e-14) and np.allclose(S, S.T, atol=1e-15)
            assert np.allclose(Q.T @ Q, np.eye(2), atol=1e-14)
            # the pure rotation mode on its own only rotates and rescales
            v3 = np.array([0.0, 0.0, v[2], v[3]])
            vs3, _ = polar_gauge(v3)
            assert abs(math.hypot(vs3[0], vs3[1])) < 1e-15
            assert np.isclose(1 - vs3[3], math.hypot(1 - v[3], v[2]), rtol=1e-14)


def test_all_mode_minima_differ_only_by_the_gauge():
    """Minimising over all four modes from different starts: different v3, the same energy and
    (isotropic case) the same stretch."""
    cell = SingleCell(1.0, 0.1, **PERIMETER)
    rng = np.random.default_rng(2)
    lam = isotropic_branch(cell).lam
    v3s = []
    for _ in range(6):
        v = minimise_all_modes(cell, rng.uniform(-0.3, 0.3, 4))
        vs, _ = polar_gauge(v)
        v3s.append(v[2])
        assert abs(cell.energy(v) - isotropic_branch(cell).energy) < 1e-12
        assert abs((1 - vs[3]) - lam) < 1e-8 and math.hypot(vs[0], vs[1]) < 1e-8
        assert np.isclose(math.hypot(1 - v[3], v[2]), lam, rtol=1e-8)   # a circle of minima
    assert np.ptp(v3s) > 0.05


# -- closed forms ---------------------------------------------------------------------------------
def test_isotropic_cubic_and_second_variation():
    for act in (MEDIAL, PERIMETER):
        for p in (0.05, 0.5, 2.0):
            for j in (0.0, 0.2):
                cell = SingleCell(p, j, **act)
                br = isotropic_branch(cell)
                lam = br.lam
                b, g = cell.beta, cell.gamma
                assert abs(np.polyval(isotropic_cubic(cell), lam)) < 1e-12
                assert abs(9 * lam ** 3 + (24 * p - 9 * b) * lam + 4 * (j - 6 * p * g)) < 1e-12
                v = np.array([0.0, 0.0, 0.0, 1.0 - lam])
                assert np.linalg.norm(cell.gradient(v)) < 1e-12
                assert abs(cell.energy(v) - br.energy) < 1e-14
                H = cell.hessian(v)
                # deviatoric and shear: degenerate (hexagonal symmetry) and equal to e_dev
                assert abs(H[0, 0] - br.second_variation) < 1e-10
                assert abs(H[1, 1] - br.second_variation) < 1e-10
                assert abs(H[0, 1]) < 1e-12
                assert abs(br.second_variation + 6 * (lam ** 2 - b)) < 1e-10
                assert abs(H[2, 2]) < 1e-12                       # the gauge direction


def test_threshold_values():
    assert np.isclose(instability_threshold(1.0, 0.5, 0.0), 6 * (1 - 1 / math.sqrt(2)),
                      rtol=1e-15)
    assert np.isclose(instability_threshold(1.0, 0.5, 0.0), 1.7573593128807, rtol=1e-12)
    assert instability_threshold(1.0, 0.0, 0.5) == pytest.approx(-3.0, rel=1e-15)
    # at j = j_c the isotropic branch sits at lambda = sqrt(beta), marginally stable
    cell = SingleCell(0.4, float(instability_threshold(0.4, 0.5, 0.0)), **MEDIAL)
    br = isotropic_branch(cell)
    assert abs(br.lam - math.sqrt(0.5)) < 1e-12 and abs(br.second_variation) < 1e-11


def test_minimiser_matches_isotropic_branch_where_it_is_stable():
    checked = 0
    for act in (MEDIAL, PERIMETER):
        for p in P_GRID:
            jc = float(instability_threshold(p, **act))
            for j in J_GRID:
                cell = SingleCell(p, j, **act)
                cf = closed_form_minimum(cell)
                if cf.kind != "isotropic" or abs(j - jc) < 0.02:
                    continue
                assert cf.isotropic.stable
                m = minimise(cell, scan=False)
                assert not m.collapsed
                assert abs(m.lam - cf.isotropic.lam) < 1e-8
                assert abs(m.energy - cf.isotropic.energy) < 1e-12
                assert abs(m.R - (1 - cf.isotropic.lam ** 2)) < 1e-8
                assert abs(m.Q_c) < 1e-8
                checked += 1
    assert checked > 60


def test_perimeter_activity_is_isotropic_everywhere():
    for p in P_GRID:
        for j in J_GRID:
            cell = SingleCell(p, j, **PERIMETER)
            assert isotropic_branch(cell).stable
            m = minimise(cell, scan=False)
            assert m.s < 1e-8 and not m.anisotropic and not m.collapsed
            assert abs(m.sigma1 - m.sigma2) < 1e-8


def test_medial_activity_breaks_symmetry_exactly_below_the_threshold():
    n_aniso = n_iso = 0
    for p in P_GRID:
        jc = float(instability_threshold(p, **MEDIAL))
        for j in J_GRID:
            if abs(j - jc) < 0.02:
                continue
            cell = SingleCell(p, j, **MEDIAL)
            br = isotropic_branch(cell)
            m = minimise(cell, scan=False)
            cf = closed_form_minimum(cell)
            if j < jc:                                   # unstable isotropic branch
                assert not br.stable
                assert m.s > 1e-3 and m.anisotropic
                # A = A0 and P = P0 - J/K_P exactly: R = alpha_A, e closed form
                assert abs(m.R - 0.5) < 1e-10
                assert abs(m.energy - cf.anisotropic.energy) < 1e-12
                A, P = cell.area_perimeter(deformation_gradient(m.v))
                assert abs(P - (cell.P0 - cell.J / cell.K_P)) < 1e-9
                assert abs(m.Q_after - m.sigma2 / m.sigma1) < 1e-12
                sig1 = anisotropic_branch(cell, [m.phi]).sigma1[0]
                assert abs(m.sigma1 - sig1) < 1e-8
                n_aniso += 1
            elif cf.kind == "isotropic":
                assert br.stable
                assert m.s < 1e-8 and not m.anisotropic
                n_iso += 1
    assert n_aniso > 20 and n_iso > 5


def test_threshold_is_continuous():
    """Supercritical: s -> 0 like sqrt(j_c - j)."""
    p = 0.1
    jc = float(instability_threshold(p, **MEDIAL))
    s = [minimise(SingleCell(p, jc - d, **MEDIAL), scan=False).s for d in (1e-3, 1e-4)]
    assert 0 < s[1] < s[0] < 0.05
    assert np.isclose(s[0] / s[1], math.sqrt(10), rtol=0.02)
    assert minimise(SingleCell(p, jc + 1e-3, **MEDIAL), scan=False).s < 1e-8


def test_collapse():
    cell = SingleCell(0.01, 0.5, **MEDIAL)
    assert closed_form_minimum(cell).kind == "collapsed"
    m = minimise(cell, scan=False)
    assert m.collapsed and m.R == pytest.approx(1.0, abs=1e-6)


# -- orientation ----------------------------------------------------------------------------------
def test_orientation_is_exactly_degenerate_after_relaxation():
    for p, j in [(1.0, 0.1), (0.1, 0.05), (2.0, 0.0)]:
        cell = SingleCell(p, j, **MEDIAL)
        m = minimise(cell)
        assert m.anisotropic and m.orientation_degenerate
        sc = m.orientation
        # at fixed principal stretches the orientation matters (cos 6 phi term) ...
        assert sc.fixed_variation > 1e-6
        # ... relaxed over the stretches it does not: the same e for every orientation
        assert sc.relaxed_variation < 1e-12
        assert np.allclose(sc.relaxed_energy, closed_form_minimum(cell).energy, rtol=0,
                           atol=1e-12)
        fam = anisotropic_branch(cell, sc.phi_relaxed)
        assert np.allclose(sc.relaxed_sigma1, fam.sigma1, rtol=0, atol=1e-8)
        assert np.allclose(fam.sigma1 * fam.sigma2, cell.beta, rtol=1e-14)
        assert np.allclose(cell.energy_at_stretches(fam.sigma1, fam.sigma2, fam.phi),
                           fam.energy, rtol=0, atol=1e-12)
        # the family's shapes differ: b/a depends (weakly) on the orientation
        assert np.ptp(sc.relaxed_Q) > 1e-3
        assert m.preferred_orientations.size == 0


def test_fixed_stretch_profile_has_hexagonal_period():
    cell = SingleCell(1.0, 0.1, **MEDIAL)
    phi = np.linspace(0, np.pi, 50)
    e = cell.energy_at_stretches(1.3, 0.4, phi)
    assert np.allclose(e, cell.energy_at_stretches(1.3, 0.4, phi + np.pi / 3), atol=1e-13)
    assert np.allclose(e, cell.energy_at_stretches(1.3, 0.4, -phi), atol=1e-13)
    s1, s2, ph = principal_stretches(mode_amplitudes(stretch_matrix(1.3, 0.4, 0.2)))
    assert np.allclose([s1, s2, ph], [1.3, 0.4, 0.2], atol=1e-14)
    sc = orientation_scan(cell, 1.3, 0.4, n_relaxed=5)
    assert sc.phi_fixed[0] == 0 and np.isclose(sc.phi_fixed[-1], np.pi / 3)


# -- the study ------------------------------------------------------------------------------------
def test_quick_study_run(tmp_path):
    spec = importlib.util.spec_from_file_location("single_cell_run", STUDY / "run.py")
    run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run)
    path = run.main(["--quick", "--out", str(tmp_path), "--jobs", "1"])
    with xr.open_dataset(path) as ds:
        assert dict(ds["s"].sizes) == {"activity": 2, "p": 7, "j": 6}
        assert list(ds.activity.values) == ["medial", "perimeter"]
        for name in ("v1", "v2", "v3", "v4", "s", "R", "Q_c", "anisotropic",
                     "orientation_degenerate", "lambda_iso", "e_dev", "kind_closed"):
            assert ds[name].dims == ("activity", "p", "j")
            assert "units" in ds[name].attrs and "long_name" in ds[name].attrs
        assert ds["j_c"].dims == ("activity", "p")
        per = ds.sel(activity="perimeter")
        assert float(per.s.max()) < 1e-8
        med = ds.sel(activity="medial")
        assert ((med.anisotropic == 1) == (med.j < med.j_c)).all()
        assert np.all(ds.v3.fillna(0).values == 0)


# -- the compiled minimiser against scipy's trust-exact ------------------------------------------
def _scipy_path(cell, base, basis, x0, gtol):
    """scipy's trust-exact iterates (one per iteration, rejected steps repeat the iterate) and
    its result."""
    from scipy.optimize import minimize
    from vertexpulse.paper.single_cell import _affine_problem
    fun, jac, hess = _affine_problem(cell, base, basis)
    path = []
    res = minimize(fun, x0, jac=jac, hess=hess, method="trust-exact",
                   options=dict(gtol=gtol, maxiter=500), callback=lambda xk: path.append(xk.copy()))
    return fun, np.array(path), res


def _compiled_run(cell, base, basis, x0, gtol, maxiter, polish=0):
    from vertexpulse.paper import trust_exact
    from vertexpulse.paper.single_cell import _cell_parameters
    n = len(x0)
    x, out = np.empty((1, n)), np.empty((1, 3))
    trust_exact.compiled()(np.asarray(x0, float)[None], np.asarray(base, float)[None],
                           np.asarray(basis, float)[None], cell.edges,
                           _cell_parameters(cell)[None], gtol, maxiter, polish, 1e-10, x, out)
    return x[0], out[0]


GAUGE_BASIS = MODES[[0, 1, 3]]
#: (p, j, activity, start (v1, v2, v4)): isolated minima (perimeter activity; medial above the
#: threshold, just above it, and next to the collapse), the unstable isotropic start of an
#: anisotropic minimum (indefinite Hessians: the subproblem's failed factorisations and hard
#: case), and starts whose paths tell apart a port that refactorised into the wrong matrix
#: inside the boundary (0.24, 0.015) or used another k_easy (0.285, 0.484): found among 300
#: random starts, where 599 of 600 paths matched scipy's (the other one started on v2 = 0, a
#: mirror axis, where round-off picks the side)
STEP_CASES = [
    (1.0, 0.1, PERIMETER, (0.2, -0.1, 0.3)),
    (0.285, 0.405, PERIMETER, (-0.16, 0.04, -0.3)),
    (0.484, 0.301, PERIMETER, (-0.21, 0.28, -0.25)),
    (0.24, 0.265, MEDIAL, (-0.06, 0.08, 0.31)),
    (0.015, 0.467, MEDIAL, (0.45, -0.01, -0.45)),
    (2.0, 0.5, MEDIAL, (0.1, 0.17, 0.4)),
    (0.1, float(instability_threshold(0.1, **MEDIAL)) + 1e-3, MEDIAL, (0.03, 0.02, 0.25)),
    (0.02, 0.09, MEDIAL, (0.1, -0.05, 0.3)),
    (1.0, 0.1, MEDIAL, (0.0, 0.0, 0.1)),
    (1.0, 0.1, MEDIAL, (0.31, -0.12, -0.2)),
    (0.3, 0.0, MEDIAL, (-0.45, 0.3, 0.5)),
]


@pytest.mark.parametrize("p,j,act,x0", STEP_CASES)
def test_compiled_trust_exact_follows_scipy_step_for_step(p, j, act, x0):
    """The port takes scipy's steps: every iterate (the compiled run stopped after k iterations)
    equals scipy's k-th to 1e-10 until the energy is within 1e-10 of the final one, where
    round-off starts to decide the steps (and, in a degenerate valley, their direction)."""
    cell = SingleCell(p, j, **act)
    fun, path, res = _scipy_path(cell, np.eye(2), GAUGE_BASIS, np.array(x0), 1e-11)
    compared = 0
    for k, xk in enumerate(path, start=1):
        if fun(xk) - res.fun < 1e-10:
            break
        x, out = _compiled_run(cell, np.eye(2), GAUGE_BASIS, x0, 1e-11, k)
        assert out[2] == k and out[1] == 1
        assert np.abs(x - xk).max() < 1e-10, (k, x, xk)
        assert abs(out[0] - fun(xk)) < 1e-12
        compared += 1
    assert compared >= 2
    x, out = _compiled_run(cell, np.eye(2), GAUGE_BASIS, x0, 1e-11, 500, polish=30)
    assert out[1] in (0, 2)                             # converged, or stopped at round-off
    assert abs(out[0] - res.fun) < 1e-12


def _grid_cells():
    cells = []
    for p in (0.02, 0.3, 2.0):
        jc = float(instability_threshold(p, **MEDIAL))
        for j in (0.0, 0.5 * jc, jc - 1e-4, jc + 1e-4, 0.5):
            cells.append(SingleCell(p, j, **MEDIAL))
        cells.append(SingleCell(p, 0.25, **PERIMETER))
    cells.append(SingleCell(0.01, 0.5, **MEDIAL))       # collapsed
    cells.append(SingleCell(0.01, 0.0, **PERIMETER))
    return cells


def test_compiled_minimiser_matches_scipy_on_a_grid():
    """Both minimisers on points across the three regimes, at the instability threshold
    (j_c -+ 1e-4) and at the collapse: the same classification, starts converged and energy;
    the same minimiser where it is isolated; where it is one member of the orientation-degenerate
    family, both on the family (A = A0 and P = P0 - J/K_P)."""
    kinds = set()
    for cell in _grid_cells():
        a = minimise(cell, scan=False, minimiser="compiled")
        b = minimise(cell, scan=False, minimiser="scipy")
        where = (cell.p, cell.j, cell.alpha_A)
        assert (a.anisotropic, a.collapsed, a.n_converged) == \
               (b.anisotropic, b.collapsed, b.n_converged), where
        assert abs(a.energy - b.energy) < 1e-12, where
        ea, eb = a.starts_energy, b.starts_energy       # inf: a start ran into det S -> 0
        assert np.array_equal(np.isinf(ea), np.isinf(eb)), where
        fin = np.isfinite(ea)
        assert np.all(np.abs(ea[fin] - eb[fin]) < 1e-9), where
        if a.collapsed:
            kinds.add("collapsed")
            assert a.collapse_energy == b.collapse_energy
        elif not a.anisotropic:
            kinds.add("isotropic")
            assert np.abs(a.v - b.v).max() < 1e-9, where
        else:
            kinds.add("anisotropic")
            for m in (a, b):
                A, P = cell.area_perimeter(deformation_gradient(m.v))
                assert abs(A - cell.A0) < 1e-9 and abs(P - (cell.P0 - cell.J / cell.K_P)) < 1e-9
            assert abs(a.R - b.R) < 1e-12
    assert kinds == {"isotropic", "anisotropic", "collapsed"}


def test_compiled_orientation_scan_and_all_modes_match_scipy():
    cell = SingleCell(1.0, 0.1, **MEDIAL)
    a = orientation_scan(cell, 1.4, 0.36, n_relaxed=7, minimiser="compiled")
    b = orientation_scan(cell, 1.4, 0.36, n_relaxed=7, minimiser="scipy")
    assert np.array_equal(a.phi_relaxed, b.phi_relaxed)
    assert np.allclose(a.relaxed_energy, b.relaxed_energy, rtol=0, atol=1e-13)
    # at fixed orientation the minimum is isolated, but e is flat to round-off within ~1e-8
    assert np.allclose(a.relaxed_sigma1, b.relaxed_sigma1, rtol=0, atol=1e-7)
    assert np.allclose(a.relaxed_sigma2, b.relaxed_sigma2, rtol=0, atol=1e-7)
    per = SingleCell(1.0, 0.1, **PERIMETER)
    x0 = np.array([0.1, -0.2, 0.25, 0.05])
    va = minimise_all_modes(per, x0, minimiser="compiled")
    vb = minimise_all_modes(per, x0, minimiser="scipy")
    assert abs(per.energy(va) - per.energy(vb)) < 1e-14
    assert np.abs(polar_gauge(va)[0] - polar_gauge(vb)[0]).max() < 1e-8
    with pytest.raises(ValueError, match="minimiser"):
        minimise(per, minimiser="fortran")
