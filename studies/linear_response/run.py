"""Linear response study (paper Sec. IV.A): maps over p-j of the linearised response to a step
activity alpha = 0.1 on every cell of 48-cell irregular and noisy-regular tissues.

    python studies/linear_response/run.py [--quick] [--out DIR] [--jobs N] [--about t1|equilibrium]

For each tissue and each (p, j) of the grid, the generated tissue is relaxed once with CVODE to
t = 1 (no activity); the Hessian there is decomposed once (SVD) and the linearised equilibrium
``dr = -alpha H^+ dg/dalpha`` is solved for every cell as target and both activities
(:func:`vertexpulse.paper.linear.tissue_linear_response`). Points where the model breaks are kept
and
flagged (``point_flag``): a degenerate equilibrium (more than the two translation modes cut: j = 0),
negative curvature at the relaxed state, a failed relaxation, a linear step that inverts a cell;
and, not a breakdown but a warning, points where the alpha = 0.1 step is beyond the linear regime
(R or Q at r + dr far from its first-order value).

The small-alpha check runs the nonlinear dynamics for a few (p, j) points and targets: from the
relaxed state at t = 1, a step activity alpha in ``[check] alpha`` and a control run without
activity, both to ``t_final`` where the tissue has re-equilibrated; the nonlinear response
(activity run against control) is compared with the first-order linear answer at the control's
end state. The beyond-linear probe runs the nonlinear dynamics at the maps' alpha = 0.1 at a few
points where that step is not small, next to the maps' and the first-order values.

The maps' rows (tissue, p) run on ``--jobs`` worker processes (default: every CPU); each point
is computed alone, so the numbers do not depend on it. Writes ``linear_response.nc``
(``linear_response_quick.nc`` with ``--quick``) in DIR (default: this folder).
``--about equilibrium`` linearises about the relaxed equilibrium instead of the paper's state at
t = 1 (relaxed to ``EQUILIBRIUM_T``; points still moving there, max |dE/dr| >=
``EQUILIBRIUM_FORCE``, are flagged as failed relaxations), runs the maps only and writes
``linear_response[_quick]_equilibrium.nc``; ``plot.py --about-equilibrium`` compares the two.

T1 transitions: on, at the package defaults, in the relaxation to t = 1 and in the nonlinear
check and probe runs (none happens before t = 1 on this grid, so the maps are on the generated
topology); off in the relaxation to the equilibrium (``--about equilibrium``: the equilibrium of
the generated topology, whose Hessian is linearised; an edge that collapses fails the point).
"""

from __future__ import annotations

import os

# The dense 192 x 192 SVD takes ~5 ms single-threaded and up to a second when OpenBLAS spreads it
# over threads that compete with other processes; set before numpy is imported.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
import tomllib  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import tomli_w  # noqa: E402
import xarray as xr  # noqa: E402

import vertexpulse  # noqa: E402
from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate  # noqa: E402
from vertexpulse import io  # noqa: E402
from vertexpulse.solve import T1Options  # noqa: E402
from vertexpulse.tissue import regular_tissue, voronoi_tissue  # noqa: E402
from vertexpulse.space import cell_areas  # noqa: E402
from vertexpulse.paper import nonlinear_response, tissue_linear_response  # noqa: E402
from vertexpulse.physics import anisotropy  # noqa: E402

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
ACTIVITIES = {"medial": "A", "perimeter": "P"}

#: Bits of ``point_flag`` (CF ``flag_masks``).
FLAGS = {"degenerate": 1, "negative_curvature": 2, "relaxation_failed": 4, "inverted_cell": 8,
         "beyond_linear": 16}


def load_config(quick: bool) -> tuple[dict, str]:
    """The configuration with the ``[quick]`` overrides applied, and its text."""
    cfg = tomllib.loads((HERE / "config.toml").read_text())
    if quick:
        q = cfg["quick"]
        cfg["grid"]["p"], cfg["grid"]["j"] = q["p"], q["j"]
        for key in ("points", "targets", "alpha"):
            cfg["check"][key] = q[key]
        cfg["probe"]["points"], cfg["probe"]["targets"] = q["probe_points"], q["probe_targets"]
    cfg.pop("quick")
    cfg["quick"] = bool(quick)
    return cfg, tomli_w.dumps(cfg)


def build_tissue(spec: dict):
    if spec["builder"] == "voronoi":
        return voronoi_tissue(spec["cells"], seed=spec["seed"])
    if spec["builder"] == "regular":
        return regular_tissue(spec["cols"], spec["rows"], noise=spec["noise"], seed=spec["seed"])
    raise ValueError(f"unknown tissue builder {spec['builder']!r}")


#: ``--about equilibrium``: relax to this time instead of ``t_relax`` and accept the state as an
#: equilibrium only when max |dE/dr| is below ``EQUILIBRIUM_FORCE`` there (the check's
#: re-equilibrated runs reach 5e-15 .. 4e-14 by t = 1e4).
EQUILIBRIUM_T = 1e4
EQUILIBRIUM_FORCE = 1e-8


