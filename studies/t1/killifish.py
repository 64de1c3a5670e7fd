"""T1 study, killifish part: the replay's T1 (edge 21-0 of cell 7) against rtol and dt, the
sensitivity of the outcome to l_T1 and l_new, and the cost of the events.

    python studies/t1/killifish.py [--data DIR] [--out DIR] [--quick] [--plot-only]

The tracked killifish EVL is read from ``--data`` (default ``../shared/data/killifish`` next to
the repository) and never copied here. The replay: the paper's final parameters
(``PAPER_PARAMETERS``), every non-border vertex free, 0-11 h, T1s at the ``[t1]`` defaults
(l_T1 = 0.01, l_new = 0.015 x the mean initial edge of the modelled cells, 60.5 um: 0.605 and
0.908 um). Measured:

(a) the T1 times against ``rtol`` = ``atol`` = 1e-4 ... 1e-9 for IDA on the DAE (the replay's
    default solver, ``REPLAY_OPTIONS``) and CVODE BDF on the constrained ODE (GMRES,
    difference-quotient products, projection: ``replay_options("cvode-bdf", rtol)``), against
    a reference IDA rtol = 1e-10 (CVODE BDF 1e-10 as a cross-check), with the fitted order
    (least-squares log-log slope of |t - t_ref| against rtol); and against ``dt`` for explicit
    Euler (the paper's and the peers' scheme: the edge is swapped at the end of the first step
    at which it is below l_T1), dt = 0.04 ... 0.0025 h. T1s are matched to the reference's by
    their four cells. E1 + E2 (the paper's goodness of fit, frames 1..55, 39 inner cells) of
    every run.
(b) E1 + E2, the T1 times and n_t1 against l_T1 in {0.005, 0.01, 0.02, 0.05, 0.1} and
    l_new / l_T1 in {1.5, 2, 3}, for IDA at the default rtol 1e-6 and for Euler dt = 0.01
    (the two large l_T1 are beyond the brief's grid: they are where Euler's step can see the
    edge at all).
(c) the cost: wall time (best of 3, interleaved) and step/RHS counts of the default replay with
    T1 events on and off, to 11 h (off stops at the collapse at 7.126 h) and both to 7.0 h
    (before the T1).

Writes ``results_killifish.json`` (T1 times, scores, counters: no measured values),
``tables_killifish.md`` and ``t1_times_killifish.png`` next to this file (or in ``--out``;
``--quick``: four runs to 7.2 h and two to 3 h, ``*_quick.*``, < 20 s). The whole study takes
about 15 min on one (shared) core.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from vertexpulse.paper import PAPER_PARAMETERS, build_replay, load_killifish, replay, \
    replay_options
from vertexpulse.solve import T1Options

# the planar study's least-squares order (this script's folder is first on sys.path)
from run import order

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "killifish"

RTOLS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
RTOL_REF = 1e-10
METHODS = ("ida", "cvode-bdf")
DTS = (0.04, 0.02, 0.01, 0.005, 0.0025, 0.00125, 0.000625)
#: The brief's steps are the first five; the last two, to see Euler's order.
L_T1 = (0.005, 0.01, 0.02, 0.05, 0.1)
RATIOS = (1.5, 2.0, 3.0)
SENS_SOLVERS = {"ida 1e-6": ("ida", None), "euler 0.01": ("euler", 0.01)}
T_FULL = 11.0
T_COST = 7.0
REPEATS = 3

QUICK = {"rtols": (1e-5,), "rtol_ref": 1e-7, "methods": ("ida",), "dts": (0.01,),
         "l_t1": (0.1,), "ratios": (1.5,), "sens": ("euler 0.01",), "t_final": 7.2,
         "t_cost": (3.0,), "repeats": 1}


def options_of(method, x):
    """Solver options: ``x`` is rtol (IDA, CVODE) or dt (Euler); None: the replay default."""
    if method == "euler":
        return replay_options("euler", dt=x)
    return replay_options(method, rtol=x)


def run(tracked, method, x, *, t1=None, t_final=T_FULL):
    """One replay of the paper's final set; a dict of its T1s, scores and counters."""
    rep = build_replay(tracked, PAPER_PARAMETERS, t_final=t_final)
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traj, ds = replay(rep, options_of(method, x), t1=t1)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ev = [e.named(rep.vertices, rep.cells) for e in traj.t1_events]
    t_end = float(traj.times[-1])
    stop = re.search(r"t = ([0-9.eE+-]+)", traj.message or "")
    if traj.status != "success" and stop:         # where it stopped, past the last output
        t_end = float(stop.group(1).rstrip("."))
    return {"method": method, "x": x, "status": traj.status, "message": traj.message,
            "t_end": t_end, "n_t1": len(ev),
            "t1_time": [float(e.time) for e in ev],
            "t1_vertices": [list(e.vertices) for e in ev],
            "t1_cells": [list(e.cells) for e in ev],
            "n_flip_flops": int(traj.n_flip_flops),
            "E1": float(ds.attrs["E1"]), "E2": float(ds.attrs["E2"]),
            "E_frames": ds.attrs["E_frames"], "steps": int(traj.counters["steps"]),
            "rhs_evals": int(traj.counters["rhs_evals"]),
            "solver_wall_s": float(traj.wall_time), "wall_s": wall, "cpu_s": cpu,
            "l_T1_um": float(ds.attrs["l_T1_um"]), "l_new_um": float(ds.attrs["l_new_um"])}


