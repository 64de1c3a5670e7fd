"""Parameter sweeps on a local pool of processes or on dask.distributed: one task and one netCDF
file per point, then one dataset.

The engine knows nothing about scenes:

* :func:`expand_grid` turns *product* axes (Cartesian product, in the given key order) and
  *zipped* axes (varied together) into a list of :class:`Point`.
* :func:`run_points` runs ``task(point) -> xarray.Dataset`` for every point not already on disk,
  each as an independent task (on a :class:`LocalPool` of worker processes, or one dask task
  per point with a client or a scheduler), and writes one file per point atomically
  (``point-{index:05d}-{key}.nc``). A task that raises is recorded as a *failed point* (a small
  dataset with ``status = "failed"`` and the error) and the sweep goes on; an interrupted sweep
  is resumed by running it again.
* :func:`combine` opens every point's file and combines them with xarray into one dataset whose
  dimensions are the product axes (one coordinate per swept key) and, for zipped axes, one
  dimension ``zip`` carrying one coordinate per zipped key; ``status`` and ``message`` record each
  point.

Scene sweeps (``vertexpulse sweep sweep.toml``) sit on top: :func:`load_sweep` reads a sweep file,
validates every point's scene up front, and :func:`scene_task` runs one point with
:func:`vertexpulse.app.runner.run_scene`. A sweep file::

    scene = "base.toml"        # optional, relative to this file; absent: the embedded default
    output = "K_P-J_points"    # optional folder of point files (default <stem>_points/)
    combined = "K_P-J.nc"      # optional combined dataset (default <stem>.nc)
    max_points = 100000        # optional: a sweep of more points is refused before any work

    [base]                     # optional, merged over the scene
    tissue = {kind = "hexagonal", cells = 48}

    [product]                  # every combination
    "mechanics.K_P" = [0.5, 1.0]
    "mechanics.J" = [0.05, 0.1]

    [zip]                      # varied together (all the same length)
    "activity.cells" = [3, 10]  # an integer stands for the one-cell list [3]
    "tissue.seed" = [1, 2]

Keys may be quoted (``"mechanics.K_P"``) or written as TOML dotted keys (``mechanics.K_P``).

Worker deaths: the local pool runs the point of a worker that dies again on a new worker, up to
:data:`ALLOWED_FAILURES` deaths (as dask's default); dask reschedules the tasks of a worker that
dies (up to the scheduler's ``distributed.scheduler.allowed-failures``, 3 by default, before it
gives up with ``KilledWorker``). ``retries`` re-runs a task whose function raised (in
:func:`run_point` only the file write can: errors of ``task`` itself become failed points). A
point given up on is recorded as failed by this process (the pool's, or dask's client).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import json
import logging
import math
import os
import socket
import sys
import tomllib
import traceback
import uuid
import warnings
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import netCDF4
import numpy as np
import xarray as xr

from vertexpulse.app.runner import run_scene
from vertexpulse.app.scene import SCHEMA, load_scene, parse_scene, set_keys, to_toml
from vertexpulse.errors import SceneError, SceneWarning
from vertexpulse.io.formats import (
    atomic_path,
    output_conventions,
    read_dataset,
    read_text_input,
    write_dataset,
)
from vertexpulse.io.locks import output_lock

__all__ = ["Point", "expand_grid", "run_points", "run_point", "combine", "open_client",
           "point_path", "point_done", "SceneSweep", "load_sweep", "apply_params", "scene_task",
           "BASE_FILE", "default_workers", "want_progress", "check_scheduler", "LocalPool",
           "ALLOWED_FAILURES"]

#: Variables every point file carries (besides the task's own data).
POINT_VARIABLES = ("status", "message")


# ================================================================================================
# points and grids
# ================================================================================================
def _plain(value):
    """``value`` as plain JSON-able Python (numpy scalars unwrapped, tuples as lists)."""
    if hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        value = value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"sweep values must be finite, got {value!r}")
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"sweep values must be numbers, strings, booleans or lists of them, got "
                    f"{value!r}")


def _canonical(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _coord_value(value):
    """A parameter as a coordinate value: scalars as they are, lists as canonical JSON text."""
    return value if isinstance(value, (bool, int, float, str)) else _canonical(value)


@dataclass(frozen=True)
class Point:
    """One point of a sweep.

    Attributes
    ----------
    index : int
        Position in the sweep (row-major over the product axes, zipped axis last).
    params : dict
        Dotted parameter name -> value (numbers, strings, booleans or lists of them).
    zipped : tuple of str
        The names in ``params`` that belong to the zipped axis (the others are product axes).
    """

    index: int
    params: dict
    zipped: tuple = field(default=())

    def __post_init__(self):
        object.__setattr__(self, "params", {str(k): _plain(v) for k, v in self.params.items()})
        object.__setattr__(self, "zipped", tuple(self.zipped))
        missing = [k for k in self.zipped if k not in self.params]
        if missing:
            raise ValueError(f"zipped names {missing} are not parameters of point {self.index}")

    @property
    def key(self) -> str:
        """A stable short hash of the parameters (sha1 of their canonical JSON, 12 hex digits)."""
        return hashlib.sha1(_canonical(self.params).encode()).hexdigest()[:12]

    @property
    def filename(self) -> str:
        return f"point-{self.index:05d}-{self.key}.nc"

    def describe(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.params.items()) or "(no parameters)"


def _same_value_key(value) -> str:
    """A key equal for values the model takes as the same (1 and 1.0, [3] and [3.0])."""
    def norm(v):
        if isinstance(v, bool) or not isinstance(v, (int, float, list, tuple)):
            return v
        return [norm(x) for x in v] if isinstance(v, (list, tuple)) else float(v)
    return _canonical(norm(value))


def _value_kind(value) -> str:
    """The kind of a swept value, as the combined dataset stores it."""
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    return "list" if isinstance(value, (list, tuple)) else type(value).__name__


def expand_grid(product: dict[str, list], zipped: dict[str, list] | None = None) -> list[Point]:
    """The points of a grid: the Cartesian product of ``product`` times the ``zipped`` axes.

    Parameters
    ----------
    product : dict of str -> list
        Axes varied independently, in this order (the last varies fastest).
    zipped : dict of str -> list, optional
        Axes varied together: all the same length, one dimension ``zip`` in :func:`combine`.

    Returns
    -------
    list of Point
        ``prod(len(v) for v in product.values()) * len(zip)`` points; no axes give one point.

    Raises
    ------
    ValueError
        An axis without values, a name on both sides, zipped axes of different lengths
        (naming the axes and their lengths), an axis that mixes kinds of values (numbers,
        strings, booleans, lists), or a product axis with a value twice.
    """
    product = dict(product or {})
    zipped = dict(zipped or {})
    for name, values in {**product, **zipped}.items():
        if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
            raise ValueError(f"axis {name!r} must be a list of values, got {values!r}")
        if len(values) == 0:
            raise ValueError(f"axis {name!r} has no values")
    both = sorted(set(product) & set(zipped))
    if both:
        raise ValueError(f"axes {both} are both product and zipped axes")
    lengths = {k: len(v) for k, v in zipped.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError("zipped axes must have the same length, got "
                         + ", ".join(f"{k}: {n}" for k, n in lengths.items()))
    zip_rows = [dict(zip(zipped, row)) for row in zip(*zipped.values())] if zipped else [{}]
    points = []
    for combo in itertools.product(*product.values()):
        for row in zip_rows:
            points.append(Point(len(points), {**dict(zip(product, combo)), **row},
                                tuple(zipped)))
    # (after the points: a value Point refuses gets its own error first)
    for name, values in {**product, **zipped}.items():
        kinds = {_value_kind(v) for v in values}
        if len(kinds) > 1:
            hint = ("; write a single value as a one-element list, e.g. [3] for 3"
                    if kinds == {"list", "number"} else "")
            raise ValueError(f"axis {name!r} mixes {' and '.join(sorted(kinds))} values "
                             f"({list(values)!r}): the combined dataset holds one kind per "
                             f"axis{hint}")
    for name, values in product.items():
        seen = [_same_value_key(v) for v in values]
        twice = next((v for k, v in enumerate(values) if seen[k] in seen[:k]), None)
        if twice is not None:
            raise ValueError(f"axis {name!r} has the value {twice!r} twice: the grid would "
                             "hold two points at one place")
    texts = [_same_value_key(list(row.values())) for row in zip_rows]
    twice = next((k for k, t in enumerate(texts) if t in texts[:k]), None)
    if twice is not None:
        raise ValueError(f"the zipped axes have the row {zip_rows[twice]!r} twice: the grid "
                         "would hold two points at one place")
    return points


# ================================================================================================
# running
# ================================================================================================
def point_path(point: Point, out_dir) -> Path:
    """Where a point's dataset is written."""
    return Path(out_dir) / point.filename


