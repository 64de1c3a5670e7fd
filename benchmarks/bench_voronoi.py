"""Benchmark of the hard-disk fluid behind every Voronoi tissue: numpy against the compiled
checkerboard moves, side by side.

Run as ``python benchmarks/bench_voronoi.py [--repeats 3] [--sizes 40 100 494]``. For each size
it times ``hard_disk_centres(n, voronoi_box(n), rng=1)`` (growth plus 1000 sweeps, the scene
default) in a fresh process per sample with ``VERTEXPULSE_KERNELS=numpy`` and with the default
(compiled, numba's disk cache warmed by a first untimed call), the two in turn so that both see
the same load, numba imported before the clock starts in both (a run imports it for its force kernels anyway;
the compiled moves' cache load is timed), and prints the best of ``--repeats`` of each and their ratio as a markdown table,
and whether the centres are equal bit for bit. Nothing is asserted: the machine may be shared and
noisy. A ``tissue.cells`` other than the shipped 48 and 494 regenerates its centres this way.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = """
import hashlib, json, sys, time
import numba  # noqa: F401 - imported by a run anyway (the force kernels): not timed
from vertexpulse.tissue import hard_disk_centres, voronoi_box
n = int(sys.argv[1])
t = time.perf_counter()
c = hard_disk_centres(n, voronoi_box(n), rng=1)
print(json.dumps({"s": time.perf_counter() - t, "sha": hashlib.sha1(c.tobytes()).hexdigest()}))
"""


def sample(n: int, kernels: str | None) -> dict:
    env = dict(os.environ)
    env.pop("VERTEXPULSE_KERNELS", None)
    if kernels:
        env["VERTEXPULSE_KERNELS"] = kernels
    out = subprocess.run([sys.executable, "-c", CHILD, str(n)], env=env, capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", type=int, nargs="+", default=[40, 100, 494])
    args = ap.parse_args()
    sample(args.sizes[0], None)                  # numba's cache written or loaded once
    print("| disks | numpy (s) | compiled (s) | ratio | same centres |")
    print("|---|---|---|---|---|")
    for n in args.sizes:
        best = {"numpy": float("inf"), "numba": float("inf")}
        sha = {}
        for _ in range(args.repeats):
            for mode in ("numpy", "numba"):
                r = sample(n, "numpy" if mode == "numpy" else None)
                best[mode] = min(best[mode], r["s"])
                sha[mode] = r["sha"]
        print(f"| {n} | {best['numpy']:.2f} | {best['numba']:.2f} | "
              f"{best['numpy'] / best['numba']:.1f}x | {sha['numpy'] == sha['numba']} |")


if __name__ == "__main__":
    main()