def relax(tissue, p: float, j: float, cfg: dict):
    """Relax the generated tissue without activity: to ``t_relax`` (the paper's protocol, default)
    or, with ``cfg["model"]["about"] == "equilibrium"``, to ``t_equilibrium``.

    Returns
    -------
    energy, model, trajectory
    """
    energy = VertexEnergy(tissue, cfg["model"]["K_A"], p, j)
    eq = cfg["model"].get("about") == "equilibrium"
    t_relax = cfg["model"]["t_equilibrium"] if eq else cfg["model"]["t_relax"]
    model = VertexModel(tissue, energy, Protocol(t_final=t_relax))
    rc = cfg["relax"]
    # the equilibrium of the generated topology: no T1s (none happens before t = 1 on this grid,
    # so the t = 1 maps are on that topology too); an edge that collapses fails the relaxation
    traj = integrate(model, SolverOptions(method=rc["method"], linear_solver="sparse",
                                          rtol=rc["rtol"], atol=rc["atol"]), [t_relax],
                     t1=T1Options(enabled=False) if eq else None)
    return energy, model, traj


def map_point(tissue, p: float, j: float, cfg: dict) -> dict:
    """One (p, j) point of a tissue: relax, SVD, linear response of every cell, both
    activities. Returns the point's values (what :func:`run_maps` stores), with ``char`` its
    letter in the progress line."""
    lin = cfg["linear"]
    rec = {"flag": 0}
    t0 = time.perf_counter()
    energy, model, traj = relax(tissue, p, j, cfg)
    rec["relax_wall"] = time.perf_counter() - t0
    rec["message"] = traj.message
    if not traj.success:
        return {**rec, "flag": FLAGS["relaxation_failed"], "char": "F"}
    r = model.positions(traj.times[-1], traj.states[-1]).copy()
    if cfg["model"].get("about") == "equilibrium":
        force = float(np.abs(energy.evaluate(r, model.A0_init, model.P0_init).gradient).max())
        if not force < cfg["model"]["equilibrium_force"]:
            # e.g. an edge held at zero length (no T1s): not an equilibrium
            return {**rec, "message": f"no equilibrium by t = {traj.times[-1]:g}: max |dE/dr| "
                                      f"= {force:.3g}",
                    "flag": FLAGS["relaxation_failed"], "char": "F"}
    rec["positions"] = r
    t0 = time.perf_counter()
    res = tissue_linear_response(energy, r, model.A0_init, model.P0_init, lin["alpha"],
                                 lin["rcond"], quantities=tuple(ACTIVITIES.values()),
                                 shape_method=lin["shape"])
    rec["linear_wall"] = time.perf_counter() - t0
    for key in ("R", "Q", "R_linear", "Q_linear", "max_displacement", "residual", "inverted"):
        rec[key] = np.array([getattr(res[q], key) for q in ACTIVITIES.values()])
    first = res["A"]
    rec.update(n_cut=first.n_cut, n_negative=first.n_negative, area_relax=first.area_relax,
               anisotropy_relax=first.anisotropy_relax,
               **{k: getattr(first, k) for k in ("force_residual", "sigma_max",
                                                  "sigma_kept_min", "sigma_cut_max")})
    if first.degenerate:
        rec["flag"] |= FLAGS["degenerate"]
    if first.n_negative:
        rec["flag"] |= FLAGS["negative_curvature"]
    if rec["inverted"].any():
        rec["flag"] |= FLAGS["inverted_cell"]
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = [np.nanmedian(np.abs(rec[k] - rec[f"{k}_linear"]) / np.abs(rec[f"{k}_linear"]),
                            axis=-1) for k in ("R", "Q")]
    if np.any(np.asarray(dev) > lin["beyond_linear"]):
        rec["flag"] |= FLAGS["beyond_linear"]
    rec["char"] = "D" if first.degenerate else ("N" if first.n_negative else ".")
    return rec


def _map_row(args) -> list[dict]:
    """:func:`map_point` for every j of one (tissue, p)."""
    tissue, p, js, cfg = args
    return [map_point(tissue, p, j, cfg) for j in js]


