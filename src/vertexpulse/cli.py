"""Command-line interface: ``vertexpulse run | plot | animate | sweep | tracks | replay | export |
killifish | fit``.

Exit codes: 0 success; 1 the run failed part-way (what was computed is still written, and the
message names the time and the cell or vertex); 2 bad input (scene, tissue, file, option,
parameter or output path), with one error line and nothing written.

One boundary: every subcommand checks all its arguments before any work (before a dask cluster,
a tissue or an integration): numbers and names of the flags, the input files (read as UTF-8
text where they are text: bad bytes are one line naming the file and the byte offset), a
``--scheduler`` that answers, and every output target (:mod:`vertexpulse.io.locks`): its folder
exists, it is not a directory (``-o out/`` or ``-o existing_dir`` is refused with the file name
to give), not a device or fifo, not one of the inputs; then it is locked (``.NAME.lock`` beside
it, holding the pid: a second writer exits 2 at once naming the lock and that pid), and the
temporary files of a killed writer of the same target are removed. Nothing reaches the user as a
traceback: an unexpected exception is one line ``internal error: ...`` with exit 1, and
``--debug`` (or ``VERTEXPULSE_DEBUG=1``) prints the traceback as well.

The choices and defaults of the options come from the library's definitions (solver options:
:data:`vertexpulse.solve.OPTIONS` through the scene schema; replays and fits:
:data:`~vertexpulse.paper.REPLAY_METHODS`, :data:`~vertexpulse.paper.REPLAY_OPTIONS`,
:data:`~vertexpulse.paper.ACTIVITIES`, :data:`~vertexpulse.paper.FREE_MODES`,
:data:`~vertexpulse.paper.GRADIENTS`). Library errors name parameters (``only_cell``); the
command line names the flag that set them (``--only-cell``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import tomllib
import traceback
import warnings
from contextlib import ExitStack, contextmanager
from dataclasses import fields, replace
from pathlib import Path


from vertexpulse.errors import (
    FitError,
    ParameterError,
    ReplayError,
    SceneError,
    SceneWarning,
    TissueError,
    VertexPulseError,
    check_integer,
    check_number,
    interrupt_exit,
    signal_exit,
    interrupted,
    undecodable,
)
from vertexpulse.io.locks import OutputError, check_output, output_lock

__all__ = ["main", "make_parser"]

#: The most tissue panels ``plot --times`` draws.
MAX_PANELS = 12
#: Errors of bad input: exit 2.
BAD_INPUT = (SceneError, TissueError, ParameterError, ReplayError, FitError, OutputError)
#: Environment variable that, set to anything but "", "0", "false", "no" or "off" (any case),
#: acts as ``--debug``.
DEBUG_ENV = "VERTEXPULSE_DEBUG"
FALSE_WORDS = ("", "0", "false", "f", "no", "n", "off", "none")
#: Variables ``plot``/``animate`` need in a run dataset, and ``killifish plot`` in a replay.
RUN_VARIABLES = ("time", "position", "cell_vertices", "cell_area", "cell_anisotropy", "target")
REPLAY_VARIABLES = ("time", "area", "perimeter", "position", "cell_vertices")
#: Library parameter names -> the flags of ``killifish replay`` and ``fit`` that set them.
REPLAY_FLAGS = {"only_cell": "--only-cell", "t_final": "--t-final", "free": "--free",
                "activity": "--activity", "method": "--method", "solver.rtol": "--rtol",
                "solver.atol": "--rtol", "solver.dt": "--dt", "gradient": "--gradient",
                "t1.threshold": "--t1-threshold", "t1.new_length": "--t1-new-length",
                "max_nfev": "--max-nfev", "border": "--border", "pulse_kinks": "--pulse-kinks",
                "linear_solver": "--linear-solver"}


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


class _Parser(argparse.ArgumentParser):
    """argparse's parser with its errors as one line (``vertexpulse: error: ...``, exit 2), like
    every other refusal of the command line, instead of the usage block and the error; the
    subcommands' parsers are of this class too."""

    def error(self, message):
        where = "" if self.prog == "vertexpulse" else f"{self.prog}: "
        self.exit(2, f"vertexpulse: error: {where}{message} (see '{self.prog} --help')\n")


#: ``--debug``, accepted before or after the subcommand (absent unless given).
_DEBUG = argparse.ArgumentParser(add_help=False)
_DEBUG.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                    help=f"print the traceback of an error (or set {DEBUG_ENV}=1)")
#: What every ``-o`` help says about folders.
_O_FOLDER = ("; its folder must exist, and a directory (-o out/ or an existing one) is refused "
             "with the file name to give")


def _parse_value(text: str):
    """A ``--set`` value: TOML syntax (numbers, strings in quotes, lists), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


# ================================================================================================
# the boundary: checks before any work
# ================================================================================================
def _number(flag: str, value, bound: str = "positive") -> None:
    """A flag's number: finite and within ``bound`` (:data:`vertexpulse.errors.BOUNDS`)."""
    if value is not None:
        check_number(flag, value, bound, ParameterError)


def _integer(flag: str, value, bound: str = "positive") -> None:
    if value is not None:
        check_integer(flag, value, bound, ParameterError)


#: Local worker processes a command may start, per core of this machine: each is a Python
#: process with the model loaded (~150 MB); more only share the cores and the memory.
MAX_WORKERS_PER_CORE = 8


def _workers(flag: str, value) -> None:
    """``--workers``: a positive integer, at most :data:`MAX_WORKERS_PER_CORE` per core."""
    import os
    _integer(flag, value)
    cores = os.cpu_count() or 1
    if value is not None and value > MAX_WORKERS_PER_CORE * cores:
        raise ParameterError(f"{flag} {value}: more than {MAX_WORKERS_PER_CORE} local worker "
                             f"processes per core ({cores} core(s) here); each is a process of "
                             "~150 MB, and more than the cores only share them")


def _input_file(flag: str, path, *, folder_ok: bool = False) -> Path:
    """An input given on the command line: it exists (a file, or with ``folder_ok`` a folder)."""
    import stat

    p = Path(path)
    if p.is_file() or (folder_ok and p.is_dir()):
        return p
    if p.is_dir():
        what = "is a directory, not a file"
    elif p.exists():
        kind = {stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a character device",
                stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket"}.get(
                    stat.S_IFMT(p.stat().st_mode), "not a regular file")
        what = f"not a regular file ({kind}): give a file"
    else:
        what = "no such file"
    raise SceneError(f"{flag} {path}: {what}" if flag else f"{path}: {what}")


def _undecodable(paths, exc: UnicodeDecodeError) -> str:
    """The message for text that does not decode: which of ``paths`` (files, or folders of
    files) holds the bad bytes, and at which byte offset."""
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(f for f in p.iterdir() if f.is_file())
        elif p.is_file():
            files.append(p)
    chunk = exc.object if isinstance(exc.object, bytes) else b""
    # the file holding the chunk that failed first; else the first file that does not decode
    for want_chunk in (True, False):
        for f in files:
            try:
                data = f.read_bytes()
            except OSError:
                continue
            if want_chunk and chunk not in data:
                continue
            try:
                data.decode(exc.encoding)
            except UnicodeDecodeError as e:
                return undecodable(f, e)
    where = ", ".join(map(str, paths)) or "input"
    return f"{where}: not {exc.encoding} text ({exc.reason} at byte {exc.start})"


@contextmanager
def _decoding(*paths, error: type[Exception] = SceneError):
    """Turn a :class:`UnicodeDecodeError` raised while reading ``paths`` into one ``error``
    naming the file and the byte offset (the readers decode; this names what they read)."""
    try:
        yield
    except UnicodeDecodeError as exc:
        raise error(_undecodable([p for p in paths if p], exc)) from None


def _figure_format(out: Path, flag: str = "-o") -> None:
    """A figure's suffix must be a format matplotlib writes (checked before anything is read)."""
    from matplotlib.backend_bases import FigureCanvasBase

    kinds = FigureCanvasBase.get_supported_filetypes()
    if out.suffix[1:].lower() not in kinds:
        raise OutputError(f"{flag} {out}: matplotlib cannot write a figure with the suffix "
                          f"{out.suffix!r} (give one of {', '.join(sorted(kinds))})")


def _output(stack: ExitStack, out, *, inputs=(), where: str = "-o", default_name=None,
            folder: bool = False) -> Path:
    """Check an output target and hold its lock until ``stack`` closes (module notes)."""
    out = check_output(out, inputs=[p for p in inputs if p], where=where,
                       default_name=default_name, folder=folder)
    stack.enter_context(output_lock(out, folder=folder, where=where))
    return out


def _client(stack: ExitStack, workers: int, scheduler: str | None):
    """A dask client for ``sweep`` and ``fit`` (closed with ``stack``); a scheduler that does not
    take the connection is a bad ``--scheduler`` (exit 2)."""
    from vertexpulse.app.sweep import open_client
    try:
        return stack.enter_context(open_client(workers, scheduler))
    except (OSError, TimeoutError, ValueError) as exc:
        if not scheduler:
            raise
        raise SceneError(f"--scheduler {scheduler}: cannot connect ({exc})") from None