def point_done(point: Point, out_dir) -> bool:
    """Whether the point's file exists and opens as a point dataset (complete or failed)."""
    path = point_path(point, out_dir)
    if not path.is_file():
        return False
    try:
        with netCDF4.Dataset(path) as ds:
            return "status" in ds.variables
    except (OSError, ValueError, RuntimeError):
        return False


#: The units of swept scene keys, in the run datasets' units system (README, "Output"); a key
#: not listed (a seed, a cell list, a solver option) is an id or a setting and has none.
KEY_UNITS = {"mechanics.K_A": "E_hex/a_hex^4", "mechanics.K_P": "E_hex/a_hex^2",
             "mechanics.J": "E_hex/a_hex", "protocol.t_relax": "tau", "protocol.t_final": "tau",
             "protocol.output_dt": "tau", "activity.alpha_A": "1", "activity.alpha_P": "1",
             "plasticity.nu_A": "1/tau", "plasticity.nu_P": "1/tau", "expansion.m_A": "1/tau",
             "expansion.m_P": "1/tau"}


def _with_point(ds, point: Point):
    """Tag a dataset with its point: scalar coordinates for the parameters (``long_name`` the
    scene key, ``units`` from :data:`KEY_UNITS`), attrs for the id."""
    ds = ds.assign_coords({k: ((), _coord_value(v), {"long_name": f"scene key {k}",
                                                     **({"units": KEY_UNITS[k]}
                                                        if k in KEY_UNITS else {})})
                           for k, v in point.params.items()})
    ds.attrs.update(sweep_point_index=point.index, sweep_point_key=point.key,
                    sweep_params=_canonical(point.params))
    return ds


def _failed_dataset(point: Point, message: str, tb: str = ""):
    ds = xr.Dataset({"status": ((), "failed"), "message": ((), message)},
                    attrs={"traceback": tb} if tb else {})
    return _with_point(ds, point)


