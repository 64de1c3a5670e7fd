"""Responses of many target cells from one relaxed tissue (paper Sec. IV B and C).

For one parameter point ``(p, j)`` the tissue is relaxed once, without activity, to ``t_relax``;
every target cell, activity and plasticity case then starts from that same relaxed state and
runs to ``t_final``. The result is one small dataset of the targets' net contraction ``R_c(t)``
and change of anisotropy ``Q_c(t)`` with the status of every run: a run that breaks (a cell
inverts, an edge collapses that no T1 transition may swap, a set of cells flip-flops) is kept,
marked, and its series is NaN from the failure on. Nothing here reads or writes files.

T1 transitions are on in every run, at the package defaults: the relaxation and the target runs
call :func:`~vertexpulse.solve.integrate` without ``t1``, i.e. with ``T1Options()`` (l_T1 = 0.01,
l_new = 0.015 times the mean initial edge). The target runs start from the relaxed tissue, in the
topology the relaxation ended with; a target's R and Q are measured on its outline in the
topology in force at each output; the dataset counts the T1s of every target run (``n_t1``) and
of the relaxation (attribute ``relax_n_t1``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from vertexpulse.analysis import exponential_fits
from vertexpulse.mesh.topology import Topology
from vertexpulse.model.model import VertexModel
from vertexpulse.physics.activity import Protocol
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.physics.shape import anisotropy
from vertexpulse.solve.driver import integrate
from vertexpulse.solve.options import SolverOptions
from vertexpulse.space.polygon import cell_areas, cell_perimeters
from vertexpulse.tissue import builders

__all__ = ["ResponseSetup", "PLASTICITY_CASES", "ACTIVITY_KEYS", "relaxed_state",
           "target_responses", "choose_targets", "degeneracy", "pj_point_task", "summarise",
           "failure_marks"]

#: Plasticity cases of Sec. IV C: name -> (nu_A, nu_P).
PLASTICITY_CASES = {"none": (0.0, 0.0), "nu_A": (1.0, 0.0), "nu_P": (0.0, 1.0)}
#: Activities of Sec. IV: name -> the Protocol field of its step (alpha_A or alpha_P).
ACTIVITY_KEYS = {"medial": "alpha_A", "perimeter": "alpha_P"}


@dataclass(frozen=True)
class ResponseSetup:
    """What every target run of one parameter point shares.

    Parameters
    ----------
    t_relax, t_final, output_dt : float
    alpha : float
        Step activity (0.5 in Sec. IV B).
    activities : tuple of {"medial", "perimeter"}
    cases : tuple of str
        Keys of :data:`PLASTICITY_CASES`.
    options : SolverOptions
    """

    t_relax: float = 5.0
    t_final: float = 10.0
    output_dt: float = 0.1
    alpha: float = 0.5
    activities: tuple = ("medial", "perimeter")
    cases: tuple = ("none",)
    options: SolverOptions = field(default_factory=lambda: SolverOptions(
        method="cvode-bdf", linear_solver="gmres", preconditioner="none", rtol=1e-6, atol=1e-8))

    @property
    def times(self) -> np.ndarray:
        """Output times from ``t_relax`` to ``t_final``, shape (T,)."""
        n = int(round((self.t_final - self.t_relax) / self.output_dt))
        return np.linspace(self.t_relax, self.t_final, n + 1)


def choose_targets(n_cells: int, n_targets: int, seed: int) -> np.ndarray:
    """``n_targets`` distinct cells drawn at random (seeded), sorted, shape (n_targets,)."""
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n_cells, size=min(n_targets, n_cells), replace=False))


def relaxed_state(tissue, energy: VertexEnergy, setup: ResponseSetup):
    """Relax ``tissue`` without activity to ``t_relax`` (T1s on, at the package defaults).

    Returns
    -------
    relaxed : Tissue or None
        The tissue at ``t_relax``: the topology in force then (after the relaxation's T1s, if
        any) with the relaxed positions as its vertices; None when the relaxation failed.
    trajectory : Trajectory
    """
    model = VertexModel(tissue, energy, Protocol(t_final=setup.t_relax))
    traj = integrate(model, setup.options, [setup.t_relax])
    if not traj.success:
        return None, traj
    last = traj.topologies[-1][1]
    r = last.positions(setup.t_relax, traj.states[-1]).copy()
    return last.tissue.with_vertices(r), traj


def degeneracy(tissue, energy: VertexEnergy) -> str:
    """Why a point's initial tissue is degenerate, or ``""``.

    With ``J = 0`` the generated tissue has every cell at its reference area and perimeter, so it
    is an exact minimum (E = 0, zero forces) of a floppy energy: relaxation does nothing and the
    response is not defined by the paper's protocol alone.
    """
    A0 = cell_areas(tissue.corner_positions(), tissue.topology)
    P0 = cell_perimeters(tissue.corner_positions(), tissue.topology)
    st = energy.evaluate(tissue.vertices, A0, P0)
    if st.energy <= 1e-14 and np.abs(st.gradient).max() <= 1e-12:
        return "the initial tissue is an exact minimum (E = 0, zero forces): degenerate"
    return ""


@functools.lru_cache(maxsize=16)
def _copies_topology(n: int, k: int) -> Topology:
    """``n`` disjoint ``k``-gons, corners ``i k .. (i + 1) k - 1`` for cell ``i``."""
    return Topology.from_cells(n * k, np.arange(n * k).reshape(n, k).tolist())


def _series(traj, target, times):
    """R(t) and Q(t) of ``target`` on ``times``, relative to ``times[0]`` (NaN after a failure:
    a failed run records the outputs before it broke, plus possibly its last state), each
    measured on the target's outline in the topology in force at that output
    (``traj.time_topology``: a T1 that gives the target a side or takes one away changes it)."""
    R = np.full(times.size, np.nan)
    Q = np.full(times.size, np.nan)
    m = min(len(traj.times), times.size)
    n = m if m == 0 else int(np.flatnonzero(np.r_[~np.isclose(traj.times[:m], times[:m],
                                                              rtol=0, atol=1e-9), True])[0])
    if n == 0:
        return R, Q
    a = np.empty(n)
    q = np.empty(n)
    which = np.asarray(traj.time_topology[:n])
    for i in np.unique(which):
        rows = np.flatnonzero(which == i)
        model = traj.topologies[int(i)][1]
        # the target's corners at these output times, as the cells of a topology of disjoint
        # copies of it: one area and one ellipse fit per time, not one for every cell
        topo = model.topology
        k0, k1 = int(topo.cell_offsets[target]), int(topo.cell_offsets[target + 1])
        k = k1 - k0
        pos = np.stack([model.positions(float(traj.times[j]), traj.states[j]) for j in rows])
        corners = (pos[:, topo.corner_vertex[k0:k1]]
                   + model.tissue.corner_offsets[k0:k1]).reshape(rows.size * k, -1)
        frames = _copies_topology(rows.size, k)
        a[rows] = cell_areas(corners, frames)
        q[rows] = anisotropy(model.tissue.space.planar_corners(corners, frames), frames)
    R[:n] = (a[0] - a) / a[0]
    Q[:n] = q[0] - q
    return R, Q


def target_responses(tissue, K_A: float, K_P: float, J: float, targets, setup: ResponseSetup):
    """Run every target, activity and plasticity case from one relaxed state.

    Parameters
    ----------
    tissue : Tissue
        The generated tissue; ``A0``, ``P0`` are its areas and perimeters (model note).
    K_A, K_P, J : float
    targets : array_like of int, shape (N,)
    setup : ResponseSetup

    Returns
    -------
    xarray.Dataset
        ``R(case, activity, target, time)``, ``Q(...)``, ``status(case, activity, target)``
        (``"success"``/``"failed"``), ``message(...)``, ``steps(...)``, ``degenerate`` (a
        reason or ``""``) and attributes ``relax_status``, ``relax_message``.
    """
    targets = np.asarray(targets, dtype=np.int64)
    energy = VertexEnergy(tissue, K_A, K_P, J)
    times = setup.times
    shape = (len(setup.cases), len(setup.activities), targets.size)
    R = np.full(shape + (times.size,), np.nan)
    Q = np.full_like(R, np.nan)
    status = np.full(shape, "not run", dtype=object)
    message = np.full(shape, "", dtype=object)
    steps = np.zeros(shape, dtype=np.int64)
    n_t1 = np.zeros(shape, dtype=np.int64)
    relaxed, relax = relaxed_state(tissue, energy, setup)
    degenerate = degeneracy(tissue, energy)
    if relaxed is not None:
        # the target runs start from the relaxed tissue (its topology, if the relaxation made
        # T1s); A0(0), P0(0) and the T1 length scale stay those of the generated tissue
        base = VertexModel(tissue, energy, Protocol(t_final=setup.t_relax))
        energy_relaxed = VertexEnergy(relaxed, K_A, K_P, J)
        for ic, case in enumerate(setup.cases):
            nu_a, nu_p = PLASTICITY_CASES[case]
            for ia, activity in enumerate(setup.activities):
                for it, c in enumerate(targets):
                    pr = Protocol(t_final=setup.t_final, t_relax=setup.t_relax,
                                  target_cells=(int(c),), nu_A=nu_a, nu_P=nu_p,
                                  **{ACTIVITY_KEYS[activity]: setup.alpha})
                    model = VertexModel(relaxed, energy_relaxed, pr, A0_init=base.A0_init,
                                        P0_init=base.P0_init,
                                        mean_edge=base.mean_edge_length())
                    tr = integrate(model, setup.options, times, t_start=setup.t_relax)
                    R[ic, ia, it], Q[ic, ia, it] = _series(tr, int(c), times)
                    status[ic, ia, it] = tr.status
                    message[ic, ia, it] = "" if tr.success else tr.message
                    steps[ic, ia, it] = tr.counters["steps"]
                    n_t1[ic, ia, it] = len(tr.t1_events)
    else:
        status[...] = "failed"
        message[...] = f"relaxation failed: {relax.message}"
    dims = ("case", "activity", "target")
    ds = xr.Dataset(
        {"R": (dims + ("time",), R, {"units": "1", "long_name": "net contraction R_c(t)"}),
         "Q": (dims + ("time",), Q, {"units": "1", "long_name": "change of anisotropy Q_c(t)"}),
         "status": (dims, status.astype(str), {"long_name": "run status"}),
         "message": (dims, message.astype(str), {"long_name": "why the run failed"}),
         "steps": (dims, steps, {"units": "1", "long_name": "internal steps"}),
         "n_t1": (dims, n_t1, {"units": "1", "long_name": "T1 transitions of the target run "
                                                       "(after t_relax)"})},
        coords={"case": list(setup.cases), "activity": list(setup.activities),
                "target": np.arange(targets.size), "time": ("time", times, {"units": "1"}),
                "target_cell": ("target", targets, {"long_name": "target cell id"})})
    ds["degenerate"] = ((), degenerate, {"long_name": "why the point is degenerate ('' if not)"})
    ds.attrs.update(relax_status=relax.status, relax_message=relax.message,
                    relax_n_t1=len(relax.t1_events), K_A=K_A, K_P=K_P,
                    J=J, alpha=setup.alpha,
                    solver=setup.options.label, rtol=setup.options.rtol, atol=setup.options.atol)
    return ds


@functools.lru_cache(maxsize=4)
def _cached_tissue(kind: str, n_cells: int, seed: int):
    if kind == "voronoi":
        return builders.voronoi_tissue(n_cells, seed=seed)
    cols_rows = {48: (6, 8), 494: (19, 26)}[n_cells]
    return builders.regular_tissue(*cols_rows, seed=seed)


def pj_point_task(point, spec: dict):
    """Sweep task of the nonlinear and plasticity studies: one ``(p, j)`` point.

    Parameters
    ----------
    point : vertexpulse.app.sweep.Point
        ``params`` holds ``p``, ``j`` and optionally ``tissue`` (``"voronoi"``/``"hexagonal"``).
    spec : dict
        ``cells``, ``seed`` (tissue), ``K_A``, ``targets`` (number), ``target_seed``,
        ``t_relax``, ``t_final``, ``output_dt``, ``alpha``, ``activities``, ``cases``, ``rtol``,
        ``atol`` (CVODE BDF/GMRES), ``tissue`` (default kind).

    Returns
    -------
    xarray.Dataset
        :func:`target_responses` of the point; the tissue is built once per worker process.
    """
    prm = point.params
    kind = prm.get("tissue", spec.get("tissue", "voronoi"))
    tissue = _cached_tissue(kind, int(spec["cells"]), int(spec["seed"]))
    targets = choose_targets(tissue.n_cells, int(spec["targets"]), int(spec["target_seed"]))
    setup = ResponseSetup(
        t_relax=spec["t_relax"], t_final=spec["t_final"], output_dt=spec["output_dt"],
        alpha=spec["alpha"], activities=tuple(spec["activities"]), cases=tuple(spec["cases"]),
        options=SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="none",
                              rtol=spec["rtol"], atol=spec["atol"]))
    ds = target_responses(tissue, spec["K_A"], float(prm["p"]) * spec["K_A"],
                          float(prm["j"]) * spec["K_A"], targets, setup)
    n_fail = int((ds.status.values != "success").sum())
    ds.attrs["status"] = "success" if ds.attrs["relax_status"] == "success" else "failed"
    ds.attrs["message"] = (f"{n_fail} of {ds.status.size} target runs failed" if n_fail
                           else ds.attrs["relax_message"] if ds.attrs["status"] == "failed"
                           else "")
    return ds


def summarise(ds: xr.Dataset) -> xr.Dataset:
    """Per-target and averaged observables of response series (paper Sec. IV B, C).

    Parameters
    ----------
    ds : xarray.Dataset
        ``R`` and ``Q`` with dims ``(..., target, time)``, time from ``t_relax`` (e.g. the combined
        dataset of a sweep of :func:`pj_point_task`), and ``status(..., target)``.

    Returns
    -------
    xarray.Dataset
        Per target: ``R_final``, ``Q_final``, ``R_max``, ``Q_max``, ``t_R_max``, ``t_Q_max``
        (time after ``t_relax`` at which the maximum is reached), ``tau_R``, ``tau_Q`` (from
        :func:`~vertexpulse.analysis.exponential_fits` of ``x_inf (1 - exp(-(t - t_relax)/tau))``,
        NaN where the fit fails), ``fit_R_ok``, ``fit_Q_ok``, ``fit_R_r2``, ``fit_Q_r2``; means
        and standard deviations over the targets that ran to the end (``mean_*``, ``std_*``),
        ``n_ok`` and ``n_failed``.
    """
    t = ds.time.values - ds.time.values[0]
    ok = (ds.status == "success") & np.isfinite(ds.R.isel(time=-1))
    out = xr.Dataset(coords={k: v for k, v in ds.coords.items() if "time" not in v.dims})
    out["R_final"] = ds.R.isel(time=-1, drop=True)
    out["Q_final"] = ds.Q.isel(time=-1, drop=True)
    for name in ("R", "Q"):
        x = ds[name].fillna(-np.inf)
        out[f"{name}_max"] = ds[name].max("time")
        out[f"t_{name}_max"] = xr.DataArray(t[x.argmax("time").values], dims=x.isel(time=0).dims)
        flat = ds[name].values.reshape(-1, t.size)
        whole = np.isfinite(flat).all(axis=1)           # runs that stopped early are not fitted
        fits = exponential_fits(t, flat[whole], fit_offset=False)
        tau = np.full(flat.shape[0], np.nan)
        r2 = np.full(flat.shape[0], np.nan)
        good = np.zeros(flat.shape[0], dtype=bool)
        tau[whole] = np.where(fits["success"], fits["tau"], np.nan)
        r2[whole], good[whole] = fits["r2"], fits["success"]      # r2 also of rejected fits
        dims = out["R_final"].dims
        shape = out["R_final"].shape
        out[f"tau_{name}"] = (dims, tau.reshape(shape))
        out[f"fit_{name}_ok"] = (dims, good.reshape(shape))
        out[f"fit_{name}_r2"] = (dims, r2.reshape(shape))
    per_target = [v for v in out.data_vars]
    for v in per_target:
        if v.startswith("fit_"):
            continue
        masked = out[v].where(ok)
        out[f"mean_{v}"] = masked.mean("target")
        out[f"std_{v}"] = masked.std("target")
    if "degenerate" in ds:
        out["degenerate"] = ds.degenerate
    out["n_ok"] = ok.sum("target")
    out["n_failed"] = (~ok).sum("target")
    out["fit_failed_R"] = (ok & ~out.fit_R_ok).sum("target")
    out["fit_failed_Q"] = (ok & ~out.fit_Q_ok).sum("target")
    for v in out.data_vars:
        if out[v].dtype.kind not in "US":
            out[v].attrs.setdefault("units", "1")
        out[v].attrs.setdefault("long_name", v.replace("_", " "))
    return out


def failure_marks(m, fit=None):
    """Per-point text for maps of a :func:`summarise` dataset: the number of failed runs, and
    with ``fit`` ("R" or "Q") "/" and the number of failed exponential fits of that quantity
    (empty where there is nothing to report)."""
    failed = np.nan_to_num(m.n_failed.values.astype(float)).astype(int)
    text = np.where(failed > 0, failed.astype(str), "")
    if fit is not None:
        fits = np.nan_to_num(m[f"fit_failed_{fit}"].values.astype(float)).astype(int)
        text = np.where(fits > 0, np.char.add(np.char.add(text, "/"), fits.astype(str)), text)
    return xr.DataArray(text, dims=m.n_failed.dims, coords=m.n_failed.coords)