def matched(r, ref_cells):
    """The run's T1 times at the reference's T1s (by their four cells; NaN where absent)."""
    by = {}
    for t, c in zip(r["t1_time"], r["t1_cells"]):
        by.setdefault(frozenset(c), t)
    return [by.get(frozenset(c), math.nan) for c in ref_cells]


def say(label, r):
    t1 = ", ".join(f"{t:.7f} h edge {v[0]}-{v[1]}" for t, v in zip(r["t1_time"],
                                                                    r["t1_vertices"]))
    print(f"  {label}: {r['status']} t = {r['t_end']:.4g} h, n_t1 {r['n_t1']} ({t1}), "
          f"E1+E2 {r['E1'] + r['E2']:.6g}, {r['steps']} steps, {r['wall_s']:.1f} s", flush=True)


def convergence(tracked, rtols, rtol_ref, methods, dts, t_final):
    """(a): the reference, then T1 times against rtol (per method) and against dt (Euler)."""
    ref = run(tracked, "ida", rtol_ref, t_final=t_final)
    say(f"reference ida {rtol_ref:g}", ref)
    out = {"ref": ref, "rtol_ref": rtol_ref, "rtol": {}, "dt": {}}
    if "cvode-bdf" in methods:
        out["ref_cvode"] = run(tracked, "cvode-bdf", rtol_ref, t_final=t_final)
        say(f"cross-check cvode-bdf {rtol_ref:g}", out["ref_cvode"])
    ref_cells, t_ref = ref["t1_cells"], np.array(ref["t1_time"])
    for m in methods:
        rows = []
        for r in rtols:
            row = run(tracked, m, r, t_final=t_final)
            row["error"] = (np.array(matched(row, ref_cells)) - t_ref).tolist()
            say(f"{m} rtol {r:g}", row)
            rows.append(row)
        err = np.array([row["error"] for row in rows]).reshape(len(rtols), len(t_ref))
        out["rtol"][m] = {"runs": rows, "order": [order(rtols, err[:, k])
                                                  for k in range(len(t_ref))],
                          "order_1e5": [order(rtols[1:], err[1:, k])
                                        for k in range(len(t_ref))]}
    rows = []
    for dt in dts:
        row = run(tracked, "euler", dt, t_final=t_final)
        row["error"] = (np.array(matched(row, ref_cells)) - t_ref).tolist()
        say(f"euler dt {dt:g}", row)
        rows.append(row)
    err = np.array([row["error"] for row in rows]).reshape(len(dts), len(t_ref))
    out["dt"] = {"runs": rows, "order": [order(dts, err[:, k]) for k in range(len(t_ref))]}
    return out


def sensitivity(tracked, l_t1s, ratios, solvers, t_final):
    """(b): outcome against l_T1 and l_new / l_T1 per solver."""
    rows = []
    for name in solvers:
        method, x = SENS_SOLVERS[name]
        for lt in l_t1s:
            for ra in ratios:
                row = run(tracked, method, x, t_final=t_final,
                          t1=T1Options(threshold=lt, new_length=lt * ra))
                row.update(solver=name, l_T1=lt, ratio=ra)
                say(f"{name} l_T1 {lt:g} l_new/l_T1 {ra:g}", row)
                rows.append(row)
    return rows


