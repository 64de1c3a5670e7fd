"""Command-line interface: ``vertexpulse run | plot | animate | sweep | killifish | fit``.

Exit codes: 0 success; 1 the run failed part-way (what was computed is still written, and the
message names the time and the cell or vertex); 2 bad input (scene, tissue, file, option or
parameter), with one error line and nothing written.

The choices and defaults of the options come from the library's definitions (solver options:
:data:`vertexpulse.solve.OPTIONS` through the scene schema; replays and fits:
:data:`~vertexpulse.paper.REPLAY_METHODS`, :data:`~vertexpulse.paper.REPLAY_OPTIONS`,
:data:`~vertexpulse.paper.ACTIVITIES`, :data:`~vertexpulse.paper.FREE_MODES`,
:data:`~vertexpulse.paper.GRADIENTS`). Library errors name parameters (``only_cell``); the
command line names the flag that set them (``--only-cell``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from contextlib import ExitStack, contextmanager
from dataclasses import replace
from pathlib import Path

from vertexpulse.app.runner import run_built
from vertexpulse.app.scene import SCHEMA, build, load_scene, set_keys
from vertexpulse.app.sweep import (
    combine,
    default_workers,
    load_sweep,
    open_client,
    point_done,
    run_points,
    want_progress,
)
from vertexpulse.errors import (
    FitError,
    ParameterError,
    ReplayError,
    SceneError,
    TissueError,
    VertexPulseError,
)
from vertexpulse.io.formats import atomic_path, read_dataset, write_dataset
from vertexpulse.paper.fit import (
    GLOBAL_NAMES,
    GRADIENTS,
    PULSE_NAMES,
    FitProblem,
    compare_activities,
    fit,
    fit_cells,
    fit_dataset,
)
from vertexpulse.paper.replay import (
    ACTIVITIES,
    FREE_MODES,
    PAPER_FIRST_STAGE,
    PAPER_PARAMETERS,
    REPLAY_METHODS,
    REPLAY_OPTIONS,
    build_replay,
    replay,
    replay_options,
)
from vertexpulse.paper.tracks import load_killifish, read_pulse_table, read_tracks
from vertexpulse.plot.figures import save_animation, save_replay_figure, save_run_figure
from vertexpulse.solve.options import T1_OPTION, T1Options

__all__ = ["main", "make_parser"]

#: Errors of bad input: exit 2.
BAD_INPUT = (SceneError, TissueError, ParameterError, ReplayError, FitError)
#: Library parameter names -> the flags of ``killifish replay`` and ``fit`` that set them.
REPLAY_FLAGS = {"only_cell": "--only-cell", "t_final": "--t-final", "free": "--free",
                "activity": "--activity", "method": "--method", "solver.rtol": "--rtol",
                "solver.atol": "--rtol", "solver.dt": "--dt", "gradient": "--gradient",
                "t1.threshold": "--t1-threshold", "t1.new_length": "--t1-new-length"}


@contextmanager
def _flags(flags: dict):
    """Re-raise a bad-input error whose message starts with a parameter name (``only_cell =
    5: ...``, ``solver.rtol must be ...``) with the flag that set it (``--only-cell 5: ...``)."""
    try:
        yield
    except (ParameterError, ReplayError, FitError) as exc:
        msg = str(exc)
        for name, flag in flags.items():
            for sep in (" = ", " "):
                if msg.startswith(name + sep):
                    raise type(exc)(f"{flag} {msg[len(name) + len(sep):]}") from None
        raise


def _parse_value(text: str):
    """A ``--set`` value: TOML syntax (numbers, strings in quotes, lists), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def cmd_run(args) -> int:
    scene = load_scene(args.scene)
    overrides = {}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise SceneError(f"--set {item!r}: expected TABLE.KEY=VALUE")
        overrides[key.strip()] = _parse_value(value.strip())
    scene = set_keys(scene, overrides, what="--set")
    out = Path(args.output) if args.output else Path(
        (Path(args.scene).stem if args.scene else "vertexpulse_default") + ".nc")
    if not out.parent.exists():
        raise SceneError(f"-o {out}: the folder {out.parent} does not exist")
    built = build(scene)
    t = built.tissue
    where = "default scene" if args.scene is None else args.scene
    print(f"vertexpulse: {where}: {t.n_cells} cells, {t.n_vertices} vertices, "
          f"targets {built.scene['activity']['cells']}, solver {built.options.label}, "
          f"state {built.model.layout.describe()}", file=sys.stderr)
    traj, ds = run_built(built, progress=want_progress())
    write_dataset(ds, out)
    c = traj.counters
    print(f"vertexpulse: {traj.status}: {traj.message}; {c['steps']} steps, {c['rhs_evals']} "
          f"RHS and {c['jac_evals']} Jacobian evaluations in {traj.wall_time:.2f} s",
          file=sys.stderr)
    print(f"wrote {out.resolve()}")
    return 0 if traj.success else 1


