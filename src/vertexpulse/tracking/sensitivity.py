"""Forward sensitivities of a replay through the exact Jacobian (for :mod:`vertexpulse.tracking.fit`).

For IDA's residual ``F(t, Y, Y'; theta) = 0`` (:mod:`vertexpulse.model.constraint`) the
sensitivities
``s_j = dY/dtheta_j`` obey

.. math::

    \\frac{\\partial F}{\\partial Y} s_j + \\frac{\\partial F}{\\partial Y'} s_j'
        + \\frac{\\partial F}{\\partial \\theta_j} = 0 ,

with ``dF/dY`` the exact iteration matrix at ``c_j = 0``
(:meth:`~vertexpulse.model.VertexModel.residual_jacobian_matrix`) and ``dF/dY' = M`` the
identity on the differential unknowns (0 on the multipliers). ``F`` is linear in every global
parameter and in every pulse amplitude, so ``dF/dtheta_j`` is the exact difference of the
residuals of two models whose ``theta_j`` differ by one. IDA integrates ``Y`` and all ``s_j``
together (simultaneous corrector) as one DAE, :class:`SensitivitySystem`, which satisfies the
solver contract (:class:`~vertexpulse.model.DAEModel`) and is integrated by the one driver
(:func:`~vertexpulse.solve.integrate`) and :class:`~vertexpulse.solve.IDASolver`; its Newton
iteration uses the block-diagonal part of the
augmented iteration matrix (one copy of ``dF/dY + c_j M`` per block; the coupling
``d(dF/dY s)/dY`` is left out, so Newton converges linearly, which IDA tolerates). At each
segment restart (:meth:`SensitivitySystem.consistent_state`) the differential part of ``s`` is
carried over, the multipliers' part re-solved from the algebraic rows and ``s'`` recomputed.

The derivative of a scored cell's area is ``dA_c/dtheta = sum_i grad_{r_i} A_c . s_{r_i}``
(prescribed vertices do not depend on theta). Only global parameters and pulse amplitudes are
supported (``t0``, ``duration`` and ``fraction`` move breakpoints).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from vertexpulse.errors import FitError, SolverError
from vertexpulse.model.contract import Switches
from vertexpulse.solve.driver import integrate
from vertexpulse.tracking.replay import build_replay
from vertexpulse.tracking.tissue import fan_areas_perimeters

__all__ = ["sensitivity_jacobian", "SensitivitySystem"]

#: the sensitivities' absolute tolerances relative to the state's (looser: they are not
#: error-controlled for accuracy, only carried)
SENSITIVITY_ATOL_FACTOR = 1e3


def _models(problem, x):
    """The model at ``x`` and one per parameter with that parameter raised by one."""
    names = problem.names
    for n in names:
        if n.split("[")[0] not in ("K_A_l0sq", "K_P", "nu_A", "nu_P", "m_A", "m_P", "J",
                                   "amplitude"):
            raise FitError(f"sensitivities: {n} moves breakpoints; use finite differences")
    out = []
    for j in range(-1, len(x)):
        xj = np.array(x, dtype=float)
        if j >= 0:
            xj[j] += 1.0
        params, pulses = problem.unpack(xj)
        rep = build_replay(problem.tracked, params, t_final=problem.t_final,
                           only_cell=problem.only_cell, free=problem.free, pulses=pulses)
        out.append(rep)
    return out


@dataclass(frozen=True)
class _Layout:
    """The driver's state of a :class:`SensitivitySystem`: ``size`` entries."""

    size: int


@dataclass(frozen=True, eq=False)
class SensitivitySwitches:
    """The switches of the model and of every raised-parameter model in one segment."""

    model: Switches
    others: tuple

    #: the sensitivity system is never a gradient flow (only Euler asks)
    gradient_flow = False


_NO_T1 = "forward sensitivities are not carried through a T1 transition"


