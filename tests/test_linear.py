"""Linear response (paper Sec. IV.A): the pseudo-inverse solve, its invariants, the degenerate
j = 0 case, agreement with the small-alpha nonlinear dynamics, and the study's --quick run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.tissue import regular_tissue, voronoi_tissue
from vertexpulse.space import cell_areas
from vertexpulse.paper import (
    activity_rhs,
    linear_response,
    nonlinear_response,
    pseudo_inverse,
    tissue_linear_response,
    translation_modes,
)
from vertexpulse.physics import anisotropy

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "linear_response"
ALPHA = 0.1


def _relax(tissue, p, j, t=1.0):
    energy = VertexEnergy(tissue, 1.0, p, j)
    model = VertexModel(tissue, energy, Protocol(t_final=t))
    traj = integrate(model, SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-10,
                                           atol=1e-12), [t])
    assert traj.success, traj.message
    return energy, model, traj.states[-1]


@pytest.fixture(scope="module")
def irregular():
    return voronoi_tissue(48, seed=1)


@pytest.fixture(scope="module")
def regular():
    return regular_tissue(6, 8, noise=0.1, seed=1)


@pytest.fixture(scope="module")
def relaxed(irregular):
    """Irregular tissue at p = 0.5, j = 0.1 relaxed to t = 1, and its linear response."""
    energy, model, y = _relax(irregular, 0.5, 0.1)
    r = y.reshape(-1, 2)
    resp = tissue_linear_response(energy, r, model.A0_init, model.P0_init, ALPHA)
    return energy, model, r, resp


@pytest.mark.parametrize("quantity", ["A", "P"])
def test_activity_rhs_against_finite_differences(relaxed, quantity):
    """dg/dalpha = K_A A0_t grad A_t (medial), K_P P0_t grad P_t (perimeter), against central
    differences of the exact gradient in alpha."""
    energy, model, r, _ = relaxed
    A0, P0 = model.A0_init, model.P0_init
    targets = [0, 7, 23, 47]
    B = activity_rhs(energy, r, A0, P0, targets, quantity)
    h = 1e-6
    for k, t in enumerate(targets):
        def g(a):
            A, P = A0.copy(), P0.copy()
            (A if quantity == "A" else P)[t] *= 1.0 - a
            return energy.gradient(r, A, P).ravel()

        fd = (g(h) - g(-h)) / (2 * h)
        err = np.linalg.norm(B[:, k] - fd) / np.linalg.norm(fd)
        assert err < 1e-7, (t, err)
        # the right-hand side sees no translation (areas and perimeters are invariant)
        assert np.abs(translation_modes(energy.topology.n_vertices).T @ B[:, k]).max() < \
            1e-12 * np.abs(B[:, k]).max()


@pytest.mark.parametrize("quantity", ["A", "P"])
def test_pseudo_inverse_solves_the_linearised_equilibrium(relaxed, quantity):
    """H dr = -alpha dg/dalpha projected off the translations, to 1e-10 relative, for every
    target; exactly two singular values (the translations) are cut."""
    energy, model, r, resp = relaxed
    lr = resp[quantity]
    A0, P0 = model.A0_init, model.P0_init
    C, V = energy.topology.n_cells, energy.topology.n_vertices
    H = energy.hessian(r, A0, P0).toarray()
    B = activity_rhs(energy, r, A0, P0, np.arange(C), quantity)
    T = translation_modes(V)
    Bp = B - T @ (T.T @ B)
    X = lr.displacement.reshape(C, 2 * V).T
    res = np.linalg.norm(H @ X + ALPHA * Bp, axis=0) / np.linalg.norm(ALPHA * B, axis=0)
    assert res.max() < 1e-10
    assert lr.residual.max() < 1e-10
    assert lr.n_cut == 2 and lr.n_expected == 2 and not lr.degenerate
    assert lr.n_negative == 0
    assert lr.sigma_kept_min > 1e-6 * lr.sigma_max > 1e6 * lr.sigma_cut_max


def test_displacement_has_no_net_translation(relaxed):
    _, _, _, resp = relaxed
    for lr in resp.values():
        net = np.abs(lr.displacement.mean(axis=1)).max(axis=1)          # (targets,)
        assert np.all(net < 1e-12 * lr.max_displacement)


def test_medial_contraction_shrinks_its_cell(relaxed):
    """With H >= 0, dA_t = -alpha K_A A0_t grad A^T H^+ grad A <= 0 for every target."""
    _, _, _, resp = relaxed
    assert resp["A"].n_negative == 0
    assert np.all(resp["A"].R_linear > 0)


def test_linearised_geometry_is_first_order(relaxed):
    """R and Q evaluated at r + dr differ from the first-order values by O(alpha^2): the area
    is quadratic in the positions, so halving alpha divides R - R_linear by exactly 4."""
    energy, model, r, _ = relaxed
    A0, P0 = model.A0_init, model.P0_init
    H = energy.hessian(r, A0, P0)
    pinv = pseudo_inverse(H, 1e-10, 2)
    targets = [0, 11, 30]
    out = {}
    for a in (1e-2, 5e-3):
        out[a] = linear_response(energy, r, A0, P0, targets, "A", a, pinv=pinv)
    big, small = out[1e-2], out[5e-3]
    np.testing.assert_allclose(big.R_linear, 2 * small.R_linear, rtol=1e-12)
    np.testing.assert_allclose(big.Q_linear, 2 * small.Q_linear, rtol=1e-8)
    np.testing.assert_allclose((big.R - big.R_linear) / (small.R - small.R_linear), 4.0,
                               rtol=1e-6)
    np.testing.assert_allclose((big.Q - big.Q_linear) / (small.Q - small.Q_linear), 4.0,
                               rtol=0.05)


def test_response_is_translation_invariant(relaxed):
    energy, model, r, resp = relaxed
    shifted = tissue_linear_response(energy, r + np.array([1.3, -0.7]), model.A0_init,
                                     model.P0_init, ALPHA, targets=[0, 5, 9])
    for q in "AP":
        np.testing.assert_allclose(shifted[q].R, resp[q].R[[0, 5, 9]], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(shifted[q].Q, resp[q].Q[[0, 5, 9]], rtol=1e-8, atol=1e-11)


@pytest.mark.parametrize("which", ["irregular", "regular"])
def test_j0_is_flagged_degenerate(which, request):
    """At j = 0 the generated tissue is an exact minimum (A = A0, P = P0): H = G^T K G has rank
    2C - 1, so 2V - 2C + 1 = 97 singular values are cut instead of the 2 translations. The
    linear problem still fixes the areas: dA_t = -alpha A0_t (1 - 1/C) for the medial activity
    (the other cells share the box area), none for the perimeter one."""
    tissue = request.getfixturevalue(which)
    energy, model, y = _relax(tissue, 0.5, 0.0)
    # nothing to relax: bitwise on the numpy path; the compiled kernels (the default) leave
    # forces of ~1e-16 at an exact minimum (their sums run in another order, test_kernels.py),
    # which move the vertices by ~1e-14 relative over the run
    tol = 0 if energy.kernels == "numpy" else 1e-13
    np.testing.assert_allclose(y, model.initial_state(), rtol=tol, atol=tol)
    r = y.reshape(-1, 2)
    resp = tissue_linear_response(energy, r, model.A0_init, model.P0_init, ALPHA)
    C, V = tissue.n_cells, tissue.n_vertices
    for lr in resp.values():
        assert lr.degenerate
        assert lr.n_cut == 2 * V - 2 * C + 1 == 97
        assert lr.sigma_cut_max < 1e-14 * lr.sigma_max
        assert lr.residual.max() < 1e-10               # the right-hand side is in the range
    np.testing.assert_allclose(resp["A"].R_linear, ALPHA * (1 - 1 / C), rtol=1e-11)
    assert np.abs(resp["P"].R_linear).max() < 1e-11
    # a small j lifts the degeneracy
    energy, model, y = _relax(tissue, 0.5, 0.01)
    lr = linear_response(energy, y.reshape(-1, 2), model.A0_init, model.P0_init, [0], "A")
    assert lr.n_cut == 2 and not lr.degenerate


def test_linear_answer_matches_small_alpha_dynamics(irregular):
    """Nonlinear dynamics from the relaxed state at t = 1 with a step alpha, against a control
    run (alpha = 0) from the same state: at t_final both have re-equilibrated and the response
    agrees with the first-order linear answer at the control's end state, with a relative
    difference that shrinks like alpha: |rel. difference| / alpha is 0.95 (R) and 1.8 (Q) for
    the medial activity, 9.9 (R) and 5.1 (Q) for the perimeter one, the same at alpha = 1e-2,
    1e-3 and 1e-4."""
    energy, model, y1 = _relax(irregular, 0.5, 0.1)
    A0, P0 = model.A0_init, model.P0_init
    topo = energy.topology
    opts = SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-11, atol=1e-11)
    T = 1e4
    r_eq, tr = nonlinear_response(irregular, energy, y1, 0, "A", 0.0, t_final=T, options=opts)
    assert tr.success
    assert np.abs(energy.gradient(r_eq, A0, P0)).max() < 1e-9     # re-equilibrated
    target = 0
    unit = tissue_linear_response(energy, r_eq, A0, P0, 1.0, targets=[target])
    pc = energy.corner_positions(r_eq)
    A_eq, q_eq = cell_areas(pc, topo)[target], anisotropy(pc, topo)[target]
    for q in "AP":
        rel = {}
        for a in (1e-2, 1e-3):
            r_a, tr = nonlinear_response(irregular, energy, y1, target, q, a, t_final=T,
                                         options=opts)
            assert tr.success
            pc = energy.corner_positions(r_a)
            R_nl = (A_eq - cell_areas(pc, topo)[target]) / A_eq
            Q_nl = q_eq - anisotropy(pc, topo)[target]
            R_lin, Q_lin = a * unit[q].R_linear[0], a * unit[q].Q_linear[0]
            rel[a] = (abs(R_nl - R_lin) / abs(R_lin), abs(Q_nl - Q_lin) / abs(Q_lin))
            assert rel[a][0] < 2 * a * 10, (q, a, rel[a])
            assert rel[a][1] < 2 * a * 20, (q, a, rel[a])
        for k in range(2):                   # shrinks in proportion to alpha (factor 10 here)
            ratio = rel[1e-3][k] / rel[1e-2][k]
            assert 0.05 < ratio < 0.2, (q, k, ratio)


@pytest.mark.slow   # ~18 s; quick equivalents: the dynamics/finite-difference tests of this file
def test_quick_study_writes_the_dataset(tmp_path):
    """The CI variant of the study: dataset dims, flags at j = 0, the small-alpha check, plots."""
    env = dict(os.environ)
    subprocess.run([sys.executable, str(STUDY / "run.py"), "--quick", "--out", str(tmp_path)],
                   check=True, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    path = tmp_path / "linear_response_quick.nc"
    ds = xr.open_dataset(path, engine="netcdf4").load()
    assert ds.R.dims == ("tissue", "activity", "p", "j", "cell")
    assert dict(ds.R.sizes) == {"tissue": 2, "activity": 2, "p": 3, "j": 3, "cell": 48}
    assert list(ds.tissue.values) == ["irregular", "regular"]
    assert list(ds.activity.values) == ["medial", "perimeter"]
    for name in ("Q", "R_linear", "Q_linear", "mean_R", "std_R", "mean_Q", "std_Q", "n_cut",
                 "degenerate", "point_flag", "rel_diff_R", "rel_diff_Q"):
        assert name in ds
        assert "units" in ds[name].attrs and "long_name" in ds[name].attrs
    j0 = ds.j.values == 0
    assert (ds.degenerate.values[:, :, j0] == 1).all()
    assert (ds.degenerate.values[:, :, ~j0] == 0).all()
    assert (ds.n_cut.values[:, :, j0] == 97).all()
    assert (ds.n_cut.values[:, :, ~j0] == 2).all()
    # every point is kept: R is finite everywhere, also on the degenerate row
    assert np.isfinite(ds.R.values).all()
    assert np.isfinite(ds.slope_R.values).all()
    assert (np.abs(ds.slope_R.values - 1) < 0.3).all()
    assert (ds.check_equilibrated.values == 1).all()
    subprocess.run([sys.executable, str(STUDY / "plot.py"), str(path)], check=True, cwd=ROOT,
                   env=env, capture_output=True, text=True, timeout=300)
    for name in ("maps_irregular_quick.png", "maps_regular_quick.png", "ratio_quick.png",
                 "check_quick.png", "claims_quick.md"):
        assert (tmp_path / name).stat().st_size > 0


def test_study_maps_do_not_depend_on_the_workers():
    """The study's maps on two worker processes equal those computed in this process, bitwise
    (each point is computed alone): 2 tissues x 2 p x 1 j of the quick configuration."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("linear_response_run", STUDY / "run.py")
    run = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = run                    # the workers unpickle its functions
    try:
        spec.loader.exec_module(run)
        cfg, _ = run.load_config(True)
        cfg["grid"].update(p=[0.5, 2.0], j=[0.1])
        tissues = {name: run.build_tissue(s) for name, s in cfg["tissues"].items()}
        serial, pooled = run.run_maps(tissues, cfg, jobs=1), run.run_maps(tissues, cfg, jobs=2)
    finally:
        del sys.modules[spec.name]
    assert np.isfinite(serial.R.values).all()
    for name, var in serial.data_vars.items():
        if not name.endswith("_wall"):
            np.testing.assert_array_equal(pooled[name].values, var.values, err_msg=name)
