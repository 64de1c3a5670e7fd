"""Drift control on the sphere: constraint drift and trajectory error against time and cost.

    python studies/sphere/run.py [--quick] [--out DIR]

A synthetic spherical cap (``config.toml``: about 180 cells over a bit more than a hemisphere of
radius 5, pulses on four cells, plasticity and expansion on every cell) is integrated by four
ways of holding the free vertices on ``|r| = R``:

* ``ida-stabilise``: IDA/sparse on the index-1 DAE with Baumgarte stabilisation (rate gamma);
* ``ida-project``: IDA/sparse on the plain velocity-level DAE, projection at segment restarts;
* ``cvode-bdf``, ``cvode-adams``: CVODE (GMRES, difference-quotient products) on the constrained
  ODE, projection at segment restarts and outputs;
* ``euler``: explicit Euler with radial projection after every step (the paper's scheme);

over a ladder of tolerances (rtol = atol) or Euler steps, plus a sweep of gamma for IDA
"stabilise" at fixed tolerances. The reference is IDA "project" at rtol = 1e-11, cross-checked
by CVODE BDF at the same tolerance. Every run records wall time, counters, the largest drift
``| |r| - R | / R`` of an accepted step before any projection (``Trajectory.max_drift``), the
drift of the output positions, and the largest position error against the reference, also as
functions of time. Results go to ``results.nc`` (``results_quick.nc`` with ``--quick``); charts
and tables come from ``plot.py``.
"""

from __future__ import annotations

import argparse
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse import io
from vertexpulse.physics import Protocol, Pulse
from vertexpulse.solve import integrate
from vertexpulse.solve import SolverOptions, T1Options
from vertexpulse.physics import VertexEnergy
from vertexpulse.space import sphere_geometry
from vertexpulse.tissue import spherical_cap_tissue
from vertexpulse.model import VertexModel

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
#: T1 transitions: the package defaults (none happens on this cap: n_t1 is recorded per run).
T1 = T1Options()
METHODS = ("ida-stabilise", "ida-project", "cvode-bdf", "cvode-adams", "euler")


def build_model(cfg, quick):
    tc, pc = dict(cfg["tissue"]), dict(cfg["protocol"])
    if quick:
        q = cfg["quick"]
        tc.update(cells=q["cells"], radius=q["radius"], cap_angle=q["cap_angle"])
        pc.update(t_final=q["t_final"], n_outputs=q["n_outputs"])
    tissue = spherical_cap_tissue(tc["cells"], radius=tc["radius"], cap_angle=tc["cap_angle"],
                                  seed=tc["seed"])
    g = sphere_geometry(tissue.corner_positions(), tissue.topology)
    # cells ranked by the angle of their centroid from the cap's axis (+z)
    c = g.centroid / np.linalg.norm(g.centroid, axis=1)[:, None]
    rank = np.argsort(-c[:, 2], kind="stable")
    pulses = tuple(Pulse(int(rank[min(k, len(rank) - 1)]), q, t0, d, a, f)
                   for k, q, t0, d, a, f in pc["pulses"] if t0 < pc["t_final"])
    protocol = Protocol(t_final=pc["t_final"], nu_A=pc["nu_A"], nu_P=pc["nu_P"], m_A=pc["m_A"],
                        m_P=pc["m_P"], pulses=pulses)
    en = cfg["energy"]
    energy = VertexEnergy(tissue, K_A=en["K_A"], K_P=en["K_P"], J=en["J"])
    model = VertexModel(tissue, energy, protocol)          # on the sphere: constrained
    outs = np.linspace(0.0, pc["t_final"], pc["n_outputs"])
    info = dict(n_cells=len(g.area), n_free=len(tissue.free),
                n_prescribed=len(tissue.prescribed), radius=tc["radius"],
                mean_cell_size=float(np.sqrt(g.area.mean())),
                pulse_cells=np.array([p.cell for p in pulses]))
    return model, outs, info


