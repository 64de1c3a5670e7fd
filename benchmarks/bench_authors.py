"""The killifish replay against the authors' published code, wall clock side by side in one run
(never a timed test).

    python benchmarks/bench_authors.py --authors DIR [--data DIR] [--repeats 2]

``--authors DIR``: a folder holding the authors' code (``MainFile.py``,
``classes_and_functions.py`` and ``tissue_creation.py`` of the repository
FernandaPerezV/Annual-Killifish-Interface), the killifish data files beside them (what
``../shared/data/killifish`` holds: ``cp -r DATA/* DIR/``) and an empty ``resultados/`` folder;
it is not shipped with vertexpulse. Each repeat runs, in turn, as fresh processes:

- ``python MainFile.py`` in ``DIR``: the authors' explicit Euler, dt = 0.01 h, 0 -> 11 h; it
  prints E1 and E2;
- ``vertexpulse killifish replay --data DATA`` (the default: IDA, the paper's model, T1s);
- the same with ``--border cubic --pulse-kinks through`` (no restart ramps);
- ``--method euler --dt 0.01 --pulse-handling authors-code`` (their scheme and pulses, emulated).

It prints the best wall time of each (the whole command: interpreter, imports, the replay, the
output file), the E1/E2 each printed, and each one's speed-up over the authors' code.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "killifish"
MAIN = "import sys; from vertexpulse.cli import main; sys.exit(main(sys.argv[1:]))"
OURS = {
    "vertexpulse, default (IDA)": [],
    "vertexpulse, --border cubic --pulse-kinks through": ["--border", "cubic", "--pulse-kinks",
                                                          "through"],
    "vertexpulse, their Euler emulated": ["--method", "euler", "--dt", "0.01",
                                          "--pulse-handling", "authors-code"],
}
E12 = re.compile(r"E1\s*=\s*([0-9.eE+-]+)\s+E2\s*=\s*([0-9.eE+-]+)")


def run(cmd, cwd) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({out.returncode}): "
                         f"{out.stderr.strip()[-500:]}")
    return dt, out.stdout + out.stderr


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--authors", type=Path, required=True, help="the authors' code and data")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    if not (args.authors / "MainFile.py").is_file():
        raise SystemExit(f"--authors {args.authors}: no MainFile.py there")
    best, e12 = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            dt, text = run([sys.executable, "MainFile.py"], args.authors)
            best["authors' code (Euler dt = 0.01 h)"] = min(
                best.get("authors' code (Euler dt = 0.01 h)", float("inf")), dt)
            nums = text.split()[-2:]
            e12["authors' code (Euler dt = 0.01 h)"] = tuple(float(v) for v in nums)
            for name, extra in OURS.items():
                out = Path(tmp) / "replay.nc"
                dt, text = run([sys.executable, "-c", MAIN, "killifish", "replay", "--data",
                                str(args.data), "-o", str(out), *extra], tmp)
                out.unlink()
                best[name] = min(best.get(name, float("inf")), dt)
                m = E12.search(text)
                e12[name] = (float(m[1]), float(m[2])) if m else (float("nan"),) * 2
    ref = best["authors' code (Euler dt = 0.01 h)"]
    print(f"wall time of the whole command, best of {args.repeats}; load average "
          f"{os.getloadavg()[0]:.2f} at the end")
    print("| command | wall [s] | speed-up over the authors' code | E1 | E2 |")
    print("|---|---|---|---|---|")
    for name, dt in best.items():
        print(f"| {name} | {dt:.2f} | {ref / dt:.1f}x | {e12[name][0]:.6g} | "
              f"{e12[name][1]:.6g} |")


if __name__ == "__main__":
    main()
