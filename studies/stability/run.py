"""Stability study: Euler's limit dt_max against p, measured and predicted, the bounded wrong
oscillation just above it, and CVODE up to large p.

    python studies/stability/run.py [--quick] [--out DIR]

For each p, explicit Euler (guard off, so that it runs into whatever happens) is bisected on dt:
``dt_correct`` is the largest step whose final state is within ``wrong_position`` of a tight CVODE
reference, ``dt_blowup`` the smallest step at which the run breaks (a cell inverts, an edge
collapses, NaN; T1 transitions are off, as in the paper's model, so that a collapsing edge counts
as a break rather than being swapped). The prediction is ``2 / lambda_max`` of the Hessian at the
initial state and at the relaxed state. Between ``dt_correct`` and ``dt_blowup`` Euler finishes
without any error and is wrong. Results go to ``results.nc``.
"""

from __future__ import annotations

import argparse
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse import io
from vertexpulse.solve import T1Options
from vertexpulse.tissue import voronoi_tissue

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent

#: the paper's model has no T1 transitions: a collapsing edge is one of the ways Euler breaks
NO_T1 = T1Options(enabled=False)


def classify(model, dt, ref, tol):
    """"correct", "wrong" (finished, far from the reference) or "failed"."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        tr = integrate(model, SolverOptions(method="euler", dt=dt, euler_guard=False),
                       [model.protocol.t_final], t1=NO_T1)
    if not tr.success:
        return "failed", np.nan
    err = float(np.abs(tr.states[-1] - ref).max())
    return ("correct" if err <= tol else "wrong"), err


def bisect(pred, lo, hi, steps):
    """Largest x in [lo, hi] with pred(x) true, assuming pred is true below and false above."""
    for _ in range(steps):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if pred(mid) else (lo, mid)
    return lo


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=HERE)
    args = ap.parse_args(argv)
    cfg = tomllib.loads((HERE / "config.toml").read_text())
    pr, eu, cv = cfg["protocol"], dict(cfg["euler"]), dict(cfg["cvode"])
    if args.quick:
        q = cfg["quick"]
        eu.update(p=q["euler_p"], bisection_steps=q["bisection_steps"])
        cv.update(p=q["cvode_p"], methods=q["methods"])
    tissue = voronoi_tissue(pr["cells"], seed=pr["seed"])
    target = tissue.central_cell()
    protocol = Protocol(t_final=pr["t_final"], t_relax=pr["t_relax"], target_cells=(target,),
                        alpha_P=pr["alpha_P"])
    tight = SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-10,
                          atol=1e-10)

    def model_for(p):
        return VertexModel(tissue, VertexEnergy(tissue, pr["K_A"], p, pr["J"]), protocol)

    rows = []
    example = None
    for p in eu["p"]:
        m = model_for(p)
        ref_traj = integrate(m, tight, [pr["t_relax"], pr["t_final"]], t1=NO_T1)
        ref = ref_traj.states[-1]
        # both Hessians with the references after the step activity (the switches of the
        # segment after t_relax), at the initial and at the relaxed positions
        active = m.switches(pr["t_relax"], pr["t_final"])
        lam0 = m.max_hessian_eigenvalue(0.0, m.initial_state(), active)
        lam_relax = m.max_hessian_eigenvalue(pr["t_relax"], ref_traj.states[0], active)
        predicted = 2.0 / lam0
        n = eu["bisection_steps"]
        dt_ok = bisect(lambda dt: classify(m, dt, ref, eu["wrong_position"])[0] == "correct",
                       0.5 * predicted, 3.0 * predicted, n)
        dt_blow = bisect(lambda dt: classify(m, dt, ref, eu["wrong_position"])[0] != "failed",
                         dt_ok, 3.0 * predicted, n)
        state, err = classify(m, eu["oscillation_factor"] * dt_ok, ref, eu["wrong_position"])
        rows.append(dict(p=p, lambda_max_initial=lam0, lambda_max_relaxed=lam_relax,
                         dt_predicted=predicted, dt_predicted_relaxed=2.0 / lam_relax,
                         dt_correct=dt_ok, dt_blowup=dt_blow, above_limit_state=state,
                         above_limit_error=err))
        print(f"p = {p:g}: 2/lambda = {predicted:.4g} (relaxed {2 / lam_relax:.4g}); correct up "
              f"to {dt_ok:.4g}, blows up from {dt_blow:.4g}; at {eu['oscillation_factor']:g} x "
              f"dt_correct: {state} (error {err:.2g})", flush=True)
        if example is None and dt_blow > 1.05 * dt_ok:
            example = (p, m, eu["oscillation_factor"] * dt_ok, ref_traj)
    # time series of the silent failure: energy and largest force, Euler vs CVODE
    series = {}
    if example is not None:
        p, m, dt, _ = example
        times = np.linspace(0, pr["t_final"], 201)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            eul = integrate(m, SolverOptions(method="euler", dt=dt, euler_guard=False), times,
                            t1=NO_T1)
        good = integrate(m, tight, times, t1=NO_T1)
        # the switches of the segments before and after t_relax (the rate depends on them)
        before, after = m.switches(0.0, pr["t_relax"]), m.switches(pr["t_relax"], pr["t_final"])
        for name, tr in (("euler", eul), ("cvode", good)):
            forces = [np.abs(m.rhs(t, y, before if t <= pr["t_relax"] else after)
                             [m.layout.positions]).max() for t, y in zip(tr.times, tr.states)]
            series[name] = (tr.times, tr.cell_measures()["energy"], np.array(forces))
        print(f"oscillation example: p = {p:g}, dt = {dt:.4g}", flush=True)
    crow = []
    for p in cv["p"]:
        m = model_for(p)
        for spec in cv["methods"]:
            t0 = time.perf_counter()
            tr = integrate(m, SolverOptions.from_label(spec, cv["rtol"]),
                           [pr["t_relax"], pr["t_final"]], t1=NO_T1)
            wall = time.perf_counter() - t0
            crow.append(dict(p=p, method=spec, status=tr.status, wall=wall,
                             steps=tr.counters["steps"], rhs_evals=tr.counters["rhs_evals"],
                             message=tr.message))
            print(f"  p = {p:g} {spec:24s} {tr.status:8s} {wall:7.3f} s "
                  f"{tr.counters['steps']:6d} steps", flush=True)
    ds = xr.Dataset({k: (("p",), np.array([r[k] for r in rows])) for k in rows[0] if k != "p"},
                    coords={"p": [r["p"] for r in rows]})
    for k in crow[0]:
        ds[f"cvode_{k}"] = (("cvode_run",), np.array([r[k] for r in crow]))
    if series:
        ds.attrs["example_p"] = example[0]
        ds.attrs["example_dt"] = example[2]
        for name, (t, e, f) in series.items():
            ds[f"{name}_time"] = ((f"{name}_t",), t)
            ds[f"{name}_energy"] = ((f"{name}_t",), e)
            ds[f"{name}_max_force"] = ((f"{name}_t",), f)
    ds.attrs.update(title="vertexpulse stability study", config=(HERE / "config.toml").read_text(),
                    quick=int(args.quick), target=target)
    for name in ds.data_vars:
        ds[name].attrs.setdefault("units", "s" if name.endswith("wall") else "1")
        ds[name].attrs.setdefault("long_name", name.replace("_", " "))
    artefacts.stamp(ds, artefacts.provenance(
        t1=NO_T1, solver="per run: Euler (guard off) bisected on dt; reference CVODE BDF/sparse "
        "rtol = atol = 1e-10; CVODE runs: variable cvode_method at rtol = atol = "
        f"{cv['rtol']:g}"))
    args.out.mkdir(parents=True, exist_ok=True)
    path = io.write_dataset(ds, args.out / ("results_quick.nc" if args.quick else "results.nc"))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