def options(method, setting, gamma, max_steps):
    if method == "scipy-dop853":
        return SolverOptions(method=method, rtol=setting, atol=setting, constraint="project",
                             max_steps=max_steps)
    if method == "euler":
        return SolverOptions(method="euler", dt=setting)      # fixed cost: no step bound
    if method.startswith("ida"):
        return SolverOptions(method="ida", linear_solver="sparse", rtol=setting, atol=setting,
                             constraint=method.split("-")[1], stabilisation=gamma,
                             max_steps=max_steps)
    return SolverOptions(method=method, linear_solver="gmres", jtimes="dq", rtol=setting,
                         atol=setting, constraint="project", max_steps=max_steps)


def run_once(model, opt, outs, repeats):
    """Best-of-``repeats`` wall time (stops repeating once a run takes over 2 s); returns the last
    trajectory, its step log (time and drift before any projection of every accepted step, from
    the driver's ``on_step`` hook; one float pair per step) and the best wall time."""
    best, traj = np.inf, None
    for _ in range(repeats):
        step_log = []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            t0 = time.perf_counter()
            traj = integrate(model, opt, outs, t1=T1,
                             on_step=lambda s: step_log.append((float(s.t), s.drift)))
            wall = time.perf_counter() - t0
        best = min(best, wall)
        if best > 2.0 or traj.status != "success":
            break
    log = np.array(step_log, dtype=float).reshape(-1, 2)
    return traj, log, best, "; ".join(str(w.message) for w in caught)


def measure(model, traj, log, wall, outs, ref_pos, free):
    """Scalars and time series of one run (NaN where a failed run has no output)."""
    T = len(outs)
    pos = np.full((T,) + ref_pos.shape[1:], np.nan)
    for k, t in enumerate(traj.times):
        j = np.flatnonzero(np.isclose(outs, t, rtol=0, atol=1e-12))
        if j.size:
            pos[j[0]] = traj.positions[k]
    rad = np.linalg.norm(pos[:, free], axis=2)
    R = model.constraint.radius
    drift_out = np.max(np.abs(rad - R), axis=1) / R
    err = np.max(np.abs(pos - ref_pos), axis=(1, 2))
    # largest pre-projection step drift in each output interval (t_{k-1}, t_k]
    drift_step = np.full(T, np.nan)
    if len(log):
        idx = np.searchsorted(outs, log[:, 0] - 1e-12, side="left")
        for k in range(T):
            d = log[idx == k, 1]
            if d.size:
                drift_step[k] = d.max()
    ok = traj.status == "success"
    c = traj.counters
    return dict(
        scalars=dict(status=traj.status, message=traj.message, wall=wall,
                     steps=c["steps"], rhs_evals=c["rhs_evals"], jac_evals=c["jac_evals"],
                     max_drift=traj.max_drift,
                     drift_out=np.nanmax(drift_out) if ok else np.nan,
                     err=np.nanmax(err) if ok else np.nan,
                     t_reached=float(traj.times[-1]) if len(traj.times) else 0.0,
                     n_t1=len(traj.t1_events)),
        series=dict(drift_out_t=drift_out, err_t=err, drift_step_t=drift_step))


SCALAR_UNITS = {"n_t1": "1", "wall": "s", "steps": "1", "rhs_evals": "1", "jac_evals": "1",
                "max_drift": "1", "drift_out": "1", "err": "length", "t_reached": "time"}
LONG = {"wall": "wall time (best of repeats)", "steps": "accepted internal steps",
        "rhs_evals": "right-hand side / residual evaluations (difference quotients included)",
        "jac_evals": "Jacobian (iteration matrix) evaluations",
        "max_drift": "max | |r| - R | / R over accepted steps, before projection",
        "drift_out": "max | |r| - R | / R over the output positions",
        "err": "max |r - r_ref| over outputs, vertices and coordinates",
        "t_reached": "last time reached", "status": "success or failed",
        "n_t1": "T1 transitions made (package defaults l_T1 0.01, l_new 0.015)",
        "message": "driver message",
        "drift_out_t": "max | |r| - R | / R of the output positions at each output time",
        "err_t": "max |r - r_ref| at each output time",
        "drift_step_t": "max pre-projection drift of the accepted steps in (t_{k-1}, t_k]"}


