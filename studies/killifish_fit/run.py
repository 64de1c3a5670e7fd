"""Fitting the vertex model to the tracked killifish EVL (paper Sec. V): our global parameters
next to the paper's, E1/E2 of our fit against the paper's parameter set on the same data and
simulator, per-pulse C1 fits, medial against perimeter activity, figures of all 15 pulses.

    python studies/killifish_fit/run.py [--data DIR] [--out DIR] [--stages ...]

The data are read from ``--data`` (default ``../shared/data/killifish`` next to the repository)
and never copied here. Evaluation caches, per-cell JSON fits and replay netCDF files (they hold
measured areas/perimeters) go to ``--out`` (default ``studies/killifish_fit/output/``,
git-ignored); figures and ``tables.md`` (parameters, E1/E2, costs) are written next to this
script. Every stage is cached, so a rerun resumes and a finished rerun only redraws.

Stages (by default the first nine, in this order):
  ref       the paper's final and first-stage parameters, inner and passive: E1 + E2
  global    4-parameter global fit [K_A l0^2, K_P, nu_A, m_A], inner vertices free, from the
            paper's final values (nu_P = m_P = J = 0)
  cells     per-pulse C1 fits at our globals, perimeter and medial (compare_activities)
  combined  whole-tissue replay, our globals + our C1s
  euler     the paper's scheme (explicit Euler dt = 0.01 h) at the paper's set and at ours
  global6   6-parameter fit (nu_P, m_P free too) from the paper's first stage, inner
  passive   4-parameter fit with free="passive" (pulsing cells follow the data)
  joint     joint fit of the 4 globals and the 15 C1s, inner, from "combined"
  profile   profile of E1 + E2 in nu_A (others refitted, few iterations)
With T1 transitions (``replay`` swaps a shrinking edge by default; written to
``tables_t1.md`` and ``--out``/``results_t1.json``, never into ``tables.md``):
  t1ref     the paper's final and first-stage sets and our earlier fit, inner, with T1s
  refit     the 4-parameter global fit with T1s allowed, from the paper's final set and from
            our earlier fit (``EARLIER_FIT``); distance of the paper's set from each optimum
  t1cells   per-pulse C1 fits, perimeter and medial, at the better refit's globals, T1s allowed
            (``only_cell``: the README says which edges can swap; the refused swaps are
            listed in ``tables_t1.md``)

The stages ``ref`` ... ``profile`` were measured before T1 transitions existed (``tables.md``,
the README's sections after "With T1 transitions"); ``replay`` and so ``FitProblem`` now make
T1s by default, so rerunning them gives the numbers *with* T1s under the old labels (and
rewrites ``tables.md``): the T1 stages above are the ones to run.

``--quick`` runs no fit: the fit's objective (``FitProblem.residuals``, T1s on) at three fixed
parameter sets (the paper's final set, our earlier fit, the refit with T1s) over 0-3 h (frames
1..15), into ``--out``/``results_quick.json`` (scores, T1s, status; no measured values), ~20 s.

T1 transitions: on (``FitProblem`` replays with the package defaults) in every stage run now;
the stages ``ref`` ... ``profile`` behind ``tables.md`` and the README's sections after "With T1
transitions" were run before T1 transitions existed (no T1s: an edge collapse stopped the run).

Scores: ``E1 + E2 = |r|^2`` of ``FitProblem.residuals`` over frames 1..55 (t = 0-10.8 h) and
the 39 inner cells; a replay that stops early (edge collapse) holds its last simulated frame for
the frames it did not reach (``E1_held``/``E2_held``). ``replay()``'s own E1/E2 attributes, on the frames
reached only (``E_frames``), are listed next to them.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "killifish"
GLOBALS4 = ("K_A_l0sq", "K_P", "nu_A", "m_A")
GLOBALS6 = ("K_A_l0sq", "K_P", "nu_A", "nu_P", "m_A", "m_P")
NONNEG_M = {"m_A": (0.0, 1.0), "m_P": (0.0, 1.0)}
T1_STAGES = ("t1ref", "refit", "t1cells")
STAGES = ("ref", "global", "cells", "combined", "euler", "global6", "passive", "joint",
          "profile") + T1_STAGES
DEFAULT_STAGES = STAGES[:-len(T1_STAGES)]
#: Our earlier 4-parameter fit (made without T1s on 2026-12-13: stage ``global`` of the pre-T1
#: ``tables.md``, ``git show 32f8aa8:studies/killifish_fit/tables.md``).
EARLIER_FIT = {"K_A_l0sq": 8.732, "K_P": 15.89, "nu_A": 1.031, "m_A": 0.05569}
#: The refit with T1s from our earlier fit (stage ``refit``, ``tables_t1.md``).
REFIT_T1 = {"K_A_l0sq": 22.71007159122549, "K_P": 22.828994333665545,
            "nu_A": 1.8991725707703992, "m_A": 0.04399351659171909}
#: The quick variant's window [h].
QUICK_T_FINAL = 3.0
#: The provenance of this call's artefacts (set in main).
PROV: dict = {}


def _save_replay(ds, path):
    """``vertexpulse.plot.save_replay_figure``, then the provenance into the PNG."""
    from vertexpulse.plot import save_replay_figure
    save_replay_figure(ds, path)
    artefacts.stamp_png(path, PROV)


def quick(args):
    """The fit's objective at three fixed parameter sets over 0 .. QUICK_T_FINAL h."""
    from vertexpulse.paper import PAPER_PARAMETERS, FitProblem, load_killifish

    tracked = load_killifish(args.data)
    out = {"t_final": QUICK_T_FINAL, "sets": {}}
    for name, base in (("paper_final", PAPER_PARAMETERS),
                       ("earlier_fit", replace(PAPER_PARAMETERS, **EARLIER_FIT)),
                       ("refit_t1", replace(PAPER_PARAMETERS, **REFIT_T1))):
        prob = FitProblem(tracked, base, global_names=GLOBALS4, t_final=QUICK_T_FINAL)
        s, _ = score(prob, prob.x0())
        s["params"] = params_dict(base)
        describe(name, s)
        out["sets"][name] = s
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "results_quick.json"
    path.write_text(json.dumps(artefacts.with_provenance(out, PROV), indent=1, default=float))
    print(f"wrote {path}")