def run_point(task, point: Point, out_dir) -> dict:
    """Run one point (inside a worker, or here) and write its file; return ``{path, status,
    message}``.

    An exception of ``task`` is written as a failed point (never raised into the client); an
    error writing the file is raised (dask ``retries`` then runs the point again).
    """
    path = point_path(point, out_dir)
    try:
        ds = task(point)
        if not isinstance(ds, xr.Dataset):
            raise TypeError(f"the task returned {type(ds).__name__}, not an xarray.Dataset")
    except Exception as exc:  # the point is recorded as failed; the sweep goes on
        ds = _failed_dataset(point, f"{type(exc).__name__}: {exc} (point {point.index}: "
                             f"{point.describe()})", traceback.format_exc())
    else:
        ds = _with_point(ds.copy(), point)
        if "status" not in ds.variables:
            ds["status"] = ((), str(ds.attrs.get("status", "success")))
        if "message" not in ds.variables:
            ds["message"] = ((), str(ds.attrs.get("message", "")))
    ds["status"].attrs.setdefault("long_name", "status of the point (success or failed)")
    ds["message"].attrs.setdefault("long_name", "message of the point (the error of a failed "
                                   "point)")
    # inside a worker xarray would guard the write with a distributed.Lock (a scheduler round
    # trip, ~0.3 s); every point writes its own temporary file, so a local lock is enough
    import dask

    with dask.config.set(scheduler="synchronous"):
        write_dataset(ds, path)
    return {"path": str(path), "status": str(ds["status"].values),
            "message": str(ds["message"].values)}