def _open_dataset(path, required, what: str):
    """Read a dataset given on the command line and check that it holds ``required``."""
    from vertexpulse.io.formats import read_dataset
    p = _input_file("", path)
    try:
        ds = read_dataset(p)
    except OSError as exc:
        raise SceneError(str(exc)) from None
    missing = [v for v in required if v not in ds.variables]
    if missing:
        if "area" in ds.variables and "E1" in ds.attrs:
            hint = ("it is a replay: draw it with 'vertexpulse killifish plot'"
                    if ds.sizes.get("spatial") == 3 else
                    "it is a replay on the plane: view it with 'vertexpulse export' (ParaView "
                    "or napari)")
        elif "cell_area" in ds.variables:
            hint = "it is a run: draw it with 'vertexpulse plot' or 'vertexpulse animate'"
        elif what == "run dataset":
            hint = "write one with 'vertexpulse run'"
        else:
            hint = "write one with 'vertexpulse killifish replay'"
        raise SceneError(f"{path}: not a {what} (no variable {missing[0]!r}; {hint})")
    if "time" in required:
        _drawable(ds, path, what)
    return ds


def _drawable(ds, path, what: str) -> None:
    """What a drawing command reads from a dataset, checked before it draws: output times, some
    finite position, numeric areas and perimeters, cell vertex ids within the vertices."""
    import numpy as np

    if ds.sizes.get("time", 0) == 0:
        raise SceneError(f"{path}: the {what} has no output times: nothing to draw")
    own = {"time", "vertex", "cell", "spatial", "max_cell_vertices", "segment", "t1",
           "t1_vertex", "t1_cell_role", "topology", "corner", "pulse", "frame", "data_t1",
           "two", "four", "node", "face", "edge"}
    extra = [d for d in ds["position"].dims if d not in own] if "position" in ds else []
    if extra:
        raise SceneError(f"{path}: the positions have the dimension {extra[0]!r}: a combined "
                         "sweep, not one run; draw one of its point files (the sweep's output "
                         "folder)")
    if "position" in ds and (ds["position"].dims[:2] != ("time", "vertex")
                             or ds["position"].ndim != 3 or ds.sizes.get("spatial") not in (2, 3)):
        raise SceneError(f"{path}: the positions have dimensions {ds['position'].dims} "
                         f"{ds['position'].shape}; a {what} has (time, vertex, spatial) with 2 or "
                         "3 spatial coordinates")
    if what == "replay" and ds.sizes.get("spatial") != 3:
        raise SceneError(f"{path}: a replay on the plane ({ds.sizes.get('spatial')} spatial "
                         "dimensions); 'killifish plot' draws replays on the sphere (export a "
                         "planar replay with 'vertexpulse export' to view it)")
    t = np.asarray(ds["time"].values)
    if t.dtype.kind not in "fiu" or not np.isfinite(t).all():
        raise SceneError(f"{path}: the {what}'s times are not all finite numbers")
    if t.size > 1 and not (np.diff(t) > 0).all():
        k = int(np.argmin(np.diff(t) > 0))
        raise SceneError(f"{path}: the {what}'s times do not increase (time[{k}] = {t[k]:g}, "
                         f"time[{k + 1}] = {t[k + 1]:g}): not a run this package wrote")
    pos = np.asarray(ds["position"].values) if "position" in ds else None
    if pos is not None and (pos.dtype.kind not in "fiu" or not np.isfinite(pos).any()):
        raise SceneError(f"{path}: every position of the {what} is NaN, infinite or not a "
                         "number: nothing to draw")
    if pos is not None and what == "run dataset" and not np.isfinite(pos).all():
        k, v = np.argwhere(~np.isfinite(pos))[0][:2]
        raise SceneError(f"{path}: the position of vertex {int(v)} at time[{int(k)}] = "
                         f"{float(ds['time'].values[k]):g} is {pos[k, v].tolist()}: a run "
                         "this package wrote has finite positions at every output time")
    for name in ("cell_area", "cell_perimeter", "cell_anisotropy", "area", "perimeter"):
        if name in ds and ds[name].dtype.kind not in "fiu":
            raise SceneError(f"{path}: variable {name!r} holds {ds[name].dtype} values, not "
                             "numbers")
        if name in ds and what == "run dataset" and not np.isfinite(ds[name].values).all():
            raise SceneError(f"{path}: variable {name!r} is not finite everywhere (NaN or "
                             "infinite): a run this package wrote has finite cell measures")
    if "box_size" in ds:
        box = np.asarray(ds["box_size"].values)
        if box.dtype.kind not in "fiu" or not (np.isfinite(box).all() and (box > 0).all()):
            raise SceneError(f"{path}: variable 'box_size' is {box.tolist()}: a periodic box's "
                             "lengths are finite and positive")
    if "cell_vertices" in ds and "vertex" in ds.sizes:
        cv = np.asarray(ds["cell_vertices"].values)
        if cv.dtype.kind not in "fiu":
            raise SceneError(f"{path}: variable 'cell_vertices' holds {cv.dtype} values, not "
                             "vertex ids")
        ids = cv[np.isfinite(cv) & (cv >= 0)] if cv.dtype.kind == "f" else cv[cv >= 0]
        n = ds.sizes["vertex"]
        if ids.size and (ids.max() >= n or (cv.dtype.kind == "f" and (ids % 1).any())):
            raise SceneError(f"{path}: variable 'cell_vertices' names vertex "
                             f"{ids.max():g}, but the {what} has {n} vertices (0..{n - 1})")


def _check_times(times, ds, flag: str = "--times") -> None:
    """``plot --times``: finite and inside the run's output times."""
    if times is None:
        return
    t = [float(v) for v in ds["time"].values]
    if not t:
        raise SceneError(f"{flag}: the run has no output times")
    if len(times) > MAX_PANELS:
        raise ParameterError(f"{flag}: {len(times)} times, more than the {MAX_PANELS} tissue "
                             "panels a figure holds (use 'vertexpulse animate' for a movie)")
    if len(set(times)) < len(times):
        raise ParameterError(f"{flag}: a time is given twice; give each panel's time once")
    lo, hi = min(t), max(t)
    slack = 1e-9 * max(abs(lo), abs(hi), 1.0)
    for v in times:
        if not math.isfinite(v):
            raise ParameterError(f"{flag} {v!r}: must be finite")
        if not lo - slack <= v <= hi + slack:
            raise ParameterError(f"{flag} {v:g}: outside the run's output times {lo:g} .. "
                                 f"{hi:g}")


# ================================================================================================
# subcommands
# ================================================================================================
def default_run_name(scene, overrides: dict) -> str:
    """The output of ``vertexpulse run`` without ``-o``: ``<scene>.nc`` (``vertexpulse_default.nc``
    for the embedded scene), and with ``--set`` overrides ``<scene>_set-<hash>.nc``, the hash
    (8 hex digits of SHA-256) of the overrides as resolved TOML values, sorted by key: the same
    overrides give the same name, other overrides another, and a run with overrides never
    replaces the plain run's file."""
    stem = Path(scene).stem if scene else "vertexpulse_default"
    if not overrides:
        return stem + ".nc"
    text = json.dumps({k: overrides[k] for k in sorted(overrides)}, sort_keys=True,
                      default=str)
    return f"{stem}_set-{hashlib.sha256(text.encode()).hexdigest()[:8]}.nc"


def default_output_name(stem: str, argv, suffix: str = ".nc", drop=()) -> str:
    """A command's output without ``-o``: ``<stem><suffix>``, and with any option that may
    change the result ``<stem>_opt-<hash><suffix>``, the hash (8 hex digits of SHA-256) of the
    options as typed (``--data``, ``-o``, ``--debug`` and the input words in ``drop`` left
    out), so that a run of the command with other options never replaces another's file; the
    same options give the same name (``replay``, ``plot``, ``animate``, ``tracks import``)."""
    argv = [tok for tok in argv or [] if tok != "--debug"]
    while argv and not argv[0].startswith("-"):        # the (sub)command words and inputs
        argv.pop(0)
    drop = {str(d) for d in drop}
    kept, skip = [], False
    for tok in argv:
        if skip:
            skip = False
            continue
        name = tok.split("=", 1)[0]
        if name in ("-o", "--output", "--data"):
            skip = "=" not in tok
            continue
        if tok.startswith("-o") and not tok.startswith("--"):      # -oFILE
            continue
        if tok not in drop:
            kept.append(tok)
    if not kept:
        return stem + suffix
    return f"{stem}_opt-{hashlib.sha256(json.dumps(kept).encode()).hexdigest()[:8]}{suffix}"


def default_replay_name(stem: str, argv) -> str:
    """The output of ``replay`` and ``killifish replay`` without ``-o``: ``<stem>.nc``
    (``<data>_replay.nc``, ``killifish_replay.nc``), with options ``<stem>_opt-<hash>.nc``
    (:func:`default_output_name`)."""
    return default_output_name(stem, argv)


def cmd_run(args) -> int:
    from vertexpulse.app.runner import run_built
    from vertexpulse.app.scene import build, load_scene, set_keys, to_toml
    from vertexpulse.app.sweep import want_progress
    from vertexpulse.io.formats import write_dataset
    with _decoding(args.scene):
        scene = load_scene(args.scene)
    overrides = {}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise SceneError(f"--set {item!r}: expected TABLE.KEY=VALUE")
        if key.strip() in overrides:
            warnings.warn(f"--set {key.strip()} is given twice: the last value, "
                          f"{value.strip()}, is used", SceneWarning, stacklevel=2)
        overrides[key.strip()] = _parse_value(value.strip())
    scene = set_keys(scene, overrides, what="--set")
    default = default_run_name(args.scene, overrides)
    tissue_file = scene["tissue"]["file"] if scene["tissue"]["kind"] == "file" else None
    with ExitStack() as stack:
        out = _output(stack, args.output or default, inputs=[args.scene, tissue_file],
                      default_name=default, where="-o" if args.output else "output")
        with _decoding(tissue_file, error=TissueError):
            built = build(scene)
        if not args.output:
            _warn_other_scene(out, to_toml(built.scene))
        t = built.tissue
        where = "default scene" if args.scene is None else args.scene
        print(f"vertexpulse: {where}: {t.n_cells} cells, {t.n_vertices} vertices, "
              f"targets {built.scene['activity']['cells']}, solver {built.options.label}, "
              f"state {built.model.layout.describe()}", file=sys.stderr)
        traj, ds = run_built(built, progress=want_progress())
        ds.attrs["scene_file"] = Path(args.scene).name if args.scene else "default scene"
        write_dataset(ds, out)
    c = traj.counters
    print(f"vertexpulse: {traj.status}: {traj.message}; {c['steps']} steps, {c['rhs_evals']} "
          f"RHS and {c['jac_evals']} Jacobian evaluations in {traj.wall_time:.2f} s",
          file=sys.stderr)
    print(f"wrote {out.resolve()}")
    return 0 if traj.success else 1


