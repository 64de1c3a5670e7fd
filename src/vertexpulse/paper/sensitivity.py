"""Forward sensitivities of a replay through the exact Jacobian (for :mod:`vertexpulse.fit`).

For IDA's residual ``F(t, Y, Y'; theta) = 0`` (:mod:`vertexpulse.sphere_model`) the sensitivities
``s_j = dY/dtheta_j`` obey

.. math::

    \\frac{\\partial F}{\\partial Y} s_j + \\frac{\\partial F}{\\partial Y'} s_j'
        + \\frac{\\partial F}{\\partial \\theta_j} = 0 ,

with ``dF/dY`` the exact iteration matrix at ``c_j = 0``
(:meth:`~vertexpulse.sphere_model.SphereModel.residual_jacobian_matrix`) and ``dF/dY' = M`` the
identity on the differential unknowns (0 on the multipliers). ``F`` is linear in every global
parameter and in every pulse amplitude, so ``dF/dtheta_j`` is the exact difference of the
residuals of two models whose ``theta_j`` differ by one. IDA integrates ``Y`` and all ``s_j``
together (simultaneous corrector); its Newton iteration uses the block-diagonal part of the
augmented iteration matrix (one copy of ``dF/dY + c_j M`` per block; the coupling
``d(dF/dY s)/dY`` is left out, so Newton converges linearly, which IDA tolerates). At each
segment restart the differential part of ``s`` is carried over, the multipliers' part re-solved
from the algebraic rows and ``s'`` recomputed.

The derivative of a scored cell's area is ``dA_c/dtheta = sum_i grad_{r_i} A_c . s_{r_i}``
(prescribed vertices do not depend on theta). Only global parameters and pulse amplitudes are
supported (``t0``, ``duration`` and ``fraction`` move breakpoints).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.sparse as sp

from vertexpulse.errors import SceneError, SolverError
from vertexpulse.paper.replay import build_replay
from vertexpulse.solve.solvers import IDASolver, prepare_start, state_atol

__all__ = ["sensitivity_jacobian"]


def _models(problem, x):
    """The model at ``x`` and one per parameter with that parameter raised by one."""
    names = problem.names
    for n in names:
        if n.split("[")[0] not in ("K_A_l0sq", "K_P", "nu_A", "nu_P", "m_A", "m_P", "J",
                                   "amplitude"):
            raise SceneError(f"sensitivities: {n} moves breakpoints; use finite differences")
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


def sensitivity_jacobian(problem, x):
    """Residuals and their Jacobian at ``x`` from one integration of the replay and its forward
    sensitivities (module docstring).

    Returns
    -------
    r : ndarray of shape (n,)
    J : ndarray of shape (n, k)
    info : dict
        ``wall`` (s), ``status``, ``frames_reached``.
    """
    import sksundae

    reps = _models(problem, x)
    rep = reps[0]
    m = rep.model
    others = [r.model for r in reps[1:]]
    opt = problem.options
    k = len(x)
    dl = m.dae_layout
    N = dl.size
    n_ode = m.layout.size
    diff = np.ones(N)
    diff[dl.multipliers] = 0.0
    mult = np.arange(dl.multipliers.start, dl.multipliers.stop)
    t0 = float(rep.frame_times[0])
    outs = rep.frame_times
    t_final = float(outs[-1])
    bounds = np.concatenate([[t0], m.breakpoints(t0, t_final), [t_final]])
    pat = m.residual_pattern
    big = sp.block_diag([pat] * (k + 1), format="csc")
    sizes = pat.nnz
    err = {}

    y = m.initial_state()
    for mo in others:                       # same stabilisation on every model
        prepare_start(opt, mo, y)

    def f_theta(t, Y, Yp):
        base = m.residual(t, Y, Yp)
        return [mo.residual(t, Y, Yp) - base for mo in others], base

    def resfn(t, y, yp, res):
        try:
            Y, Yp = y[:N], yp[:N]
            fth, base = f_theta(t, Y, Yp)
            res[:N] = base
            J0 = m.residual_jacobian_matrix(t, Y, Yp, 0.0)
            for j in range(k):
                s = y[(j + 1) * N:(j + 2) * N]
                sp_ = yp[(j + 1) * N:(j + 2) * N]
                res[(j + 1) * N:(j + 2) * N] = J0 @ s + diff * sp_ + fth[j]
        except Exception as exc:  # noqa: BLE001 - re-raised outside SUNDIALS
            err.setdefault("e", exc)
            res[:] = 0.0

    def jacfn(t, y, yp, res, cj, JJ):
        try:
            d = m.residual_jacobian(t, y[:N], yp[:N], cj)
            for j in range(k + 1):
                JJ[j * sizes:(j + 1) * sizes] = d
        except Exception as exc:  # noqa: BLE001
            err.setdefault("e", exc)
            JJ[:] = 0.0

    y = prepare_start(opt, m, y)
    atol1 = state_atol(opt, m, dl, IDASolver.multiplier_atol(opt, m))
    atol = np.concatenate([atol1] + [atol1 * 1e3] * k)      # sensitivities: looser, no control
    alg = np.concatenate([mult + j * N for j in range(k + 1)])
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Custom sparse Jacobian approximation")
        ida = sksundae.ida.IDA(resfn, rtol=opt.rtol, atol=atol, linsolver="sparse",
                               sparsity=big, jacfn=jacfn, algebraic_idx=alg,
                               max_num_steps=5_000)
    wall0 = time.perf_counter()
    min_edge = 1e-6 * float(np.mean(m.geometry(m.tissue.vertices).length))
    S = np.zeros((k, N))
    rec = {}
    status = "success"
    kk = 0
    for a, b in zip(bounds[:-1], bounds[1:]):
        y = m.begin_segment(a, b, y)
        for mo in others:
            mo.begin_segment(a, b, y)
        y = prepare_start(opt, m, y)
        Y, Yp = m.consistent_state(a, y)
        # sensitivities: differential part carried, multipliers from the algebraic rows
        J0 = m.residual_jacobian_matrix(a, Y, Yp, 0.0).tocsr()
        fth, _ = f_theta(a, Y, Yp)
        Sp = np.zeros_like(S)
        rr = np.einsum("ia,ia->i", Y[dl.positions].reshape(-1, 3), Y[dl.positions].reshape(-1, 3))
        for j in range(k):
            s = S[j].copy()
            s[mult] = 0.0
            g = J0 @ s + fth[j]
            s[mult] = -g[mult] / rr                  # dF_lambda/dlambda = |r|^2
            S[j] = s
            Sp[j] = -(J0 @ s + fth[j]) * diff
        yaug = np.concatenate([Y] + list(S))
        ypaug = np.concatenate([Yp] + list(Sp))
        res = ida.init_step(float(a), yaug, ypaug)
        if not res.success:
            raise SolverError(f"IDA (sensitivities) failed to start at t = {a:.6g}")
        while kk < len(outs) and outs[kk] <= a + 1e-12:
            rec[kk] = yaug.copy()
            kk += 1
        t = a
        while kk < len(outs) and outs[kk] <= b + 1e-12:
            res = ida.step(float(outs[kk]), method="normal", tstop=float(b))
            if err:
                raise SolverError(f"sensitivities: {err['e']}")
            if not res.success:
                status = f"failed at t = {t:.6g}: {res.message}"
                break
            rec[kk] = np.array(res.y[0] if np.ndim(res.y) > 1 else res.y)
            t = float(outs[kk])
            kk += 1
        if status != "success":
            break
        if t < b:
            res = ida.step(float(b), method="normal", tstop=float(b))
            if not res.success:
                status = f"failed at t = {t:.6g}: {res.message}"
                break
            yend = np.array(res.y[0] if np.ndim(res.y) > 1 else res.y)
        else:
            yend = rec[kk - 1]
        y = yend[:n_ode].copy()
        S = yend[N:].reshape(k, N).copy()
        msg = m.check_state(b, y, min_edge)
        if msg is not None:
            status = msg
            break
    wall = time.perf_counter() - wall0
    # residuals and their derivatives at the frames reached
    tr = problem.tracked
    from vertexpulse.paper.tracks import fan_areas_perimeters

    nrec = len(rec)
    sim_a = np.zeros((len(outs), tr.n_cells))
    sim_p = np.zeros_like(sim_a)
    dA = np.zeros((len(outs), tr.n_cells, k))
    dP = np.zeros_like(dA)
    topo = m.topology
    cv = topo.corner_vertex
    free = m.tissue.free                     # in the order of the state's position block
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
            sv[free] = g[(j + 1) * N:(j + 1) * N + dl.positions.stop].reshape(-1, 3)
            sc = sv[cv]
            dA[f, rep.cells, j] = np.add.reduceat(np.einsum("ka,ka->k", geo.grad_area, sc),
                                                 topo.cell_offsets[:-1])
            dP[f, rep.cells, j] = np.add.reduceat(np.einsum("ka,ka->k", geo.grad_perimeter, sc),
                                                 topo.cell_offsets[:-1])
    r = problem.residuals_from(sim_a, sim_p)
    frames, cells, sa, sp_ = problem.scales()
    J = np.concatenate([(dA[np.ix_(frames, cells)] / sa).reshape(-1, k),
                        (dP[np.ix_(frames, cells)] / sp_).reshape(-1, k)])
    return r, J, {"wall": wall, "status": status, "frames_reached": nrec}

