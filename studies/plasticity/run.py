"""Plasticity study (paper Sec. IV C): the sweep's plastic cases and two time evolutions.

    python studies/plasticity/run.py [--quick] [--workers N] [--out DIR]

1. Runs (or resumes — nothing is recomputed when it is on disk) the p-j sweep of
   ``studies/nonlinear`` (its configuration, through ``vertexpulse.paper.run_pj_sweep``) whose
   irregular-tissue points carry the three plasticity cases.
2. At two (p, j) points, follows one target cell through the whole protocol with no plasticity,
   nu_A = 1 and nu_P = 1, for both activities, and keeps the runs (``evolution.nc``) so that the
   cell's outline at t_relax and t_final can be drawn (the paper's Figs. 8-9).

T1 transitions are on, at the package defaults, in the sweep (``studies/nonlinear``'s ``[t1]``)
and in the evolutions (``T1Options()``).
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse.io import artefacts
from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse import io
from vertexpulse.analysis import response
from vertexpulse.paper import ACTIVITY_KEYS, PLASTICITY_CASES, pj_sweep_config, run_pj_sweep
from vertexpulse.solve import T1Options
from vertexpulse.tissue import voronoi_tissue


HERE = Path(__file__).resolve().parent
#: The nonlinear study, whose sweep (configuration, point files, maps) this study reads.
NONLINEAR = HERE.parent / "nonlinear"
#: The T1 and solver settings of the sweep (the nonlinear study's run.py says them).
sweep_settings = artefacts.load_script(NONLINEAR / "run.py", "nonlinear_run").sweep_settings

#: T1 settings of the evolutions: the package defaults, as in the sweep.
T1 = T1Options()


def evolutions(cfg, spec, points):
    tissue = voronoi_tissue(spec["cells"], seed=spec["seed"])
    ev = cfg["evolution"]
    cell = tissue.central_cell() if ev["cell"] == "central" else int(ev["cell"])
    n = int(round(spec["t_final"] / ev["output_dt"]))
    times = np.linspace(0, spec["t_final"], n + 1)
    opt = SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="none",
                        rtol=spec["rtol"], atol=spec["atol"])
    runs = []
    for p, j in points:
        energy = VertexEnergy(tissue, spec["K_A"], p * spec["K_A"], j * spec["K_A"])
        for case, (nu_a, nu_p) in PLASTICITY_CASES.items():
            for activity, key in ACTIVITY_KEYS.items():
                model = VertexModel(tissue, energy, Protocol(
                    t_final=spec["t_final"], t_relax=spec["t_relax"], target_cells=(cell,),
                    nu_A=nu_a, nu_P=nu_p, **{key: spec["alpha"]}))
                ds = integrate(model, opt, times, t1=T1).to_xarray()
                resp = response(ds, spec["t_relax"]).isel(cell=cell)
                keep = xr.Dataset({
                    "R": resp.R, "Q": resp.Q,
                    "target_A0": ds.A0.isel(cell=cell), "target_P0": ds.P0.isel(cell=cell),
                    "snapshot_position": ds.position.sel(time=[spec["t_relax"],
                                                               spec["t_final"]]).rename(
                        time="snapshot_time"),
                    "status": ((), ds.attrs["status"]),
                    "n_t1": ((), ds.attrs["n_t1"])}).drop_attrs(deep=False)
                runs.append(keep.expand_dims(point=[f"p={p:g}, j={j:g}"], case=[case],
                                             activity=[activity]))
                print(f"  p = {p:g}, j = {j:g}, {case:4s} {activity:9s}: {ds.attrs['status']}",
                      flush=True)
    out = xr.combine_by_coords(runs)
    out = xr.merge([out, io.mesh_dataset(tissue)], combine_attrs="override")
    out.attrs.update(cell=cell, t_relax=spec["t_relax"], t_final=spec["t_final"])
    artefacts.stamp(out, artefacts.provenance(t1=T1, solver=opt))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    cfg = tomllib.loads((HERE / "config.toml").read_text())
    # the nonlinear study's sweep, where that study keeps it (or under <out>/sweep)
    sweep_out = (args.out / "sweep") if args.out else None
    nl_text = (NONLINEAR / "config.toml").read_text()
    nl_cfg = tomllib.loads(nl_text)
    t1, solver = sweep_settings(nl_cfg, args.quick)
    summary = run_pj_sweep(nl_cfg, sweep_out or NONLINEAR / ("quick" if args.quick else "output"),
                           quick=args.quick, workers=args.workers)
    summary.attrs.update(config=nl_text, quick=int(args.quick))
    artefacts.stamp(summary, artefacts.provenance(t1=t1, solver=solver))
    maps_dir = sweep_out or (NONLINEAR / "quick" if args.quick else NONLINEAR)
    print(f"wrote {io.write_dataset(summary, maps_dir / 'maps.nc')}")
    _, spec, _ = pj_sweep_config(nl_cfg, args.quick)
    points = cfg["evolution"]["points"]
    if args.quick:
        points = cfg["quick"]["points"]
        spec["cells"] = cfg["quick"]["cells"]
    out = args.out or (HERE / "quick" if args.quick else HERE)
    out.mkdir(parents=True, exist_ok=True)
    path = io.write_dataset(evolutions(cfg, spec, points), out / "evolution.nc")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