def run_maps(tissues: dict, cfg: dict, jobs: int = 1) -> xr.Dataset:
    """Every (tissue, p, j) point (:func:`map_point`), the rows of the map on ``jobs`` worker
    processes (each point is computed alone, so the result does not depend on ``jobs``)."""
    ps, js = np.asarray(cfg["grid"]["p"], float), np.asarray(cfg["grid"]["j"], float)
    names = list(tissues)
    C = {tissues[n].n_cells for n in names}
    V = {tissues[n].n_vertices for n in names}
    if len(C) != 1 or len(V) != 1:
        raise ValueError("the tissues of one study must have the same numbers of cells and "
                         "vertices")
    C, V = C.pop(), V.pop()
    nt, na, npp, nj = len(names), len(ACTIVITIES), len(ps), len(js)
    lin = cfg["linear"]
    cell_shape = (nt, na, npp, nj, C)
    out = {k: np.full(cell_shape, np.nan) for k in ("R", "Q", "R_linear", "Q_linear",
                                                     "max_displacement", "residual")}
    out["inverted"] = np.zeros(cell_shape, dtype=np.int8)
    pt = (nt, npp, nj)
    n_cut = np.full(pt, -1, dtype=np.int32)
    n_neg = np.full(pt, -1, dtype=np.int32)
    flag = np.zeros(pt, dtype=np.int8)
    scal = {k: np.full(pt, np.nan) for k in ("force_residual", "sigma_max", "sigma_kept_min",
                                               "sigma_cut_max", "relax_wall", "linear_wall")}
    area_relax = np.full((nt, npp, nj, C), np.nan)
    q_relax = np.full((nt, npp, nj, C), np.nan)
    positions = np.full((nt, npp, nj, V, 2), np.nan)
    message = np.full(pt, "", dtype=object)
    tasks = [(tissues[name], p, js, cfg) for name in names for p in ps]
    pool = ProcessPoolExecutor(jobs) if jobs > 1 else None
    try:
        rows = pool.map(_map_row, tasks) if pool is not None else map(_map_row, tasks)
        for n, recs in enumerate(rows):
            it, ip = divmod(n, npp)
            for ij, rec in enumerate(recs):
                message[it, ip, ij] = rec["message"]
                flag[it, ip, ij] = rec["flag"]
                for key in ("relax_wall", "linear_wall", "force_residual", "sigma_max",
                            "sigma_kept_min", "sigma_cut_max"):
                    scal[key][it, ip, ij] = rec.get(key, np.nan)
                if "R" not in rec:
                    continue
                positions[it, ip, ij] = rec["positions"]
                for key in out:
                    out[key][it, :, ip, ij] = rec[key]
                n_cut[it, ip, ij], n_neg[it, ip, ij] = rec["n_cut"], rec["n_negative"]
                area_relax[it, ip, ij] = rec["area_relax"]
                q_relax[it, ip, ij] = rec["anisotropy_relax"]
            print(f"  {names[it]:9s} p = {ps[ip]:<7.4g} {''.join(r['char'] for r in recs)}   "
                  f"(. ok, D degenerate, N negative curvature, F relaxation failed)", flush=True)
    finally:
        if pool is not None:
            pool.shutdown()

    # statistics over the targets (population std over the cells; NaN targets left out)
    stats = {}
    with np.errstate(invalid="ignore"):
        for key in ("R", "Q"):
            x = out[key]
            valid = np.isfinite(x)
            n = valid.sum(axis=-1)
            s = np.where(valid, x, 0.0).sum(axis=-1)
            mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
            var = np.where(valid, (x - mean[..., None]) ** 2, 0.0).sum(axis=-1)
            stats[f"mean_{key}"] = mean
            stats[f"std_{key}"] = np.where(n > 0, np.sqrt(var / np.maximum(n, 1)), np.nan)
            stats[f"n_valid_{key}"] = n.astype(np.int32)

    d5 = ("tissue", "activity", "p", "j", "cell")
    d4 = ("tissue", "activity", "p", "j")
    d3 = ("tissue", "p", "j")
    cell = {"location": "face", "mesh_of_tissue": "<tissue>_mesh (face k = cell k)"}
    ds = xr.Dataset(coords={
        "tissue": ("tissue", names, {"long_name": "tissue", "units": "1"}),
        "activity": ("activity", list(ACTIVITIES), {
            "long_name": "step activity: medial (A0 of the target) or perimeter (P0)",
            "units": "1"}),
        "p": ("p", ps, {"long_name": "perimeter modulus p = K_P / (a^2 K_A)", "units": "1"}),
        "j": ("j", js, {"long_name": "line tension j = J / (a^3 K_A)", "units": "1"}),
        "cell": ("cell", np.arange(C), {"long_name": "target cell", "units": "1"}),
        "vertex": ("vertex", np.arange(V), {"long_name": "vertex", "units": "1"}),
        "spatial": ("spatial", ["x", "y"], {"long_name": "spatial component", "units": "1"}),
    })
    alpha = lin["alpha"]
    ds["R"] = (d5, out["R"], {"long_name": f"net contraction (A_relax - A)/A_relax of the target "
                              f"at r_relax + dr (alpha = {alpha:g}); used in the maps",
                              "units": "1", **cell})
    ds["Q"] = (d5, out["Q"], {"long_name": "change of anisotropy (b/a)_relax - (b/a) of the "
                              "target at r_relax + dr; used in the maps", "units": "1", **cell})
    ds["R_linear"] = (d5, out["R_linear"], {
        "long_name": "net contraction to first order, -grad A . dr / A_relax", "units": "1",
        **cell})
    ds["Q_linear"] = (d5, out["Q_linear"], {
        "long_name": "change of anisotropy to first order, -d(b/a)/d(eps) along dr",
        "units": "1", **cell})
    ds["max_displacement"] = (d5, out["max_displacement"], {
        "long_name": "largest vertex displacement component of dr", "units": "1", **cell})
    ds["residual"] = (d5, out["residual"], {
        "long_name": "|H dr + alpha P_range dg/dalpha| / |alpha dg/dalpha|", "units": "1",
        **cell})
    ds["inverted"] = (d5, out["inverted"], {
        "long_name": "some cell has non-positive area at r_relax + dr", "units": "1",
        "flag_values": np.array([0, 1], np.int8), "flag_meanings": "no yes", **cell})
    for key in ("R", "Q"):
        ds[f"mean_{key}"] = (d4, stats[f"mean_{key}"], {
            "long_name": f"mean of {key} over the target cells", "units": "1"})
        ds[f"std_{key}"] = (d4, stats[f"std_{key}"], {
            "long_name": f"standard deviation (population) of {key} over the target cells",
            "units": "1"})
        ds[f"n_valid_{key}"] = (d4, stats[f"n_valid_{key}"], {
            "long_name": f"targets with a finite {key}", "units": "1"})
    ds["n_cut"] = (d3, n_cut, {"long_name": "singular values of the Hessian cut "
                               "(below rcond * sigma_max); 2 expected (translations)",
                               "units": "1"})
    ds["n_negative"] = (d3, n_neg, {"long_name": "Hessian eigenvalues below -rcond * sigma_max "
                                    "at the relaxed state", "units": "1"})
    ds["degenerate"] = (d3, (flag & FLAGS["degenerate"]).astype(bool).astype(np.int8), {
        "long_name": "more zero modes than the 2 translations (degenerate equilibrium)",
        "units": "1", "flag_values": np.array([0, 1], np.int8), "flag_meanings": "no yes"})
    ds["point_flag"] = (d3, flag, {
        "long_name": "where the model breaks at this point (beyond_linear: for some activity "
                     "the median over the targets of |R - R_linear| / |R_linear| or of "
                     f"|Q - Q_linear| / |Q_linear| exceeds {lin['beyond_linear']:g}: the alpha "
                     "step is not small there)", "units": "1",
        "flag_masks": np.array(list(FLAGS.values()), np.int8),
        "flag_meanings": " ".join(FLAGS)})
    ds["relax_message"] = (d3, message.astype(str), {"long_name": "relaxation status message",
                                                     "units": "1"})
    longs = {"force_residual": "max |dE/dr| at the relaxed state (t = t_relax)",
             "sigma_max": "largest singular value of the Hessian",
             "sigma_kept_min": "smallest kept singular value",
             "sigma_cut_max": "largest cut singular value",
             "relax_wall": "wall time of the relaxation", "linear_wall":
             "wall time of the SVD and the linear responses (all targets, both activities)"}
    for key, val in scal.items():
        ds[key] = (d3, val, {"long_name": longs[key],
                             "units": "s" if key.endswith("wall") else "1"})
    ds["area_relax"] = (("tissue", "p", "j", "cell"), area_relax, {
        "long_name": "cell area at the relaxed state", "units": "1", **cell})
    ds["anisotropy_relax"] = (("tissue", "p", "j", "cell"), q_relax, {
        "long_name": f"cell anisotropy b/a at the relaxed state ({lin['shape']} ellipse)",
        "units": "1", **cell})
    ds["relaxed_position"] = (("tissue", "p", "j", "vertex", "spatial"), positions, {
        "long_name": "vertex positions at the relaxed state (unwrapped)", "units": "1"})
    return ds