def default_workers() -> int:
    """The CPUs this process may use (the default size of a LocalCluster)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


#: Seconds :func:`check_scheduler` waits for the scheduler's port to answer.
SCHEDULER_PROBE_TIMEOUT = 5.0


def check_scheduler(address: str, *, where: str = "scheduler",
                    timeout: float = SCHEDULER_PROBE_TIMEOUT) -> None:
    """Check that a dask scheduler's address answers, before any work: open (and close) a TCP
    connection to its host and port.

    A dead address otherwise shows only when the client gives up connecting (the
    ``distributed.comm.timeouts.connect`` of dask, 30 s by default), after whatever came before.
    Addresses of other protocols than ``tcp``/``tls`` are left to the client.

    Parameters
    ----------
    address : str
        ``tcp://host:port``, ``host:port`` or ``tcp://host`` (port 8786, dask's default).
    where : str
        How the message names the address (the command line passes ``--scheduler``).
    timeout : float
        Seconds to wait for the connection.

    Raises
    ------
    SceneError
        ``"<where> <address>: cannot connect (<reason>)"``.
    """
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        if scheme not in ("tcp", "tls"):
            return
        host, port = parse_host_port(loc, default_port=8786)
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except (OSError, ValueError, TypeError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        raise SceneError(f"{where} {address}: cannot connect ({reason})") from None


@contextmanager
def _sigint_held():
    """SIGINT blocked in this thread while a dask cluster starts (seconds: its workers are
    waited for). Blocked, not ignored: a Ctrl-C in those seconds stays pending and is raised
    here when they end, instead of being lost. What the cluster's processes inherit of it does
    not keep their own KeyboardInterrupt tracebacks away (a terminal's Ctrl-C reaches the
    whole process group): dask's worker processes, spawned by their nannies, start with the
    signal unblocked."""
    import signal
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


@contextmanager
def _sigint_ignored():
    """SIGINT ignored while the local pool starts its fork server and workers (a few
    milliseconds: the processes are started, not waited for). A process started with SIGINT
    ignored keeps it ignored (Python, and the fork server's children, install no handler for
    it), so a terminal's Ctrl-C, which reaches the whole process group, is handled by this
    process alone, which ends the pool; the fork server printed a KeyboardInterrupt traceback
    when one landed in its preload imports. (Blocking the signal, as for dask, is not
    inherited here: multiprocessing starts the fork server through ``fork_exec``, which resets
    the child's signal mask.)"""
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


@contextmanager
def open_client(n_workers: int = 2, scheduler: str | None = None):
    """A dask client: connected to ``scheduler`` if given, else to a new LocalCluster of
    ``n_workers`` single-threaded worker processes. Closes what it opened."""
    from distributed import Client, LocalCluster

    if scheduler:
        client = Client(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    # dask's own warnings and errors (a cancelled task, a worker killed at shutdown after a
    # Ctrl-C, "removing worker ... lose scattered data" when a terminal's Ctrl-C or a SIGTERM
    # to the process group reaches the workers first) are not the user's business: the sweep
    # reports its points' failures itself, a fit's failure is raised; nor is asyncio's "Task
    # exception was never retrieved" (distributed's AllExit) after a Ctrl-C
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    with _sigint_held():
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               silence_logs=logging.CRITICAL, dashboard_address=None)
    with cluster:
        with Client(cluster) as client:
            try:
                yield client
            except BaseException:
                # cut short (a Ctrl-C, an error): the cluster's closing errors ("removing
                # worker ... lose scattered data") follow from it and say nothing new
                for name in ("distributed", "distributed.scheduler", "distributed.nanny",
                             "distributed.worker", "distributed.core"):
                    logging.getLogger(name).setLevel(logging.CRITICAL)
                raise


def want_progress() -> bool:
    """Whether to show progress bars: stderr is a terminal and ``CI`` is unset."""
    return sys.stderr.isatty() and not os.environ.get("CI")


def run_points(points, task, out_dir, *, client=None, n_workers: int = 2,
               scheduler: str | None = None, progress: bool | None = None,
               retries: int = 1, local: str = "pool", cost=None,
               pool: LocalPool | None = None) -> list[Path]:
    """Run ``task`` on every point not already on disk, one task per point: on a local pool
    of worker processes, or one dask task per point on a dask cluster.

    Parameters
    ----------
    points : list of Point
    task : callable
        ``task(point) -> xarray.Dataset``, run inside a worker; it must be picklable (a
        module-level function or a :func:`functools.partial` of one). Its dataset is written
        with the point's parameters as scalar coordinates and ``status``/``message`` variables
        (from its ``status``/``message`` attributes when it has them, else ``"success"``/``""``).
    out_dir : str or os.PathLike
        Folder of the point files (created; must be visible to the workers at the same path).
    client : distributed.Client, optional
        Use this client (not closed here).
    n_workers : int
        Local worker processes when neither ``client`` nor ``scheduler`` is given.
    scheduler : str, optional
        Address of an existing scheduler (e.g. a dask-jobqueue cluster's ``scheduler_address``).
    progress : bool, optional
        One tqdm bar over points (default: stderr is a terminal and ``CI`` is unset).
    retries : int
        Retries of a task that raised (only the file write can; see the module notes).
    local : {"pool", "dask"}
        What runs the points when neither ``client`` nor ``scheduler`` is given: ``"pool"``
        (default) a :class:`LocalPool` of ``n_workers`` processes (started and closed here),
        ``"dask"`` a dask LocalCluster of ``n_workers`` single-threaded workers.
    cost : callable, optional
        ``cost(point) -> float``, an estimate of a point's run time: the points start in
        decreasing cost (largest first, so that the last points to finish are short ones);
        default: in the order given. The order changes nothing in the results.
    pool : LocalPool, optional
        Run on this pool (not closed here; warm from an earlier sweep): takes the place of
        ``client``, ``scheduler`` and ``local``.

    Returns
    -------
    list of Path
        Every point's file, in the order of ``points``.

    Notes
    -----
    A point whose file exists and opens is skipped, so running again after an interruption
    resumes where it stopped. The folder is locked while the points run
    (:func:`vertexpulse.io.locks.output_lock`: a second sweep into the same folder fails at once
    with :class:`~vertexpulse.io.locks.OutputLockedError`), and the temporary files left by a
    killed writer are removed once the lock is held.

    The local pool (``local="pool"``) keeps what the LocalCluster gave and costs less on a
    small machine (no scheduler process sharing the cores, no cluster start, the imports done
    once): every point is written by its worker, atomically, as on dask; a worker that dies
    (killed, out of memory) is replaced and its point run again, up to
    :data:`ALLOWED_FAILURES` deaths before the point is recorded as failed (dask's default
    ``allowed-failures``); the workers exit when this process is killed (``kill -9``
    included), so that an interrupted sweep leaves nothing running.
    """
    if local not in ("pool", "dask"):
        raise ValueError(f"local must be 'pool' or 'dask', got {local!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with output_lock(out_dir, folder=True, where="sweep output"):
        return _run_points(list(points), task, out_dir, client, n_workers, scheduler, progress,
                           retries, local, cost, pool)


def _run_points(points, task, out_dir, client, n_workers, scheduler, progress, retries, local,
                cost, pool):
    todo = [p for p in points if not point_done(p, out_dir)]
    if cost is not None:
        todo.sort(key=lambda p: -float(cost(p)))          # stable: ties keep their order
    if progress is None:
        progress = want_progress()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(points), initial=len(points) - len(todo), unit="point",
                   desc="sweep", file=sys.stderr)
    try:
        if todo and pool is not None:
            pool.run(todo, task, out_dir, retries, bar)
        elif todo and client is None and scheduler is None and local == "pool":
            with LocalPool(n_workers) as own:
                own.run(todo, task, out_dir, retries, bar)
        elif todo:
            from distributed import as_completed

            with ExitStack() as stack:
                if client is None:
                    client = stack.enter_context(open_client(n_workers, scheduler))
                run = uuid.uuid4().hex[:8]
                futures = {client.submit(run_point, task, p, str(out_dir), pure=False,
                                         retries=retries,
                                         key=f"vertexpulse-point-{p.index:05d}-{p.key}-{run}"): p
                           for p in todo}
                failed = 0
                try:
                    for fut in as_completed(futures):
                        p = futures[fut]
                        if fut.status == "error":
                            # given up on by dask (e.g. KilledWorker, or the write kept failing)
                            exc = fut.exception()
                            write_dataset(_failed_dataset(
                                p, f"{type(exc).__name__}: {exc} (point {p.index}: "
                                   f"{p.describe()})"), point_path(p, out_dir))
                            failed += 1
                        else:
                            failed += fut.result()["status"] == "failed"
                        fut.release()
                        if bar is not None:
                            bar.update(1)
                            if failed:
                                bar.set_postfix(failed=failed)
                finally:  # interrupted: leave nothing running for this sweep
                    pending = [f for f in futures if not f.done()]
                    if pending and client.status == "running":
                        client.cancel(pending)
    finally:
        if bar is not None:
            bar.close()
    return [point_path(p, out_dir) for p in points]


# ================================================================================================
# the local pool
# ================================================================================================
#: Deaths of the worker running a point before the local pool gives the point up and records
#: it as failed (dask's ``distributed.scheduler.allowed-failures``, 3 by default: the fourth
#: death gives up).
ALLOWED_FAILURES = 3


def _pool_context():
    """The multiprocessing context of the local pool: ``forkserver`` where there is one.

    A fork server is a fresh interpreter that imports the task's modules once; every worker is
    forked from it, and never from this process, which may hold threads (an OpenMP team of
    SuperLU_MT left by an earlier solve deadlocks a child forked after it:
    :func:`vertexpulse.solve.solvers.sundials_blas_single_threaded`). ``spawn`` elsewhere.
    """
    import multiprocessing as mp

    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    return mp.get_context(method)


def _task_modules(task) -> list[str]:
    """The modules the fork server imports before forking workers: the script (``__main__``,
    as multiprocessing does by default), this module and what it writes with, and the module
    of the task's function (a module that does not import is left to the workers)."""
    fn = task
    while isinstance(fn, functools.partial):
        fn = fn.func
    mod = getattr(fn, "__module__", None)
    # dask.array: xarray imports it at the first dataset it builds (when dask is installed)
    return ["__main__", __name__, "dask.array"] + (
        [mod] if mod and mod not in ("__main__", __name__) else [])


def _exit_with_parent(alive) -> None:
    """Block until the pool's end of ``alive`` closes (the pool closed, or its process was
    killed), then end this worker at once, in the middle of a point if need be (a point's file
    is written atomically: what it leaves is a temporary file, removed by the next sweep)."""
    try:
        alive.recv()
    except (EOFError, OSError):
        pass
    os._exit(0)


def _pool_worker(conn, alive) -> None:
    """A worker of :class:`LocalPool`: receives ``("task", task)`` (the task of the points that
    follow) and ``(point, out_dir)``, runs :func:`run_point` on each point, one at a time, and
    answers ``("done", result)`` or ``("error", message)`` (the file write raised), until it is
    sent None or the pool is gone."""
    import signal
    import threading

    from threadpoolctl import threadpool_limits

    # a Ctrl-C at a terminal reaches the whole process group: the pool's process handles it
    # (it ends the workers), and a worker's own KeyboardInterrupt would only print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with_parent, args=(alive,), daemon=True).start()
    # one thread per BLAS and OpenMP runtime, as dask's workers run (OMP_NUM_THREADS = 1 and the
    # like): a worker is one core's work, and n workers with a threaded BLAS each oversubscribe
    threadpool_limits(1)
    task = None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        if msg[0] == "task":
            task = msg[1]
            continue
        point, out_dir = msg
        try:
            answer = ("done", run_point(task, point, out_dir))
        except Exception as exc:  # the pool retries the point or records it as failed
            answer = ("error", f"{type(exc).__name__}: {exc}")
        conn.send(answer)


class _PoolWorker:
    """One process of a :class:`LocalPool`, its end of the pipe, the task it holds and the
    point it runs."""

    def __init__(self, ctx, alive, number: int):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_pool_worker, args=(child, alive),
                                name=f"vertexpulse-sweep-{number}", daemon=True)
        self.proc.start()
        child.close()
        self.task_id: int | None = None
        self.point: Point | None = None

    def send(self, task_id: int, task, point: Point, out_dir: str) -> None:
        if self.task_id != task_id:
            self.conn.send(("task", task))
            self.task_id = task_id
        self.point = point
        self.conn.send((point, out_dir))

    def stop(self, timeout: float) -> None:
        """End the worker: asked (when idle), else terminated; close the pipe."""
        try:
            if self.point is None and self.proc.is_alive():
                self.conn.send(None)
                self.proc.join(timeout)
        except OSError:
            pass
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout)
        self.conn.close()


