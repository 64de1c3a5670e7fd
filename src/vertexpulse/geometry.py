"""Planar polygon geometry of cells, with exact derivatives.

All functions take *corner positions* ``p`` of shape (K, 2) (see :mod:`vertexpulse.space`) and the
:class:`~vertexpulse.tissue.Topology`; they never ask which space the tissue lives in. Per-cell
sums are contiguous reductions over each cell's corners. Coordinates are taken relative to each
cell's first corner, so results do not lose precision far from the origin and are exactly
invariant under a box-vector shift of the whole cell.

Notation: for corner ``i`` of a cell, ``e_i = p_{i+1} - p_i`` is the edge to the next corner,
``l_i = |e_i|`` its length and ``u_i = e_i / l_i`` its direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tissue import Topology

__all__ = [
    "PolygonGeometry", "polygon_geometry", "cell_areas", "cell_perimeters", "cell_centroids",
    "centroid_jacobian", "second_moments", "vertex_centroids", "edge_vectors",
]


def _cell_sum(x: np.ndarray, topo: Topology) -> np.ndarray:
    """Sum per-corner values over each cell, (K, ...) -> (C, ...)."""
    return np.add.reduceat(x, topo.cell_offsets[:-1], axis=0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def edge_vectors(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Edge vectors ``e_i = p_{next(i)} - p_i``, shape (K, 2)."""
    return p[topo.corner_next] - p


@dataclass(frozen=True, eq=False)
class PolygonGeometry:
    """Areas, perimeters and their first derivatives at one configuration.

    Attributes
    ----------
    edge : ndarray of shape (K, 2)
        Edge vector from each corner to the next.
    length : ndarray of shape (K,)
        Edge lengths ``l_i``.
    unit : ndarray of shape (K, 2)
        Unit edge vectors ``u_i``.
    area : ndarray of shape (C,)
        Signed shoelace areas, positive for counter-clockwise cells.
    perimeter : ndarray of shape (C,)
    grad_area : ndarray of shape (K, 2)
        ``dA_c / dp_i`` for the cell ``c`` of corner ``i``.
    grad_perimeter : ndarray of shape (K, 2)
        ``dP_c / dp_i``.
    """

    edge: np.ndarray
    length: np.ndarray
    unit: np.ndarray
    area: np.ndarray
    perimeter: np.ndarray
    grad_area: np.ndarray
    grad_perimeter: np.ndarray


def polygon_geometry(p: np.ndarray, topo: Topology) -> PolygonGeometry:
    """Areas, perimeters and their gradients.

    Parameters
    ----------
    p : ndarray of shape (K, 2)
        Corner positions.
    topo : Topology

    Returns
    -------
    PolygonGeometry

    Notes
    -----
    Shoelace area (paper Sec. II; model note "Geometry and shape"), with ``q_i = p_i - p_0``:

    .. math:: A = \\tfrac12 \\sum_i q_i \\times q_{i+1}, \\qquad
              \\partial A / \\partial p_i = \\tfrac12 \\, R(p_{i+1} - p_{i-1}),

    where ``R(x, y) = (y, -x)``. Perimeter ``P = sum_i l_i`` with
    ``dP/dp_i = u_{i-1} - u_i``.
    """
    nxt, prv = topo.corner_next, topo.corner_prev
    e = p[nxt] - p
    length = np.hypot(e[:, 0], e[:, 1])
    unit = e / length[:, None]
    q = p - p[topo.corner_first]
    area = 0.5 * _cell_sum(_cross(q, q[nxt]), topo)
    perim = _cell_sum(length, topo)
    w = e + e[prv]                       # p_{i+1} - p_{i-1}
    grad_a = 0.5 * np.stack([w[:, 1], -w[:, 0]], axis=1)
    grad_p = unit[prv] - unit
    return PolygonGeometry(e, length, unit, area, perim, grad_a, grad_p)


