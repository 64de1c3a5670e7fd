"""Replays of the tracked killifish tissue (paper Sec. V), timed side by side in one run (never a
timed test).

    python benchmarks/bench_replay.py [--data DIR] [--repeats 3] [--only-cell 37]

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

Without the data it falls back to ``vertexpulse.tracking.replay.synthetic_tracks()`` (a generated cap,
4 h) and says so.
"""

from __future__ import annotations

import argparse
import time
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
    args = ap.parse_args(argv)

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
