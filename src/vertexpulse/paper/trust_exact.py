"""Compiled (numba) minimiser of the isolated hexagon's affine problems: scipy's ``trust-exact``
ported step for step, then the Newton polish of :mod:`vertexpulse.paper.single_cell`.

An affine problem is ``x -> e(F(x))`` with ``F(x) = base + sum_k x_k basis_k`` (``n`` of 2, 3
or 4 amplitudes): the gauge-fixed minimum (:func:`~vertexpulse.paper.single_cell.minimise`,
``base = I``, the modes ``U1, U2, U4``), the relaxed orientation profile
(:func:`~vertexpulse.paper.single_cell.orientation_scan`, ``base = 0``, ``n1 n1^T, n2 n2^T``)
and the all-mode minimum (:func:`~vertexpulse.paper.single_cell.minimise_all_modes`).
:func:`minimise_many` runs any number of them, one after another, in one compiled call: the
per-iteration Python of ``scipy.optimize.minimize`` (its function wrappers, the subproblem
object, LAPACK calls through f2py) and the numpy derivatives on 6 edges were 88 % of a map
point's time (cProfile, 132 points); the 8 starts of a point take ~0.1 ms here against ~130 ms.

What is ported, and what is not
-------------------------------
``scipy.optimize._trustregion._minimize_trust_region`` with
``scipy.optimize._trustregion_exact.IterativeSubproblem`` (SciPy 1.17; Conn, Gould & Toint,
"Trust region methods", SIAM 2000, Sec. 7.3; Moré & Sorensen, SIAM J. Sci. Stat. Comput. 4,
553 (1983)), with SciPy's defaults: initial trust radius 1, maximum 1000, ``eta = 0.15``,
``k_easy = 0.1``, ``k_hard = 0.2``, at most 25 iterations a subproblem, a new subproblem (its
Gershgorin bounds, ``lambda_lb``) after each accepted step only. Every branch and update rule is
SciPy's, including two details that change the path: after a successful refactorisation inside
the boundary the *previous* Cholesky factor solves the next step (SciPy stores the new one in
another variable), and a rejected step keeps the subproblem's ``lambda_lb`` for the next,
smaller radius. The arithmetic is not bitwise SciPy's: the Cholesky factorisation is the
unblocked upper one (LAPACK ``dpotrf`` calls the recursive ``dpotrf2``), norms are
``sqrt(sum x^2)`` (SciPy calls BLAS ``nrm2``) and the energy's sums run in another order, so
results agree to round-off where the minimum is isolated, and the path, hence the member of a
degenerate family of minima that is reached, agrees to round-off amplified by the path's
conditioning (``tests/test_single_cell.py`` compares both minimisers on a grid of points).
A non-finite gradient or Hessian (where SciPy's ``cho_solve`` would raise ``ValueError``) stops
the minimisation with status 3, SciPy's "linalg error". The polish's pseudo-inverse comes from
cyclic Jacobi rotations (:func:`_pinv_symmetric`) instead of numpy's SVD (numba's ``pinv``
took 13 of the ~25 s of a first compilation).

Measured against SciPy (``tests/test_single_cell.py``): 599 of 600 random starts took SciPy's
iterates to 1e-10 until the energy came within 1e-10 of its minimum (the other one started on
the mirror axis ``v2 = 0``, where round-off picks the side). Past that point both minimisers
take steps decided by round-off; in the orientation-degenerate valley of an anisotropic minimum
those steps (1e-5 to 1e-1 along the valley, at ``Delta e ~ 1e-17``) choose the member reached,
so that member is not reproducible by either minimiser beyond round-off.

Energy, gradient and Hessian in ``f = (F11, F12, F21, F22)`` (the formulas of
:meth:`vertexpulse.paper.single_cell.SingleCell._derivatives_F`; paper Eq. 1 for one cell with
``A = A_ref det F`` and ``P = sum_k |F e_k|``):

.. math::

    E = \\frac{K_A}{2} (A - A_0)^2 + \\frac{K_P}{2} (P - P_0)^2 + J P, \\qquad
    \\frac{\\partial E}{\\partial F_{ab}} = K_A (A - A_0) \\frac{\\partial A}{\\partial F_{ab}}
        + t_P \\sum_k u_{k,a} e_{k,b}, \\quad t_P = K_P (P - P_0) + J,

    \\frac{\\partial^2 |F e_k|}{\\partial F_{ab} \\partial F_{cd}}
        = \\frac{\\delta_{ac} - u_{k,a} u_{k,c}}{|F e_k|} e_{k,b} e_{k,d},
    \\qquad u_k = F e_k / |F e_k|,

all divided by ``E_hat = K_A A_ref^2 / 2``, ``e = (E - E(I)) / E_hat``. With
``B_{f k} = (basis_k)_f`` the problem's gradient is ``B^T g`` and its Hessian ``B^T H B``.

The functions are compiled on first use (:func:`compiled`) for one signature and cached on disk
(``cache=True``), as :mod:`vertexpulse.physics.kernels` does (first compilation 15-25 s of CPU
on the shared 2-core machine, a cached load 0.6 s); this module imports numba.

References
----------
Pérez-Verdugo, Reig, Cerda, Concha & Soto, arXiv:2106.00824, Eqs. (1) and (3).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit, types

__all__ = ["PARAMETERS", "compiled", "minimise_many", "affine_derivatives",
           "STATUS_MESSAGES"]

#: The per-problem parameters, in the order of :func:`minimise_many`'s ``prm`` columns.
PARAMETERS = ("A_ref", "K_A", "K_P", "J", "A0", "P0", "E_undeformed", "energy_scale")

#: ``status`` of :func:`minimise_many`: SciPy's ``warnflag`` meanings.
STATUS_MESSAGES = ("Optimization terminated successfully.",
                   "Maximum number of iterations has been exceeded.",
                   "A bad approximation caused failure to predict improvement.",
                   "A linalg error occurred, such as a non-psd Hessian.")

#: Compilation of the helpers (lazily, on the first call of :func:`compiled`'s function).
_jit = njit(cache=True, nogil=True, error_model="numpy")

_EPS = float(np.finfo(float).eps)
_UPDATE_COEFF = 0.01
_K_EASY = 0.1
_K_HARD = 0.2
_SUB_MAXITER = 25
_INITIAL_RADIUS = 1.0
_MAX_RADIUS = 1000.0
_ETA = 0.15


@_jit
def _pymax(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a`` (so a NaN ``b`` never wins)."""
    return b if b > a else a