def _warn_other_scene(out: Path, scene_toml: str) -> None:
    """A default output that exists and was written from another (resolved) scene: a run of
    ``b/x.toml`` after ``a/x.toml``, or of an edited scene, replaces it; a warning line says so
    before the run (``-o`` keeps both)."""
    if not out.is_file():
        return
    try:
        import netCDF4
        with netCDF4.Dataset(out) as nc:
            old = nc.getncattr("scene") if "scene" in nc.ncattrs() else None
    except (OSError, RuntimeError, ValueError):
        return                              # not ours to judge: the lock and write decide
    if old is not None and old != scene_toml:
        warnings.warn(f"{out} was written from another scene (its 'scene' attribute differs) "
                      "and this run replaces it; give -o to keep both", SceneWarning,
                      stacklevel=3)


def _gif_format(out: Path, flag: str = "-o") -> None:
    if out.suffix.lower() != ".gif":
        raise OutputError(f"{flag} {out}: animations are written as GIF; the suffix must be "
                          f"'.gif', got {out.suffix!r}")


def _draw(src, output, suffix: str, required, what: str, draw, check_format=_figure_format,
          argv=None):
    """``plot``, ``animate``, ``killifish plot``: check the output (format, path, lock), then
    read ``src`` as a ``what`` holding ``required`` and ``draw(ds, out)``. Without ``-o`` the
    figure is ``<src stem><suffix>`` beside ``src``, with options ``<src stem>_opt-<hash>``
    (:func:`default_output_name`): a figure with other options never replaces another's."""
    default = Path(src).with_name(default_output_name(Path(src).stem, argv, suffix,
                                                      drop=[src]))
    out = Path(output) if output else default
    where = "-o" if output else "output"
    check_format(out, where)
    with ExitStack() as stack:
        out = _output(stack, out, inputs=[src], default_name=default.name, where=where)
        draw(_open_dataset(src, required, what), out)
    print(f"wrote {out.resolve()}")
    return 0


def cmd_plot(args) -> int:
    from vertexpulse.plot.figures import save_run_figure
    def draw(ds, out):
        _check_times(args.times, ds)
        save_run_figure(ds, out, times=args.times)

    return _draw(args.run, args.output, ".png", RUN_VARIABLES, "run dataset", draw,
                 argv=getattr(args, "argv", None))


def cmd_animate(args) -> int:
    from vertexpulse.plot.figures import save_animation
    _integer("--fps", args.fps)
    if args.fps > 100:
        raise ParameterError(f"--fps {args.fps}: a GIF's frame delays are in hundredths of a "
                             "second, so at most 100 frames per second")
    def draw(ds, out):
        frames = save_animation(ds, out, fps=args.fps)
        n = ds.sizes["time"]
        if frames < n:
            print(f"vertexpulse: {frames} of the {n} output times drawn (evenly subsampled: a "
                  f"movie has at most {frames} frames)", file=sys.stderr)

    return _draw(args.run, args.output, ".gif", RUN_VARIABLES[:4], "run dataset", draw,
                 _gif_format, argv=getattr(args, "argv", None))


def _data_inputs(data) -> list:
    """The files of ``--data`` (a folder's files, or the file), for the output checks."""
    p = Path(data)
    return sorted(f for f in p.iterdir() if f.is_file()) if p.is_dir() else [p]


def _load_tracked(data):
    """The killifish directory, or a tracked-tissue netCDF file (vertexpulse.tracking.format
    format)."""
    from vertexpulse.paper.tracks import load_killifish, read_tracks
    path = Path(data)
    if path.is_dir():
        return load_killifish(path)
    if path.is_file():
        return read_tracks(path)
    raise TissueError(f"--data {data}: no such directory or file (the killifish data directory, "
                      "e.g. ../shared/data/killifish, or a tracked-tissue netCDF file)")


def _check_data(args) -> None:
    """``--data`` and ``--pulses`` exist."""
    if not Path(args.data).exists():
        _load_tracked(args.data)                      # raises, naming --data
    _input_file("--data", args.data, folder_ok=True)  # not a FIFO or a device
    if args.pulses:
        _input_file("--pulses", args.pulses)


def _replay_parameters(args, base):
    """``--param NAME=VALUE`` (repeatable) over ``base`` (ReplayParameters)."""
    known = [f.name for f in fields(base)]
    kw = {}
    for item in getattr(args, "param", None) or []:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in known or name == "activity":
            raise ReplayError(f"--param {item!r}: expected NAME=VALUE with NAME one of "
                              f"{', '.join(k for k in known if k != 'activity')}")
        try:
            number = float(value)
        except ValueError:
            raise ReplayError(f"--param {item!r}: {value.strip()!r} is not a number") from None
        if name in kw:
            warnings.warn(f"--param {name} is given twice: the last value, {number:g}, is used",
                          SceneWarning, stacklevel=2)
        kw[name] = number
    return replace(base, **kw)


