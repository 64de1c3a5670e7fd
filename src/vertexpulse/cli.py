"""Command-line interface: ``vertexpulse run | plot | animate | sweep``.

Exit codes: 0 success; 1 the run failed part-way (what was computed is still written, and the
message names the time and the cell or vertex); 2 bad input (scene, tissue or file), with one
error line and nothing written.
"""

from __future__ import annotations

import argparse
import os
import sys
import tomllib
from pathlib import Path

from .errors import SceneError, TissueError, VertexPulseError

__all__ = ["main"]


def _parse_value(text: str):
    """A ``--set`` value: TOML syntax (numbers, strings in quotes, lists), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _want_progress() -> bool:
    return sys.stderr.isatty() and not os.environ.get("CI")


def cmd_run(args) -> int:
    from . import io
    from .scene import load_scene, set_keys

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
    from .runner import run_built
    from .scene import build

    built = build(scene)
    t = built.tissue
    where = "default scene" if args.scene is None else args.scene
    print(f"vertexpulse: {where}: {t.n_cells} cells, {t.n_vertices} vertices, "
          f"targets {built.scene['activity']['cells']}, solver {built.options.label}, "
          f"state {built.model.layout.describe()}", file=sys.stderr)
    traj, ds = run_built(built, progress=_want_progress())
    io.write_dataset(ds, out)
    c = traj.counters
    print(f"vertexpulse: {traj.status}: {traj.message}; {c['steps']} steps, {c['rhs_evals']} "
          f"RHS and {c['jac_evals']} Jacobian evaluations in {traj.wall_time:.2f} s",
          file=sys.stderr)
    print(f"wrote {out.resolve()}")
    return 0 if traj.success else 1


def _open_run(path):
    from . import io

    try:
        return io.read_dataset(path)
    except OSError as exc:
        raise SceneError(str(exc)) from None


def cmd_plot(args) -> int:
    from .plotting import save_run_figure

    ds = _open_run(args.run)
    out = Path(args.output) if args.output else Path(args.run).with_suffix(".png")
    save_run_figure(ds, out, times=args.times)
    print(f"wrote {out.resolve()}")
    return 0


def cmd_animate(args) -> int:
    from .plotting import save_animation

    ds = _open_run(args.run)
    out = Path(args.output) if args.output else Path(args.run).with_suffix(".gif")
    save_animation(ds, out, fps=args.fps)
    print(f"wrote {out.resolve()}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vertexpulse", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene (the embedded default without one)")
    r.add_argument("scene", nargs="?", help="TOML scene file")
    r.add_argument("-o", "--output", help="netCDF output (default: <scene>.nc)")
    r.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                   help="override one scene key (repeatable), e.g. --set solver.method='euler'")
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
    from .sweep import add_sweep_parser

    add_sweep_parser(sub)
    return p


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except (SceneError, TissueError) as exc:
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
