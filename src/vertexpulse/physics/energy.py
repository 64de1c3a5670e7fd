"""The vertex-model energy, its exact gradient and its exact sparse Hessian.

.. math::

    E = \\frac{K_A}{2} \\sum_c (A_c - A_{0c})^2 + \\frac{K_P}{2} \\sum_c (P_c - P_{0c})^2
        + J \\sum_{\\langle ij \\rangle} l_{ij}

(paper Eq. 1). ``J`` counts each edge once (model note): it is carried per corner as a line
tension ``lambda_i = J / n_i``, where ``n_i`` is the number of cells (1 on a border, 2 inside)
sharing the edge that starts at corner ``i``, so ``J sum_edges l = sum_corners lambda_i l_i``.
``K_A`` and ``K_P`` may be given per cell.

The energy is written once, for every space (plane, periodic box, sphere): it never asks which
space it lives in. The tissue's space (:class:`~vertexpulse.space.Space`, whose docstring lists
the interface) supplies the corner offsets, the geometry kernel (areas, perimeters, edges and
their exact first derivatives) and the area's second derivatives (the coupling of consecutive
corners and, on a curved space, the rest); the energy supplies its terms, the edges' second
derivatives ``(I - u u^T) / l`` (any dimension) and the assembly onto the vertex dofs
``dim v + alpha``.

The gradient and the Hessian are the right-hand side and the Jacobian of the integration, so they
are written for speed: index arrays built once per topology, vectors in the space's hot-path
representation (planar vectors as complex numbers), chunks of whole cells that stay in the CPU
cache, the Hessian's rank-one and local terms as batched and BLAS matrix products (see
``benchmarks/bench_core.py`` and its README).
"""

from __future__ import annotations

import functools
import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from vertexpulse.space.plane import PeriodicBox, Plane
from vertexpulse.space.polygon import ArrayPool, PolygonGeometry, corner_plan
from vertexpulse.space.sphere import Sphere, SphereGeometry
from vertexpulse.errors import ParameterError
from vertexpulse.physics.sparse import CSCAssembler
from vertexpulse.tissue.tissue import Tissue

__all__ = ["VertexEnergy", "EnergyState", "cell_moduli", "KERNELS", "KERNELS_ENV",
           "KernelsWarning", "numba_available", "resolve_kernels"]

#: The implementations of the hot path: ``"numpy"`` (the reference and the fallback) and
#: ``"numba"`` (the compiled kernels of :mod:`vertexpulse.physics.kernels`, the default).
KERNELS = ("numpy", "numba")
#: The environment variable read when :class:`VertexEnergy` is built with ``kernels=None``.
KERNELS_ENV = "VERTEXPULSE_KERNELS"

#: The spaces with a compiled kernel, by exact type (a subclass may change the geometry), and
#: the kernel's name in :mod:`vertexpulse.physics.kernels`.
_NUMBA_KERNELS = {Plane: "planar_energy_gradient", PeriodicBox: "planar_energy_gradient",
                  Sphere: "sphere_energy_gradient"}


class KernelsWarning(UserWarning):
    """The compiled kernels were asked for (or are the default) but cannot run here; the numpy
    path runs instead. Issued once per process."""


def resolve_kernels(kernels: str | None = None) -> str:
    """The hot-path implementation asked for: ``kernels`` itself, or with None the environment
    variable :data:`KERNELS_ENV` (``VERTEXPULSE_KERNELS``; unset or empty means ``"numba"``,
    the default, which falls back to ``"numpy"`` with one :class:`KernelsWarning` where numba
    does not import or does not compile: :func:`numba_available`).

    Raises
    ------
    ParameterError
        If the value is not one of :data:`KERNELS` (the message names where it came from; a
        ``ValueError``).
    """
    if kernels is None:
        value = os.environ.get(KERNELS_ENV, "") or "numba"
        where = f"environment variable {KERNELS_ENV}"
    else:
        value, where = kernels, "kernels"
    if value not in KERNELS:
        raise ParameterError(f"{where} = {value!r} is not one of "
                         f"{', '.join(repr(k) for k in KERNELS)}")
    return value


@functools.cache
def _kernel_failure(name: str) -> str | None:
    """Why the compiled kernel ``name`` cannot run in this process (numba missing, or its
    compilation or cache load failing), None when it loads. Tried once per kernel and process;
    the first failure issues one :class:`KernelsWarning`."""
    try:
        from vertexpulse.physics import kernels
        kernels.compiled(name)
    except Exception as exc:            # noqa: BLE001 - any failure of numba means: use numpy
        reason = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        if not _warned_fallback:
            _warned_fallback.append(True)
            warnings.warn(f"the compiled kernels cannot run here ({reason}); the numpy path "
                          f"runs (same results to round-off, 2-8x slower; set "
                          f"{KERNELS_ENV}=numpy to choose it and silence this)", KernelsWarning,
                          stacklevel=2)
        return reason
    return None


_warned_fallback: list = []


def numba_available(name: str = "planar_energy_gradient") -> bool:
    """Whether the compiled kernel ``name`` loads in this process (numba imports and the kernel
    compiles or loads from the disk cache); the first False issues one
    :class:`KernelsWarning`."""
    return _kernel_failure(name) is None