class SensitivitySystem:
    """The replay's DAE and its forward sensitivities as one DAE (module docstring).

    Unknowns ``Y_aug = (Y, s_1, ..., s_k)``, each block of the model's DAE size ``N``; the
    driver's state is ``(y, s_1, ..., s_k)`` with ``y`` the model's ODE state (the multipliers'
    part of ``Y`` is recomputed at every restart).

    Parameters
    ----------
    model : VertexModel
        The constrained model at ``theta``.
    others : sequence of VertexModel
        One model per parameter, with that parameter raised by one.
    """

    constrained = True

    def __init__(self, model, others):
        self.model = model
        self.others = tuple(others)
        self.k = len(self.others)
        self.N = model.dae_size
        self.n_ode = model.layout.size
        self.layout = _Layout(self.n_ode + self.k * self.N)
        self._mult = model.algebraic_indices
        self._diff = np.ones(self.N)
        self._diff[self._mult] = 0.0
        pat = model.residual_pattern
        self._nnz = pat.nnz
        self._pattern = sp.block_diag([pat] * (self.k + 1), format="csc")

    # ------------------------------------------------------------------ driver
    def initial_state(self) -> np.ndarray:
        return np.concatenate([self.model.initial_state(), np.zeros(self.k * self.N)])

    def breakpoints(self, t_start, t_final):
        return self.model.breakpoints(t_start, t_final)

    def segment(self, t_start, t_end, y, stabilisation=0.0):
        seg, ym = self.model.segment(t_start, t_end, y[:self.n_ode], stabilisation)
        others = tuple(mo.segment(t_start, t_end, ym, stabilisation)[0] for mo in self.others)
        return SensitivitySwitches(seg, others), np.concatenate([ym, y[self.n_ode:]])

    def check_state(self, t, y, min_edge):
        return self.model.check_state(t, y[:self.n_ode], min_edge)

    def mean_edge_length(self):
        return self.model.mean_edge_length()

    def project(self, y):
        return np.concatenate([self.model.project(y[:self.n_ode]), y[self.n_ode:]])

    def drift(self, y):
        return self.model.drift(y[:self.n_ode])

    # ------------------------------------------------------------------ T1 events
    # The driver locates the replay's T1s on the system as on the replay itself (same watched
    # edges, same threshold), so that the sensitivities stop exactly where the replay swaps; the
    # sensitivities are not carried through a swap (the jump of the state's derivative with
    # respect to theta at the event is not implemented), so the swap is refused.
    @property
    def tissue(self):
        return self.model.tissue

    @property
    def t1_edges(self):
        return self.model.t1_edges

    @property
    def vertex_ids(self):
        return self.model.vertex_ids

    @property
    def cell_ids(self):
        return self.model.cell_ids

    def t1_edge_lengths(self, t, y, out=None):
        return self.model.t1_edge_lengths(t, y[:self.n_ode], out)

    def t1_edge_vectors(self, r, index=None):
        return self.model.t1_edge_vectors(r, index)

    def positions(self, t, y):
        return self.model.positions(t, y[:self.n_ode])

    def with_tissue(self, tissue):
        raise SolverError(_NO_T1)

    # ------------------------------------------------------------------ DAE
    @property
    def dae_size(self) -> int:
        return (self.k + 1) * self.N

    @property
    def algebraic_indices(self) -> np.ndarray:
        return np.concatenate([self._mult + j * self.N for j in range(self.k + 1)])

    @property
    def residual_pattern(self):
        return self._pattern

    def dae_atol(self, atol, stabilisation):
        a1 = self.model.dae_atol(atol, stabilisation)
        return np.concatenate([a1] + [a1 * SENSITIVITY_ATOL_FACTOR] * self.k)

    def ode_state(self, Y):
        return np.concatenate([Y[:self.n_ode], Y[self.N:]])

    def _f_theta(self, t, Y, Yp, seg):
        """``dF/dtheta_j`` (exact differences of residuals), the model's residual and the energy
        state it was evaluated at."""
        base = np.empty(self.N)
        st = self.model.evaluate_residual(t, Y, Yp, seg.model, base)
        return [mo.residual(t, Y, Yp, so) - base for mo, so in zip(self.others, seg.others)], \
            base, st

    def consistent_state(self, t, y, seg):
        """``(Y_aug, Y_aug', n)``: the model's consistent state; the sensitivities' differential
        part carried, their multipliers' part from the algebraic rows
        (``dF_lambda/dlambda = |r|^2``), and ``s' = -(dF/dY s + dF/dtheta)`` on the
        differential rows."""
        m, N, k = self.model, self.N, self.k
        Y, Yp, n = m.consistent_state(t, y[:self.n_ode], seg.model)
        J0 = m.residual_jacobian_matrix(t, Y, Yp, 0.0, seg.model).tocsr()
        fth, _, _ = self._f_theta(t, Y, Yp, seg)
        S = np.array(y[self.n_ode:]).reshape(k, N)
        Sp = np.zeros_like(S)
        pos = Y[m.dae_layout.positions].reshape(-1, 3)
        rr = np.einsum("ia,ia->i", pos, pos)
        mult, diff = self._mult, self._diff
        for j in range(k):
            s = S[j].copy()
            s[mult] = 0.0
            g = J0 @ s + fth[j]
            s[mult] = -g[mult] / rr
            S[j] = s
            Sp[j] = -(J0 @ s + fth[j]) * diff
        return np.concatenate([Y] + list(S)), np.concatenate([Yp] + list(Sp)), n + k + 1

    def evaluate_residual(self, t, y, yp, seg, res):
        """The model's residual and, per parameter, ``dF/dY s_j + M s_j' + dF/dtheta_j``;
        returns the model's energy state."""
        m, N = self.model, self.N
        Y, Yp = y[:N], yp[:N]
        fth, base, st = self._f_theta(t, Y, Yp, seg)
        res[:N] = base
        J0 = m.residual_jacobian_matrix(t, Y, Yp, 0.0, seg.model)
        for j in range(self.k):
            s = y[(j + 1) * N:(j + 2) * N]
            sp_ = yp[(j + 1) * N:(j + 2) * N]
            res[(j + 1) * N:(j + 2) * N] = J0 @ s + self._diff * sp_ + fth[j]
        return st

    def residual_jacobian(self, t, y, yp, cj, seg, out=None):
        """Block-diagonal iteration matrix: one copy of the model's per block (module
        docstring)."""
        if out is None:
            out = np.empty(self._pattern.nnz)
        d = self.model.residual_jacobian(t, y[:self.N], yp[:self.N], cj, seg.model)
        for j in range(self.k + 1):
            out[j * self._nnz:(j + 1) * self._nnz] = d
        return out

    def residual_jacobian_matrix(self, t, y, yp, cj, seg):
        m = self.model.residual_jacobian_matrix(t, y[:self.N], yp[:self.N], cj, seg.model)
        return sp.block_diag([m] * (self.k + 1), format="csc")


