"""Pulses found in the killifish EVL data by the rule-based detector, against the authors'
hand-picked pulse tables (paper Sec. V; ``pulsoPer.txt`` and ``pulso.txt``).

    python studies/pulse_detection/run.py [--data DIR]        # about 15 s

The data are read from ``--data`` (default: the environment variable
``VERTEXPULSE_KILLIFISH_DATA``, else ``../shared/data/killifish`` beside the repository root) and
never copied here. The detector (:func:`vertexpulse.tracking.pulses.detect_pulses`, default
settings unless a row says otherwise) runs on the perimeter and the area series of the 39 inner
cells over the paper's window (the 56 measured frames, 0 to 11 h); its tables are compared with
the authors' (:func:`~vertexpulse.tracking.pulses.compare_tables`: same cell, nearest start
within ``TOLERANCE`` h). The perimeter pulses of ``pulsoPer.txt`` and the (switched-off) medial
pulses of ``pulso.txt`` have the same cells, starts and durations; each series is compared with
its own table.

Writes ``results.json`` next to this script (no measured values: detected tables, comparison
counts and errors, the per-cell noise levels, with provenance) and rewrites the generated tables
of ``README.md`` from it (:func:`readme_blocks`). No model is run and nothing is fitted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from vertexpulse.io import artefacts
from vertexpulse.paper import load_killifish
from vertexpulse.tracking.pulses import compare_tables, detect_pulses

HERE = Path(__file__).resolve().parent
ROOT = artefacts.project_root(HERE) or HERE.parents[1]
DATA_ENV = "VERTEXPULSE_KILLIFISH_DATA"
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "killifish"
#: Largest |t0 difference| [h] of a match with an authors' pulse (5 frames).
TOLERANCE = 1.0
#: Frame spacing of the data [h].
FRAME = 0.2
#: The threshold sweep (the default is 3).
THRESHOLDS = (2.0, 3.0, 4.0, 5.0, 6.0)
#: Other settings, at the default threshold: what each changes.
VARIANTS = {
    "default": {},
    "rule turn": {"rule": "turn"},
    "refine": {"refine": True},
    "trend 4 h": {"trend": 4.0},
    "trend linear": {"trend": "linear"},
    "smooth 0.2 h": {"smooth": 0.2},
}
QUANTITIES = {"perimeter": "perimeters", "area": "areas"}


def default_data() -> Path:
    env = os.environ.get(DATA_ENV)
    return Path(env) if env else DEFAULT_DATA


def _table_rows(table, info):
    return [{"cell": int(r["cell"]), "t0": round(float(r["t0"]), 4),
             "duration": round(float(r["duration"]), 4),
             "amplitude": round(float(r["amplitude"]), 4), "fraction": float(r["fraction"]),
             "t_min": p["t_min"], "depth": round(p["depth"], 4),
             "significance": round(p["significance"], 2), "end": p["end"]}
            for r, p in zip(table, info["pulses"])]


def _summary(cmp) -> dict:
    keys = ("n_found", "n_reference", "found", "missed", "spurious", "t0_error",
            "duration_error")
    out = {k: cmp[k] for k in keys}
    for k in ("t0_error", "duration_error"):
        out[k] = None if out[k] is None else round(out[k], 4)
    rel = [abs(v) for v in cmp["duration_relative_errors"] if v is not None]
    out["duration_relative_error"] = round(float(np.mean(rel)), 4) if rel else None
    out["t0_within_frame"] = int(sum(abs(v) <= FRAME + 1e-9 for v in cmp["t0_errors"]))
    out["t0_bias"] = round(float(np.mean(cmp["t0_errors"])), 4) if cmp["t0_errors"] else None
    out["duration_bias"] = (round(float(np.mean(cmp["duration_errors"])), 4)
                            if cmp["duration_errors"] else None)
    return out


def analyse(tracked) -> dict:
    """Every detection and comparison of this study, as a JSON-able dict."""
    frames = np.isfinite(tracked.perimeters[:, tracked.inner_cells]).all(axis=1)
    times = tracked.times[frames]
    cells = tracked.inner_cells
    res = {"frames": int(frames.sum()), "t_end": float(times[-1]),
           "cells": [int(c) for c in cells], "tolerance": TOLERANCE, "quantities": {}}
    for quantity, attr in QUANTITIES.items():
        series = getattr(tracked, attr)[frames]
        reference = tracked.pulses[quantity]
        q = {"reference": [{"cell": int(r["cell"]), "t0": float(r["t0"]),
                            "duration": float(r["duration"]),
                            "amplitude": float(r["amplitude"]), "on": bool(r["on"])}
                           for r in reference]}
        table, info = detect_pulses(times, series, cells=cells, quantity=quantity)
        cmp = compare_tables(table, reference, tolerance=TOLERANCE, cells=cells)
        q["settings"] = info["settings"]
        q["noise"] = {str(c): None if e["noise"] is None else round(e["noise"], 5)
                      for c, e in info["cells"].items()}
        q["detected"] = _table_rows(table, info)
        q["comparison"] = {**_summary(cmp), "matches": cmp["matches"],
                           "amplitude_ratios": cmp["amplitude_ratios"],
                           "missed_pulses": cmp["missed_pulses"],
                           "spurious_pulses": cmp["spurious_pulses"]}
        spurious_cells = {p["cell"] for p in cmp["spurious_pulses"]}
        q["spurious_in_pulsing_cells"] = int(sum(
            1 for p in cmp["spurious_pulses"] if p["cell"] in set(reference["cell"].tolist())))
        q["cells_with_spurious"] = len(spurious_cells)
        q["thresholds"] = []
        for k in THRESHOLDS:
            tab, _ = detect_pulses(times, series, cells=cells, quantity=quantity, threshold=k)
            q["thresholds"].append({"threshold": k, **_summary(
                compare_tables(tab, reference, tolerance=TOLERANCE, cells=cells))})
        q["variants"] = []
        for name, kw in VARIANTS.items():
            tab, _ = detect_pulses(times, series, cells=cells, quantity=quantity, **kw)
            q["variants"].append({"variant": name, "settings": kw, **_summary(
                compare_tables(tab, reference, tolerance=TOLERANCE, cells=cells))})
        res["quantities"][quantity] = q
    return res


# --------------------------------------------------------------------------------- README
def _f(v, fmt=".2f"):
    return "—" if v is None else format(v, fmt)


def _row(label, s):
    return (f"| {label} | {s['found']} / {s['n_reference']} | {s['missed']} | {s['spurious']} "
            f"| {_f(s['t0_error'])} | {s['t0_within_frame']} | {_f(s['t0_bias'], '+.2f')} "
            f"| {_f(s['duration_error'])} "
            f"| {_f(s['duration_bias'], '+.2f')} | {_f(s['duration_relative_error'], '.0%')} |")


HEAD = ("| {what} | found | missed | spurious | t0 error [h] | t0 within 0.2 h | t0 bias [h] "
        "| dT error [h] | dT bias [h] | dT error (relative) |\n"
        "|---|---|---|---|---|---|---|---|---|---|")


def readme_blocks(R) -> dict[str, str]:
    """The README's generated tables, from the JSON of a run."""
    Q = R["quantities"]
    summary = [HEAD.format(what="series (reference table)")]
    for q, ref in (("perimeter", "pulsoPer.txt"), ("area", "pulso.txt")):
        summary.append(_row(f"{q} ({ref})", Q[q]["comparison"]))
    sweep = [HEAD.format(what="threshold")]
    for q in Q:
        for s in Q[q]["thresholds"]:
            mark = " (default)" if s["threshold"] == 3.0 else ""
            sweep.append(_row(f"{q}, {s['threshold']:g}{mark}", s))
    variants = [HEAD.format(what="settings (threshold 3)")]
    for q in Q:
        for s in Q[q]["variants"]:
            variants.append(_row(f"{q}, {s['variant']}", s))
    pulses = ["| cell | authors t0 / dT [h] | perimeter t0 / dT [h] | C1 found / authors "
              "| area t0 / dT [h] |", "|---|---|---|---|---|"]
    per = {m["cell"]: (m, r) for m, r in zip(Q["perimeter"]["comparison"]["matches"],
                                              Q["perimeter"]["comparison"]["amplitude_ratios"])}
    area = {m["cell"]: m for m in Q["area"]["comparison"]["matches"]}
    for ref in sorted(Q["perimeter"]["reference"], key=lambda r: (r["t0"], r["cell"])):
        c = ref["cell"]
        p = per.get(c)
        a = area.get(c)
        pulses.append(
            f"| {c} | {ref['t0']:.1f} / {ref['duration']:.1f} | "
            + (f"{p[0]['t0_found']:.2f} / {p[0]['duration_found']:.2f} | {_f(p[1])} | "
               if p else "missed | — | ")
            + (f"{a['t0_found']:.2f} / {a['duration_found']:.2f} |" if a else "missed |"))
    spur = ["| series | spurious pulses (cell: t0 / dT [h], significance) |", "|---|---|"]
    for q in Q:
        det = {(d["cell"], round(d["t0"], 4)): d for d in Q[q]["detected"]}
        items = []
        for s in Q[q]["comparison"]["spurious_pulses"]:
            d = det.get((s["cell"], round(s["t0"], 4)))
            sig = f", {d['significance']:.1f}" if d else ""
            items.append(f"{s['cell']}: {s['t0']:.2f} / {s['duration']:.2f}{sig}")
        spur.append(f"| {q} | " + "; ".join(items) + " |")
    return {"summary": "\n".join(summary), "thresholds": "\n".join(sweep),
            "variants": "\n".join(variants), "pulses": "\n".join(pulses),
            "spurious": "\n".join(spur)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=default_data(),
                    help=f"killifish data directory (default: ${DATA_ENV}, else "
                         f"{DEFAULT_DATA})")
    args = ap.parse_args(argv)
    if not (args.data / "pulsoPer.txt").is_file():
        sys.exit(f"studies/pulse_detection/run.py: no killifish data at {args.data} (give "
                 f"--data DIR or set {DATA_ENV}); nothing run")
    prov = artefacts.provenance(
        t1="not applicable: no simulation (a detector on measured series)",
        solver="not applicable: no simulation", data=str(args.data), tolerance_h=TOLERANCE)
    R = analyse(load_killifish(args.data))
    out = HERE / "results.json"
    out.write_text(json.dumps(artefacts.with_provenance(R, prov), indent=1) + "\n",
                   encoding="utf-8")
    print(f"wrote {out}")
    for name, text in readme_blocks(R).items():
        if artefacts.write_block(HERE / "README.md", name, text,
                                 source="run.py from results.json"):
            print(f"README.md: table {name} rewritten")
    for q, s in ((q, R["quantities"][q]["comparison"]) for q in QUANTITIES):
        print(f"{q}: found {s['found']} of {s['n_reference']}, missed {s['missed']}, spurious "
              f"{s['spurious']}, t0 error {_f(s['t0_error'])} h, dT error "
              f"{_f(s['duration_error'])} h")


if __name__ == "__main__":
    main()