def cost(tracked, ends, repeats):
    """(c): the default replay with T1 events on and off, to each time of ``ends``;
    interleaved, best of ``repeats``."""
    cases = [(on, tf) for tf in ends for on in (True, False)]
    samples = {case: [] for case in cases}
    for _ in range(repeats):
        for on, tf in cases:
            samples[(on, tf)].append(run(tracked, "ida", None, t_final=tf,
                                         t1=T1Options(enabled=on)))
    rows = []
    for (on, tf), runs in samples.items():
        r = dict(min(runs, key=lambda s: s["solver_wall_s"]))
        r.update(t1_on=on, t_final=tf, cpu_best_s=min(s["cpu_s"] for s in runs),
                 walls=[[s["solver_wall_s"], s["wall_s"], s["cpu_s"]] for s in runs])
        say(f"cost T1s {'on' if on else 'off'} to {tf:g} h (best of {repeats})", r)
        rows.append(r)
    return rows


# ------------------------------------------------------------------------------ tables
def fmt(x, spec):
    return "—" if x is None or not np.isfinite(x) else format(x, spec)


def _t1s(r):
    if not r["n_t1"]:
        return "none"
    return "; ".join(f"{t:.7f} ({v[0]}–{v[1]})" for t, v in zip(r["t1_time"],
                                                                 r["t1_vertices"]))


def _status(r):
    return "11 h" if r["status"] == "success" else f"**stops {r['t_end']:.3f} h**"