class LocalPool:
    """Worker processes on this machine for :func:`run_points` (its ``pool``), kept for
    several sweeps: their imports, compiled kernels and caches are warm after the first point.

    Every worker is forked from a fork server (:func:`_pool_context`) that has imported the
    first task's modules; a worker is sent one point at a time, the next as soon as it
    answers. A worker that dies is replaced. The workers exit when the pool is closed, and by
    themselves when this process dies (``kill -9`` included).

    Parameters
    ----------
    n_workers : int
        Worker processes (at least 1), started at the first sweep.

    Examples
    --------
    >>> with LocalPool(2) as pool:                                    # doctest: +SKIP
    ...     run_points(points_a, task_a, "a", pool=pool)
    ...     run_points(points_b, task_b, "b", pool=pool)
    """

    def __init__(self, n_workers: int = 2):
        if int(n_workers) < 1:
            raise ValueError(f"n_workers must be >= 1, got {n_workers}")
        self.n_workers = int(n_workers)
        self._ctx = None
        self._alive = None
        self._workers: list[_PoolWorker] = []
        self._started = 0
        self._tasks = 0
        self.closed = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        """End every worker (running points are terminated)."""
        for w in self._workers:
            w.stop(5.0)
        self._workers = []
        if self._alive is not None:
            for end in self._alive:
                end.close()
            self._alive = None
        self.closed = True

    def start(self, task) -> None:
        """Start the fork server (importing ``task``'s modules) and every worker now, rather
        than at the first sweep (a benchmark excludes the start-up so)."""
        if self.closed:
            raise RuntimeError("the pool is closed")
        self._ensure(task, self.n_workers)

    def _new_worker(self) -> _PoolWorker:
        self._started += 1
        w = _PoolWorker(self._ctx, self._alive[0], self._started)
        self._workers.append(w)
        return w

    def _ensure(self, task, n: int) -> None:
        """At least ``min(n, n_workers)`` live workers (the fork server started for ``task``
        the first time)."""
        if self._ctx is None:
            self._ctx = _pool_context()
            if self._ctx.get_start_method() == "forkserver":
                self._ctx.set_forkserver_preload(_task_modules(task))
            self._alive = self._ctx.Pipe(duplex=False)
        with _sigint_ignored():          # (the fork server starts with the first worker)
            while len(self._workers) < min(n, self.n_workers):
                self._new_worker()

    def run(self, todo: list[Point], task, out_dir, retries: int = 1, bar=None) -> None:
        """Run :func:`run_point` for ``todo``, in this order, on the workers (see
        :func:`run_points`, which calls it)."""
        import multiprocessing.connection as mpc
        import pickle

        if self.closed:
            raise RuntimeError("the pool is closed")
        pickle.dumps(task)      # a task that cannot be sent fails here, before any process
        self._tasks += 1
        tid, out_dir = self._tasks, str(out_dir)
        queue = list(reversed(todo))                # the next point is queue.pop()
        deaths: dict[int, int] = {}
        raised: dict[int, int] = {}
        failed = 0

        def finish(p: Point, message: str | None, status: str = "failed") -> None:
            nonlocal failed
            if message is not None:   # given up on: recorded here, as the dask client does
                write_dataset(_failed_dataset(p, f"{message} (point {p.index}: "
                                                 f"{p.describe()})"), point_path(p, out_dir))
            failed += status == "failed"
            if bar is not None:
                bar.update(1)
                if failed:
                    bar.set_postfix(failed=failed)

        def feed() -> None:
            for w in self._workers:
                if w.point is None and queue:
                    w.send(tid, task, queue.pop(), out_dir)

        try:
            self._ensure(task, len(queue))
            feed()
            while any(w.point is not None for w in self._workers):
                busy = [w for w in self._workers if w.point is not None]
                mpc.wait([w.conn for w in busy] + [w.proc.sentinel for w in busy])
                for w in busy:
                    p, answer = w.point, None
                    if w.conn.poll():
                        try:
                            answer = w.conn.recv()
                        except (EOFError, OSError):
                            answer = None
                    if answer is not None:
                        w.point = None
                        kind, value = answer
                        if kind == "done":
                            finish(p, None, value["status"])
                        elif raised.get(p.index, 0) < retries:
                            raised[p.index] = raised.get(p.index, 0) + 1
                            queue.append(p)
                        else:
                            finish(p, value)
                    elif not w.proc.is_alive():
                        # the worker died in the middle of the point: a new one runs it again
                        w.point = None
                        w.stop(1.0)
                        self._workers.remove(w)
                        deaths[p.index] = deaths.get(p.index, 0) + 1
                        if deaths[p.index] > ALLOWED_FAILURES:
                            finish(p, f"KilledWorker: the worker process running the point "
                                      f"died {deaths[p.index]} times (exit code "
                                      f"{w.proc.exitcode} the last time)")
                        else:
                            queue.append(p)
                        self._ensure(task, len(queue) + sum(x.point is not None
                                                            for x in self._workers))
                feed()
        except BaseException:
            # interrupted: leave nothing running for this sweep (the pool is closed)
            self.close()
            raise