def stop_time(status, message, t_last):
    m = re.search(r"t = ([0-9.eE+-]+)", message or "")
    return float(m.group(1)) if (status != "success" and m) else float(t_last)


def score(problem, x, *, nc_path=None):
    """Replay at ``x``: the fit's E1 + E2 (held frames) and replay()'s own E1/E2."""
    from vertexpulse import io

    t0 = time.perf_counter()
    traj, ds = problem.simulate(x)
    wall = time.perf_counter() - t0
    r = problem.residuals_of(ds)
    n = len(r) // 2
    nan_cells = int(np.isnan(np.asarray(ds["area"].values)[:, list(problem.cells)]).sum())
    if nc_path is not None:
        io.write_dataset(artefacts.stamp(ds, PROV), nc_path)
    return {**t1_summary(ds), "cost": float(r @ r), "E1_held": float(r[:n] @ r[:n]),
            "E2_held": float(r[n:] @ r[n:]), "E1": float(ds.attrs["E1"]),
            "E2": float(ds.attrs["E2"]), "E_frames": ds.attrs["E_frames"],
            "frames_fit": f"{problem.frames[0]}..{problem.frames[-1]}",
            "status": traj.status, "message": traj.message,
            "t_stop": stop_time(traj.status, traj.message, traj.times[-1]),
            "wall_s": wall, "nan_sim_values": nan_cells}, ds


def t1_summary(ds):
    """The T1s of a replay dataset (tracked ids): ``n_t1`` and one dict per T1."""
    n = int(ds.attrs.get("n_t1", 0))
    t1 = [{"time": float(ds["t1_time"].values[k]),
           "vertices": [int(v) for v in ds["t1_vertices"].values[k]],
           "cells": [int(c) for c in ds["t1_cells"].values[k]],
           "reversal": bool(ds["t1_reversal"].values[k])} for k in range(n)]
    return {"n_t1": n, "t1": t1}


def score_set(tracked, name, base, nc_path, free="inner"):
    """Replay of the parameter set ``base`` (paper C1s): its score (:func:`score`) with the
    parameters, printed; and the dataset."""
    from vertexpulse.paper import FitProblem

    prob = FitProblem(tracked, base, global_names=GLOBALS4, free=free)
    s, ds = score(prob, prob.x0(), nc_path=nc_path)
    s["params"] = params_dict(base)
    describe(name, s)
    return s, ds


def describe(label, s):
    print(f"  {label:34s} E1+E2 {s['cost']:.5g} (E1 {s['E1_held']:.4g}, E2 {s['E2_held']:.4g};"
          f" frames {s['frames_fit']})  replay: {s['status']} t={s['t_stop']:.4g} h "
          f"E1 {s['E1']:.4g} E2 {s['E2']:.4g} ({s['E_frames']})  {s['wall_s']:.1f} s; "
          f"{s.get('n_t1', 0)} T1 "
          f"{[(round(e['time'], 4), e['vertices']) for e in s.get('t1', [])]}", flush=True)


def cell_status(tracked, base, cell, activity, amplitude):
    """Replay status of one cell-by-cell fit at its fitted C1 (for the table)."""
    from vertexpulse.paper import FitProblem

    prob = FitProblem(tracked, replace(base, activity=activity), pulse_names=("amplitude",),
                      only_cell=int(cell), cells=(int(cell),))
    traj, ds = prob.simulate(np.array([amplitude]))
    return {"status": traj.status, "t_stop": stop_time(traj.status, traj.message,
                                                        traj.times[-1]),
            "E_frames": ds.attrs["E_frames"], "message": traj.message, **t1_summary(ds)}