def _open_run(path):
    try:
        return read_dataset(path)
    except OSError as exc:
        raise SceneError(str(exc)) from None


def cmd_plot(args) -> int:
    ds = _open_run(args.run)
    out = Path(args.output) if args.output else Path(args.run).with_suffix(".png")
    save_run_figure(ds, out, times=args.times)
    print(f"wrote {out.resolve()}")
    return 0


def cmd_animate(args) -> int:
    ds = _open_run(args.run)
    out = Path(args.output) if args.output else Path(args.run).with_suffix(".gif")
    save_animation(ds, out, fps=args.fps)
    print(f"wrote {out.resolve()}")
    return 0


def _load_tracked(data):
    """The killifish directory, or a tracked-tissue netCDF file (vertexpulse.paper.tracks
    format)."""
    path = Path(data)
    if path.is_dir():
        return load_killifish(path)
    if path.is_file():
        return read_tracks(path)
    raise TissueError(f"--data {data}: no such directory or file (the killifish data directory, "
                      "e.g. ../shared/data/killifish, or a tracked-tissue netCDF file)")


def cmd_killifish_replay(args) -> int:
    tracked = _load_tracked(args.data)
    out = Path(args.output) if args.output else Path("killifish_replay.nc")
    if not out.parent.exists():
        raise SceneError(f"-o {out}: the folder {out.parent} does not exist")
    table = read_pulse_table(args.pulses, tracked.n_cells) if args.pulses else None
    with _flags(REPLAY_FLAGS):
        params = replace(PAPER_PARAMETERS, activity=args.activity)
        rep = build_replay(tracked, params, t_final=args.t_final, only_cell=args.only_cell,
                           free=args.free, pulse_table=table)
        options = replay_options(args.method, args.rtol, args.dt)
        t1 = T1Options(enabled=not args.no_t1, threshold=args.t1_threshold,
                       new_length=args.t1_new_length)
    if table is None and "perimeter" not in tracked.pulses:
        print("vertexpulse: no pulse table (give --pulses FILE): replaying without pulses",
              file=sys.stderr)
    lay = rep.model.layout
    print(f"vertexpulse: replay of {args.data}: {len(rep.free)} free vertices, "
          f"{len(rep.cells)} modelled cells, {len(rep.pulses)} pulses ({args.activity}), "
          f"0..{args.t_final:g} h, solver {options.label}, state {lay.describe()}",
          file=sys.stderr)
    traj, ds = replay(rep, options, progress=want_progress(), t1=t1)
    write_dataset(ds, out)
    c = traj.counters
    print(f"vertexpulse: {traj.status}: {traj.message}; {c['steps']} steps in "
          f"{traj.wall_time:.2f} s; drift off the sphere {traj.max_drift:.2g} R",
          file=sys.stderr)
    if t1.enabled:
        print(f"vertexpulse: {ds.attrs['n_t1']} T1 transition(s) (l_T1 = "
              f"{ds.attrs['l_T1_um']:.3g} um, l_new = {ds.attrs['l_new_um']:.3g} um)"
              + "".join(f"; t = {t:.6g} h: edge {v[0]}-{v[1]}, cells {c[0]}, {c[1]} lose it, "
                        f"{c[2]}, {c[3]} gain it" for t, v, c in
                        zip(ds["t1_time"].values, ds["t1_vertices"].values,
                            ds["t1_cells"].values)), file=sys.stderr)
    print(f"E1 = {ds.attrs['E1']:.6g}  E2 = {ds.attrs['E2']:.6g}  (frames "
          f"{ds.attrs['E_frames']})")
    print(f"wrote {out.resolve()}")
    return 0 if traj.success else 1