def cmd_killifish_replay(args, *, default: str | None = "killifish_replay") -> int:
    """``killifish replay`` and ``replay``: one tracked tissue replayed, E1/E2 printed."""
    from vertexpulse.app.sweep import want_progress
    from vertexpulse.io.formats import write_dataset
    from vertexpulse.paper import AUTHORS_CODE_PARAMETERS, PAPER_PARAMETERS
    from vertexpulse.paper.tracks import read_pulse_table
    from vertexpulse.solve.options import T1_OPTION, T1Options, check_fixed_steps
    from vertexpulse.tracking.replay import (
        FREE_MODES,
        build_replay,
        default_t_final,
        replay,
        replay_options,
    )
    _number("--t-final", args.t_final)
    _number("--rtol", args.rtol, "tolerance")
    _number("--dt", args.dt)
    _integer("--only-cell", args.only_cell, "nonnegative")
    with _flags(REPLAY_FLAGS):
        # the numbers and names checked before any work (every method is one of the sphere's;
        # the space, which may refuse ida, comes with the data)
        replay_options(args.method, args.rtol, args.dt, pulse_handling=args.pulse_handling,
                       linear_solver=args.linear_solver)
        t1_given = [flag for flag, dest in (("--t1-threshold", "t1_threshold"),
                                            ("--t1-new-length", "t1_new_length"))
                    if getattr(args, dest) != T1_OPTION[dest[3:]].default]
        if args.no_t1 and t1_given:
            # (the lengths of a T1 that never happens are not checked against each other)
            one = len(t1_given) == 1
            print(f"vertexpulse: warning: {' and '.join(t1_given)} set{'s' if one else ''} "
                  f"a T1 length, and --no-t1 turns T1s off: {'it does' if one else 'they do'} "
                  "nothing", file=sys.stderr)
            t1 = T1Options(enabled=False)
        else:
            t1 = T1Options(enabled=not args.no_t1, threshold=args.t1_threshold,
                           new_length=args.t1_new_length)
    if args.only_cell is not None and args.free != FREE_MODES[0]:
        raise ReplayError(f"--only-cell {args.only_cell} frees only that cell's vertices and "
                         f"--free {args.free} chooses among all of them: give one of the two")
    _check_data(args)
    if default is None:
        default = f"{Path(args.data).stem or 'tracks'}_replay"
    default = default_replay_name(default, getattr(args, "argv", None))
    with ExitStack() as stack:
        out = _output(stack, args.output or default, default_name=default,
                      inputs=[*_data_inputs(args.data), args.pulses],
                      where="-o" if args.output else "output")
        with _decoding(args.data, args.pulses, error=TissueError):
            tracked = _load_tracked(args.data)
            table = read_pulse_table(args.pulses, tracked.n_cells) if args.pulses else None
        tu = tracked.time_units
        t_final = default_t_final(tracked) if args.t_final is None else args.t_final
        with _flags(REPLAY_FLAGS):
            options = replay_options(args.method, args.rtol, args.dt,
                                     pulse_handling=args.pulse_handling, space=tracked.space,
                                     linear_solver=args.linear_solver)
            check_fixed_steps(options.method, options.dt, options.max_steps,
                              float(tracked.times[0]), float(t_final),
                              more="or a shorter --t-final (the replay's max_steps is fixed)")
            authors = args.pulse_handling == "authors-code"
            params = _replay_parameters(args, replace(
                AUTHORS_CODE_PARAMETERS if authors else PAPER_PARAMETERS,
                activity=args.activity))
            rep = build_replay(tracked, params, t_final=t_final, only_cell=args.only_cell,
                               free=args.free, pulse_table=table,
                               pulse_handling=args.pulse_handling, border=args.border,
                               pulse_kinks=args.pulse_kinks)
        for name, values, score in (("areas", tracked.areas, "E1"),
                                    ("perimeters", tracked.perimeters, "E2")):
            if values is None:
                warnings.warn(f"{args.data} holds no measured {name} (no variable "
                              f"'measured_{name[:-1]}'): {score} is not computed (NaN)",
                              SceneWarning, stacklevel=2)
        if authors:
            order = (", and their Euler order (A0/P0 advanced before the vertices)"
                     if options.euler_order == "references-first" else "")
            print(f"vertexpulse: emulating the authors' published code: their pulse sampling "
                  f"(last sample held after each window), their m_A = {params.m_A:g}{order}",
                  file=sys.stderr)
        if table is None and "perimeter" not in tracked.pulses:
            print("vertexpulse: no pulse table (give --pulses FILE): replaying without pulses",
                  file=sys.stderr)
        elif table is not None and not len(table):
            print(f"vertexpulse: {args.pulses} holds no pulse: replaying without pulses",
                  file=sys.stderr)
        elif table is not None and not table["on"].any():
            print(f"vertexpulse: warning: every pulse of {args.pulses} is switched off (column "
                  "'on' = 0): replaying without pulses", file=sys.stderr)
        if args.dt is not None and options.method != "euler":
            print(f"vertexpulse: warning: --dt {args.dt:g} is the Euler step; method "
                  f"{options.method} chooses its own steps and ignores it", file=sys.stderr)
        if args.rtol is not None and options.method == "euler":
            print(f"vertexpulse: warning: --rtol {args.rtol:g} is the adaptive methods' "
                  "tolerance; Euler takes fixed steps (--dt) and ignores it", file=sys.stderr)
        if not rep.pulses and any(tok.split("=", 1)[0] in ("--pulse-kinks", "--pulse-handling")
                                  for tok in getattr(args, "argv", [])):
            print("vertexpulse: warning: --pulse-kinks / --pulse-handling act on pulses, and "
                  "this replay has none: they do nothing", file=sys.stderr)
        late = [pl for pl in rep.pulses if pl.t0 >= t_final]
        if late:
            print(f"vertexpulse: warning: {len(late)} pulse(s) start at or after the end, "
                  f"t = {t_final:g} {tu} (the first on cell {late[0].cell} at "
                  f"t0 = {late[0].t0:g}): they never act", file=sys.stderr)
        if (tracked.time_units, tracked.length_units) != ("h", "um") and not args.param:
            print(f"vertexpulse: warning: the data's lengths are in {tracked.length_units} "
                  f"and its times in {tracked.time_units}, and the model's parameters are the "
                  "paper's (per h, "
                  "l0 in um): set them in the data's units with --param", file=sys.stderr)
        lay = rep.model.layout
        print(f"vertexpulse: replay of {args.data} on the {tracked.space}: {len(rep.free)} free "
              f"vertices, {len(rep.cells)} modelled cells, {len(rep.pulses)} pulses "
              f"({args.activity}), {tracked.times[0]:g}..{t_final:g} {tu}, solver "
              f"{options.label}, state {lay.describe()}", file=sys.stderr)
        traj, ds = replay(rep, options, progress=want_progress(), t1=t1)
        write_dataset(ds, out)
    c = traj.counters
    drift = (f"; drift off the sphere {traj.max_drift:.2g} R" if tracked.space == "sphere"
             else "")
    print(f"vertexpulse: {traj.status}: {traj.message}; {c['steps']} steps in "
          f"{traj.wall_time:.2f} s{drift}", file=sys.stderr)
    lu = tracked.length_units
    if t1.enabled:
        print(f"vertexpulse: {ds.attrs['n_t1']} T1 transition(s) (l_T1 = "
              f"{ds.attrs['l_T1_um']:.3g} {lu}, l_new = {ds.attrs['l_new_um']:.3g} {lu})"
              + "".join(f"; t = {t:.6g} {tu}: edge {v[0]}-{v[1]}, cells {c[0]}, {c[1]} lose "
                        f"it, {c[2]}, {c[3]} gain it" for t, v, c in
                        zip(ds["t1_time"].values, ds["t1_vertices"].values,
                            ds["t1_cells"].values)), file=sys.stderr)
    if ds.attrs.get("E_frames_skipped"):
        print(f"vertexpulse: {ds.attrs['E_frames_skipped']} frame(s) left out of E1/E2: some "
              "inner cell has no measurement there", file=sys.stderr)
    scored = (f"frames {ds.attrs['E_frames']}" if ds.attrs["E_frames"] else
              "no frame scored")
    print(f"E1 = {ds.attrs['E1']:.6g}  E2 = {ds.attrs['E2']:.6g}  ({scored})")
    print(f"wrote {out.resolve()}")
    return 0 if traj.success else 1


def cmd_replay(args) -> int:
    return cmd_killifish_replay(args, default=None)


def cmd_killifish_plot(args) -> int:
    from vertexpulse.plot.figures import save_replay_figure
    return _draw(args.replay, args.output, ".png", REPLAY_VARIABLES, "replay",
                 save_replay_figure, argv=getattr(args, "argv", None))


def _add_replay_arguments(r, *, killifish: bool):
    """The flags of ``killifish replay`` and ``replay`` (the same command; defaults differ)."""
    from vertexpulse.paper import PAPER_PARAMETERS, PULSE_HANDLINGS
    from vertexpulse.solve.options import T1_OPTION
    from vertexpulse.tracking.replay import (
        ACTIVITIES,
        BORDERS,
        FREE_MODES,
        PULSE_KINKS,
        REPLAY_METHODS,
        REPLAY_OPTIONS,
    )
    r.add_argument("--data", required=True,
                   help="tracked-tissue netCDF file (e.g. from 'vertexpulse tracks import'), "
                        "or the killifish data directory")
    r.add_argument("-o", "--output", help="netCDF output (default: "
                   f"{'killifish_replay.nc' if killifish else '<data>_replay.nc'}, and "
                        "with other options <...>_opt-<hash>.nc: a replay with other options "
                        "never replaces another's file)" + _O_FOLDER)
    r.add_argument("--only-cell", type=int, metavar="N",
                   help="free only the vertices of cell N (0-based); all else follows the data")
    r.add_argument("--free", choices=FREE_MODES, default=FREE_MODES[0],
                   help="which vertices move: every vertex the data do not prescribe (inner, "
                        "default), or only those of no pulsing cell (passive: the paper's "
                        "first-stage fit)")
    r.add_argument("--activity", choices=ACTIVITIES, default=PAPER_PARAMETERS.activity,
                   help="the pulses drive P0 (perimeter, the paper's final model) or A0")
    r.add_argument("--pulse-handling", choices=PULSE_HANDLINGS, default=PULSE_HANDLINGS[0],
                   help="paper (default): the pulse of Eqs. 6-7, zero outside its window; "
                        "authors-code: the authors' published code's pulses, sampled on its "
                        "0.01 h step grid with the last sample held after the window, and its "
                        "m_A = 0.051; with --method euler also its order of updates (A0/P0 "
                        "advanced before the vertices); with --method euler --dt 0.01 it "
                        "reproduces the E1/E2 their code prints to 0.1 %%")
    r.add_argument("--pulses", metavar="FILE",
                   help="pulse table (pulsoPer.txt format); default: the data's own")
    r.add_argument("--border", choices=BORDERS, default=BORDERS[0],
                   help="how the prescribed border moves between frames: linear (default, as "
                        "the paper's authors; the solver restarts at every frame) or cubic (the "
                        "C2 spline through the frames: no restarts there, fewer steps)")
    r.add_argument("--pulse-kinks", choices=PULSE_KINKS, default=PULSE_KINKS[0],
                   help="at the pulses' start, kink and end the solver restarts (default) or "
                        "integrates through (the pulse rates are continuous there)")
    if killifish:
        r.add_argument("--t-final", type=float, default=11.0,
                       help="end time [h] (default 11)")
    else:
        r.add_argument("--t-final", type=float,
                       help="end time, in the data's time unit (default: the last frame at which "
                            "every inner cell is measured; 11 h on the killifish data)")
    r.add_argument("--method", choices=REPLAY_METHODS,
                   default=REPLAY_OPTIONS.method if killifish else None,
                   help="integrator (default: ida on the sphere, the DAE; cvode-bdf on the "
                        "plane; CVODE and Euler integrate the sphere's constrained ODE)")
    r.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="a model parameter (repeatable) over the paper's final set, e.g. "
                        "--param K_P=2.0 --param l0=10 (K_A = K_A_l0sq / l0^2; names: "
                        "K_A_l0sq, l0, K_P, nu_A, nu_P, m_A, m_P, J; rates per the data's "
                        "time unit, lengths in its length unit)")
    r.add_argument("--rtol", type=float,
                   help="relative = absolute tolerance (default: "
                        f"{REPLAY_OPTIONS.rtol:g}, that of vertexpulse.paper.REPLAY_OPTIONS)")
    r.add_argument("--dt", type=float,
                   help=f"Euler step (default {REPLAY_OPTIONS.dt:g})")
    r.add_argument("--linear-solver", choices=("dense", "sparse"),
                   help="IDA's linear solver: LAPACK dense LU (default) or SuperLU_MT with the "
                        "sparse Jacobian (faster; round-off moves E1/E2 by ~1e-5 relative)")
    r.add_argument("--no-t1", action="store_true",
                   help="no T1 transitions: a shrinking edge stops the run (the old behaviour)")
    r.add_argument("--t1-threshold", type=float, default=T1_OPTION["threshold"].default,
                   metavar="X", help="l_T1 relative to the mean initial edge (default "
                                     f"{T1_OPTION['threshold'].default:g})")
    r.add_argument("--t1-new-length", type=float, default=T1_OPTION["new_length"].default,
                   metavar="X", help="l_new relative to the mean initial edge (default "
                                     f"{T1_OPTION['new_length'].default:g})")