def tables(R) -> str:
    a = R["a"]
    ref = a["ref"]
    L = ["# T1 study, killifish replay (`studies/t1/killifish.py`): measured numbers", "",
         f"Paper's final parameters, inner vertices free, 0–{R['t_final']:g} h, l_T1 = "
         f"{ref['l_T1_um']:.4g} µm, l_new = {ref['l_new_um']:.4g} µm (`[t1]` defaults 0.01, "
         f"0.015 × the mean initial edge). E1 + E2: frames {ref['E_frames']}, 39 inner cells.",
         "", f"## (a) reference IDA rtol = atol = {a['rtol_ref']:g}", "",
         "| run | n_t1 | T1 times [h] (edge, tracked ids) | cells (lose, lose, gain, gain) | "
         "E1 + E2 | steps | wall [s] |", "|---|---|---|---|---|---|---|"]
    for lab, r in (("IDA", ref), ("CVODE BDF (cross-check)", a.get("ref_cvode"))):
        if r is None:
            continue
        L.append(f"| {lab} {a['rtol_ref']:g} | {r['n_t1']} | {_t1s(r)} | "
                 f"{'; '.join(str(tuple(c)) for c in r['t1_cells'])} | "
                 f"{r['E1'] + r['E2']:.6f} | {r['steps']} | {r['wall_s']:.1f} |")
    if a.get("ref_cvode") and a["ref_cvode"]["n_t1"] and ref["n_t1"]:
        d = a["ref_cvode"]["t1_time"][0] - ref["t1_time"][0]
        L += ["", f"CVODE BDF − IDA at {a['rtol_ref']:g}, first T1: {d:+.2e} h."]
    n = ref["n_t1"]
    head = " | ".join(f"T1 {k} − t_ref [h]" for k in range(n))
    L += ["", "## (a) T1 time against rtol (rtol = atol)", "",
          f"| method | rtol | n_t1 | {head} | E1 + E2 | status | steps | RHS | wall [s] |",
          "|---|---|---|" + "---|" * n + "---|---|---|---|---|"]
    for m, d in a["rtol"].items():
        for r in d["runs"]:
            L.append(f"| {m} | {r['x']:g} | {r['n_t1']} | "
                     + " | ".join(fmt(e, "+.2e") for e in r["error"])
                     + f" | {r['E1'] + r['E2']:.6f} | {_status(r)} | {r['steps']} | "
                       f"{r['rhs_evals']} | {r['wall_s']:.1f} |")
    rt = [r["x"] for r in next(iter(a["rtol"].values()))["runs"]]
    L += ["", "Fitted order in rtol (log-log slope of |t − t_ref|):", "",
          "| method | fitted on | " + " | ".join(f"T1 {k}" for k in range(n)) + " |",
          "|---|---|" + "---|" * n]
    for m, d in a["rtol"].items():
        L.append(f"| {m} | {max(rt):g} … {min(rt):g} | "
                 + " | ".join(fmt(o, ".2f") for o in d["order"]) + " |")
        if len(rt) > 2:
            L.append(f"| {m} | {sorted(rt)[-2]:g} … {min(rt):g} | "
                     + " | ".join(fmt(o, ".2f") for o in d["order_1e5"]) + " |")
    L += ["", "## (a) Euler: T1 time against dt (detected at step ends)", "",
          f"| dt [h] | n_t1 | T1 times (edge) | {head} | E1 + E2 | status |",
          "|---|---|---|" + "---|" * n + "---|---|"]
    for r in a["dt"]["runs"]:
        L.append(f"| {r['x']:g} | {r['n_t1']} | {_t1s(r)} | "
                 + " | ".join(fmt(e, "+.2e") for e in r["error"])
                 + f" | {fmt(r['E1'] + r['E2'], '.6f')} | {_status(r)}"
                   f"{'' if r['status'] == 'success' else ': ' + r['message'][:90]} |")
    L += ["", "Fitted order in dt (over the steps that found the T1): "
          + ", ".join(fmt(o, ".2f") for o in a["dt"]["order"]) + "."]
    L += ["", "## (b) outcome against l_T1 and l_new (relative to the mean initial edge)", "",
          "| solver | l_T1 | l_T1 [µm] | l_new/l_T1 | n_t1 | T1 times [h] (edge) | E1 | E2 | "
          "E1 + E2 | status |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in R["b"]:
        L.append(f"| {r['solver']} | {r['l_T1']:g} | {r['l_T1_um']:.3g} | {r['ratio']:g} | "
                 f"{r['n_t1']} | {_t1s(r)} | {r['E1']:.6f} | {r['E2']:.6f} | "
                 f"{r['E1'] + r['E2']:.6f} | {_status(r)} |")
    L += ["", f"## (c) cost of the events (IDA, rtol 1e-6): best of {R['repeats']}, "
          "interleaved", "",
          "Solver wall: the driver's integration time; replay wall: `replay()` as a whole "
          "(with the dataset and E1/E2), of the sample with the best solver wall; replay CPU: "
          "the process's CPU time of `replay()`, best sample (less sensitive to other load on "
          "a shared machine).", "",
          "| T1 events | t_final [h] | reached | n_t1 | steps | RHS | solver wall [s] | "
          "replay wall [s] | replay CPU [s] | all samples (solver wall / CPU) [s] |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in R["c"]:
        L.append(f"| {'on' if r['t1_on'] else 'off'} | {r['t_final']:g} | "
                 f"{_status(r) if r['status'] != 'success' else format(r['t_end'], 'g') + ' h'}"
                 f" | {r['n_t1']} | {r['steps']} | {r['rhs_evals']} | "
                 f"{r['solver_wall_s']:.3f} | {r['wall_s']:.3f} | {r['cpu_best_s']:.3f} | "
                 + ", ".join(f"{w[0]:.2f} / {w[2]:.2f}" for w in r["walls"]) + " |")
    L += ["", f"Whole study: {R['compute_s']:.0f} s (" + ", ".join(
        f"({k}) {v:.0f} s" for k, v in R.get("part_s", {}).items()) + ", on a shared machine)."]
    return "\n".join(L) + "\n"


# ---------------------------------------------------------------------- README blocks
def _e(x, spec="+.1e"):
    """+1.0e-4, −6.4e-6 (the README's style); '—' for NaN."""
    if x is None or not np.isfinite(x):
        return "—"
    mant, exp = format(x, spec).split("e")
    return f"{mant.replace('-', '−')}e{int(exp)}"


def readme_blocks(R) -> dict[str, str]:
    """The README's killifish tables (a) rtol, (a) dt, (b), (c), from the JSON of a full run."""
    a = R["a"]
    names = {"ida": "IDA: t − t_ref [h]", "cvode-bdf": "CVODE BDF"}
    rts = [r["x"] for r in next(iter(a["rtol"].values()))["runs"]]
    rt = ["| rtol | " + " | ".join(_e(x, ".0e").replace("+", "") for x in rts)
          + f" | order ({_e(max(rts), '.0e')} … {_e(min(rts), '.0e')}) |".replace("+", ""),
          "|---|" + "---|" * (len(rts) + 1)]
    for m, d in a["rtol"].items():
        cells = [_e(r["error"][0]) if r["n_t1"] == 1 else f"n_t1 = {r['n_t1']}"
                 for r in d["runs"]]
        rt.append(f"| {names.get(m, m)} | " + " | ".join(cells) + f" | **{d['order'][0]:.2f}** |")
    runs = a["dt"]["runs"]
    head = [f"**{r['x']:g} (paper)**" if r["x"] == 0.01 else f"{r['x']:g}" for r in runs]
    dt = ["| dt [h] | " + " | ".join(head) + " |", "|---|" + "---|" * len(runs)]
    ok = [r["status"] == "success" for r in runs]
    dt.append("| n_t1 | " + " | ".join(str(r["n_t1"]) if o else "—"
                                       for r, o in zip(runs, ok)) + " |")
    cells = []
    for r, o in zip(runs, ok):
        if not o:
            what = "cell inverted" if "inverted" in (r["message"] or "") else "stopped"
            cells.append(f"unstable ({what} at {r['t_end']:g} h)")
        elif not r["n_t1"]:
            cells.append("no T1")
        else:
            cells.append(f"{_e(r['error'][0])} ({abs(r['error'][0]) / r['x']:.2f} dt)")
    dt.append("| t − t_ref [h] | " + " | ".join(cells) + " |")
    dt.append("| E1 + E2 | " + " | ".join(f"{r['E1'] + r['E2']:.6f}" if o else ""
                                          for r, o in zip(runs, ok)) + " |")
    b = R["b"]
    l_t1 = sorted({r["l_T1"] for r in b})
    ratios = sorted({r["ratio"] for r in b})
    um = {r["l_T1"]: r["l_T1_um"] for r in b}
    pick = {(r["solver"], r["l_T1"], r["ratio"]): r for r in b}

    def score(r):
        if r["status"] != "success":
            ff = f", {r['n_flip_flops']} flip-flops" if r["n_flip_flops"] else ""
            return f"stops {r['t_end']:.2f} h{ff}"
        return f"{r['E1'] + r['E2']:.6f}" + (f" ({r['n_t1']} T1s)" if r["n_t1"] > 1 else "")

    sens = ["| l_T1 (µm) | " + " | ".join(f"{x:g} ({um[x]:.2f})" for x in l_t1) + " |",
            "|---|" + "---|" * len(l_t1)]
    for solver, label in (("ida 1e-6", "IDA"), ("euler 0.01", "Euler 0.01")):
        if not any(k[0] == solver for k in pick):
            continue
        first = []
        for x in l_t1:
            r = pick.get((solver, x, 1.5))
            first.append("—" if r is None or not r["t1_time"] else
                         f"{r['t1_time'][0]:.4f}" + (f" ({r['n_t1']} T1s)" if r["n_t1"] > 1
                                                      else ""))
        sens.append(f"| {label}: first T1 time [h], l_new = 1.5 l_T1 | " + " | ".join(first)
                    + " |")
        sens.append(f"| {label}: E1 + E2, l_new = " + " / ".join(f"{q:g}" for q in ratios)
                    + " l_T1 | " + " | ".join(
                        " / ".join(score(pick[(solver, x, q)]) if (solver, x, q) in pick
                                   else "—" for q in ratios) for x in l_t1) + " |")
    cost = ["| T1 events | to | reached | n_t1 | steps | RHS | replay CPU [s] | replay wall [s] |",
            "|---|---|---|---|---|---|---|---|"]
    for r in R["c"]:
        reached = (f"{r['t_end']:g} h" + (f" (T1 at {r['t1_time'][0]:.4f} h)" if r["t1_time"]
                                          else "")
                   if r["status"] == "success" else f"**stops {r['t_end']:.4g} h**")
        cost.append(f"| {'on' if r['t1_on'] else 'off'} | {r['t_final']:g} h | {reached} | "
                    f"{r['n_t1']} | {r['steps']} | {r['rhs_evals']} | {r['cpu_best_s']:.2f} | "
                    f"{r['wall_s']:.2f} |")
    return {"killifish-rtol": "\n".join(rt), "killifish-dt": "\n".join(dt),
            "killifish-sensitivity": "\n".join(sens), "killifish-cost": "\n".join(cost)}


#: What the study records as its T1 and solver settings.
T1_SETTINGS = ("package defaults (enabled, l_T1 0.01, l_new 0.015 x the mean initial edge) in "
               "(a); (b) varies l_T1 and l_new (keys l_T1, ratio); (c) compares on and off "
               "(key t1_on)")
SOLVER_SETTINGS = ("per run (keys method and x: rtol = atol, or Euler's dt): IDA on the DAE, "
                   "CVODE BDF on the constrained ODE (GMRES, dq, projection), Euler; reference "
                   "IDA rtol 1e-10")


# ------------------------------------------------------------------------------ figure
def figure(R, path, prov=None):
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    a = R["a"]
    t_ref = a["ref"]["t1_time"]
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3)
    for (m, d), mk in zip(a["rtol"].items(), ("o", "s")):
        rt = [r["x"] for r in d["runs"]]
        for k in range(len(t_ref)):
            err = [abs(r["error"][k]) for r in d["runs"]]
            ax1.loglog(rt, err, "-", marker=mk, label=f"{m} (order {d['order'][k]:.2f})")
    rt = np.array([r["x"] for r in next(iter(a["rtol"].values()))["runs"]])
    ax1.loglog(rt, rt, "k:", lw=1, label="|error| = rtol [h]")
    ax1.set_xlabel("rtol = atol")
    ax1.set_ylabel("|t_T1 − t_ref| [h]")
    ax1.set_title(f"located T1 (edge 21–0), ref. IDA {a['rtol_ref']:g}", fontsize=9)
    ax1.legend(fontsize=7)
    runs = a["dt"]["runs"]
    dts = np.array([r["x"] for r in runs])
    for k in range(len(t_ref)):
        err = np.array([abs(r["error"][k]) for r in runs])
        ax2.loglog(dts, err, "-o", label="Euler, T1 at a step end")
    ax2.loglog(dts, dts, "k:", lw=1, label="|error| = dt")
    lo = ax2.get_ylim()[0]
    for r in runs:
        if r["status"] != "success":
            ax2.axvline(r["x"], color="r", ls="--", lw=0.8)
            ax2.text(r["x"], lo * 2, " unstable", color="r", fontsize=7, rotation=90,
                     va="bottom", ha="right")
        elif not r["n_t1"]:
            ax2.axvline(r["x"], color="tab:orange", ls="--", lw=0.8)
            ax2.text(r["x"], lo * 2, " no T1", color="tab:orange", fontsize=7, rotation=90,
                     va="bottom", ha="right")
    ax2.set_xticks(dts, [f"{d:g}" for d in dts], rotation=45, fontsize=7)
    ax2.xaxis.set_minor_formatter(NullFormatter())
    ax2.set_xlabel("dt [h]")
    ax2.set_ylabel("|t_T1 − t_ref| [h]")
    ax2.set_title("Euler (the peers' way)", fontsize=9)
    ax2.legend(fontsize=7)
    stopped = []
    for name, mk in zip(sorted({r["solver"] for r in R["b"]}), ("o", "s")):
        for ra, ls in zip(sorted({r["ratio"] for r in R["b"]}), ("-", "--", ":")):
            rows = [r for r in R["b"] if r["solver"] == name and r["ratio"] == ra]
            stopped += [f"{name}, l_T1 {r['l_T1']:g}, l_new {ra:g} l_T1: stops "
                        f"{r['t_end']:.2f} h" for r in rows if r["status"] != "success"]
            rows = [r for r in rows if r["status"] == "success"]
            ax3.semilogx([r["l_T1"] for r in rows], [r["E1"] + r["E2"] for r in rows], ls,
                         marker=mk, label=f"{name}, l_new = {ra:g} l_T1")
            for r in rows:
                if ra == 1.5 or r["n_t1"] > 1:
                    ax3.annotate(str(r["n_t1"]), (r["l_T1"], r["E1"] + r["E2"]), fontsize=7,
                                 xytext=(3, 3 if ra == 1.5 else -9), textcoords="offset points")
    if stopped:
        ax3.text(0.02, 0.5, "not drawn:\n" + "\n".join(stopped), transform=ax3.transAxes,
                 fontsize=6, va="center")
    ax3.set_xlabel("l_T1 / mean initial edge")
    ax3.set_ylabel("E1 + E2 (frames 1..55)")
    ax3.set_title("outcome against l_T1 and l_new (labels: n_t1)", fontsize=9)
    ax3.legend(fontsize=7)
    fig.savefig(path, dpi=130, metadata=artefacts.png_metadata(prov) if prov else None)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--quick", action="store_true", help="four runs to 7.2 h, two to 3 h (< 20 s)")
    ap.add_argument("--plot-only", action="store_true",
                    help="redraw the figure and tables from the JSON")
    ap.add_argument("--repeats", type=int, default=REPEATS, help="samples of (c)")
    ap.add_argument("--parts", default="a,b,c",
                    help="measure only these parts (a, b, c); the others are read back from "
                         "the JSON of an earlier run")
    args = ap.parse_args(argv)
    suffix = "_quick" if args.quick else ""
    js = args.out / f"results_killifish{suffix}.json"
    md = args.out / f"tables_killifish{suffix}.md"
    png = args.out / f"t1_times_killifish{suffix}.png"
    if args.plot_only:
        R = json.loads(js.read_text())
    else:
        if not (args.data / "pos_time_sindrift_esfera.txt").exists():
            sys.exit(f"killifish.py: killifish data not found in {args.data} (give --data DIR; "
                     "the data are never copied into the repository)")
        args.out.mkdir(parents=True, exist_ok=True)
        tracked = load_killifish(args.data)
        q = QUICK if args.quick else {}
        parts = set(args.parts.split(","))
        R = json.loads(js.read_text()) if parts != {"a", "b", "c"} else {}
        t_final = q.get("t_final", T_FULL)
        R.update(t_final=t_final, quick=bool(args.quick))
        walls = R.setdefault("part_s", {})
        if "a" in parts:
            print("(a) T1 times against rtol and dt", flush=True)
            t0 = time.perf_counter()
            R["a"] = convergence(tracked, q.get("rtols", RTOLS), q.get("rtol_ref", RTOL_REF),
                                 q.get("methods", METHODS), q.get("dts", DTS), t_final)
            walls["a"] = time.perf_counter() - t0
        if "b" in parts:
            print("(b) sensitivity to l_T1 and l_new", flush=True)
            t0 = time.perf_counter()
            R["b"] = sensitivity(tracked, q.get("l_t1", L_T1), q.get("ratios", RATIOS),
                                 q.get("sens", tuple(SENS_SOLVERS)), t_final)
            walls["b"] = time.perf_counter() - t0
        if "c" in parts:
            print("(c) cost of the events", flush=True)
            t0 = time.perf_counter()
            R["repeats"] = q.get("repeats", args.repeats)
            R["c"] = cost(tracked, q.get("t_cost", (t_final, T_COST)), R["repeats"])
            walls["c"] = time.perf_counter() - t0
        R["compute_s"] = sum(walls.values())
        R = artefacts.with_provenance(R, artefacts.provenance(
            t1=T1_SETTINGS, solver=SOLVER_SETTINGS, data=str(args.data),
            parameters="PAPER_PARAMETERS, free = inner"))
        js.write_text(json.dumps(R, indent=1))
    made = R.get("provenance") or {}
    prov = artefacts.provenance(t1=made.get("t1", T1_SETTINGS),
                                solver=made.get("solver", SOLVER_SETTINGS),
                                source={"file": js.name, "provenance": made})
    md.write_text(artefacts.with_footer(tables(R), prov))
    figure(R, png, prov)
    if not args.quick and args.out.resolve() == HERE:
        for name, text in readme_blocks(R).items():
            artefacts.write_block(HERE / "README.md", name, text,
                                  source=f"studies/t1/killifish.py from {js.name}")
    print(f"wrote {js.name}, {md.name}, {png.name} in {args.out} ({R['compute_s']:.0f} s)")


if __name__ == "__main__":
    main()
