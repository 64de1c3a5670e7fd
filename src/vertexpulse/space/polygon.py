"""Planar polygon geometry of cells, with exact derivatives.

All functions take *corner positions* ``p`` of shape (K, 2) (see :mod:`vertexpulse.space`) and the
:class:`~vertexpulse.mesh.Topology`; they never ask which space the tissue lives in. Per-cell
sums are contiguous reductions over each cell's corners. Coordinates are taken relative to each
cell's first corner, so results do not lose precision far from the origin and are exactly
invariant under a box-vector shift of the whole cell.

The hot path (:func:`_geometry_chunk`, the flat spaces' geometry kernel, run by
:func:`polygon_geometry` and by :class:`~vertexpulse.physics.VertexEnergy`) runs on a
:class:`CornerPlan` built once per topology: precomputed ``numpy.take`` indices, planar vectors as
complex numbers, and chunks of whole cells that fit in the CPU cache. The plan, the array pool and
:func:`geometry_by_chunks` serve every space's kernel (the sphere's too).

Notation: for corner ``i`` of a cell, ``e_i = p_{i+1} - p_i`` is the edge to the next corner,
``l_i = |e_i|`` its length and ``u_i = e_i / l_i`` its direction.
"""

from __future__ import annotations

import sys
import weakref
from dataclasses import dataclass

import numpy as np

from vertexpulse.mesh.topology import Topology

__all__ = [
    "PolygonGeometry", "polygon_geometry", "cell_areas", "cell_perimeters", "cell_centroids",
    "centroid_jacobian", "second_moments", "vertex_centroids", "edge_vectors",
]