def _load_kernel(name: str):
    """The compiled kernel ``name`` (importing numba; compiled on its first call, or loaded from
    the disk cache: ``__pycache__`` beside :mod:`vertexpulse.physics.kernels`, or numba's
    per-user cache folder when that one is not writable, e.g. on a read-only install)."""
    from vertexpulse.physics import kernels
    return kernels.compiled(name)


def cell_moduli(topology, K_A, K_P, J):
    """Per-cell moduli and per-corner line tension of the energy (paper Eq. 1).

    Parameters
    ----------
    topology : Topology
    K_A, K_P : float or array_like of shape (C,)
    J : float
        Line tension; each edge counts once, so it is carried per corner as ``J / n`` with ``n``
        the number of cells (1 on a border, 2 inside) sharing the corner's edge.

    Returns
    -------
    K_A, K_P : ndarray of shape (C,)
    J : float
    line_tension : ndarray of shape (K,)
    """
    C = topology.n_cells
    K_A = np.broadcast_to(np.asarray(K_A, dtype=float), (C,)).copy()
    K_P = np.broadcast_to(np.asarray(K_P, dtype=float), (C,)).copy()
    J = float(J)
    return K_A, K_P, J, J / topology.edges.corner_multiplicity


@dataclass(frozen=True, eq=False)
class EnergyState:
    """Energy, gradient and geometry at one configuration.

    Attributes
    ----------
    geometry : PolygonGeometry
        What the space's geometry returns (a :class:`~vertexpulse.space.SphereGeometry` on the
        sphere).
    energy : float
    corner_gradient : ndarray of shape (K, dim)
        ``dE/dp_i`` per corner.
    gradient : ndarray of shape (V, dim)
        ``dE/dr_v`` per vertex (the force is minus this).
    area_residual, perimeter_residual : ndarray of shape (C,)
        ``A - A0`` and ``P - P0``.
    """

    geometry: PolygonGeometry
    energy: float
    corner_gradient: np.ndarray
    gradient: np.ndarray
    area_residual: np.ndarray
    perimeter_residual: np.ndarray


