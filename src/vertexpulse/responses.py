"""Responses of many target cells from one relaxed tissue (paper Sec. IV B and C).

For one parameter point ``(p, j)`` the tissue is relaxed once, without activity, to ``t_relax``;
every target cell, activity and plasticity case then starts from that same relaxed state and
runs to ``t_final``. The result is one small dataset of the targets' net contraction ``R_c(t)``
and change of anisotropy ``Q_c(t)`` with the status of every run: a run that breaks (an edge
collapses — the vertex model has no T1 transitions — or a cell inverts) is kept, marked, and its
series is NaN from the failure on. Nothing here reads or writes files.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from .activity import Protocol
from .driver import integrate
from .energy import VertexEnergy
from .geometry import cell_areas
from .model import VertexModel
from .solvers import SolverOptions

__all__ = ["ResponseSetup", "PLASTICITY_CASES", "relaxed_state", "target_responses",
           "choose_targets", "degeneracy"]

#: Plasticity cases of Sec. IV C: name -> (nu_A, nu_P).
PLASTICITY_CASES = {"none": (0.0, 0.0), "nu_A": (1.0, 0.0), "nu_P": (0.0, 1.0)}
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
    """Relax ``tissue`` without activity to ``t_relax``.

    Returns
    -------
    positions : ndarray of shape (V, 2)
    trajectory : Trajectory
    """
    model = VertexModel(tissue, energy, Protocol(t_final=setup.t_relax))
    traj = integrate(model, setup.options, [setup.t_relax])
    if not traj.success:
        return None, traj
    return model.positions(setup.t_relax, traj.states[-1]).copy(), traj


def degeneracy(tissue, energy: VertexEnergy) -> str:
    """Why a point's initial tissue is degenerate, or ``""``.

    With ``J = 0`` the generated tissue has every cell at its reference area and perimeter, so it
    is an exact minimum (E = 0, zero forces) of a floppy energy: relaxation does nothing and the
    response is not defined by the paper's protocol alone.
    """
    A0 = cell_areas(tissue.corner_positions(), tissue.topology)
    from .geometry import cell_perimeters

    P0 = cell_perimeters(tissue.corner_positions(), tissue.topology)
    st = energy.evaluate(tissue.vertices, A0, P0)
    if st.energy <= 1e-14 and np.abs(st.gradient).max() <= 1e-12:
        return "the initial tissue is an exact minimum (E = 0, zero forces): degenerate"
    return ""


def _series(model, traj, target, times):
    """R(t) and Q(t) of ``target`` on ``times``, relative to ``times[0]`` (NaN after a failure:
    a failed run records the outputs before it broke, plus possibly its last state)."""
    R = np.full(times.size, np.nan)
    Q = np.full(times.size, np.nan)
    m = min(len(traj.times), times.size)
    n = m if m == 0 else int(np.flatnonzero(np.r_[~np.isclose(traj.times[:m], times[:m],
                                                              rtol=0, atol=1e-9), True])[0])
    if n == 0:
        return R, Q
    pos = traj.positions[:n]
    a = np.array([cell_areas(model.tissue.corner_positions(r), model.topology)[target]
                  for r in pos])
    q = np.array([model.shape(r)[target] for r in pos])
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
        (``"success"``/``"failed"``), ``message(...)``, ``steps(...)``, and attributes
        ``relax_status``, ``degenerate`` (a reason or ``""``).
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
    r_relax, relax = relaxed_state(tissue, energy, setup)
    degenerate = degeneracy(tissue, energy)
    if r_relax is not None:
        for ic, case in enumerate(setup.cases):
            nu_a, nu_p = PLASTICITY_CASES[case]
            for ia, activity in enumerate(setup.activities):
                for it, c in enumerate(targets):
                    pr = Protocol(t_final=setup.t_final, t_relax=setup.t_relax,
                                  target_cells=(int(c),), nu_A=nu_a, nu_P=nu_p,
                                  **{ACTIVITY_KEYS[activity]: setup.alpha})
                    model = VertexModel(tissue, energy, pr)
                    y0 = model.layout.pack(r_relax[tissue.free], model.A0_init, model.P0_init)
                    tr = integrate(model, setup.options, times, t_start=setup.t_relax, y0=y0)
                    R[ic, ia, it], Q[ic, ia, it] = _series(model, tr, int(c), times)
                    status[ic, ia, it] = tr.status
                    message[ic, ia, it] = "" if tr.success else tr.message
                    steps[ic, ia, it] = tr.counters["steps"]
    else:
        status[...] = "failed"
        message[...] = f"relaxation failed: {relax.message}"
    dims = ("case", "activity", "target")
    ds = xr.Dataset(
        {"R": (dims + ("time",), R, {"units": "1", "long_name": "net contraction R_c(t)"}),
         "Q": (dims + ("time",), Q, {"units": "1", "long_name": "change of anisotropy Q_c(t)"}),
         "status": (dims, status.astype(str), {"long_name": "run status"}),
         "message": (dims, message.astype(str), {"long_name": "why the run failed"}),
         "steps": (dims, steps, {"units": "1", "long_name": "internal steps"})},
        coords={"case": list(setup.cases), "activity": list(setup.activities),
                "target": np.arange(targets.size), "time": ("time", times, {"units": "1"}),
                "target_cell": ("target", targets, {"long_name": "target cell id"})})
    ds.attrs.update(relax_status=relax.status, relax_message=relax.message,
                    degenerate=degenerate, K_A=K_A, K_P=K_P, J=J, alpha=setup.alpha,
                    solver=setup.options.label, rtol=setup.options.rtol, atol=setup.options.atol)
    return ds