def cmd_killifish_plot(args) -> int:
    ds = _open_run(args.replay)
    for var in ("area", "perimeter", "position", "cell_vertices"):
        if var not in ds:
            raise SceneError(f"{args.replay}: not a replay (no variable {var!r}; write one with "
                             "'vertexpulse killifish replay')")
    out = Path(args.output) if args.output else Path(args.replay).with_suffix(".png")
    save_replay_figure(ds, out)
    print(f"wrote {out.resolve()}")
    return 0


def _add_killifish_parser(sub):
    k = sub.add_parser("killifish", help="replay tracked killifish (or your own) tissue on "
                       "the sphere, and draw it")
    ksub = k.add_subparsers(dest="killifish_command", required=True)
    r = ksub.add_parser("replay", help="run the paper's final model against the tracks and "
                        "print E1, E2")
    r.add_argument("--data", required=True,
                   help="killifish data directory, or a tracked-tissue netCDF file")
    r.add_argument("-o", "--output", help="netCDF output (default: killifish_replay.nc)")
    r.add_argument("--only-cell", type=int, metavar="N",
                   help="free only the vertices of cell N (0-based); all else follows the data")
    r.add_argument("--free", choices=FREE_MODES, default=FREE_MODES[0],
                   help="which vertices move: every vertex the data do not prescribe (inner, "
                        "default), or only those of no pulsing cell (passive: the paper's "
                        "first-stage fit)")
    r.add_argument("--activity", choices=ACTIVITIES, default=PAPER_PARAMETERS.activity,
                   help="the pulses drive P0 (perimeter, the paper's final model) or A0")
    r.add_argument("--pulses", metavar="FILE",
                   help="pulse table (pulsoPer.txt format); default: the data's own")
    r.add_argument("--t-final", type=float, default=11.0, help="end time [h] (default 11)")
    r.add_argument("--method", default=REPLAY_OPTIONS.method, choices=REPLAY_METHODS,
                   help=f"integrator (default: {REPLAY_OPTIONS.method}; IDA on the DAE, CVODE "
                        "and Euler on the constrained ODE)")
    r.add_argument("--rtol", type=float,
                   help="relative = absolute tolerance (default: "
                        f"{REPLAY_OPTIONS.rtol:g}, that of vertexpulse.paper.REPLAY_OPTIONS)")
    r.add_argument("--dt", type=float,
                   help=f"Euler step [h] (default {REPLAY_OPTIONS.dt:g})")
    r.add_argument("--no-t1", action="store_true",
                   help="no T1 transitions: a shrinking edge stops the run (the old behaviour)")
    r.add_argument("--t1-threshold", type=float, default=T1_OPTION["threshold"].default,
                   metavar="X", help="l_T1 relative to the mean initial edge (default "
                                     f"{T1_OPTION['threshold'].default:g})")
    r.add_argument("--t1-new-length", type=float, default=T1_OPTION["new_length"].default,
                   metavar="X", help="l_new relative to the mean initial edge (default "
                                     f"{T1_OPTION['new_length'].default:g})")
    r.set_defaults(func=cmd_killifish_replay)
    pl = ksub.add_parser("plot", help="draw a replay: 15 pulsing cells and the tissue")
    pl.add_argument("replay", help="netCDF written by 'vertexpulse killifish replay'")
    pl.add_argument("-o", "--output", help="PNG (default: <replay>.png)")
    pl.set_defaults(func=cmd_killifish_plot)