# ------------------------------------------------------------------------------ own movies
def cmd_tracks_import(args) -> int:
    """``tracks import FRAMES... -o tracks.nc``: a segmented movie made a tracked tissue."""
    from vertexpulse.tracking.format import write_tracks
    from vertexpulse.tracking.movie import UnitsWarning, import_movie, parse_interval
    _number("--pixel-size", args.pixel_size)
    interval = None
    if args.frame_interval is not None:
        interval = parse_interval(args.frame_interval)
    from vertexpulse.io.images import expand_frames
    frames = expand_frames(args.frames)     # every frame file, folders and patterns expanded
    # without -o: <first frame>_tracks.nc (<folder>_tracks.nc), with options
    # <...>_tracks_opt-<hash>.nc: another movie, or the same with other options, never
    # replaces this one's file
    first = Path(args.frames[0]) if Path(args.frames[0]).is_dir() else Path(frames[0])
    default = default_output_name(f"{first.stem or 'movie'}_tracks",
                                  getattr(args, "argv", None), drop=args.frames)
    with ExitStack() as stack:
        out = _output(stack, args.output or default, default_name=default, inputs=frames,
                      where="-o" if args.output else "output")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UnitsWarning)
            tracked = import_movie(args.frames, kind=args.kind, pixel_size=args.pixel_size,
                                   frame_interval=interval, match=args.match)
        for w in caught:                      # every warning of the import, one line each
            print(f"vertexpulse: warning ({w.category.__name__}): {_one_line(w.message)}",
                  file=sys.stderr)
        write_tracks(tracked, out)
    a = tracked.attrs
    print(f"vertexpulse: {tracked.n_frames} frames ({a.get('import_kind')}), "
          f"{tracked.n_cells} cells ({len(tracked.inner_cells)} inner, "
          f"{len(tracked.border_cells)} border), {tracked.n_vertices} vertices, "
          f"{len(tracked.data_t1)} T1(s) in the data, labels matched by "
          f"{a.get('import_matching')}, {a.get('import_fourfold_junctions')} four-fold "
          f"junction(s) split" + (f"; dropped: {a['import_dropped_labels']}"
                                  if a.get("import_dropped_labels") else ""),
          file=sys.stderr)
    print(f"wrote {out.resolve()}")
    return 0


def cmd_tracks_pulses(args) -> int:
    """``tracks pulses TRACKS.nc``: a pulse table proposed from the cells' series."""
    from vertexpulse.paper.tracks import write_pulse_table
    from vertexpulse.tracking.pulses import detect_pulses
    _number("--threshold", args.threshold)
    for flag, value in (("--smooth", args.smooth), ("--trend", args.trend),
                        ("--min-duration", args.min_duration)):
        _number(flag, value)
    default = Path(args.tracks).with_suffix(".pulses.txt").name
    with ExitStack() as stack:
        out = _output(stack, args.output or default, default_name=default,
                      inputs=[args.tracks], where="-o" if args.output else "output")
        tracked = _load_tracked(args.tracks)
        series = tracked.perimeters if args.quantity == "perimeter" else tracked.areas
        if series is None:
            raise TissueError(f"{args.tracks}: no measured {args.quantity}s to detect pulses in")
        windows = {k: v for k, v in (("smooth", args.smooth), ("trend", args.trend),
                                     ("min_duration", args.min_duration)) if v is not None}
        if tracked.time_units != "h" and len(windows) < 3:
            raise TissueError(f"{args.tracks}: time is in {tracked.time_units} units, and the "
                              "detector's default windows are in hours: give --smooth, --trend "
                              "and --min-duration in the data's time unit (or import with "
                              "--frame-interval)")
        _check_pulse_windows(tracked, windows)
        table, assumed = detect_pulses(tracked.times, series, cells=tracked.inner_cells,
                                       threshold=args.threshold, quantity=args.quantity,
                                       **windows)
        early = table[table["t0"] < tracked.times[0]] if len(table) else table
        if len(early):
            warnings.warn(f"{len(early)} proposed pulse(s) start before the first frame (the "
                          f"first on cell {int(early['cell'][0])} at t0 = "
                          f"{float(early['t0'][0]):g} {tracked.time_units}, the first frame at "
                          f"{float(tracked.times[0]):g}): a dip already under way when the "
                          "movie starts, its start extrapolated; check them before a replay",
                          SceneWarning, stacklevel=2)
        if not len(table):
            warnings.warn(f"no pulse found in the {len(tracked.inner_cells)} inner cells of "
                          f"{args.tracks} (threshold {args.threshold:g} x noise): the table "
                          "written is empty; a lower --threshold or a shorter --min-duration "
                          "finds shallower or shorter pulses", SceneWarning, stacklevel=2)
        write_pulse_table(table, out, comment=(
            f"pulses proposed by vertexpulse tracks pulses from the {args.quantity} of "
            f"{args.tracks} (threshold {args.threshold:g} x noise; times in "
            f"{tracked.time_units}, C1 in 1/{tracked.time_units})"))
    print(f"vertexpulse: {len(table)} pulse(s) in {len(tracked.inner_cells)} inner cells",
          file=sys.stderr)
    print(f"wrote {out.resolve()}")
    return 0


def _check_pulse_windows(tracked, windows: dict) -> None:
    """Warn about pulse-detection windows that cannot mean what they say on these frames: a
    smoothing window or a shortest pulse below the frame interval (nothing is smoothed; every
    dip of one frame is kept), a trend window no longer than the smoothing (the trend follows
    the dips and removes them) or a shortest pulse longer than the whole series (no pulse can
    be kept)."""
    import numpy as np
    from vertexpulse.tracking.pulses import (DEFAULT_MIN_DURATION, DEFAULT_SMOOTH,
                                             DEFAULT_TREND)
    t = np.asarray(tracked.times, float)
    if t.size < 2:
        return
    dt, span, tu = float(np.median(np.diff(t))), float(t[-1] - t[0]), tracked.time_units
    smooth = windows.get("smooth", DEFAULT_SMOOTH)
    trend = windows.get("trend", DEFAULT_TREND)
    shortest = windows.get("min_duration", DEFAULT_MIN_DURATION)
    notes = []
    if smooth < dt / 2:
        notes.append(f"--smooth {smooth:g} is below half the frame interval ({dt:g} {tu}): "
                     "the series is not smoothed")
    if isinstance(trend, float) and trend <= 2 * smooth:
        notes.append(f"--trend {trend:g} is not longer than twice --smooth ({smooth:g}): the "
                     "trend follows the dips and removes them")
    if shortest < dt:
        notes.append(f"--min-duration {shortest:g} is below the frame interval ({dt:g} {tu}): "
                     "a dip of one frame is kept")
    elif shortest > span:
        notes.append(f"--min-duration {shortest:g} is longer than the whole series ({span:g} "
                     f"{tu}): no pulse can be kept")
    for note in notes:
        warnings.warn(note, SceneWarning, stacklevel=3)


def _build_tracks(t):
    from vertexpulse.tracking.movie import KINDS
    tsub = t.add_subparsers(dest="tracks_command", required=True)
    im = tsub.add_parser("import", parents=[_DEBUG],
                         help="label images or skeletons -> tracked-tissue netCDF")
    im.add_argument("frames", nargs="+", metavar="FRAMES",
                    help="a TIFF stack, image files, folders or glob patterns of TIFF/PNG, "
                         ".npy arrays or Cellpose _seg.npy files, in frame order")
    im.add_argument("-o", "--output", help="netCDF output (default: <first frame>_tracks.nc, or "
                    "<folder>_tracks.nc; with options <...>_opt-<hash>.nc: another movie or "
                    "other options never replace its file)" + _O_FOLDER)
    im.add_argument("--kind", choices=KINDS, default="auto",
                    help="labels (integer cell ids, 0 = background), skeleton (one-pixel "
                         "boundaries, white on black or the reverse) or auto (skeleton when "
                         "every frame holds two values)")
    im.add_argument("--match", choices=("auto", "labels", "overlap"), default="auto",
                    help="how cell ids persist over frames: the segmentation's own labels, "
                         "matched by overlap, or auto (labels when they already agree)")
    im.add_argument("--pixel-size", type=float, metavar="UM",
                    help="um per pixel (default: lengths in px, with a warning)")
    im.add_argument("--frame-interval", metavar="DT",
                    help="time between frames: hours, or with a unit (5min, 30s, 0.1h); "
                         "default: time in frames, with a warning")
    im.set_defaults(func=cmd_tracks_import)
    pu = tsub.add_parser("pulses", parents=[_DEBUG],
                         help="propose a pulse table from each inner cell's area or perimeter")
    pu.add_argument("tracks", help="tracked-tissue netCDF file (or the killifish directory)")
    pu.add_argument("-o", "--output", help="pulse table in the pulsoPer.txt format (default: "
                    "<tracks>.pulses.txt)" + _O_FOLDER)
    pu.add_argument("--quantity", choices=("perimeter", "area"), default="perimeter")
    pu.add_argument("--threshold", type=float, default=3.0,
                    help="a contraction deeper than this many noise levels is a pulse")
    pu.add_argument("--smooth", type=float, metavar="T",
                    help="smoothing window, in the data's time unit (default 0.3 h)")
    pu.add_argument("--trend", type=float, metavar="T",
                    help="window of the slow trend removed first (default 6 h)")
    pu.add_argument("--min-duration", type=float, metavar="T",
                    help="shortest pulse kept (default 0.6 h)")
    pu.set_defaults(func=cmd_tracks_pulses)


