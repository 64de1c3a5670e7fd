"""The sphere space: 3-D vertex positions, cell geometry with exact first and second derivatives,
and the tangent planes on which a cell's shape is measured.

Geometry (model note, "Geometry and shape", last item; "Sphere"): for a cell with corners
``p_0 .. p_{k-1}`` (3-D), vertex centroid ``m = (1/k) sum_i p_i`` and unit normal ``n = m / |m|``,

.. math::

    A = \\tfrac12 \\sum_{i=1}^{k-2} n \\cdot \\big((p_i - p_0) \\times (p_{i+1} - p_0)\\big)
      = n \\cdot S, \\qquad
    S = \\tfrac12 \\sum_{i=1}^{k-2} (p_i - p_0) \\times (p_{i+1} - p_0)
      = \\tfrac12 \\sum_{i=0}^{k-1} p_i \\times p_{i+1}

(the fan of triangles from the first vertex projected on the unit vector through the vertex
centroid; ``S`` is the polygon's vector area, the same from any fan apex), and the perimeter is the
sum of chord lengths ``P = sum_i |p_{i+1} - p_i|``. A cell is counter-clockwise seen from outside
(from the side ``n`` points to) when ``A > 0``.

Derivatives, with ``w_i = p_{i+1} - p_{i-1}``, ``rho = |m|``, ``N = (I - n n^T) / rho``
(``dn/dm``, symmetric) and ``dm/dp_i = I / k``:

.. math::

    \\partial S / \\partial p_i = -\\tfrac12 [w_i]_\\times , \\qquad
    \\nabla_{p_i} A = \\tfrac12\\, w_i \\times n + N S / k ,

and for the Hessian, block ``(a, b)`` (3x3, ``[alpha, beta] = d^2 A / dp_{a alpha} dp_{b beta}``):

.. math::

    \\nabla^2_{ab} A = \\frac{1}{k^2} H_n[S]
        + \\frac1k \\big(N D_b + D_a^T N\\big)
        + n \\cdot \\partial^2 S / \\partial p_a \\partial p_b ,

with ``D_i = dS/dp_i = -1/2 [w_i]_x``; ``H_n[S] = d^2 (S . m/|m|) / dm^2 =
-(S n^T + n S^T + (S.n)(I - 3 n n^T)) / rho^2``; and ``n . d^2 S`` nonzero only for consecutive
corners: ``-1/2 [n]_x`` at ``(a, a+1)`` and ``+1/2 [n]_x`` at ``(a+1, a)`` (the planar
``1/2 [[0, 1], [-1, 0]]`` when ``n = z``). All three terms are verified against finite
differences in ``tests/test_sphere.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vertexpulse.errors import TissueError
from vertexpulse.space.polygon import PolygonGeometry
from vertexpulse.space.base import Space
from vertexpulse.mesh.topology import Topology

__all__ = ["Sphere", "SphereGeometry", "sphere_geometry", "area_hessian_blocks", "tangent_frames",
           "tangent_plane_corners"]


@dataclass(frozen=True)
class Sphere(Space):
    """The sphere ``|r| = radius`` centred on the origin; vertices carry 3-D positions.

    The constraint ``|r| = R`` is not imposed here (that is the integrator's business); the
    geometry and the energy are defined for any 3-D positions.
    """

    radius: float = 1.0
    dim: int = 3
    periodic: bool = False

    def __post_init__(self):
        r = float(self.radius)
        if not (np.isfinite(r) and r > 0):
            raise TissueError(f"sphere radius must be positive and finite, got {self.radius}")
        object.__setattr__(self, "radius", r)

    def corner_offsets(self, corner_shift):
        return np.zeros((len(corner_shift), 3))

    def geometry(self, p, topo):
        """:func:`sphere_geometry` (areas include the normal's dependence on the positions)."""
        return sphere_geometry(p, topo)

    def planar_corners(self, p, topo):
        """:func:`tangent_plane_corners`: each cell on its tangent plane (model note)."""
        return tangent_plane_corners(p, topo)

    def to_dict(self):
        return {"kind": "sphere", "radius": self.radius}


def _cell_sum(x, topo):
    return np.add.reduceat(x, topo.cell_offsets[:-1], axis=0)


def _cross(a, b):
    """``a x b`` over the last axis (length 3); ``numpy.cross`` costs ~25 us of axis handling
    per call, which dominates on the small arrays of a tissue."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _skew(v):
    """Cross-product matrices ``[v]_x`` (``[v]_x u = v x u``), shape (..., 3, 3)."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


@dataclass(frozen=True, eq=False)
class SphereGeometry(PolygonGeometry):
    """Areas, perimeters and their first derivatives on the sphere: the fields of
    :class:`~vertexpulse.geometry.PolygonGeometry` with 3-D vectors (``grad_area`` exact,
    including the dependence of the normal on the positions), plus:

    Attributes
    ----------
    normal : ndarray of shape (C, 3)
        ``n = m / |m|`` at the vertex centroid ``m``.
    centroid : ndarray of shape (C, 3)
        Vertex centroid ``m``.
    vector_area : ndarray of shape (C, 3)
        ``S`` (the fan's vector area); ``area = normal . vector_area``.
    corners : ndarray of shape (K, 3)
        The corner positions it was computed from (the Hessian needs them).
    """

    normal: np.ndarray
    centroid: np.ndarray
    vector_area: np.ndarray
    corners: np.ndarray


def sphere_geometry(p: np.ndarray, topo: Topology) -> SphereGeometry:
    """Geometry of every cell from 3-D corner positions ``p`` (K, 3); see the module docstring
    for the definitions (model note "Geometry and shape")."""
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape != (topo.n_corners, 3):
        raise ValueError(f"expected corner positions of shape ({topo.n_corners}, 3), "
                         f"got {p.shape}")
    nxt, prv, cell = topo.corner_next, topo.corner_prev, topo.corner_cell
    k = topo.cell_sizes.astype(float)
    edge = p[nxt] - p
    length = np.sqrt(np.einsum("ka,ka->k", edge, edge))
    unit = edge / length[:, None]
    perimeter = _cell_sum(length, topo)
    q = p - p[topo.corner_first]
    S = 0.5 * _cell_sum(_cross(q, q[nxt]), topo)                 # (C, 3)
    m = _cell_sum(p, topo) / k[:, None]
    rho = np.sqrt(np.einsum("ca,ca->c", m, m))
    n = m / rho[:, None]
    area = np.einsum("ca,ca->c", n, S)
    NS = (S - area[:, None] * n) / (rho * k)[:, None]           # N S / k
    w = p[nxt] - p[prv]
    grad_area = 0.5 * _cross(w, n[cell]) + NS[cell]
    grad_perimeter = unit[prv] - unit
    return SphereGeometry(edge, length, unit, area, perimeter, grad_area, grad_perimeter,
                          n, m, S, p)


def area_hessian_blocks(P: np.ndarray) -> np.ndarray:
    """Exact ``nabla^2 A`` of ``n`` cells of ``k`` corners each.

    Parameters
    ----------
    P : ndarray of shape (n, k, 3)
        Corner positions, in cycle order.

    Returns
    -------
    ndarray of shape (n, k, k, 3, 3)
        ``B[c, a, b, alpha, beta] = d^2 A_c / dp_{a alpha} dp_{b beta}`` (module docstring).
    """
    n_c, k, _ = P.shape
    a = np.arange(k)
    mask = np.ones((n_c, k), dtype=bool)
    nxt = np.broadcast_to((a + 1) % k, (n_c, k))
    prv = np.broadcast_to((a - 1) % k, (n_c, k))
    return _padded_area_hessian(P, mask, nxt, prv)


def _padded_area_hessian(P, mask, nxt, prv):
    """:func:`area_hessian_blocks` for cells padded to ``kmax`` corners.

    Parameters
    ----------
    P : ndarray of shape (C, kmax, 3)
        Corner positions; padded slots hold any finite position.
    mask : ndarray of bool, shape (C, kmax)
    nxt, prv : ndarray of int, shape (C, kmax)
        Next / previous corner within each cell (padded slots: themselves).

    Returns
    -------
    ndarray of shape (C, kmax, kmax, 3, 3)
        Exact for the real corners; padded rows/columns arbitrary.
    """
    C, kmax, _ = P.shape
    ci = np.arange(C)[:, None]
    k = mask.sum(axis=1).astype(float)
    m = (P * mask[:, :, None]).sum(axis=1) / k[:, None]
    rho = np.sqrt(np.einsum("ca,ca->c", m, m))
    nv = m / rho[:, None]
    q = (P - P[:, :1]) * mask[:, :, None]
    S = 0.5 * _cross(q, q[ci, nxt]).sum(axis=1)
    sn = np.einsum("ca,ca->c", S, nv)
    eye = np.eye(3)
    nn = nv[:, :, None] * nv[:, None, :]
    Hn = -(S[:, :, None] * nv[:, None, :] + nv[:, :, None] * S[:, None, :]
           + sn[:, None, None] * (eye - 3 * nn)) / (rho ** 2)[:, None, None]
    N = (eye - nn) / rho[:, None, None]
    w = P[ci, nxt] - P[ci, prv]
    ND = (-0.5 / k)[:, None, None, None] * np.matmul(N[:, None], _skew(w))   # N D_b / k
    B = np.empty((C, kmax, kmax, 3, 3))
    B[...] = (Hn / (k ** 2)[:, None, None])[:, None, None]
    B += ND[:, None, :]
    B += ND.transpose(0, 1, 3, 2)[:, :, None]
    sk = 0.5 * _skew(nv)[:, None]                                    # (C, 1, 3, 3)
    ai = np.arange(kmax)[None, :]
    B[ci, ai, nxt] -= sk
    B[ci, nxt, ai] += sk
    return B


# ---------------------------------------------------------------------- tangent-plane shape
def tangent_frames(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A deterministic orthonormal basis ``(e1, e2)`` of the plane normal to each ``n``, with
    ``e1 x e2 = n`` (so counter-clockwise seen from outside stays counter-clockwise).

    ``e1`` is the coordinate axis least aligned with ``n`` (lowest index on ties), made
    orthogonal to ``n``; ``e2 = n x e1``. Shapes (C, 3) each.
    """
    n = np.asarray(normal, dtype=float)
    axis = np.argmin(np.abs(n), axis=1)
    ref = np.eye(3)[axis]
    e1 = ref - np.einsum("ca,ca->c", ref, n)[:, None] * n
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(n, e1)
    return e1, e2


def tangent_plane_corners(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Corners projected on each cell's tangent plane (through the vertex centroid ``m``, normal
    to ``n = m/|m|``), as planar coordinates in the basis of :func:`tangent_frames`, shape
    (K, 2). The projected polygon's shoelace area is the sphere area ``A = n . S``."""
    p = np.asarray(p, dtype=float)
    k = topo.cell_sizes.astype(float)
    m = _cell_sum(p, topo) / k[:, None]
    n = m / np.linalg.norm(m, axis=1)[:, None]
    e1, e2 = tangent_frames(n)
    cell = topo.corner_cell
    d = p - m[cell]
    return np.stack([np.einsum("ka,ka->k", d, e1[cell]),
                     np.einsum("ka,ka->k", d, e2[cell])], axis=1)