# ================================================================================================
# combining
# ================================================================================================
def _axes(points: list[Point]):
    """Product axes ``{name: [values]}``, zipped rows ``[[values]]`` and each point's position,
    in order of first appearance; checks the points form a complete grid."""
    first = points[0]
    names = list(first.params)
    zip_names = list(first.zipped)
    prod_names = [k for k in names if k not in first.zipped]
    seen = {k: {} for k in prod_names}
    rows: dict[str, int] = {}
    positions = []
    for p in points:
        if list(p.params) != names or list(p.zipped) != zip_names:
            raise ValueError(f"point {p.index} has parameters {list(p.params)} (zipped "
                             f"{list(p.zipped)}), point {first.index} has {names} (zipped "
                             f"{zip_names}): not one grid")
        pos = []
        for k in prod_names:
            pos.append(seen[k].setdefault(_canonical(p.params[k]), len(seen[k])))
        if zip_names:
            pos.append(rows.setdefault(_canonical([p.params[k] for k in zip_names]), len(rows)))
        positions.append(tuple(pos))
    shape = [len(seen[k]) for k in prod_names] + ([len(rows)] if zip_names else [])
    if len(set(positions)) != len(positions) or len(positions) != math.prod(shape):
        raise ValueError(f"the {len(points)} points do not form one complete grid of shape "
                         f"{tuple(shape)} over {prod_names + (['zip'] if zip_names else [])}")
    return prod_names, zip_names, shape, positions


def _has_data(ds) -> bool:
    return any(name not in POINT_VARIABLES for name in ds.data_vars)


def _nan_like(template, failed):
    """``failed`` (status, message, coordinates) with every other variable of ``template``
    filled with NaN (numbers) or empty strings."""
    out = template.drop_vars(POINT_VARIABLES, errors="ignore").copy()
    for name, var in list(out.data_vars.items()):
        if var.dtype.kind in "biuf":
            dtype = np.result_type(var.dtype, np.float32)
            out[name] = var.copy(data=np.full(var.shape, np.nan, dtype=dtype))
        else:
            out[name] = var.copy(data=np.full(var.shape, "", dtype=var.dtype))
        out[name].attrs = dict(var.attrs)
    out = out.assign_coords({k: v for k, v in failed.coords.items() if k not in out.indexes})
    for name in POINT_VARIABLES:
        out[name] = failed[name]
    out.attrs = dict(failed.attrs)
    return out


