"""The p-j sweep of the nonlinear (paper Sec. IV B) and plasticity (Sec. IV C) studies.

One configuration (``studies/nonlinear/config.toml``: tables ``[grid]``, ``[sweep]``,
``[tissues]`` and ``[quick]``) describes a grid of ``p = K_P / (a^2 K_A)`` and ``j = J / (a^3
K_A)`` run on one or more tissues; every point is one task (:func:`pj_point_task`, on a local
pool of processes, or on dask with a scheduler), its file kept so that a rerun resumes. Both studies run it through :func:`run_pj_sweep` (the plasticity
study reads the nonlinear study's sweep: its points are computed once).
"""

from __future__ import annotations

import functools
import time
from contextlib import ExitStack
from pathlib import Path

import xarray as xr

from vertexpulse.app.sweep import LocalPool, combine, expand_grid, run_points
from vertexpulse.io.formats import write_dataset
from vertexpulse.paper.responses import pj_point_task, summarise

__all__ = ["pj_sweep_config", "run_pj_sweep"]


def pj_sweep_config(config: dict, quick: bool = False) -> tuple[dict, dict, dict]:
    """The grid, task spec and tissues of a sweep configuration.

    Parameters
    ----------
    config : dict
        The parsed configuration (module docstring).
    quick : bool
        Use ``[quick]``: its ``p``, ``j``, ``cells``, ``targets`` and ``tissues`` replace the
        full sweep's.

    Returns
    -------
    grid : dict
        ``p`` and ``j`` lists.
    spec : dict
        The ``spec`` of :func:`pj_point_task` (without ``tissue`` and ``cases``).
    tissues : dict
        Tissue kind -> the plasticity cases run on it.
    """
    grid, spec, tissues = dict(config["grid"]), dict(config["sweep"]), dict(config["tissues"])
    if quick:
        q = config["quick"]
        grid.update(p=q["p"], j=q["j"])
        spec.update(cells=q["cells"], targets=q["targets"])
        tissues = dict(q["tissues"])
    return grid, spec, tissues


def _point_cost(point) -> float:
    """An estimate of a point's run time, for the order the points start in (largest first):
    its ``p``. A target run's steps grow with p (the tissue is stiffer): 7 200-7 400 steps a
    point at p = 0.2 against 8 800-9 100 at p = 1 on the 494-cell irregular tissue (3 cases, 25
    targets, 2026-12-25), and hardly with j; the grid runs p slowest, so that in grid order the
    dearest points came last."""
    return float(point.params["p"])


def run_pj_sweep(config: dict, out, *, quick: bool = False, workers: int = 2,
                 scheduler: str | None = None, log=None) -> xr.Dataset:
    """Run (or resume) the p-j sweep of ``config`` and summarise it.

    Point files go to ``<out>/points_<tissue>/`` (points on disk are not run again) and the
    combined sweeps to ``<out>/sweep_<tissue>.nc``. The points start in decreasing ``p`` (the
    dearest first: :func:`_point_cost`), so that the last ones to finish are short.

    Parameters
    ----------
    config : dict
        See :func:`pj_sweep_config`.
    out : path
    quick : bool
    workers : int
        Local worker processes (when no ``scheduler``): one
        :class:`~vertexpulse.app.sweep.LocalPool` runs every tissue's points, its workers warm
        after their first point.
    scheduler : str, optional
        Address of a running dask scheduler (one dask task per point).
    log : callable, optional
        Called with one line per tissue (points and time); default: print it (flushed).

    Returns
    -------
    xarray.Dataset
        :func:`summarise` of every tissue's sweep, along a ``tissue`` dimension.
    """
    out = Path(out)
    log = log or functools.partial(print, flush=True)
    grid, spec, tissues = pj_sweep_config(config, quick)
    maps = []
    with ExitStack() as stack:
        pool = None if scheduler else stack.enter_context(LocalPool(workers))
        for kind, cases in tissues.items():
            points = expand_grid({"p": grid["p"], "j": grid["j"]})
            task = functools.partial(pj_point_task, spec={**spec, "tissue": kind,
                                                          "cases": cases})
            t0 = time.perf_counter()
            run_points(points, task, out / f"points_{kind}", scheduler=scheduler, pool=pool,
                       cost=_point_cost)
            log(f"{kind}: {len(points)} points in {time.perf_counter() - t0:.1f} s")
            ds = combine(points, out / f"points_{kind}")
            write_dataset(ds, out / f"sweep_{kind}.nc")
            maps.append(summarise(ds).expand_dims(tissue=[kind]))
    return xr.concat(maps, dim="tissue", join="outer")
