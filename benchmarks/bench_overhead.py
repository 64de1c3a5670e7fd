"""Where a run's time goes: the model's callbacks, the SUNDIALS solver, and the driver's own
per-step Python work (issue 13, item 3).

    python benchmarks/bench_overhead.py [--kernels numpy numba] [--data DIR] [--repeats 3]

Runs, under ``cProfile``, (a) the 494-cell protocol of ``bench_protocol.py`` (a) with the default
solver (CVODE/GMRES, both activities) and (b) the killifish replay (IDA, 0 -> 11 h, T1s; skipped
when the tracks are absent), and splits the profiled time by where the code lives:

- ``model``: self time in ``vertexpulse.physics``, ``.space``, ``.model``, ``.tissue`` (the
  right-hand side, Jacobian and products, T1 edge lengths, pulse rates) and in numpy/numba
  called from there;
- ``solver``: self time in scikit-sundae (its Cython ``step``: SUNDIALS' C code, the dense or
  sparse linear algebra and the callback glue);
- ``driver``: self time in ``vertexpulse.solve`` (the segment loop, output interpolation, health
  checks, counters, event location) and ``vertexpulse.paper`` (the replay's segments);
- ``other``: the rest (Python's own functions, imports).

numpy and built-in functions are charged to the nearest layer up their chain of callers
(their self time split by the share of calls from each). The profiler adds a few hundred ns to
every Python call, so ``driver`` and ``model`` are overstated against ``solver`` by about that
much per call; the unprofiled wall time (best of ``--repeats`` after a warm-up run) is printed
next to the profiled one, and the per-step figure of the driver is its profiled self time over
the steps taken.

Last, the floor under the protocol: the default solver stepped one step at a time on a linear
problem of the protocol's size with a one-line right-hand side (:func:`sundials_floor`), its
cost per step without the RHS, and what the protocol's steps cost at that rate; and the same
run in CVODE's normal mode (its own step loop), what stepping from Python costs over it.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = HERE.parents[1] / "shared" / "data" / "killifish"
LAYERS = {"model": ("vertexpulse/physics", "vertexpulse/space", "vertexpulse/model",
                    "vertexpulse/tissue"),
          "driver": ("vertexpulse/solve", "vertexpulse/paper", "vertexpulse/io"),
          "solver": ("sksundae",)}


def layer_of(filename: str) -> str:
    for name, keys in LAYERS.items():
        if any(k in filename for k in keys):
            return name
    return "other"


def split(profile: cProfile.Profile) -> dict:
    """Self time by layer; a function outside the layers (numpy, builtins) is charged to the
    nearest layers up its chain of callers, in proportion to the calls from each."""
    stats = pstats.Stats(profile).stats
    memo: dict = {}

    def shares(func, seen=()):
        if func in memo:
            return memo[func]
        own = layer_of(func[0])
        callers = stats[func][4] if func in stats else {}
        if own != "other" or not callers or func in seen:
            out = {own: 1.0}
        else:
            out, total = {}, 0
            for cf, c in callers.items():
                n = c[0] if isinstance(c, tuple) else c
                total += n
                for lay, w in shares(cf, seen + (func,)).items():
                    out[lay] = out.get(lay, 0.0) + n * w
            out = {k: v / max(total, 1) for k, v in out.items()}
        if not seen:
            memo[func] = out
        return out

    out = {k: 0.0 for k in (*LAYERS, "other")}
    for func, (_, _, tt, _, _) in stats.items():
        for lay, w in shares(func).items():
            out[lay] += tt * w
    return out


def profiled(fn, repeats=3):
    """Best unprofiled wall of ``repeats`` calls after a first one (which compiles and fills the
    caches), then one profiled call."""
    fn()
    wall = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        wall = min(wall, time.perf_counter() - t0)
    pr = cProfile.Profile()
    pr.enable()
    t0 = time.perf_counter()
    res = fn()
    prof_wall = time.perf_counter() - t0
    pr.disable()
    return wall, prof_wall, split(pr), res


def report(name, wall, prof_wall, parts, steps):
    tot = sum(parts.values())
    cells = "  ".join(f"{k} {100 * v / tot:4.1f} %" for k, v in parts.items())
    print(f"{name:34s} wall {wall:7.3f} s (profiled {prof_wall:7.3f})  {cells}  driver "
          f"{1e6 * parts['driver'] / max(steps, 1):6.1f} us/step over {steps} steps", flush=True)


def protocol_runs():
    """The two runs of ``bench_protocol.py`` (a) with the default solver (the energy is built
    here, after ``VERTEXPULSE_KERNELS`` is set)."""
    from bench_protocol import default_options, protocol_model

    from vertexpulse import integrate
    from vertexpulse.tissue import voronoi_tissue
    tissue = voronoi_tissue(494, seed=1)
    target = tissue.central_cell()
    opts = default_options()
    for activity in ("perimeter", "medial"):
        m = protocol_model(tissue, target, activity)
        yield f"494-cell protocol, {activity}", lambda m=m: integrate(m, opts, [5.0, 10.0])


def replay_run(data):
    from vertexpulse.paper import PAPER_PARAMETERS, build_replay, load_killifish, replay
    tracked = load_killifish(data)

    def run():
        rep = build_replay(tracked, PAPER_PARAMETERS, t_final=11.0)
        return replay(rep, frames=range(1, 56))[0]
    return "killifish replay (IDA, T1s)", run


def sundials_floor(n: int, repeats: int = 5) -> tuple[float, int, int, float, float]:
    """CVODE Adams/GMRES (the default solver) stepped one step at a time, as the driver does,
    on ``y' = -lambda y`` with ``n`` unknowns and a one-line numpy right-hand side: what the
    solver, scikit-sundae's callback glue and the step loop cost with nearly no model.

    Returns the best wall of ``repeats`` runs to t = 5 [s], the steps and RHS calls it took, the
    cost of one such RHS call [s] (to subtract), and the best wall of the same run in one call
    of CVODE's normal mode (its own step loop in C, no return to Python between steps) [s]."""
    import numpy as np
    from sksundae.cvode import CVODE

    lam = np.linspace(1.0, 3.0, n)

    def rhs(t, y, yp):
        np.multiply(y, -lam, out=yp)

    solver = CVODE(rhs, method="Adams", linsolver="gmres", rtol=1e-6, atol=1e-8)
    best, steps, res = float("inf"), 0, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        solver.init_step(0.0, np.ones(n))
        steps, t = 0, 0.0
        while t < 5.0:
            res = solver.step(5.0, method="onestep", tstop=5.0)
            t, steps = res.t, steps + 1
        best = min(best, time.perf_counter() - t0)
    normal = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        solver.init_step(0.0, np.ones(n))
        solver.step(5.0, method="normal", tstop=5.0)
        normal = min(normal, time.perf_counter() - t0)
    yp = np.empty(n)
    t0 = time.perf_counter()
    for _ in range(1000):
        rhs(0.0, res.y, yp)
    return best, steps, int(res.nfev), (time.perf_counter() - t0) / 1000, normal


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kernels", nargs="*", default=["numpy", "numba"])
    ap.add_argument("--data", default=str(DEFAULT_DATA))
    ap.add_argument("--repeats", type=int, default=3,
                    help="unprofiled runs after a warm-up one; the best is printed")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)
    protocol = None                                 # (unknowns, steps) of the 494 protocol
    for kernels in args.kernels:
        os.environ["VERTEXPULSE_KERNELS"] = kernels
        print(f"-- kernels = {kernels}")
        runs = list(protocol_runs())
        if Path(args.data).is_dir():
            runs.append(replay_run(args.data))
        else:
            print(f"   (no tracks in {args.data}: killifish replay skipped)")
        for name, fn in runs:
            wall, prof_wall, parts, traj = profiled(fn, args.repeats)
            report(name, wall, prof_wall, parts, traj.counters["steps"])
            if protocol is None:                    # the first run: the protocol, perimeter
                protocol = (traj.states.shape[1], traj.counters["steps"])
    n, protocol_steps = protocol
    wall, steps, nfev, per_rhs, normal = sundials_floor(n)
    per_step = (wall - nfev * per_rhs) / steps
    print(f"-- floor: CVODE Adams/GMRES stepped one by one on y' = -lambda y, {n} unknowns: "
          f"{steps} steps, {nfev} RHS in {1e3 * wall:.2f} ms, {1e6 * per_step:.0f} us a step "
          f"without the RHS; the 494-cell protocol's {protocol_steps} steps cost "
          f"{1e3 * protocol_steps * per_step:.1f} ms before any model work; the same run in "
          f"CVODE's own loop (normal mode) {1e3 * normal:.2f} ms, "
          f"{1e6 * (wall - normal) / steps:.0f} us a step less")


if __name__ == "__main__":
    main()
