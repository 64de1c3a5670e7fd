"""Linear response of a relaxed tissue to a small step activity on one cell (paper Sec. IV.A).

A relaxed tissue ``r*`` is an equilibrium, ``g(r*; 0) = 0`` with ``g = dE/dr``. The step activity
on a target cell ``t`` (paper Sec. II) changes one reference value,

.. math::

    A_{0t} \\to (1 - \\alpha) A_{0t} \\quad\\text{(medial, "A")}, \\qquad
    P_{0t} \\to (1 - \\alpha) P_{0t} \\quad\\text{(perimeter, "P")},

and the new equilibrium ``r* + dr`` solves ``g(r* + dr; alpha) = 0``. To first order in ``alpha``
and ``dr``,

.. math::

    g(r^*; 0) + H\\, \\delta r + \\alpha\\, \\partial g / \\partial \\alpha = 0
    \\quad\\Longrightarrow\\quad
    \\delta r = -\\alpha\\, H^+ \\, \\partial g / \\partial \\alpha ,

with ``H = d^2E/dr dr`` at ``r*`` and, from ``g = sum_c K_A (A_c - A_0c) grad A_c + K_P (P_c -
P_0c) grad P_c + J grad L``,

.. math::

    \\frac{\\partial g}{\\partial \\alpha} = -K_A \\frac{d A_{0t}}{d\\alpha} \\nabla A_t
        = + K_A A_{0t} \\nabla A_t \\quad\\text{(medial)}, \\qquad
    \\frac{\\partial g}{\\partial \\alpha} = + K_P P_{0t} \\nabla P_t \\quad\\text{(perimeter)}.

Sign: ``grad A_t`` points out of the target cell, so with ``H >= 0`` the first-order area change
``dA_t = grad A_t . dr = -alpha K_A A_0t grad A_t^T H^+ grad A_t <= 0``: a medial contraction
always shrinks its cell to first order (``R >= 0``). The perimeter activity's ``dA_t = -alpha K_P
P_0t grad A_t^T H^+ grad P_t`` has no sign fixed in advance.

``H`` is singular: the energy of a periodic tissue does not change under a rigid translation (two
exact zero modes; an open patch adds the rotation, three). ``H^+`` is the SVD pseudo-inverse with
the singular values below ``rcond * sigma_max`` cut, which removes those modes: ``dr`` has no net
translation, and ``H dr = -alpha dg/dalpha`` holds on the range of ``H`` (``dg/dalpha`` is
orthogonal to the translations, since every area and perimeter is translation invariant, so the
projection does nothing there). More cut singular values than the expected zero modes mean a
*degenerate* equilibrium: at ``j = 0`` the un-relaxed tissue already has ``A = A0`` and ``P = P0``
for every cell, ``E = 0`` is an exact minimum, ``H = G^T K G`` with ``G`` the ``2C x 2V`` matrix of
the area and perimeter gradients, and its rank is ``2C - 1`` (the areas of a periodic tissue sum to
the box area): ``2V - 2C + 1`` zero modes (97 for 48 three-fold cells, ``V = 2C``). There the
linear problem still fixes every area and perimeter change (``dA_t = -alpha A_0t (1 - 1/C)`` for
the medial activity, ``dA = 0`` and ``dP_t = -alpha P_0t`` for the perimeter one), but not the
shapes: ``Q`` of the minimum-norm solution is one arbitrary choice among a continuum. Such points
are flagged, not dropped (:attr:`LinearResponse.degenerate`); so are relaxed states with negative
curvature directions (:attr:`LinearResponse.n_negative`, a saddle, not a minimum).

The relaxed state of the paper's protocol (``t_relax = 1``) is in general *not* an exact
equilibrium; the residual force ``max |g(r*)|`` is reported (:attr:`LinearResponse.force_residual`)
and the term ``g(r*; 0)`` is left out, as the model note asks: ``dr`` is the response to the
activity alone.

Observables of the target cell (paper Sec. IV): ``R = (A_relax - A) / A_relax`` and
``Q = (b/a)_relax - (b/a)``. Two versions are returned:

- ``R``, ``Q``: the geometry evaluated at ``r* + dr`` (what the maps of the study use, as the
  model note says);
- ``R_linear``, ``Q_linear``: first order in ``alpha`` exactly, ``R_linear = -grad A_t . dr /
  A_relax`` (``grad A`` is exact) and ``Q_linear = -d(b/a)/d eps`` along ``r* + eps dr`` at
  ``eps = 0`` (a five-point central difference, exact for polynomials of degree 4, here accurate
  to about 1e-12). They differ from ``R``, ``Q`` by ``O(alpha^2)``.

References
----------
Pérez-Verdugo, Reig, Cerda, Concha & Soto, arXiv:2106.00824, Sec. IV.A and Eq. (1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vertexpulse.model.model import VertexModel
from vertexpulse.physics.activity import Protocol
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.physics.shape import anisotropy
from vertexpulse.solve.driver import integrate
from vertexpulse.solve.options import SolverOptions
from vertexpulse.space.polygon import cell_areas, polygon_geometry

__all__ = [
    "QUANTITIES", "PseudoInverse", "LinearResponse", "pseudo_inverse", "expected_zero_modes",
    "activity_rhs", "linear_response", "tissue_linear_response", "translation_modes",
    "nonlinear_response",
]

#: The two activities: medial (``A0`` of the target) and perimeter (``P0`` of the target).
QUANTITIES = ("A", "P")

#: Default cut-off of the pseudo-inverse, relative to the largest singular value. The smallest
#: physical singular value of the 48-cell tissues at ``j >= 0.01`` is above ``1e-6 sigma_max``;
#: exact zero modes sit at ``1e-16 sigma_max``.
RCOND = 1e-10


def _check_quantity(quantity: str) -> str:
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES} (medial, perimeter), got "
                         f"{quantity!r}")
    return quantity


def expected_zero_modes(energy: VertexEnergy) -> int:
    """Exact zero modes of the Hessian of any configuration: 2 translations in a periodic box,
    2 translations and the rotation for a free open patch, none when some vertex is prescribed."""
    tissue = energy.tissue
    if len(tissue.prescribed):
        return 0
    return 2 if tissue.space.periodic else 3


def translation_modes(n_vertices: int) -> np.ndarray:
    """Orthonormal rigid translations of ``n_vertices`` planar vertices, shape (2V, 2)."""
    t = np.zeros((2 * n_vertices, 2))
    t[0::2, 0] = t[1::2, 1] = 1.0 / np.sqrt(n_vertices)
    return t


@dataclass(frozen=True, eq=False)
class PseudoInverse:
    """SVD pseudo-inverse of a symmetric matrix with a relative cut-off.

    Attributes
    ----------
    singular_values : ndarray of shape (n,)
        All singular values, descending.
    U, Vt : ndarray of shape (n, k) and (k, n)
        The kept singular vectors.
    rcond : float
        Cut-off relative to ``sigma_max``.
    n_cut : int
        Singular values below ``rcond * sigma_max`` (removed).
    n_expected : int
        Zero modes the symmetry alone explains (translations, rotation).
    n_negative : int
        Eigenvalues below ``-rcond * sigma_max`` (directions of negative curvature).
    """

    singular_values: np.ndarray
    U: np.ndarray
    Vt: np.ndarray
    rcond: float
    n_cut: int
    n_expected: int
    n_negative: int

    @property
    def degenerate(self) -> bool:
        """More singular values cut than the expected zero modes (a degenerate minimum, e.g.
        ``j = 0``, or a floppy tissue)."""
        return self.n_cut > self.n_expected

    @property
    def sigma_max(self) -> float:
        return float(self.singular_values[0])

    @property
    def sigma_kept_min(self) -> float:
        """Smallest kept singular value (0 when none is kept)."""
        k = len(self.singular_values) - self.n_cut
        return float(self.singular_values[k - 1]) if k else 0.0

    @property
    def sigma_cut_max(self) -> float:
        """Largest cut singular value (0 when none is cut)."""
        return float(self.singular_values[len(self.singular_values) - self.n_cut]) \
            if self.n_cut else 0.0

    def solve(self, B: np.ndarray) -> np.ndarray:
        """``H^+ B`` for right-hand sides ``B`` of shape (n,) or (n, m)."""
        k = len(self.singular_values) - self.n_cut
        s = self.singular_values[:k]
        return self.Vt.T @ ((self.U.T @ B) / (s[:, None] if np.ndim(B) == 2 else s))

    def project(self, B: np.ndarray) -> np.ndarray:
        """Orthogonal projection of ``B`` on the range of ``H`` (kept left singular vectors)."""
        return self.U @ (self.U.T @ B)


def pseudo_inverse(H, rcond: float = RCOND, n_expected: int = 2) -> PseudoInverse:
    """SVD pseudo-inverse of a symmetric matrix (dense or scipy sparse).

    Parameters
    ----------
    H : ndarray or sparse matrix of shape (n, n)
        Symmetric (a Hessian).
    rcond : float
        Singular values below ``rcond * sigma_max`` are cut.
    n_expected : int
        Exact zero modes expected from symmetry; :attr:`PseudoInverse.degenerate` tells when more
        are cut.

    Notes
    -----
    ``numpy.linalg.svd`` of the dense matrix (``O(n^3)``; 192 x 192 for 48 cells takes about a
    millisecond). The singular values of a symmetric matrix are the moduli of its eigenvalues, so
    the SVD cannot see a negative curvature; the eigenvalues (``numpy.linalg.eigvalsh``) give the
    count :attr:`PseudoInverse.n_negative`.
    """
    Hd = H.toarray() if hasattr(H, "toarray") else np.asarray(H, dtype=float)
    Hd = 0.5 * (Hd + Hd.T)
    U, s, Vt = np.linalg.svd(Hd)
    smax = float(s[0]) if s.size else 0.0
    cut = s < rcond * smax if smax > 0 else np.ones_like(s, dtype=bool)
    k = int((~cut).sum())
    lam = np.linalg.eigvalsh(Hd)
    n_neg = int((lam < -rcond * smax).sum()) if smax > 0 else 0
    return PseudoInverse(s, U[:, :k].copy(), Vt[:k].copy(), float(rcond), int(cut.sum()),
                         int(n_expected), n_neg)


def activity_rhs(energy: VertexEnergy, r: np.ndarray, A0: np.ndarray, P0: np.ndarray,
                 targets, quantity: str, geometry=None) -> np.ndarray:
    """``dg/dalpha`` of the step activity on each target, as columns.

    Parameters
    ----------
    energy : VertexEnergy
    r : ndarray of shape (V, 2)
        Vertex positions.
    A0, P0 : ndarray of shape (C,)
        Reference values before the activity (``X0`` in the formula).
    targets : array_like of int, shape (n,)
    quantity : {"A", "P"}
    geometry : PolygonGeometry, optional
        The geometry at ``r`` if already computed.

    Returns
    -------
    ndarray of shape (2V, n)
        Column ``k``: ``K_A A0_t grad A_t`` (medial) or ``K_P P0_t grad P_t`` (perimeter) of cell
        ``t = targets[k]`` over the vertex dofs ``2 v + alpha``.
    """
    _check_quantity(quantity)
    topo = energy.topology
    if geometry is None:
        geometry = polygon_geometry(energy.corner_positions(r), topo)
    targets = np.atleast_1d(np.asarray(targets, dtype=np.int64))
    if quantity == "A":
        grad, scale = geometry.grad_area, energy.K_A * np.asarray(A0, dtype=float)
    else:
        grad, scale = geometry.grad_perimeter, energy.K_P * np.asarray(P0, dtype=float)
    off = topo.cell_offsets
    B = np.zeros((2 * topo.n_vertices, len(targets)))
    for k, t in enumerate(targets):
        corners = np.arange(off[t], off[t + 1])
        v = topo.corner_vertex[corners]
        np.add.at(B[:, k], 2 * v, scale[t] * grad[corners, 0])
        np.add.at(B[:, k], 2 * v + 1, scale[t] * grad[corners, 1])
    return B


@dataclass(frozen=True, eq=False)
class LinearResponse:
    """Linear response of one relaxed tissue to the step activity on each of several targets.

    Attributes
    ----------
    targets : ndarray of int, shape (n,)
    quantity : {"A", "P"}
    alpha : float
    displacement : ndarray of shape (n, V, 2)
        ``dr`` per target.
    R, Q : ndarray of shape (n,)
        Net contraction and change of anisotropy of the target, from the geometry at
        ``r* + dr`` (the study's maps use these).
    R_linear, Q_linear : ndarray of shape (n,)
        The same to first order in ``alpha`` exactly (linearised geometry).
    area_relax, anisotropy_relax : ndarray of shape (n,)
        ``A`` and ``b/a`` of the target at ``r*``.
    inverted : ndarray of bool, shape (n,)
        Some cell has a non-positive area at ``r* + dr`` (the linear step is far too large
        there; ``Q`` of an inverted target is NaN).
    max_displacement : ndarray of shape (n,)
        ``max |dr|`` over the vertex coordinates.
    residual : ndarray of shape (n,)
        ``|H dr + alpha P_range dg/dalpha| / |alpha dg/dalpha|`` (relative, 2-norm), ``P_range``
        the projection on the range of ``H``.
    projected_fraction : ndarray of shape (n,)
        ``|(I - P_range) dg/dalpha| / |dg/dalpha|``: the part of the right-hand side the cut modes
        remove (round-off unless the equilibrium is degenerate in a way ``dg/dalpha`` sees).
    n_cut, n_expected, n_negative : int
        See :class:`PseudoInverse`.
    degenerate : bool
        ``n_cut > n_expected``.
    sigma_max, sigma_kept_min, sigma_cut_max : float
    force_residual : float
        ``max |dE/dr|`` at ``r*``: how far the relaxed state is from an equilibrium.
    """

    targets: np.ndarray
    quantity: str
    alpha: float
    displacement: np.ndarray
    R: np.ndarray
    Q: np.ndarray
    R_linear: np.ndarray
    Q_linear: np.ndarray
    area_relax: np.ndarray
    anisotropy_relax: np.ndarray
    inverted: np.ndarray
    max_displacement: np.ndarray
    residual: np.ndarray
    projected_fraction: np.ndarray
    n_cut: int
    n_expected: int
    n_negative: int
    degenerate: bool
    sigma_max: float
    sigma_kept_min: float
    sigma_cut_max: float
    force_residual: float


def _free_dofs(energy: VertexEnergy) -> np.ndarray:
    free = energy.tissue.free
    return np.stack([2 * free, 2 * free + 1], axis=1).ravel()


def tissue_linear_response(energy: VertexEnergy, r_relax: np.ndarray, A0: np.ndarray,
                           P0: np.ndarray, alpha: float = 0.1, rcond: float = RCOND, targets=None,
                           quantities=QUANTITIES, shape_method: str = "area",
                           pinv: PseudoInverse | None = None) -> dict[str, LinearResponse]:
    """Linear response to every target and activity from one SVD of the Hessian.

    Parameters
    ----------
    energy : VertexEnergy
    r_relax : ndarray of shape (V, 2)
        Relaxed vertex positions ``r*``.
    A0, P0 : ndarray of shape (C,)
        Reference values at ``r*`` (before the activity).
    alpha : float
        Activity ``alpha_A`` or ``alpha_P`` (the model note's default for this analysis, 0.1).
    rcond : float
        Cut-off of the pseudo-inverse relative to ``sigma_max``.
    targets : array_like of int, optional
        Target cells (default: every cell in turn).
    quantities : sequence of {"A", "P"}
    shape_method : str
        Ellipse definition for ``Q`` (:func:`vertexpulse.physics.shape.anisotropy`).
    pinv : PseudoInverse, optional
        Reuse a decomposition of the Hessian at ``r*`` over the free dofs.

    Returns
    -------
    dict
        ``{quantity: LinearResponse}``.

    Notes
    -----
    The Hessian over the free dofs is decomposed once; all targets and activities are one
    product ``H^+ B`` with ``B`` the ``(2V_free, n_targets * n_quantities)`` matrix of
    right-hand sides ``dg/dalpha`` (:func:`activity_rhs`). See the module docstring for the
    formula, its sign and the degenerate cases.
    """
    r = np.asarray(r_relax, dtype=float).reshape(-1, 2)
    A0 = np.asarray(A0, dtype=float)
    P0 = np.asarray(P0, dtype=float)
    topo = energy.topology
    C, V = topo.n_cells, topo.n_vertices
    targets = np.arange(C) if targets is None else np.atleast_1d(
        np.asarray(targets, dtype=np.int64))
    quantities = tuple(_check_quantity(q) for q in quantities)
    state = energy.evaluate(r, A0, P0)
    geo = state.geometry
    dof = _free_dofs(energy)
    if pinv is None:
        H = energy.hessian(r, A0, P0)[dof][:, dof]
        pinv = pseudo_inverse(H, rcond, expected_zero_modes(energy))
    else:
        H = None
    blocks = [activity_rhs(energy, r, A0, P0, targets, q, geo) for q in quantities]
    B = np.concatenate(blocks, axis=1)[dof]                       # (n_free_dof, m)
    X = -alpha * pinv.solve(B)
    if H is None:
        H = energy.hessian(r, A0, P0)[dof][:, dof]
    Hd = H.toarray()
    aB = alpha * B
    res = np.linalg.norm(Hd @ X + pinv.project(aB), axis=0)
    scale = np.linalg.norm(aB, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        residual = res / scale
        projected = np.linalg.norm(B - pinv.project(B), axis=0) / np.linalg.norm(B, axis=0)
    force = float(np.abs(state.gradient[energy.tissue.free]).max())
    corners0 = energy.corner_positions(r)
    q_relax = anisotropy(corners0, topo, shape_method)
    out = {}
    n = len(targets)
    for iq, q in enumerate(quantities):
        cols = slice(iq * n, (iq + 1) * n)
        disp = np.zeros((n, V, 2))
        full = np.zeros((n, 2 * V))
        full[:, dof] = X[:, cols].T
        disp[:] = full.reshape(n, V, 2)
        R = np.empty(n)
        Q = np.empty(n)
        R_lin = np.empty(n)
        Q_lin = np.empty(n)
        inverted = np.zeros(n, dtype=bool)
        for k, t in enumerate(targets):
            d = disp[k]
            pc = energy.corner_positions(r + d)
            A_t = geo.area[t]
            areas = cell_areas(pc, topo)
            inverted[k] = bool((areas <= 0).any())
            R[k] = (A_t - areas[t]) / A_t
            if areas[t] > 0:
                with np.errstate(invalid="ignore", divide="ignore"):
                    Q[k] = q_relax[t] - anisotropy(pc, topo, shape_method)[t]
            else:
                Q[k] = np.nan
            dA = float(np.sum(geo.grad_area[topo.cell_offsets[t]:topo.cell_offsets[t + 1]]
                              * d[topo.corner_vertex[topo.cell_offsets[t]:
                                                     topo.cell_offsets[t + 1]]]))
            R_lin[k] = -dA / A_t
            Q_lin[k] = -_directional_derivative(energy, r, d, t, shape_method)
        out[q] = LinearResponse(
            targets=targets.copy(), quantity=q, alpha=float(alpha), displacement=disp, R=R, Q=Q,
            R_linear=R_lin, Q_linear=Q_lin, area_relax=geo.area[targets].copy(),
            anisotropy_relax=q_relax[targets].copy(), inverted=inverted,
            max_displacement=np.abs(disp).max(axis=(1, 2)), residual=residual[cols].copy(),
            projected_fraction=projected[cols].copy(), n_cut=pinv.n_cut,
            n_expected=pinv.n_expected, n_negative=pinv.n_negative, degenerate=pinv.degenerate,
            sigma_max=pinv.sigma_max, sigma_kept_min=pinv.sigma_kept_min,
            sigma_cut_max=pinv.sigma_cut_max, force_residual=force)
    return out


def _directional_derivative(energy, r, d, cell, shape_method, h=1e-3):
    """``d(b/a)_cell / d eps`` along ``r + eps d`` at 0: five-point central difference whose
    largest vertex step is ``h`` (error ``O(h^4)``, exact for quartic polynomials)."""
    scale = float(np.abs(d).max())
    if scale == 0.0:
        return 0.0
    eps = h / scale
    topo = energy.topology

    def q(e):
        return anisotropy(energy.corner_positions(r + e * d), topo, shape_method)[cell]

    return (8.0 * (q(eps) - q(-eps)) - (q(2 * eps) - q(-2 * eps))) / (12.0 * eps)


def linear_response(energy: VertexEnergy, r_relax: np.ndarray, A0: np.ndarray, P0: np.ndarray,
                    target, quantity: str, alpha: float = 0.1, rcond: float = RCOND,
                    shape_method: str = "area",
                    pinv: PseudoInverse | None = None) -> LinearResponse:
    """Linear response ``dr = -alpha H^+ dg/dalpha`` to the step activity on ``target``.

    Parameters
    ----------
    energy : VertexEnergy
    r_relax : ndarray of shape (V, 2)
        Relaxed positions ``r*``.
    A0, P0 : ndarray of shape (C,)
        Reference values at ``r*``.
    target : int or array_like of int
        Target cell(s), each handled on its own.
    quantity : {"A", "P"}
        Medial (``A0_t -> (1 - alpha) A0_t``) or perimeter activity.
    alpha : float
    rcond : float
        Pseudo-inverse cut-off relative to ``sigma_max``.
    shape_method : str
    pinv : PseudoInverse, optional
        Reuse the decomposition (see :func:`tissue_linear_response`, which does all targets and
        both activities from one SVD).

    Returns
    -------
    LinearResponse

    Notes
    -----
    See the module docstring: ``dg/dalpha = K_A A0_t grad A_t`` (medial) or ``K_P P0_t grad
    P_t`` (perimeter), ``R = (A_relax - A)/A_relax`` and ``Q = (b/a)_relax - (b/a)`` at
    ``r* + dr``; ``R_linear``, ``Q_linear`` to first order.
    """
    return tissue_linear_response(energy, r_relax, A0, P0, alpha, rcond, target, (quantity,),
                                  shape_method, pinv)[quantity]


def nonlinear_response(tissue, energy: VertexEnergy, y_relax: np.ndarray, target: int,
                       quantity: str, alpha: float, *, t_relax: float = 1.0,
                       t_final: float = 200.0, options=None, shape_method: str = "area"):
    """The full nonlinear dynamics after a step activity, for comparison with the linear answer.

    Parameters
    ----------
    tissue : Tissue
        The generated (un-relaxed) tissue: its areas and perimeters are ``A0(0)``, ``P0(0)``.
    energy : VertexEnergy
    y_relax : ndarray of shape (2 V_free,)
        Relaxed state at ``t_relax`` (``VertexModel`` state: the free vertices, flattened).
    target : int
    quantity : {"A", "P"}
    alpha : float
        Step ``alpha_A`` or ``alpha_P`` (0 gives the control run without activity).
    t_relax, t_final : float
        Absolute times of the step and of the end (late enough to re-equilibrate).
    options : SolverOptions, optional
        Default: CVODE BDF, sparse, ``rtol = atol = 1e-11``.
    shape_method : str

    Returns
    -------
    r_final : ndarray of shape (V, 2)
        Vertex positions at ``t_final``.
    trajectory : Trajectory
        The run (``status`` tells a failure; nothing is raised).
    """
    _check_quantity(quantity)
    if options is None:
        options = SolverOptions(method="cvode-bdf", linear_solver="sparse", rtol=1e-11,
                                atol=1e-11)
    kw = {"alpha_A": alpha} if quantity == "A" else {"alpha_P": alpha}
    protocol = Protocol(t_final=t_final, t_relax=t_relax,
                        target_cells=(int(target),) if alpha else (), **kw)
    model = VertexModel(tissue, energy, protocol)
    traj = integrate(model, options, [t_final], t_start=t_relax, y0=y_relax)
    r = model.positions(t_final, traj.states[-1]).copy() if traj.success else None
    return r, traj
