"""Single-cell study: the isolated active hexagon deformed by the four affine modes (paper
Sec. III), minimised over (p, j) for medial and perimeter activity.

    python studies/single_cell/run.py [--quick] [--out DIR] [--jobs N] [--minimiser M]

For every activity and (p, j) of the grid in ``config.toml``, ``e(v1, v2, v4)`` (rotation gauge
fixed, ``v3 = 0``) is minimised from several starts (:func:`vertexpulse.paper.single_cell.minimise`)
and compared with the closed-form minimum
(:func:`vertexpulse.paper.single_cell.closed_form_minimum`). ``--minimiser compiled`` (the
default) runs scipy's trust-exact ported and compiled (:mod:`vertexpulse.paper.trust_exact`),
``--minimiser scipy`` scipy's own (the reference; ~6x slower for the whole map).
Writes ``single_cell.nc`` to ``--out`` (default: this folder; ``quick/`` with ``--quick``) with
variables over (activity, p, j), plus the README's (p, j) points, the orientation profiles of
one anisotropic minimum and a gauge demonstration (minimisation over all four modes).

T1 transitions: not applicable (an isolated hexagon has no three-fold vertex, so no edge can
swap; and nothing is integrated in time here: the minima are found by minimisation).
"""

from __future__ import annotations

import argparse
import os
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import xarray as xr

import vertexpulse
from vertexpulse import io
from vertexpulse.paper import (
    SingleCell,
    anisotropic_branch,
    closed_form_minimum,
    MINIMISERS,
    isotropic_branch,
    load_minimiser,
    minimise,
    minimise_all_modes,
    orientation_scan,
    polar_gauge,
)

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
KINDS = ("isotropic", "anisotropic", "collapsed")

#: name -> (units, long_name) of every per-point variable.
FIELDS = {
    "v1": ("1", "deviatoric amplitude v1 (gauge-fixed; in the anisotropic region one member "
                "of an orientation-degenerate family)"),
    "v2": ("1", "pure-shear amplitude v2 (gauge-fixed; in the anisotropic region one member "
                "of an orientation-degenerate family)"),
    "v3": ("1", "rotation amplitude v3 (a gauge, fixed to 0: symmetric I + U)"),
    "v4": ("1", "contraction amplitude v4 = 1 - (sigma1 + sigma2) / 2"),
    "s": ("1", "size of the deviatoric + shear part sqrt(v1^2 + v2^2)"),
    "lam": ("1", "mean stretch 1 - v4"),
    "sigma1": ("1", "major principal stretch"),
    "sigma2": ("1", "minor principal stretch"),
    "phi": ("rad", "orientation of the major stretch found (arbitrary where degenerate)"),
    "R": ("1", "net contraction (A_before - A_after) / A_before"),
    "Q": ("1", "anisotropy b/a of the fitted ellipse after the deformation"),
    "Q_c": ("1", "change of anisotropy (b/a)_before - (b/a)_after"),
    "e": ("1", "minimum of e = dE / (K_A A_ref^2 / 2) (the collapse infimum where collapsed)"),
    "e_local": ("1", "lowest e reached by the minimiser"),
    "anisotropic": ("1", "s > s_tol"),
    "orientation_degenerate": ("1", "relaxed orientation profile flat to orientation_tol"),
    "collapsed": ("1", "the cell collapses (det F -> 0 is below every minimum found)"),
    "n_converged": ("1", "starts that reached the lowest energy (to 1e-9)"),
    "orientation_variation_fixed": ("1", "max - min of e over the orientation at the minimum's "
                                         "principal stretches"),
    "orientation_preferred_fixed": ("rad", "argmin over the orientation (mod pi/3) of e at the "
                                           "minimum's principal stretches"),
    "orientation_variation_relaxed": ("1", "max - min over the orientation of e minimised over "
                                           "the principal stretches"),
    "Q_family_min": ("1", "smallest b/a over the degenerate family of minima"),
    "Q_family_max": ("1", "largest b/a over the degenerate family of minima"),
    "v4_family_min": ("1", "smallest v4 over the degenerate family of minima"),
    "v4_family_max": ("1", "largest v4 over the degenerate family of minima"),
    "s_family_min": ("1", "smallest s over the degenerate family of minima"),
    "s_family_max": ("1", "largest s over the degenerate family of minima"),
    "kind_closed": ("1", "closed-form kind of the global minimum"),
    "e_closed": ("1", "closed-form minimum of e"),
    "lambda_iso": ("1", "closed-form isotropic branch: root of 9 l^3 + (24 p - 9 beta) l + "
                        "4 (j - 6 p gamma) = 0"),
    "e_iso": ("1", "closed-form e on the isotropic branch"),
    "e_dev": ("1", "second variation of e along U1 (and U2) on the isotropic branch, "
                   "-6 (lambda^2 - beta)"),
    "R_closed": ("1", "closed-form net contraction (1 - lambda^2 isotropic, alpha_A anisotropic)"),
    "sigma1_closed": ("1", "closed-form major stretch at the minimiser's orientation"),
}
INT_FIELDS = ("anisotropic", "orientation_degenerate", "collapsed", "n_converged", "kind_closed")


