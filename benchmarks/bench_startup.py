"""Start-up and whole-command wall times of the command line, measured side by side in one run
(never a timed test).

    python benchmarks/bench_startup.py [--repeats 5] [--baseline DIR] [--data DIR] [--no-cold]

Each repeat runs, in turn, as fresh processes of the console script (:mod:`vertexpulse._entry`,
what ``vertexpulse`` runs; wall clock, the minimum and the median of ``--repeats``):

- ``vertexpulse --help``: what every command pays before its own work;
- ``vertexpulse run --help``: the parser of ``run`` (imports the scene schema);
- ``vertexpulse run -o TMP.nc``: the README's main job on the embedded default scene, warm
  (the compiled kernels loaded from numba's disk cache), and with ``--numpy`` also with
  ``VERTEXPULSE_KERNELS=numpy``;
- the same run with a cold cache (``NUMBA_CACHE_DIR`` a fresh empty folder: the first run after
  an install compiles the kernels it uses; ``--no-cold`` leaves it out);
- with ``--data DIR`` (the killifish data), ``vertexpulse replay --data DIR -o TMP.nc``, warm.

``--baseline DIR`` measures the ``vertexpulse`` package found in ``DIR`` (e.g. ``git archive
HEAD~3 src | tar -x -C /tmp/base`` and ``--baseline /tmp/base/src``) alternately with this tree,
through ``PYTHONPATH`` (its own numba cache is warmed once first). The machine is shared: compare
figures from the same run only.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
MAIN = "import sys; from vertexpulse._entry import main; sys.exit(main())"


def timed(args, env, cwd) -> float:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", MAIN, *args], env=env, cwd=cwd,
                         capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({out.returncode}): {out.stderr.strip()}")
    return dt


def cases(numpy: bool, cold: bool = True, data: Path | None = None):
    out = [("--help", ["--help"], {}), ("run --help", ["run", "--help"], {}),
           ("run (warm)", ["run", "-o", "{tmp}/run.nc"], {})]
    if cold:
        out.append(("run (cold cache)", ["run", "-o", "{tmp}/run.nc"],
                    {"NUMBA_CACHE_DIR": "{cold}"}))
    if numpy:
        out.append(("run, numpy kernels", ["run", "-o", "{tmp}/run.nc"],
                    {"VERTEXPULSE_KERNELS": "numpy"}))
    if data is not None:
        out.append(("replay (warm)", ["replay", "--data", str(data), "-o", "{tmp}/run.nc"], {}))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", type=Path, help="a src/ folder of another tree")
    ap.add_argument("--numpy", action="store_true", help="also the run on the numpy kernels")
    ap.add_argument("--no-cold", action="store_true", help="leave out the cold-cache run")
    ap.add_argument("--data", type=Path, help="the killifish data: also time a replay of them")
    args = ap.parse_args()
    todo = cases(args.numpy, not args.no_cold, args.data and args.data.resolve())
    trees = {"this tree": SRC}
    if args.baseline:
        trees = {"baseline": args.baseline.resolve(), **trees}
    # PYTHONDONTWRITEBYTECODE (set on some CI and sandbox machines) makes every run compile
    # our modules from source every time: a user's install has the bytecode, so it is unset
    base_env = {k: v for k, v in os.environ.items()
                if k not in ("VERTEXPULSE_KERNELS", "NUMBA_CACHE_DIR", "PYTHONDONTWRITEBYTECODE")}
    times: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, src in trees.items():                     # warm each tree's numba cache
            env = {**base_env, "PYTHONPATH": str(src)}
            for label, argv, extra in todo:
                if not extra and "--help" not in argv:
                    timed([a.format(tmp=tmp) for a in argv], env, tmp)
                    os.remove(f"{tmp}/run.nc")
        for rep in range(args.repeats):
            for label, argv, extra in todo:
                for name, src in trees.items():
                    cold = tempfile.mkdtemp(dir=tmp)
                    env = {**base_env, "PYTHONPATH": str(src),
                           **{k: v.format(cold=cold) for k, v in extra.items()}}
                    dt = timed([a.format(tmp=tmp) for a in argv], env, tmp)
                    if os.path.exists(f"{tmp}/run.nc"):
                        os.remove(f"{tmp}/run.nc")
                    times.setdefault((label, name), []).append(dt)
    names = list(trees)
    print(f"wall time over {args.repeats} repeats, minimum / median (s); load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'command':<22}" + "".join(f"{n:>18}" for n in names)
          + ("   ratio of minima" if len(names) == 2 else ""))
    for label, _, _ in todo:
        row = [(min(times[(label, n)]), statistics.median(times[(label, n)])) for n in names]
        line = f"{label:<22}" + "".join(f"{lo:>10.2f} / {med:<5.2f}" for lo, med in row)
        if len(names) == 2:
            line += f"   {row[0][0] / row[1][0]:5.2f}x"
        print(line)


if __name__ == "__main__":
    main()