def _common_attrs(datasets) -> dict:
    first = datasets[0].attrs
    out = {}
    for k, v in first.items():
        if k in POINT_VARIABLES or k.startswith("sweep_") or k == "traceback":
            continue
        if all(k in ds.attrs and np.array_equal(ds.attrs[k], v) for ds in datasets[1:]):
            out[k] = v
    return out


def _nest(shape, items: dict):
    def build(prefix):
        if len(prefix) == len(shape):
            return items[prefix]
        return [build(prefix + (i,)) for i in range(shape[len(prefix)])]
    return build(())


def combine(points, out_dir):
    """Combine the points' files into one dataset.

    Parameters
    ----------
    points : list of Point
        A complete grid (as :func:`expand_grid` gives).
    out_dir : str or os.PathLike
        The folder :func:`run_points` wrote.

    Returns
    -------
    xarray.Dataset
        Dimensions: the product axes (named by their keys, e.g. ``mechanics.K_P``, with the
        swept values as coordinates, in the given order), then ``zip`` (an integer coordinate,
        one coordinate per zipped key along it), then the points' own dimensions. Every data
        variable gets the swept dimensions (xarray ``data_vars="all"``). ``status`` and
        ``message`` record every point: ``"failed"`` both for a run that failed part-way (its
        data up to the failure is kept) and for a task that raised (its data is NaN, integer
        variables then become floating point; the message starts with the exception type).
        Times and other labelled indexes are joined outer (NaN where a point has no value).
        Attributes common to every completed point are kept.

    Raises
    ------
    FileNotFoundError
        A point has no file (run the sweep first).
    ValueError
        The points are not one complete grid.
    """
    points = list(points)
    if not points:
        raise ValueError("no points to combine")
    out_dir = Path(out_dir)
    prod_names, zip_names, shape, positions = _axes(points)
    datasets = []
    for p, pos in zip(points, positions):
        path = point_path(p, out_dir)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: point {p.index} ({p.describe()}) has no file; "
                                    "run the sweep first")
        ds = _with_point(read_dataset(path), p)
        if zip_names:
            ds = ds.assign_coords(zip=pos[-1])
        datasets.append(ds)
    # a point without data (its task failed) gets the variables of the first point with data,
    # filled with NaN: every point then has the same variables (xarray's own filling of missing
    # variables in concat is not reliable for variables with dimensions the point lacks)
    template = next((ds for ds in datasets if _has_data(ds)), None)
    if template is not None:
        datasets = [ds if _has_data(ds) else _nan_like(template, ds) for ds in datasets]
    # dimensions without coordinates whose sizes differ between points (e.g. "segment") get a
    # temporary integer index so that the outer join pads them instead of failing
    sizes: dict[str, set] = {}
    for ds in datasets:
        for dim, n in ds.sizes.items():
            sizes.setdefault(dim, set()).add(n)
    ragged = [d for d, ns in sizes.items() if len(ns) > 1
              and not any(d in ds.indexes for ds in datasets)]
    if ragged:
        datasets = [ds.assign_coords({d: range(ds.sizes[d]) for d in ragged if d in ds.sizes})
                    for ds in datasets]
    concat_dims = prod_names + (["zip"] if zip_names else [])
    if concat_dims:
        combined = xr.combine_nested(_nest(shape, dict(zip(positions, datasets))),
                                     concat_dim=concat_dims, data_vars="all", coords="different",
                                     compat="no_conflicts", join="outer",
                                     combine_attrs="drop_conflicts")
        combined = combined.transpose(*concat_dims, ...)
    else:
        combined = datasets[0]
    # attributes: those every completed point has with the same value (a nested combine with
    # "drop_conflicts" would keep one point's value when another point lacks the attribute)
    combined = combined.drop_vars(ragged).drop_encoding()
    combined.attrs = _common_attrs([ds for ds in datasets if _has_data(ds)] or datasets)
    for name in ("status", "message"):
        combined[name] = combined[name].astype(str)
    combined["status"].attrs.update(long_name="status of the point (success or failed)")
    combined["message"].attrs.update(long_name="message of the point (the error of a failed "
                                     "point)")
    for name in ("status", "message"):
        combined[name].attrs.pop("units", None)
    # integer ids padded with NaN by the outer join back to int32 with -1
    combined = output_conventions(combined)
    combined.attrs.update(title="vertexpulse sweep", sweep_product=json.dumps(prod_names),
                          sweep_zip=json.dumps(zip_names), sweep_points=len(points))
    return combined


# ================================================================================================
# scene sweeps
# ================================================================================================
_SWEEP_KEYS = ("scene", "base", "product", "zip", "output", "combined", "max_points")
#: The most points a sweep file may give unless its ``max_points`` says more: the points are
#: built and checked in memory before any runs, and a sweep of 1e5 points of the default scene
#: is days on the project's 2-core machine.
MAX_POINTS = 100_000


def _scene_value(table: str, key: str, value):
    """A sweep value as a scene value: an integer for a list-valued key (``activity.cells``)
    stands for the one-element list."""
    types = SCHEMA.get(table, {}).get(key, (None,))[0]
    types = types if isinstance(types, tuple) else (types,)
    if list in types and isinstance(value, int) and not isinstance(value, bool):
        return [value]
    return value