def sensitivity_jacobian(problem, x):
    """Residuals and their Jacobian at ``x`` from one integration of the replay and its forward
    sensitivities (module docstring): :class:`SensitivitySystem` integrated by
    :func:`~vertexpulse.solve.integrate` with IDA (sparse: the block-diagonal iteration matrix)
    at the problem's tolerances, stabilisation and step budget.

    Returns
    -------
    r : ndarray of shape (n,)
    J : ndarray of shape (n, k)
    info : dict
        ``wall`` (s), ``status``, ``frames_reached``.

    Raises
    ------
    FitError
        When an edge shrinks to the T1 threshold: the replay swaps it there (T1s are on by
        default) and the sensitivities are not carried through a swap.
    """
    reps = _models(problem, x)
    rep = reps[0]
    m = rep.model
    system = SensitivitySystem(m, [r.model for r in reps[1:]])
    k, N, n_ode = system.k, system.N, system.n_ode
    opt = dataclasses.replace(problem.options, method="ida", linear_solver="sparse")
    outs = rep.frame_times
    traj = integrate(system, opt, outs, t_start=float(outs[0]))
    if traj.status != "success" and traj.message.startswith("error inside"):
        raise SolverError(f"sensitivities: {traj.message}")
    if traj.status != "success" and _NO_T1 in traj.message and traj.t1_events:
        ev = traj.t1_events[-1].named(m.vertex_ids, m.cell_ids)
        raise FitError(f"sensitivities: the replay makes a T1 at t = {ev.time:.6g} on the edge "
                       f"between vertices {ev.vertices[0]} and {ev.vertices[1]} (cells "
                       f"{', '.join(map(str, ev.cells))}); {_NO_T1}: use gradient = 'fd'")
    status = "success" if traj.success else traj.message
    at_frame = np.isin(traj.times, outs)
    rec = traj.states[at_frame]
    # residuals and their derivatives at the frames reached
    tr = problem.tracked
    nrec = len(rec)
    sim_a = np.zeros((len(outs), tr.n_cells))
    sim_p = np.zeros_like(sim_a)
    dA = np.zeros((len(outs), tr.n_cells, k))
    dP = np.zeros_like(dA)
    topo = m.topology
    cv = topo.corner_vertex
    free = m.tissue.free                     # in the order of the state's position block
    npos = m.layout.positions.stop
    for f in range(len(outs)):
        g = rec[min(f, nrec - 1)]
        yf = g[:n_ode]
        pos = np.array(tr.positions[min(f, nrec - 1)], dtype=float)
        tf = float(outs[min(f, nrec - 1)])
        rloc = m.positions(tf, yf).copy()
        pos[rep.vertices] = rloc
        a_all, p_all = fan_areas_perimeters(pos, tr.cells, definition="projected")
        sim_a[f], sim_p[f] = a_all, p_all
        if f >= nrec:          # held frames do not move with theta
            continue
        geo = m.geometry(rloc)
        for j in range(k):
            sv = np.zeros((m.tissue.n_vertices, 3))
            sv[free] = g[n_ode + j * N:n_ode + j * N + npos].reshape(-1, 3)
            sc = sv[cv]
            dA[f, rep.cells, j] = np.add.reduceat(np.einsum("ka,ka->k", geo.grad_area, sc),
                                                 topo.cell_offsets[:-1])
            dP[f, rep.cells, j] = np.add.reduceat(np.einsum("ka,ka->k", geo.grad_perimeter, sc),
                                                 topo.cell_offsets[:-1])
    r = problem.residuals_from(sim_a, sim_p)
    frames, cells, sa, sp_ = problem.scales()
    J = np.concatenate([(dA[np.ix_(frames, cells)] / sa).reshape(-1, k),
                        (dP[np.ix_(frames, cells)] / sp_).reshape(-1, k)])
    return r, J, {"wall": traj.wall_time, "status": status, "frames_reached": nrec}