def cmd_export(args) -> int:
    """``export SRC --to vtk|napari``: a run, replay or tracked tissue for ParaView or napari."""
    from vertexpulse.io.formats import read_dataset
    from vertexpulse.paper.tracks import read_tracks
    # meshio is imported here, not at start-up: only this command needs it
    from vertexpulse.io.vtk import write_napari_layers, write_vtk_series
    from vertexpulse.tracking.export import series_of_dataset, series_of_tracks

    src = _input_file("", args.source)
    suffix = ".pvd" if args.to == "vtk" else ""
    default = src.with_suffix(suffix).name if args.to == "vtk" else f"{src.stem}_napari"
    target = Path(args.output) if args.output else Path(default)
    if args.to == "vtk" and target.suffix.lower() != ".pvd":
        raise OutputError(f"-o {target}: a ParaView series is a .pvd file (its frames go in "
                          f"<stem>_vtu/ beside it)")
    with ExitStack() as stack:
        out = _output(stack, target, inputs=[src], default_name=default,
                      where="-o" if args.output else "output")
        try:
            ds = read_dataset(src)
        except OSError as exc:
            raise SceneError(str(exc)) from None
        if ds.attrs.get("title") == "vertexpulse sweep" or "sweep_product" in ds.attrs:
            raise SceneError(f"{src}: a combined sweep, not one run; export one of its point "
                             "files (the sweep's output folder)")
        if ds.attrs.get("title") == "vertexpulse tracked tissue":
            series = series_of_tracks(read_tracks(src))
        elif "position" in ds.variables and "time" in ds.variables:
            if "cell_vertices" not in ds.variables and not {
                    "topology_cell_vertices", "time_topology"} <= set(ds.variables):
                raise SceneError(f"{src}: no variable 'cell_vertices' (nor "
                                 "'topology_cell_vertices' over 'time_topology'): not a run or "
                                 "replay this package wrote, whose cells could be drawn")
            _drawable(ds, src, "run or replay")
            series = series_of_dataset(ds)
        else:
            raise SceneError(f"{src}: not a run, replay or tracked-tissue file (no 'position' "
                             "over 'time')")
        if args.to == "vtk":
            written = write_vtk_series(out, series.times, series.positions, series.cells,
                                       cell_data=series.cell_data,
                                       point_data=series.point_data,
                                       time_units=series.time_units,
                                       length_units=series.length_units,
                                       units=series.field_units)
        else:
            written = write_napari_layers(out, series.times, series.positions, series.cells,
                                          cell_data=series.cell_data,
                                          time_units=series.time_units,
                                          length_units=series.length_units,
                                          units=series.field_units)
    print(f"vertexpulse: {len(series.times)} frames, fields "
          f"{', '.join(sorted(series.cell_data))}", file=sys.stderr)
    print(f"wrote {Path(written[0]).resolve()}" + (f" (+ {len(written) - 1} files)"
                                                   if len(written) > 1 else ""))
    return 0


def _build_export(e):
    e.add_argument("source", help="netCDF written by run, replay, killifish replay or tracks "
                                  "import")
    e.add_argument("--to", choices=("vtk", "napari"), required=True)
    e.add_argument("-o", "--output", help="vtk: the .pvd (default <source>.pvd); napari: the "
                   "file stem (default <source>_napari: _shapes.csv, _tracks.csv and "
                   "_units.csv)" + _O_FOLDER)
    e.set_defaults(func=cmd_export)


def _build_killifish(k):
    ksub = k.add_subparsers(dest="killifish_command", required=True)
    r = ksub.add_parser("replay", parents=[_DEBUG],
                        help="run the paper's final model against the tracks and "
                        "print E1, E2")
    _add_replay_arguments(r, killifish=True)
    r.set_defaults(func=cmd_killifish_replay)
    pl = ksub.add_parser("plot", parents=[_DEBUG],
                         help="draw a replay: 15 pulsing cells and the tissue")
    pl.add_argument("replay", help="netCDF written by 'vertexpulse killifish replay'")
    pl.add_argument("-o", "--output", help="figure, format from the suffix (default: "
                    "<replay>.png)" + _O_FOLDER)
    pl.set_defaults(func=cmd_killifish_plot)


def _fit_names(flag: str, text, known) -> tuple:
    parts = [n.strip() for n in (text or "").split(",")]
    if text and not all(parts):
        raise FitError(f"{flag} {text!r}: an empty name between commas (give the names as "
                       "A,B,C)")
    names = tuple(parts) if text else ()
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise FitError(f"{flag} {text}: {', '.join(twice)} given twice (each parameter once)")
    bad = [n for n in names if n not in known]
    if bad:
        raise FitError(f"{flag} {','.join(bad)}: unknown parameter name(s) (known: "
                       f"{', '.join(known)})")
    return names


def cmd_fit(args) -> int:
    from vertexpulse.app.sweep import check_scheduler, want_progress
    from vertexpulse.io.formats import atomic_path, write_dataset
    from vertexpulse.paper import PAPER_FIRST_STAGE, PAPER_PARAMETERS
    from vertexpulse.paper.tracks import read_pulse_table
    from vertexpulse.tracking.fit import (
        FitProblem,
        GLOBAL_NAMES,
        PULSE_NAMES,
        compare_activities,
        fit,
        fit_cells,
        fit_dataset,
    )
    from vertexpulse.tracking.replay import default_t_final, replay_options
    _workers("--workers", args.workers)
    _integer("--max-nfev", args.max_nfev)
    _number("--t-final", args.t_final)
    _number("--rtol", args.rtol, "tolerance")
    names = _fit_names("--global", args.globals, GLOBAL_NAMES)
    pulse_names = _fit_names("--pulse-params", args.pulse_params, PULSE_NAMES)
    if not (names or args.compare or pulse_names):
        raise FitError("nothing to fit: give --global NAMES, --pulse-params NAMES or "
                       "--compare")
    typed = {tok.split("=", 1)[0] for tok in getattr(args, "argv", [])}
    if not names:
        for flag in ("--gradient", "--max-nfev", "--free"):
            if flag in typed:
                warnings.warn(f"{flag} is for the global fit (--global NAMES), which this "
                              "command does not run: it does nothing", SceneWarning,
                              stacklevel=2)
    if args.activity is None:
        args.activity = PAPER_PARAMETERS.activity
    elif args.compare and not names:
        warnings.warn(f"--activity {args.activity} does nothing with --compare alone: --compare "
                      "fits every cell with both activities (--activity chooses the global "
                      "fit's)", SceneWarning, stacklevel=2)
    base = PAPER_FIRST_STAGE if args.start == "first-stage" else PAPER_PARAMETERS
    with _flags(REPLAY_FLAGS):
        base = _replay_parameters(args, replace(base, activity=args.activity))
        replay_options(None, args.rtol)             # checked before any work
    if args.scheduler:
        check_scheduler(args.scheduler, where="--scheduler")
    _check_data(args)
    data, out_dir = Path(args.data).resolve(), Path(args.out).resolve()
    if data.is_dir() and (out_dir == data or data in out_dir.parents):
        raise SceneError(f"--out {args.out}: inside the --data folder {args.data}; the fit's "
                         "files go in a folder of their own")
    g = cells = None
    progress = want_progress()
    with ExitStack() as stack:
        out = _output(stack, args.out, folder=True, where="--out",
                      inputs=[*_data_inputs(args.data), args.pulses])
        with _decoding(args.data, args.pulses, error=TissueError):
            tracked = _load_tracked(args.data)
            if args.pulses:
                tracked = replace(tracked, pulses={**tracked.pulses, "perimeter":
                                                   read_pulse_table(args.pulses,
                                                                    tracked.n_cells)})
        missing = [f"measured_{n}" for n, v in (("area", tracked.areas),
                                                 ("perimeter", tracked.perimeters)) if v is None]
        if missing:
            raise TissueError(f"--data {args.data}: no variable {missing[0]!r}: a fit compares "
                              "the replay with the measured areas and perimeters")
        t_final = default_t_final(tracked) if args.t_final is None else args.t_final
        t0, t_last, tu = float(tracked.times[0]), float(tracked.times[-1]), tracked.time_units
        if not t0 < t_final <= t_last + 1e-9:                  # before --out is made
            raise ReplayError(f"--t-final {t_final:g} {tu} outside the tracked frames "
                              f"({t0:g}..{t_last:g} {tu})")
        if names and args.gradient == "sensitivity" and tracked.space != "sphere":
            raise FitError(f"--gradient sensitivity integrates the sensitivities of the "
                           f"sphere's DAE (IDA); --data {args.data} is on the "
                           f"{tracked.space}: use --gradient fd")
        with _flags(REPLAY_FLAGS):
            options = replay_options(None, args.rtol, space=tracked.space)
        table = tracked.pulses.get("perimeter")
        if (args.compare or pulse_names) and (table is None or not table["on"].any()):
            raise FitError(f"{'--compare' if args.compare else '--pulse-params'}: the pulse table "
                           f"({args.pulses or 'the data'}'s) has no pulse switched on: no cell to "
                           "fit cell by cell")
        out.mkdir(exist_ok=True)            # only once the data and the options are good
        # one local worker: the replays run in this process (a cluster of one only adds its
        # start, ~3 s, and its processes); the same evaluations, so the same fit
        client = (_client(stack, args.workers, args.scheduler)
                  if args.scheduler or args.workers != 1 else None)
        with _flags(REPLAY_FLAGS):
            if names:
                prob = FitProblem(tracked, base, global_names=names, free=args.free,
                                  t_final=t_final, options=options)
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
                kw = dict(pulse_names=pulse_names or ("amplitude",), t_final=t_final,
                          options=options, client=client, out_dir=out / "cells",
                          progress=progress)
                cells = compare_activities(tracked, base, **kw) if args.compare else \
                    fit_cells(tracked, base, activities=(args.activity,), **kw)
                for r in cells:
                    line = "  ".join(f"{a}: E1+E2 {r[a]['cost']:.4g} AIC {r[a]['aic']:.1f}"
                                     for a in ("perimeter", "medial") if a in r)
                    print(f"cell {r['cell']:3d}  {line}" + (f"  -> {r['best']}" if "best" in r
                                                            else ""))
                if args.compare:
                    n_p = sum(r["best"] == "perimeter" for r in cells)
                    n_none = sum(r["best"] == "none" for r in cells)
                    tot = {a: sum(float(r[a]["aic"]) for r in cells) for a in ("perimeter",
                                                                              "medial")}
                    print((f"both fits failed in {n_none} cells (best 'none'); " if n_none
                           else "") +
                          f"perimeter activity better in {n_p} of {len(cells)} cells; summed "
                          f"AIC perimeter {tot['perimeter']:.1f}, medial {tot['medial']:.1f}")
        ds = fit_dataset(g, cells)
        ds.attrs.update(_fit_attrs(args, tracked, t_final, options))
        write_dataset(ds, out / "fit.nc")
    print(f"wrote {(out / 'fit.nc').resolve()}")
    return 0