def _cell_sum(x: np.ndarray, topo: Topology) -> np.ndarray:
    """Sum per-corner values over each cell, (K, ...) -> (C, ...)."""
    return np.add.reduceat(x, topo.cell_offsets[:-1], axis=0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


#: Corners per chunk of the hot paths: a chunk's work arrays stay in the L2 cache, so that the
#: cost per corner does not grow with the size of the tissue.
CHUNK_CORNERS = 8192


@dataclass(frozen=True, eq=False)
class Chunk:
    """A contiguous range of whole cells, with its corner navigation in local indices.

    Attributes
    ----------
    k0, k1 : int
        Corner range ``k0:k1``.
    c0, c1 : int
        Cell range ``c0:c1``.
    nxt, prv, first, cell : ndarray of intp, shape (k1 - k0,)
        Next, previous and first corner of the cell, and the cell, of every corner, relative
        to ``k0`` (``c0`` for cells).
    starts : ndarray of intp, shape (c1 - c0,)
        First corner of every cell relative to ``k0`` (the reduction offsets).
    sizes : ndarray of float, shape (c1 - c0,)
        Number of corners of every cell.
    """

    k0: int
    k1: int
    c0: int
    c1: int
    nxt: np.ndarray
    prv: np.ndarray
    first: np.ndarray
    cell: np.ndarray
    starts: np.ndarray
    sizes: np.ndarray


class CornerPlan:
    """Index arrays of one topology in the form the hot paths want them, built once.

    ``numpy.take`` with a precomputed index array is several times faster than fancy indexing
    ``x[idx]``. Planar vectors are handled as complex numbers ``x + i y`` (a free view of a
    ``(K, 2)`` float array), so that products with per-corner scalars and the rotation
    ``R(x, y) = (y, -x) = -i (x + i y)`` are single passes with no broadcasting over a
    length-2 axis. The work is done in :class:`Chunk` s of about :data:`CHUNK_CORNERS` corners.
    """

    def __init__(self, topo: Topology, chunk_corners: int | None = None):
        chunk_corners = max(1, int(CHUNK_CORNERS if chunk_corners is None else chunk_corners))
        self.n_corners = K = topo.n_corners
        self.n_cells = C = topo.n_cells
        offsets = np.asarray(topo.cell_offsets, dtype=np.intp)
        self.cell = np.ascontiguousarray(topo.corner_cell, dtype=np.intp)
        self.nxt = np.ascontiguousarray(topo.corner_next, dtype=np.intp)
        self.prv = np.ascontiguousarray(topo.corner_prev, dtype=np.intp)
        self.starts = offsets[:-1].copy()
        # cell boundaries closest to multiples of chunk_corners
        cuts = np.unique(np.concatenate([
            [0], np.searchsorted(offsets, np.arange(chunk_corners, K, chunk_corners)), [C]]))
        nxt, prv = topo.corner_next, topo.corner_prev
        first, cell = topo.corner_first, topo.corner_cell

        def local(a, base):
            return np.ascontiguousarray(a - base, dtype=np.intp)

        chunks = []
        for c0, c1 in zip(cuts[:-1].tolist(), cuts[1:].tolist()):
            k0, k1 = int(offsets[c0]), int(offsets[c1])
            chunks.append(Chunk(k0, k1, c0, c1, local(nxt[k0:k1], k0), local(prv[k0:k1], k0),
                                local(first[k0:k1], k0), local(cell[k0:k1], c0),
                                local(offsets[c0:c1], k0),
                                np.diff(offsets[c0:c1 + 1]).astype(float)))
        self.chunks = chunks
        self.max_chunk = max(ch.k1 - ch.k0 for ch in chunks)
        self.max_chunk_cells = max(ch.c1 - ch.c0 for ch in chunks)


_PLANS: "weakref.WeakKeyDictionary[Topology, CornerPlan]" = weakref.WeakKeyDictionary()


def corner_plan(topo: Topology) -> CornerPlan:
    """The :class:`CornerPlan` of ``topo`` (cached per topology object)."""
    plan = _PLANS.get(topo)
    if plan is None:
        plan = _PLANS[topo] = CornerPlan(topo)
    return plan


def as_complex(p: np.ndarray) -> np.ndarray:
    """Planar vectors (N, 2) as a complex array (N,) ``x + i y``; a view when ``p`` is a
    C-contiguous float array (a copy otherwise)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"expected planar vectors of shape (N, 2), got {p.shape}")
    return p.view(np.complex128).reshape(len(p))


def as_pairs(z: np.ndarray) -> np.ndarray:
    """A contiguous complex array (N,) as its float view of shape (N, 2)."""
    return z.view(np.float64).reshape(len(z), 2)


def _free_refcount() -> int:
    """Reference count of an array that only a list holds, as ``ArrayPool.empty`` reads it
    (measured, so that it does not depend on how the interpreter counts its own references)."""
    arrays = [np.empty(1)]
    return sys.getrefcount(arrays[0])


_FREE_REFCOUNT = _free_refcount()


class ArrayPool:
    """Recycles output arrays that nothing references any more.

    The hot paths return fresh arrays every call (a caller may keep a state while it asks for
    the next). At tens of thousands of cells these are megabytes each, and taking new memory
    from the system on every call (page faults, transparent huge pages) can cost more than the
    arithmetic. The pool keeps the arrays it handed out and hands one out again only once its
    reference count shows that no one else holds it or a view of it, so a returned array is
    never shared with a later call.

    Not thread-safe: one pool belongs to one object that is used from one thread at a time.

    Parameters
    ----------
    capacity : int
        Arrays kept per (shape, dtype).
    """

    def __init__(self, capacity: int = 12):
        self.capacity = capacity
        self._arrays: dict[tuple, list[np.ndarray]] = {}

    def empty(self, shape, dtype=np.float64) -> np.ndarray:
        """An uninitialised array that no one else references."""
        key = (shape if isinstance(shape, tuple) else (shape,), np.dtype(dtype).str)
        arrays = self._arrays.setdefault(key, [])
        for i in range(len(arrays)):
            if sys.getrefcount(arrays[i]) == _FREE_REFCOUNT:
                return arrays[i]
        a = np.empty(shape, dtype)
        if len(arrays) < self.capacity:
            arrays.append(a)
        return a

    def clear(self) -> None:
        """Forget every kept array."""
        self._arrays.clear()


class _GeometryOut:
    """Full-size outputs of one planar geometry evaluation, in the hot paths' representation
    (planar vectors complex, see :func:`as_complex`).

    The buffers of a space's geometry kernel share these names (``edge``, ``length``, ``unit``,
    ``grad_area``, ``grad_perimeter`` per corner, ``area``, ``perimeter`` per cell), which is what
    :class:`~vertexpulse.physics.VertexEnergy` reads; :meth:`geometry` returns the fields as a
    :class:`PolygonGeometry` of float arrays.
    """

    def __init__(self, K: int, C: int, pool: ArrayPool | None = None):
        empty = np.empty if pool is None else pool.empty
        self.edge = empty(K, complex)
        self.length = empty(K)
        self.unit = empty(K, complex)
        self.grad_area = empty(K, complex)
        self.grad_perimeter = empty(K, complex)
        self.area = empty(C)
        self.perimeter = empty(C)

    def geometry(self) -> "PolygonGeometry":
        return PolygonGeometry(as_pairs(self.edge), self.length, as_pairs(self.unit), self.area,
                               self.perimeter, as_pairs(self.grad_area),
                               as_pairs(self.grad_perimeter))


class _Work:
    """Chunk-sized work buffers (reused; never returned), shared by a space's geometry kernel
    and the energy: vectors ``pz``, ``wz``, ``tz`` of shape ``(n,) + vshape`` and dtype
    ``vdtype`` (complex scalars for planar vectors, ``(3,)`` floats on the sphere), scalars
    ``r1``, ``r2`` per corner and ``c1``, ``c2`` per cell."""

    def __init__(self, n: int, n_cells: int, vdtype=complex, vshape: tuple = ()):
        self.pz = np.empty((n,) + vshape, vdtype)
        self.wz = np.empty((n,) + vshape, vdtype)
        self.tz = np.empty((n,) + vshape, vdtype)
        self.r1 = np.empty(n)
        self.r2 = np.empty(n)
        self.c1 = np.empty(n_cells)
        self.c2 = np.empty(n_cells)


def _geometry_chunk(pz: np.ndarray, ch: Chunk, out: _GeometryOut, w: _Work) -> None:
    """Geometry of the cells of chunk ``ch`` from their corner positions ``pz`` (complex, local),
    written into ``out``."""
    k0, k1, n = ch.k0, ch.k1, ch.k1 - ch.k0
    ez = out.edge[k0:k1]
    np.take(pz, ch.nxt, out=ez, mode="clip")
    ez -= pz
    length = np.abs(ez, out=out.length[k0:k1])               # hypot
    inv = np.divide(1.0, length, out=w.r1[:n])
    uz = np.multiply(ez, inv, out=out.unit[k0:k1])
    wz = np.take(ez, ch.prv, out=w.wz[:n], mode="clip")
    wz += ez                                                  # p_{i+1} - p_{i-1}
    gaz = np.multiply(wz, -0.5j, out=out.grad_area[k0:k1])    # (1/2) R(w)
    # A = sum_i q_i,x dA/dx_i with q_i = p_i - p_first (A is quadratic; sum_i dA/dx_i = 0)
    q0 = np.take(pz, ch.first, out=w.wz[:n], mode="clip")
    qx = np.subtract(pz.real, q0.real, out=w.r1[:n])
    qx *= gaz.real
    np.add.reduceat(qx, ch.starts, out=out.area[ch.c0:ch.c1])
    np.add.reduceat(length, ch.starts, out=out.perimeter[ch.c0:ch.c1])
    gpz = np.take(uz, ch.prv, out=out.grad_perimeter[k0:k1], mode="clip")
    gpz -= uz


def edge_vectors(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Edge vectors ``e_i = p_{next(i)} - p_i``, shape (K, 2)."""
    p = np.asarray(p, dtype=float)
    return np.take(p, corner_plan(topo).nxt, axis=0) - p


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
        Fresh arrays (nothing is shared with a later call).

    Notes
    -----
    Shoelace area (paper Sec. II; model note "Geometry and shape"), with ``q_i = p_i - p_0``
    (``p_0`` the cell's first corner, so that the area keeps its precision far from the origin):

    .. math:: A = \\tfrac12 \\sum_i q_i \\times q_{i+1}
                = \\sum_i q_{i,x} \\, \\partial A / \\partial x_i, \\qquad
              \\partial A / \\partial p_i = \\tfrac12 \\, R(p_{i+1} - p_{i-1}),

    where ``R(x, y) = (y, -x)`` (the second form, used here, is the same sum regrouped).
    Perimeter ``P = sum_i l_i`` with ``dP/dp_i = u_{i-1} - u_i``.
    """
    return geometry_by_chunks(as_complex(p), topo, _GeometryOut, _Work, _geometry_chunk)


def geometry_by_chunks(pv: np.ndarray, topo: Topology, buffers, work, kernel):
    """Run a space's geometry kernel over the chunks of ``topo``'s :class:`CornerPlan`.

    Parameters
    ----------
    pv : ndarray of shape (K,) + vshape
        Corner positions in the kernel's representation.
    topo : Topology
    buffers : callable ``(K, C) -> outputs`` with a ``geometry()`` method
    work : callable ``(n, n_cells) -> work buffers`` (:class:`_Work`)
    kernel : callable ``(pv_chunk, chunk, outputs, work)``
    """
    plan = corner_plan(topo)
    out = buffers(plan.n_corners, plan.n_cells)
    w = work(plan.max_chunk, plan.max_chunk_cells)
    for ch in plan.chunks:
        kernel(pv[ch.k0:ch.k1], ch, out, w)
    return out.geometry()


def cell_areas(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Signed shoelace areas, shape (C,) (positive counter-clockwise)."""
    plan = corner_plan(topo)
    pz = as_complex(p)
    q = pz - np.take(np.take(pz, plan.starts), plan.cell)
    cr = np.take(q, plan.nxt)
    cr *= q.conj()                                    # Im(conj(q_i) q_{i+1}) = q_i x q_{i+1}
    return 0.5 * np.add.reduceat(cr.imag, plan.starts)


def cell_perimeters(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Perimeters ``sum_i l_i``, shape (C,)."""
    plan = corner_plan(topo)
    pz = as_complex(p)
    ez = np.take(pz, plan.nxt)
    ez -= pz
    return np.add.reduceat(np.abs(ez), plan.starts)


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
