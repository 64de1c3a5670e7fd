"""Compiled (numba) kernels of the energy's hot path: one fused pass over the cells and their
corners that computes the geometry, the energy (paper Eq. 1) and its gradient.

:class:`~vertexpulse.physics.VertexEnergy` runs these by default (``kernels="numba"``, or
the environment variable ``VERTEXPULSE_KERNELS`` unset); its numpy path stays the reference the
tests compare against (``tests/test_kernels.py``) and the fallback where numba cannot run. This
module imports numba, so :mod:`vertexpulse.physics.energy` imports it only when the numba path
is selected: a process that runs ``VERTEXPULSE_KERNELS=numpy`` pays neither the import nor the
compilation. The functions are
compiled by :func:`compiled` when first asked for, for one signature each (input arrays typed
read-only, so that read-only and writable inputs share one machine code), and cached on disk
(``cache=True``, in ``__pycache__`` beside this file, or where that folder is not writable, a
read-only install, in numba's per-user cache folder), so a second process loads the machine
code instead of compiling it again. The module-level functions are the plain Python sources
(slow, but runnable for debugging).

What one kernel call does, cell by cell in corner order (the order of the per-corner arrays):

1. the corner positions ``p_i = r_{v(i)} + o_i`` (``o_i`` the corner's image offset in a periodic
   box, none on the plane or the sphere), carried from corner to corner so that each is computed
   once;
2. the geometry the space's numpy kernel computes (:func:`vertexpulse.space.polygon_geometry`,
   :func:`vertexpulse.space.sphere_geometry`), written into the same arrays (the fields of the
   :class:`~vertexpulse.space.PolygonGeometry` / :class:`~vertexpulse.space.SphereGeometry`);
3. ``A - A0``, ``P - P0``, the cell's energy terms, the corner gradient, and its scatter onto the
   vertices, in the same loop (the cell's corners are still in the L1 cache).

Besides: :func:`planar_hessian_values` and :func:`sphere_hessian_values` (the exact Hessian's
values cell by cell, what :meth:`~vertexpulse.physics.VertexEnergy.hessian_values` computes with
numpy), :func:`planar_hessian_vector` (the exact ``H v`` from a state's geometry, what
``VertexModel.jtimes`` computes with numpy) and :func:`edge_lengths` (straight-line edge lengths,
for the T1 events) and :func:`planar_extremes` (the smallest area and edge, for the health
checks).

The numbers are the numpy path's up to round-off, not to the bit (``tests/test_kernels.py``: all
within 5e-15 relative): lengths are ``sqrt(x^2 + y^2)`` where numpy's complex ``abs`` scales by
the larger component, and per-cell sums and the energy's dot products run in another order. A
test that asks for bitwise equality of a state that is an exact minimum under numpy (``A = A0``,
``P = P0`` to the bit, so no force at all) sees forces of order 1e-16 here.

Formulas (paper Eq. 1 and its derivative; the model note, "Geometry and shape")
-----------------------------------------------------------------------------------------------

.. math::

    E = \\sum_c \\Big[\\frac{K_{A,c}}{2} (A_c - A_{0c})^2 + \\frac{K_{P,c}}{2} (P_c - P_{0c})^2
        \\Big] + \\sum_i \\lambda_i l_i ,

    \\frac{\\partial E}{\\partial p_i} = K_{A,c} (A_c - A_{0c}) \\frac{\\partial A_c}{\\partial p_i}
        + t_{i-1} u_{i-1} - t_i u_i , \\qquad t_i = K_{P,c} (P_c - P_{0c}) + \\lambda_i ,

    \\frac{\\partial E}{\\partial r_v} = \\sum_{i : v(i) = v} \\frac{\\partial E}{\\partial p_i}

with ``e_i = p_{i+1} - p_i``, ``l_i = |e_i|``, ``u_i = e_i / l_i``, ``P_c = sum_i l_i``,
``dP_c/dp_i = u_{i-1} - u_i`` and ``lambda_i = J / n_i`` the line tension of corner ``i``'s edge
(``n_i`` cells share it: each edge counts once). When every corner has the same ``lambda`` the
edge term is ``t_c dP_c/dp_i`` with one tension per cell, as in the numpy path.

- Plane and periodic box (shoelace, with ``q_i = p_i - p_0`` relative to the cell's first
  corner so the area keeps its precision far from the origin):
  ``A = sum_i q_{i,x} dA/dx_i`` and ``dA/dp_i = 1/2 R(p_{i+1} - p_{i-1})``, ``R(x, y) = (y, -x)``.
- Sphere (fan area projected on the normal through the vertex centroid ``m = (1/k) sum p_i``,
  ``n = m / |m|``, ``rho = |m|``): ``S = 1/2 sum_i q_i x q_{i+1}``, ``A = n . S``,
  ``dA/dp_i = 1/2 (p_{i+1} - p_{i-1}) x n + (S - A n) / (rho k)``; perimeter of chords.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit, types

__all__ = ["compiled", "planar_energy_gradient", "sphere_energy_gradient",
           "planar_hessian_vector", "planar_hessian_values", "sphere_hessian_values",
           "edge_lengths", "planar_extremes", "sphere_dae_residual", "sphere_dae_jacobian",
           "sphere_drift", "place_positions"]

#: ``mode`` of the line tension: none, one value for every corner, one per corner
LAMBDA_NONE, LAMBDA_COMMON, LAMBDA_PER_CORNER = 0, 1, 2


@njit(inline="always", cache=True)
def _cell_terms(c, a, per, K_A, K_P, A0, P0, cells):
    """Cell ``c``'s area and perimeter ``a``, ``per`` and their residuals written into
    ``cells`` (4, C); returns its energy terms ``K_A (A - A0)^2``, ``K_P (P - P0)^2`` (without
    the 1/2) and the coefficients ``K_A (A - A0)`` of ``dA/dp`` and ``K_P (P - P0)`` of the edge
    tension."""
    da = a - A0[c]
    dp = per - P0[c]
    cells[0, c] = a
    cells[1, c] = per
    cells[2, c] = da
    cells[3, c] = dp
    ka = K_A[c]
    kp = K_P[c]
    return ka * (da * da), kp * (dp * dp), ka * da, kp * dp


@njit(inline="always", cache=True)
def _max_cell_size(cell_offsets):
    """The largest number of corners of a cell (the size of the per-cell work arrays)."""
    kmax = 0
    for c in range(len(cell_offsets) - 1):
        kmax = max(kmax, cell_offsets[c + 1] - cell_offsets[c])
    return kmax


@njit(inline="always", cache=True)
def _corner_position(r, cv, offsets, has_offsets, k):
    """Position ``r_{v(k)} + o_k`` of planar corner ``k`` (``o_k`` read only with offsets)."""
    v = cv[k]
    x = r[v, 0]
    y = r[v, 1]
    if has_offsets:
        x += offsets[k, 0]
        y += offsets[k, 1]
    return x, y


@njit(inline="always", cache=True)
def _rank_one_block(out, o, k0, k, dim, ka, kp, grad_area, grad_perimeter, ga, gp):
    """Write the rank-one terms ``K_A g_A g_A^T + K_P g_P g_P^T`` of a cell's ``(dim k, dim k)``
    Hessian block (corners ``k0 .. k0 + k - 1``) row-major at ``out[o:]``; ``ga``, ``gp`` are
    work arrays of at least ``dim k`` entries (the cell's gradients, flattened)."""
    m = dim * k
    for a in range(k):
        for d in range(dim):
            ga[dim * a + d] = grad_area[k0 + a, d]
            gp[dim * a + d] = grad_perimeter[k0 + a, d]
    for a in range(m):
        fa = ka * ga[a]
        fp = kp * gp[a]
        row = o + a * m
        for b in range(m):
            out[row + b] = fa * ga[b] + fp * gp[b]


def planar_energy_gradient(r, cv, offsets, has_offsets, cell_offsets, K_A, K_P, A0, P0,
                           lam, lam_c, mode, vec, length, cells, gradient):
    """Planar geometry, energy and gradient in one pass (plane and periodic box).

    Parameters
    ----------
    r : ndarray of shape (V, 2)
        Vertex positions.
    cv : ndarray of intp, shape (K,)
        Vertex of every corner; the corners of cell ``c`` are
        ``cell_offsets[c]:cell_offsets[c + 1]``, counter-clockwise.
    offsets : ndarray of shape (K, 2)
        Corner offsets (image shift times the box), read only when ``has_offsets``.
    has_offsets : bool
    cell_offsets : ndarray of intp, shape (C + 1,)
    K_A, K_P, A0, P0 : ndarray of shape (C,)
        Moduli and references per cell.
    lam : ndarray of shape (K,)
        Line tension per corner (read when ``mode == 2``).
    lam_c : float
        The common line tension (read when ``mode == 1``).
    mode : int
        :data:`LAMBDA_NONE`, :data:`LAMBDA_COMMON` or :data:`LAMBDA_PER_CORNER`.
    vec : ndarray of shape (5, K, 2)
        Written: per corner ``e_i``, ``u_i``, ``dA/dp_i``, ``dP/dp_i``, ``dE/dp_i``.
    length : ndarray of shape (K,)
        Written: ``l_i``.
    cells : ndarray of shape (4, C)
        Written: per cell ``A``, ``P``, ``A - A0``, ``P - P0``.
    gradient : ndarray of shape (V, 2)
        Written: ``dE/dr_v`` (summed over the vertex's corners in corner order).

    Returns
    -------
    float
        The energy (paper Eq. 1; module docstring).
    """
    edge, unit, grad_area, grad_perimeter, corner_gradient = vec[0], vec[1], vec[2], vec[3], \
        vec[4]
    gradient[:] = 0.0
    e2 = e_line = 0.0                   # sum of K (X - X0)^2 over both terms; sum lambda l
    for c in range(len(cell_offsets) - 1):
        k0, k1 = cell_offsets[c], cell_offsets[c + 1]
        x0, y0 = _corner_position(r, cv, offsets, has_offsets, k0)
        # pass 1: edges, lengths, units; dA/dp and dP/dp of every corner but the first
        xi, yi = x0, y0
        ex_prev = ey_prev = ux_prev = uy_prev = 0.0
        a = per = 0.0
        for i in range(k0, k1):
            if i + 1 < k1:
                vn = cv[i + 1]
                xn = r[vn, 0]
                yn = r[vn, 1]
                if has_offsets:
                    xn += offsets[i + 1, 0]
                    yn += offsets[i + 1, 1]
            else:
                xn = x0
                yn = y0
            ex = xn - xi
            ey = yn - yi
            le = math.sqrt(ex * ex + ey * ey)
            inv = 1.0 / le
            ux = ex * inv
            uy = ey * inv
            edge[i, 0] = ex
            edge[i, 1] = ey
            length[i] = le
            unit[i, 0] = ux
            unit[i, 1] = uy
            per += le
            if i > k0:
                gx = 0.5 * (ey_prev + ey)              # (1/2) R(e_{i-1} + e_i)
                gy = -0.5 * (ex_prev + ex)
                grad_area[i, 0] = gx
                grad_area[i, 1] = gy
                a += (xi - x0) * gx
                grad_perimeter[i, 0] = ux_prev - ux
                grad_perimeter[i, 1] = uy_prev - uy
            ex_prev = ex
            ey_prev = ey
            ux_prev = ux
            uy_prev = uy
            xi = xn
            yi = yn
        # the first corner: its previous edge is the cell's last
        grad_area[k0, 0] = 0.5 * (ey_prev + edge[k0, 1])
        grad_area[k0, 1] = -0.5 * (ex_prev + edge[k0, 0])
        grad_perimeter[k0, 0] = ux_prev - unit[k0, 0]
        grad_perimeter[k0, 1] = uy_prev - unit[k0, 1]
        ea, ep, sa, tc = _cell_terms(c, a, per, K_A, K_P, A0, P0, cells)
        e2 += ea + ep
        # pass 2: corner gradient, scattered to the vertices
        if mode == 2:
            kl = k1 - 1
            t_prev = tc + lam[kl]
            tux_prev = unit[kl, 0] * t_prev
            tuy_prev = unit[kl, 1] * t_prev
            for i in range(k0, k1):
                li = lam[i]
                e_line += li * length[i]
                t = tc + li
                tux = unit[i, 0] * t
                tuy = unit[i, 1] * t
                gx = (tux_prev - tux) + grad_area[i, 0] * sa
                gy = (tuy_prev - tuy) + grad_area[i, 1] * sa
                corner_gradient[i, 0] = gx
                corner_gradient[i, 1] = gy
                v = cv[i]
                gradient[v, 0] += gx
                gradient[v, 1] += gy
                tux_prev = tux
                tuy_prev = tuy
        else:
            if mode == 1:
                tc += lam_c
            for i in range(k0, k1):
                gx = grad_perimeter[i, 0] * tc + grad_area[i, 0] * sa
                gy = grad_perimeter[i, 1] * tc + grad_area[i, 1] * sa
                corner_gradient[i, 0] = gx
                corner_gradient[i, 1] = gy
                v = cv[i]
                gradient[v, 0] += gx
                gradient[v, 1] += gy
            if mode == 1:
                e_line += lam_c * per
    return 0.5 * e2 + e_line


def sphere_energy_gradient(r, cv, cell_offsets, K_A, K_P, A0, P0, lam, lam_c, mode,
                           vec, length, cells, cell_vec, gradient):
    """Sphere geometry, energy and gradient in one pass (3-D positions; module docstring).

    Parameters
    ----------
    r : ndarray of shape (V, 3)
        Vertex positions.
    cv : ndarray of intp, shape (K,)
    cell_offsets : ndarray of intp, shape (C + 1,)
    K_A, K_P, A0, P0 : ndarray of shape (C,)
    lam : ndarray of shape (K,)
    lam_c : float
    mode : int
        As in :func:`planar_energy_gradient`.
    vec : ndarray of shape (5, K, 3)
        Written: per corner ``e_i``, ``u_i``, ``dA/dp_i`` (exact: with the normal's dependence
        on the corners), ``dP/dp_i``, ``dE/dp_i``.
    length : ndarray of shape (K,)
        Written.
    cells : ndarray of shape (4, C)
        Written: ``A``, ``P``, ``A - A0``, ``P - P0``.
    cell_vec : ndarray of shape (3, C, 3)
        Written: ``n = m / |m|``, the vertex centroid ``m``, ``S``.
    gradient : ndarray of shape (V, 3)
        Written.

    Returns
    -------
    float
        The energy (paper Eq. 1).
    """
    edge, unit, grad_area, grad_perimeter, corner_gradient = vec[0], vec[1], vec[2], vec[3], \
        vec[4]
    normal, centroid, vector_area = cell_vec[0], cell_vec[1], cell_vec[2]
    gradient[:] = 0.0
    e2 = e_line = 0.0                   # sum of K (X - X0)^2 over both terms; sum lambda l
    for c in range(len(cell_offsets) - 1):
        k0, k1 = cell_offsets[c], cell_offsets[c + 1]
        v = cv[k0]
        x0, y0, z0 = r[v, 0], r[v, 1], r[v, 2]
        # pass 1: edges, lengths, units, perimeter, vector area, centroid
        xi, yi, zi = x0, y0, z0
        sx = sy = sz = mx = my = mz = per = 0.0
        for i in range(k0, k1):
            if i + 1 < k1:
                vn = cv[i + 1]
                xn = r[vn, 0]
                yn = r[vn, 1]
                zn = r[vn, 2]
            else:
                xn = x0
                yn = y0
                zn = z0
            ex = xn - xi
            ey = yn - yi
            ez = zn - zi
            le = math.sqrt(ex * ex + ey * ey + ez * ez)
            edge[i, 0] = ex
            edge[i, 1] = ey
            edge[i, 2] = ez
            inv = 1.0 / le
            length[i] = le
            unit[i, 0] = ex * inv
            unit[i, 1] = ey * inv
            unit[i, 2] = ez * inv
            per += le
            # q_i x q_{i+1}, q = p - p_0
            qx = xi - x0
            qy = yi - y0
            qz = zi - z0
            px = xn - x0
            py = yn - y0
            pz = zn - z0
            sx += qy * pz - qz * py
            sy += qz * px - qx * pz
            sz += qx * py - qy * px
            mx += xi
            my += yi
            mz += zi
            xi = xn
            yi = yn
            zi = zn
        k = k1 - k0
        sx *= 0.5
        sy *= 0.5
        sz *= 0.5
        mx /= k
        my /= k
        mz /= k
        rho = math.sqrt(mx * mx + my * my + mz * mz)
        nx = mx / rho
        ny = my / rho
        nz = mz / rho
        a = nx * sx + ny * sy + nz * sz
        f = 1.0 / (rho * k)
        nsx = (sx - a * nx) * f
        nsy = (sy - a * ny) * f
        nsz = (sz - a * nz) * f
        vector_area[c, 0] = sx
        vector_area[c, 1] = sy
        vector_area[c, 2] = sz
        centroid[c, 0] = mx
        centroid[c, 1] = my
        centroid[c, 2] = mz
        normal[c, 0] = nx
        normal[c, 1] = ny
        normal[c, 2] = nz
        ea, ep, sa, tc = _cell_terms(c, a, per, K_A, K_P, A0, P0, cells)
        e2 += ea + ep
        if mode == 1:
            tc += lam_c
            e_line += lam_c * per
        # pass 2: dA/dp, dP/dp, the corner gradient and its scatter
        kl = k1 - 1
        t_prev = tc + lam[kl] if mode == 2 else tc
        wx_prev = edge[kl, 0]
        wy_prev = edge[kl, 1]
        wz_prev = edge[kl, 2]
        ux_prev = unit[kl, 0]
        uy_prev = unit[kl, 1]
        uz_prev = unit[kl, 2]
        for i in range(k0, k1):
            ex = edge[i, 0]
            ey = edge[i, 1]
            ez = edge[i, 2]
            wx = wx_prev + ex                            # p_{i+1} - p_{i-1}
            wy = wy_prev + ey
            wz = wz_prev + ez
            gax = 0.5 * (wy * nz - wz * ny) + nsx
            gay = 0.5 * (wz * nx - wx * nz) + nsy
            gaz = 0.5 * (wx * ny - wy * nx) + nsz
            grad_area[i, 0] = gax
            grad_area[i, 1] = gay
            grad_area[i, 2] = gaz
            ux = unit[i, 0]
            uy = unit[i, 1]
            uz = unit[i, 2]
            grad_perimeter[i, 0] = ux_prev - ux
            grad_perimeter[i, 1] = uy_prev - uy
            grad_perimeter[i, 2] = uz_prev - uz
            if mode == 2:
                li = lam[i]
                e_line += li * length[i]
                t = tc + li
                gx = (ux_prev * t_prev - ux * t) + gax * sa
                gy = (uy_prev * t_prev - uy * t) + gay * sa
                gz = (uz_prev * t_prev - uz * t) + gaz * sa
                t_prev = t
            else:
                gx = (ux_prev - ux) * tc + gax * sa
                gy = (uy_prev - uy) * tc + gay * sa
                gz = (uz_prev - uz) * tc + gaz * sa
            corner_gradient[i, 0] = gx
            corner_gradient[i, 1] = gy
            corner_gradient[i, 2] = gz
            v = cv[i]
            gradient[v, 0] += gx
            gradient[v, 1] += gy
            gradient[v, 2] += gz
            wx_prev = ex
            wy_prev = ey
            wz_prev = ez
            ux_prev = ux
            uy_prev = uy
            uz_prev = uz
    return 0.5 * e2 + e_line


@njit(inline="always", cache=True)
def _edge_term(a, j, ddx, ddy, tc, lam, unit, length, md):
    """``md[a] = M_j dd`` with ``M_j = (tc + lambda_j) (I - u_j u_j^T) / l_j`` (corner ``j``'s
    edge, ``dd = d_j - d_{j+1}``)."""
    ux, uy = unit[j, 0], unit[j, 1]
    s = (tc + lam[j]) / length[j]
    ud = ux * ddx + uy * ddy
    md[a, 0] = s * (ddx - ux * ud)
    md[a, 1] = s * (ddy - uy * ud)


def planar_hessian_vector(v, cv, cell_offsets, K_A, K_P, lam, area_residual,
                          perimeter_residual, unit, length, grad_area, grad_perimeter, shift_A,
                          shift_P, out, dA, dP):
    """Exact Hessian-vector product ``H v`` of the planar energy, without the Hessian.

    Parameters
    ----------
    v : ndarray of shape (V, 2)
        A displacement of every vertex; corner ``i`` moves by ``d_i = v_{v(i)}``.
    cv : ndarray of intp, shape (K,)
    cell_offsets : ndarray of intp, shape (C + 1,)
    K_A, K_P : ndarray of shape (C,)
    lam : ndarray of shape (K,)
        Line tension per corner.
    area_residual, perimeter_residual : ndarray of shape (C,)
        ``A - A0`` and ``P - P0`` at the state (an :class:`~vertexpulse.physics.EnergyState`).
    unit, grad_area, grad_perimeter : ndarray of shape (K, 2)
    length : ndarray of shape (K,)
        The state's geometry.
    shift_A, shift_P : ndarray of shape (C,)
        Subtracted from ``dA_c``, ``dP_c`` in the rank-one terms (the model's directions of
        ``A0`` and ``P0`` when they are states; zeros for ``H v`` itself).
    out : ndarray of shape (V, 2)
        Written: ``H v`` (with the shifts: module Notes).
    dA, dP : ndarray of shape (C,)
        Written: ``dA_c = sum_i g_A,i . d_i`` and ``dP_c = sum_i g_P,i . d_i``.

    Returns
    -------
    ndarray of shape (V, 2)
        ``out``.

    Notes
    -----
    The derivative of the gradient (paper Eq. 1, module docstring) along ``d``, per corner:

    .. math::

        (H d)_i = K_A g_{A,i} (dA_c - s_{A,c}) + K_P g_{P,i} (dP_c - s_{P,c})
            + \\frac{K_A (A - A_0)}{2} R(d_{i+1} - d_{i-1})
            + M_i (d_i - d_{i+1}) + M_{i-1} (d_i - d_{i-1}),

    with ``M_i = t_i (I - u_i u_i^T) / l_i``, ``t_i = K_P (P - P_0) + lambda_i`` and
    ``R(x, y) = (y, -x)``, summed onto the vertices (what ``VertexModel.jtimes`` computes with
    numpy, and ``H`` of :meth:`~vertexpulse.physics.VertexEnergy.hessian` times ``v``).
    """
    out[:] = 0.0
    C = len(cell_offsets) - 1
    kmax = _max_cell_size(cell_offsets)
    d = np.empty((kmax, 2))
    md = np.empty((kmax, 2))
    for c in range(C):
        k0, k1 = cell_offsets[c], cell_offsets[c + 1]
        k = k1 - k0
        tc = K_P[c] * perimeter_residual[c]
        # the corners' displacements, dA, dP, and M_j (d_j - d_{j+1}) of the corner before
        sa = sp = 0.0
        for a in range(k):
            i = k0 + a
            vi = cv[i]
            dx, dy = v[vi, 0], v[vi, 1]
            d[a, 0], d[a, 1] = dx, dy
            sa += grad_area[i, 0] * dx + grad_area[i, 1] * dy
            sp += grad_perimeter[i, 0] * dx + grad_perimeter[i, 1] * dy
            if a > 0:
                _edge_term(a - 1, i - 1, d[a - 1, 0] - dx, d[a - 1, 1] - dy, tc, lam, unit,
                           length, md)
        _edge_term(k - 1, k1 - 1, d[k - 1, 0] - d[0, 0], d[k - 1, 1] - d[0, 1], tc, lam, unit,
                   length, md)
        dA[c], dP[c] = sa, sp
        ca = K_A[c] * (sa - shift_A[c])
        cp = K_P[c] * (sp - shift_P[c])
        h = 0.5 * K_A[c] * area_residual[c]
        # (H d)_i, scattered
        p = k - 1
        for a in range(k):
            i = k0 + a
            b = a + 1 if a + 1 < k else 0
            wx = d[b, 0] - d[p, 0]
            wy = d[b, 1] - d[p, 1]
            hx = ca * grad_area[i, 0] + cp * grad_perimeter[i, 0] + h * wy + md[a, 0] - md[p, 0]
            hy = ca * grad_area[i, 1] + cp * grad_perimeter[i, 1] - h * wx + md[a, 1] - md[p, 1]
            vi = cv[i]
            out[vi, 0] += hx
            out[vi, 1] += hy
            p = a
    return out


def planar_hessian_values(cells, starts, cell_offsets, K_A, K_P, lam, area_residual,
                          perimeter_residual, unit, length, grad_area, grad_perimeter, scale,
                          out):
    """Values of the exact planar Hessian, cell by cell, in the order of
    :meth:`~vertexpulse.physics.VertexEnergy.hessian_positions`.

    Parameters
    ----------
    cells : ndarray of intp, shape (C,)
        The cells in the order of their blocks.
    starts : ndarray of intp, shape (C,)
        Where each of those blocks starts in ``out``.
    cell_offsets : ndarray of intp, shape (C + 1,)
    K_A, K_P : ndarray of shape (C,)
    lam : ndarray of shape (K,)
        Line tension per corner.
    area_residual, perimeter_residual : ndarray of shape (C,)
    unit, grad_area, grad_perimeter : ndarray of shape (K, 2)
    length : ndarray of shape (K,)
        The state's geometry (an :class:`~vertexpulse.physics.EnergyState`).
    scale : float
        Factor applied to every value.
    out : ndarray of shape (M,)
        Written: the block of a cell of ``k`` corners is ``(2k, 2k)``, row-major,
        ``B[2 a + alpha, 2 b + beta]``.

    Returns
    -------
    ndarray of shape (M,)
        ``out``.

    Notes
    -----
    Per cell (paper Eq. 1; :meth:`~vertexpulse.physics.VertexEnergy.hessian_values`):

    .. math::

        H_c = K_A g_A g_A^T + K_P g_P g_P^T + K_A (A - A_0) \\nabla^2 A
              + \\sum_i t_i \\nabla^2 l_i ,

    with ``nabla^2 l_i`` equal to ``M_i = (I - u_i u_i^T) / l_i`` on the diagonal blocks of
    corners ``i``, ``i + 1`` and ``-M_i`` off the diagonal, and ``nabla^2 A`` the coupling
    ``B = 1/2 [[0, 1], [-1, 0]]`` at ``(i, i + 1)`` (``B^T`` at ``(i + 1, i)``).
    """
    kmax = _max_cell_size(cell_offsets)
    ga = np.empty(2 * kmax)
    gp = np.empty(2 * kmax)
    for n in range(len(cells)):
        c = cells[n]
        k0, k1 = cell_offsets[c], cell_offsets[c + 1]
        k = k1 - k0
        m = 2 * k
        o = starts[n]
        ka = K_A[c] * scale
        kp = K_P[c] * scale
        _rank_one_block(out, o, k0, k, 2, ka, kp, grad_area, grad_perimeter, ga, gp)
        # local terms of every edge (corner a to a + 1)
        h = 0.5 * K_A[c] * area_residual[c] * scale
        tc = K_P[c] * perimeter_residual[c]
        for a in range(k):
            i = k0 + a
            b = a + 1 if a + 1 < k else 0
            ux, uy = unit[i, 0], unit[i, 1]
            s = (tc + lam[i]) / length[i] * scale
            mxx = s * (1.0 - ux * ux)
            mxy = -s * ux * uy
            myy = s * (1.0 - uy * uy)
            aa = o + 2 * a * m + 2 * a                     # block (a, a)
            bb = o + 2 * b * m + 2 * b                     # block (b, b)
            ab = o + 2 * a * m + 2 * b                     # block (a, b): h B - M
            ba = o + 2 * b * m + 2 * a                     # block (b, a): h B^T - M
            for q in (aa, bb):
                out[q] += mxx
                out[q + 1] += mxy
                out[q + m] += mxy
                out[q + m + 1] += myy
            out[ab] -= mxx
            out[ab + 1] += h - mxy
            out[ab + m] += -h - mxy
            out[ab + m + 1] -= myy
            out[ba] -= mxx
            out[ba + 1] += -h - mxy
            out[ba + m] += h - mxy
            out[ba + m + 1] -= myy
    return out


def sphere_hessian_values(cells, starts, cell_offsets, K_A, K_P, lam, area_residual,
                          perimeter_residual, edge, unit, length, grad_area, grad_perimeter,
                          normal, centroid, vector_area, area, scale, out):
    """Values of the exact Hessian on the sphere, cell by cell, in the order of
    :meth:`~vertexpulse.physics.VertexEnergy.hessian_positions` (3-D corners).

    Parameters
    ----------
    cells : ndarray of intp, shape (C,)
        The cells in the order of their blocks.
    starts : ndarray of intp, shape (C,)
        Where each of those blocks starts in ``out``.
    cell_offsets : ndarray of intp, shape (C + 1,)
    K_A, K_P : ndarray of shape (C,)
    lam : ndarray of shape (K,)
        Line tension per corner.
    area_residual, perimeter_residual : ndarray of shape (C,)
    edge, unit, grad_area, grad_perimeter : ndarray of shape (K, 3)
    length : ndarray of shape (K,)
    normal, centroid, vector_area : ndarray of shape (C, 3)
    area : ndarray of shape (C,)
        The state's geometry (a :class:`~vertexpulse.space.SphereGeometry`).
    scale : float
        Factor applied to every value.
    out : ndarray of shape (M,)
        Written: the block of a cell of ``k`` corners is ``(3k, 3k)``, row-major,
        ``B[3 a + alpha, 3 b + beta]``.

    Returns
    -------
    ndarray of shape (M,)
        ``out``.

    Notes
    -----
    The terms of :func:`planar_hessian_values` in 3-D (paper Eq. 1), with the sphere's
    ``nabla^2 A`` (:mod:`vertexpulse.space.sphere`, module docstring): block ``(a, b)`` is

    .. math::

        \\nabla^2_{ab} A = \\frac{1}{k^2} H_n[S] + \\frac1k (N D_b + D_a^T N)
            + n \\cdot \\partial^2 S / \\partial p_a \\partial p_b ,

    ``H_n[S] = -(S n^T + n S^T + (S.n)(I - 3 n n^T)) / rho^2``, ``N = (I - n n^T) / rho``,
    ``D_i = -1/2 [w_i]_x`` with ``w_i = p_{i+1} - p_{i-1}``, and the last term ``-1/2 [n]_x``
    at ``(a, a + 1)``, ``+1/2 [n]_x`` at ``(a + 1, a)``. The same values as the numpy path
    (:meth:`~vertexpulse.space.Sphere.area_coupling` and
    :meth:`~vertexpulse.space.Sphere.add_area_curvature`), in one pass.
    """
    kmax = _max_cell_size(cell_offsets)
    ga = np.empty(3 * kmax)
    gp = np.empty(3 * kmax)
    nd = np.empty((kmax, 3, 3))
    hk = np.empty((3, 3))
    nmat = np.empty((3, 3))
    for n in range(len(cells)):
        c = cells[n]
        k0, k1 = cell_offsets[c], cell_offsets[c + 1]
        k = k1 - k0
        m = 3 * k
        o = starts[n]
        ka = K_A[c] * scale
        kp = K_P[c] * scale
        _rank_one_block(out, o, k0, k, 3, ka, kp, grad_area, grad_perimeter, ga, gp)
        coef = K_A[c] * area_residual[c] * scale
        n0, n1, n2 = normal[c, 0], normal[c, 1], normal[c, 2]
        # the normal's terms: Hk = coef H_n[S] / k^2 on every block, N D_b / k per corner
        rho2 = centroid[c, 0] ** 2 + centroid[c, 1] ** 2 + centroid[c, 2] ** 2
        f = coef / (k * k * rho2)
        g = coef / math.sqrt(rho2)
        sn = area[c]
        for i in range(3):
            ni = normal[c, i]
            for j in range(3):
                nij = ni * normal[c, j]
                eye = 1.0 if i == j else 0.0
                hk[i, j] = -f * (vector_area[c, i] * normal[c, j] + ni * vector_area[c, j]
                                 + sn * (eye - 3.0 * nij))
                nmat[i, j] = g * (eye - nij)
        for b in range(k):
            bp = b - 1 if b > 0 else k - 1
            w0 = edge[k0 + b, 0] + edge[k0 + bp, 0]
            w1 = edge[k0 + b, 1] + edge[k0 + bp, 1]
            w2 = edge[k0 + b, 2] + edge[k0 + bp, 2]
            for i in range(3):
                # (N [w]_x)[i, :] with [w]_x = [[0, -w2, w1], [w2, 0, -w0], [-w1, w0, 0]]
                x0 = nmat[i, 1] * w2 - nmat[i, 2] * w1
                x1 = -nmat[i, 0] * w2 + nmat[i, 2] * w0
                x2 = nmat[i, 0] * w1 - nmat[i, 1] * w0
                nd[b, i, 0] = -0.5 / k * x0
                nd[b, i, 1] = -0.5 / k * x1
                nd[b, i, 2] = -0.5 / k * x2
        for a in range(k):
            for b in range(k):
                q = o + 3 * a * m + 3 * b
                for i in range(3):
                    for j in range(3):
                        out[q + i * m + j] += hk[i, j] + nd[b, i, j] + nd[a, j, i]
        # local terms of every edge (corner a to a + 1): tension and the area coupling
        tc = K_P[c] * perimeter_residual[c]
        h = 0.5 * coef
        for a in range(k):
            i0 = k0 + a
            b = a + 1 if a + 1 < k else 0
            s = (tc + lam[i0]) / length[i0] * scale
            aa = o + 3 * a * m + 3 * a
            bb = o + 3 * b * m + 3 * b
            ab = o + 3 * a * m + 3 * b
            ba = o + 3 * b * m + 3 * a
            for i in range(3):
                for j in range(3):
                    mij = s * ((1.0 if i == j else 0.0) - unit[i0, i] * unit[i0, j])
                    out[aa + i * m + j] += mij
                    out[bb + i * m + j] += mij
                    out[ab + i * m + j] -= mij
                    out[ba + i * m + j] -= mij
            # -1/2 [n]_x = 1/2 [[0, n2, -n1], [-n2, 0, n0], [n1, -n0, 0]] at (a, b); its
            # transpose at (b, a)
            out[ab + 1] += h * n2
            out[ab + 2] -= h * n1
            out[ab + m] -= h * n2
            out[ab + m + 2] += h * n0
            out[ab + 2 * m] += h * n1
            out[ab + 2 * m + 1] -= h * n0
            out[ba + 1] -= h * n2
            out[ba + 2] += h * n1
            out[ba + m] += h * n2
            out[ba + m + 2] -= h * n0
            out[ba + 2 * m] -= h * n1
            out[ba + 2 * m + 1] += h * n0
    return out


def edge_lengths(r, a, b, offsets, has_offsets, out):
    """Straight-line lengths ``|r_b - r_a + o|`` of edges given by their end vertices.

    Parameters
    ----------
    r : ndarray of shape (V, dim)
        Vertex positions.
    a, b : ndarray of int, shape (E,)
        End vertices.
    offsets : ndarray of shape (E, dim)
        Offset of the second end's corner from the first's (image shifts; read only when
        ``has_offsets``).
    has_offsets : bool
    out : ndarray of shape (E,)
        Written and returned.

    Returns
    -------
    ndarray of shape (E,)
        Chords on the sphere, lengths through the image shift in a periodic box (what
        ``VertexModel.t1_edge_lengths`` computes).
    """
    dim = r.shape[1]
    for e in range(len(a)):
        s = 0.0
        for d in range(dim):
            x = r[b[e], d] - r[a[e], d]
            if has_offsets:
                x += offsets[e, d]
            s += x * x
        out[e] = math.sqrt(s)
    return out


def planar_extremes(r, cv, offsets, has_offsets, cell_offsets, out):
    """The smallest signed cell area and the shortest edge of a planar tissue, one pass.

    Parameters
    ----------
    r, cv, offsets, has_offsets, cell_offsets
        As in :func:`planar_energy_gradient`.
    out : ndarray of shape (5,)
        Written and returned: the smallest area, its cell, the shortest edge length, its corner
        (the edge from that corner to the next), and the mean ``|A|`` over the cells.

    Returns
    -------
    ndarray of shape (5,)

    Notes
    -----
    The shoelace area ``A = 1/2 sum_i q_i x q_{i+1}`` with ``q_i = p_i - p_0`` relative to the
    cell's first corner, and straight edge lengths: the numbers of
    :func:`vertexpulse.space.polygon_geometry` up to round-off (what the health check of
    ``VertexModel.check_state`` reads when it needs no message).
    """
    a_min = l_min = math.inf
    c_min = k_min = -1
    a_abs = 0.0
    n_cells = len(cell_offsets) - 1
    for c in range(n_cells):
        k0, k1 = cell_offsets[c], cell_offsets[c + 1]
        x0, y0 = _corner_position(r, cv, offsets, has_offsets, k0)
        qx = qy = 0.0
        a = 0.0
        for i in range(k0, k1):
            if i + 1 < k1:
                vn = cv[i + 1]
                nx = r[vn, 0] - x0
                ny = r[vn, 1] - y0
                if has_offsets:
                    nx += offsets[i + 1, 0]
                    ny += offsets[i + 1, 1]
            else:
                nx = ny = 0.0
            ex = nx - qx
            ey = ny - qy
            le = math.sqrt(ex * ex + ey * ey)
            if le < l_min:
                l_min = le
                k_min = i
            a += qx * ny - qy * nx
            qx = nx
            qy = ny
        a *= 0.5
        a_abs += abs(a)
        if a < a_min:
            a_min = a
            c_min = c
    out[0] = a_min
    out[1] = c_min
    out[2] = l_min
    out[3] = k_min
    out[4] = a_abs / max(n_cells, 1)
    return out


@njit(inline="always", cache=True)
def _pulse_sums(t, pulse_q, pulse_cell, pulse_par, x0, out):
    """``out[q, c] = sum C1 X0_c(0) s(t)`` over the pulses of quantity ``q`` on cell ``c`` that
    are on at ``t``, zero elsewhere (paper Eqs. 6-7; ``s`` of
    :func:`~vertexpulse.physics.pulse_shape`), summed in the pulses' order as
    ``numpy.bincount`` sums them."""
    out[:, :] = 0.0
    for j in range(len(pulse_q)):
        t0 = pulse_par[j, 0]
        duration = pulse_par[j, 1]
        tau = t - t0
        if not (tau >= 0.0 and tau <= duration):
            continue
        d1 = pulse_par[j, 2] * duration
        d2 = duration - d1
        if tau < d1:
            s = -math.sin(math.pi * tau / d1)
        else:
            s = (d1 / d2) * math.sin(math.pi * (tau - d1) / d2)
        q, c = pulse_q[j], pulse_cell[j]
        out[q, c] += pulse_par[j, 3] * x0[q, c] * s
    return out


def sphere_dae_residual(t, Y, Yp, gradient, free, blocks, area_residual, perimeter_residual,
                        rates, x0, pulse_q, pulse_cell, pulse_par, pulses, gamma, radius2, out):
    """IDA's residual ``F(t, Y, Y')`` of the tissue on the sphere, from the energy's gradient:
    forces, multipliers, constraint rows and the ``A0``/``P0`` rates in one pass.

    Parameters
    ----------
    t : float
    Y, Yp : ndarray of shape (N,)
        The DAE unknowns ``(r_free, A0, P0, lambda)`` and their derivatives.
    gradient : ndarray of shape (V, 3)
        ``dE/dr_v`` at the positions of ``Y`` (:func:`sphere_energy_gradient`).
    free : ndarray of intp, shape (Vf,)
        The free vertices, in the order of their rows in ``Y``.
    blocks : ndarray of int64, shape (3,)
        Where the ``A0``, ``P0`` and multiplier blocks start in ``Y`` (-1: ``A0`` or ``P0`` is
        not a state).
    area_residual, perimeter_residual : ndarray of shape (C,)
        ``A - A0`` and ``P - P0`` (:func:`sphere_energy_gradient`).
    rates : ndarray of shape (2, 3)
        Per quantity (``A0``, ``P0``): ``nu``, ``m`` (both 0 where the activity is off) and
        whether its pulse rates are added (1.0 or 0.0).
    x0 : ndarray of shape (2, C)
        ``A0(0)`` and ``P0(0)``.
    pulse_q, pulse_cell : ndarray of int64, shape (n_p,)
        Quantity (0: ``A0``, 1: ``P0``) and cell of every pulse; with ``n_p = 0`` the pulse
        rates are read from ``pulses`` as given.
    pulse_par : ndarray of shape (n_p, 4)
        ``t0``, ``dT``, ``phi``, ``C1`` of every pulse (:class:`~vertexpulse.physics.Pulse`).
    pulses : ndarray of shape (2, C)
        The pulse rates ``f_q(t)`` of every cell: written from the pulses when ``n_p > 0``,
        else read.
    gamma : float
        Baumgarte rate.
    radius2 : float
        ``R^2``.
    out : ndarray of shape (N,)
        Written: ``F``.

    Returns
    -------
    ndarray of shape (N,)
        ``out``.

    Notes
    -----
    :meth:`~vertexpulse.model.constraint.SphereConstraint.residual` on the rates of
    :class:`~vertexpulse.model.VertexModel` (model note "Sphere"; paper Eq. 2 with the
    spherical constraint, Eqs. 4-7), in the same floating-point operations and order (the
    three-term dot products as ``numpy.einsum`` sums them, ``(x + z) + y``), so the numbers
    are the numpy path's bit for bit where numpy sums so: with ``f_i = -dE/dr_i``,

    .. math::

        F_{r_i} = r_i' - (f_i + \\lambda_i r_i), \\qquad
        F_{\\lambda_i} = r_i \\cdot (f_i + \\lambda_i r_i)
            + \\tfrac{\\gamma}{2} (|r_i|^2 - R^2),\\\\
        F_{X_{0c}} = X_{0c}' - \\big(\\nu (X_c - X_{0c}) + f_{X,c}(t) + m X_{0c}(0)\\big),

    with the pulse rate ``f_{X,c}(t) = X_{0c}(0) sum C1 s(t)`` over the cell's pulses and ``s``
    the two sine half-cycles of :func:`~vertexpulse.physics.pulse_shape` (paper Eqs. 6-7).
    """
    nf = len(free)
    mult = blocks[2]
    for j in range(nf):
        v = free[j]
        o = 3 * j
        rx, ry, rz = Y[o], Y[o + 1], Y[o + 2]
        lam = Y[mult + j]
        fx = -gradient[v, 0] + lam * rx
        fy = -gradient[v, 1] + lam * ry
        fz = -gradient[v, 2] + lam * rz
        # the dot products summed as numpy.einsum sums three terms: (x + z) + y
        rr = (rx * rx + rz * rz) + ry * ry
        out[mult + j] = ((rx * fx + rz * fz) + ry * fy) + 0.5 * gamma * (rr - radius2)
        out[o] = Yp[o] - fx
        out[o + 1] = Yp[o + 1] - fy
        out[o + 2] = Yp[o + 2] - fz
    if len(pulse_q):
        _pulse_sums(t, pulse_q, pulse_cell, pulse_par, x0, pulses)
    C = len(area_residual)
    for q in range(2):
        start = blocks[q]
        if start < 0:
            continue
        residual = area_residual if q == 0 else perimeter_residual
        nu, m, with_pulses = rates[q, 0], rates[q, 1], rates[q, 2]
        for c in range(C):
            rate = residual[c] * nu
            if with_pulses != 0.0:
                rate += pulses[q, c]
            if m != 0.0:
                rate += m * x0[q, c]
            out[start + c] = Yp[start + c] - rate
    return out


def sphere_dae_jacobian(Y, n_h, corner_cell, K_A, K_P, grad_area, grad_perimeter, gradient,
                        free, blocks, nu, n_ode, cj, gamma, lam_src, target, jf, out):
    """IDA's iteration matrix ``dF/dY + c_j dF/dY'`` of the tissue on the sphere, summed into
    its CSC data or straight into a dense matrix.

    Parameters
    ----------
    Y : ndarray of shape (N,)
    n_h : int
        Number of the energy Hessian's contributions, the first entries of ``jf``.
    corner_cell : ndarray of intp, shape (K,)
    K_A, K_P : ndarray of shape (C,)
    grad_area, grad_perimeter : ndarray of shape (K, 3)
        ``dA/dp``, ``dP/dp`` per corner at the positions of ``Y``.
    gradient : ndarray of shape (V, 3)
        ``dE/dr_v``.
    free : ndarray of intp, shape (Vf,)
    blocks : ndarray of int64, shape (3,)
        As in :func:`sphere_dae_residual`.
    nu : ndarray of shape (2,)
        ``nu_A``, ``nu_P`` where the activity is on, else 0.
    n_ode : int
        ``n``, the ODE unknowns (all but the multipliers).
    cj : float
        IDA's ``c_j``.
    gamma : float
    lam_src : ndarray of intp, shape (M_f,)
        For every contribution of the flow's Jacobian, the position row it scales in
        ``F_lambda`` (:meth:`~vertexpulse.model.constraint.SphereConstraint.residual_assembler`).
    target : ndarray of intp, shape (M,)
        Where every contribution is summed in ``out`` (a CSC slot, or a flat row-major position
        of the dense matrix; -1: dropped), in the order of
        :meth:`~vertexpulse.model.constraint.SphereConstraint.residual_assembler`.
    jf : ndarray of shape (M_f,)
        The flow's Jacobian contributions ``J_f``: on entry its first ``n_h`` entries hold
        ``-H`` (:func:`sphere_hessian_values` with ``scale = -1``); the ``A0``/``P0`` blocks
        after them are written here.
    out : ndarray
        Flat: every target is set to zero, then the contributions are summed in their order
        (entries that no contribution targets are left alone).

    Returns
    -------
    ndarray
        ``out``.

    Notes
    -----
    :meth:`~vertexpulse.model.constraint.SphereConstraint.residual_jacobian_values` of the
    Jacobian contributions of :meth:`~vertexpulse.model.VertexModel.jacobian_values`, summed as
    :class:`~vertexpulse.physics.sparse.CSCAssembler` sums them (each slot from zero, in the
    order of the contributions), so the numbers are those of the numpy assembly bit for bit.
    ``J_f``: ``-H``; ``d rdot/dX0_c = K_X dX_c/dr``; ``d X0dot_c/dr = nu dX_c/dr``;
    ``d X0dot_c/dX0_c = -nu`` (paper Eqs. 1, 4-7). Then ``dF/dy = c_j I - J_f - lambda_i I``
    (positions), ``dF_r_i/dlambda_i = -r_i``, ``dF_lambda_i/dy = r_i^T J_f[i, :] + (f_i +
    (2 lambda_i + gamma) r_i)^T`` on ``r_i`` and ``dF_lambda_i/dlambda_i = |r_i|^2``
    (model note "Sphere").
    """
    K = len(corner_cell)
    C = len(K_A)
    o = n_h
    for q in range(2):
        if blocks[q] < 0:
            continue
        kq = K_A if q == 0 else K_P
        g = grad_area if q == 0 else grad_perimeter
        for i in range(K):
            kc = kq[corner_cell[i]]
            for d in range(3):
                jf[o + 3 * i + d] = kc * g[i, d]
        o += 3 * K
        an = nu[q]
        for i in range(K):
            for d in range(3):
                jf[o + 3 * i + d] = an * g[i, d]
        o += 3 * K
        for c in range(C):
            jf[o + c] = -an
        o += C
    m_f = len(jf)
    for j in range(len(target)):
        k = target[j]
        if k >= 0:
            out[k] = 0.0
    nf = len(free)
    mult = blocks[2]
    # -J_f
    for i in range(m_f):
        k = target[i]
        if k >= 0:
            out[k] += -jf[i]
    o = m_f
    # c_j I, minus lambda on the positions
    for i in range(n_ode):
        k = target[o + i]
        if k >= 0:
            if i < 3 * nf:
                out[k] += cj - Y[mult + i // 3]
            else:
                out[k] += cj
    o += n_ode
    # dF_r / dlambda = -r
    for i in range(3 * nf):
        k = target[o + i]
        if k >= 0:
            out[k] += -Y[i]
    o += 3 * nf
    # r_i^T J_f[i, :]
    for i in range(m_f):
        k = target[o + i]
        if k >= 0:
            out[k] += Y[lam_src[i]] * jf[i]
    o += m_f
    # dF_lambda_i / dr_i = f_i + (2 lambda_i + gamma) r_i
    for j in range(nf):
        v = free[j]
        s = 2.0 * Y[mult + j] + gamma
        for d in range(3):
            k = target[o + 3 * j + d]
            if k >= 0:
                out[k] += -gradient[v, d] + s * Y[3 * j + d]
    o += 3 * nf
    # dF_lambda_i / dlambda_i = |r_i|^2
    for j in range(nf):
        k = target[o + j]
        if k >= 0:
            rx, ry, rz = Y[3 * j], Y[3 * j + 1], Y[3 * j + 2]
            out[k] += (rx * rx + rz * rz) + ry * ry         # as numpy.einsum sums them
    return out


def sphere_drift(y, n_free, radius):
    """The largest relative distance off the sphere, ``max_i | |r_i| - R | / R``, of the first
    ``n_free`` vertices of a state ``y`` (their positions, ``3 n_free`` coordinates, first).

    Parameters
    ----------
    y : ndarray of shape (N,)
    n_free : int
    radius : float
        ``R``.

    Returns
    -------
    float
        0 without vertices. What
        :meth:`~vertexpulse.model.constraint.SphereConstraint.drift` computes, bit for bit
        (``|r_i|^2`` summed as ``numpy.einsum`` sums three terms, ``(x + z) + y``).
    """
    if n_free == 0:
        return 0.0
    worst = 0.0
    for j in range(n_free):
        x, yy, z = y[3 * j], y[3 * j + 1], y[3 * j + 2]
        d = abs(math.sqrt((x * x + z * z) + yy * yy) - radius)
        if d > worst or j == 0:
            worst = d
    return worst / radius


def place_positions(y, free, prescribed_positions, prescribed, r):
    """All vertex positions from a state: the free vertices' rows from ``y`` and the
    prescribed vertices' rows from their positions at the time.

    Parameters
    ----------
    y : ndarray of shape (N,)
        A state (or DAE unknowns) whose first ``dim Vf`` entries are the free vertices'
        coordinates, vertex-major.
    free : ndarray of intp, shape (Vf,)
    prescribed_positions : ndarray of shape (Vp, dim)
    prescribed : ndarray of intp, shape (Vp,)
    r : ndarray of shape (V, dim)
        Written: ``r[free[j]] = y[dim j : dim (j + 1)]``, ``r[prescribed[j]] =
        prescribed_positions[j]`` (what ``VertexModel.positions`` assembles with numpy).

    Returns
    -------
    ndarray of shape (V, dim)
        ``r``.
    """
    dim = r.shape[1]
    for j in range(len(free)):
        v = free[j]
        for d in range(dim):
            r[v, d] = y[dim * j + d]
    for j in range(len(prescribed)):
        v = prescribed[j]
        for d in range(dim):
            r[v, d] = prescribed_positions[j, d]
    return r


def _array(ndim: int, dtype=types.float64, readonly: bool = False):
    return types.Array(dtype, ndim, "C", readonly=readonly)


_IN1, _IN2, _IDX = _array(1, readonly=True), _array(2, readonly=True), \
    _array(1, types.intp, readonly=True)
_OUT1, _OUT2, _OUT3 = _array(1), _array(2), _array(3)
_I64 = _array(1, types.int64, readonly=True)

#: The one signature each kernel is compiled for.
SIGNATURES = {
    "planar_energy_gradient": types.float64(
        _IN2, _IDX, _IN2, types.boolean, _IDX, _IN1, _IN1, _IN1, _IN1, _IN1, types.float64,
        types.int64, _OUT3, _OUT1, _OUT2, _OUT2),
    "sphere_energy_gradient": types.float64(
        _IN2, _IDX, _IDX, _IN1, _IN1, _IN1, _IN1, _IN1, types.float64, types.int64, _OUT3,
        _OUT1, _OUT2, _OUT3, _OUT2),
    "planar_hessian_vector": _OUT2(
        _IN2, _IDX, _IDX, _IN1, _IN1, _IN1, _IN1, _IN1, _IN2, _IN1, _IN2, _IN2, _IN1, _IN1, _OUT2,
        _OUT1, _OUT1),
    "planar_hessian_values": _OUT1(
        _IDX, _IDX, _IDX, _IN1, _IN1, _IN1, _IN1, _IN1, _IN2, _IN1, _IN2, _IN2, types.float64,
        _OUT1),
    "sphere_hessian_values": _OUT1(
        _IDX, _IDX, _IDX, _IN1, _IN1, _IN1, _IN1, _IN1, _IN2, _IN2, _IN1, _IN2, _IN2, _IN2,
        _IN2, _IN2, _IN1, types.float64, _OUT1),
    "edge_lengths": _OUT1(_IN2, _IDX, _IDX, _IN2, types.boolean, _OUT1),
    "planar_extremes": _OUT1(_IN2, _IDX, _IN2, types.boolean, _IDX, _OUT1),
    "sphere_drift": types.float64(_IN1, types.int64, types.float64),
    "place_positions": _OUT2(_IN1, _IDX, _IN2, _IDX, _OUT2),
    "sphere_dae_residual": _OUT1(
        types.float64, _IN1, _IN1, _IN2, _IDX, _I64, _IN1, _IN1, _IN2, _IN2, _I64, _I64, _IN2,
        _OUT2, types.float64, types.float64, _OUT1),
    "sphere_dae_jacobian": _OUT1(
        _IN1, types.int64, _IDX, _IN1, _IN1, _IN2, _IN2, _IN2, _IDX, _I64, _IN1, types.int64,
        types.float64, types.float64, _IDX, _IDX, _OUT1, _OUT1),
}


@functools.cache
def compiled(name: str):
    """The numba-compiled kernel ``name`` (one of :data:`SIGNATURES`), compiled on the first
    request in this process, or loaded from the on-disk cache when an earlier process compiled
    the same source."""
    return njit(SIGNATURES[name], cache=True, nogil=True, boundscheck=False)(globals()[name])