def cmd_fit(args) -> int:
    tracked = _load_tracked(args.data)
    if args.pulses:
        tracked = replace(tracked, pulses={**tracked.pulses, "perimeter": read_pulse_table(
            args.pulses, tracked.n_cells)})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = PAPER_FIRST_STAGE if args.start == "first-stage" else PAPER_PARAMETERS
    with _flags(REPLAY_FLAGS):
        base = replace(base, activity=args.activity)
        options = replay_options(REPLAY_OPTIONS.method, args.rtol)
    names = tuple(n for n in (args.globals or "").split(",") if n)
    pulse_names = tuple(n for n in (args.pulse_params or "").split(",") if n)
    if not (names or args.compare or pulse_names):
        raise FitError("nothing to fit: give --global NAMES, --pulse-params NAMES or "
                       "--compare")
    g = cells = None
    progress = want_progress()
    with open_client(args.workers, args.scheduler) as client, _flags(REPLAY_FLAGS):
        if names:
            prob = FitProblem(tracked, base, global_names=names, free=args.free,
                              t_final=args.t_final, options=options)
            print(f"vertexpulse: global fit of {list(names)} on {len(prob.cells)} cells x "
                  f"{len(prob.frames)} frames ({args.free} vertices free)", file=sys.stderr)
            g = fit(prob, client=client, cache=out / "global_cache.npz", progress=progress,
                    max_nfev=args.max_nfev, gradient=args.gradient)
            with atomic_path(out / "global.json") as tmp:
                Path(tmp).write_text(json.dumps(g.to_dict(), indent=1))
            print(f"E1 + E2: start {g.cost0:.6g} -> fit {g.cost:.6g} ({g.n_evaluations} "
                  f"replays; {g.message})")
            for row in g.table():
                print(f"  {row['name']:>10s} = {row['fit']:.4g}  [{row['ci_low']:.4g}, "
                      f"{row['ci_high']:.4g}]  (start {row['start']:.4g})")
            base = replace(g.problem.unpack(g.x)[0], activity=args.activity)
        if args.compare or pulse_names:
            kw = dict(pulse_names=pulse_names or ("amplitude",), t_final=args.t_final,
                      options=options, client=client, out_dir=out / "cells", progress=progress)
            cells = compare_activities(tracked, base, **kw) if args.compare else \
                fit_cells(tracked, base, activities=(args.activity,), **kw)
            for r in cells:
                line = "  ".join(f"{a}: E1+E2 {r[a]['cost']:.4g} AIC {r[a]['aic']:.1f}"
                                 for a in ("perimeter", "medial") if a in r)
                print(f"cell {r['cell']:3d}  {line}" + (f"  -> {r['best']}" if "best" in r
                                                        else ""))
            if args.compare:
                n_p = sum(r["best"] == "perimeter" for r in cells)
                tot = {a: sum(float(r[a]["aic"]) for r in cells) for a in ("perimeter",
                                                                          "medial")}
                print(f"perimeter activity better in {n_p} of {len(cells)} cells; summed AIC "
                      f"perimeter {tot['perimeter']:.1f}, medial {tot['medial']:.1f}")
    write_dataset(fit_dataset(g, cells), out / "fit.nc")
    print(f"wrote {(out / 'fit.nc').resolve()}")
    return 0


def _add_fit_parser(sub):
    f = sub.add_parser("fit", help="fit global and per-pulse parameters to tracked cells; "
                       "medial against perimeter activity")
    f.add_argument("--data", required=True,
                   help="killifish data directory, or a tracked-tissue netCDF file")
    f.add_argument("--global", dest="globals", metavar="NAMES",
                   help="comma-separated globals to fit, e.g. K_A_l0sq,K_P,nu_A,m_A "
                        f"(of {', '.join(GLOBAL_NAMES)})")
    f.add_argument("--pulse-params", metavar="NAMES",
                   help="per-pulse parameters fitted cell by cell (--only-cell fits): "
                        f"{PULSE_NAMES[0]}, optionally {','.join(PULSE_NAMES[1:])}")
    f.add_argument("--compare", action="store_true",
                   help="fit every pulsing cell with perimeter and with medial activity and "
                        "compare (residuals, AIC, BIC)")
    f.add_argument("--pulses", metavar="FILE",
                   help="pulse table (pulsoPer.txt format); default: the data's own")
    f.add_argument("--activity", choices=ACTIVITIES, default=PAPER_PARAMETERS.activity)
    f.add_argument("--start", choices=("paper", "first-stage"), default="paper",
                   help="starting globals: the paper's final or first-stage values")
    f.add_argument("--free", choices=FREE_MODES, default=FREE_MODES[0])
    f.add_argument("--t-final", type=float, default=11.0)
    f.add_argument("--rtol", type=float,
                   help="tolerance of every replay (default: the replay's own)")
    f.add_argument("--max-nfev", type=int, default=50, help="optimiser evaluations at most")
    f.add_argument("--gradient", choices=GRADIENTS, default=GRADIENTS[0],
                   help="Jacobian of the global fit: forward differences on the workers "
                        "(default, faster here: benchmarks/bench_gradients.py) or forward "
                        "sensitivities through the exact Jacobian")
    f.add_argument("--workers", type=int, default=2, help="local dask workers")
    f.add_argument("--scheduler", help="address of a running dask scheduler")
    f.add_argument("--out", default="fit_out",
                   help="output folder: fit.nc, global.json, cells/*.json, the evaluation "
                        "cache (a rerun with the same folder resumes)")
    f.set_defaults(func=cmd_fit)