def to_arrays(records, shape, dims, time_dim):
    """records: dict index-tuple -> measure(); returns data variables."""
    data = {}
    first = next(iter(records.values()))
    for k, v in first["scalars"].items():
        str_valued = isinstance(v, str)
        a = np.full(shape, "" if str_valued else np.nan, dtype=object if str_valued else float)
        for idx, r in records.items():
            a[idx] = r["scalars"][k]
        if str_valued:
            a = a.astype(str)
        data[k] = (dims, a, {"long_name": LONG[k], "units": SCALAR_UNITS.get(k, "")})
    for k in first["series"]:
        a = np.full(shape + (len(time_dim),), np.nan)
        for idx, r in records.items():
            a[idx] = r["series"][k]
        data[k] = (dims + ("time",), a, {"long_name": LONG[k],
                                         "units": "length" if k == "err_t" else "1"})
    return data


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small cap, few settings (CI, < 60 s)")
    ap.add_argument("--out", type=Path, default=HERE, help="output folder")
    args = ap.parse_args(argv)
    cfg_text = (HERE / "config.toml").read_text()
    cfg = tomllib.loads(cfg_text)
    meth = dict(cfg["methods"])
    sweep = dict(cfg["gamma_sweep"])
    rtol_ref = cfg["reference"]["rtol"]
    checks = cfg["reference"]["checks"]
    if args.quick:
        q = cfg["quick"]
        meth.update(rtol=q["rtol"], euler_dt=q["euler_dt"], repeats=q["repeats"])
        sweep.update(gamma=q["gamma"], rtol=q["gamma_rtol"])
        rtol_ref = q["reference_rtol"]
        checks = q["reference_checks"]
    t_start = time.perf_counter()
    model, outs, info = build_model(cfg, args.quick)
    free = model.tissue.free
    print(f"cap: {info['n_cells']} cells, {info['n_free']} free and {info['n_prescribed']} "
          f"prescribed vertices, R = {info['radius']}, mean cell size "
          f"{info['mean_cell_size']:.3f}; pulses on cells {info['pulse_cells'].tolist()}",
          flush=True)

    # ---- reference and its cross-checks
    ref_opt = options("ida-project", rtol_ref, 0.0, 10 ** 7)
    ref, _, ref_wall, _ = run_once(model, ref_opt, outs, 1)
    if ref.status != "success":
        raise SystemExit(f"reference failed: {ref.message}")
    ref_pos = ref.positions
    print(f"reference IDA/project rtol {rtol_ref:g}: {ref_wall:.2f} s, {ref.counters['steps']} "
          f"steps, drift {ref.max_drift:.1e}", flush=True)
    chk_rows = []
    for cm, crt in checks:
        chk, _, cwall, _ = run_once(model, options(cm, crt, 0.0, 10 ** 7), outs, 1)
        diff = (np.max(np.abs(chk.positions - ref_pos), axis=(1, 2))
                if chk.status == "success" else np.full(len(outs), np.nan))
        chk_rows.append(dict(method=cm, rtol=crt, wall=cwall, steps=chk.counters["steps"],
                             max_drift=chk.max_drift, status=chk.status, diff_t=diff))
        print(f"  check {cm} rtol {crt:g}: {cwall:.2f} s, {chk.counters['steps']} steps, "
              f"differs by {np.nanmax(diff):.2e} ({chk.status})", flush=True)

    # ---- ladders
    n_set = max(len(meth["rtol"]), len(meth["euler_dt"]))
    setting_value = np.full((len(METHODS), n_set), np.nan)
    records = {}
    for i, method in enumerate(METHODS):
        ladder = meth["euler_dt"] if method == "euler" else meth["rtol"]
        for j, s in enumerate(ladder):
            setting_value[i, j] = s
            opt = options(method, s, meth["gamma"], meth["max_steps"])
            traj, log, wall, warned = run_once(model, opt, outs, meth["repeats"])
            r = measure(model, traj, log, wall, outs, ref_pos, free)
            records[(i, j)] = r
            sc = r["scalars"]
            print(f"  {method:14s} {s:7.0e} {wall:7.3f} s {sc['steps']:6d} steps "
                  f"{sc['rhs_evals']:7d} rhs  drift {sc['max_drift']:.1e} / out "
                  f"{sc['drift_out']:.1e}  err {sc['err']:.2e}  {traj.status}"
                  + (f" ({traj.message})" if traj.status != "success" else "")
                  + (f" [warned: {warned}]" if warned else ""), flush=True)
    data = to_arrays(records, (len(METHODS), n_set), ("method", "setting"), outs)

    # ---- gamma sweep (IDA stabilise)
    grec = {}
    for i, rt in enumerate(sweep["rtol"]):
        for j, gam in enumerate(sweep["gamma"]):
            opt = options("ida-stabilise", rt, gam, sweep["max_steps"])
            traj, log, wall, _ = run_once(model, opt, outs, meth["repeats"])
            r = measure(model, traj, log, wall, outs, ref_pos, free)
            grec[(i, j)] = r
            sc = r["scalars"]
            print(f"  gamma {gam:7g} rtol {rt:7.0e} {wall:7.3f} s {sc['steps']:6d} steps "
                  f"drift {sc['max_drift']:.1e} / out {sc['drift_out']:.1e}  err "
                  f"{sc['err']:.2e}  {traj.status} (t = {sc['t_reached']:.3g})"
                  + (f" ({traj.message})" if traj.status != "success" else ""), flush=True)
    gdata = to_arrays(grec, (len(sweep["rtol"]), len(sweep["gamma"])), ("gamma_rtol", "gamma"),
                      outs)

    ds = xr.Dataset(
        data,
        coords={"method": list(METHODS), "setting": np.arange(n_set), "time": outs,
                "gamma": np.asarray(sweep["gamma"], float),
                "gamma_rtol": np.asarray(sweep["rtol"], float)},
        attrs={"title": "vertexpulse sphere drift-control study", "config": cfg_text,
               "quick": int(args.quick), "reference": ref_opt.label + " constraint=project",
               "reference_rtol": rtol_ref, "ladder_gamma": meth["gamma"],
               "max_steps": meth["max_steps"],
               **{k: v for k, v in info.items() if k != "pulse_cells"},
               "pulse_cells": info["pulse_cells"].astype(np.int64)})
    ds["setting_value"] = (("method", "setting"), setting_value,
                           {"long_name": "rtol = atol, or Euler dt (NaN: no run)"})
    ds["setting_kind"] = (("method",), np.array(["dt" if m == "euler" else "rtol"
                                                 for m in METHODS]))
    for k, v in gdata.items():
        ds[f"gamma_{k}"] = v
    ds = ds.assign_coords(check=np.arange(len(chk_rows)))
    ds["check_method"] = (("check",), np.array([c["method"] for c in chk_rows]))
    for k in ("rtol", "wall", "steps", "max_drift"):
        ds[f"check_{k}"] = (("check",), np.array([float(c[k]) for c in chk_rows]))
    ds["check_status"] = (("check",), np.array([c["status"] for c in chk_rows]))
    ds["check_diff_t"] = (("check", "time"), np.array([c["diff_t"] for c in chk_rows]), {
        "long_name": "max |r_check - r_ref| at each output time", "units": "length"})
    ds["reference_drift_out_t"] = (("time",), np.max(np.abs(np.linalg.norm(
        ref_pos[:, free], axis=2) - model.constraint.radius), axis=1) / model.constraint.radius)
    ds.attrs["gamma_max_steps"] = sweep["max_steps"]
    ds.attrs.update(reference_wall=ref_wall, reference_steps=ref.counters["steps"],
                    reference_rhs_evals=ref.counters["rhs_evals"],
                    reference_max_drift=ref.max_drift, total_wall=time.perf_counter() - t_start)
    artefacts.stamp(ds, artefacts.provenance(
        t1=T1, solver="per run: coordinates method and setting (variable setting_value: rtol = "
        "atol or Euler's dt), the gamma sweep's gamma_rtol and gamma; reference "
        f"{ref_opt.label} constraint=project at rtol {rtol_ref:g}"))
    args.out.mkdir(parents=True, exist_ok=True)
    path = io.write_dataset(ds, args.out / ("results_quick.nc" if args.quick else "results.nc"))
    print(f"wrote {path} ({ds.attrs['total_wall']:.1f} s)")
    return path


if __name__ == "__main__":
    main()