@_jit
def _pymin(a, b):
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


@_jit
def affine_derivatives(x, base, basis, edges, prm, g, H):
    """``e``, gradient and Hessian of ``x -> e(base + sum_k x_k basis_k)``.

    Parameters
    ----------
    x : ndarray of shape (n,)
    base : ndarray of shape (2, 2)
    basis : ndarray of shape (n, 2, 2)
    edges : ndarray of shape (6, 2)
        Edge vectors ``e_k`` of the undeformed hexagon.
    prm : ndarray of shape (8,)
        :data:`PARAMETERS`.
    g : ndarray of shape (n,)
        Output: ``de/dx``.
    H : ndarray of shape (n, n)
        Output: ``d^2 e / dx dx``.

    Returns
    -------
    e : float
    """
    n = x.shape[0]
    A_ref, K_A, K_P, J, A0, P0, E0, scale = (prm[0], prm[1], prm[2], prm[3], prm[4], prm[5],
                                            prm[6], prm[7])
    F = np.empty((2, 2))
    for a in range(2):
        for b in range(2):
            s = base[a, b]
            for k in range(n):
                s += x[k] * basis[k, a, b]
            F[a, b] = s
    det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    A = A_ref * det
    dA = np.empty(4)
    dA[0] = A_ref * F[1, 1]
    dA[1] = -A_ref * F[1, 0]
    dA[2] = -A_ref * F[0, 1]
    dA[3] = A_ref * F[0, 0]
    dP = np.zeros(4)
    d2P = np.zeros((4, 4))
    P = 0.0
    for k in range(edges.shape[0]):
        e0, e1 = edges[k, 0], edges[k, 1]
        w0 = F[0, 0] * e0 + F[0, 1] * e1
        w1 = F[1, 0] * e0 + F[1, 1] * e1
        ln = math.sqrt(w0 * w0 + w1 * w1)
        P += ln
        u0, u1 = w0 / ln, w1 / ln
        dP[0] += u0 * e0
        dP[1] += u0 * e1
        dP[2] += u1 * e0
        dP[3] += u1 * e1
        m00 = (1.0 - u0 * u0) / ln
        m01 = -u0 * u1 / ln
        m11 = (1.0 - u1 * u1) / ln
        ee00, ee01, ee11 = e0 * e0, e0 * e1, e1 * e1
        # index (a, b) -> 2 a + b; d2P[(a,b),(c,d)] = sum_k M[a,c] e_b e_d
        d2P[0, 0] += m00 * ee00
        d2P[0, 1] += m00 * ee01
        d2P[1, 1] += m00 * ee11
        d2P[0, 2] += m01 * ee00
        d2P[0, 3] += m01 * ee01
        d2P[1, 2] += m01 * ee01
        d2P[1, 3] += m01 * ee11
        d2P[2, 2] += m11 * ee00
        d2P[2, 3] += m11 * ee01
        d2P[3, 3] += m11 * ee11
    for i in range(4):
        for jj in range(i):
            d2P[i, jj] = d2P[jj, i]
    tA = K_A * (A - A0)
    tP = K_P * (P - P0) + J
    gF = np.empty(4)
    for i in range(4):
        gF[i] = (tA * dA[i] + tP * dP[i]) / scale
    HF = np.empty((4, 4))
    for i in range(4):
        for jj in range(4):
            d2det = 0.0
            if i + jj == 3:                    # d^2 det / df df: (0,3), (3,0) +1; (1,2) -1
                d2det = 1.0 if (i == 0 or i == 3) else -1.0
            HF[i, jj] = (K_A * dA[i] * dA[jj] + tA * A_ref * d2det + K_P * dP[i] * dP[jj]
                         + tP * d2P[i, jj]) / scale
    for k in range(n):
        s = 0.0
        for f in range(4):
            s += basis[k, f // 2, f % 2] * gF[f]
        g[k] = s
    for k in range(n):
        for m in range(n):
            s = 0.0
            for f in range(4):
                bf = basis[k, f // 2, f % 2]
                if bf == 0.0:
                    continue
                t = 0.0
                for q in range(4):
                    t += HF[f, q] * basis[m, q // 2, q % 2]
                s += bf * t
            H[k, m] = s
    E = 0.5 * K_A * (A - A0) ** 2 + 0.5 * K_P * (P - P0) ** 2 + J * P
    return (E - E0) / scale


@_jit
def _norm(v):
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i] * v[i]
    return math.sqrt(s)


@_jit
def _cholesky_upper(A, U):
    """Upper Cholesky factor ``U^T U = A`` into ``U`` (lower triangle zero); returns LAPACK's
    ``info``: 0, or ``k`` (1-based) where the leading ``k x k`` minor is not positive definite
    (``U[:k-1, k-1]`` then holds the factor's column above the failing pivot)."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            U[i, j] = 0.0
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= U[k, j] * U[k, j]
        if not d > 0.0:
            U[j, j] = d
            return j + 1
        d = math.sqrt(d)
        U[j, j] = d
        for i in range(j + 1, n):
            s = A[j, i]
            for k in range(j):
                s -= U[k, j] * U[k, i]
            U[j, i] = s / d
    return 0


@_jit
def _solve_upper(U, b, m):
    """``x`` with ``U[:m, :m] x = b[:m]`` (back substitution), shape (m,)."""
    x = np.empty(m)
    for i in range(m - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, m):
            s -= U[i, k] * x[k]
        x[i] = s / U[i, i]
    return x


@_jit
def _solve_upper_t(U, b):
    """``x`` with ``U^T x = b`` (forward substitution)."""
    n = b.shape[0]
    x = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= U[k, i] * x[k]
        x[i] = s / U[i, i]
    return x


@_jit
def _smallest_singular(U):
    """SciPy's ``estimate_smallest_singular_value`` (Cline, Moler, Stewart & Wilkinson, SIAM J.
    Numer. Anal. 16, 368 (1979)): ``(s_min, z_min)``."""
    n = U.shape[0]
    p = np.zeros(n)
    w = np.empty(n)
    pp = np.empty(n)
    pm = np.empty(n)
    for k in range(n):
        wp = (1.0 - p[k]) / U[k, k]
        wm = (-1.0 - p[k]) / U[k, k]
        sp, sm = 0.0, 0.0
        for i in range(k + 1, n):
            pp[i] = p[i] + U[k, i] * wp
            pm[i] = p[i] + U[k, i] * wm
            sp += abs(pp[i])
            sm += abs(pm[i])
        if abs(wp) + sp >= abs(wm) + sm:
            w[k] = wp
            for i in range(k + 1, n):
                p[i] = pp[i]
        else:
            w[k] = wm
            for i in range(k + 1, n):
                p[i] = pm[i]
    v = _solve_upper(U, w, n)
    v_norm = _norm(v)
    return _norm(w) / v_norm, v / v_norm


@_jit
def _subproblem(H, g, g_mag, tr, state, p):
    """One ``IterativeSubproblem.solve(tr)``: the step into ``p``; returns ``hits_boundary``.

    ``state`` (7,): Gershgorin lower and upper bounds, ``|H|_inf``, ``|H|_F``,
    ``CLOSE_TO_ZERO``, the previous radius and the ``lambda_lb`` it left (the subproblem
    object's attributes)."""
    n = g.shape[0]
    g_lb, g_ub, h_inf, h_fro, close, prev_tr, prev_lb = (state[0], state[1], state[2], state[3],
                                                        state[4], state[5], state[6])
    # _initial_values
    lambda_ub = _pymax(0.0, g_mag / tr + _pymin(_pymin(-g_lb, h_fro), h_inf))
    dmin = H[0, 0]
    for i in range(1, n):
        dmin = _pymin(dmin, H[i, i])
    lambda_lb = _pymax(_pymax(0.0, -dmin), g_mag / tr - _pymin(_pymin(g_ub, h_fro), h_inf))
    if tr < prev_tr:
        lambda_lb = _pymax(prev_lb, lambda_lb)
    if lambda_lb == 0:
        lam = 0.0
    else:
        lam = _pymax(math.sqrt(lambda_lb * lambda_ub),
                     lambda_lb + _UPDATE_COEFF * (lambda_ub - lambda_lb))
    hits = True
    already = False
    Hl = np.empty((n, n))
    U = np.empty((n, n))
    C = np.empty((n, n))
    info = 0
    mg = -g
    niter = 0
    while niter < _SUB_MAXITER:
        if already:
            already = False
        else:
            for i in range(n):
                for j in range(n):
                    Hl[i, j] = H[i, j]
                Hl[i, i] += lam
            info = _cholesky_upper(Hl, U)
        niter += 1
        if info == 0 and g_mag > close:
            y = _solve_upper_t(U, mg)
            q = _solve_upper(U, y, n)
            for i in range(n):
                p[i] = q[i]
            p_norm = _norm(p)
            if p_norm <= tr and lam == 0:
                hits = False
                break
            w = _solve_upper_t(U, p)
            w_norm = _norm(w)
            delta_lambda = (p_norm / w_norm) ** 2 * (p_norm - tr) / tr
            lambda_new = lam + delta_lambda
            if p_norm < tr:                                  # inside the boundary
                s_min, z_min = _smallest_singular(U)
                a = 0.0
                b = 0.0
                c = 0.0
                for i in range(n):
                    a += z_min[i] * z_min[i]
                    b += p[i] * z_min[i]
                    c += p[i] * p[i]
                b = 2.0 * b
                c = c - tr ** 2
                sqrt_disc = math.sqrt(b * b - 4.0 * a * c)
                aux = b + math.copysign(sqrt_disc, b)
                ta = -aux / (2.0 * a)
                tb = -2.0 * c / aux
                if tb < ta:
                    ta, tb = tb, ta
                step_len = tb if abs(tb) < abs(ta) else ta
                quad = 0.0
                for i in range(n):
                    t = 0.0
                    for j in range(n):
                        t += Hl[i, j] * p[j]
                    quad += p[i] * t
                rel = (step_len ** 2 * s_min ** 2) / (quad + lam * tr ** 2)
                if rel <= _K_HARD:
                    for i in range(n):
                        p[i] += step_len * z_min[i]
                    break
                lambda_ub = lam
                lambda_lb = _pymax(lambda_lb, lam - s_min ** 2)
                for i in range(n):
                    for j in range(n):
                        Hl[i, j] = H[i, j]
                    Hl[i, i] += lambda_new
                info = _cholesky_upper(Hl, C)       # SciPy keeps U: the old factor solves next
                if info == 0:
                    lam = lambda_new
                    already = True
                else:
                    lambda_lb = _pymax(lambda_lb, lambda_new)
                    lam = _pymax(math.sqrt(abs(lambda_lb * lambda_ub)),
                                 lambda_lb + _UPDATE_COEFF * (lambda_ub - lambda_lb))
            else:                                            # outside the boundary
                rel = abs(p_norm - tr) / tr
                if rel <= _K_EASY:
                    break
                lambda_lb = lam
                lam = lambda_new
        elif info == 0 and g_mag <= close:
            if lam == 0:
                for i in range(n):
                    p[i] = 0.0
                hits = False
                break
            s_min, z_min = _smallest_singular(U)
            for i in range(n):
                p[i] = tr * z_min[i]
            if tr ** 2 * s_min ** 2 <= _K_HARD * lam * tr ** 2:
                break
            lambda_ub = lam
            lambda_lb = _pymax(lambda_lb, lam - s_min ** 2)
            lam = _pymax(math.sqrt(lambda_lb * lambda_ub),
                         lambda_lb + _UPDATE_COEFF * (lambda_ub - lambda_lb))
        else:                                                # not positive definite
            k = info
            delta = -Hl[k - 1, k - 1]
            for i in range(k - 1):
                delta += U[i, k - 1] ** 2
            v = np.zeros(n)
            v[k - 1] = 1.0
            if k != 1:
                rhs = np.empty(k - 1)
                for i in range(k - 1):
                    rhs[i] = -U[i, k - 1]
                vv = _solve_upper(U, rhs, k - 1)
                for i in range(k - 1):
                    v[i] = vv[i]
            v_norm = _norm(v)
            lambda_lb = _pymax(lambda_lb, lam + delta / v_norm ** 2)
            lam = _pymax(math.sqrt(abs(lambda_lb * lambda_ub)),
                         lambda_lb + _UPDATE_COEFF * (lambda_ub - lambda_lb))
    state[5] = tr
    state[6] = lambda_lb
    return hits


@_jit
def _new_subproblem(H, state):
    """The subproblem object's constructor: Gershgorin bounds and norms of ``H``."""
    n = H.shape[0]
    lb = math.inf
    ub = -math.inf
    h_inf = 0.0
    fro = 0.0
    for i in range(n):
        row = 0.0
        for j in range(n):
            row += abs(H[i, j])
            fro += H[i, j] * H[i, j]
        d = H[i, i]
        lb = min(lb, d + abs(d) - row)
        ub = max(ub, d - abs(d) + row)
        h_inf = max(h_inf, row)
    state[0] = lb
    state[1] = ub
    state[2] = h_inf
    state[3] = math.sqrt(fro)
    state[4] = n * _EPS * h_inf
    state[5] = -1.0
    state[6] = 0.0


@_jit
def _finite(g, H):
    n = g.shape[0]
    for i in range(n):
        if not math.isfinite(g[i]):
            return False
        for j in range(n):
            if not math.isfinite(H[i, j]):
                return False
    return True


@_jit
def _trust_exact(x, base, basis, edges, prm, gtol, maxiter, out):
    """SciPy's ``_minimize_trust_region`` with ``IterativeSubproblem`` from ``x`` (overwritten
    with the result); ``out`` (3,): final ``e``, status, iterations."""
    n = x.shape[0]
    g = np.empty(n)
    H = np.empty((n, n))
    gp = np.empty(n)
    Hp = np.empty((n, n))
    p = np.zeros(n)
    xp = np.empty(n)
    state = np.empty(7)
    f = affine_derivatives(x, base, basis, edges, prm, g, H)
    _new_subproblem(H, state)
    tr = _INITIAL_RADIUS
    g_mag = _norm(g)
    status = 0
    k = 0
    while g_mag >= gtol:
        if not _finite(g, H):
            status = 3
            break
        hits = _subproblem(H, g, g_mag, tr, state, p)
        predicted = f
        for i in range(n):
            t = 0.0
            for j in range(n):
                t += H[i, j] * p[j]
            predicted += g[i] * p[i] + 0.5 * p[i] * t
        for i in range(n):
            xp[i] = x[i] + p[i]
        fp = affine_derivatives(xp, base, basis, edges, prm, gp, Hp)
        actual_reduction = f - fp
        predicted_reduction = f - predicted
        if predicted_reduction <= 0:
            status = 2
            break
        rho = actual_reduction / predicted_reduction
        if rho < 0.25:
            tr *= 0.25
        elif rho > 0.75 and hits:
            tr = min(2 * tr, _MAX_RADIUS)
        if rho > _ETA:
            for i in range(n):
                x[i] = xp[i]
                g[i] = gp[i]
                for j in range(n):
                    H[i, j] = Hp[i, j]
            f = fp
            g_mag = _norm(g)
            _new_subproblem(H, state)
        k += 1
        if g_mag < gtol:
            status = 0
            break
        if k >= maxiter:
            status = 1
            break
    out[0] = f
    out[1] = status
    out[2] = k


@_jit
def _pinv_symmetric(H, rcond, out):
    """Pseudo-inverse of the symmetric ``H`` (n, n) into ``out``: cyclic Jacobi rotations
    (Golub & Van Loan, "Matrix computations", 4th ed., Sec. 8.5) give ``H = V diag(d) V^T``, and
    ``out = V diag(1/d) V^T`` over the ``|d| > rcond max |d|`` (numpy's ``pinv`` cut-off: the
    singular values of a symmetric matrix are ``|d|``)."""
    n = H.shape[0]
    A = H.copy()
    V = np.zeros((n, n))
    for i in range(n):
        V[i, i] = 1.0
    fro2 = 0.0
    for i in range(n):
        for j in range(n):
            fro2 += A[i, j] * A[i, j]
    for _ in range(60):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += A[i, j] * A[i, j]
        if not off > 1e-36 * fro2:
            break
        for p in range(n):
            for q in range(p + 1, n):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(n):                 # A <- A J (columns p, q)
                    akp, akq = A[k, p], A[k, q]
                    A[k, p] = c * akp - sn * akq
                    A[k, q] = sn * akp + c * akq
                for k in range(n):                 # A <- J^T A (rows p, q)
                    apk, aqk = A[p, k], A[q, k]
                    A[p, k] = c * apk - sn * aqk
                    A[q, k] = sn * apk + c * aqk
                A[p, q] = 0.0
                A[q, p] = 0.0
                for k in range(n):                 # V <- V J
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - sn * vkq
                    V[k, q] = sn * vkp + c * vkq
    dmax = 0.0
    for i in range(n):
        dmax = max(dmax, abs(A[i, i]))
    cutoff = rcond * dmax
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.0
    for k in range(n):
        d = A[k, k]
        if abs(d) > cutoff:
            for i in range(n):
                for j in range(n):
                    out[i, j] += V[i, k] * V[j, k] / d


@_jit
def _newton_polish(x, base, basis, edges, prm, steps, rcond):
    """:func:`vertexpulse.paper.single_cell._newton_polish`: Newton steps with the
    pseudo-inverse Hessian (:func:`_pinv_symmetric`; numpy's ``pinv`` there, the same to
    round-off) while they shrink ``|grad e|``; ``x`` is overwritten."""
    n = x.shape[0]
    g = np.empty(n)
    H = np.empty((n, n))
    gx = np.empty(n)
    Hx = np.empty((n, n))
    xn = np.empty(n)
    Hinv = np.empty((n, n))
    affine_derivatives(x, base, basis, edges, prm, g, H)
    gn = _norm(g)
    for _ in range(steps):
        if not math.isfinite(gn) or gn == 0.0:
            break
        if not _finite(g, H):
            break
        _pinv_symmetric(H, rcond, Hinv)
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += Hinv[i, j] * g[j]
            xn[i] = x[i] - s
        affine_derivatives(xn, base, basis, edges, prm, gx, Hx)
        gxn = _norm(gx)
        if not gxn < gn:
            break
        for i in range(n):
            x[i] = xn[i]
            g[i] = gx[i]
            for j in range(n):
                H[i, j] = Hx[i, j]
        gn = gxn


def minimise_many(x0, base, basis, edges, prm, gtol, maxiter, polish_steps, rcond, x, out):
    """Minimise ``N`` affine problems, each from its own start, one after another.

    Parameters
    ----------
    x0 : ndarray of shape (N, n)
        Starts.
    base : ndarray of shape (N, 2, 2)
    basis : ndarray of shape (N, n, 2, 2)
        ``F = base + sum_k x_k basis_k`` of each problem.
    edges : ndarray of shape (6, 2)
        Edge vectors of the undeformed hexagon.
    prm : ndarray of shape (N, 8)
        :data:`PARAMETERS` of each problem.
    gtol : float
        Trust-exact's gradient tolerance.
    maxiter : int
        Trust-exact's iterations.
    polish_steps : int
        Newton polish steps after trust-exact (0: none).
    rcond : float
        The polish's pseudo-inverse cut-off.
    x : ndarray of shape (N, n)
        Output: the minimisers (after the polish).
    out : ndarray of shape (N, 3)
        Output: trust-exact's final ``e`` (before the polish), status
        (:data:`STATUS_MESSAGES`) and iterations.
    """
    N = x0.shape[0]
    xi = np.empty(x0.shape[1])
    for r in range(N):
        for i in range(x0.shape[1]):
            xi[i] = x0[r, i]
        _trust_exact(xi, base[r], basis[r], edges, prm[r], gtol, maxiter, out[r])
        if polish_steps > 0:
            _newton_polish(xi, base[r], basis[r], edges, prm[r], polish_steps, rcond)
        for i in range(x0.shape[1]):
            x[r, i] = xi[i]


_IN1 = types.Array(types.float64, 1, "A", readonly=True)
_IN2 = types.Array(types.float64, 2, "A", readonly=True)
_IN3 = types.Array(types.float64, 3, "A", readonly=True)
_IN4 = types.Array(types.float64, 4, "A", readonly=True)
_OUT2 = types.Array(types.float64, 2, "A")

#: The signature of :func:`minimise_many` (inputs typed read-only, as in physics/kernels.py).
SIGNATURE = types.void(_IN2, _IN3, _IN4, _IN2, _IN2, types.float64, types.int64, types.int64,
                       types.float64, _OUT2, _OUT2)


@functools.cache
def compiled():
    """The numba-compiled :func:`minimise_many` (compiled on the first request in this process,
    or loaded from the disk cache)."""
    return njit(SIGNATURE, cache=True, nogil=True, boundscheck=False,
                error_model="numpy")(minimise_many)