def cell_rows(cells, tracked, base, client):
    """Table rows of ``compare_activities``' result ``cells`` at globals ``base``: per cell the
    paper's C1 and, per activity, the fit (C1, cost, AIC, BIC, CI) and its replay's status."""
    from vertexpulse.paper import FitProblem

    jobs = [(r["cell"], a, float(r[a]["x"][0])) for r in cells
            for a in ("perimeter", "medial") if r[a].get("x")]
    futs = [client.submit(cell_status, tracked, base, c, a, x, pure=False) for c, a, x in jobs]
    stat = dict(zip([(c, a) for c, a, _ in jobs], client.gather(futs)))
    paper_c1 = {p.cell: p.amplitude for p in FitProblem(tracked, base,
                                                        global_names=GLOBALS4).pulses}
    rows = []
    for r in cells:
        row = {"cell": r["cell"], "best": r["best"], "C1_paper": paper_c1[r["cell"]]}
        for a in ("perimeter", "medial"):
            f = r[a]
            row[a] = {"cost": f.get("cost"), "cost0": f.get("cost0"),
                      "aic": f.get("aic"), "bic": f.get("bic"),
                      "C1": (f.get("x") or [np.nan])[0],
                      "ci": (f.get("table") or [{}])[0].get("ci_low", np.nan),
                      "ci_high": (f.get("table") or [{}])[0].get("ci_high", np.nan),
                      "n": f.get("n"), "fit_status": f.get("status"),
                      **stat.get((r["cell"], a), {})}
        rows.append(row)
    return rows