def cmd_sweep(args) -> int:
    """``vertexpulse sweep SWEEP.toml``: run (or resume) a sweep and combine it.

    Returns 0 when every point succeeded, 1 when some point failed (all are still written),
    and raises :class:`SceneError` (exit 2) for a bad sweep file or scheduler address.
    """
    sweep = load_sweep(args.sweep)
    if args.scheduler and args.workers is not None:
        raise SceneError("--workers sets the size of the LocalCluster; with --scheduler the "
                         "cluster is yours")
    if args.workers is not None and args.workers < 1:
        raise SceneError(f"--workers must be >= 1, got {args.workers}")
    sweep.claim_output()
    n = len(sweep.points)
    done = sum(point_done(p, sweep.output) for p in sweep.points)
    workers = args.workers or default_workers()
    where = args.scheduler or f"a LocalCluster of {workers} workers"
    todo = f"running {n - done} on {where}" if done < n else "nothing to run"
    print(f"vertexpulse: sweep {args.sweep}: {n} points, {done} already in {sweep.output}; "
          f"{todo}", file=sys.stderr)
    if done < n:
        with ExitStack() as stack:
            try:
                client = stack.enter_context(open_client(workers, args.scheduler))
            except (OSError, TimeoutError, ValueError) as exc:
                raise SceneError(f"--scheduler {args.scheduler}: cannot connect ({exc})") \
                    from None
            run_points(sweep.points, sweep.task, sweep.output, client=client,
                       progress=want_progress())
    if args.no_combine:
        print(f"wrote {sweep.output.resolve()}")
        return 0
    ds = combine(sweep.points, sweep.output)
    write_dataset(ds, sweep.combined)
    failed = int((ds["status"] != "success").sum())
    if failed:
        print(f"vertexpulse: {failed} of {n} points failed (see the status and message "
              "variables)", file=sys.stderr)
    print(f"wrote {sweep.combined.resolve()}")
    return 1 if failed else 0


def add_sweep_parser(subparsers):
    """Add the ``sweep`` subcommand to an ``argparse`` subparsers object; returns its parser."""
    s = subparsers.add_parser(
        "sweep", help="run a parameter sweep, one task per point on dask.distributed",
        description="Run every point of a sweep file as a dask task, one netCDF per point "
                    "(points already written are skipped: rerun to resume), then combine them "
                    "into one dataset with the swept keys as coordinates.")
    s.add_argument("sweep", help="TOML sweep file")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of a running dask scheduler (default: start a LocalCluster)")
    s.add_argument("--workers", type=int, metavar="N",
                   help="LocalCluster worker processes (default: the CPUs available)")
    s.add_argument("--no-combine", action="store_true",
                   help="only write the point files")
    s.set_defaults(func=cmd_sweep)
    return s


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vertexpulse", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene (the embedded default without one)")
    r.add_argument("scene", nargs="?", help="TOML scene file")
    r.add_argument("-o", "--output", help="netCDF output (default: <scene>.nc)")
    r.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                   help="override one scene key (repeatable), e.g. --set solver.method='euler' "
                        f"(solver methods: {', '.join(SCHEMA['solver']['method'][2])})")
    r.set_defaults(func=cmd_run)
    pl = sub.add_parser("plot", help="draw a run: tissue at chosen times, targets' R(t), Q(t)")
    pl.add_argument("run", help="netCDF written by 'vertexpulse run'")
    pl.add_argument("-o", "--output", help="PNG (default: <run>.png)")
    pl.add_argument("--times", type=float, nargs="+", help="times of the tissue panels")
    pl.set_defaults(func=cmd_plot)
    an = sub.add_parser("animate", help="write a GIF of a run")
    an.add_argument("run")
    an.add_argument("-o", "--output", help="GIF (default: <run>.gif)")
    an.add_argument("--fps", type=int, default=10)
    an.set_defaults(func=cmd_animate)
    add_sweep_parser(sub)
    _add_killifish_parser(sub)
    _add_fit_parser(sub)
    return p


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except BAD_INPUT as exc:
        print(f"vertexpulse: error: {exc}", file=sys.stderr)
        return 2
    except VertexPulseError as exc:
        print(f"vertexpulse: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("vertexpulse: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