def _fit_attrs(args, tracked, t_final: float, options) -> dict:
    """What made a ``fit.nc``: its data, pulse table, settings and units, and the provenance
    (version, commit, command) every study output carries."""
    from vertexpulse._meta import provenance, provenance_attrs
    attrs = {"source": str(args.data), "pulse_table": str(args.pulses or "the data's own"),
             "activity": args.activity, "start": args.start, "free": args.free,
             "t_final": float(t_final), "rtol": float(options.rtol),
             "solver": options.label, "length_units": tracked.length_units,
             "time_units": tracked.time_units,
             "units_system": f"the data's: lengths in {tracked.length_units}, times in "
                             f"{tracked.time_units}"}
    attrs.update(provenance_attrs(provenance("vertexpulse " + " ".join(args.argv))
                                  if getattr(args, "argv", None) else provenance()))
    return attrs


def _build_fit(f):
    from vertexpulse.paper import PAPER_PARAMETERS
    from vertexpulse.tracking.fit import GLOBAL_NAMES, GRADIENTS, PULSE_NAMES
    from vertexpulse.tracking.replay import ACTIVITIES, FREE_MODES
    f.add_argument("--data", required=True,
                   help="tracked-tissue netCDF file (e.g. from 'vertexpulse tracks import'), "
                        "or the killifish data directory")
    f.add_argument("--global", dest="globals", metavar="NAMES",
                   help="comma-separated globals to fit, e.g. K_A_l0sq,K_P,nu_A,m_A "
                        f"(of {', '.join(GLOBAL_NAMES)})")
    f.add_argument("--pulse-params", metavar="NAMES",
                   help="per-pulse parameters fitted cell by cell, any of "
                        f"{','.join(PULSE_NAMES)} (--compare alone fits {PULSE_NAMES[0]})")
    f.add_argument("--compare", action="store_true",
                   help="fit every pulsing cell with perimeter and with medial activity and "
                        "compare (residuals, AIC, BIC)")
    f.add_argument("--pulses", metavar="FILE",
                   help="pulse table (pulsoPer.txt format); default: the data's own")
    f.add_argument("--activity", choices=ACTIVITIES,
                   help="the activity of the global fit and of --pulse-params fits (default: "
                        f"{PAPER_PARAMETERS.activity}); --compare fits both")
    f.add_argument("--start", choices=("paper", "first-stage"), default="paper",
                   help="starting globals: the paper's final or first-stage values")
    f.add_argument("--free", choices=FREE_MODES, default=FREE_MODES[0])
    f.add_argument("--t-final", type=float,
                   help="end of every replay, in the data's time unit (default: the last "
                        "frame at which every inner cell is measured; 11 h on the killifish "
                        "data)")
    f.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="a starting parameter (repeatable) over --start's set, e.g. "
                        "--param l0=10 (names as for 'replay --param')")
    f.add_argument("--rtol", type=float,
                   help="tolerance of every replay (default: the replay's own)")
    f.add_argument("--max-nfev", type=int, default=50,
                   help="optimiser evaluations at most (>= 1)")
    f.add_argument("--gradient", choices=GRADIENTS, default=GRADIENTS[0],
                   help="Jacobian of the global fit: forward differences on the workers "
                        "(default, faster here: benchmarks/bench_gradients.py) or forward "
                        "sensitivities through the exact Jacobian")
    f.add_argument("--workers", type=int, default=2,
                   help="local dask workers (>= 1; 1 runs the replays in this process, no "
                   "cluster)")
    f.add_argument("--scheduler", help="address of a running dask scheduler (checked to answer "
                   "before anything runs)")
    f.add_argument("--out", default="fit_out",
                   help="output folder: fit.nc, global.json, cells/*.json, the evaluation "
                        "cache (a rerun with the same folder resumes); its parent must exist; "
                        "locked while the fit runs")
    f.set_defaults(func=cmd_fit)


def _sweep_inputs(path) -> list:
    """The sweep file and the scene it names (for decoding errors and the output checks)."""
    found = [Path(path)]
    try:
        scene = tomllib.loads(Path(path).read_text(encoding="utf-8")).get("scene")
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return found
    if isinstance(scene, str):
        found.append(Path(path).parent / scene)
    return found


def cmd_sweep(args) -> int:
    """``vertexpulse sweep SWEEP.toml``: run (or resume) a sweep and combine it.

    Returns 0 when every point succeeded, 1 when some point failed (all are still written),
    and raises :class:`SceneError` (exit 2) for a bad sweep file or scheduler address, and
    :class:`~vertexpulse.io.locks.OutputError` for an output that cannot be written or is being
    written by another sweep.
    """
    from vertexpulse.app.sweep import (
        check_scheduler,
        combine,
        default_workers,
        load_sweep,
        point_done,
        run_points,
        want_progress,
    )
    from vertexpulse.io.formats import write_dataset
    if args.scheduler and args.workers is not None:
        raise SceneError("--workers sets the size of the local pool; with --scheduler the "
                         "cluster is yours")
    if args.workers is not None and args.workers < 1:
        raise SceneError(f"--workers must be >= 1, got {args.workers}")
    _workers("--workers", args.workers)
    if args.scheduler:
        check_scheduler(args.scheduler, where="--scheduler")
    inputs = _sweep_inputs(args.sweep)
    with _decoding(*inputs):
        sweep = load_sweep(args.sweep)
    n = len(sweep.points)
    if not args.no_combine and Path(sweep.combined).resolve() == Path(sweep.output).resolve():
        raise SceneError(f"{args.sweep}: combined = output = {str(sweep.output)!r}: the point "
                         "files' folder and the combined file need two names")
    with ExitStack() as stack:
        if not args.no_combine:
            _output(stack, sweep.combined, inputs=inputs, where="combined")
        _output(stack, sweep.output, inputs=inputs, where="sweep output", folder=True)
        sweep.claim_output()
        done = sum(point_done(p, sweep.output) for p in sweep.points)
        workers = args.workers or default_workers()
        where = args.scheduler or f"a local pool of {workers} worker processes"
        todo = f"running {n - done} on {where}" if done < n else "nothing to run"
        print(f"vertexpulse: sweep {args.sweep}: {n} points, {done} already in {sweep.output}; "
              f"{todo}", file=sys.stderr)
        if done < n and args.scheduler:
            with ExitStack() as cluster:
                client = _client(cluster, workers, args.scheduler)
                run_points(sweep.points, sweep.task, sweep.output, client=client,
                           progress=want_progress())
        elif done < n:                      # the local process pool (app.sweep.LocalPool)
            run_points(sweep.points, sweep.task, sweep.output, n_workers=workers,
                       progress=want_progress())
        if args.no_combine:
            print(f"wrote {sweep.output.resolve()}")
            return 0
        ds = combine(sweep.points, sweep.output)
        write_dataset(ds, sweep.combined)
    import numpy as np
    bad = np.flatnonzero(np.asarray(ds["status"].values != "success").ravel())
    failed = int(bad.size)
    if failed:
        p = sweep.points[int(bad[0])]           # the combined grid's order is the points'
        why = str(np.asarray(ds["message"].values).ravel()[bad[0]])
        print(f"vertexpulse: {failed} of {n} points failed (see the status and message "
              f"variables); the first, point {p.index} ({p.describe()}): {_one_line(why)}",
              file=sys.stderr)
    print(f"wrote {sweep.combined.resolve()}")
    return 1 if failed else 0


def _build_sweep(s):
    s.add_argument("sweep", help="TOML sweep file")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of a running dask scheduler (default: local worker processes)")
    s.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: the CPUs available)")
    s.add_argument("--no-combine", action="store_true",
                   help="only write the point files")
    s.set_defaults(func=cmd_sweep)


def _build_run(r):
    from vertexpulse.app.scene import SCHEMA
    r.add_argument("scene", nargs="?", help="TOML scene file")
    r.add_argument("-o", "--output", help="netCDF output (default: <scene>.nc, or "
                   "vertexpulse_default.nc)" + _O_FOLDER)
    r.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                   help="override one scene key (repeatable), e.g. --set solver.method='euler' "
                        f"(solver methods: {', '.join(SCHEMA['solver']['method'][2])})")
    r.set_defaults(func=cmd_run)


def _build_plot(pl):
    pl.add_argument("run", help="netCDF written by 'vertexpulse run'")
    pl.add_argument("-o", "--output", help="figure, format from the suffix (default: "
                    "<run>.png, with --times <run>_opt-<hash>.png: a figure of other times "
                    "never replaces another's)" + _O_FOLDER)
    pl.add_argument("--times", type=float, nargs="+",
                    help="times of the tissue panels (inside the run's output times)")
    pl.set_defaults(func=cmd_plot)


