"""Run the p-j sweep of the nonlinear (Sec. IV B) and plasticity (Sec. IV C) studies.

    python studies/nonlinear/run.py [--quick] [--workers N] [--scheduler ADDRESS] [--out DIR]

Every (p, j) point is one dask task (vertexpulse.responses.pj_point_task): the tissue is relaxed
once to t_relax, then every target, activity and plasticity case runs from that relaxed state.
Point files go to ``<out>/points_<tissue>/`` (rerun to resume) and the combined sweeps to
``<out>/sweep_<tissue>.nc`` (``<out>`` is ``output/``, or ``quick/`` with --quick; neither is
kept in git); the summary maps to ``maps.nc`` in this folder (``quick/maps.nc``, or ``<out>``
when given).
"""

from __future__ import annotations

import argparse
import functools
import time
import tomllib
from pathlib import Path

import xarray as xr

from vertexpulse import io
from vertexpulse.paper import pj_point_task, summarise
from vertexpulse.app import combine, expand_grid, run_points

HERE = Path(__file__).resolve().parent


def load_config(quick: bool) -> tuple[dict, dict, dict]:
    cfg = tomllib.loads((HERE / "config.toml").read_text())
    grid, spec, tissues = dict(cfg["grid"]), dict(cfg["sweep"]), dict(cfg["tissues"])
    if quick:
        q = cfg["quick"]
        grid.update(p=q["p"], j=q["j"])
        spec.update(cells=q["cells"], targets=q["targets"])
        tissues = q["tissues"]
    return grid, spec, tissues


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 x 2 grid, 48 cells, 4 targets")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    out = args.out or (HERE / ("quick" if args.quick else "output"))
    grid, spec, tissues = load_config(args.quick)
    maps = []
    for kind, cases in tissues.items():
        points = expand_grid({"p": grid["p"], "j": grid["j"]})
        task = functools.partial(pj_point_task, spec={**spec, "tissue": kind, "cases": cases})
        t0 = time.perf_counter()
        run_points(points, task, out / f"points_{kind}", n_workers=args.workers,
                   scheduler=args.scheduler)
        print(f"{kind}: {len(points)} points in {time.perf_counter() - t0:.1f} s", flush=True)
        ds = combine(points, out / f"points_{kind}")
        io.write_dataset(ds, out / f"sweep_{kind}.nc")
        maps.append(summarise(ds).expand_dims(tissue=[kind]))
    summary = xr.concat(maps, dim="tissue", join="outer")
    summary.attrs.update(config=(HERE / "config.toml").read_text(), quick=int(args.quick))
    maps_dir = args.out or (HERE / "quick" if args.quick else HERE)
    path = io.write_dataset(summary, maps_dir / "maps.nc")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
