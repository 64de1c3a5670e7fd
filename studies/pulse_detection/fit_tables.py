"""The killifish replay and global fit with the detector's pulse table against the authors'
(issue 21, item 4: "fit with both tables").

    python studies/pulse_detection/fit_tables.py [--data DIR] [--max-nfev N]   # about 10 min

For each table — the authors' ``pulsoPer.txt`` and the detector's perimeter table at its
defaults (``detect_pulses`` on the 39 inner cells' measured perimeters, 0..11 h) — this script

1. replays the paper's final parameter set (``PAPER_PARAMETERS``) with that table (E1, E2), and
2. fits the four globals of the real fit (K_A l0², K_P, ν_A, m_A; ``studies/killifish_fit``
   stage ``global``) from the paper's set with that table, the pulses' amplitudes held at the
   table's (the detector's C1 is its first-order estimate, see the detector's docstring).

Writes ``fit_tables.json`` next to this script (E1/E2 and fitted values; no measured values)
and the generated block ``fits`` of ``README.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from vertexpulse.io import artefacts, atomic_path
from vertexpulse.paper import (
    PAPER_PARAMETERS,
    REPLAY_OPTIONS,
    FitProblem,
    build_replay,
    fit,
    load_killifish,
    replay,
)
from vertexpulse.solve import T1Options
from vertexpulse.tracking.pulses import detect_pulses

HERE = Path(__file__).resolve().parent
ROOT = artefacts.project_root(HERE) or HERE.parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "killifish"
NAMES = ("K_A_l0sq", "K_P", "nu_A", "m_A")
T_FINAL = 11.0


def tables(tracked) -> dict:
    inner = tracked.inner_cells
    window = tracked.times <= T_FINAL + 1e-9
    found, _ = detect_pulses(tracked.times[window], tracked.perimeters[window], cells=inner)
    return {"authors (pulsoPer.txt)": tracked.pulses["perimeter"], "detector": found}


def one(tracked, name, table, max_nfev) -> dict:
    tr = type(tracked)(**{**tracked.__dict__, "pulses": {"perimeter": table}})
    t0 = time.perf_counter()
    rep = build_replay(tr, PAPER_PARAMETERS, t_final=T_FINAL)
    traj, ds = replay(rep, REPLAY_OPTIONS)
    rec = {"table": name, "n_pulses": int(np.sum(table["on"])),
           "cells": sorted({int(c) for c in table["cell"][table["on"]]}),
           "paper_set": {"E1": ds.attrs["E1"], "E2": ds.attrs["E2"],
                         "E1+E2": ds.attrs["E1"] + ds.attrs["E2"], "status": traj.status}}
    prob = FitProblem(tr, PAPER_PARAMETERS, global_names=NAMES, t_final=T_FINAL)
    res = fit(prob, max_nfev=max_nfev)
    ci = res.confidence_intervals(0.95)
    rec["fit"] = {"names": list(NAMES), "x": res.x.tolist(), "ci": ci.tolist(),
                  "E1+E2": res.cost, "n_evaluations": res.n_evaluations,
                  "message": res.message}
    rec["wall_s"] = time.perf_counter() - t0
    return rec


def block(records) -> str:
    lines = ["| pulse table | pulses (cells) | E1 + E2 at the paper's set | fitted K_A l0² | K_P | "
             "ν_A | m_A | E1 + E2 at the fit |", "|---|---|---|---|---|---|---|---|"]
    for r in records:
        f = r["fit"]
        lines.append(f"| {r['table']} | {r['n_pulses']} ({len(r['cells'])}) | "
                     f"{r['paper_set']['E1+E2']:.5f} | "
                     + " | ".join(f"{x:.3g} [{lo:.3g}, {hi:.3g}]"
                                  for x, (lo, hi) in zip(f["x"], f["ci"]))
                     + f" | {f['E1+E2']:.5f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path,
                    default=Path(os.environ.get("VERTEXPULSE_KILLIFISH_DATA", DEFAULT_DATA)))
    ap.add_argument("--max-nfev", type=int, default=20)
    args = ap.parse_args(argv)
    tracked = load_killifish(args.data)
    records = [one(tracked, name, table, args.max_nfev)
               for name, table in tables(tracked).items()]
    for r in records:
        print(r["table"], r["paper_set"], r["fit"]["x"], r["fit"]["E1+E2"], flush=True)
    prov = artefacts.provenance(t1=T1Options(), solver=REPLAY_OPTIONS, max_nfev=args.max_nfev,
                                names=list(NAMES))
    with atomic_path(HERE / "fit_tables.json") as tmp:
        Path(tmp).write_text(json.dumps(artefacts.with_provenance({"records": records}, prov),
                                        indent=1))
    artefacts.write_block(HERE / "README.md", "fits", block(records),
                          source="fit_tables.py from fit_tables.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