def _contiguous_per_cell(x, C: int) -> np.ndarray:
    """``x`` as a contiguous float64 array of shape (C,), what the compiled kernels take (they
    do not check bounds): ``x`` itself when it is one, else broadcast and copied (a value that
    does not broadcast raises ``ValueError``, as the numpy path does). Also used for the
    per-corner line tension, with C the number of corners."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (C,) \
            and x.flags.c_contiguous:
        return x
    x = np.asarray(x, dtype=float)
    if x.shape == (C,):
        return np.ascontiguousarray(x)
    return np.full(C, x) if x.ndim == 0 else np.ascontiguousarray(np.broadcast_to(x, (C,)))


def _per_cell(x, C: int) -> np.ndarray:
    """``x`` as a float array of shape (C,) (broadcast only when it is not one already:
    ``numpy.broadcast_to`` costs microseconds)."""
    x = np.asarray(x, dtype=float)
    return x if x.shape == (C,) else np.broadcast_to(x, (C,))


class VertexEnergy:
    """Vertex-model energy on one tissue topology.

    Parameters
    ----------
    tissue : Tissue
        Supplies the topology and the space (its positions are not used): any
        :class:`~vertexpulse.space.Space` (plane, periodic box, sphere); vectors have ``dim``
        components and the Hessian's dofs are ``dim v + alpha``.
    K_A, K_P : float or ndarray of shape (C,)
        Area and perimeter moduli (per cell allowed).
    J : float
        Line tension, each edge counted once.
    kernels : {"numpy", "numba"} or None
        Implementation of :meth:`evaluate` (energy, gradient and geometry): the numpy reference,
        or the compiled one-pass kernels of :mod:`vertexpulse.physics.kernels` (equal to it to
        round-off, ``tests/test_kernels.py``). None reads the environment variable
        ``VERTEXPULSE_KERNELS`` (:func:`resolve_kernels`; default ``"numba"``). With ``"numba"``
        the :meth:`hessian_values` are compiled too. Where numba does not import or a kernel
        does not compile, ``"numba"`` falls back to ``"numpy"`` with one
        :class:`KernelsWarning` per process.

    Attributes
    ----------
    kernels : str
        The implementation :meth:`evaluate` runs: ``"numba"`` only if it was asked for (or
        defaulted to), the space has a compiled kernel (plane, periodic box, sphere) and the
        kernel loads, else ``"numpy"``. With
        ``"numba"``, :meth:`hessian_values` is compiled too (plane, periodic box and sphere,
        the normal's curvature terms included).
    kernels_requested : str
        What was asked for.
    kernels_note : str or None
        Why ``kernels`` differs from ``kernels_requested`` (None when they agree).

    Notes
    -----
    Everything that depends only on the topology (index arrays, the Hessian's positions, work
    buffers) is built once here, and the work is done in chunks of whole cells that stay in the
    CPU cache (:class:`~vertexpulse.space.polygon.CornerPlan`), so the cost per vertex does not
    grow with the tissue. Output arrays are recycled once nothing references them
    (:class:`~vertexpulse.space.polygon.ArrayPool`), so every returned array is still fresh;
    the work buffers and the pool make one object unsafe to evaluate from two threads at once.
    A pickled energy keeps its kernel selection (the environment of the process that unpickles
    it is not read again).
    """

    #: Cells per block of the Hessian evaluation (a block's values stay in the L2 cache).
    HESSIAN_BLOCK = 512

    def __init__(self, tissue: Tissue, K_A=1.0, K_P=1.0, J=0.0, kernels: str | None = None):
        topo = tissue.topology
        self.tissue = tissue
        self.topology = topo
        self.K_A, self.K_P, self.J, self.line_tension = cell_moduli(topo, K_A, K_P, J)
        self._lambda_key = None
        space = self._space = tissue.space
        dim = self._dim = int(space.dim)
        plan = self._plan = corner_plan(topo)
        self._cv = np.ascontiguousarray(topo.corner_vertex, dtype=np.intp)
        off = np.ascontiguousarray(tissue.corner_offsets, dtype=float)
        self._offz = space.to_vectors(off).copy() if off.any() else None
        self._dof = (dim * self._cv[:, None] + np.arange(dim)).ravel()            # (dim K,)
        self._n_dof = dim * topo.n_vertices
        self._work = space.geometry_work(plan.max_chunk, plan.max_chunk_cells)
        self._pool = ArrayPool()
        self._groups = self._corner_groups()
        self._hess_rows, self._hess_cols = self._hessian_positions()
        self._assembler: CSCAssembler | None = None
        self._select_kernels(resolve_kernels(kernels))

    def _select_kernels(self, requested: str) -> None:
        """Set :attr:`kernels`, :attr:`kernels_requested`, :attr:`kernels_note` and, for the
        numba path, its kernel and contiguous inputs (numba is imported here, only then)."""
        self.kernels_requested = requested
        self.kernels, self.kernels_note = "numpy", None
        self._kernel, self._hess_compiled = None, False
        if requested != "numba":
            return
        name = _NUMBA_KERNELS.get(type(self._space))
        if name is None:
            self.kernels_note = (f"no numba kernel for {type(self._space).__name__}; "
                                 "the numpy path runs")
            return
        failure = _kernel_failure(name)
        if failure is not None:
            self.kernels_note = f"the compiled kernels cannot run ({failure}); the numpy path runs"
            return
        self.kernels, self._kernel = "numba", _load_kernel(name)
        topo = self.topology
        off = np.ascontiguousarray(self.tissue.corner_offsets, dtype=float)
        self._nb_has_off = bool(off.any())
        self._nb_off = off if self._nb_has_off else np.zeros((0, self._dim))
        self._nb_cell_offsets = np.ascontiguousarray(topo.cell_offsets, dtype=np.intp)
        self._nb_sizes = (topo.n_corners, topo.n_cells, topo.n_vertices, self._dim)
        # the Hessian's cell blocks in output order, and where each starts
        order = np.concatenate([cells for groups in self._groups
                                for _, cells, _, _ in groups]).astype(np.intp)
        size = self._dim * np.diff(topo.cell_offsets)[order]
        self._nb_hess_order = order
        self._nb_hess_starts = np.concatenate([[0], np.cumsum(size * size)[:-1]]
                                              ).astype(np.intp)
        self._hess_compiled = True              # (its kernel compiled at the first Hessian)

    def compiled_kernel(self, name: str):
        """The compiled kernel ``name`` of :mod:`vertexpulse.physics.kernels` (one of its
        ``SIGNATURES``, e.g. ``"edge_lengths"``) when this energy runs ``kernels = "numba"``,
        else None (the numpy path: numba is not imported). Compiled, or loaded from the disk
        cache, on the first request in a process."""
        return _load_kernel(name) if self.kernels == "numba" else None

    def extremes(self, r: np.ndarray) -> np.ndarray | None:
        """The smallest signed cell area, its cell, the shortest edge, its corner and the mean
        ``|A|`` for vertex positions ``r`` (V, 2), shape (5,), by the compiled
        :func:`~vertexpulse.physics.kernels.planar_extremes`; None on the numpy path and on the
        sphere (compute the geometry instead)."""
        if self.kernels != "numba" or self._dim != 2:
            return None
        K, C, V, dim = self._nb_sizes
        if np.shape(r) != (V, dim):
            raise ValueError(f"expected vertex positions of shape ({V}, {dim}), got "
                             f"{np.shape(r)}")
        return _load_kernel("planar_extremes")(
            np.ascontiguousarray(r, dtype=np.float64), self._cv, self._nb_off,
            self._nb_has_off, self._nb_cell_offsets, np.empty(5))

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["_work"], state["_pool"]              # buffers: rebuilt, never shipped
        state["_kernel"] = None                         # the compiled function: loaded again
        return state

    def __setstate__(self, state):
        # (an energy pickled before the kernels existed ran numpy)
        state = {"kernels": "numpy", "kernels_requested": "numpy", "kernels_note": None,
                 "_hess_compiled": False, **state, "_kernel": None}
        self.__dict__.update(state)
        self._work = self._space.geometry_work(self._plan.max_chunk, self._plan.max_chunk_cells)
        self._pool = ArrayPool()
        if self.kernels == "numba":
            self._kernel = _load_kernel(_NUMBA_KERNELS[type(self._space)])

    # ------------------------------------------------------------------ evaluation
    def corner_positions(self, r: np.ndarray) -> np.ndarray:
        """Corner positions (K, dim) of vertex positions ``r`` (V, dim)."""
        pz = np.take(self._positions(r), self._cv, axis=0)
        if self._offz is not None:
            pz += self._offz
        return self._space.from_vectors(pz)

    def _positions(self, r) -> np.ndarray:
        """Vertex positions in the space's vector representation (checked)."""
        shape = np.shape(r)
        if shape != (self.topology.n_vertices, self._dim):
            raise ValueError(f"expected vertex positions of shape ({self.topology.n_vertices}, "
                             f"{self._dim}) for this topology and space, got {shape}")
        return self._space.to_vectors(r)

    def evaluate(self, r: np.ndarray, A0: np.ndarray, P0: np.ndarray) -> EnergyState:
        """Energy and its gradient.

        Parameters
        ----------
        r : ndarray of shape (V, dim)
            Vertex positions.
        A0, P0 : ndarray of shape (C,)
            Reference areas and perimeters.

        Returns
        -------
        EnergyState
            Fresh arrays (nothing is shared with a later call).

        Notes
        -----
        ``dE/dp_i = K_A (A - A0) dA/dp_i + t_{i-1} u_{i-1} - t_i u_i`` with the edge tension
        ``t_i = K_P (P_c - P0_c) + lambda_i`` (derivative of paper Eq. 1). The geometry comes
        from the space's kernel, chunk by chunk; vectors are in its representation (per-corner
        scalars broadcast over ``vshape``). With :attr:`kernels` ``"numba"`` the same numbers
        come from one compiled pass (:meth:`_evaluate_compiled`).
        """
        if self._kernel is not None:
            return self._evaluate_compiled(r, A0, P0)
        plan = self._plan
        space = self._space
        rz = self._positions(r)
        C = plan.n_cells
        A0 = _per_cell(A0, C)
        P0 = _per_cell(P0, C)
        pool = self._pool
        out = space.geometry_buffers(plan.n_corners, C, pool)
        da = pool.empty(C)
        dp = pool.empty(C)
        cgz = pool.empty(out.unit.shape, out.unit.dtype)
        col = (lambda a: a) if out.unit.ndim == 1 else (lambda a: a[:, None])
        w = self._work
        K_A, K_P, lam, offz, cv = self.K_A, self.K_P, self.line_tension, self._offz, self._cv
        has_j, lam_c = self._line_tension_kind()
        per_corner = has_j and lam_c is None
        for ch in plan.chunks:
            k0, k1, c0, c1 = ch.k0, ch.k1, ch.c0, ch.c1
            n, nc = k1 - k0, c1 - c0
            pz = np.take(rz, cv[k0:k1], axis=0, out=w.pz[:n], mode="clip")
            if offz is not None:
                pz += offz[k0:k1]
            space.geometry_chunk(pz, ch, out, w)
            dac = np.subtract(out.area[c0:c1], A0[c0:c1], out=da[c0:c1])
            dpc = np.subtract(out.perimeter[c0:c1], P0[c0:c1], out=dp[c0:c1])
            tc = np.multiply(K_P[c0:c1], dpc, out=w.c1[:nc])
            if lam_c is not None:
                tc += lam_c
            t = np.take(tc, ch.cell, out=w.r1[:n], mode="clip")
            cg = cgz[k0:k1]
            if per_corner:
                t += lam[k0:k1]
                tu = np.multiply(out.unit[k0:k1], col(t), out=w.tz[:n])
                np.take(tu, ch.prv, axis=0, out=cg, mode="clip")
                cg -= tu
            else:
                np.multiply(out.grad_perimeter[k0:k1], col(t), out=cg)
            sc = np.multiply(K_A[c0:c1], dac, out=w.c2[:nc])
            sa = np.take(sc, ch.cell, out=w.r2[:n], mode="clip")
            cg += np.multiply(out.grad_area[k0:k1], col(sa), out=w.tz[:n])
        g = out.geometry()
        cgp = space.from_vectors(cgz)
        grad = np.bincount(self._dof, weights=cgp.reshape(-1),
                           minlength=self._n_dof).reshape(-1, self._dim)
        e = 0.5 * (np.dot(K_A, da * da) + np.dot(K_P, dp * dp))
        if has_j:
            e += np.dot(lam, g.length)
        return EnergyState(g, float(e), cgp, grad, da, dp)

    def _evaluate_compiled(self, r, A0, P0) -> EnergyState:
        """:meth:`evaluate` by the compiled kernel of the space
        (:func:`~vertexpulse.physics.kernels.planar_energy_gradient` or
        :func:`~vertexpulse.physics.kernels.sphere_energy_gradient`): the same arrays, filled in
        one pass over the cells."""
        K, C, V, dim = self._nb_sizes
        if not (type(r) is np.ndarray and r.dtype == np.float64 and r.shape == (V, dim)
                and r.flags.c_contiguous):
            if np.shape(r) != (V, dim):
                raise ValueError(f"expected vertex positions of shape ({V}, {dim}) for this "
                                 f"topology and space, got {np.shape(r)}")
            r = np.ascontiguousarray(r, dtype=np.float64)
        A0 = _contiguous_per_cell(A0, C)
        P0 = _contiguous_per_cell(P0, C)
        # one block from the pool, carved into every output (views keep it from being reused)
        head, tail, g, vec, cells, grad = self._compiled_arguments(
            self._pool.empty(self._compiled_block_size()))
        e = self._kernel(r, *head, A0, P0, *tail)
        return EnergyState(g, float(e), vec[4], grad, cells[2], cells[3])

    def _compiled_block_size(self) -> int:
        """Length of the one float64 block the compiled kernel's outputs are carved from."""
        K, C, V, dim = self._nb_sizes
        return 5 * K * dim + K + 4 * C + (3 * C * dim if dim == 3 else 0) + V * dim

    def _compiled_arguments(self, block: np.ndarray) -> tuple:
        """The compiled kernel's arguments before and after ``A0, P0`` (``head``, ``tail``), its
        outputs carved from ``block`` (:meth:`_compiled_block_size`) and the geometry over them:
        ``(head, tail, geometry, vec, cells, grad)``. The moduli are read now (they may have been
        replaced: any array-like)."""
        K, C, V, dim = self._nb_sizes
        n_cv = 3 * C * dim if dim == 3 else 0
        vec = block[:5 * K * dim].reshape(5, K, dim)
        length = block[5 * K * dim:5 * K * dim + K]
        o = 5 * K * dim + K
        cells = block[o:o + 4 * C].reshape(4, C)
        grad = block[o + 4 * C + n_cv:].reshape(V, dim)
        has_j, lam_c = self._line_tension_kind()
        mode = 0 if not has_j else (1 if lam_c is not None else 2)
        lam_c = 0.0 if lam_c is None else lam_c
        K_A, K_P, lam = self.moduli_arrays()
        if dim == 2:
            head = (self._cv, self._nb_off, self._nb_has_off, self._nb_cell_offsets, K_A, K_P)
            tail = (lam, lam_c, mode, vec, length, cells, grad)
            g = PolygonGeometry(vec[0], length, vec[1], cells[0], cells[1], vec[2], vec[3])
        else:
            cell_vec = block[o + 4 * C:o + 4 * C + n_cv].reshape(3, C, dim)
            head = (self._cv, self._nb_cell_offsets, K_A, K_P)
            tail = (lam, lam_c, mode, vec, length, cells, cell_vec, grad)
            g = SphereGeometry(vec[0], length, vec[1], cells[0], cells[1], vec[2], vec[3],
                               cell_vec[0], cell_vec[1], cell_vec[2])
        return head, tail, g, vec, cells, grad

    def bound(self) -> "BoundEnergy | None":
        """:meth:`evaluate` by the compiled kernel with everything but the positions and the
        references bound once, for a solver's right-hand side (:class:`BoundEnergy`); None on
        the numpy path, and where :meth:`evaluate` was replaced on the instance (a test's
        injected fault, a wrapper: the replacement runs). The moduli are read now: bind again
        after replacing them."""
        if self._kernel is None or "evaluate" in vars(self):
            return None
        return BoundEnergy(self)

    def moduli_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``K_A`` (C,), ``K_P`` (C,) and ``line_tension`` (K,) as contiguous float64 arrays of
        exactly those shapes, what the compiled kernels take (they do not check bounds).

        The attributes may have been replaced after construction by any array-like: a value
        that does not broadcast to its shape raises ``ValueError``, as the numpy path does.
        """
        C, K = self.topology.n_cells, self.topology.n_corners
        return (_contiguous_per_cell(self.K_A, C), _contiguous_per_cell(self.K_P, C),
                _contiguous_per_cell(self.line_tension, K))

    def _line_tension_kind(self) -> tuple[bool, float | None]:
        """Whether any edge has a line tension, and the common value when all edges have the
        same one (a closed tissue: then ``t_{i-1} u_{i-1} - t_i u_i = t_c dP/dp_i`` with one
        tension per cell). Cached for the current ``line_tension`` array object (it is derived
        from ``J`` once; assign a new array rather than editing it in place)."""
        key = self._lambda_key
        if key is None or key[0] is not self.line_tension:
            lam = np.asarray(self.line_tension, dtype=float)
            any_j = bool(np.any(lam != 0))
            common = float(lam[0]) if any_j and np.all(lam == lam[0]) else None
            self._lambda_key = key = (self.line_tension, any_j, common)
        return key[1], key[2]

    def energy(self, r, A0, P0) -> float:
        """Energy only (paper Eq. 1)."""
        return self.evaluate(r, A0, P0).energy

    def gradient(self, r, A0, P0) -> np.ndarray:
        """``dE/dr``, shape (V, dim)."""
        return self.evaluate(r, A0, P0).gradient

    # ------------------------------------------------------------------ Hessian
    def _corner_groups(self):
        """Per chunk, its cells grouped by number of corners: a list (one entry per chunk) of
        lists of ``(k, cells (n,), local corners (n, k), span)``, where ``span = (lo, hi)``
        when those corners are the contiguous local range ``lo:hi`` (else None)."""
        topo = self.topology
        sizes = topo.cell_sizes
        offsets = topo.cell_offsets
        out = []
        for ch in self._plan.chunks:
            groups = []
            csz = sizes[ch.c0:ch.c1]
            for k in np.unique(csz):
                cells = ch.c0 + np.flatnonzero(csz == k)
                corners = (offsets[cells] - ch.k0)[:, None] + np.arange(k)[None, :]
                lo, hi = int(corners[0, 0]), int(corners[-1, -1]) + 1
                span = (lo, hi) if hi - lo == corners.size else None
                groups.append((int(k), cells, np.ascontiguousarray(corners, dtype=np.intp),
                               span))
            out.append(groups)
        return out

    def _hessian_positions(self):
        """Row and column (vertex dof ``dim v + alpha``) of every Hessian contribution.

        Layout: chunk by chunk, then by cell size, then cell by cell, a ``(dim k, dim k)`` block
        ``B[dim a + alpha, dim b + beta]`` (corners ``a``, ``b`` of the cell) in row-major order,
        placed at row ``dim v_b + beta`` and column ``dim v_a + alpha``: the block is symmetric,
        and this way consecutive values land in the same CSC column."""
        cv = self._cv
        dim = self._dim
        rows, cols = [], []
        for ch, groups in zip(self._plan.chunks, self._groups):
            for k, _, corners, _ in groups:
                v = cv[ch.k0 + corners]
                d = (dim * v[:, :, None] + np.arange(dim)).reshape(len(corners), dim * k)
                c, r = np.broadcast_arrays(d[:, :, None], d[:, None, :])
                rows.append(r.ravel())
                cols.append(c.ravel())
        return np.concatenate(rows), np.concatenate(cols)

    def hessian_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(rows, cols)`` (vertex dofs, ``dim v + alpha``) of the contributions that
        :meth:`hessian_values` returns, in the same order."""
        return self._hess_rows, self._hess_cols

    def hessian_values(self, state: EnergyState, out: np.ndarray | None = None,
                       scale: float = 1.0) -> np.ndarray:
        """Values of every Hessian contribution, in the order of :meth:`hessian_positions`.

        Parameters
        ----------
        state : EnergyState
            From :meth:`evaluate`.
        out : ndarray of shape (M,), optional
            Written in place and returned (for example a slice of a larger contribution array);
            without it the result is a fresh array.
        scale : float
            Factor applied to every value (``-1`` gives the contributions of ``-H``) at no cost.

        Notes
        -----
        Per cell, with ``g_A = dA/dp`` and ``g_P = dP/dp`` over the cell's corners:

        .. math::

            H_c = K_A g_A g_A^T + K_A (A - A_0) \\nabla^2 A + K_P g_P g_P^T
                  + \\sum_i t_i \\nabla^2 l_i ,

        ``nabla^2 l_i`` is ``M_i = (I - u_i u_i^T) / l_i`` on the diagonal blocks of corners
        ``i``, ``i+1`` and ``-M_i`` off the diagonal (any dimension). ``nabla^2 A`` comes from
        the space: the block ``B_c`` of consecutive corners ``(i, i+1)`` (``B_c^T`` at
        ``(i+1, i)``; ``1/2 [[0, 1], [-1, 0]]`` in the plane) from
        :meth:`~vertexpulse.space.Space.area_coupling`, and the rest (the sphere's normal
        terms, coupling every pair of corners) from
        :meth:`~vertexpulse.space.Space.add_area_curvature`.

        Evaluation, for the cells of one size ``k`` in a block of a chunk: the two rank-one
        terms are one batched product ``[g_A, g_P]^T [K_A g_A, K_P g_P]``; the local terms of
        the rows of corner ``a`` are linear in the ``dim^2`` numbers ``x`` of corners ``a - 1``
        and ``a`` (the upper triangle of ``t M`` of the corner's edge, and the strictly upper
        entries of ``K_A (A - A_0) B_c``), so for all cells they are ``k`` matrix products with
        constant ``(2 dim^2, dim^2 k)`` matrices (:func:`_local_weights`), added to the blocks
        in one pass; the space's rest of ``nabla^2 A``, if any, is added last. With
        :attr:`kernels` ``"numba"`` the same values come from one compiled pass over the cells
        (:func:`~vertexpulse.physics.kernels.planar_hessian_values`,
        :func:`~vertexpulse.physics.kernels.sphere_hessian_values`).
        """
        if self._hess_compiled:
            return self._hessian_values_compiled(state, out, scale)
        g = state.geometry
        space = self._space
        dim = self._dim
        ga, gp, unit, length = g.grad_area, g.grad_perimeter, g.unit, g.length
        scale = float(scale)
        # K_A (A - A0) nabla^2 A: the coupling goes into the local numbers, the rest is the space's
        dA = self.K_A * state.area_residual
        coef = scale * dA
        coupling = space.area_coupling(g)                                      # (nb,) or (C, nb)
        curved = space.curved
        if coupling.ndim == 1:
            h_all = (coupling * scale) * dA[:, None]
        else:
            h_all = coupling * coef[:, None]
        tc = self.K_P * state.perimeter_residual
        lam = self.line_tension if self._line_tension_kind()[0] else None
        kk = np.stack([self.K_A, self.K_P], axis=1)                           # (C, 2)
        if scale != 1.0:
            kk *= scale
        M = len(self._hess_rows)
        if out is None:
            out = self._pool.empty(M)
        elif out.shape != (M,) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a contiguous float64 array of shape ({M},)")
        nx = dim * dim
        pos = 0
        step = self.HESSIAN_BLOCK
        for ch, groups in zip(self._plan.chunks, self._groups):
            k0, k1, c0, c1 = ch.k0, ch.k1, ch.c0, ch.c1
            s = np.take(tc[c0:c1], ch.cell)
            if lam is not None:
                s += lam[k0:k1]
            s /= length[k0:k1]
            if scale != 1.0:
                s *= scale
            x = _local_numbers(s, unit[k0:k1], h_all[c0:c1], ch)            # (n, dim^2)
            gac, gpc = ga[k0:k1], gp[k0:k1]
            for k, cells, corners, span in groups:
                m = dim * k
                weights = _local_weights(k, dim)
                for b0 in range(0, len(cells), step):
                    b1 = min(b0 + step, len(cells))
                    n = b1 - b0
                    G = np.empty((n, 2, m))
                    if span is None:
                        idx = corners[b0:b1].ravel()
                        G[:, 0] = np.take(gac, idx, axis=0).reshape(n, m)
                        G[:, 1] = np.take(gpc, idx, axis=0).reshape(n, m)
                        xg = np.take(x, idx, axis=0).reshape(n, k, nx)
                    else:
                        lo = span[0] + k * b0
                        hi = lo + k * n
                        G[:, 0] = gac[lo:hi].reshape(n, m)
                        G[:, 1] = gpc[lo:hi].reshape(n, m)
                        xg = x[lo:hi].reshape(n, k, nx)
                    KG = G * np.take(kk, cells[b0:b1], axis=0)[:, :, None]
                    blk = out[pos:pos + n * m * m].reshape(n, m, m)
                    pos += n * m * m
                    np.matmul(G.transpose(0, 2, 1), KG, out=blk)
                    # corner windows (a - 1, a) of the local numbers, cyclic: (n, nx (k + 1))
                    xw = np.concatenate([xg[:, k - 1:], xg], axis=1).reshape(n, nx * (k + 1))
                    loc = np.empty((n, k, dim * m))
                    for a, wa in enumerate(weights):
                        np.matmul(xw[:, nx * a:nx * a + 2 * nx], wa, out=loc[:, a])
                    blk += loc.reshape(n, m, m)
                    if curved:
                        space.add_area_curvature(g, cells[b0:b1], ch.k0 + corners[b0:b1],
                                                 coef[cells[b0:b1]], blk)
        return out

    def _hessian_values_compiled(self, state: EnergyState, out, scale) -> np.ndarray:
        """:meth:`hessian_values` by the compiled kernel of the space
        (:func:`~vertexpulse.physics.kernels.planar_hessian_values` or
        :func:`~vertexpulse.physics.kernels.sphere_hessian_values`)."""
        M = len(self._hess_rows)
        if out is None:
            out = self._pool.empty(M)
        elif out.shape != (M,) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a contiguous float64 array of shape ({M},)")
        g = state.geometry
        K_A, K_P, lam = self.moduli_arrays()
        C = len(K_A)
        dA = _contiguous_per_cell(state.area_residual, C)
        dP = _contiguous_per_cell(state.perimeter_residual, C)
        if self._dim == 2:
            kernel = _load_kernel("planar_hessian_values")    # (cached after the first call)
            return kernel(self._nb_hess_order, self._nb_hess_starts, self._nb_cell_offsets,
                          K_A, K_P, lam, dA, dP, g.unit, g.length, g.grad_area,
                          g.grad_perimeter, float(scale), out)
        kernel = _load_kernel("sphere_hessian_values")
        c3 = np.ascontiguousarray
        return kernel(self._nb_hess_order, self._nb_hess_starts, self._nb_cell_offsets, K_A, K_P,
                      lam, dA, dP, c3(g.edge), c3(g.unit), c3(g.length), c3(g.grad_area),
                      c3(g.grad_perimeter), c3(g.normal), c3(g.centroid), c3(g.vector_area),
                      _contiguous_per_cell(g.area, C), float(scale), out)

    def hessian(self, r, A0, P0):
        """The exact Hessian ``d^2E / dr dr`` over all vertices as ``scipy.sparse.csc_matrix``
        of shape (dim V, dim V), dof ``dim v + alpha``."""
        if self._assembler is None:
            n = self._n_dof
            self._assembler = CSCAssembler(self._hess_rows, self._hess_cols, (n, n))
        return self._assembler.matrix(self.hessian_values(self.evaluate(r, A0, P0)))


def _local_numbers(s: np.ndarray, unit: np.ndarray, h_cell: np.ndarray, ch) -> np.ndarray:
    """The numbers per corner that the local Hessian terms are linear in, shape (n, dim^2):
    the upper triangle (row-major) of ``M_i = s_i (I - u_i u_i^T)`` of the corner's edge, with
    ``s_i = t_i / l_i``, then the coupling numbers ``h_cell`` (C_chunk, dim (dim - 1) / 2) of its
    cell (planar: ``(M_xx, M_xy, M_yy, h)``). ``s`` is overwritten."""
    n, dim = unit.shape
    x = np.empty((n, dim * dim))
    if dim == 2:
        xz = x.view(np.complex128)                    # (n, 2): M_xx + i M_xy, M_yy + i h
        uz = unit.view(np.complex128).reshape(n)
        sx = np.multiply(s, unit[:, 0])
        np.multiply(s, unit[:, 1], out=s)
        # M_xx + i M_xy = s (uy^2 - i ux uy) = -i s uy (ux + i uy)
        z = np.multiply(uz, s, out=xz[:, 0])
        np.multiply(z, -1j, out=z)
        np.multiply(sx, unit[:, 0], out=x[:, 2])      # M_yy = s ux^2
    else:
        iu, ju = np.triu_indices(dim)
        x[:, :len(iu)] = s[:, None] * ((iu == ju) - unit[:, iu] * unit[:, ju])
    nm = dim * (dim + 1) // 2
    x[:, nm:] = np.take(h_cell, ch.cell, axis=0)
    return x


@functools.lru_cache(maxsize=None)
def _local_weights(k: int, dim: int = 2) -> tuple[np.ndarray, ...]:
    """For a cell of ``k`` corners, the ``k`` constant matrices ``W_a`` of shape
    (2 dim^2, dim^2 k) that map the local numbers (:func:`_local_numbers`) of corners ``a - 1``
    and ``a`` (in that order, cyclic) to the local Hessian terms of the ``dim`` rows
    ``dim a + alpha`` (all ``dim k`` columns each, ``alpha`` major).

    Row ``alpha`` of corner ``a`` gets ``U_{a-1}^T`` in the columns of corner ``a - 1``,
    ``M_a + M_{a-1}`` in those of ``a`` and ``U_a`` in those of ``a + 1``, with
    ``U_i = h B - M_i`` (``h B``: the area coupling block of the cell, antisymmetric, by its
    strictly upper entries; then the edge's).
    """
    nx = dim * dim
    # index of M[i, j] among the upper-triangle numbers, and of B[i, j] (i < j) after them
    mi, bi = {}, {}
    for i in range(dim):
        for j in range(i, dim):
            mi[i, j] = mi[j, i] = len(set(mi.values()))
    nm = dim * (dim + 1) // 2
    for i in range(dim):
        for j in range(i + 1, dim):
            bi[i, j] = nm + len(bi)
    out = []
    for a in range(k):
        w = np.zeros((2 * nx, dim, dim * k))
        for al in range(dim):
            for be in range(dim):
                prev_m, cur_m = mi[al, be], nx + mi[al, be]
                b_sign, b_var = 0, None
                if al < be:
                    b_sign, b_var = 1, nx + bi[al, be]
                elif al > be:
                    b_sign, b_var = -1, nx + bi[be, al]
                pa, na = (a - 1) % k, (a + 1) % k
                # corner a - 1: U_{a-1}^T = -h B - M_{a-1}
                w[prev_m, al, dim * pa + be] += -1
                if b_var is not None:
                    w[b_var, al, dim * pa + be] += -b_sign
                # corner a: M_a + M_{a-1}
                w[cur_m, al, dim * a + be] += 1
                w[prev_m, al, dim * a + be] += 1
                # corner a + 1: U_a = h B - M_a
                w[cur_m, al, dim * na + be] += -1
                if b_var is not None:
                    w[b_var, al, dim * na + be] += b_sign
        w = w.reshape(2 * nx, dim * dim * k)
        w.setflags(write=False)
        out.append(w)
    return tuple(out)


class BoundEnergy:
    """:meth:`VertexEnergy.evaluate` on the compiled path with its arguments bound once: a
    solver's right-hand side, called hundreds of times a segment, without the argument checks,
    the moduli's conversion, the pool and the two result objects of every call.

    ``bound(r, A0, P0)`` takes ``r`` (V, dim) and ``A0``, ``P0`` (C,) as C-contiguous float64
    arrays (unchecked: the caller makes sure, as :meth:`~vertexpulse.model.VertexModel.evaluator`
    does) and returns itself, an :class:`EnergyState` of the last call: ``energy``, ``gradient``,
    ``corner_gradient``, ``area_residual``, ``perimeter_residual`` and ``geometry`` are its
    attributes. **The arrays are the same at every call and the next call overwrites them**
    (what a solver wants of its last evaluation; copy what must outlive it). The numbers are
    those of :meth:`VertexEnergy.evaluate` bit for bit (the same kernel on the same inputs).
    """

    def __init__(self, energy: VertexEnergy):
        self._head, self._tail, self.geometry, vec, cells, grad = energy._compiled_arguments(
            np.empty(energy._compiled_block_size()))
        self._kernel = energy._kernel
        self._C = energy._nb_sizes[1]
        self.energy = math.nan
        self.corner_gradient, self.gradient = vec[4], grad
        self.area_residual, self.perimeter_residual = cells[2], cells[3]

    def per_cell(self, x) -> np.ndarray:
        """``x`` (a scalar or array-like of shape (C,)) as the call takes ``A0`` and ``P0``."""
        return _contiguous_per_cell(x, self._C)

    def __call__(self, r: np.ndarray, A0: np.ndarray, P0: np.ndarray) -> "BoundEnergy":
        self.energy = float(self._kernel(r, *self._head, A0, P0, *self._tail))
        return self
