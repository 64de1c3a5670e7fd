"""Run the p-j sweep of the nonlinear (Sec. IV B) and plasticity (Sec. IV C) studies.

    python studies/nonlinear/run.py [--quick] [--workers N] [--scheduler ADDRESS] [--out DIR]

Every (p, j) point is one task (vertexpulse.paper.pj_point_task, run by
vertexpulse.paper.run_pj_sweep on --workers local processes, or on dask with --scheduler): the
tissue is relaxed
once to t_relax, then every target, activity and plasticity case runs from that relaxed state.
Point files go to ``<out>/points_<tissue>/`` (rerun to resume) and the combined sweeps to
``<out>/sweep_<tissue>.nc`` (``<out>`` is ``output/``, or ``quick/`` with --quick; neither is
kept in git); the summary maps to ``maps.nc`` in this folder (``quick/maps.nc``, or ``<out>``
when given).

T1 transitions are on, at the package defaults: ``vertexpulse.paper.pj_point_task`` integrates
with ``T1Options()``. The ``[t1]`` table of ``config.toml`` says so, and this script stops if
it says anything else (the sweep task takes no T1 settings).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tomllib
from pathlib import Path

from vertexpulse import io
from vertexpulse.paper import pj_sweep_config, run_pj_sweep
from vertexpulse.solve import SolverOptions, T1Options

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent


def sweep_settings(cfg: dict, quick: bool) -> tuple[T1Options, SolverOptions]:
    """The T1 and solver settings every target run of the sweep uses: ``[t1]`` of the
    configuration, which must be the package defaults (what ``pj_point_task`` runs), and CVODE
    BDF / GMRES at ``[sweep]`` rtol, atol."""
    t1 = T1Options(**cfg.get("t1", {}))
    if t1 != T1Options():
        sys.exit(f"[t1] of the sweep configuration is {dataclasses.asdict(t1)}, but the sweep "
                 f"task runs the package defaults {dataclasses.asdict(T1Options())}: set [t1] "
                 "back (or give pj_point_task T1 settings first)")
    _, spec, _ = pj_sweep_config(cfg, quick)
    return t1, SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="none",
                             rtol=spec["rtol"], atol=spec["atol"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 x 2 grid, 48 cells, 4 targets")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    out = args.out or (HERE / ("quick" if args.quick else "output"))
    text = (HERE / "config.toml").read_text()
    cfg = tomllib.loads(text)
    t1, solver = sweep_settings(cfg, args.quick)
    summary = run_pj_sweep(cfg, out, quick=args.quick, workers=args.workers,
                           scheduler=args.scheduler)
    summary.attrs.update(config=text, quick=int(args.quick))
    artefacts.stamp(summary, artefacts.provenance(t1=t1, solver=solver))
    maps_dir = args.out or (HERE / "quick" if args.quick else HERE)
    path = io.write_dataset(summary, maps_dir / "maps.nc")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
