"""Replays of the tracked killifish tissue (paper Sec. V), timed side by side in one run (never a
timed test).

    python benchmarks/bench_replay.py [--data DIR] [--repeats 3] [--only-cell 37]
        [--ramps-only] [--baseline DIR]

With the data (default ``../shared/data/killifish`` next to the repository), best of
``--repeats`` each:

- the loader (``load_killifish``);
- the default replay: the paper's final parameters, every non-border vertex free (``--free
  inner``), IDA/dense rtol = 1e-6 (``REPLAY_OPTIONS``) -- it stops when the edge between
  vertices 21 and 0 of cell 7 collapses (t ~ 7.13 h; no T1 transitions), so its time is for
  0 .. that t, printed next to it;
- ``--free passive`` IDA to 11 h (pulsing cells' vertices follow the data);
- the paper's scheme, explicit Euler dt = 0.01 h, inner, to 11 h;
- CVODE BDF (GMRES, difference-quotient products, projection at outputs) rtol = 1e-6, passive;
- one ``--only-cell`` replay (IDA).

Wall time is of ``build_replay`` + ``replay`` (the whole call); the solver's own time, steps,
E1/E2 (frames scored), and the largest drift off the sphere before any projection
(``max_constraint_drift``, relative to R) are printed too. Targets: a replay <= 2 s, drift
<= 1e-8 R (IDA; Euler and CVODE project, so their drift before projection is larger and is not
what the returned positions carry). Ratios are of wall times measured in this run.

Restart ramps (issue 22; first, alone with ``--ramps-only``): the default replay (inner, T1s on,
IDA/dense) with the border ``linear`` (before: a restart at every frame and every pulse start,
kink and end) against ``cubic`` (the C2 spline through the frames, no restarts there) and with
``--pulse-kinks through`` (no restarts at the pulses either), alternating in every repeat. For
each: IDA steps, restarts, the restart-ramp share of the steps, the integration time (the
driver's own clock, ``Trajectory.wall_time``: the time loop without building the model and the
dataset), the wall time (build_replay + replay), E1/E2 and their change against linear.

*Restart-ramp steps*: after each restart of the solver at a breakpoint (every segment start but
the run's first) IDA begins at order 1 with a tiny estimated step (~2.7e-6 h on the killifish
replay) and grows it; the ramp of a restart is the number of steps from the restart until the
first step at least half as long as ``h_ref``, the longest of the 5 accepted steps before the
restart (capped at the steps up to the next restart). The *ramp share* is the sum over those
restarts divided by all steps. The restarts after a T1 (the same in every case: the T1s do not
depend on the border's interpolation) are counted apart ("T1 ramp", same rule): there the fresh
edge's own fast growth holds the step near 1.6e-3 h for ~130 steps, physics rather than ramp.

Before -> after (``--baseline DIR``, with ``--ramps-only`` or alone): the same restart-ramp cases
with the package of another tree (``DIR/src``; e.g. ``git archive main src | tar -x -C
/tmp/base-replay``) and of this one, each in a process of its own (``PYTHONPATH``), the two trees
alternating in each of ``--repeats`` rounds, every process timing one run of each case after one
warm-up run; printed side by side: steps, integration (best over the rounds; min..max), the
speed-up, the process CPU time of ``replay`` (best over the rounds: on a machine that other work
shares, the steadier measure), and E1/E2 with their relative change. Compare wall times of one
run only.

Without the data it falls back to ``vertexpulse.tracking.replay.synthetic_tracks()`` (a generated cap,
4 h) and says so.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from vertexpulse.paper import (
    PAPER_PARAMETERS,
    REPLAY_OPTIONS,
    build_replay,
    replay,
    synthetic_tracks,
)
from vertexpulse.solve import SolverOptions
from vertexpulse.paper import load_killifish

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "killifish"

EULER = SolverOptions(method="euler", dt=0.01)
#: CVODE on the sphere model needs GMRES with difference-quotient products (its Jacobian is not
#: assembled); ``replace(REPLAY_OPTIONS, method="cvode-bdf")`` (dense) is refused.
CVODE_BDF = SolverOptions(method="cvode-bdf", linear_solver="gmres", jtimes="dq", rtol=1e-6,
                          atol=1e-6)


def best_of(fn, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        o = fn()
        wall = time.perf_counter() - t0
        if wall < best:             # keep the counters of the best repeat
            best, out = wall, o
    return best, out


#: The restart-ramp comparison: (name, build_replay keywords), the first is the reference.
RAMP_CASES = (("linear (before)", dict(border="linear", pulse_kinks="restart")),
              ("linear, pulses through", dict(border="linear", pulse_kinks="through")),
              ("cubic", dict(border="cubic", pulse_kinks="restart")),
              ("cubic, pulses through", dict(border="cubic", pulse_kinks="through")),
              ("cubic, through, sparse", dict(border="cubic", pulse_kinks="through")))
#: Solver options of a case other than :data:`REPLAY_OPTIONS` (``--linear-solver sparse``:
#: SuperLU_MT with the compiled Jacobian instead of LAPACK's dense LU).
RAMP_OPTIONS = {"cubic, through, sparse": dict(linear_solver="sparse")}


def ramp_options(name):
    """The solver options of the ramp case ``name``."""
    return replace(REPLAY_OPTIONS, **RAMP_OPTIONS.get(name, {}))
#: Steps before a restart whose longest is the step the ramp must regain (half of it).
RAMP_LOOKBACK = 5


def ramp_steps(step_times, restarts, t_start):
    """Restart-ramp steps (module docstring) of a run.

    Parameters
    ----------
    step_times : ndarray of shape (S,)
        Ends of the accepted steps, increasing.
    restarts : iterable of float
        Times at which the solver restarted (not the run's start).
    t_start : float

    Returns
    -------
    ramps : list of int
        Ramp steps of each restart (sorted by time).
    """
    ts = np.asarray(step_times, dtype=float)
    h = np.diff(np.concatenate([[t_start], ts]))
    starts = sorted(float(r) for r in restarts)
    ramps = []
    for j, r in enumerate(starts):
        i = int(np.searchsorted(ts, r, side="right"))       # first step after the restart
        end = int(np.searchsorted(ts, starts[j + 1], side="right")) if j + 1 < len(starts) \
            else len(ts)
        if i == 0 or i >= len(ts):
            continue
        h_ref = float(np.max(h[max(0, i - RAMP_LOOKBACK):i]))
        long = np.flatnonzero(h[i:end] >= 0.5 * h_ref)
        ramps.append(int(long[0]) if long.size else end - i)
    return ramps


def run_ramp_cases(tracked, t_final, repeats):
    """The :data:`RAMP_CASES`, alternating within each of ``repeats`` rounds (best wall time)."""
    best: dict = {}
    clock: dict = {name: [] for name, _ in RAMP_CASES}
    cpu: dict = {name: [] for name, _ in RAMP_CASES}
    for _ in range(repeats):
        for name, kw in RAMP_CASES:
            steps: list = []
            t0 = time.perf_counter()
            rep = build_replay(tracked, PAPER_PARAMETERS, t_final=t_final, **kw)
            c0 = time.process_time()
            traj, ds = replay(rep, ramp_options(name), on_step=lambda s: steps.append(s.t))
            cpu[name].append(time.process_time() - c0)
            wall = time.perf_counter() - t0
            clock[name].append(traj.wall_time)
            if name not in best or wall < best[name]["wall"]:
                at_breaks = [sg.t_start for sg in traj.segments[1:]]
                at_t1 = [e.time for e in traj.t1_events]
                both = sorted(at_breaks + at_t1)
                ramps = dict(zip(both, ramp_steps(steps, both, float(rep.frame_times[0]))))
                best[name] = {"wall": wall, "solver_wall": traj.wall_time,
                              "steps": traj.counters["steps"], "restarts": len(at_breaks),
                              "t1_restarts": len(at_t1),
                              "ramp": sum(ramps.get(t, 0) for t in at_breaks),
                              "t1_ramp": sum(ramps.get(t, 0) for t in at_t1),
                              "E1": ds.attrs["E1"], "E2": ds.attrs["E2"],
                              "status": traj.status, "message": traj.message,
                              "t_end": float(traj.times[-1])}
    for name in best:
        best[name]["integration"] = clock[name]
        best[name]["cpu"] = min(cpu[name])
    return best


def print_ramps(res, repeats):
    ref = res[RAMP_CASES[0][0]]
    print(f"\nrestart ramps: the default replay (inner, T1s on, IDA/dense rtol 1e-6), best of "
          f"{repeats} alternating (integration = the driver's clock; min..max over the repeats)")
    print(f"{'border, pulses':24s} {'steps':>6s} {'restarts':>8s} {'ramp':>6s} {'ramp %':>7s} "
          f"{'T1 (ramp)':>9s} "
          f"{'integr. [s]':>11s} {'min..max':>11s} {'wall [s]':>9s} {'E1':>10s} {'dE1 %':>7s} "
          f"{'E2':>10s} {'dE2 %':>7s}")
    for name, r in res.items():
        lo, hi = min(r["integration"]), max(r["integration"])
        print(f"{name:24s} {r['steps']:6d} {r['restarts']:8d} {r['ramp']:6d} "
              f"{100 * r['ramp'] / r['steps']:7.1f} "
              f"{r['t1_restarts']:>3d} ({r['t1_ramp']:3d}) {r['solver_wall']:11.3f} "
              f"{lo:5.2f}..{hi:<5.2f} {r['wall']:9.3f} {r['E1']:10.6g} "
              f"{100 * (r['E1'] / ref['E1'] - 1):+7.3f} {r['E2']:10.6g} "
              f"{100 * (r['E2'] / ref['E2'] - 1):+7.3f}")
    for name, r in res.items():
        if r["status"] != "success":
            print(f"    {name}: {r['status']} at {r['t_end']:.3g}: {r['message']}")
    last = res[RAMP_CASES[-1][0]]
    print(f"    {RAMP_CASES[-1][0]} / {RAMP_CASES[0][0]}: steps "
          f"{last['steps'] / ref['steps']:.2f}x, "
          f"integration {last['solver_wall'] / ref['solver_wall']:.2f}x, wall "
          f"{last['wall'] / ref['wall']:.2f}x; target integration <= 0.5 s: "
          f"{'ok' if last['solver_wall'] <= 0.5 else 'OVER'}")


def _worker(args) -> None:
    """``--worker``: one warm-up run of the last ramp case, then :func:`run_ramp_cases` once;
    the results as one JSON line on stdout (for :func:`compare_trees`)."""
    tracked, t_final = _tracks(args, quiet=True)
    rep = build_replay(tracked, PAPER_PARAMETERS, t_final=t_final, **RAMP_CASES[-1][1])
    replay(rep, ramp_options(RAMP_CASES[-1][0]))
    res = run_ramp_cases(tracked, t_final, 1)
    keep = ("steps", "solver_wall", "cpu", "wall", "E1", "E2", "status", "t_end")
    print(json.dumps({name: {k: r[k] for k in keep} for name, r in res.items()}))


def compare_trees(baseline: Path, args) -> None:
    """Before -> after (module docstring): the ramp cases in a process on ``baseline/src`` and
    in one on this tree's ``src``, alternating in each of ``args.repeats`` rounds."""
    here = Path(__file__).resolve().parents[1]
    trees = (("before", baseline.resolve() / "src"), ("after", here / "src"))
    for _, src in trees:
        if not (src / "vertexpulse" / "__init__.py").is_file():
            raise SystemExit(f"--baseline: no package at {src / 'vertexpulse'}")
    runs: dict = {name: [] for name, _ in trees}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--data", str(args.data)]
    for _ in range(args.repeats):
        for name, src in trees:
            env = dict(os.environ, PYTHONPATH=str(src))
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
            if out.returncode != 0:
                raise SystemExit(f"--baseline: the {name} tree ({src}) failed:\n{out.stderr}")
            runs[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"\nbefore -> after: {trees[0][1]} -> {trees[1][1]}; the restart-ramp cases (IDA/dense "
          f"rtol 1e-6), one process per tree and round, alternating, {args.repeats} rounds "
          "(integration = the driver's clock, best over the rounds, min..max)")
    print(f"{'border, pulses':24s} {'steps':>11s} {'integr. before [s]':>22s} "
          f"{'after [s]':>17s} {'speed-up':>8s} {'CPU before':>10s} {'after':>6s} "
          f"{'speed-up':>8s} {'E1 before -> after':>30s} {'rel':>8s} {'E2 rel':>8s}")
    for case, _ in RAMP_CASES:
        b = [r[case] for r in runs["before"]]
        a = [r[case] for r in runs["after"]]
        tb = [x["solver_wall"] for x in b]
        ta = [x["solver_wall"] for x in a]
        cb, ca = min(x["cpu"] for x in b), min(x["cpu"] for x in a)
        e1b, e1a, e2b, e2a = b[0]["E1"], a[0]["E1"], b[0]["E2"], a[0]["E2"]
        print(f"{case:24s} {b[0]['steps']:5d}->{a[0]['steps']:<5d} "
              f"{min(tb):7.3f} ({min(tb):4.2f}..{max(tb):4.2f}) "
              f"{min(ta):6.3f} ({min(ta):4.2f}..{max(ta):4.2f}) {min(tb) / min(ta):7.2f}x "
              f"{cb:10.3f} {ca:6.3f} {cb / ca:7.2f}x "
              f"{e1b:.10g} -> {e1a:.10g} {e1a / e1b - 1:+8.1e} {e2a / e2b - 1:+8.1e}")
        for name, xs in (("before", b), ("after", a)):
            if any(x["status"] != "success" for x in xs):
                print(f"    {case} ({name}): not successful, ended at {xs[0]['t_end']:.3g}")
    last = RAMP_CASES[-1][0]
    best = min(r[last]["solver_wall"] for r in runs["after"])
    print(f"    target integration <= 0.5 s ({last}, after): "
          f"{'ok' if best <= 0.5 else 'OVER'} ({best:.3f} s)")


def _tracks(args, quiet=False):
    """The killifish tracks (or the synthetic fallback) and the replay's end."""
    if args.data.is_dir():
        tracked = load_killifish(args.data)
        return tracked, 11.0
    if not quiet:
        print(f"NO killifish data at {args.data}: falling back to synthetic_tracks()")
    tracked = synthetic_tracks()
    return tracked, float(tracked.times[-1])


def run_case(tracked, t_final, repeats, *, free="inner", only_cell=None,
             options=REPLAY_OPTIONS):
    def once():
        rep = build_replay(tracked, PAPER_PARAMETERS, t_final=t_final, free=free,
                           only_cell=only_cell)
        return rep, *replay(rep, options)

    wall, (rep, traj, ds) = best_of(once, repeats)
    return {"wall": wall, "solver_wall": traj.wall_time, "steps": traj.counters["steps"],
            "rhs": traj.counters["rhs_evals"], "t_end": float(traj.times[-1]),
            "status": traj.status, "message": traj.message, "E1": ds.attrs["E1"],
            "E2": ds.attrs["E2"], "frames": ds.attrs["E_frames"], "drift": traj.max_drift,
            "free": len(rep.free), "cells": len(rep.cells)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA,
                    help="killifish data directory (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only-cell", type=int, default=37,
                    help="cell of the --only-cell replay (default 37, the pulse table's first)")
    ap.add_argument("--ramps-only", action="store_true",
                    help="only the restart-ramp comparison (linear against cubic border)")
    ap.add_argument("--baseline", type=Path, metavar="DIR",
                    help="also time the restart-ramp cases with the package in DIR/src (a "
                    "tree before the change, e.g. `git archive main src | tar -x -C DIR`) "
                    "against this tree, alternating processes, and print before -> after")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        _worker(args)
        return

    if args.data.is_dir():
        load_wall, tracked = best_of(lambda: load_killifish(args.data), args.repeats)
        t_final = 11.0
        only = args.only_cell
        print(f"killifish data: {args.data}")
        print(f"loader: load_killifish {load_wall * 1e3:.1f} ms (best of {args.repeats}): "
              f"{tracked.n_cells} cells, {tracked.n_vertices} vertices, {tracked.n_frames} "
              "frames")
    else:
        print(f"NO killifish data at {args.data}: falling back to synthetic_tracks() (a generated "
              "spherical cap; numbers are NOT the killifish replay's)")
        t0 = time.perf_counter()
        tracked = synthetic_tracks()
        print(f"synthetic_tracks(): {time.perf_counter() - t0:.2f} s (generating run, once)")
        t_final = float(tracked.times[-1])
        table = tracked.pulses["perimeter"]
        only = int(table["cell"][0])
    print_ramps(run_ramp_cases(tracked, t_final, args.repeats), args.repeats)
    if args.baseline is not None:
        compare_trees(args.baseline, args)
    if args.ramps_only:
        return
    cases = [("default: IDA inner", dict(free="inner")),
             ("IDA passive", dict(free="passive")),
             ("Euler dt=0.01 inner", dict(free="inner", options=EULER)),
             ("CVODE BDF passive", dict(free="passive", options=CVODE_BDF)),
             (f"IDA --only-cell {only}", dict(only_cell=only))]
    print(f"\nreplays 0 .. {t_final:g} h, paper's final parameters, best of {args.repeats} "
          "(wall = build_replay + replay)")
    head = (f"{'case':24s} {'free':>5s} {'wall [s]':>9s} {'solver [s]':>10s} {'steps':>6s} "
            f"{'RHS':>6s} {'last out [h]':>12s} {'E1':>9s} {'E2':>9s} {'frames':>7s} "
            f"{'drift [R]':>9s}")
    print(head)
    res = {}
    for name, kw in cases:
        r = run_case(tracked, t_final, args.repeats, **kw)
        res[name] = r
        print(f"{name:24s} {r['free']:5d} {r['wall']:9.3f} {r['solver_wall']:10.3f} "
              f"{r['steps']:6d} {r['rhs']:6d} {r['t_end']:12.3f} {r['E1']:9.4g} {r['E2']:9.4g} "
              f"{r['frames']:>7s} {r['drift']:9.2g}")
    for name, r in res.items():
        if r["status"] != "success":
            print(f"    {name}: {r['status']}: {r['message']}")
    d, p, e, b = (res[k] for k in list(res)[:4])
    o = res[list(res)[4]]
    print("\nratios (wall times of this run)")
    print(f"    default IDA inner (to {d['t_end']:.2f} h) / Euler dt=0.01 inner (to "
          f"{e['t_end']:.2f} h): {d['wall'] / e['wall']:.1f}x")
    print(f"    IDA passive / CVODE BDF passive (both to {p['t_end']:.3g} h): "
          f"{p['wall'] / b['wall']:.2f}x")
    print(f"    default IDA inner / IDA passive: {d['wall'] / p['wall']:.2f}x "
          f"({d['free']} vs {p['free']} free vertices)")
    print(f"    IDA --only-cell / IDA passive: {o['wall'] / p['wall']:.2f}x")
    print("\ntargets (not asserted)")
    for name, r in res.items():
        ok_t = "ok" if r["wall"] <= 2.0 else "OVER"
        note = "" if name.startswith(("default", "IDA")) else " (before projection)"
        ok_d = "ok" if r["drift"] <= 1e-8 else "over"
        print(f"    {name:24s} wall {r['wall']:.2f} s <= 2 s: {ok_t}; drift {r['drift']:.2g} R "
              f"<= 1e-8: {ok_d}{note}")


if __name__ == "__main__":
    main()