def _build_animate(an):
    an.add_argument("run")
    an.add_argument("-o", "--output", help="GIF (default: <run>.gif, with --fps "
                    "<run>_opt-<hash>.gif)" + _O_FOLDER)
    an.add_argument("--fps", type=int, default=10, help="frames per second (>= 1)")
    an.set_defaults(func=cmd_animate)


def _build_replay(rp):
    _add_replay_arguments(rp, killifish=False)
    rp.set_defaults(func=cmd_replay)


#: The subcommands: name -> (help, description, the function that adds its options). Building
#: a subcommand's options imports the library modules its choices and defaults come from.
_COMMANDS = {
    "run": ("run a scene (the embedded default without one)", None, _build_run),
    "plot": ("draw a run: tissue at chosen times, targets' R(t), Q(t)", None, _build_plot),
    "animate": ("write a GIF of a run", None, _build_animate),
    "sweep": ("run a parameter sweep, one task per point on dask.distributed",
              "Run every point of a sweep file as a dask task, one netCDF per point (points "
              "already written are skipped: rerun to resume), then combine them into one "
              "dataset with the swept keys as coordinates.", _build_sweep),
    "replay": ("replay a tracked tissue (plane or sphere) with the vertex model and print the "
               "goodness of fit E1, E2", None, _build_replay),
    "tracks": ("import a segmented movie (label images or boundary skeletons) as a tracked "
               "tissue; propose a pulse table", None, _build_tracks),
    "export": ("write a run, replay or tracked tissue for ParaView (.pvd + .vtu per frame) or "
               "napari (shapes and tracks CSV)", None, _build_export),
    "killifish": ("replay tracked killifish (or your own) tissue on the sphere, and draw it",
                  None, _build_killifish),
    "fit": ("fit global and per-pulse parameters to tracked cells; medial against perimeter "
            "activity", None, _build_fit),
}


def _warn_repeated(parser: argparse.ArgumentParser, argv, args) -> None:
    """A single-value option given more than once (``--t-final 1 --t-final 0.5``, ``-o a
    -o b``): argparse keeps the last; a warning line says so (the repeatable ``--set`` and
    ``--param`` warn per key where they are read)."""
    actions, stack = {}, [parser]
    while stack:
        p = stack.pop()
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                stack.extend(a.choices.values())
            elif type(a) is argparse._StoreAction:
                for opt in a.option_strings:
                    actions[opt] = a
    seen = {}
    for tok in argv:
        if tok == "--":
            break
        a = actions.get(tok.split("=", 1)[0])
        if a is not None:
            seen.setdefault(a.dest, [a, 0])[1] += 1
    for dest, (a, count) in seen.items():
        if count > 1:
            warnings.warn(f"{a.option_strings[-1]} is given {count} times: the last value, "
                          f"{getattr(args, dest, None)}, is used", SceneWarning, stacklevel=2)


def _command_of(argv) -> str:
    """The subcommand named on a command line (its first word that is not an option: the top
    level takes no option with a value), or "" (none, or not one of :data:`_COMMANDS`: the
    parser then needs no subcommand's options to say what is wrong, or for ``--help``)."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in _COMMANDS else ""
    return ""


def make_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line's parser: every subcommand with its options, or with ``command`` (what
    :func:`main` passes: the subcommand on the command line, "" for none) only that one's
    options and the others' names and help. Building a subcommand's options imports the library modules its
    choices and defaults come from, so ``vertexpulse --help`` and ``vertexpulse run`` do not
    import the replay, fit and movie stacks (``benchmarks/bench_startup.py``)."""
    p = _Parser(prog="vertexpulse", description=__doc__.splitlines()[0],
                                parents=[_DEBUG],
                                epilog="Exit codes: 0 success, 1 failed part-way, 2 bad input "
                                       "(one line, nothing written). Every output is locked "
                                       "while written (.NAME.lock beside it): a second writer "
                                       "exits 2 at once.")
    sub = p.add_subparsers(dest="command", required=True)
    for name, (help_, description, build) in _COMMANDS.items():
        sp = sub.add_parser(name, parents=[_DEBUG], help=help_, description=description)
        if command is None or command == name:
            build(sp)
    return p


def _one_line(exc: BaseException) -> str:
    return " ".join(line.strip() for line in str(exc).splitlines() if line.strip())


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings as one line naming their kind, not Python's two with a source line."""
    return f"vertexpulse: warning ({category.__name__}): {_one_line(message)}\n"


#: The subcommands that make no dask array (``killifish``: its ``replay`` and ``plot``): run as
#: a whole process, they hide dask from xarray (:func:`_hide_dask`).
_DASK_FREE = ("run", "replay", "killifish")


def _hide_dask() -> None:
    """Make ``import dask`` fail for the rest of the process, if neither dask nor xarray is
    imported yet.

    With dask installed, xarray imports ``dask.array`` at the first dataset it builds (to tell
    dask arrays from numpy ones) and ``dask.distributed`` at every netCDF write (to ask which
    scheduler runs): 0.6-0.8 s of a ``vertexpulse run`` of 2 s, for a command that makes no dask
    array. A ``None`` in :data:`sys.modules` makes the import raise ``ImportError`` and
    :func:`importlib.util.find_spec` return None (documented Python behaviour), which xarray
    takes as dask not installed: numpy-backed data are built and written the same way (the
    netCDF4 write lock is the same threading lock). xarray asks once, at its import, and
    remembers the answer: hence before xarray is imported, and only for a process that is one
    such command (the console script, ``python -m vertexpulse.cli``), since a later dask array
    in the same process would not be recognised."""
    if "xarray" not in sys.modules:
        sys.modules.setdefault("dask", None)


def main(argv=None, *, own_process: bool = False) -> int:
    """Run the command line; returns the exit code (module notes). Nothing is raised: every
    error is one line on stderr (with ``--debug`` or ``VERTEXPULSE_DEBUG=1`` the traceback
    before it).

    ``own_process=True`` (the console script, :mod:`vertexpulse._entry`, and ``python -m
    vertexpulse.cli``) says that the process ends with the command: one of
    :data:`_DASK_FREE` then hides dask from xarray (:func:`_hide_dask`). Called in-process
    (tests, a notebook), nothing outlives the call."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if own_process and _command_of(argv) in _DASK_FREE:
        _hide_dask()
    try:
        # building a subcommand's parser imports its library modules: Ctrl-C may land here
        parser = make_parser(_command_of(argv))
        args = parser.parse_args(argv)
        args.argv = list(argv)
    except BaseException as exc:    # noqa: BLE001 - Ctrl-C or SIGTERM, maybe wrapped by Python
        if not interrupted(exc):
            raise
        code, word = interrupt_exit(exc)
        print(f"vertexpulse: {word}", file=sys.stderr)
        return code
    formatwarning = warnings.formatwarning
    warnings.formatwarning = _one_line_warning
    try:
        _warn_repeated(parser, argv, args)
        return _run(args)
    finally:
        warnings.formatwarning = formatwarning


def _run(args) -> int:
    """:func:`main` after parsing: the one top-level handler."""
    debug = getattr(args, "debug", False) or os.environ.get(DEBUG_ENV, "").strip().lower() \
        not in FALSE_WORDS

    def fail(code: int, text: str) -> int:
        if debug:
            traceback.print_exc()
        after = signal_exit()
        if after is not None and code == 1:
            # an error that follows a Ctrl-C or SIGTERM (dask's workers got it too, and their
            # futures were cancelled before our handler's exception arrived): the interrupt
            code, text = after
        try:
            print(f"vertexpulse: {text}", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass    # stderr is full or closed (2>/dev/full): the exit code still says it
        return code

    try:
        try:
            os.getcwd()
        except FileNotFoundError:
            raise OutputError("the working directory no longer exists (it was removed after "
                              "the shell entered it): cd to an existing folder") from None
        for name, flag in (("output", "-o"), ("out", "--out")):
            if getattr(args, name, None) == "":
                raise OutputError(f"{flag} '': an empty name; give the output's name (or leave "
                                  f"the flag out for the default)")
        return args.func(args)
    except BAD_INPUT as exc:
        return fail(2, f"error: {_one_line(exc)}")
    except VertexPulseError as exc:
        return fail(1, f"error: {_one_line(exc)}")
    except KeyboardInterrupt as exc:        # Ctrl-C, or SIGTERM (errors.Terminated)
        return fail(*interrupt_exit(exc))
    except BrokenPipeError:
        # the reader of stdout went away (| head, | true): no error line, the Unix way
        # (exit 141 = 128 + SIGPIPE); stdout is pointed at /dev/null so that the interpreter's
        # last flush does not fail again
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 141
    except MemoryError as exc:
        return fail(1, f"error: out of memory ({_one_line(exc) or type(exc).__name__})")
    except OSError as exc:                  # the system failed under us: a full disk, a lost mount
        where = ""
        try:
            os.getcwd()
        except FileNotFoundError:
            where += " (the working directory was removed during the command)"
        return fail(1, f"error: {_one_line(exc) or type(exc).__name__}{where}")
    except Exception as exc:  # noqa: BLE001 - the top-level handler: one line, never a traceback
        if interrupted(exc):                # a Ctrl-C that Python wrapped (an import cut short)
            return fail(*interrupt_exit(exc))
        return fail(1, f"internal error: {type(exc).__name__}: {_one_line(exc)} (rerun with "
                       f"--debug or {DEBUG_ENV}=1 for the traceback)")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(own_process=True))