def apply_params(scene: dict, params: dict) -> dict:
    """A resolved scene with dotted keys set (``{"mechanics.K_P": 1.0}``), checked once.

    All keys are set before the scene is resolved, so that keys checked together (``t_relax``
    and ``t_final``) can be swept together.

    Raises
    ------
    SceneError
        An unknown table or key, a wrong type or a value out of range.
    """
    values = {}
    for dotted, value in params.items():
        table, _, key = dotted.partition(".")
        values[dotted] = _scene_value(table, key, value)
    return set_keys(scene, values, what="sweep key")


def scene_task(point: Point, base_scene: dict):
    """Run one point of a scene sweep: the base scene with the point's keys set, integrated.

    A run whose integration failed part-way is still a completed point: its dataset (up to the
    failure) is kept, with ``status`` and ``message`` from its attributes.
    """
    return run_scene(apply_params(base_scene, point.params))[1]


def _flatten(table: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in table.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


#: The file of a sweep's output folder that holds its resolved base scene.
BASE_FILE = "sweep-base.toml"


@dataclass
class SceneSweep:
    """A sweep file, read and checked (:func:`load_sweep`)."""

    path: Path
    base: dict
    product: dict
    zipped: dict
    output: Path
    combined: Path
    points: list

    @property
    def task(self):
        """The picklable task of this sweep (:func:`scene_task` with the base scene)."""
        return functools.partial(scene_task, base_scene=self.base)

    def claim_output(self) -> None:
        """Create the output folder and keep the resolved base scene there
        (``sweep-base.toml``).

        Raises
        ------
        SceneError
            The folder holds the points of a sweep with another base scene (its files would be
            taken as this sweep's).
        """
        self.output.mkdir(parents=True, exist_ok=True)
        text = to_toml(self.base)
        f = self.output / BASE_FILE
        if f.exists():
            if f.read_text() != text:
                raise SceneError(f"{self.output}: holds the points of a sweep with another base "
                                 f"scene (see {BASE_FILE}); choose another output or delete it")
            return
        with atomic_path(f) as tmp:
            Path(tmp).write_text(text)


def load_sweep(path) -> SceneSweep:
    """Read a sweep file (see the module notes) and check every point's scene.

    Raises
    ------
    SceneError
        Naming the file and the key or the point.
    """
    path = Path(path)
    try:
        data = tomllib.loads(read_text_input(path, SceneError, "sweep file"))
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise SceneError(f"{path}: TOML nested too deeply to be a sweep file") from None
    unknown = [k for k in data if k not in _SWEEP_KEYS]
    if unknown:
        raise SceneError(f"{path}: unknown key(s) {', '.join(unknown)} (known: "
                         f"{', '.join(_SWEEP_KEYS)})")
    for k in ("scene", "output", "combined"):
        if k in data and not isinstance(data[k], str):
            raise SceneError(f"{path}: {k} must be a string, got {data[k]!r}")
        if k in data and not data[k].strip():
            raise SceneError(f"{path}: {k} is empty (an empty output would write into the "
                             "sweep file's own folder); give a name")
    for k in ("base", "product", "zip"):
        if k in data and not isinstance(data[k], dict):
            raise SceneError(f"{path}: [{k}] must be a table")
    here = path.parent
    base = load_scene(here / data["scene"] if "scene" in data else None)
    inline = data.get("base", {})
    if inline:
        merged = copy.deepcopy(base)
        for table, values in inline.items():
            if table in merged and isinstance(values, dict) and table != "pulses":
                merged[table].update(values)
            else:
                merged[table] = values
        base = parse_scene(merged, f"{path} [base]")
        tis = base["tissue"]
        if tis["kind"] == "file" and "file" in inline.get("tissue", {}) \
                and not Path(tis["file"]).is_absolute():
            tis["file"] = str((here / tis["file"]).resolve())
    axes = {}
    for k in ("product", "zip"):
        axes[k] = _flatten(data.get(k, {}))
        for name, values in axes[k].items():
            if not isinstance(values, list) or not values:
                raise SceneError(f"{path}: [{k}] {name} must be a non-empty list of values, got "
                                 f"{values!r}")
    if not axes["product"] and not axes["zip"]:
        warnings.warn(f"{path}: no swept key ([product] and [zip] are empty or absent): the "
                      "sweep is one run of the base scene", SceneWarning, stacklevel=2)
    max_points = data.get("max_points", MAX_POINTS)
    if isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 1:
        raise SceneError(f"{path}: max_points must be a positive integer, got {max_points!r}")
    n_points = math.prod(len(v) for v in axes["product"].values()) * (
        len(next(iter(axes["zip"].values()))) if axes["zip"] else 1)
    if n_points > max_points:
        sizes = " x ".join(str(len(v)) for v in [*axes["product"].values(),
                                                 *list(axes["zip"].values())[:1]])
        raise SceneError(f"{path}: {n_points:.3g} points ({sizes}), more than max_points = "
                         f"{max_points}; fewer values, or a larger max_points in the sweep "
                         "file to run them")
    try:
        points = expand_grid(axes["product"], axes["zip"])
    except (ValueError, TypeError) as exc:
        raise SceneError(f"{path}: {exc}") from None
    for p in points:
        try:
            apply_params(base, p.params)
        except SceneError as exc:
            raise SceneError(f"{path}: point {p.index} ({p.describe()}): {exc}") from None
    output = here / data.get("output", f"{path.stem}_points")
    combined = here / data.get("combined", f"{path.stem}.nc")
    return SceneSweep(path, base, axes["product"], axes["zip"], output, combined, points)
