"""Work-precision study: error in the final state and in the target's R and Q against wall time.

    python studies/work_precision/run.py [--quick] [--out DIR]

For each irregular tissue and each activity (medial, perimeter) of the paper's protocol (relax to
t = 5, step activity alpha = 0.5 on the central cell, run to t = 10), every solver runs over its
range of tolerances or steps. Errors are against the tightest CVODE run, which is cross-checked by
SciPy's DOP853 at the same tolerance. Results go to ``results.nc`` (one row per run); the charts
come from ``plot.py``.

T1 transitions: on, at the package defaults (l_T1 = 0.01, l_new = 0.015 x the mean initial
edge), the model every solver integrates; ``n_t1`` of every run is recorded (none happens in
this protocol: a T1 in one run and not in another would show as an error, not as noise).
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse import io
from vertexpulse.tissue import voronoi_tissue
from vertexpulse.space import cell_areas
from vertexpulse.solve import T1Options

from vertexpulse.io import artefacts

#: The T1 settings of every run: the package defaults.
T1 = T1Options()

HERE = Path(__file__).resolve().parent
ACTIVITIES = {"medial": "alpha_A", "perimeter": "alpha_P"}


def target_response(model, traj, target):
    """Net contraction R and change of anisotropy Q of the target at the final time."""
    (k_relax,) = np.flatnonzero(np.isclose(traj.times, model.protocol.t_relax))
    pos = traj.positions
    area = [cell_areas(model.tissue.corner_positions(pos[k]), model.topology)[target]
            for k in (k_relax, -1)]
    q = [model.shape(pos[k])[target] for k in (k_relax, -1)]
    return (area[0] - area[1]) / area[0], q[0] - q[1]


def timed(model, opt, outs, repeats):
    best, traj = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        traj = integrate(model, opt, outs, t1=T1)
        best = min(best, time.perf_counter() - t0)
        if best > 2.0:
            break
    return traj, best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="48 cells, few settings (CI)")
    ap.add_argument("--out", type=Path, default=HERE, help="output folder")
    args = ap.parse_args(argv)
    cfg = tomllib.loads((HERE / "config.toml").read_text())
    meth = dict(cfg["methods"])
    cells_list = cfg["tissues"]["cells"]
    if args.quick:
        meth.update({k: v for k, v in cfg["quick"].items() if k != "cells"})
        cells_list = cfg["quick"]["cells"]
    pr = cfg["protocol"]
    outs = [pr["t_relax"], pr["t_final"]]
    rows, refs = [], []
    for n_cells in cells_list:
        tissue = voronoi_tissue(n_cells, seed=cfg["tissues"]["seed"])
        target = tissue.central_cell()
        energy = VertexEnergy(tissue, pr["K_A"], pr["K_P"], pr["J"])
        for activity, key in ACTIVITIES.items():
            protocol = Protocol(t_final=pr["t_final"], t_relax=pr["t_relax"],
                                target_cells=(target,), **{key: pr["alpha"]})
            model = VertexModel(tissue, energy, protocol)
            rtol_ref = cfg["reference"]["rtol"]
            ref, ref_wall = timed(model, SolverOptions.from_label("cvode-bdf/sparse", rtol_ref),
                                  outs, 1)
            chk, chk_wall = timed(model, SolverOptions(method="scipy-dop853", rtol=rtol_ref,
                                                       atol=rtol_ref), outs, 1)
            r_ref, q_ref = target_response(model, ref, target)
            r_chk, q_chk = target_response(model, chk, target)
            refs.append(dict(cells=n_cells, activity=activity, target=target,
                             R=r_ref, Q=q_ref, wall=ref_wall, dop853_wall=chk_wall,
                             n_t1=len(ref.t1_events), dop853_n_t1=len(chk.t1_events),
                             dop853_position=np.abs(chk.states[-1] - ref.states[-1]).max(),
                             dop853_R=abs(r_chk - r_ref), dop853_Q=abs(q_chk - q_ref)))
            print(f"[{n_cells} cells, {activity}] target {target}: R = {r_ref:.6f}, "
                  f"Q = {q_ref:.6f}; DOP853 differs by {refs[-1]['dop853_position']:.1e}",
                  flush=True)
            runs = [SolverOptions(method="euler", dt=dt) for dt in meth["euler_dt"]]
            for spec in meth["cvode"]:
                if spec.endswith("/dense") and n_cells > meth["dense_max_cells"]:
                    continue
                runs += [SolverOptions.from_label(spec, r) for r in meth["rtol"]]
            runs += [SolverOptions(method="scipy-dop853", rtol=r, atol=r) for r in meth["rtol"]]
            for opt in runs:
                traj, wall = timed(model, opt, outs, meth["repeats"])
                row = dict(cells=n_cells, activity=activity, method=opt.label,
                           setting=opt.dt if opt.method == "euler" else opt.rtol,
                           wall=wall, status=traj.status, steps=traj.counters["steps"],
                           rhs_evals=traj.counters["rhs_evals"],
                           jac_evals=traj.counters["jac_evals"],
                           prec_setups=traj.counters.get("prec_setups", 0),
                           prec_solves=traj.counters.get("prec_solves", 0),
                           jtimes=traj.counters.get("jtimes", 0), n_t1=len(traj.t1_events))
                if traj.success:
                    r, q = target_response(model, traj, target)
                    row.update(err_position=np.abs(traj.states[-1] - ref.states[-1]).max(),
                               err_R=abs(r - r_ref), err_Q=abs(q - q_ref))
                else:
                    row.update(err_position=np.nan, err_R=np.nan, err_Q=np.nan)
                rows.append(row)
                print(f"  {opt.label:24s} {row['setting']:8.0e} {wall:7.3f} s  "
                      f"pos {row['err_position']:.2e}  R {row['err_R']:.2e}  "
                      f"Q {row['err_Q']:.2e}  {traj.status}", flush=True)
    ds = xr.Dataset(
        {k: (("run",), np.array([r[k] for r in rows])) for k in rows[0]},
        attrs={"title": "vertexpulse work-precision study", "config": (HERE / "config.toml")
               .read_text(), "quick": int(args.quick)})
    for k in refs[0]:
        ds[f"reference_{k}"] = (("case",), np.array([r[k] for r in refs]))
    units = {"wall": "s", "setting": "1", "err_position": "1", "err_R": "1", "err_Q": "1"}
    for name in ds.data_vars:
        ds[name].attrs.setdefault("units", units.get(name, "1"))
        ds[name].attrs.setdefault("long_name", name.replace("_", " "))
    artefacts.stamp(ds, artefacts.provenance(
        t1=T1, solver="per run: the variables method (label) and setting (rtol = atol, or "
        "Euler's dt); reference CVODE BDF/sparse rtol = atol = 1e-12, cross-check DOP853"))
    args.out.mkdir(parents=True, exist_ok=True)
    path = io.write_dataset(ds, args.out / ("results_quick.nc" if args.quick else "results.nc"))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
