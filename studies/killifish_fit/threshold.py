"""The killifish fit as a function of the T1 threshold l_T1 (issue 20, item 5).

The best accurate fit (``profiles_t1.py``: E1 + E2 = 0.020077 at K_A l0² 22.37, K_P 23.94,
ν_A 1.519, m_A 0.0456, "no T1") drives junction 0–21 to just above l_T1 = 0.01 × the mean
initial edge; the T1-branch refit (stage ``refit`` of ``run.py``, 0.020445) makes the T1. So
the score is two branches that meet where the T1 sets in, and which branch is lower depends on
l_T1. This script measures both as functions of l_T1::

    export VERTEXPULSE_KERNELS=numba      # (as run on 2026-12-24, one process at a time)
    python studies/killifish_fit/threshold.py --stages eval
    python studies/killifish_fit/threshold.py --stages scan,fit_free --fit-nfev 6
    python studies/killifish_fit/threshold.py --stages fit_t1 --fit-nfev 6
    python studies/killifish_fit/threshold.py --stages cells
    python studies/killifish_fit/threshold.py --stages path,branch --fit-nfev 6
    python studies/killifish_fit/threshold.py --stages branch --thresholds 0.005 0.0075 \
        --fit-nfev 14        # (the nfev-6 fits there had not reached the constraint)
    python studies/killifish_fit/threshold.py --stages cells_no_t1
    python studies/killifish_fit/threshold.py --report          # threshold.md / .png only

About 25 min of replays in all on this 2-core machine (one replay 5-7 s with numba kernels);
fit caches in ``--cache`` (default ``/tmp/vertexpulse_threshold_cache``).

Stages (each result is written to ``threshold.json`` as soon as it exists; a rerun skips what
is there):

``eval``
    E1 + E2 of three fixed parameter sets (the no-T1 optimum, the T1-branch refit, the paper's
    final set) with T1s at each l_T1 (``T1Options(threshold=l, new_length=1.5 l)``, relative to
    the mean initial edge; 1.5 is the package default ratio), whether edge 0–21 swaps and
    when; and each set with T1s disabled: its score then does not depend on l_T1, and the
    minimum length of junction 0–21 (over every accepted IDA step, ``integrate(on_step=...)``)
    says below which l_T1 that set is on the no-T1 branch.
``scan``
    The no-T1-side profile points of ``tables_profiles_t1.md`` (each a refit of three globals),
    replayed with T1s disabled: score and minimum junction length. The no-T1 branch at l_T1 is
    bounded above by the lowest score among those whose junction stays above l_T1.
``fit_t1``
    At each l_T1, a few iterations of ``vertexpulse.tracking.fit`` (4 globals, T1s at that l_T1)
    from the T1-branch refit: the T1 branch's optimum and score per l_T1.
``fit_free``
    The 4-global fit with T1s disabled from the no-T1 optimum (one fit, independent of l_T1):
    the no-T1 branch's unconstrained optimum, its score and its minimum junction length (the
    largest l_T1 at which it is a no-T1 optimum).

Scores: ``FitProblem.residuals`` (frames 1..55, the 39 inner cells; a run that stops holds its
last frame), IDA rtol 1e-6 (``REPLAY_OPTIONS``), inner vertices free.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vertexpulse.io import artefacts
from vertexpulse.paper import (PAPER_PARAMETERS, FitProblem, build_replay,  # noqa: E402
                               fan_areas_perimeters, fit, load_killifish, replay)
from vertexpulse.solve import T1Options, integrate  # noqa: E402

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = HERE.parents[1].parent / "shared" / "data" / "killifish"
JSON = HERE / "threshold.json"
GLOBALS4 = ("K_A_l0sq", "K_P", "nu_A", "m_A")
THRESHOLDS = (0.005, 0.0075, 0.01, 0.0125, 0.015, 0.02)
JUNCTION = (0, 21)           # tracked vertex ids of the edge that swaps
NEW_RATIO = 1.5              # l_new / l_T1, the package default (0.015 / 0.01)

SETS = {
    # profiles_t1.py --refit-best (tables_profiles_t1.md), as printed there
    "no_t1_optimum": {"K_A_l0sq": 22.37, "K_P": 23.94, "nu_A": 1.519, "m_A": 0.04562},
    # run.py stage refit, from our earlier fit (profiles_t1.OPTIMUM)
    "t1_refit": {"K_A_l0sq": 22.71007159122549, "K_P": 22.828994333665545,
                 "nu_A": 1.8991725707703992, "m_A": 0.04399351659171909},
    "paper_final": {n: getattr(PAPER_PARAMETERS, n) for n in GLOBALS4},
}

#: The no-T1-side profile points of tables_profiles_t1.md (cost < 0.0202 there): globals.
SCAN = [
    (23.49, 24.01, 1.58, 0.04569), (24.61, 24.09, 1.637, 0.04576), (27.96, 24.42, 1.822, 0.04592),
    (30.2, 23.03, 2.015, 0.04425), (22.63, 17.12, 2.052, 0.0443),
    (22.23, 19.15, 1.826, 0.04593), (22.32, 21.55, 1.654, 0.04577), (22.35, 22.74, 1.581, 0.04569),
    (20.71, 28.82, 1.14, 0.04766), (21.03, 28.04, 1.216, 0.04753), (21.83, 25.69, 1.367, 0.04678),
    (22.08, 24.9, 1.443, 0.04637),
    (22.35, 24.0, 1.579, 0.0365), (22.36, 23.97, 1.552, 0.04106), (22.37, 23.95, 1.534, 0.04334),
]


@dataclass(frozen=True)
class ThresholdProblem(FitProblem):
    """``FitProblem`` whose replays use the T1 options ``t1`` (the package's uses the
    defaults)."""

    t1: T1Options = field(default_factory=T1Options)

    def build(self, x):
        params, pulses = self.unpack(x)
        return build_replay(self.tracked, params, t_final=self.t_final,
                            only_cell=self.only_cell, free=self.free, pulses=pulses,
                            pulse_handling=self.pulse_handling)

    def simulate(self, x):
        return replay(self.build(x), self.options, frames=self.frames, t1=self.t1)


def t1_options(threshold):
    if threshold is None:
        return T1Options(enabled=False)
    return T1Options(threshold=threshold, new_length=NEW_RATIO * threshold)


def problem(tracked, x, threshold):
    base = replace(PAPER_PARAMETERS, **dict(zip(GLOBALS4, map(float, x))))
    return ThresholdProblem(tracked, base, global_names=GLOBALS4, t1=t1_options(threshold))


def junction_minimum(prob, x):
    """Minimum length [µm] (and its time) of junction 0–21, and the minimum of every watched
    edge, over the accepted steps of a replay without T1s."""
    rep = prob.build(x)
    model = rep.model
    edges = np.asarray(model.t1_edges)
    tracked_pairs = np.sort(np.asarray(rep.vertices)[edges], axis=1)
    k = int(np.flatnonzero((tracked_pairs == np.array(JUNCTION)).all(axis=1))[0])
    best = {"len": np.inf, "t": None, "all": np.inf}

    def on_step(info):
        lengths = model.t1_edge_lengths(info.t, info.y)
        if lengths[k] < best["len"]:
            best["len"], best["t"] = float(lengths[k]), float(info.t)
        best["all"] = min(best["all"], float(lengths.min()))

    times = rep.frame_times
    traj = integrate(model, prob.options, times, t_start=float(times[0]),
                     t1=T1Options(enabled=False), on_step=on_step)
    return {"junction_min_um": best["len"], "junction_min_t_h": best["t"],
            "any_edge_min_um": best["all"], "mean_edge_um": float(model.mean_edge_length()),
            "status": str(traj.status)}


def score(prob, x):
    t0 = time.perf_counter()
    _, ds = prob.simulate(np.asarray(x, float))
    r = prob.residuals_of(ds)
    t1s = [{"t_h": float(t), "vertices": [int(v) for v in vv]}
           for t, vv in zip(ds["t1_time"].values, ds["t1_vertices"].values)] \
        if "t1_time" in ds else []
    n = len(r) // 2
    return {"cost": float(r @ r), "E1": float(r[:n] @ r[:n]), "E2": float(r[n:] @ r[n:]),
            "t1s": t1s, "status": str(ds.attrs.get("status")),
            "reached_h": float(ds["time"].values[-1]), "l_T1_um": float(ds.attrs["l_T1_um"]),
            "wall_s": time.perf_counter() - t0}


# ---------------------------------------------------------------------------- the JSON store
def load():
    return json.loads(JSON.read_text()) if JSON.is_file() else {}


def save(db, command):
    prov = artefacts.provenance(command, t1=f"varied: threshold in {list(THRESHOLDS)} x the "
                                "mean initial edge, new_length = 1.5 threshold; or disabled",
                                solver="the replay default (IDA rtol 1e-6)")
    db["provenance"] = prov
    tmp = JSON.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(db, indent=1))
    tmp.replace(JSON)


def key(t):
    return "off" if t is None else f"{t:g}"


def stage_eval(tracked, db, command, thresholds):
    ev = db.setdefault("eval", {})
    for name, p in SETS.items():
        x = [p[n] for n in GLOBALS4]
        d = ev.setdefault(name, {"x": x})
        if "off" not in d:
            prob = problem(tracked, x, None)
            d["off"] = score(prob, x)
            d["off"].update(junction_minimum(prob, x))
            save(db, command)
            print(f"[eval {name} T1 off] {d['off']['cost']:.6f}, junction min "
                  f"{d['off']['junction_min_um']:.4f} um at {d['off']['junction_min_t_h']}",
                  flush=True)
        for t in thresholds:
            if key(t) not in d:
                d[key(t)] = score(problem(tracked, x, t), x)
                save(db, command)
                s = d[key(t)]
                print(f"[eval {name} l_T1 {t}] {s['cost']:.6f} T1s {s['t1s']} "
                      f"({s['wall_s']:.1f} s)", flush=True)


def stage_scan(tracked, db, command):
    sc = db.setdefault("scan", [])
    done = {tuple(s["x"]) for s in sc}
    for x in SCAN:
        if tuple(x) in done:
            continue
        prob = problem(tracked, x, None)
        s = score(prob, x)
        s.update(junction_minimum(prob, x))
        s["x"] = list(x)
        sc.append(s)
        save(db, command)
        print(f"[scan {x}] {s['cost']:.6f}, junction min {s['junction_min_um']:.4f} um",
              flush=True)


#: Cell-by-cell C1s fitted with T1s at l_T1 = 0.01 (stage t1cells of run.py, tables_t1.md, at
#: the globals of refit from_earlier): cell: (perimeter C1, medial C1).
CELL_C1 = {12: (0.212, 0.538), 14: (0.0835, 0.158), 17: (0.457, 7.1e-09), 19: (0.472, 0.829),
           22: (0.53, 0.53), 25: (0.523, 1.16), 28: (0.239, 0.477), 29: (0.33, 0.334),
           30: (0.559, 1.06), 31: (0.163, 0.568), 32: (0.491, 0.991), 33: (0.567, 0.578),
           37: (0.736, 1.08), 39: (0.307, 0.32), 44: (0.662, 0.45)}
CELL_THRESHOLDS = (0.005, 0.01, 0.02)


def stage_cells(tracked, db, command, globals_name="t1_refit"):
    """Medial against perimeter at the l_T1 extremes: each pulsing cell alone (``only_cell``)
    replayed at its C1 fitted at l_T1 = 0.01 (not refitted), per activity and l_T1; per-cell
    E1 + E2 and AIC (n = 110, k = 1)."""
    cs = db.setdefault("cells", {}).setdefault(globals_name, {})
    g = SETS[globals_name]
    base = replace(PAPER_PARAMETERS, **g)
    for t in CELL_THRESHOLDS:
        d = cs.setdefault(key(t), {})
        t0 = time.perf_counter()
        for cell, c1s in CELL_C1.items():
            if str(cell) in d:
                continue
            row = {}
            for act, c1 in zip(("perimeter", "medial"), c1s):
                prob = ThresholdProblem(tracked, replace(base, activity=act),
                                        pulse_names=("amplitude",), only_cell=cell,
                                        cells=(cell,), t1=t1_options(t))
                s = score(prob, [c1])
                n = 110
                s["aic"] = n * float(np.log(s["cost"] / n)) + 2
                s["c1"] = c1
                row[act] = s
            d[str(cell)] = row
        save(db, command)
        per = sum(r["perimeter"]["aic"] for r in d.values())
        med = sum(r["medial"]["aic"] for r in d.values())
        wins = sum(r["perimeter"]["aic"] < r["medial"]["aic"] for r in d.values())
        print(f"[cells {globals_name} l_T1 {t}] perimeter wins {wins}/{len(d)}, summed AIC "
              f"{per:.1f} vs {med:.1f} ({time.perf_counter() - t0:.0f} s)", flush=True)


@dataclass(frozen=True)
class BranchProblem(ThresholdProblem):
    """The no-T1 branch at ``l_T1 = limit`` (relative) as a penalised least-squares problem:
    replays with T1s disabled (one integration: the frames' areas and perimeters and the
    minimum length of junction 0–21 over the accepted steps), and one extra residual
    ``weight * max(0, 1.002 limit_um - junction_min) / limit_um`` that keeps the junction
    above l_T1 (the branch ends where it reaches l_T1: there the T1 sets in)."""

    limit: float = 0.01
    weight: float = 3.0

    def evaluate(self, x):
        rep = self.build(x)
        model = rep.model
        edges = np.asarray(model.t1_edges)
        pairs = np.sort(np.asarray(rep.vertices)[edges], axis=1)
        k = int(np.flatnonzero((pairs == np.array(JUNCTION)).all(axis=1))[0])
        best = [np.inf]

        def on_step(info):
            best[0] = min(best[0], float(model.t1_edge_lengths(info.t, info.y)[k]))

        times = rep.frame_times
        traj = integrate(model, self.options, times, t_start=float(times[0]),
                         t1=T1Options(enabled=False), on_step=on_step)
        nt = int(np.sum(np.isin(traj.times, times)))
        pos = np.array(self.tracked.positions[:nt], dtype=float)
        pos[:, rep.vertices] = traj.positions[:nt]
        areas, perims = fan_areas_perimeters(pos, [np.asarray(c) for c in self.tracked.cells],
                                             definition="projected")
        r = self.residuals_from(areas, perims)
        l_um = self.limit * float(model.mean_edge_length())
        return r, best[0], l_um

    def residuals(self, x):
        r, jmin, l_um = self.evaluate(x)
        pen = self.weight * max(0.0, 1.002 * l_um - jmin) / l_um
        return np.concatenate([r, [pen]])


def stage_branch(tracked, db, command, thresholds, max_nfev, cache_dir):
    """The no-T1 branch's optimum per l_T1: penalised fits (``BranchProblem``) from the no-T1
    optimum, checked by a replay with T1s at that l_T1."""
    br = db.setdefault("branch_no_t1", {})
    x0 = [SETS["no_t1_optimum"][n] for n in GLOBALS4]
    for t in thresholds:
        if key(t) in br:
            continue
        base = replace(PAPER_PARAMETERS, **dict(zip(GLOBALS4, map(float, x0))))
        prob = BranchProblem(tracked, base, global_names=GLOBALS4,
                             t1=T1Options(enabled=False), limit=t)
        t0 = time.perf_counter()
        res = fit(prob, cache=cache_dir / f"branch_{key(t)}.npz", max_nfev=max_nfev)
        r, jmin, l_um = prob.evaluate(res.x)
        check = score(problem(tracked, res.x, t), res.x)
        br[key(t)] = {"x0": x0, "x": res.x.tolist(), "cost_penalised": float(res.cost),
                      "cost_t1_off": float(r @ r), "junction_min_um": jmin, "l_T1_um": l_um,
                      "n_evaluations": int(res.n_evaluations), "message": str(res.message),
                      "max_nfev": max_nfev, "wall_s": time.perf_counter() - t0,
                      "with_t1": check}
        save(db, command)
        print(f"[no-T1 branch, l_T1 {t} = {l_um:.4f} um] E1+E2 {r @ r:.6f} (T1s off), junction "
              f"min {jmin:.4f} um at {np.round(res.x, 4).tolist()}; with T1s at l_T1: "
              f"{check['cost']:.6f}, T1s {check['t1s']} ({res.n_evaluations} replays, "
              f"{time.perf_counter() - t0:.0f} s)", flush=True)


def stage_path(tracked, db, command):
    """Scores and junction minima (T1s off) on the line from the no-T1 optimum (s = 0) to the
    T1s-off fit (s = 1), extended beyond the optimum (s < 0)."""
    if "fit_free" not in db:
        return
    pa = db.setdefault("path", [])
    xa = np.array([SETS["no_t1_optimum"][n] for n in GLOBALS4])
    xb = np.array(db["fit_free"]["x"])
    done = {p["s"] for p in pa}
    for sv in (0.0, 0.5, 0.9, -1.0, -2.0):
        if sv in done:
            continue
        x = xa + sv * (xb - xa)
        base = replace(PAPER_PARAMETERS, **dict(zip(GLOBALS4, map(float, x))))
        prob = BranchProblem(tracked, base, global_names=GLOBALS4, t1=T1Options(enabled=False))
        r, jmin, _ = prob.evaluate(x)
        pa.append({"s": sv, "x": x.tolist(), "cost": float(r @ r), "junction_min_um": jmin})
        save(db, command)
        print(f"[path s={sv}] {r @ r:.6f}, junction min {jmin:.4f} um", flush=True)


def run_fit(tracked, x0, threshold, max_nfev, cache):
    prob = problem(tracked, x0, threshold)
    t0 = time.perf_counter()
    res = fit(prob, cache=cache, max_nfev=max_nfev)
    out = {"x0": list(map(float, x0)), "x": res.x.tolist(), "cost0": float(res.cost0),
           "cost": float(res.cost), "n_evaluations": int(res.n_evaluations),
           "message": str(res.message), "max_nfev": max_nfev,
           "ci": res.confidence_intervals().tolist(), "wall_s": time.perf_counter() - t0}
    out["at_fit"] = score(prob, res.x)
    if threshold is None or not out["at_fit"]["t1s"]:
        out["at_fit"].update(junction_minimum(prob, res.x))
    return out


def stage_fit_t1(tracked, db, command, thresholds, max_nfev, cache_dir):
    ft = db.setdefault("fit_t1", {})
    x0 = [SETS["t1_refit"][n] for n in GLOBALS4]
    for t in thresholds:
        if key(t) in ft:
            continue
        ft[key(t)] = run_fit(tracked, x0, t, max_nfev, cache_dir / f"fit_t1_{key(t)}.npz")
        save(db, command)
        f = ft[key(t)]
        print(f"[fit T1 branch, l_T1 {t}] {f['cost0']:.6f} -> {f['cost']:.6f} at "
              f"{np.round(f['x'], 4).tolist()} ({f['n_evaluations']} replays, "
              f"{f['wall_s']:.0f} s; T1s {f['at_fit']['t1s']})", flush=True)


def stage_fit_free(tracked, db, command, max_nfev, cache_dir):
    if "fit_free" in db:
        return
    x0 = [SETS["no_t1_optimum"][n] for n in GLOBALS4]
    db["fit_free"] = run_fit(tracked, x0, None, max_nfev, cache_dir / "fit_free.npz")
    save(db, command)
    f = db["fit_free"]
    print(f"[fit T1s off] {f['cost0']:.6f} -> {f['cost']:.6f} at {np.round(f['x'], 4).tolist()}"
          f", junction min {f['at_fit'].get('junction_min_um')}", flush=True)


# ---------------------------------------------------------------------------- report
def branches(db):
    """Per l_T1: the no-T1 branch (lowest no-T1 score whose junction stays above l_T1) and the
    T1 branch (lowest score with the T1 at that l_T1), from every evaluated point."""
    ev = db.get("eval", {})
    mean_edge = next((d["off"]["mean_edge_um"] for d in ev.values() if "off" in d), None)
    free_pts = []          # (cost, junction min, label, x)
    for name, d in ev.items():
        if "off" in d:
            free_pts.append((d["off"]["cost"], d["off"]["junction_min_um"], name, d["x"]))
    for s in db.get("scan", []):
        free_pts.append((s["cost"], s["junction_min_um"], "profile point", s["x"]))
    for pth in db.get("path", []):
        free_pts.append((pth["cost"], pth["junction_min_um"], "path point", pth["x"]))
    for k, b in db.get("branch_no_t1", {}).items():
        free_pts.append((b["cost_t1_off"], b["junction_min_um"], f"branch fit {k}", b["x"]))
    f = db.get("fit_free")
    if f and "junction_min_um" in f["at_fit"]:
        free_pts.append((f["cost"], f["at_fit"]["junction_min_um"], "fit, T1s off", f["x"]))
    rows = []
    for t in THRESHOLDS:
        k = key(t)
        l_um = t * mean_edge if mean_edge else np.nan
        ok = [p for p in free_pts if p[1] > l_um]
        bf = db.get("branch_no_t1", {}).get(k)
        if bf and not bf["with_t1"]["t1s"]:
            ok.append((bf["with_t1"]["cost"], bf["junction_min_um"], "no-T1 branch fit", bf["x"]))
        nb = min(ok, key=lambda p: p[0]) if ok else None
        t1_pts = []
        for name, d in ev.items():
            if k in d and d[k]["t1s"]:
                t1_pts.append((d[k]["cost"], name, d["x"]))
        ft = db.get("fit_t1", {}).get(k)
        if ft and ft["at_fit"]["t1s"]:
            t1_pts.append((ft["cost"], "T1-branch fit", ft["x"]))
        tb = min(t1_pts, key=lambda p: p[0]) if t1_pts else None
        rows.append({"threshold": t, "l_T1_um": l_um, "no_t1": nb, "t1": tb})
    return rows, free_pts


def fmt_x(x):
    return ", ".join(f"{v:.4g}" for v in x)


def report(db, command):
    rows, free_pts = branches(db)
    ev = db.get("eval", {})
    L = ["# The killifish fit against the T1 threshold l_T1 (written by threshold.py)", "",
         "l_T1 and l_new = 1.5 l_T1 relative to the mean initial edge of the modelled tissue; "
         "E1 + E2 = |r|² of `FitProblem.residuals` (frames 1..55, 39 inner cells), IDA rtol "
         "1e-6, inner vertices free. Parameters: K_A l0², K_P, ν_A, m_A [1/h]. Made by the "
         "commands in `threshold.py`'s docstring (stages eval, scan, fit_free, fit_t1, cells, "
         "path, branch, cells_no_t1, then `--report`); every number here is in "
         "`threshold.json`.", "",
         "## Fixed parameter sets at each l_T1", "",
         "| set | T1s off: E1 + E2 | junction 0–21 min [µm] (at) | "
         + " | ".join(f"l_T1 {t:g}" for t in THRESHOLDS) + " |",
         "|---|---|---|" + "---|" * len(THRESHOLDS)]
    for name, d in ev.items():
        off = d.get("off")
        cells = []
        for t in THRESHOLDS:
            s = d.get(key(t))
            if s is None:
                cells.append("–")
            else:
                tt = ", ".join(f"{e['vertices'][0]}–{e['vertices'][1]} {e['t_h']:.3f} h"
                               for e in s["t1s"]) or "no T1"
                cells.append(f"{s['cost']:.6f} ({tt})")
        L.append(f"| {name} ({fmt_x(d['x'])}) | "
                 + (f"{off['cost']:.6f} | {off['junction_min_um']:.4f} "
                    f"({off['junction_min_t_h']:.3f} h)" if off else "– | –")
                 + " | " + " | ".join(cells) + " |")
    me = next((d["off"]["mean_edge_um"] for d in ev.values() if "off" in d), None)
    if me:
        L += ["", f"Mean initial edge {me:.4f} µm: l_T1 = "
              + ", ".join(f"{t:g} → {t * me:.4f} µm" for t in THRESHOLDS) + "."]
    L += ["", "## The two branches per l_T1 (lowest evaluated point on each)", "",
          "| l_T1 (rel.) | l_T1 [µm] | no-T1 branch: E1 + E2 | its parameters (source) | "
          "T1 branch: E1 + E2 | its parameters (source) | lower |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        nb, tb = r["no_t1"], r["t1"]
        low = "–"
        if nb and tb:
            low = "no T1" if nb[0] < tb[0] else "T1"
        L.append(f"| {r['threshold']:g} | {r['l_T1_um']:.4f} | "
                 + (f"{nb[0]:.6f} | {fmt_x(nb[3])} ({nb[2]}, junction min {nb[1]:.3f} µm)"
                    if nb else "– | –") + " | "
                 + (f"{tb[0]:.6f} | {fmt_x(tb[2])} ({tb[1]})" if tb else "– | –")
                 + f" | {low} |")
    if db.get("scan"):
        L += ["", "## No-T1 side, T1s disabled (profile points of `tables_profiles_t1.md`, "
              "replayed)", "", "| parameters | E1 + E2 (T1s off) | junction 0–21 min [µm] | "
              "any watched edge min [µm] |", "|---|---|---|---|"]
        for s in sorted(db["scan"], key=lambda s: s["cost"]):
            L.append(f"| {fmt_x(s['x'])} | {s['cost']:.6f} | {s['junction_min_um']:.4f} | "
                     f"{s['any_edge_min_um']:.4f} |")
    if db.get("branch_no_t1"):
        L += ["", "## The no-T1 branch per l_T1: penalised fits (T1s off, junction 0–21 kept "
              "above l_T1), checked with T1s on", "",
              "| l_T1 | l_T1 [µm] | E1 + E2 (T1s off) | junction min [µm] | parameters | "
              "replay with T1s at l_T1: E1 + E2, T1s | replays, wall |",
              "|---|---|---|---|---|---|---|"]
        for k, b in sorted(db["branch_no_t1"].items(), key=lambda kb: float(kb[0])):
            w = b["with_t1"]
            t1s = ", ".join(f"{e['vertices'][0]}–{e['vertices'][1]} {e['t_h']:.3f} h"
                            for e in w["t1s"]) or "no T1"
            L.append(f"| {k} | {b['l_T1_um']:.4f} | {b['cost_t1_off']:.6f} | "
                     f"{b['junction_min_um']:.4f} | {fmt_x(b['x'])} | {w['cost']:.6f}, {t1s} | "
                     f"{b['n_evaluations']}, {b['wall_s']:.0f} s |")
    if db.get("path"):
        L += ["", "Line from the no-T1 optimum (s = 0) to the T1s-off fit (s = 1), T1s off: "
              + "; ".join(f"s = {p['s']:g}: {p['cost']:.6f}, junction min "
                          f"{p['junction_min_um']:.4f} µm"
                          for p in sorted(db["path"], key=lambda p: p["s"])) + "."]
    fits = []
    for k, f in db.get("fit_t1", {}).items():
        fits.append((f"T1 branch, l_T1 {k}", f))
    if "fit_free" in db:
        fits.append(("T1s off (no-T1 branch)", db["fit_free"]))
    if fits:
        L += ["", "## Local refits (4 globals, bounded TRF, forward differences)", "",
              "| fit | start → E1 + E2 | parameters (95 % Jacobian CI) | T1s at the fit | "
              "junction min [µm] | replays, wall |", "|---|---|---|---|---|---|"]
        for lab, f in fits:
            ci = ", ".join(f"{v:.4g} [{lo:.3g}, {hi:.3g}]" for v, (lo, hi) in
                           zip(f["x"], f["ci"]))
            t1s = ", ".join(f"{e['vertices'][0]}–{e['vertices'][1]} {e['t_h']:.3f} h"
                            for e in f["at_fit"]["t1s"]) or "none"
            jm = f["at_fit"].get("junction_min_um")
            L.append(f"| {lab} | {f['cost0']:.6f} → {f['cost']:.6f} | {ci} | {t1s} | "
                     f"{'–' if jm is None else f'{jm:.4f}'} | {f['n_evaluations']}, "
                     f"{f['wall_s']:.0f} s ({f['message'][:40]}) |")
    for gname, cs in db.get("cells", {}).items():
        L += ["", f"## Medial against perimeter at the l_T1 extremes (globals {gname}; C1s "
              "fitted at l_T1 0.01, `tables_t1.md`, not refitted)", "",
              "| l_T1 | perimeter lower AIC (cells) | summed AIC perimeter | summed AIC medial | "
              "summed cost perimeter / medial | T1s, or last frame of runs that stop |",
              "|---|---|---|---|---|---|"]
        for k, d in cs.items():
            if not d:
                continue
            per = sum(r["perimeter"]["aic"] for r in d.values())
            med = sum(r["medial"]["aic"] for r in d.values())
            wins = sum(r["perimeter"]["aic"] < r["medial"]["aic"] for r in d.values())
            cp = sum(r["perimeter"]["cost"] for r in d.values())
            cm = sum(r["medial"]["cost"] for r in d.values())
            ev_ = []
            for c, r in d.items():
                for act in ("perimeter", "medial"):
                    s_ = r[act]
                    if s_["t1s"]:
                        ev_.append(f"{c} {act[:3]} T1 {s_['t1s'][0]['t_h']:.2f} h")
                    if s_["reached_h"] < 10.99:
                        ev_.append(f"{c} {act[:3]} stops {s_['reached_h']:.2f} h")
            L.append(f"| {k} | {wins} of {len(d)} | {per:.1f} | {med:.1f} | {cp:.4f} / "
                     f"{cm:.4f} | {'; '.join(ev_) or 'none'} |")
    prov = db.get("provenance") or artefacts.provenance(command, t1="varied", solver="IDA")
    (HERE / "threshold.md").write_text(artefacts.with_footer("\n".join(L), prov))
    print("\n".join(L))
    plot(db, rows, free_pts, prov)


def plot(db, rows, free_pts, prov):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ev = db.get("eval", {})
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    th = np.array(THRESHOLDS)
    for name, d in ev.items():
        if name == "paper_final":
            continue
        ys = [d.get(key(t), {}).get("cost", np.nan) for t in th]
        mk = ["o" if d.get(key(t), {}).get("t1s") else "s" for t in th]
        a.plot(th, ys, "-", lw=0.7, label=f"fixed {name} (filled: T1, open: no T1)")
        for t, y, m in zip(th, ys, mk):
            a.plot(t, y, "o", mfc=None if m == "o" else "none", color=a.lines[-1].get_color())
    nb = [r["no_t1"][0] if r["no_t1"] else np.nan for r in rows]
    tb = [r["t1"][0] if r["t1"] else np.nan for r in rows]
    a.plot(th, nb, "v--", color="tab:green", label="no-T1 branch (best point found)")
    a.plot(th, tb, "^--", color="tab:red", label="T1 branch (best point found)")
    pe = [ev.get("paper_final", {}).get(key(t), {}).get("cost", np.nan) for t in th]
    a.set_title(f"paper's final set (T1 at every l_T1): {np.nanmin(pe):.6f}–{np.nanmax(pe):.6f}",
                fontsize=8)
    a.set_xlabel("l_T1 / mean initial edge")
    a.set_ylabel("E1 + E2")
    a.legend(fontsize=7)
    me = next((d["off"]["mean_edge_um"] for d in ev.values() if "off" in d), None)
    br = db.get("branch_no_t1", {})
    ks = sorted(br, key=float)
    b.plot([float(k) for k in ks], [br[k]["junction_min_um"] for k in ks], "v-",
           color="tab:green", label="no-T1 branch optimum (penalised fit)")
    if me:
        b.plot(th, th * me, "--", color="tab:red", lw=1,
               label="l_T1 (T1 branch: the junction reaches it and swaps)")
    if "no_t1_optimum" in ev and "off" in ev["no_t1_optimum"]:
        b.axhline(ev["no_t1_optimum"]["off"]["junction_min_um"], color="tab:blue", ls=":",
                  lw=1, label="README's no-T1 optimum (0.6064 µm)")
    f = db.get("fit_free")
    if f and "junction_min_um" in f["at_fit"]:
        b.axhline(f["at_fit"]["junction_min_um"], color="k", ls=":", lw=1,
                  label=f"T1s-off fit ({f['at_fit']['junction_min_um']:.4f} µm, "
                        f"E1 + E2 {f['cost']:.6f})")
    b.set_xlabel("l_T1 / mean initial edge")
    b.set_ylabel("minimum length of junction 0–21 [µm]")
    b.set_title("measured junction 0–21: minimum 8.56 µm (7.0 h)", fontsize=8)
    b.legend(fontsize=7)
    fig.suptitle("Killifish fit: two branches of E1 + E2 that meet where the T1 of junction "
                 "0–21 sets in; the no-T1 branch sits on its border, junction = l_T1", fontsize=9)
    fig.tight_layout()
    fig.savefig(HERE / "threshold.png", dpi=110, metadata=artefacts.png_metadata(prov))
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DEFAULT_DATA))
    ap.add_argument("--stages", default="eval")
    ap.add_argument("--thresholds", type=float, nargs="*", default=list(THRESHOLDS))
    ap.add_argument("--fit-nfev", type=int, default=6)
    ap.add_argument("--cache", default=os.environ.get("THRESHOLD_CACHE",
                                                      "/tmp/vertexpulse_threshold_cache"))
    ap.add_argument("--report", action="store_true")
    args = ap.parse_args(argv)
    command = "python studies/killifish_fit/threshold.py " + " ".join(
        sys.argv[1:] if argv is None else argv)
    db = load()
    if not args.report:
        tracked = load_killifish(args.data)
        cache = Path(args.cache)
        cache.mkdir(parents=True, exist_ok=True)
        for st in args.stages.split(","):
            if st == "eval":
                stage_eval(tracked, db, command, args.thresholds)
            elif st == "scan":
                stage_scan(tracked, db, command)
            elif st == "fit_t1":
                stage_fit_t1(tracked, db, command, args.thresholds, args.fit_nfev, cache)
            elif st == "branch":
                stage_branch(tracked, db, command, args.thresholds, args.fit_nfev, cache)
            elif st == "path":
                stage_path(tracked, db, command)
            elif st == "cells":
                stage_cells(tracked, db, command)
            elif st == "cells_no_t1":
                stage_cells(tracked, db, command, "no_t1_optimum")
            elif st == "fit_free":
                stage_fit_free(tracked, db, command, args.fit_nfev, cache)
            else:
                raise SystemExit(f"unknown stage {st}")
    report(db, command)


if __name__ == "__main__":
    main()
