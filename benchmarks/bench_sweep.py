"""Sweep scaling: the same p-j sweep on 1 and on 2 workers, side by side.

    python benchmarks/bench_sweep.py [--points 8] [--cells 48] [--targets 8] [--backend pool]

Each point is the nonlinear study's task (relax once, then every target and activity) on a
fresh output folder, so nothing is skipped. Prints the wall time of each and the speed-up
(target: 2 workers >= 1.8x faster than 1). ``--backend pool`` (the default of ``run_points``
without a client) runs on a :class:`~vertexpulse.app.LocalPool`, ``dask`` on a LocalCluster,
``both`` on each in turn. Start-up is excluded (the cluster or pool is started before the
clock: the cluster's workers import the task's module, the pool's fork server has imported
it); the first task's warm-up on each worker is included.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
import time
from pathlib import Path

import numpy as np

from vertexpulse.paper import pj_point_task
from vertexpulse.app import LocalPool, expand_grid, open_client, run_points


def _walls(backend, points, task):
    walls = {}
    for n in (1, 2):
        if backend == "dask":
            with open_client(n_workers=n) as client:
                client.run(lambda: __import__("vertexpulse.paper.responses"))   # warm imports
                with tempfile.TemporaryDirectory() as tmp:
                    t0 = time.perf_counter()
                    run_points(points, task, Path(tmp), client=client, progress=False)
                    walls[n] = time.perf_counter() - t0
        else:
            with LocalPool(n) as pool:
                pool.start(task)                        # fork server and workers started
                with tempfile.TemporaryDirectory() as tmp:
                    t0 = time.perf_counter()
                    run_points(points, task, Path(tmp), pool=pool, progress=False)
                    walls[n] = time.perf_counter() - t0
    return walls


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--cells", type=int, default=48, choices=(48, 494))
    ap.add_argument("--targets", type=int, default=8)
    ap.add_argument("--backend", choices=("pool", "dask", "both"), default="pool")
    args = ap.parse_args(argv)
    spec = dict(cells=args.cells, seed=1, K_A=1.0, targets=args.targets, target_seed=7,
                t_relax=5.0, t_final=10.0, output_dt=0.1, alpha=0.5,
                activities=["medial", "perimeter"], cases=["none"], rtol=1e-6, atol=1e-8,
                tissue="voronoi")
    points = expand_grid({"p": list(np.geomspace(0.1, 1.0, args.points)), "j": [0.1]})
    task = functools.partial(pj_point_task, spec=spec)
    for backend in (("dask", "pool") if args.backend == "both" else (args.backend,)):
        walls = _walls(backend, points, task)
        for n in (1, 2):
            print(f"{backend}, {n} worker(s): {walls[n]:.2f} s for {len(points)} points "
                  f"({args.cells} cells, {args.targets} targets x 2 activities)", flush=True)
        print(f"{backend}: speed-up 2 vs 1 workers: {walls[1] / walls[2]:.2f}x (target >= 1.8x)",
              flush=True)


if __name__ == "__main__":
    main()
