"""Whole-protocol benchmarks, measured side by side in one run (never a timed test).

    python benchmarks/bench_protocol.py [--sizes 494 5000 50000] [--repeats 3]

(a) The default adaptive solver (the embedded scene's ``[solver]``) against explicit Euler at the
    paper's dt = 0.01 on the 494-cell irregular tissue, relax to 5, step alpha = 0.5 on the
    central cell to 10, both activities: wall-time ratio and the error of each against a tight
    CVODE reference (final positions and the target's R and Q); the ratio counts only where the
    default's error is equal or smaller.
(b) The same protocol at matched accuracy: the default method and linear solver at the loosest
    of rtol = atol = 1e-6, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3 whose three errors are all equal to
    or smaller than Euler dt = 0.01's, timed in the same run as Euler (a work-precision reading of
    "equal or better accuracy"; the default tolerance, 1e-6, is far more accurate than Euler).
(c) The same protocol (perimeter activity) with the default solver on noisy regular tissues of
    494, 5 000 and 50 000 cells: wall time, steps, and the fitted cost exponent N^k.
"""

from __future__ import annotations

import argparse
import time
import tomllib

import numpy as np

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.tissue import regular_tissue, voronoi_tissue
from vertexpulse.space import cell_areas
from vertexpulse.app import DEFAULT_SCENE, parse_scene

SIZES = {494: (19, 26), 5000: (50, 100), 50000: (200, 250)}


def default_options() -> SolverOptions:
    scene = parse_scene(tomllib.loads(DEFAULT_SCENE))
    s = scene["solver"]
    return SolverOptions(method=s["method"], linear_solver=s["linear_solver"],
                         preconditioner=s["preconditioner"], rtol=s["rtol"], atol=s["atol"])


def best_of(fn, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def response(model, traj, target):
    pos = traj.positions
    a = [cell_areas(model.tissue.corner_positions(pos[k]), model.topology)[target] for k in (0, 1)]
    q = [model.shape(pos[k])[target] for k in (0, 1)]
    return (a[0] - a[1]) / a[0], q[0] - q[1]


def protocol_model(tissue, target, activity):
    """The protocol of (a): relax to 5, a step alpha = 0.5 of ``activity`` ("perimeter" or
    "medial") on ``target``, to 10; K_A = 1, K_P = 0.5, J = 0.1."""
    key = "alpha_P" if activity == "perimeter" else "alpha_A"
    return VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.5, 0.1),
                       Protocol(t_final=10.0, t_relax=5.0, target_cells=(target,), **{key: 0.5}))


def reference(model):
    """The tight CVODE BDF reference of (a) at t = 5 and 10."""
    return integrate(model, SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-11,
                                          atol=1e-11), [5.0, 10.0])


def errors_against_reference(m, target):
    """``errors(trajectory)`` of the protocol model ``m``: the three errors of (a) and (b)
    (final positions, the target's R and Q) against the tight CVODE :func:`reference`."""
    ref = reference(m)
    r_ref, q_ref = response(m, ref, target)

    def errors(tr):
        r, q = response(m, tr, target)
        return np.abs(tr.states[-1] - ref.states[-1]).max(), abs(r - r_ref), abs(q - q_ref)

    return errors


def part_a(repeats):
    tissue = voronoi_tissue(494, seed=1)
    target = tissue.central_cell()
    dflt = default_options()
    print(f"(a) default solver {dflt.label} rtol={dflt.rtol:g} atol={dflt.atol:g} vs Euler "
          f"dt=0.01, 494-cell irregular tissue, target {target}")
    print(f"{'activity':10s} {'solver':24s} {'wall [s]':>9s} {'pos err':>9s} {'R err':>9s} "
          f"{'Q err':>9s} {'steps':>6s}")
    ratios = {}
    for activity in ("perimeter", "medial"):
        m = protocol_model(tissue, target, activity)
        outs = [5.0, 10.0]
        errors = errors_against_reference(m, target)
        res = {}
        for name, opt in (("euler", SolverOptions(method="euler", dt=0.01)), ("default", dflt)):
            wall, tr = best_of(lambda opt=opt: integrate(m, opt, outs), repeats)
            res[name] = (wall, *errors(tr), tr.counters["steps"])
            print(f"{activity:10s} {opt.label:24s} {wall:9.3f} {res[name][1]:9.2e} "
                  f"{res[name][2]:9.2e} {res[name][3]:9.2e} {res[name][4]:6d}")
        better = all(res["default"][i] <= res["euler"][i] for i in (1, 2, 3))
        ratios[activity] = (res["euler"][0] / res["default"][0], better)
    for activity, (ratio, better) in ratios.items():
        print(f"    {activity}: default is {ratio:.1f}x faster than Euler dt=0.01; "
              f"errors {'equal or smaller in all three' if better else 'NOT all smaller'}")
    return ratios


