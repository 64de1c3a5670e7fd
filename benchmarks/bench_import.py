"""``vertexpulse tracks import`` of large label movies: wall time per frame size, measured side
by side in one run (never a timed test).

    python benchmarks/bench_import.py [--sizes 1000 3000] [--cells 600] [--repeats 3]
                                      [--baseline DIR]

Each size N draws a two-frame N x N label movie of ``--cells`` Voronoi cells (nearest seed, the
seeds of the second frame moved by 3 px), saved as ``.npy``, and times the whole command on it
(a fresh process each, best of ``--repeats``). ``--baseline DIR`` runs the ``vertexpulse``
package in ``DIR`` (``git archive REV src | tar -x -C /tmp/base``, then ``--baseline
/tmp/base/src``) alternately with this tree, through ``PYTHONPATH``, and prints the ratio.
The machine is shared: compare figures from the same run only.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

SRC = Path(__file__).resolve().parents[1] / "src"
MAIN = "import sys; from vertexpulse.cli import main; sys.exit(main(sys.argv[1:]))"


def movie(folder: Path, n: int, cells: int) -> list[str]:
    """Two N x N label frames of ``cells`` Voronoi cells, as .npy files in ``folder``."""
    rng = np.random.default_rng(0)
    seeds = rng.uniform(0, n, (cells, 2))
    grid = np.indices((n, n)).reshape(2, -1).T
    paths = []
    for k, s in enumerate((seeds, seeds + rng.normal(0, 3, seeds.shape))):
        _, lab = cKDTree(s).query(grid)
        paths.append(str(folder / f"n{n}_{k}.npy"))
        np.save(paths[-1], (lab + 1).reshape(n, n).astype(np.int32))
    return paths


def timed(src: Path, frames: list[str], out: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(src))
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", MAIN, "tracks", "import", *frames,
                           "-o", str(out)], env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if done.returncode:
        raise SystemExit(f"{src}: tracks import failed: {done.stderr.strip()}")
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 3000])
    ap.add_argument("--cells", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", type=Path)
    args = ap.parse_args()
    trees = [("this tree", SRC)] + ([("baseline", args.baseline)] if args.baseline else [])
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"load {os.getloadavg()[0]:.1f}; {args.cells} cells, 2 frames, best of "
              f"{args.repeats}")
        for n in args.sizes:
            frames = movie(tmp, n, args.cells)
            times = {name: [] for name, _ in trees}
            for _ in range(args.repeats):              # alternate the trees
                for i, (name, src) in enumerate(trees):
                    times[name].append(timed(src, frames, tmp / f"{i}.nc"))
            best = {name: min(t) for name, t in times.items()}
            line = "  ".join(f"{name} {t:6.2f} s ({t / (2 * n * n / 1e6):.2f} s/Mpx)"
                             for name, t in best.items())
            if args.baseline:
                line += f"  ratio {best['baseline'] / best['this tree']:.2f}x"
            print(f"{n} x {n}: {line}")


if __name__ == "__main__":
    main()
