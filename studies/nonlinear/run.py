"""Run the p-j sweep of the nonlinear (Sec. IV B) and plasticity (Sec. IV C) studies.

    python studies/nonlinear/run.py [--quick] [--workers N] [--scheduler ADDRESS] [--out DIR]

Every (p, j) point is one dask task (vertexpulse.paper.pj_point_task, run by
vertexpulse.paper.run_pj_sweep): the tissue is relaxed
once to t_relax, then every target, activity and plasticity case runs from that relaxed state.
Point files go to ``<out>/points_<tissue>/`` (rerun to resume) and the combined sweeps to
``<out>/sweep_<tissue>.nc`` (``<out>`` is ``output/``, or ``quick/`` with --quick; neither is
kept in git); the summary maps to ``maps.nc`` in this folder (``quick/maps.nc``, or ``<out>``
when given).
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

from vertexpulse import io
from vertexpulse.paper import run_pj_sweep

HERE = Path(__file__).resolve().parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 x 2 grid, 48 cells, 4 targets")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    out = args.out or (HERE / ("quick" if args.quick else "output"))
    text = (HERE / "config.toml").read_text()
    summary = run_pj_sweep(tomllib.loads(text), out, quick=args.quick, workers=args.workers,
                           scheduler=args.scheduler)
    summary.attrs.update(config=text, quick=int(args.quick))
    maps_dir = args.out or (HERE / "quick" if args.quick else HERE)
    path = io.write_dataset(summary, maps_dir / "maps.nc")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