def run_check(tissues: dict, cfg: dict) -> xr.Dataset:
    """Small-alpha check: nonlinear dynamics against the first-order linear answer."""
    ck = cfg["check"]
    lin = cfg["linear"]
    t_relax = cfg["model"]["t_relax"]
    opts = SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=ck["rtol"],
                         atol=ck["atol"])
    points, targets = ck["points"], list(ck["targets"])
    alphas = np.asarray(ck["alpha"], float)
    shape = (len(points), len(ACTIVITIES), len(targets), len(alphas))
    res = {k: np.full(shape, np.nan) for k in ("R_nonlinear", "Q_nonlinear", "R_nonlinear_raw",
                                               "Q_nonlinear_raw", "force_final")}
    ok = np.zeros(shape, dtype=np.int8)
    unit = {k: np.full(shape[:3], np.nan) for k in ("R_unit_eq", "Q_unit_eq", "R_unit_relax",
                                                    "Q_unit_relax")}
    f_ctrl = np.full(len(points), np.nan)
    f_relax = np.full(len(points), np.nan)
    ctrl_ok = np.zeros(len(points), dtype=np.int8)
    for ik, pt in enumerate(points):
        tissue = tissues[pt["tissue"]]
        energy, model, traj = relax(tissue, pt["p"], pt["j"], cfg)
        if not traj.success:
            print(f"  check {pt}: relaxation failed: {traj.message}", flush=True)
            continue
        A0, P0 = model.A0_init, model.P0_init
        topo = energy.topology
        y1 = traj.states[-1]
        r1 = model.positions(t_relax, y1).copy()
        f_relax[ik] = np.abs(energy.gradient(r1, A0, P0)).max()
        r_eq, tr_c = nonlinear_response(tissue, energy, y1, targets[0], "A", 0.0,
                                        t_relax=t_relax, t_final=ck["t_final"], options=opts)
        if r_eq is None:
            print(f"  check {pt}: control run failed: {tr_c.message}", flush=True)
            continue
        f_ctrl[ik] = np.abs(energy.gradient(r_eq, A0, P0)).max()
        ctrl_ok[ik] = int(f_ctrl[ik] < ck["equilibrium_force"])
        # first-order answers per unit alpha: at the re-equilibrated control, and at t = 1
        at_eq = tissue_linear_response(energy, r_eq, A0, P0, 1.0, lin["rcond"], targets,
                                       tuple(ACTIVITIES.values()), lin["shape"])
        at_1 = tissue_linear_response(energy, r1, A0, P0, 1.0, lin["rcond"], targets,
                                      tuple(ACTIVITIES.values()), lin["shape"])
        pc_eq = energy.corner_positions(r_eq)
        pc_1 = energy.corner_positions(r1)
        A_eq, q_eq = cell_areas(pc_eq, topo), anisotropy(pc_eq, topo, lin["shape"])
        A_1, q_1 = cell_areas(pc_1, topo), anisotropy(pc_1, topo, lin["shape"])
        for ia, q in enumerate(ACTIVITIES.values()):
            unit["R_unit_eq"][ik, ia] = at_eq[q].R_linear
            unit["Q_unit_eq"][ik, ia] = at_eq[q].Q_linear
            unit["R_unit_relax"][ik, ia] = at_1[q].R_linear
            unit["Q_unit_relax"][ik, ia] = at_1[q].Q_linear
            for it, c in enumerate(targets):
                for ial, a in enumerate(alphas):
                    r_a, tr = nonlinear_response(tissue, energy, y1, c, q, float(a),
                                                 t_relax=t_relax, t_final=ck["t_final"],
                                                 options=opts)
                    if r_a is None:
                        continue
                    pc = energy.corner_positions(r_a)
                    A_a, q_a = cell_areas(pc, topo)[c], anisotropy(pc, topo, lin["shape"])[c]
                    res["R_nonlinear"][ik, ia, it, ial] = (A_eq[c] - A_a) / A_eq[c]
                    res["Q_nonlinear"][ik, ia, it, ial] = q_eq[c] - q_a
                    res["R_nonlinear_raw"][ik, ia, it, ial] = (A_1[c] - A_a) / A_1[c]
                    res["Q_nonlinear_raw"][ik, ia, it, ial] = q_1[c] - q_a
                    kw = {"alpha_A": a} if q == "A" else {"alpha_P": a}
                    m_a = VertexModel(tissue, energy, Protocol(
                        t_final=ck["t_final"], t_relax=t_relax, target_cells=(c,), **kw))
                    A0a, P0a = m_a.constant_references(np.inf)
                    res["force_final"][ik, ia, it, ial] = np.abs(
                        energy.gradient(r_a, A0a, P0a)).max()
                    ok[ik, ia, it, ial] = 1
        rel = np.abs(res["R_nonlinear"][ik] - alphas * unit["R_unit_eq"][ik][..., None]) / \
            np.abs(alphas * unit["R_unit_eq"][ik][..., None])
        print(f"  check {pt['tissue']} p = {pt['p']:g} j = {pt['j']:g}: force at t = 1 "
              f"{f_relax[ik]:.2g}, at t_final {f_ctrl[ik]:.2g}; |R_nl - R_lin|/|R_lin| at "
              f"alpha = {alphas[0]:g}..{alphas[-1]:g}: "
              f"{np.nanmax(rel[..., 0]):.2g}..{np.nanmax(rel[..., -1]):.2g}", flush=True)
    lin_R = alphas * unit["R_unit_eq"][..., None]
    lin_Q = alphas * unit["Q_unit_eq"][..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        rel_R = np.abs(res["R_nonlinear"] - lin_R) / np.abs(lin_R)
        rel_Q = np.abs(res["Q_nonlinear"] - lin_Q) / np.abs(lin_Q)
        # slope of log(rel. difference) against log(alpha) over the asymptotic range
        sel = alphas <= ck["fit_max_alpha"] * (1 + 1e-12)
        la = np.log(alphas[sel])
        slope = {}
        for key, rel in (("R", rel_R), ("Q", rel_Q)):
            y = np.log(rel[..., sel])
            good = np.isfinite(y).all(axis=-1)
            if sel.sum() < 2:
                slope[key] = np.full(good.shape, np.nan)
                continue
            yy = np.where(good[..., None], y, 0.0)
            s = ((la - la.mean()) * (yy - yy.mean(axis=-1, keepdims=True))).sum(axis=-1) / \
                ((la - la.mean()) ** 2).sum()
            slope[key] = np.where(good, s, np.nan)
    d = ("check_point", "activity", "check_target", "check_alpha")
    d3 = d[:3]
    ds = xr.Dataset(coords={
        "check_point": ("check_point", np.arange(len(points)), {"long_name": "check point",
                                                                "units": "1"}),
        "check_target": ("check_target", np.arange(len(targets)), {
            "long_name": "index of the target in check_cell", "units": "1"}),
        "check_alpha": ("check_alpha", alphas, {"long_name": "step activity alpha of the "
                                                "nonlinear check", "units": "1"}),
    })
    ds["check_tissue"] = (("check_point",), np.array([pt["tissue"] for pt in points]),
                          {"long_name": "tissue of the check point", "units": "1"})
    ds["check_p"] = (("check_point",), np.array([pt["p"] for pt in points], float),
                     {"long_name": "p of the check point", "units": "1"})
    ds["check_j"] = (("check_point",), np.array([pt["j"] for pt in points], float),
                     {"long_name": "j of the check point", "units": "1"})
    ds["check_cell"] = (("check_target",), np.array(targets, np.int32),
                        {"long_name": "target cell of the check", "units": "1"})
    ds["check_force_relax"] = (("check_point",), f_relax, {
        "long_name": "max |dE/dr| at t = t_relax (the maps' linearisation point)", "units": "1"})
    ds["check_force_control"] = (("check_point",), f_ctrl, {
        "long_name": "max |dE/dr| of the control run at t_final", "units": "1"})
    ds["check_equilibrated"] = (("check_point",), ctrl_ok, {
        "long_name": "control run re-equilibrated (force below equilibrium_force)",
        "units": "1", "flag_values": np.array([0, 1], np.int8), "flag_meanings": "no yes"})
    longs = {
        "R_nonlinear": "net contraction of the activity run against the control at t_final "
                       "(A_ctrl - A)/A_ctrl",
        "Q_nonlinear": "change of anisotropy of the activity run against the control at t_final",
        "R_nonlinear_raw": "net contraction at t_final against the relaxed state at t_relax "
                           "(the paper's definition; includes the drift of the relaxation)",
        "Q_nonlinear_raw": "change of anisotropy at t_final against the relaxed state at t_relax",
        "force_final": "max |dE/dr| of the activity run at t_final"}
    for key, val in res.items():
        ds[key] = (d, val, {"long_name": longs[key], "units": "1"})
    ds["check_success"] = (d, ok, {"long_name": "nonlinear run reached t_final", "units": "1",
                                   "flag_values": np.array([0, 1], np.int8),
                                   "flag_meanings": "no yes"})
    ds["R_linear_eq"] = (d, lin_R, {"long_name": "first-order linear R at the re-equilibrated "
                                    "control state", "units": "1"})
    ds["Q_linear_eq"] = (d, lin_Q, {"long_name": "first-order linear Q at the re-equilibrated "
                                    "control state", "units": "1"})
    ds["R_unit_relax"] = (d3, unit["R_unit_relax"], {
        "long_name": "first-order linear R per unit alpha at t = t_relax (the maps' state)",
        "units": "1"})
    ds["Q_unit_relax"] = (d3, unit["Q_unit_relax"], {
        "long_name": "first-order linear Q per unit alpha at t = t_relax", "units": "1"})
    ds["R_unit_eq"] = (d3, unit["R_unit_eq"], {
        "long_name": "first-order linear R per unit alpha at the re-equilibrated state",
        "units": "1"})
    ds["Q_unit_eq"] = (d3, unit["Q_unit_eq"], {
        "long_name": "first-order linear Q per unit alpha at the re-equilibrated state",
        "units": "1"})
    ds["rel_diff_R"] = (d, rel_R, {"long_name": "|R_nonlinear - R_linear_eq| / |R_linear_eq|",
                                   "units": "1"})
    ds["rel_diff_Q"] = (d, rel_Q, {"long_name": "|Q_nonlinear - Q_linear_eq| / |Q_linear_eq|",
                                   "units": "1"})
    ds["slope_R"] = (d3, slope["R"], {"long_name": "slope of log rel_diff_R against log alpha "
                                      "for alpha <= fit_max_alpha (1: the difference shrinks "
                                      "like alpha)", "units": "1"})
    ds["slope_Q"] = (d3, slope["Q"], {"long_name": "slope of log rel_diff_Q against log alpha "
                                      "for alpha <= fit_max_alpha",
                                      "units": "1"})
    return ds


def run_probe(tissues: dict, cfg: dict) -> xr.Dataset:
    """Beyond-linear probe: at points where the alpha step of the maps is not small, the
    nonlinear dynamics at that same alpha (activity run against control at ``t_final``) next to
    R, Q at r + dr (the maps) and the first-order values."""
    pb = cfg["probe"]
    lin = cfg["linear"]
    t_relax = cfg["model"]["t_relax"]
    alpha = lin["alpha"]
    opts = SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=pb["rtol"],
                         atol=pb["atol"])
    points, targets = pb["points"], list(pb["targets"])
    shape = (len(points), len(ACTIVITIES), len(targets))
    keys = ("R_nonlinear", "Q_nonlinear", "R_map", "Q_map", "R_first_order", "Q_first_order",
            "max_displacement")
    res = {k: np.full(shape, np.nan) for k in keys}
    for ik, pt in enumerate(points):
        tissue = tissues[pt["tissue"]]
        energy, model, traj = relax(tissue, pt["p"], pt["j"], cfg)
        if not traj.success:
            continue
        A0, P0 = model.A0_init, model.P0_init
        topo = energy.topology
        y1 = traj.states[-1]
        r1 = model.positions(t_relax, y1).copy()
        lr = tissue_linear_response(energy, r1, A0, P0, alpha, lin["rcond"], targets,
                                    tuple(ACTIVITIES.values()), lin["shape"])
        r_c, _ = nonlinear_response(tissue, energy, y1, targets[0], "A", 0.0, t_relax=t_relax,
                                    t_final=pb["t_final"], options=opts)
        if r_c is None:
            continue
        pc = energy.corner_positions(r_c)
        A_c, q_c = cell_areas(pc, topo), anisotropy(pc, topo, lin["shape"])
        for ia, q in enumerate(ACTIVITIES.values()):
            res["R_map"][ik, ia] = lr[q].R
            res["Q_map"][ik, ia] = lr[q].Q
            res["R_first_order"][ik, ia] = lr[q].R_linear
            res["Q_first_order"][ik, ia] = lr[q].Q_linear
            res["max_displacement"][ik, ia] = lr[q].max_displacement
            for it, c in enumerate(targets):
                r_a, _ = nonlinear_response(tissue, energy, y1, c, q, alpha, t_relax=t_relax,
                                            t_final=pb["t_final"], options=opts)
                if r_a is None:
                    continue
                pa = energy.corner_positions(r_a)
                res["R_nonlinear"][ik, ia, it] = (A_c[c] - cell_areas(pa, topo)[c]) / A_c[c]
                res["Q_nonlinear"][ik, ia, it] = q_c[c] - anisotropy(pa, topo, lin["shape"])[c]
        print(f"  probe {pt['tissue']} p = {pt['p']:g} j = {pt['j']:g}: perimeter Q nonlinear "
              f"{np.round(res['Q_nonlinear'][ik, 1], 3)}, at r + dr "
              f"{np.round(res['Q_map'][ik, 1], 3)}, first order "
              f"{np.round(res['Q_first_order'][ik, 1], 3)}", flush=True)
    d = ("probe_point", "activity", "probe_target")
    ds = xr.Dataset(coords={
        "probe_point": ("probe_point", np.arange(len(points)), {"long_name": "probe point",
                                                                "units": "1"}),
        "probe_target": ("probe_target", np.arange(len(targets)), {
            "long_name": "index of the target in probe_cell", "units": "1"})})
    ds["probe_tissue"] = (("probe_point",), np.array([pt["tissue"] for pt in points]),
                          {"long_name": "tissue of the probe point", "units": "1"})
    ds["probe_p"] = (("probe_point",), np.array([pt["p"] for pt in points], float),
                     {"long_name": "p of the probe point", "units": "1"})
    ds["probe_j"] = (("probe_point",), np.array([pt["j"] for pt in points], float),
                     {"long_name": "j of the probe point", "units": "1"})
    ds["probe_cell"] = (("probe_target",), np.array(targets, np.int32),
                        {"long_name": "target cell of the probe", "units": "1"})
    longs = {
        "R_nonlinear": f"R of the nonlinear run at alpha = {alpha:g} against the control at "
                       "t_final (NaN: the run failed, e.g. an edge collapsed)",
        "Q_nonlinear": f"Q of the nonlinear run at alpha = {alpha:g} against the control",
        "R_map": "R at r_relax + dr (as in the maps)", "Q_map": "Q at r_relax + dr",
        "R_first_order": "first-order R", "Q_first_order": "first-order Q",
        "max_displacement": "largest vertex displacement component of dr"}
    for key, val in res.items():
        ds[f"probe_{key}"] = (d, val, {"long_name": longs[key], "units": "1"})
    ds.attrs["probe_t_final"] = pb["t_final"]
    return ds


