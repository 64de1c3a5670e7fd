"""One point of the nonlinear / plasticity sweeps, timed without dask (issue 13, item 3).

    python benchmarks/bench_point.py [--targets 8] [--repeats 2]

``vertexpulse.paper.target_responses`` on the 494-cell irregular tissue at p = 0.35, j = 0.1
(K_A = 1, K_P = 0.35, J = 0.1), ``--targets`` target cells (seed 7, as the studies draw them),
both activities, no plasticity: what a sweep worker does per point after the relaxation, one
model built and one CVODE run per target and activity. Prints the best wall of ``--repeats``
(after a warm-up call on one target), the time of building one ``VertexModel``, and the mean
final R as a check that two trees compared side by side computed the same thing.
"""

from __future__ import annotations

import argparse
import time
import timeit

from vertexpulse import Protocol, VertexEnergy, VertexModel
from vertexpulse.paper import ResponseSetup, choose_targets, target_responses
from vertexpulse.tissue import voronoi_tissue


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    tissue = voronoi_tissue(494, seed=1)
    setup = ResponseSetup()
    targets = choose_targets(tissue.n_cells, args.targets, 7)
    K_A, K_P, J = 1.0, 0.35, 0.1
    target_responses(tissue, K_A, K_P, J, targets[:1], setup)
    best, ds = float("inf"), None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        ds = target_responses(tissue, K_A, K_P, J, targets, setup)
        best = min(best, time.perf_counter() - t0)
    energy = VertexEnergy(tissue, K_A, K_P, J)
    pr = Protocol(t_final=10.0, t_relax=5.0, target_cells=(int(targets[0]),), alpha_P=0.5)
    build = min(timeit.repeat(lambda: VertexModel(tissue, energy, pr), number=10, repeat=3)) / 10
    runs = targets.size * len(setup.activities)
    print(f"one p-j point, {targets.size} targets x {len(setup.activities)} activities: "
          f"{best:.3f} s ({1e3 * best / runs:.1f} ms a target run); building a VertexModel "
          f"{1e3 * build:.2f} ms; mean final R {float(ds['R'].isel(time=-1).mean()):.12f}")


if __name__ == "__main__":
    main()