def cell_areas(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Signed shoelace areas, shape (C,) (positive counter-clockwise)."""
    q = p - p[topo.corner_first]
    return 0.5 * _cell_sum(_cross(q, q[topo.corner_next]), topo)


def cell_perimeters(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Perimeters ``sum_i l_i``, shape (C,)."""
    e = p[topo.corner_next] - p
    return _cell_sum(np.hypot(e[:, 0], e[:, 1]), topo)


def vertex_centroids(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Mean of each cell's corner positions, shape (C, 2); derivative ``I / k_c`` per corner."""
    return _cell_sum(p, topo) / topo.cell_sizes[:, None]


def _centroid_parts(p, topo):
    nxt = topo.corner_next
    p0 = p[topo.cell_offsets[:-1]]
    q = p - p0[topo.corner_cell]
    cr = _cross(q, q[nxt])
    area = 0.5 * _cell_sum(cr, topo)
    s = _cell_sum((q + q[nxt]) * cr[:, None], topo)
    return p0, q, cr, area, s


def cell_centroids(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Area-weighted centroids (centres of mass of the polygons), shape (C, 2).

    Notes
    -----
    .. math:: c = p_0 + \\frac{1}{6A} \\sum_i (q_i + q_{i+1}) (q_i \\times q_{i+1}).
    """
    p0, _, _, area, s = _centroid_parts(p, topo)
    return p0 + s / (6.0 * area[:, None])


def centroid_jacobian(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Exact derivative of each cell's area centroid with respect to its corners.

    Returns
    -------
    ndarray of shape (K, 2, 2)
        ``J[i, a, b] = d c_{cell(i), a} / d p_{i, b}``.

    Notes
    -----
    With ``S = sum_i (q_i + q_{i+1}) (q_i x q_{i+1})`` and ``c = S / 6A`` (the formula is
    translation covariant, so it can be differentiated in the shifted frame ``q``):
    ``dS/dq_j = (x_j + x_{j-1}) I + (q_j + q_{j+1}) R(q_{j+1})^T - (q_{j-1} + q_j) R(q_{j-1})^T``
    with ``x_j = q_j x q_{j+1}`` and ``R(x, y) = (y, -x)``;
    ``dc/dq_j = dS/dq_j / 6A - S (dA/dq_j)^T / 6A^2``.
    """
    nxt, prv = topo.corner_next, topo.corner_prev
    _, q, cr, area, s = _centroid_parts(p, topo)
    rot = lambda v: np.stack([v[:, 1], -v[:, 0]], axis=1)  # noqa: E731
    ds = ((cr + cr[prv])[:, None, None] * np.eye(2)
          + np.einsum("ka,kb->kab", q + q[nxt], rot(q[nxt]))
          - np.einsum("ka,kb->kab", q[prv] + q, rot(q[prv])))
    w = q[nxt] - q[prv]
    grad_a = 0.5 * rot(w)
    cell = topo.corner_cell
    a6 = 6.0 * area[cell]
    return ds / a6[:, None, None] - np.einsum("ka,kb->kab", s[cell], grad_a) / (a6 * area[cell])[
        :, None, None]


def second_moments(p: np.ndarray, topo: Topology) -> tuple[np.ndarray, np.ndarray]:
    """Second moments of area of each polygon about its centroid.

    Returns
    -------
    moments : ndarray of shape (C, 2, 2)
        ``M = \\int (x - c)(x - c)^T dA`` over the polygon.
    area : ndarray of shape (C,)

    Notes
    -----
    Green's theorem over each edge (standard polygon moment formulas), in the frame of the cell's
    first corner, then the parallel-axis shift to the centroid.
    """
    p0, q, cr, area, s = _centroid_parts(p, topo)
    nxt = topo.corner_next
    x0, y0 = q[:, 0], q[:, 1]
    x1, y1 = q[nxt, 0], q[nxt, 1]
    ixx = _cell_sum(cr * (x0 * x0 + x0 * x1 + x1 * x1), topo) / 12.0
    iyy = _cell_sum(cr * (y0 * y0 + y0 * y1 + y1 * y1), topo) / 12.0
    ixy = _cell_sum(cr * (x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0), topo) / 24.0
    c = s / (6.0 * area[:, None])
    m = np.empty((topo.n_cells, 2, 2))
    m[:, 0, 0] = ixx - area * c[:, 0] ** 2
    m[:, 1, 1] = iyy - area * c[:, 1] ** 2
    m[:, 0, 1] = m[:, 1, 0] = ixy - area * c[:, 0] * c[:, 1]
    return m, area