def mesh_variables(name: str, tissue) -> xr.Dataset:
    """The generated tissue's UGRID mesh with every name prefixed by the tissue's name."""
    m = io.mesh_dataset(tissue)
    dims = {d: f"{name}_{d}" for d in ("vertex", "cell", "max_cell_vertices")}
    names = {v: f"{name}_{v}" for v in m.data_vars}
    m = m.rename({**names, **dims})
    mesh = m[f"{name}_mesh"]
    mesh.attrs.update(node_coordinates=f"{name}_node_x {name}_node_y",
                      face_node_connectivity=f"{name}_cell_vertices",
                      node_dimension=f"{name}_vertex", face_dimension=f"{name}_cell",
                      long_name=f"topology of the generated {name} tissue")
    m[f"{name}_prescribed"].attrs["mesh"] = f"{name}_mesh"
    return m


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grid and check (CI, < 2 min)")
    ap.add_argument("--out", type=Path, default=HERE, help="output folder")
    ap.add_argument("--jobs", type=int, default=None,
                    help="worker processes for the maps (default: every CPU)")
    ap.add_argument("--about", choices=("t1", "equilibrium"), default="t1",
                    help="linearise about the paper's relaxed state at t = t_relax (default) or "
                         f"about the equilibrium (relaxed to t = {EQUILIBRIUM_T:g}, max |dE/dr| < "
                         f"{EQUILIBRIUM_FORCE:g}); equilibrium runs the maps only and writes "
                         "*_equilibrium.nc")
    args = ap.parse_args(argv)
    cfg, cfg_text = load_config(args.quick)
    if args.about == "equilibrium":
        cfg["model"].update(about="equilibrium", t_equilibrium=EQUILIBRIUM_T,
                            equilibrium_force=EQUILIBRIUM_FORCE)
        cfg_text = tomli_w.dumps(cfg)
    wall0 = time.perf_counter()
    tissues = {name: build_tissue(spec) for name, spec in cfg["tissues"].items()}
    print(f"tissues built in {time.perf_counter() - wall0:.1f} s; maps over "
          f"{len(cfg['grid']['p'])} p x {len(cfg['grid']['j'])} j", flush=True)
    ds = run_maps(tissues, cfg, jobs=args.jobs or os.cpu_count() or 1)
    t_maps = time.perf_counter() - wall0
    if args.about == "t1":
        print(f"maps done in {t_maps:.1f} s; small-alpha check", flush=True)
        ds = ds.merge(run_check(tissues, cfg))
        print("beyond-linear probe", flush=True)
        probe = run_probe(tissues, cfg)
        ds = ds.merge(probe)
        ds.attrs.update(probe.attrs)
    for name, tissue in tissues.items():
        ds = ds.merge(mesh_variables(name, tissue))
    import sksundae

    wall = time.perf_counter() - wall0
    rc = cfg["relax"]
    ds.attrs.update({
        "title": "vertexpulse linear response study (paper Sec. IV.A)",
        "Conventions": "CF-1.10 UGRID-1.0",
        "config": cfg_text,
        "quick": int(args.quick),
        "about": args.about,
        "vertexpulse_version": vertexpulse.__version__,
        "sksundae_version": sksundae.__version__,
        "sundials_version": str(sksundae.SUNDIALS_VERSION),
        "solver": f"{rc['method']}/sparse",
        "rtol": rc["rtol"], "atol": rc["atol"],
        **{f"seed_{name}": int(spec["seed"]) for name, spec in cfg["tissues"].items()},
        "maps_use": "R and Q from the geometry evaluated at r_relax + dr (model note); "
                    "R_linear and Q_linear are the first-order values",
        "statistics": "mean and population standard deviation over the target cells with a "
                      "finite value; every point is kept, point_flag marks where the model "
                      "breaks",
        "wall_time_s": wall, "wall_time_maps_s": t_maps,
    })
    t1 = (T1Options(enabled=False) if args.about == "equilibrium" else
          {"relaxation, check and probe runs": T1Options()})
    artefacts.stamp(ds, artefacts.provenance(
        t1=t1, solver=SolverOptions(method=rc["method"], linear_solver="sparse",
                                    rtol=rc["rtol"], atol=rc["atol"]),
        linearisation="SVD pseudo-inverse of the Hessian (config [model])"))
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "linear_response_quick" if args.quick else "linear_response"
    if args.about == "equilibrium":
        stem += "_equilibrium"
    path = io.write_dataset(ds, args.out / f"{stem}.nc")
    print(f"wrote {path} in {wall:.1f} s", flush=True)
    return path


if __name__ == "__main__":
    main()