def point_record(cell: SingleCell, mopts: dict, minimiser: str = "compiled") -> dict:
    """Every per-point field for one cell (see FIELDS)."""
    m = minimise(cell, gtol=mopts["gtol"], s_tol=mopts["s_tol"],
                 orientation_tol=mopts["orientation_tol"], scan=False, minimiser=minimiser)
    cf = closed_form_minimum(cell)
    nan = np.nan
    rec = dict.fromkeys(FIELDS, nan)
    rec.update(v1=m.v[0], v2=m.v[1], v3=m.v[2], v4=m.v[3], s=m.s, lam=m.lam, sigma1=m.sigma1,
               sigma2=m.sigma2, phi=m.phi, R=m.R, Q=m.Q_after, Q_c=m.Q_c, e=m.energy,
               e_local=m.energy, anisotropic=int(m.anisotropic), orientation_degenerate=0,
               collapsed=int(m.collapsed), n_converged=m.n_converged,
               kind_closed=KINDS.index(cf.kind), e_closed=cf.energy, lambda_iso=cf.isotropic.lam,
               e_iso=cf.isotropic.energy, e_dev=cf.isotropic.second_variation)
    if cf.kind == "isotropic":
        rec["R_closed"] = 1.0 - cf.isotropic.lam ** 2
    elif cf.kind == "anisotropic":
        rec["R_closed"] = cell.alpha_A
        if m.anisotropic:
            rec["sigma1_closed"] = float(anisotropic_branch(cell, [m.phi]).sigma1[0])
    else:
        rec["R_closed"] = 1.0
    if m.anisotropic and not m.collapsed:
        sc = orientation_scan(cell, m.sigma1, m.sigma2, n_fixed=mopts["n_fixed"],
                              n_relaxed=mopts["n_relaxed"], minimiser=minimiser)
        q = sc.relaxed_Q
        v4 = 1.0 - 0.5 * (sc.relaxed_sigma1 + sc.relaxed_sigma2)
        s = 0.5 * np.abs(sc.relaxed_sigma1 - sc.relaxed_sigma2)
        rec.update(orientation_variation_fixed=sc.fixed_variation,
                   orientation_preferred_fixed=sc.fixed_preferred,
                   orientation_variation_relaxed=sc.relaxed_variation,
                   orientation_degenerate=int(sc.relaxed_variation < mopts["orientation_tol"]),
                   Q_family_min=q.min(), Q_family_max=q.max(), v4_family_min=v4.min(),
                   v4_family_max=v4.max(), s_family_min=s.min(), s_family_max=s.max())
    if m.collapsed:                       # the global minimum is the collapsed cell
        for k in ("v1", "v2", "v3", "s", "sigma1", "sigma2", "phi", "Q", "Q_c"):
            rec[k] = nan
        rec.update(v4=1.0, lam=0.0, R=1.0, e=m.collapse_energy, anisotropic=0)
    return rec


def _row(args):
    """All j of one (activity, p)."""
    p, js, alpha_A, alpha_P, mopts, minimiser = args
    return [point_record(SingleCell(p, j, alpha_A, alpha_P), mopts, minimiser) for j in js]


def _dataset(records, dims, coords):
    """Stack records (nested lists matching dims) into variables."""
    arr = np.array(records, dtype=object)
    out = {}
    for k, (units, name) in FIELDS.items():
        vals = np.vectorize(lambda r, k=k: r[k], otypes=[float])(arr)
        if k in INT_FIELDS:
            vals = vals.astype(np.int8)
        out[k] = xr.Variable(dims, vals, attrs=dict(units=units, long_name=name))
    ds = xr.Dataset(out, coords=coords)
    ds["kind_closed"].attrs.update(flag_values=np.arange(3, dtype=np.int8),
                                   flag_meanings=" ".join(KINDS))
    return ds