def params_dict(p):
    return {k: v for k, v in asdict(p).items() if k != "l0"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--out", type=Path, default=HERE / "output")
    ap.add_argument("--stages", default=",".join(DEFAULT_STAGES),
                    help=f"comma-separated subset of {','.join(STAGES)} (default: all but the "
                         "T1 stages)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-nfev", type=int, default=15, help="global fit (4 parameters)")
    ap.add_argument("--max-nfev-extra", type=int, default=8,
                    help="global6 / passive fits")
    ap.add_argument("--max-nfev-joint", type=int, default=4)
    ap.add_argument("--max-nfev-refit", type=int, default=12, help="refit with T1s")
    ap.add_argument("--quick", action="store_true",
                    help=f"no fit: the objective at three sets over 0-{QUICK_T_FINAL:g} h")
    args = ap.parse_args(argv)
    if not (args.data / "pos_time_sindrift_esfera.txt").exists():
        sys.exit(f"run.py: killifish data not found in {args.data} (give --data DIR; the data "
                 "are never copied into the repository)")
    from vertexpulse.paper import REPLAY_OPTIONS
    from vertexpulse.solve import T1Options
    PROV.update(artefacts.provenance(
        t1=T1Options(), solver=f"every replay: {REPLAY_OPTIONS.label} rtol "
        f"{REPLAY_OPTIONS.rtol:g} unless a stage says otherwise (euler: Euler dt 0.01)",
        data=str(args.data), stages=args.stages if not args.quick else "quick"))
    if args.quick:
        return quick(args)
    stages = [s for s in args.stages.split(",") if s]
    bad = [s for s in stages if s not in STAGES]
    if bad:
        sys.exit(f"run.py: unknown stage(s) {bad}; choose from {STAGES}")

    from vertexpulse.paper import FitProblem, compare_activities, fit, profile
    from vertexpulse.paper import PAPER_FIRST_STAGE, PAPER_PARAMETERS
    from vertexpulse.app import open_client
    from vertexpulse.paper import load_killifish

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    res_path = out / "results.json"
    R = json.loads(res_path.read_text()) if res_path.exists() else {}

    def save():
        res_path.write_text(json.dumps(R, indent=1, default=float))
        write_tables(R, HERE / "tables.md")

    tracked = load_killifish(args.data)
    t_all = time.perf_counter()
    with open_client(args.workers) as client:
        # ----------------------------------------------------------------- references
        if "ref" in stages:
            print("[ref] the paper's parameter sets", flush=True)
            R["ref"] = {}
            for name, base, free in (("paper_final_inner", PAPER_PARAMETERS, "inner"),
                                     ("paper_final_passive", PAPER_PARAMETERS, "passive"),
                                     ("paper_first_stage_inner", PAPER_FIRST_STAGE, "inner"),
                                     ("paper_first_stage_passive", PAPER_FIRST_STAGE,
                                      "passive")):
                R["ref"][name], ds = score_set(tracked, name, base, out / f"{name}.nc", free)
                if name == "paper_final_inner":
                    _save_replay(ds, HERE / "replay_paper.png")
            save()

        # ----------------------------------------------------------------- global fit
        def global_fit(key, names, base, free, max_nfev, bounds=None):
            print(f"[{key}] global fit of {list(names)}, free={free}, from "
                  f"{params_dict(base)} (max_nfev {max_nfev})", flush=True)
            prob = FitProblem(tracked, base, global_names=names, free=free, bounds=bounds or {})
            t0 = time.perf_counter()
            g = fit(prob, client=client, cache=out / f"{key}_cache.npz", max_nfev=max_nfev)
            wall = time.perf_counter() - t0
            params = g.problem.unpack(g.x)[0]
            s, ds = score(prob, g.x, nc_path=out / f"{key}.nc")
            d = g.to_dict()
            d.pop("base", None)
            aic, bic = g.information_criteria()
            if g.n_evaluations == 0 and key in R:      # all cached: keep the first run's time
                wall = R[key]["wall_s"]
            R[key] = {"fit": d, "wall_s": wall, "score": s, "params": params_dict(params),
                      "aic": aic, "bic": bic,
                      "jac_rank": int(np.linalg.matrix_rank(g.jac)),
                      "jac_cond": float(np.linalg.cond(g.jac))}
            print(f"  E1+E2 {g.cost0:.5g} -> {g.cost:.5g}, {g.n_evaluations} new replays, "
                  f"{wall:.0f} s; {g.message}", flush=True)
            for row in g.table():
                print(f"    {row['name']:>9s} {row['start']:.4g} -> {row['fit']:.4g} "
                      f"[{row['ci_low']:.4g}, {row['ci_high']:.4g}]")
            describe(key, s)
            save()
            return g, params, ds

        g4 = None
        if any(s in stages for s in ("global", "cells", "combined", "euler", "joint",
                                     "profile")):
            g4, fitted, ds = global_fit("global", GLOBALS4, PAPER_PARAMETERS, "inner",
                                        args.max_nfev)
            _save_replay(ds, HERE / "replay_global_fit.png")

        # ----------------------------------------------------------------- per-cell C1
        cells = None
        if any(s in stages for s in ("cells", "combined", "euler", "joint")):
            print("[cells] per-pulse C1, perimeter and medial, at our globals", flush=True)
            t0 = time.perf_counter()
            cells = compare_activities(tracked, fitted, pulse_names=("amplitude",),
                                       client=client, out_dir=out / "cells")
            wall = time.perf_counter() - t0
            rows = cell_rows(cells, tracked, fitted, client)
            if "cells" in R:             # a rerun reads the fits back: keep the first run's time
                wall = max(wall, R["cells"]["wall_s"])
            R["cells"] = {"rows": rows, "wall_s": wall}
            print(f"  {len(rows)} cells x 2 activities in {wall:.0f} s; perimeter wins "
                  f"{sum(r['best'] == 'perimeter' for r in rows)}", flush=True)
            save()
            plot_cells(rows, HERE / "cells_medial_vs_perimeter.png")

        # ----------------------------------------------------------------- combined
        if any(s in stages for s in ("combined", "euler", "joint")):
            print("[combined] our globals + our per-cell C1s, whole tissue", flush=True)
            c1 = {r["cell"]: r["perimeter"]["C1"] for r in R["cells"]["rows"]}
            base_prob = FitProblem(tracked, fitted, global_names=GLOBALS4)
            pulses = tuple(replace(p, amplitude=float(c1.get(p.cell, p.amplitude)))
                           for p in base_prob.pulses)
            comb = FitProblem(tracked, fitted, global_names=GLOBALS4,
                              pulse_names=("amplitude",), pulses=pulses)
            s, ds = score(comb, comb.x0(), nc_path=out / "combined.nc")
            R["combined"] = {"score": s, "params": params_dict(fitted),
                             "C1": {str(p.cell): p.amplitude for p in pulses}}
            describe("combined (our globals + C1s)", s)
            _save_replay(ds, HERE / "replay_our_fit.png")
            save()

        # ----------------------------------------------------------------- Euler dt = 0.01
        if "euler" in stages:
            from vertexpulse.solve import SolverOptions

            print("[euler] the paper's scheme, Euler dt = 0.01 h, inner", flush=True)
            eu = SolverOptions(method="euler", dt=0.01)
            R["euler"] = {}
            for name, prob, x in (
                    ("paper_final", FitProblem(tracked, PAPER_PARAMETERS, global_names=GLOBALS4,
                                               options=eu), None),
                    ("our_global", FitProblem(tracked, fitted, global_names=GLOBALS4,
                                              options=eu), None),
                    ("our_combined", replace(comb, options=eu), None)):
                s, _ = score(prob, prob.x0() if x is None else x)
                R["euler"][name] = s
                describe(f"euler {name}", s)
            save()

        # ----------------------------------------------------------------- extra fits
        if "global6" in stages:
            # DEFAULT_BOUNDS allow m_A, m_P down to -1 but ReplayParameters rejects m < 0
            global_fit("global6", GLOBALS6, PAPER_FIRST_STAGE, "inner", args.max_nfev_extra,
                       bounds=NONNEG_M)
        if "passive" in stages:
            global_fit("passive", GLOBALS4, PAPER_PARAMETERS, "passive", args.max_nfev_extra,
                       bounds=NONNEG_M)

        if "joint" in stages:
            print(f"[joint] 4 globals + 15 C1, inner, from combined (max_nfev "
                  f"{args.max_nfev_joint})", flush=True)
            t0 = time.perf_counter()
            gj = fit(comb, client=client, cache=out / "joint_cache.npz",
                     max_nfev=args.max_nfev_joint)
            wall = time.perf_counter() - t0
            s, ds = score(comb, gj.x, nc_path=out / "joint.nc")
            d = gj.to_dict()
            d.pop("base", None)
            R["joint"] = {"fit": d, "wall_s": wall, "score": s}
            print(f"  E1+E2 {gj.cost0:.5g} -> {gj.cost:.5g}, {gj.n_evaluations} new replays, "
                  f"{wall:.0f} s; {gj.message}", flush=True)
            describe("joint", s)
            _save_replay(ds, HERE / "replay_joint_fit.png")
            save()

        if "profile" in stages and g4 is not None:
            i = list(g4.names).index("nu_A")
            vals = [round(g4.x[i] * f, 4) for f in (0.5, 0.75, 1.25, 1.5)]
            print(f"[profile] nu_A at {vals} (3 others refitted, max_nfev 3)", flush=True)
            t0 = time.perf_counter()
            futs = [client.submit(profile, g4, i, [v], max_nfev=3, pure=False) for v in vals]
            prof = [float(np.asarray(p)[0]) for p in client.gather(futs)]
            wall = time.perf_counter() - t0
            R["profile"] = {"name": "nu_A", "values": vals + [float(g4.x[i])],
                            "cost": prof + [g4.cost], "wall_s": wall}
            print(f"  {dict(zip(vals, prof))}, at fit {g4.cost:.5g}; {wall:.0f} s", flush=True)
            save()
            plot_profile(R["profile"], HERE / "profile_nu_A.png")
        if any(s in stages for s in T1_STAGES):
            t1_stages(args, stages, tracked, client, out)
    if not any(s in stages for s in DEFAULT_STAGES):
        return
    R["total_wall_s"] = time.perf_counter() - t_all
    save()
    print(f"done in {R['total_wall_s']:.0f} s; tables: {HERE / 'tables.md'}")


# ------------------------------------------------------------------------------ with T1s
def paper_distance(fit_dict, cov, x_paper):
    """The paper's set against an optimum: per-parameter ``(x_paper - x_opt) / se`` and the
    Mahalanobis distance ``sqrt(d^T cov^-1 d)`` (in standard errors of the Jacobian CI; 95 %
    of a 4-parameter normal lies within 3.08)."""
    x = np.asarray(fit_dict["x"], float)
    cov = np.asarray(cov, float)
    d = np.asarray(x_paper, float) - x
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    try:
        maha = float(np.sqrt(d @ np.linalg.solve(cov, d)))
    except np.linalg.LinAlgError:
        maha = float("nan")
    return {"z": (d / se).tolist(), "mahalanobis": maha}


def t1_stages(args, stages, tracked, client, out):
    """The stages with T1 transitions allowed (module docstring); results in
    ``out/results_t1.json`` and ``tables_t1.md``."""
    from vertexpulse.paper import (PAPER_FIRST_STAGE, PAPER_PARAMETERS, FitProblem,
                                   compare_activities, fit)
    earlier = replace(PAPER_PARAMETERS, **EARLIER_FIT)
    path = out / "results_t1.json"
    R = json.loads(path.read_text()) if path.exists() else {}

    def save(stage=None, t0=None):
        if stage is not None:     # a rerun from the caches keeps the first run's time
            R.setdefault("stage_wall_s", {}).setdefault(stage, time.perf_counter() - t0)
        path.write_text(json.dumps(R, indent=1, default=float))
        write_tables_t1(R, HERE / "tables_t1.md")

    t_all = time.perf_counter()
    if "t1ref" in stages:
        print("[t1ref] the paper's sets and our earlier fit, inner, T1s allowed", flush=True)
        R["t1ref"] = {}
        for name, base in (("paper_final", PAPER_PARAMETERS),
                           ("paper_first_stage", PAPER_FIRST_STAGE),
                           ("earlier_fit", earlier)):
            R["t1ref"][name], ds = score_set(tracked, name, base, out / f"t1_{name}.nc")
            if name == "paper_final":
                _save_replay(ds, HERE / "replay_paper_t1.png")
        save("t1ref", t_all)

    if "refit" in stages:
        t_stage = time.perf_counter()
        R.setdefault("refit", {})
        drawn = {}
        for key, base in (("from_paper", PAPER_PARAMETERS), ("from_earlier", earlier)):
            print(f"[refit] {key}: global fit of {list(GLOBALS4)} with T1s, from "
                  f"{params_dict(base)} (max_nfev {args.max_nfev_refit})", flush=True)
            prob = FitProblem(tracked, base, global_names=GLOBALS4, bounds=NONNEG_M)
            t0 = time.perf_counter()
            g = fit(prob, client=client, cache=out / f"refit_{key}_cache.npz",
                    max_nfev=args.max_nfev_refit)
            wall = time.perf_counter() - t0
            s, ds = score(prob, g.x, nc_path=out / f"refit_{key}.nc")
            d = g.to_dict()
            d.pop("base", None)
            if g.n_evaluations == 0 and key in R["refit"]:      # all cached: keep the first
                wall = R["refit"][key]["wall_s"]                  # run's time and count
                d["n_evaluations"] = R["refit"][key]["fit"]["n_evaluations"]
            cov = g.covariance()
            R["refit"][key] = {
                "fit": d, "wall_s": wall, "score": s, "params": params_dict(g.problem.unpack(
                    g.x)[0]), "cov": cov.tolist(), "jac_cond": float(np.linalg.cond(g.jac)),
                "paper_distance": paper_distance(d, cov, [getattr(PAPER_PARAMETERS, n)
                                                          for n in GLOBALS4]),
                "earlier_distance": paper_distance(d, cov, [EARLIER_FIT[n] for n in GLOBALS4])}
            print(f"  E1+E2 {g.cost0:.5g} -> {g.cost:.5g}, {g.n_evaluations} new replays, "
                  f"{wall:.0f} s; {g.message}", flush=True)
            for row in g.table():
                print(f"    {row['name']:>9s} {row['start']:.4g} -> {row['fit']:.4g} "
                      f"[{row['ci_low']:.4g}, {row['ci_high']:.4g}]")
            describe(f"refit {key}", s)
            drawn[key] = ds
            save()
        if drawn:           # the better refit of this call, all 15 pulses and its T1s
            best = min(drawn, key=lambda k: R["refit"][k]["fit"]["cost"])
            _save_replay(drawn[best], HERE / "replay_refit_t1.png")
        save("refit", t_stage)

    if "t1cells" in stages:
        if len(R.get("refit", {})) < 2:
            sys.exit("run.py: stage t1cells needs the refit stage's two fits first")
        best = min(R["refit"], key=lambda k: R["refit"][k]["fit"]["cost"])
        base = replace(PAPER_PARAMETERS, **{n: R["refit"][best]["params"][n] for n in GLOBALS4})
        print(f"[t1cells] per-pulse C1, perimeter and medial, at the refit {best}, T1s allowed",
              flush=True)
        t0 = time.perf_counter()
        cells = compare_activities(tracked, base, pulse_names=("amplitude",), client=client,
                                   out_dir=out / "cells_t1")
        wall = time.perf_counter() - t0
        rows = cell_rows(cells, tracked, base, client)
        if "t1cells" in R:
            wall = max(wall, R["t1cells"]["wall_s"])
        R["t1cells"] = {"rows": rows, "wall_s": wall, "globals_from": best,
                        "params": params_dict(base)}
        print(f"  {len(rows)} cells x 2 activities in {wall:.0f} s; perimeter wins "
              f"{sum(r['best'] == 'perimeter' for r in rows)}", flush=True)
        save("t1cells", t0)
        plot_cells(rows, HERE / "cells_medial_vs_perimeter_t1.png",
                   title="cell-by-cell fits of C1 at the refit globals, T1s allowed "
                         "(hatched: replay stopped early)")
    save()
    print(f"T1 stages done in {time.perf_counter() - t_all:.0f} s; tables: "
          f"{HERE / 'tables_t1.md'}")


def _t1_list(s):
    if not s.get("t1"):
        return "none"
    return "; ".join(f"{e['time']:.4f} h, edge {e['vertices'][0]}–{e['vertices'][1]}, cells "
                     f"{e['cells'][0]}, {e['cells'][1]} lose / {e['cells'][2]}, "
                     f"{e['cells'][3]} gain" for e in s["t1"])


def _cells_table(rows, t1=False):
    """Lines of the cell-by-cell table (``compare_activities`` rows) and its summary; ``t1``:
    with the n_t1 of each replay."""
    t = " n_t1 |" if t1 else ""
    L = [f"| cell | C1 paper | C1 perim. | E1+E2 perim. | reached |{t} AIC perim. | C1 medial | "
         f"E1+E2 medial | reached |{t} AIC medial | best (AIC) |",
         "|---|" + "---|" * (10 + 2 * t1)]
    for r in rows:
        cols = [str(r["cell"]), f"{r['C1_paper']:.3g}"]
        for a in ("perimeter", "medial"):
            f = r[a]
            cols += [f"{f['C1']:.3g}", f"{f['cost']:.4g}", _stop(f) if "status" in f else "-"]
            cols += [str(f.get("n_t1", "-"))] if t1 else []
            cols.append(f"{f['aic']:.1f}")
        L.append("| " + " | ".join(cols + [r["best"]]) + " |")
    aic_p = sum(r["perimeter"]["aic"] for r in rows)
    aic_m = sum(r["medial"]["aic"] for r in rows)
    cp = sum(r["perimeter"]["cost"] for r in rows)
    cm = sum(r["medial"]["cost"] for r in rows)
    both = [r for r in rows if r["perimeter"].get("status") == "success"
            and r["medial"].get("status") == "success"]
    n_t1 = sum(r[a].get("n_t1", 0) for r in rows for a in ("perimeter", "medial"))
    return L + ["", f"Perimeter wins {sum(r['best'] == 'perimeter' for r in rows)} of "
                f"{len(rows)} cells (on the {len(both)} cells where both runs reach 11 h: "
                f"{sum(r['best'] == 'perimeter' for r in both)}). Summed AIC: perimeter "
                f"{aic_p:.1f}, medial {aic_m:.1f} (difference {aic_m - aic_p:.1f}); summed "
                f"cost perimeter {cp:.4g}, medial {cm:.4g}."
                + (f" T1s in the cell-by-cell replays: {n_t1}." if t1 else ""), ""]


def write_tables_t1(R, path):
    L = ["# killifish_fit with T1 transitions (written by run.py, stages t1ref, refit, "
         "t1cells)", "",
         "Every replay here swaps an edge that shrinks below l_T1 (the `[t1]` defaults: "
         "l_T1 = 0.01, l_new = 0.015 × the mean initial edge); scores as in `tables.md` "
         "(frames 1..55, 39 inner cells, held frames after a stop).", ""]
    rows = []
    for k, s in R.get("t1ref", {}).items():
        rows.append((k, s))
    for k, r in R.get("refit", {}).items():
        rows.append((f"refit {k}", r["score"]))
    if rows:
        L += ["## E1 + E2 with T1s", "",
              "| parameter set | E1 + E2 | E1 | E2 | reached | n_t1 | T1s (time, edge, cells) |",
              "|---|---|---|---|---|---|---|"]
        for k, s in rows:
            L.append(f"| {k} | {s['cost']:.5g} | {s['E1_held']:.4g} | {s['E2_held']:.4g} | "
                     f"{_stop(s)} | {s.get('n_t1', 0)} | {_t1_list(s)} |")
        L.append("")
    for k, r in R.get("refit", {}).items():
        f = r["fit"]
        pdist, edist = r["paper_distance"], r["earlier_distance"]
        L += [f"## Refit `{k}`: E1+E2 {f['cost0']:.5g} -> {f['cost']:.5g}", "",
              f"{f['n_evaluations']} new replays, {r['wall_s']:.0f} s; optimiser: "
              f"{f['message']}; AIC {f['aic']:.1f} (n = {f['n']}, k = {f['k']}); Jacobian "
              f"cond {r['jac_cond']:.3g}", "",
              "| parameter | start | fit | 95 % CI (Jacobian) | (paper − fit) / se | "
              "(earlier − fit) / se |", "|---|---|---|---|---|---|"]
        for row, zp, ze in zip(f["table"], pdist["z"], edist["z"]):
            L.append(f"| {row['name']} | {row['start']:.4g} | {row['fit']:.4g} | "
                     f"[{row['ci_low']:.4g}, {row['ci_high']:.4g}] | {zp:+.2f} | {ze:+.2f} |")
        L += ["", f"Mahalanobis distance from this optimum (in standard errors; 95 % of a "
              f"4-parameter normal within 3.08): paper's set {pdist['mahalanobis']:.3g}, "
              f"earlier fit {edist['mahalanobis']:.3g}.", ""]
    if "t1cells" in R:
        rows = R["t1cells"]["rows"]
        L += [f"## Cell by cell with T1s: C1 fitted with perimeter and medial activity "
              f"(globals of refit `{R['t1cells']['globals_from']}`)", "",
              f"{R['t1cells']['wall_s']:.0f} s for {2 * len(rows)} fits. Per-cell E1 + E2 over "
              "frames 1..55 (held after a stop), n = 110, k = 1; n_t1 of the replay at the "
              "fitted C1.", "",
              *_cells_table(rows, t1=True)]
        stops = [(r["cell"], a, r[a]["message"]) for r in rows for a in ("perimeter", "medial")
                 if r[a].get("status") not in (None, "success")]
        if stops:
            L += ["Replays that stop at the fitted C1:", ""]
            L += [f"- cell {c}, {a}: {msg}" for c, a, msg in stops]
            L.append("")
    if R.get("stage_wall_s"):
        L.append("Wall time of the first call that ran each stage: " + ", ".join(
            f"{k} {v:.0f} s" for k, v in R["stage_wall_s"].items()) + ".")
    Path(path).write_text(artefacts.with_footer("\n".join(L), PROV))


# ------------------------------------------------------------------------------ figures
def plot_cells(rows, path, title="cell-by-cell fits of C1 at our globals (hatched: replay "
                                  "stopped early)"):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [r["cell"] for r in rows]
    x = np.arange(len(cells))
    fig, ax = plt.subplots(figsize=(9, 3.8))
    for k, (a, col) in enumerate((("perimeter", "tab:blue"), ("medial", "tab:red"))):
        y = [r[a]["cost"] for r in rows]
        bars = ax.bar(x + (k - 0.5) * 0.4, y, 0.4, color=col, label=f"{a} activity")
        for b, r in zip(bars, rows):
            if r[a].get("status") == "failed":
                b.set_hatch("//")
                b.set_edgecolor("k")
    ax.set_yscale("log")
    ax.set_xticks(x, [str(c) for c in cells])
    ax.set_xlabel("pulsing cell (0-based id)")
    ax.set_ylabel("per-cell E1 + E2 at fitted C1")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130, metadata=artefacts.png_metadata(PROV))
    plt.close(fig)