#: The tolerances tried by (b), tight to loose.
MATCHED_TOLERANCES = (1e-6, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3)


def part_b(repeats):
    tissue = voronoi_tissue(494, seed=1)
    target = tissue.central_cell()
    dflt = default_options()
    print(f"\n(b) {dflt.method}/{dflt.linear_solver} at the loosest tolerance whose errors are all "
          "<= Euler dt=0.01's, same tissue and protocol")
    print(f"{'activity':10s} {'solver':24s} {'tol':>7s} {'wall [s]':>9s} {'pos err':>9s} "
          f"{'R err':>9s} {'Q err':>9s} {'steps':>6s}")
    ratios = {}
    for activity in ("perimeter", "medial"):
        m = protocol_model(tissue, target, activity)
        outs = [5.0, 10.0]
        errors = errors_against_reference(m, target)
        euler = SolverOptions(method="euler", dt=0.01)
        e_err = errors(integrate(m, euler, outs))
        chosen = None
        for tol in MATCHED_TOLERANCES:
            opt = SolverOptions(method=dflt.method, linear_solver=dflt.linear_solver,
                                preconditioner=dflt.preconditioner, rtol=tol, atol=tol)
            if all(a <= b for a, b in zip(errors(integrate(m, opt, outs)), e_err)):
                chosen = (tol, opt)
        if chosen is None:
            print(f"{activity:10s} no tolerance of {MATCHED_TOLERANCES} matches Euler")
            continue
        tol, opt = chosen
        walls = {"euler": np.inf, "matched": np.inf}
        for _ in range(repeats):                # interleaved: the machine is shared
            for name, o in (("euler", euler), ("matched", opt)):
                t0 = time.perf_counter()
                tr = integrate(m, o, outs)
                walls[name] = min(walls[name], time.perf_counter() - t0)
                if name == "matched":
                    steps, err = tr.counters["steps"], errors(tr)
                else:
                    e_steps = tr.counters["steps"]
        for name, o, t, w, e, n in (("euler", euler, "", walls["euler"], e_err, e_steps),
                                    ("matched", opt, f"{tol:g}", walls["matched"], err, steps)):
            print(f"{activity:10s} {o.label:24s} {t:>7s} {w:9.3f} {e[0]:9.2e} {e[1]:9.2e} "
                  f"{e[2]:9.2e} {n:6d}")
        ratios[activity] = walls["euler"] / walls["matched"]
    for activity, ratio in ratios.items():
        print(f"    {activity}: at matched accuracy {ratio:.1f}x faster than Euler dt=0.01")
    return ratios


def part_c(sizes, repeats):
    dflt = default_options()
    print(f"\n(c) whole protocol (perimeter step, relax to 5, run to 10) with {dflt.label}, "
          "noisy regular tissues")
    print(f"{'cells':>7s} {'vertices':>9s} {'build [s]':>9s} {'wall [s]':>9s} {'steps':>6s} "
          f"{'RHS':>6s} {'us/vertex/RHS':>14s}")
    walls = []
    for n in sizes:
        t0 = time.perf_counter()
        tissue = regular_tissue(*SIZES[n], seed=1)
        build_s = time.perf_counter() - t0
        m = VertexModel(tissue, VertexEnergy(tissue, 1.0, 0.5, 0.1),
                        Protocol(t_final=10.0, t_relax=5.0, target_cells=(tissue.central_cell(),),
                                 alpha_P=0.5))
        wall, tr = best_of(lambda: integrate(m, dflt, [5.0, 10.0]), repeats if n < 10000 else 1)
        walls.append(wall)
        per = wall / tr.counters["rhs_evals"] / tissue.n_vertices * 1e6
        print(f"{n:7d} {tissue.n_vertices:9d} {build_s:9.2f} {wall:9.3f} "
              f"{tr.counters['steps']:6d} {tr.counters['rhs_evals']:6d} {per:14.3f}")
    if len(sizes) > 1:
        k = np.polyfit(np.log(sizes), np.log(walls), 1)[0]
        k_end = np.log(walls[-1] / walls[0]) / np.log(sizes[-1] / sizes[0])
        print(f"    cost exponent: fitted N^{k:.2f}; end to end N^{k_end:.2f} (target <= 1.2)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-a", action="store_true")
    ap.add_argument("--skip-b", action="store_true")
    ap.add_argument("--skip-c", action="store_true")
    args = ap.parse_args(argv)
    if not args.skip_a:
        part_a(args.repeats)
    if not args.skip_b:
        part_b(args.repeats)
    if args.skip_c:
        return
    part_c(args.sizes, args.repeats)


if __name__ == "__main__":
    main()
