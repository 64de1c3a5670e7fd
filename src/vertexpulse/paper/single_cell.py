"""The isolated active hexagonal cell under affine deformations (paper Sec. III).

A regular pointy-top hexagon of side ``a`` centred at the origin
(:func:`vertexpulse.tissue.builders.hexagon`, vertices ``r0``) is deformed affinely, ``r -> F r0``
with
``F = I + U`` and

.. math::

    U = v_1 U_1 + v_2 U_2 + v_3 U_3 + v_4 U_4, \\quad
    U_1 = \\begin{pmatrix}-1&0\\\\0&1\\end{pmatrix},\\;
    U_2 = \\begin{pmatrix}0&1\\\\1&0\\end{pmatrix},\\;
    U_3 = \\begin{pmatrix}0&-1\\\\1&0\\end{pmatrix},\\;
    U_4 = \\begin{pmatrix}-1&0\\\\0&-1\\end{pmatrix}

(deviatoric, pure shear, rotation, contraction; paper Eq. 3). Conventions (model note,
"Protocols: single hexagon"):

- Passive references ``A_ref = 3 sqrt(3) a^2 / 2`` and ``P_ref = 6 a`` (the undeformed hexagon).
  Activity changes the references of the energy only: ``A0 = (1 - alpha_A) A_ref``,
  ``P0 = (1 - alpha_P) P_ref``. Write ``beta = 1 - alpha_A`` and ``gamma = 1 - alpha_P``.
- ``E(F) = K_A/2 (A - A0)^2 + K_P/2 (P - P0)^2 + J P`` with ``A = A_ref det F`` (signed
  shoelace area of the deformed polygon) and ``P = sum_k |F e_k|`` over the six edges
  ``e_k`` of ``r0``: the ``J`` term counts each of the cell's six edges once.
- ``e(v) = [E(F) - E(I)] / E_hat`` with ``E_hat = K_A A_ref^2 / 2``: both energies use the
  *active* references, so ``e`` is the energy released (``e < 0``) by deforming the undeformed
  hexagon after the activity step. ``K_P = p a^2 K_A`` and ``J = j a^3 K_A``, so ``e``
  depends on ``p, j, alpha_A, alpha_P`` only.

Gauge. ``A`` and every ``|F e_k|`` depend on ``F`` only through ``C = F^T F``, so ``E(Q S) = E(S)``
for any rotation ``Q`` (right polar decomposition ``F = Q S``, ``S`` symmetric positive definite):
the rotation amplitude ``v3`` is a gauge. We fix it by minimising over symmetric ``F`` (``v3 = 0``,
``S = I + v1 U1 + v2 U2 + v4 U4`` positive definite) and report ``v1, v2, v4``, the size
``s = sqrt(v1^2 + v2^2)`` of the deviatoric + shear part, the principal stretches
``sigma_{1,2} = (1 - v4) +- s``, the contraction ``R`` and the change of anisotropy ``Q_c``.

Closed forms (derived in :func:`isotropic_branch`, :func:`instability_threshold` and
:func:`anisotropic_branch`). With ``kappa = 16 p / 3 = K_P P_ref^2 / (K_A A_ref^2)`` and
``tau = 8 j / 9 = J P_ref / (K_A A_ref^2)``:

- isotropic branch ``F = lambda I`` (``v4 = 1 - lambda``):
  ``e(lambda) = (lambda^2 - beta)^2 + kappa (lambda - gamma)^2 + 2 tau lambda - e(1)``, stationary
  where ``9 lambda^3 + (24 p - 9 beta) lambda + 4 (j - 6 p gamma) = 0``;
- its second variation along ``U1`` (and, by hexagonal symmetry, ``U2``) is
  ``e_dev = -4 (lambda^2 - beta) + [kappa (lambda - gamma) + tau] / lambda``, which on the branch
  equals ``-6 (lambda^2 - beta)``: the isotropic cell is unstable exactly when its area exceeds
  the active reference area, i.e. when its net line tension ``K_P (P - P0) + J`` is negative;
- threshold ``j_c = 6 p (gamma - sqrt(beta))``: anisotropic for ``j < j_c``. Medial activity
  ``alpha_A = 0.5``: ``j_c = 6 (1 - 1/sqrt 2) p = 1.7574 p``; perimeter activity: ``j_c < 0``,
  never anisotropic;
- for ``j < j_c`` the minimum has ``A = A0`` and ``P = P0 - J / K_P`` exactly, for every orientation
  of the stretch: the minimum energy is exactly independent of the orientation (degenerate),
  while the stretches that realise it depend weakly on it.

References
----------
Pérez-Verdugo, Reig, Cerda, Concha & Soto, arXiv:2106.00824, Sec. III and Eq. (3).
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from vertexpulse.model.model import VertexModel
from vertexpulse.physics.activity import Protocol
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.physics.shape import fit_ellipse
from vertexpulse.solve.driver import integrate
from vertexpulse.solve.options import SolverOptions, T1Options
from vertexpulse.space.polygon import cell_areas, cell_perimeters
from vertexpulse.tissue.builders import hexagon

__all__ = [
    "MODES", "MODE_NAMES", "SingleCell", "deformation_gradient", "mode_amplitudes",
    "right_polar", "polar_gauge", "stretch_matrix", "principal_stretches", "IsotropicBranch",
    "isotropic_branch", "isotropic_cubic", "instability_threshold", "AnisotropicBranch",
    "anisotropic_branch", "ClosedFormMinimum", "closed_form_minimum", "collapse_infimum",
    "OrientationScan", "orientation_scan", "SingleCellMinimum", "minimise", "minimise_all_modes",
    "default_starts", "FREE_KINDS", "FreeHexagonShape", "free_hexagon_shape",
    "FreeMinimumFamily", "free_minimum_family", "MINIMISERS", "load_minimiser",
]

#: The four affine modes of paper Eq. (3), shape (4, 2, 2).
MODES = np.array([[[-1.0, 0.0], [0.0, 1.0]],      # U1 deviatoric
                  [[0.0, 1.0], [1.0, 0.0]],       # U2 pure shear
                  [[0.0, -1.0], [1.0, 0.0]],      # U3 rotation
                  [[-1.0, 0.0], [0.0, -1.0]]])    # U4 contraction
MODES.setflags(write=False)
MODE_NAMES = ("deviatoric", "shear", "rotation", "contraction")

#: Edge directions of the pointy-top hexagon (each carried by two opposite edges).
_EDGE_ANGLES = np.array([np.pi / 6, np.pi / 2, 5 * np.pi / 6])
_GAUGE = (0, 1, 3)                  # the modes kept in the symmetric gauge (v3 = 0)
_D2_DET = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, -1.0, 0.0], [0.0, -1.0, 0.0, 0.0],
                    [1.0, 0.0, 0.0, 0.0]])  # d^2 det F / df df, f = (F11, F12, F21, F22)


# ================================================================================================
# the deformation
# ================================================================================================
def deformation_gradient(v) -> np.ndarray:
    """``F = I + sum_k v_k U_k``.

    Parameters
    ----------
    v : array_like of shape (..., 4)
        Mode amplitudes ``(v1, v2, v3, v4)``.

    Returns
    -------
    ndarray of shape (..., 2, 2)
    """
    v = np.asarray(v, dtype=float)
    return np.eye(2) + np.einsum("...k,kab->...ab", v, MODES)


def mode_amplitudes(F) -> np.ndarray:
    """The amplitudes ``v`` with ``I + sum v_k U_k = F`` (the modes span all 2x2 matrices).

    ``v1 = (F22 - F11)/2``, ``v2 = (F12 + F21)/2``, ``v3 = (F21 - F12)/2``,
    ``v4 = 1 - (F11 + F22)/2``; shape (..., 4).
    """
    F = np.asarray(F, dtype=float)
    return np.stack([0.5 * (F[..., 1, 1] - F[..., 0, 0]), 0.5 * (F[..., 0, 1] + F[..., 1, 0]),
                     0.5 * (F[..., 1, 0] - F[..., 0, 1]),
                     1.0 - 0.5 * (F[..., 0, 0] + F[..., 1, 1])], axis=-1)


def right_polar(F) -> tuple[np.ndarray, np.ndarray]:
    """Right polar decomposition ``F = Q S`` of a 2x2 matrix with ``det F > 0``.

    Returns
    -------
    Q : ndarray of shape (2, 2)
        Rotation.
    S : ndarray of shape (2, 2)
        Symmetric positive definite stretch, ``S = sqrt(F^T F)``.

    Notes
    -----
    For a 2x2 ``C = F^T F``, ``sqrt(C) = (C + sqrt(det C) I) / sqrt(tr C + 2 sqrt(det C))``.
    """
    F = np.asarray(F, dtype=float)
    det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    if not det > 0:
        raise ValueError(f"right_polar needs det F > 0 (an uninverted cell), got {det:g}")
    C = F.T @ F
    rd = math.sqrt(C[0, 0] * C[1, 1] - C[0, 1] * C[1, 0])
    S = (C + rd * np.eye(2)) / math.sqrt(C[0, 0] + C[1, 1] + 2 * rd)
    S = 0.5 * (S + S.T)
    Q = F @ np.linalg.inv(S)
    return Q, S


def polar_gauge(v) -> tuple[np.ndarray, float]:
    """Gauge-fix mode amplitudes: ``I + U = Q(theta) S`` -> the amplitudes of ``S`` (``v3 = 0``).

    Parameters
    ----------
    v : array_like of shape (4,)

    Returns
    -------
    v_sym : ndarray of shape (4,)
        Amplitudes of the stretch ``S`` (``v_sym[2] == 0``); ``e(v_sym) == e(v)``.
    theta : float
        Angle of the rotation ``Q`` in radians (the gauge that was removed).
    """
    Q, S = right_polar(deformation_gradient(v))
    vs = mode_amplitudes(S)
    vs[2] = 0.0
    return vs, float(math.atan2(Q[1, 0], Q[0, 0]))


def stretch_matrix(sigma1, sigma2, phi) -> np.ndarray:
    """``S = R(phi) diag(sigma1, sigma2) R(phi)^T``: stretch ``sigma1`` along the direction at
    angle ``phi`` (radians, from the x axis) and ``sigma2`` across it; broadcasts, shape
    (..., 2, 2)."""
    s1, s2, ph = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (sigma1, sigma2, phi)))
    c, s = np.cos(ph), np.sin(ph)
    S = np.empty(s1.shape + (2, 2))
    S[..., 0, 0] = s1 * c * c + s2 * s * s
    S[..., 1, 1] = s1 * s * s + s2 * c * c
    S[..., 0, 1] = S[..., 1, 0] = (s1 - s2) * c * s
    return S


def principal_stretches(v) -> tuple[float, float, float]:
    """Principal stretches ``sigma1 >= sigma2`` of ``I + U`` (via :func:`polar_gauge`) and the
    angle ``phi`` of the major axis in ``[0, pi)`` (``phi = 0``: along x, across the flat
    sides of the pointy-top hexagon; ``phi = pi/6``: towards a vertex). For the gauge-fixed
    amplitudes ``sigma = (1 - v4) +- s`` and ``phi = atan2(v2, -v1) / 2``."""
    vs, _ = polar_gauge(v)
    s = math.hypot(vs[0], vs[1])
    lam = 1.0 - vs[3]
    phi = 0.5 * math.atan2(vs[1], -vs[0]) % np.pi if s > 0 else 0.0
    return lam + s, lam - s, phi


# ================================================================================================
# the energy
# ================================================================================================
@dataclass(frozen=True)
class SingleCell:
    """The isolated hexagonal cell with its parameters (units ``K_A``, ``a``).

    Parameters
    ----------
    p : float
        ``K_P / (a^2 K_A)``, positive.
    j : float
        ``J / (a^3 K_A)``, non-negative.
    alpha_A, alpha_P : float
        Medial and perimeter activity: ``A0 = (1 - alpha_A) A_ref``, ``P0 = (1 - alpha_P) P_ref``.
    side : float
        Hexagon side ``a``.
    K_A : float
        Area modulus.

    Notes
    -----
    ``e`` (:meth:`energy`) does not depend on ``side`` or ``K_A``; they are here so that the
    energy can be checked against :class:`~vertexpulse.physics.energy.VertexEnergy` in physical
    units.
    """

    p: float
    j: float
    alpha_A: float = 0.0
    alpha_P: float = 0.0
    side: float = 1.0
    K_A: float = 1.0

    def __post_init__(self):
        if not self.p > 0:
            raise ValueError(f"p must be positive, got {self.p}")
        if not self.j >= 0:
            raise ValueError(f"j must be non-negative, got {self.j}")
        for name in ("alpha_A", "alpha_P"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"{name} must lie in [0, 1), got {getattr(self, name)}")

    # ---------------------------------------------------------------- parameters
    @property
    def K_P(self) -> float:
        return self.p * self.side ** 2 * self.K_A

    @property
    def J(self) -> float:
        return self.j * self.side ** 3 * self.K_A

    @property
    def A_ref(self) -> float:
        """Passive reference area ``3 sqrt(3) a^2 / 2`` (the undeformed hexagon)."""
        return 1.5 * math.sqrt(3.0) * self.side ** 2

    @property
    def P_ref(self) -> float:
        """Passive reference perimeter ``6 a``."""
        return 6.0 * self.side

    @property
    def A0(self) -> float:
        """Active reference area ``(1 - alpha_A) A_ref``."""
        return (1.0 - self.alpha_A) * self.A_ref

    @property
    def P0(self) -> float:
        """Active reference perimeter ``(1 - alpha_P) P_ref``."""
        return (1.0 - self.alpha_P) * self.P_ref

    @property
    def beta(self) -> float:
        return 1.0 - self.alpha_A

    @property
    def gamma(self) -> float:
        return 1.0 - self.alpha_P

    @property
    def kappa(self) -> float:
        """``K_P P_ref^2 / (K_A A_ref^2) = 16 p / 3``."""
        return self.K_P * self.P_ref ** 2 / (self.K_A * self.A_ref ** 2)

    @property
    def tau(self) -> float:
        """``J P_ref / (K_A A_ref^2) = 8 j / 9``."""
        return self.J * self.P_ref / (self.K_A * self.A_ref ** 2)

    @property
    def energy_scale(self) -> float:
        """``E_hat = K_A A_ref^2 / 2``."""
        return 0.5 * self.K_A * self.A_ref ** 2

    @cached_property
    def reference_vertices(self) -> np.ndarray:
        """Vertices ``r0`` of the undeformed hexagon, shape (6, 2) (:func:`builders.hexagon`)."""
        return np.array(_undeformed(self.side).tissue.vertices)

    @cached_property
    def edges(self) -> np.ndarray:
        """Edge vectors ``e_k = r0_{k+1} - r0_k``, shape (6, 2)."""
        r0 = self.reference_vertices
        return np.roll(r0, -1, axis=0) - r0

    @cached_property
    def _E_undeformed(self) -> float:
        return self._raw_energy(self.A_ref, self.P_ref)

    def _raw_energy(self, A, P):
        return (0.5 * self.K_A * (A - self.A0) ** 2 + 0.5 * self.K_P * (P - self.P0) ** 2
                + self.J * P)

    # ---------------------------------------------------------------- energy of F
    def area_perimeter(self, F) -> tuple[np.ndarray, np.ndarray]:
        """Area ``A_ref det F`` (signed) and perimeter ``sum_k |F e_k|`` of the deformed
        hexagon, for ``F`` of shape (..., 2, 2)."""
        F = np.asarray(F, dtype=float)
        det = F[..., 0, 0] * F[..., 1, 1] - F[..., 0, 1] * F[..., 1, 0]
        w = np.einsum("...ab,kb->...ka", F, self.edges)
        return self.A_ref * det, np.sqrt((w * w).sum(-1)).sum(-1)

    def energy_F(self, F) -> np.ndarray:
        """``e = [E(F) - E(I)] / E_hat`` for ``F`` of shape (..., 2, 2)."""
        A, P = self.area_perimeter(F)
        return (self._raw_energy(A, P) - self._E_undeformed) / self.energy_scale

    def _derivatives_F(self, F) -> tuple[float, np.ndarray, np.ndarray]:
        """``e``, its gradient (4,) and Hessian (4, 4) in ``f = (F11, F12, F21, F22)``."""
        F = np.asarray(F, dtype=float)
        A_ref = self.A_ref
        det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
        A = A_ref * det
        w = self.edges @ F.T                                   # (6, 2): F e_k
        ln = np.sqrt((w * w).sum(1))
        u = w / ln[:, None]
        P = ln.sum()
        dA = A_ref * np.array([F[1, 1], -F[1, 0], -F[0, 1], F[0, 0]])
        dP = np.einsum("ka,kb->ab", u, self.edges).ravel()
        tA = self.K_A * (A - self.A0)
        tP = self.K_P * (P - self.P0) + self.J
        grad = tA * dA + tP * dP
        # d^2 |F e| / dF_ab dF_cd = (delta_ac - u_a u_c) / |F e| e_b e_d
        M = (np.eye(2)[None] - u[:, :, None] * u[:, None, :]) / ln[:, None, None]
        ee = self.edges[:, :, None] * self.edges[:, None, :]
        d2P = np.einsum("kac,kbd->abcd", M, ee).reshape(4, 4)
        hess = (self.K_A * np.outer(dA, dA) + tA * A_ref * _D2_DET
                + self.K_P * np.outer(dP, dP) + tP * d2P)
        scale = self.energy_scale
        e = (self._raw_energy(A, P) - self._E_undeformed) / scale
        return e, grad / scale, hess / scale

    # ---------------------------------------------------------------- energy of the modes
    def energy(self, v) -> np.ndarray:
        """``e(v1, v2, v3, v4)``; ``v`` of shape (..., 4)."""
        return self.energy_F(deformation_gradient(v))

    def gradient(self, v) -> np.ndarray:
        """``de/dv``, shape (4,) (exact)."""
        _, g, _ = self._derivatives_F(deformation_gradient(v))
        return _MODE_MAP.T @ g

    def hessian(self, v) -> np.ndarray:
        """``d^2 e / dv dv``, shape (4, 4) (exact)."""
        _, _, h = self._derivatives_F(deformation_gradient(v))
        return _MODE_MAP.T @ h @ _MODE_MAP

    def energy_at_stretches(self, sigma1, sigma2, phi) -> np.ndarray:
        """``e`` of the symmetric stretch :func:`stretch_matrix` ``(sigma1, sigma2, phi)``;
        broadcasts."""
        return self.energy_F(stretch_matrix(sigma1, sigma2, phi))

    def vertices(self, v) -> np.ndarray:
        """Deformed vertices ``(I + U) r0``, shape (6, 2)."""
        return self.reference_vertices @ deformation_gradient(v).T


@dataclass(frozen=True)
class _Undeformed:
    """The undeformed hexagon of one side, built once (the builder validates the tissue, ~5 ms
    a call, which was a tenth of a map point's time)."""

    tissue: object
    corners: np.ndarray          # (6, 2) corner positions
    area: float                  # shoelace area
    Q: float                     # b/a of its area-moment ellipse


@functools.lru_cache(maxsize=16)
def _undeformed(side: float) -> _Undeformed:
    tissue = hexagon(side)
    r0 = tissue.corner_positions()
    r0.setflags(write=False)
    return _Undeformed(tissue, r0, float(cell_areas(r0, tissue.topology)[0]),
                       float(fit_ellipse(r0, tissue.topology).Q[0]))


#: Columns: ``df / dv_k`` with ``f = (F11, F12, F21, F22)``, shape (4, 4).
_MODE_MAP = MODES.reshape(4, 4).T.copy()


def _affine_problem(cell: SingleCell, base: np.ndarray, basis: np.ndarray):
    """``e``, gradient and Hessian of ``x -> e(base + sum_k x_k basis_k)`` (``basis`` (n, 2, 2))."""
    B = basis.reshape(len(basis), 4).T                      # (4, n)

    def F_of(x):
        return base + np.einsum("k,kab->ab", x, basis)

    def fun(x):
        return float(cell.energy_F(F_of(x)))

    def jac(x):
        return B.T @ cell._derivatives_F(F_of(x))[1]

    def hess(x):
        return B.T @ cell._derivatives_F(F_of(x))[2] @ B

    return fun, jac, hess


#: Minimisers of the affine problems: ``"compiled"``, scipy's trust-exact ported step for step
#: and compiled (:mod:`vertexpulse.paper.trust_exact`, the default), and ``"scipy"``,
#: ``scipy.optimize.minimize(method="trust-exact")`` itself (the reference the tests compare
#: against, and the fallback where numba cannot run).
MINIMISERS = ("compiled", "scipy")


@functools.cache
def _compiled_minimiser():
    """:func:`vertexpulse.paper.trust_exact.compiled`, or None (with one warning) where numba
    does not import or the kernel does not compile."""
    try:
        from vertexpulse.paper import trust_exact
        return trust_exact.compiled()
    except Exception as exc:            # noqa: BLE001 - any failure of numba means: use scipy
        warnings.warn(f"the compiled trust-exact minimiser cannot run here "
                      f"({type(exc).__name__}: {exc}); scipy's trust-exact runs instead (the "
                      f"same algorithm; the single-cell map ~30x slower)", RuntimeWarning,
                      stacklevel=3)
        return None


def load_minimiser(minimiser: str = "compiled") -> str:
    """Load ``minimiser`` (one of :data:`MINIMISERS`) in this process and return the one that
    will run: ``"compiled"`` loads (or compiles, once per install: ~15-25 s) the kernel of
    :mod:`vertexpulse.paper.trust_exact`, and is ``"scipy"`` where numba cannot run. A study
    calls it before forking its worker processes, so that they inherit the loaded kernel."""
    if minimiser not in MINIMISERS:
        raise ValueError(f"minimiser must be one of {MINIMISERS}, got {minimiser!r}")
    if minimiser == "compiled" and _compiled_minimiser() is None:
        return "scipy"
    return minimiser


def _cell_parameters(cell: SingleCell) -> np.ndarray:
    """The compiled minimiser's per-problem parameters (:data:`trust_exact.PARAMETERS`), (8,)."""
    return np.array([cell.A_ref, cell.K_A, cell.K_P, cell.J, cell.A0, cell.P0,
                     cell._E_undeformed, cell.energy_scale])


def _minimise_affine(cell: SingleCell, base, basis, starts, gtol: float, maxiter: int,
                     polish: bool, minimiser: str = "compiled"):
    """Trust-exact (then, with ``polish``, :func:`_newton_polish`) on the affine problem
    :func:`_affine_problem` ``(cell, base, basis)`` from each start.

    Parameters
    ----------
    cell : SingleCell
    base : ndarray of shape (2, 2) or (N, 2, 2)
    basis : ndarray of shape (n, 2, 2) or (N, n, 2, 2)
        One problem for all starts, or one for each.
    starts : ndarray of shape (N, n)
    gtol : float
        Trust-exact's gradient tolerance.
    maxiter : int
        Trust-exact's iterations.
    polish : bool
        Newton polish after trust-exact (30 steps at most, ``rcond = 1e-10``).
    minimiser : {"compiled", "scipy"}
        :data:`MINIMISERS`.

    Returns
    -------
    x : ndarray of shape (N, n)
        Minimisers (polished with ``polish``).
    fun : ndarray of shape (N,)
        Trust-exact's final ``e`` (before the polish).
    """
    if minimiser not in MINIMISERS:
        raise ValueError(f"minimiser must be one of {MINIMISERS}, got {minimiser!r}")
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    N, n = starts.shape
    base = np.broadcast_to(np.asarray(base, dtype=float), (N, 2, 2))
    basis = np.broadcast_to(np.asarray(basis, dtype=float), (N, n, 2, 2))
    kernel = _compiled_minimiser() if minimiser == "compiled" else None
    x = np.empty((N, n))
    fun = np.empty(N)
    if kernel is not None:
        out = np.empty((N, 3))
        prm = np.broadcast_to(_cell_parameters(cell), (N, 8))
        kernel(starts, base, basis, cell.edges, prm, float(gtol), int(maxiter),
               30 if polish else 0, 1e-10, x, out)
        fun[:] = out[:, 0]
        return x, fun
    for i in range(N):
        f, jac, hess = _affine_problem(cell, base[i], basis[i])
        res = minimize(f, starts[i], jac=jac, hess=hess, method="trust-exact",
                       options=dict(gtol=gtol, maxiter=maxiter))
        x[i] = _newton_polish(res.x, jac, hess) if polish else res.x
        fun[i] = res.fun
    return x, fun


# ================================================================================================
# closed forms
# ================================================================================================
def isotropic_cubic(cell: SingleCell) -> np.ndarray:
    """Coefficients (highest first) of the stationary condition of the isotropic branch,
    ``9 lambda^3 + 0 lambda^2 + (24 p - 9 beta) lambda + 4 (j - 6 p gamma)`` (this is
    ``(9/4) de/dlambda``; see :func:`isotropic_branch`)."""
    k, t = cell.kappa, cell.tau
    # (9/4) * [4 lambda^3 + 2 (kappa - 2 beta) lambda + 2 (tau - kappa gamma)]
    return 2.25 * np.array([4.0, 0.0, 2 * (k - 2 * cell.beta), 2 * (t - k * cell.gamma)])


def _isotropic_energy(cell: SingleCell, lam):
    b, g, k, t = cell.beta, cell.gamma, cell.kappa, cell.tau
    lam = np.asarray(lam, dtype=float)
    return ((lam ** 2 - b) ** 2 - (1 - b) ** 2 + k * ((lam - g) ** 2 - (1 - g) ** 2)
            + 2 * t * (lam - 1))


def _depressed_cubic_roots(P: float, Q: float) -> np.ndarray:
    """Real roots of ``x^3 + P x + Q = 0`` (Cardano for one real root, Viete's trigonometric
    form for three), each polished by two Newton steps."""
    D = (0.5 * Q) ** 2 + (P / 3.0) ** 3
    if D > 0:
        sd = math.sqrt(D)
        roots = np.array([np.cbrt(-0.5 * Q + sd) + np.cbrt(-0.5 * Q - sd)])
    elif P == 0:
        roots = np.array([0.0])
    else:
        m = 2 * math.sqrt(-P / 3.0)
        arg = max(-1.0, min(1.0, 3 * Q / (P * m)))
        th = math.acos(arg) / 3.0
        roots = m * np.cos(th - 2 * np.pi * np.arange(3) / 3.0)
    for _ in range(2):
        d = 3 * roots ** 2 + P
        step = np.where(d != 0, (roots ** 3 + P * roots + Q) / np.where(d != 0, d, 1.0), 0.0)
        roots = roots - step
    return np.sort(roots)


@dataclass(frozen=True)
class IsotropicBranch:
    """The isotropic branch ``F = lambda I`` in closed form (:func:`isotropic_branch`).

    Attributes
    ----------
    lam : float
        Physical root: the stationary ``lambda > 0`` with ``d^2e/dlambda^2 > 0`` and the lowest
        ``e``; NaN when there is none (the isotropic energy only decreases towards collapse).
    energy : float
        ``e(lam)``.
    second_variation : float
        ``d^2 e / dv1^2`` at ``lam`` (deviatoric direction; the same along ``U2``).
    stable : bool
        ``second_variation > 0``.
    roots : ndarray
        All real roots of the stationary cubic.
    """

    lam: float
    energy: float
    second_variation: float
    stable: bool
    roots: np.ndarray = field(repr=False)


def isotropic_branch(cell: SingleCell) -> IsotropicBranch:
    """The isotropic minimum ``F = lambda I`` (``v4 = 1 - lambda``, ``v1 = v2 = v3 = 0``).

    Notes
    -----
    With ``A = lambda^2 A_ref`` and ``P = lambda P_ref``,

    .. math::

        e(\\lambda) = (\\lambda^2 - \\beta)^2 - (1 - \\beta)^2
            + \\kappa [(\\lambda - \\gamma)^2 - (1 - \\gamma)^2] + 2 \\tau (\\lambda - 1),

    ``kappa = 16 p / 3``, ``tau = 8 j / 9``. ``de/dlambda = 0`` is the depressed cubic

    .. math::

        2 \\lambda^3 + (\\kappa - 2\\beta) \\lambda + (\\tau - \\kappa \\gamma) = 0
        \\iff 9 \\lambda^3 + (24 p - 9 \\beta) \\lambda + 4 (j - 6 p \\gamma) = 0,

    solved in closed form (Cardano / Viete). The second variation along the deviatoric mode
    follows from ``A = A_ref (lambda^2 - v1^2)`` (exact) and ``P = P_ref (lambda + v1^2 /
    (4 lambda)) + O(v1^4)`` (the three edge directions 60 degrees apart):

    .. math::

        e_{dev} = -4 (\\lambda^2 - \\beta) + [\\kappa (\\lambda - \\gamma) + \\tau] / \\lambda
                = -6 (\\lambda^2 - \\beta) \\quad \\text{on the branch}.
    """
    b, g, k, t = cell.beta, cell.gamma, cell.kappa, cell.tau
    roots = _depressed_cubic_roots(0.5 * (k - 2 * b), 0.5 * (t - k * g))
    ok = roots[(roots > 0) & (12 * roots ** 2 + 2 * (k - 2 * b) > 0)]
    if ok.size == 0:
        return IsotropicBranch(math.nan, math.nan, math.nan, False, roots)
    lam = float(ok[np.argmin(_isotropic_energy(cell, ok))])
    e2 = -4 * (lam ** 2 - b) + (k * (lam - g) + t) / lam
    return IsotropicBranch(lam, float(_isotropic_energy(cell, lam)), float(e2), bool(e2 > 0),
                           roots)


def instability_threshold(p, alpha_A=0.0, alpha_P=0.0):
    """``j_c = 6 p [(1 - alpha_P) - sqrt(1 - alpha_A)]``: the isotropic branch is unstable to
    deviatoric/shear modes, and the minimum anisotropic, exactly for ``j < j_c``.

    Notes
    -----
    ``e_dev = -6 (lambda^2 - beta)`` changes sign at ``lambda = sqrt(beta)``; putting that into
    the stationary cubic gives ``kappa (sqrt(beta) - gamma) + tau = 0``, i.e. zero net line
    tension ``K_P (P - P0) + J`` at ``P = sqrt(beta) P_ref``. Equivalently: the target shape
    index ``(P0 - J/K_P) / sqrt(A0)`` exceeds the regular hexagon's ``sqrt(8 sqrt 3) = 3.722``.
    Medial activity ``alpha_A = 0.5``: ``j_c = 1.7574 p``; perimeter activity ``alpha_P = 0.5``:
    ``j_c = -3 p < 0`` (never anisotropic for ``j >= 0``).
    """
    return 6.0 * np.asarray(p, dtype=float) * ((1.0 - alpha_P) - math.sqrt(1.0 - alpha_A))


def _perimeter_ratio(sigma1, sigma2, phi):
    """``P / P_ref`` of the stretch ``(sigma1, sigma2, phi)``: the mean of ``|S n_k|`` over the
    three edge directions ``n_k``; broadcasts."""
    d = _EDGE_ANGLES - np.asarray(phi, dtype=float)[..., None]
    s1 = np.asarray(sigma1, dtype=float)[..., None]
    s2 = np.asarray(sigma2, dtype=float)[..., None]
    return np.sqrt((s1 * np.cos(d)) ** 2 + (s2 * np.sin(d)) ** 2).mean(-1)


@dataclass(frozen=True)
class AnisotropicBranch:
    """The anisotropic minimum in closed form (:func:`anisotropic_branch`).

    Attributes
    ----------
    reachable : bool
        ``j < j_c``.
    area, perimeter : float
        ``A0`` and ``P0 - J / K_P``.
    energy : float
        ``e`` at that (area, perimeter), the same for every orientation.
    phi, sigma1, sigma2 : ndarray
        Orientations of the major axis and the principal stretches that realise the minimum
        at each (``sigma1 sigma2 = beta``, ``P(sigma1, sigma2, phi) = perimeter``).
    """

    reachable: bool
    area: float
    perimeter: float
    energy: float
    phi: np.ndarray = field(repr=False)
    sigma1: np.ndarray = field(repr=False)
    sigma2: np.ndarray = field(repr=False)


def anisotropic_branch(cell: SingleCell, phi=None) -> AnisotropicBranch:
    """The anisotropic minimum, where it exists (``j < j_c``).

    Notes
    -----
    ``e`` depends on ``F`` only through ``(A, P)``:
    ``f(A, P) = K_A/2 (A - A0)^2 + K_P/2 (P - P0)^2 + J P``, whose unconstrained minimum is
    ``(A0, P0 - J/K_P)``. Affine images of the regular hexagon reach exactly the pairs with
    ``P >= P_ref sqrt(A / A_ref)`` (isoperimetric inequality for hexagons, equality only for the
    regular one), at any orientation of the stretch. So for ``P0 - J/K_P > P_ref sqrt(beta)``,
    i.e. ``j < j_c``, that pair is the global minimum, with ``R = alpha_A`` and the same energy
    for every orientation ``phi``; the stretches follow from ``sigma1 sigma2 = beta`` and one
    scalar root (bisection) of ``P(sigma1, beta/sigma1, phi) = P0 - J/K_P``. Otherwise the
    minimum lies on the boundary ``P = P_ref sqrt(A/A_ref)``, which is the isotropic branch
    (or the collapsed limit, :func:`collapse_infimum`).
    """
    phi = np.linspace(0.0, np.pi / 3, 13) if phi is None else np.asarray(phi, dtype=float)
    b = cell.beta
    q = cell.gamma - cell.tau / cell.kappa                 # (P0 - J/K_P) / P_ref
    jc = float(instability_threshold(cell.p, cell.alpha_A, cell.alpha_P))
    reachable = cell.j < jc
    e = ((0.0 - (1 - b) ** 2) + cell.kappa * ((q - cell.gamma) ** 2 - (1 - cell.gamma) ** 2)
         + 2 * cell.tau * (q - 1))
    if not reachable:
        nan = np.full(phi.shape, np.nan)
        return AnisotropicBranch(False, cell.A0, q * cell.P_ref, math.nan, phi, nan, nan)
    lo = np.full(phi.shape, math.sqrt(b))
    hi = lo.copy()
    while True:                                       # bracket: P grows with the anisotropy
        short = _perimeter_ratio(hi, b / hi, phi) < q
        if not short.any():
            break
        hi = np.where(short, 2 * hi, hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        below = _perimeter_ratio(mid, b / mid, phi) < q
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        if np.all(hi - lo <= 4 * np.finfo(float).eps * hi):
            break
    s1 = 0.5 * (lo + hi)
    return AnisotropicBranch(True, cell.A0, q * cell.P_ref, float(e), phi, s1, b / s1)


def collapse_infimum(cell: SingleCell) -> float:
    """Infimum of ``e`` over the collapsed boundary ``det F -> 0`` (the cell shrinks to a point
    or a segment): ``min_{P >= 0} f(0, P)``, reached at ``P = max(P0 - J/K_P, 0)``."""
    b, g, k, t = cell.beta, cell.gamma, cell.kappa, cell.tau
    q = max(g - t / k, 0.0)
    return float(b ** 2 - (1 - b) ** 2 + k * ((q - g) ** 2 - (1 - g) ** 2) + 2 * t * (q - 1))


@dataclass(frozen=True)
class ClosedFormMinimum:
    """The global minimum in closed form (:func:`closed_form_minimum`).

    Attributes
    ----------
    kind : {"isotropic", "anisotropic", "collapsed"}
    energy : float
    j_c : float
        :func:`instability_threshold`.
    isotropic : IsotropicBranch
    anisotropic : AnisotropicBranch
    collapse_energy : float
    """

    kind: str
    energy: float
    j_c: float
    isotropic: IsotropicBranch
    anisotropic: AnisotropicBranch
    collapse_energy: float


def closed_form_minimum(cell: SingleCell, phi=None) -> ClosedFormMinimum:
    """Which of the three closed-form candidates is the global minimum: the anisotropic family
    (``j < j_c``), else the lower of the isotropic branch and the collapse infimum."""
    iso = isotropic_branch(cell)
    ani = anisotropic_branch(cell, phi)
    ecol = collapse_infimum(cell)
    jc = float(instability_threshold(cell.p, cell.alpha_A, cell.alpha_P))
    if ani.reachable:
        return ClosedFormMinimum("anisotropic", ani.energy, jc, iso, ani, ecol)
    if np.isfinite(iso.energy) and iso.energy <= ecol:
        return ClosedFormMinimum("isotropic", iso.energy, jc, iso, ani, ecol)
    return ClosedFormMinimum("collapsed", ecol, jc, iso, ani, ecol)


# ================================================================================================
# orientation of an anisotropic minimum
# ================================================================================================
@dataclass(frozen=True)
class OrientationScan:
    """Energy against the orientation of the stretch (:func:`orientation_scan`).

    Attributes
    ----------
    phi_fixed : ndarray of shape (n,)
        Orientations of the major axis over one period ``[0, pi/3]`` of the hexagon.
    fixed_energy : ndarray of shape (n,)
        ``e`` at the given principal stretches, rotated to ``phi_fixed``.
    phi_relaxed : ndarray of shape (m,)
    relaxed_energy, relaxed_sigma1, relaxed_sigma2 : ndarray of shape (m,)
        ``min`` of ``e`` over the principal stretches at fixed orientation ``phi_relaxed``, and
        the stretches that reach it.
    """

    phi_fixed: np.ndarray
    fixed_energy: np.ndarray
    phi_relaxed: np.ndarray
    relaxed_energy: np.ndarray
    relaxed_sigma1: np.ndarray
    relaxed_sigma2: np.ndarray

    @property
    def fixed_variation(self) -> float:
        """``max - min`` of the fixed-stretch profile."""
        return float(np.ptp(self.fixed_energy))

    @property
    def relaxed_variation(self) -> float:
        """``max - min`` of the relaxed profile."""
        return float(np.ptp(self.relaxed_energy))

    @property
    def fixed_preferred(self) -> float:
        """``argmin`` of the fixed-stretch profile in ``[0, pi/3)``."""
        return float(self.phi_fixed[np.argmin(self.fixed_energy)] % (np.pi / 3))

    @property
    def relaxed_preferred(self) -> float:
        """``argmin`` of the relaxed profile in ``[0, pi/3)``."""
        return float(self.phi_relaxed[np.argmin(self.relaxed_energy)] % (np.pi / 3))

    @property
    def relaxed_Q(self) -> np.ndarray:
        """``b/a = sigma2/sigma1`` of the relaxed stretches (an affine image of the regular
        hexagon has second-moment tensor proportional to ``S^2``)."""
        lo = np.minimum(self.relaxed_sigma1, self.relaxed_sigma2)
        hi = np.maximum(self.relaxed_sigma1, self.relaxed_sigma2)
        return lo / hi


def orientation_scan(cell: SingleCell, sigma1: float, sigma2: float, n_fixed: int = 121,
                     n_relaxed: int = 13, gtol: float = 1e-12,
                     minimiser: str = "compiled") -> OrientationScan:
    """Scan the orientation of a stretch ``(sigma1, sigma2)`` over one period ``[0, pi/3]``.

    Two measures: the energy at *fixed* principal stretches (not exactly isotropic: the three
    edge directions see the orientation through a ``cos 6 phi`` term, of third order in the
    anisotropy), and the energy *relaxed* over the principal stretches at each fixed orientation
    (numerical minimisation, trust-exact, from ``(sigma1, sigma2)``). The second decides whether
    the minimum's orientation is degenerate.

    Parameters
    ----------
    cell : SingleCell
    sigma1, sigma2 : float
        Principal stretches.
    n_fixed, n_relaxed : int
        Orientations of the two profiles over ``[0, pi/3]`` (the relaxed one also at the fixed
        profile's argmin).
    gtol : float
        Trust-exact's gradient tolerance (200 iterations at most, no polish).
    minimiser : {"compiled", "scipy"}
        :data:`MINIMISERS`: all relaxed orientations in one compiled call, or scipy's
        trust-exact one orientation after the other.

    Returns
    -------
    OrientationScan
    """
    phi_f = np.linspace(0.0, np.pi / 3, n_fixed)
    fixed = cell.energy_at_stretches(sigma1, sigma2, phi_f)
    phi_r = np.unique(np.concatenate([np.linspace(0.0, np.pi / 3, n_relaxed),
                                      phi_f[[np.argmin(fixed)]]]))
    c, s = np.cos(phi_r), np.sin(phi_r)
    n1, n2 = np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)          # (m, 2)
    basis = np.stack([n1[:, :, None] * n1[:, None, :], n2[:, :, None] * n2[:, None, :]],
                     axis=1)                                                # (m, 2, 2, 2)
    starts = np.broadcast_to(np.array([sigma1, sigma2], dtype=float), (len(phi_r), 2))
    x, e_r = _minimise_affine(cell, np.zeros((2, 2)), basis, starts, gtol, 200, polish=False,
                              minimiser=minimiser)
    return OrientationScan(phi_f, fixed, phi_r, e_r, x[:, 0].copy(), x[:, 1].copy())


# ================================================================================================
# the minimiser
# ================================================================================================
def default_starts() -> np.ndarray:
    """Starting points ``(v1, v2, v4)`` of :func:`minimise`, shape (8, 3): two isotropic
    (``lambda = 0.9, 0.6``) and, at each of those, deviatoric+shear parts of size 0.2 at
    orientations 0, pi/12 and pi/6 (across the flats, in between, towards a vertex)."""
    out = []
    for lam in (0.9, 0.6):
        out.append((0.0, 0.0, 1.0 - lam))
        for phi in (0.0, np.pi / 12, np.pi / 6):
            out.append((-0.2 * math.cos(2 * phi), 0.2 * math.sin(2 * phi), 1.0 - lam))
    return np.array(out)


@dataclass(frozen=True)
class SingleCellMinimum:
    """The gauge-fixed minimum of ``e`` found by :func:`minimise`.

    Attributes
    ----------
    v : ndarray of shape (4,)
        ``(v1, v2, v3 = 0, v4)`` of the symmetric stretch ``S`` (positive definite). In the
        anisotropic case ``v1, v2`` are one representative of a degenerate family (see
        ``orientation_degenerate``); only ``s`` is determined.
    energy : float
        ``e`` at ``v`` (a local minimum; the global one unless ``collapsed``).
    s : float
        ``sqrt(v1^2 + v2^2)``, the size of the deviatoric + shear part.
    sigma1, sigma2 : float
        Principal stretches ``(1 - v4) +- s``.
    phi : float
        Orientation of the major stretch in ``[0, pi)`` (NaN when isotropic).
    R : float
        ``(A_before - A_after) / A_before`` (shoelace areas, :func:`geometry.cell_areas`).
    Q_before, Q_after, Q_c : float
        ``b/a`` of the fitted ellipse (:func:`shape.fit_ellipse`) before and after, and
        ``Q_c = Q_before - Q_after``.
    anisotropic : bool
        ``s > s_tol``.
    orientation_degenerate : bool
        Anisotropic and the relaxed orientation profile varies by less than ``orientation_tol``
        (False when :func:`minimise` ran with ``scan=False``: the scan was not done).
    orientation : OrientationScan or None
        The scan (anisotropic minima only).
    collapsed : bool
        The infimum over collapsed cells (``det F -> 0``, evaluated numerically) lies below
        every minimum found: the cell collapses, and the fields above describe a metastable
        local minimum (or the last iterate).
    collapse_energy : float
    n_starts, n_converged : int
        Starts tried, and those that converged to within ``1e-9`` of the best energy.
    starts_energy : ndarray of shape (n_starts,)
    """

    v: np.ndarray
    energy: float
    s: float
    sigma1: float
    sigma2: float
    phi: float
    R: float
    Q_before: float
    Q_after: float
    Q_c: float
    anisotropic: bool
    orientation_degenerate: bool
    orientation: OrientationScan | None
    collapsed: bool
    collapse_energy: float
    n_starts: int
    n_converged: int
    starts_energy: np.ndarray = field(repr=False)

    @property
    def lam(self) -> float:
        """Mean stretch ``1 - v4``."""
        return 1.0 - float(self.v[3])

    @property
    def preferred_orientations(self) -> np.ndarray:
        """Preferred orientations of the major axis in ``[0, pi)`` when the orientation is not
        degenerate; empty when it is (or the minimum is isotropic)."""
        if not self.anisotropic or self.orientation_degenerate or self.orientation is None:
            return np.zeros(0)
        return self.orientation.relaxed_preferred + np.arange(3) * np.pi / 3


def _newton_polish(x, jac, hess, steps: int = 30, rcond: float = 1e-10) -> np.ndarray:
    """Newton steps on the gradient (pseudo-inverse Hessian, so that the exact orientation zero
    mode of an anisotropic minimum is left alone) while they shrink ``|grad e|``: trust-exact
    stops once energy differences reach round-off, near ``|grad e| ~ 1e-9``; this takes the
    gradient down to round-off (``~1e-15``)."""
    x = np.array(x, dtype=float)
    g = jac(x)
    gn = float(np.linalg.norm(g))
    for _ in range(steps):
        if not np.isfinite(gn) or gn == 0.0:
            break
        xn = x - np.linalg.pinv(hess(x), rcond=rcond) @ g
        gx = jac(xn)
        gxn = float(np.linalg.norm(gx))
        if not gxn < gn:
            break
        x, g, gn = xn, gx, gxn
    return x


def _collapse_numerical(cell: SingleCell) -> float:
    """``min(e(F = 0), min_{sigma >= 0} e(sigma n n^T))`` (point and segment limits; the segment
    energy does not depend on ``n`` to leading order, taken along x)."""
    e0 = float(cell.energy_F(np.zeros((2, 2))))
    nn = np.array([[1.0, 0.0], [0.0, 0.0]])
    res = minimize_scalar(lambda s: float(cell.energy_F(s * nn)), bounds=(0.0, 10.0),
                          method="bounded", options=dict(xatol=1e-12))
    return min(e0, float(res.fun))


def minimise(cell: SingleCell, starts=None, gtol: float = 1e-11, s_tol: float = 1e-6,
             orientation_tol: float = 1e-10, scan: bool = True,
             minimiser: str = "compiled") -> SingleCellMinimum:
    """Minimise ``e`` over symmetric ``I + U`` (``v3 = 0``) from several starts.

    Parameters
    ----------
    cell : SingleCell
    starts : array_like of shape (n, 3), optional
        Starting ``(v1, v2, v4)``; :func:`default_starts` by default.
    gtol : float
        Gradient tolerance of ``scipy.optimize.minimize(method="trust-exact")`` (exact gradient
        and Hessian).
    s_tol : float
        ``s`` above which the minimum is anisotropic.
    orientation_tol : float
        Relaxed orientation-profile variation under which the orientation is degenerate.
    scan : bool
        Run :func:`orientation_scan` on anisotropic minima (needed for the degeneracy flag).
    minimiser : {"compiled", "scipy"}
        :data:`MINIMISERS`: every start in one compiled call of the ported trust-exact (and
        polish), or ``scipy.optimize.minimize`` start after start; the same algorithm, the same
        minima to round-off (the member of the anisotropic family reached can differ where a
        start sits on a symmetry axis and round-off picks the side).

    Notes
    -----
    An iterate with a negative definite ``S`` (``1 - v4 < -s``) is the same cell rotated by pi
    and is mapped back; one with ``det S <= 0`` (inverted) is discarded.
    """
    starts = default_starts() if starts is None else np.atleast_2d(np.asarray(starts, float))
    basis = MODES[list(_GAUGE)]
    fun, _, _ = _affine_problem(cell, np.eye(2), basis)
    found = []
    xs, _ = _minimise_affine(cell, np.eye(2), basis, starts, gtol, 500, polish=True,
                             minimiser=minimiser)
    for v1, v2, v4 in xs:
        v1, v2, v4 = float(v1), float(v2), float(v4)
        lam, s = 1.0 - v4, math.hypot(v1, v2)
        if lam < -s:                                   # S = -S': the same cell rotated by pi
            v1, v2, v4, lam = -v1, -v2, 2.0 - v4, -lam
        if not (lam - s) * (lam + s) > 1e-8:           # collapsed (det S -> 0) or inverted
            found.append((math.inf, None))
            continue
        found.append((fun(np.array([v1, v2, v4])), np.array([v1, v2, 0.0, v4])))
    energies = np.array([f[0] for f in found])
    ecol = _collapse_numerical(cell)
    best = int(np.argmin(energies))
    e_best, v = found[best]
    if v is None:                  # every start ran into det S -> 0: the cell collapses
        v = np.array([0.0, 0.0, 0.0, 1.0])
        e_best = ecol
    n_conv = int(np.sum(np.abs(energies - e_best) <= 1e-9))
    s = math.hypot(v[0], v[1])
    lam = 1.0 - v[3]
    sig1, sig2 = lam + s, lam - s
    collapsed = bool(ecol < e_best - 1e-12 or sig2 * sig1 < 1e-8)
    und = _undeformed(cell.side)
    tissue = und.tissue
    r1 = cell.vertices(v)[tissue.topology.corner_vertex]
    A_before = und.area
    A_after = float(cell_areas(r1, tissue.topology)[0])
    Q_before = und.Q
    # a cell collapsed to a point has no ellipse
    Q_after = (float(fit_ellipse(r1, tissue.topology).Q[0]) if A_after > 1e-8 * A_before
               else math.nan)
    anisotropic = s > s_tol
    phi = 0.5 * math.atan2(v[1], -v[0]) % np.pi if anisotropic else math.nan
    scan_res = None
    degenerate = False
    if anisotropic and scan:
        scan_res = orientation_scan(cell, sig1, sig2, minimiser=minimiser)
        degenerate = scan_res.relaxed_variation < orientation_tol
    return SingleCellMinimum(v, e_best, s, sig1, sig2, phi, (A_before - A_after) / A_before,
                             Q_before, Q_after, Q_before - Q_after, bool(anisotropic),
                             bool(degenerate), scan_res, collapsed, ecol, len(starts), n_conv,
                             energies)


def minimise_all_modes(cell: SingleCell, x0, gtol: float = 1e-11,
                       minimiser: str = "compiled") -> np.ndarray:
    """Minimise ``e`` over all four amplitudes (no gauge fixing) from ``x0`` (4,), returning
    the minimiser ``v`` (4,) (trust-exact, then :func:`_newton_polish`; ``minimiser`` one of
    :data:`MINIMISERS`). Different starts give different ``v3`` (and ``v1, v2, v4``) at the
    same energy: the rotation is a gauge (see :func:`polar_gauge`)."""
    x, _ = _minimise_affine(cell, np.eye(2), MODES, np.asarray(x0, float)[None], gtol, 500,
                            polish=True, minimiser=minimiser)
    return x[0]


# ================================================================================================
# free vertices: the hexagon beyond the affine modes
# ================================================================================================
#: Kinds of a free hexagon's relaxed shape (:attr:`FreeHexagonShape.kind`).
FREE_KINDS = ("regular", "ellipse", "star", "bowtie", "other", "collapsed")


@dataclass(frozen=True)
class FreeHexagonShape:
    """The relaxed isolated hexagon with all six vertices free (:func:`free_hexagon_shape`).

    Attributes
    ----------
    vertices : ndarray of shape (6, 2)
        Final vertex positions, counter-clockwise, translated so that their mean is the origin
        (units ``a``).
    energy : float
        ``e = [E - E(I)] / E_hat``, the normalisation of :meth:`SingleCell.energy`, so that it
        can be compared with the affine minimum.
    gradient_norm : float
        ``max |dE/dr|`` at ``vertices`` (units ``K_A a^3``).
    area, perimeter : float
        ``A / A_ref`` and ``P / P_ref``.
    radii : ndarray of shape (6,)
        Distances of the vertices from their mean (units ``a``).
    Q : float
        ``b / a`` of the area-moment ellipse (:func:`shape.fit_ellipse`).
    spread : float
        ``(max r - min r) / mean r`` of ``radii``.
    alternation : float
        ``|sum_k (-1)^k r_k| / sum_k r_k``: ``(r1 - r2)/(r1 + r2)`` for a three-pointed star with
        radii alternating between ``r1`` and ``r2``; zero to first order for an affine image of
        the regular hexagon (its radii vary as ``cos 2 theta``).
    affine_residual : float
        ``min_{F, c} |r - F r0 - c| / min_{s, R, c} |r - s R r0 - c|``: the part of the shape's
        departure from every regular hexagon (similarity images of ``r0``) that no affine image
        of ``r0`` accounts for; 0 for the affine family of Sec. III, 1 for a departure
        orthogonal to the affine modes (a perfect star).
    central_asymmetry : float
        ``|r_k + r_{k+3} - 2 c| / |r - c|`` (``c`` the vertices' mean): 0 for a centrally
        symmetric hexagon (every affine image, and the bow-tie).
    kind : {"regular", "ellipse", "star", "bowtie", "other", "collapsed"}
        ``"regular"``: ``spread < regular_tol``; ``"ellipse"``: ``affine_residual < affine_tol``
        (an affine image, the shapes of Sec. III); ``"star"``: ``2 alternation / spread > 0.5``
        (a three-pointed star: the radii alternate); ``"bowtie"``: nearly centrally symmetric
        (``central_asymmetry < bowtie_tol``) but not affine (two opposite reflex vertices, an
        elongated "Z"); ``"collapsed"``: the area fell below ``1e-3 A_ref`` or an edge
        below the driver's ``min_edge`` (the fields then describe the last output before
        that); ``"other"`` otherwise.
    success : bool
        The relaxation reached ``t_final`` (False when it stopped at a collapse).
    message : str
        The trajectory's message (why it stopped).
    t_last : float
        Time of the state described (``t_final``, or the last output before a collapse).
    """

    vertices: np.ndarray = field(repr=False)
    energy: float
    gradient_norm: float
    area: float
    perimeter: float
    radii: np.ndarray = field(repr=False)
    Q: float
    spread: float
    alternation: float
    affine_residual: float
    central_asymmetry: float
    kind: str
    success: bool
    message: str = ""
    t_last: float = math.nan


def _shape_descriptors(r: np.ndarray, r0: np.ndarray):
    """Radii (6,), spread, alternation, affine residual and central asymmetry of vertices ``r``
    (6, 2) against the reference ``r0`` (6, 2) (see :class:`FreeHexagonShape`)."""
    c = r.mean(0)
    rad = np.linalg.norm(r - c, axis=1)
    spread = float((rad.max() - rad.min()) / rad.mean())
    alternation = float(abs(np.sum((-1.0) ** np.arange(6) * rad)) / rad.sum())
    X = np.c_[r0, np.ones(6)]
    coef = np.linalg.lstsq(X, r, rcond=None)[0]
    norm = np.linalg.norm(r - c)
    # similarity images a r0 + b (J r0) + c: rows (x, y) -> 4 unknowns (a, b, cx, cy)
    rot = np.c_[-r0[:, 1], r0[:, 0]]
    S = np.zeros((12, 4))
    S[0::2, 0], S[1::2, 0] = r0[:, 0], r0[:, 1]
    S[0::2, 1], S[1::2, 1] = rot[:, 0], rot[:, 1]
    S[0::2, 2], S[1::2, 3] = 1.0, 1.0
    sim = np.linalg.lstsq(S, r.ravel(), rcond=None)[0]
    d_sim = float(np.linalg.norm(r.ravel() - S @ sim))
    d_aff = float(np.linalg.norm(r - X @ coef))
    residual = d_aff / d_sim if d_sim > 1e-12 * norm else 0.0
    asym = float(np.linalg.norm(r[:3] + r[3:] - 2 * c) / norm)
    return rad, spread, alternation, residual, asym


def free_hexagon_shape(cell: SingleCell, perturbation: float = 1e-3, seed=0,
                       t_final: float = 1e5, rtol: float = 1e-10, atol: float = 1e-12,
                       regular_tol: float = 1e-6, affine_tol: float = 0.1,
                       bowtie_tol: float = 0.25) -> FreeHexagonShape:
    """Relax the isolated hexagon with all six vertices free after the activity step.

    Parameters
    ----------
    cell : SingleCell
        ``p``, ``j``, ``alpha_A``, ``alpha_P`` (units ``K_A``, ``a``).
    perturbation : float
        Standard deviation of the Gaussian displacement (units ``a``) added to each coordinate
        of the regular hexagon's vertices at ``t = 0``: it breaks the hexagonal symmetry, which
        an unstable regular hexagon would otherwise keep for ever.
    seed : int or numpy.random.Generator
        Seed of the perturbation.
    t_final : float
        End of the relaxation (units ``eta / (K_A a^2)``).
    rtol, atol : float
        CVODE BDF tolerances.
    regular_tol, affine_tol, bowtie_tol : float
        Thresholds of :attr:`FreeHexagonShape.kind` (stars have ``central_asymmetry >= 0.37``
        and bow-ties ``<= 0.17`` on the study's points).

    Returns
    -------
    FreeHexagonShape

    Notes
    -----
    The energy is paper Eq. (1) for one cell,
    ``E = K_A/2 (A - A0)^2 + K_P/2 (P - P0)^2 + J P`` with ``A0 = (1 - alpha_A) A_ref`` and
    ``P0 = (1 - alpha_P) P_ref`` (:class:`~vertexpulse.physics.energy.VertexEnergy` on
    :func:`~vertexpulse.tissue.builders.hexagon`; the references are those of the *unperturbed*
    hexagon). The relaxation is the model's overdamped dynamics ``eta dr/dt = -dE/dr`` (paper
    Eq. 2) after the step activity at ``t = 0``, integrated by
    :func:`~vertexpulse.solve.integrate` (CVODE BDF, T1 transitions off: the cell has no
    neighbours), then polished by Newton steps on the gradient with the pseudo-inverse Hessian.

    As in Sec. III, ``E`` depends on the vertices only through ``(A, P)``, and every hexagon has
    ``P >= sqrt(8 sqrt(3) A)`` (equality only for the regular one), the same pairs the affine
    images reach. So the free and the affine minima have the same energy and the same threshold
    ``j_c`` (:func:`instability_threshold`); for ``j < j_c`` the free minimum is every hexagon
    with ``A = A0`` and ``P = P0 - J/K_P`` (a 7-parameter family of shapes, rigid motions
    removed), which contains the affine ellipses of Sec. III (``b/a ~ 0.22-0.25``) and the
    three-fold symmetric stars (``b/a = 1`` exactly). Which member the relaxation reaches depends
    on the dynamics and on the perturbation, not on the energy.

    References
    ----------
    Pérez-Verdugo et al., arXiv:2106.00824, Eqs. (1)-(2) and Sec. III.
    """
    tissue = hexagon(cell.side)
    energy = VertexEnergy(tissue, cell.K_A, cell.K_P, cell.J)
    protocol = Protocol(t_final=t_final, t_relax=0.0, target_cells=(0,), alpha_A=cell.alpha_A,
                        alpha_P=cell.alpha_P)
    model = VertexModel(tissue, energy, protocol, A0_init=np.array([cell.A_ref]),
                        P0_init=np.array([cell.P_ref]))
    rng = np.random.default_rng(seed)
    y0 = np.array(model.initial_state(), dtype=float)
    n = 2 * tissue.n_vertices
    y0[:n] += perturbation * cell.side * rng.standard_normal(n)
    options = SolverOptions(method="cvode-bdf", linear_solver="dense", rtol=rtol, atol=atol)
    outputs = np.geomspace(1e-2, t_final, 15)          # the last one before a collapse is kept
    traj = integrate(model, options, outputs, y0=y0, t1=T1Options(enabled=False))
    t_last = float(traj.times[-1]) if len(traj.times) else 0.0
    y_last = traj.states[-1] if len(traj.states) else y0
    r = np.array(model.positions(t_last, y_last), dtype=float)
    A0, P0 = np.array([cell.A0]), np.array([cell.P0])
    A = float(cell_areas(r[tissue.topology.corner_vertex], tissue.topology)[0])
    collapsed = (not traj.success) or A < 1e-3 * cell.A_ref
    if not collapsed:                      # Newton on the gradient (pseudo-inverse Hessian)
        x = _newton_polish(r.ravel(), lambda x: energy.gradient(x.reshape(-1, 2), A0, P0).ravel(),
                           lambda x: energy.hessian(x.reshape(-1, 2), A0, P0).toarray())
        r = x.reshape(-1, 2)
    r = r - r.mean(0)
    state = energy.evaluate(r, A0, P0)
    A = float(state.area_residual[0]) + cell.A0
    P = float(state.perimeter_residual[0]) + cell.P0
    e = (float(state.energy) - cell._E_undeformed) / cell.energy_scale
    r0 = cell.reference_vertices
    rad, spread, alt, res, asym = _shape_descriptors(r, r0)
    if collapsed:
        kind, Q = "collapsed", math.nan
    else:
        Q = float(fit_ellipse(r[tissue.topology.corner_vertex], tissue.topology).Q[0])
        if spread < regular_tol:
            kind = "regular"
        elif res < affine_tol:
            kind = "ellipse"
        elif 2.0 * alt > 0.5 * spread:
            kind = "star"
        elif asym < bowtie_tol:
            kind = "bowtie"
        else:
            kind = "other"
    return FreeHexagonShape(r, e, float(np.abs(state.gradient).max()), A / cell.A_ref,
                            P / cell.P_ref, rad, Q, spread, alt, res, asym, kind, not collapsed,
                            str(traj.message), t_last)


@dataclass(frozen=True)
class FreeMinimumFamily:
    """The set of free-vertex minima for ``j < j_c`` (:func:`free_minimum_family`): every
    hexagon with ``A = A0`` and ``P = P0 - J/K_P``.

    Attributes
    ----------
    reachable : bool
        ``j < j_c`` (otherwise the minimum is the regular hexagon or the collapse, and the other
        fields are NaN).
    area, perimeter : float
        ``A0`` and ``P0 - J/K_P`` (units ``a^2``, ``a``).
    star_radii : tuple of float
        ``(r1, r2)`` of the three-fold star in the set (vertices at 60 degrees, radii
        alternating): ``r1 r2 = beta a^2`` and ``(r1 - r2)^2 = (P/6)^2 - beta a^2``.
    star_vertices : ndarray of shape (6, 2)
        That star, pointy-top orientation; ``b/a = 1`` exactly (three-fold symmetry makes the
        second-moment tensor isotropic).
    Q_min : float
        The least ``b/a`` found over the set (SLSQP from several starts; an upper bound of the
        true minimum).
    min_vertices : ndarray of shape (6, 2)
        The hexagon that reaches ``Q_min``.
    """

    reachable: bool
    area: float
    perimeter: float
    star_radii: tuple
    star_vertices: np.ndarray = field(repr=False)
    Q_min: float = math.nan
    min_vertices: np.ndarray = field(repr=False, default=None)


def free_minimum_family(cell: SingleCell, n_starts: int = 4, seed=0) -> FreeMinimumFamily:
    """The range of ``b/a`` over the degenerate free-vertex minimum (``j < j_c``).

    Parameters
    ----------
    cell : SingleCell
    n_starts : int
        Random starts of the SLSQP search for the least ``b/a``, besides the affine minimum of
        :func:`minimise`.
    seed : int or numpy.random.Generator

    Returns
    -------
    FreeMinimumFamily

    Notes
    -----
    The energy (paper Eq. 1, see :func:`free_hexagon_shape`) depends on the vertices only through
    ``(A, P)``, and ``(A0, P0 - J/K_P)`` is reachable by some hexagon exactly when ``j < j_c``
    (:func:`anisotropic_branch`), so the minimum is the whole set ``A = A0, P = P0 - J/K_P``.
    It holds the three-fold star (``b/a = 1``; the star's area is ``3 sqrt(3) r1 r2 / 2`` and
    its six equal edges ``sqrt(r1^2 + r2^2 - r1 r2)``), the affine ellipses of Sec. III and the
    least ``b/a`` found here: the free energy does not select the anisotropy.
    """
    branch = anisotropic_branch(cell, [0.0])
    nan6 = np.full((6, 2), np.nan)
    if not branch.reachable:
        return FreeMinimumFamily(False, cell.A0, branch.perimeter, (math.nan, math.nan), nan6,
                                 math.nan, nan6)
    a = cell.side
    b = cell.beta * a * a
    h = (branch.perimeter / 6.0) ** 2
    d, ssum = math.sqrt(h - b), math.sqrt(h + 3.0 * b)
    r1, r2 = 0.5 * (ssum + d), 0.5 * (ssum - d)
    ang = np.pi / 2 + np.arange(6) * np.pi / 3
    rad = np.where(np.arange(6) % 2 == 0, r1, r2)
    star = rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    topo = hexagon(a).topology
    cv = topo.corner_vertex

    def Q(x):                      # an iterate with A <= 0 (inverted) is pushed back by 2
        with np.errstate(invalid="ignore", divide="ignore"):
            q = float(fit_ellipse(x.reshape(6, 2)[cv], topo).Q[0])
        return q if np.isfinite(q) else 2.0

    cons = [dict(type="eq", fun=lambda x: cell_areas(x.reshape(6, 2)[cv], topo)[0] - cell.A0),
            dict(type="eq",
                 fun=lambda x: cell_perimeters(x.reshape(6, 2)[cv], topo)[0] - branch.perimeter)]
    rng = np.random.default_rng(seed)
    m = minimise(cell, scan=False)
    r0 = cell.reference_vertices
    starts = [cell.vertices(m.v)] + [r0 * [1.5, 0.6] + 0.05 * a * rng.standard_normal((6, 2))
                                     for _ in range(n_starts)]
    best, best_x = math.inf, nan6
    for x0 in starts:
        res = minimize(Q, np.ravel(x0), method="SLSQP", constraints=cons,
                       options=dict(maxiter=500, ftol=1e-12))
        ok = all(abs(c["fun"](res.x)) < 1e-8 for c in cons)
        if ok and np.isfinite(res.fun) and res.fun < best:
            best, best_x = float(res.fun), res.x.reshape(6, 2)
    return FreeMinimumFamily(True, cell.A0, branch.perimeter, (r1, r2), star, best, best_x)