def plot_profile(p, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    o = np.argsort(p["values"])
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.plot(np.array(p["values"])[o], np.array(p["cost"])[o], "o-")
    ax.set_xlabel(r"$\nu_A$ [1/h] (held)")
    ax.set_ylabel("E1 + E2 (others refitted)")
    fig.tight_layout()
    fig.savefig(path, dpi=130, metadata=artefacts.png_metadata(PROV))
    plt.close(fig)


# ------------------------------------------------------------------------------ tables
def _stop(s):
    return "11 h" if s["status"] == "success" else f"**stops {s['t_stop']:.3f} h**"


def score_row(label, s):
    return (f"| {label} | {s['cost']:.5g} | {s['E1_held']:.4g} | {s['E2_held']:.4g} | "
            f"{_stop(s)} | {s['E1']:.4g} | {s['E2']:.4g} | {s['E_frames']} |")


def write_tables(R, path):
    L = ["# killifish_fit tables (written by run.py)", ""]
    L += ["## E1 + E2 on the same data, simulator and residuals",
          "", "E1 + E2 of `FitProblem.residuals`: frames 1..55, 39 inner cells; a run that stops "
          "holds its last frame. `replay` E1/E2: that run's own score on the frames it reached.",
          "", "| parameter set | E1 + E2 | E1 | E2 | reached | replay E1 | replay E2 | "
          "replay frames |", "|---|---|---|---|---|---|---|---|"]
    for k, s in R.get("ref", {}).items():
        L.append(score_row(k, s))
    for k, lab in (("global", "our 4-param fit, inner (paper C1)"),
                   ("global6", "our 6-param fit, inner (paper C1)"),
                   ("passive", "our 4-param fit, passive (paper C1)")):
        if k in R:
            L.append(score_row(lab, R[k]["score"]))
    if "combined" in R:
        L.append(score_row("our 4-param globals + our per-cell C1, inner", R["combined"]["score"]))
    for k, s in R.get("euler", {}).items():
        L.append(score_row(f"{k}, Euler dt = 0.01 (paper's scheme)", s))
    if "joint" in R:
        L.append(score_row("our joint fit (4 globals + 15 C1), inner", R["joint"]["score"]))
    L.append("")
    for k in ("global", "global6", "passive"):
        if k not in R:
            continue
        f = R[k]["fit"]
        L += [f"## Global fit `{k}` ({f['free']}): E1+E2 {f['cost0']:.5g} -> {f['cost']:.5g}",
              "", f"{f['n_evaluations']} new replays, {R[k]['wall_s']:.0f} s; optimiser: "
              f"{f['message']}; AIC {f['aic']:.1f}, BIC {f['bic']:.1f} (n = {f['n']}, "
              f"k = {f['k']}); Jacobian rank {R[k]['jac_rank']}, cond {R[k]['jac_cond']:.3g}",
              "", "| parameter | start | fit | 95 % CI (Jacobian) |", "|---|---|---|---|"]
        for row in f["table"]:
            L.append(f"| {row['name']} | {row['start']:.4g} | {row['fit']:.4g} | "
                     f"[{row['ci_low']:.4g}, {row['ci_high']:.4g}] |")
        L.append("")
    if "joint" in R:
        f = R["joint"]["fit"]
        L += [f"## Joint fit: E1+E2 {f['cost0']:.5g} -> {f['cost']:.5g}", "",
              f"{f['n_evaluations']} new replays, {R['joint']['wall_s']:.0f} s; {f['message']}",
              "", "| parameter | start | fit | 95 % CI |", "|---|---|---|---|"]
        for row in f["table"]:
            L.append(f"| {row['name']} | {row['start']:.4g} | {row['fit']:.4g} | "
                     f"[{row['ci_low']:.4g}, {row['ci_high']:.4g}] |")
        L.append("")
    if "cells" in R:
        rows = R["cells"]["rows"]
        L += ["## Cell by cell: C1 fitted with perimeter and with medial activity (our globals)",
              "", f"{R['cells']['wall_s']:.0f} s for 30 fits. Per-cell E1 + E2 over frames 1..55 "
              "(held frames after a stop), n = 110 residuals, k = 1.", "",
              *_cells_table(rows)]
    if "profile" in R:
        p = R["profile"]
        L += [f"## Profile of E1 + E2 in {p['name']} ({p['wall_s']:.0f} s)", "",
              "| value | E1 + E2 |", "|---|---|"]
        for v, c in sorted(zip(p["values"], p["cost"])):
            L.append(f"| {v:.4g} | {c:.5g} |")
        L.append("")
    if "total_wall_s" in R:
        L.append(f"Total wall time of the last run.py call: {R['total_wall_s']:.0f} s.")
    Path(path).write_text(artefacts.with_footer("\n".join(L), PROV))


if __name__ == "__main__":
    main()