def gauge_demo(cell: SingleCell, n: int, spread: float, seed: int,
               minimiser: str = "compiled") -> dict:
    """Minimise over all four modes from random starts around the undeformed cell."""
    rng = np.random.default_rng(seed)
    v_raw, v_fix, theta, e = [], [], [], []
    for _ in range(n):
        x0 = spread * rng.uniform(-1, 1, 4)
        v = minimise_all_modes(cell, x0, minimiser=minimiser)
        vs, th = polar_gauge(v)
        v_raw.append(v)
        v_fix.append(vs)
        theta.append(th)
        e.append(float(cell.energy(v)))
    return dict(v=np.array(v_raw), v_fixed=np.array(v_fix), theta=np.array(theta),
                e=np.array(e), e_fixed=np.array([float(cell.energy(x)) for x in v_fix]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarse grid (CI; under a minute)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default: this folder, or quick/ with --quick)")
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (default: CPUs)")
    ap.add_argument("--minimiser", choices=MINIMISERS, default="compiled",
                    help="trust-exact compiled (default) or scipy's own (the reference)")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    text = (HERE / "config.toml").read_text()
    cfg = tomllib.loads(text)
    grid, mopts = dict(cfg["grid"]), dict(cfg["minimiser"])
    points = dict(cfg["points"])
    if args.quick:
        q = cfg["quick"]
        grid.update(n_p=q["n_p"], n_j=q["n_j"])
        mopts.update(n_relaxed=q["n_relaxed"])
        points.update(p=q["points_p"], j=q["points_j"])
    out = args.out or (HERE / "quick" if args.quick else HERE)
    acts = cfg["activity"]
    names = list(acts)
    alpha_A = np.array([acts[a]["alpha_A"] for a in names])
    alpha_P = np.array([acts[a]["alpha_P"] for a in names])
    ps = np.geomspace(grid["p_min"], grid["p_max"], grid["n_p"])
    js = np.linspace(grid["j_min"], grid["j_max"], grid["n_j"])

    minimiser = load_minimiser(args.minimiser)      # before the pool forks: workers inherit it
    tasks = [(p, js, aA, aP, mopts, minimiser) for aA, aP in zip(alpha_A, alpha_P) for p in ps]
    tasks += [(p, points["j"], aA, aP, mopts, minimiser) for aA, aP in zip(alpha_A, alpha_P)
              for p in points["p"]]
    jobs = args.jobs or os.cpu_count() or 1
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            rows = list(pool.map(_row, tasks, chunksize=max(1, len(tasks) // (4 * jobs))))
    else:
        rows = [_row(t) for t in tasks]
    n_grid = len(names) * len(ps)
    grid_rows = np.array(rows[:n_grid], dtype=object).reshape(len(names), len(ps), len(js))
    point_rows = np.array(rows[n_grid:], dtype=object).reshape(
        len(names), len(points["p"]), len(points["j"]))
    act_coords = dict(activity=("activity", names),
                      alpha_A=("activity", alpha_A, dict(units="1", long_name="medial activity")),
                      alpha_P=("activity", alpha_P, dict(units="1",
                                                         long_name="perimeter activity")))
    ds = _dataset(grid_rows.tolist(), ("activity", "p", "j"),
                  dict(act_coords, p=("p", ps, dict(units="1", long_name="p = K_P/(a^2 K_A)")),
                       j=("j", js, dict(units="1", long_name="j = J/(a^3 K_A)"))))
    pts = _dataset(point_rows.tolist(), ("activity", "point_p", "point_j"),
                   dict(point_p=("point_p", np.array(points["p"], float),
                                 dict(units="1", long_name="p of the tabulated points")),
                        point_j=("point_j", np.array(points["j"], float),
                                 dict(units="1", long_name="j of the tabulated points"))))
    for k in pts.data_vars:
        ds[f"point_{k}"] = pts[k]
    ds = ds.assign_coords(point_p=pts.point_p, point_j=pts.point_j)
    # closed-form threshold and the passive baseline (J alone contracts the cell)
    ds["j_c"] = xr.Variable(("activity", "p"), 6 * ps[None, :] * ((1 - alpha_P[:, None])
                                                                   - np.sqrt(1 - alpha_A[:, None])),
                            attrs=dict(units="1", long_name="closed-form threshold j_c = 6 p "
                                       "((1 - alpha_P) - sqrt(1 - alpha_A)); anisotropic for "
                                       "j < j_c"))
    lam_pass = np.array([[isotropic_branch(SingleCell(p, j)).lam for j in js] for p in ps])
    ds["lambda_passive"] = xr.Variable(("p", "j"), lam_pass, attrs=dict(
        units="1", long_name="isotropic stretch without activity (J alone)"))
    ds["R_passive"] = xr.Variable(("p", "j"), 1 - lam_pass ** 2, attrs=dict(
        units="1", long_name="net contraction without activity (J alone)"))
    # orientation profiles of one anisotropic minimum (medial)
    ex = cfg["orientation_example"]
    cell = SingleCell(ex["p"], ex["j"], alpha_A[0], alpha_P[0])
    m = minimise(cell, gtol=mopts["gtol"], s_tol=mopts["s_tol"],
                 orientation_tol=mopts["orientation_tol"], scan=False, minimiser=minimiser)
    if m.anisotropic:
        sc = orientation_scan(cell, m.sigma1, m.sigma2, n_fixed=mopts["n_fixed"], n_relaxed=25,
                              minimiser=minimiser)
        fam = anisotropic_branch(cell, sc.phi_relaxed)
        ds = ds.assign_coords(phi_fixed=("phi_fixed", sc.phi_fixed, dict(units="rad")),
                              phi_relaxed=("phi_relaxed", sc.phi_relaxed, dict(units="rad")))
        for name, dim, val, ln in (
                ("example_fixed_energy", "phi_fixed", sc.fixed_energy,
                 "e at the minimum's principal stretches, rotated"),
                ("example_relaxed_energy", "phi_relaxed", sc.relaxed_energy,
                 "e minimised over the principal stretches at fixed orientation"),
                ("example_relaxed_sigma1", "phi_relaxed", sc.relaxed_sigma1, "relaxed sigma1"),
                ("example_relaxed_sigma2", "phi_relaxed", sc.relaxed_sigma2, "relaxed sigma2"),
                ("example_closed_sigma1", "phi_relaxed", fam.sigma1,
                 "closed-form sigma1 of the degenerate family"),
                ("example_closed_sigma2", "phi_relaxed", fam.sigma2,
                 "closed-form sigma2 of the degenerate family")):
            ds[name] = xr.Variable((dim,), val, attrs=dict(units="1", long_name=ln))
        ds.attrs.update(example_p=ex["p"], example_j=ex["j"], example_sigma1=m.sigma1,
                        example_sigma2=m.sigma2, example_phi=m.phi,
                        example_closed_energy=fam.energy)
    # gauge demonstration
    gd = cfg["gauge_demo"]
    demos = [gauge_demo(SingleCell(gd["p"], gd["j"], aA, aP), gd["n_starts"], gd["spread"],
                        gd["seed"], minimiser) for aA, aP in zip(alpha_A, alpha_P)]
    ds = ds.assign_coords(mode=("mode", ["deviatoric", "shear", "rotation", "contraction"]))
    for key, dims, ln in (("v", ("activity", "gauge_trial", "mode"),
                           "amplitudes minimised over all four modes (v3 free)"),
                          ("v_fixed", ("activity", "gauge_trial", "mode"),
                           "the same, gauge-fixed by the right polar decomposition"),
                          ("theta", ("activity", "gauge_trial"), "rotation angle removed"),
                          ("e", ("activity", "gauge_trial"), "e of the all-mode minimum"),
                          ("e_fixed", ("activity", "gauge_trial"), "e of its gauge-fixed form")):
        ds[f"gauge_{key}"] = xr.Variable(dims, np.array([d[key] for d in demos]), attrs=dict(
            units="rad" if key == "theta" else "1", long_name=ln))
    ds.attrs.update(gauge_p=gd["p"], gauge_j=gd["j"])
    wall = time.perf_counter() - t_start
    ds.attrs.update(title="vertexpulse single-cell study (paper Sec. III)", config=text,
                    quick=int(args.quick), package_version=vertexpulse.__version__,
                    wall_seconds=wall, jobs=jobs,
                    energy_convention="e = [E(F) - E(I)] / (K_A A_ref^2 / 2), both with the "
                    "active references A0 = (1 - alpha_A) A_ref, P0 = (1 - alpha_P) P_ref; "
                    "J counts each of the six edges once")
    artefacts.stamp(ds, artefacts.provenance(
        t1=artefacts.T1_NONE, solver="no time integration: e(v1, v2, v4) minimised "
        f"(trust-exact to gtol {mopts['gtol']:g}, then Newton; minimiser {minimiser}: "
        f"{'scipy.optimize.minimize' if minimiser == 'scipy' else 'vertexpulse.paper.trust_exact'}"
        f"), {jobs} processes"))
    out.mkdir(parents=True, exist_ok=True)
    path = io.write_dataset(ds, out / "single_cell.nc")
    n_an = int(ds.anisotropic.sum())
    print(f"{ds.sizes['activity']} x {ds.sizes['p']} x {ds.sizes['j']} points in {wall:.1f} s "
          f"({jobs} jobs); anisotropic minima: {n_an}; wrote {path}")
    return path


if __name__ == "__main__":
    main()
