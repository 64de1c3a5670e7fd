"""Holding the vertices on the sphere ``|r| = R``: the constraint as a strategy of the one model.

For every free vertex ``i`` (paper Sec. V, Eq. 2 with the spherical constraint; model note
"Sphere"):

.. math::

    \\dot r_i = -\\nabla_i E + \\lambda_i r_i ,                                  \\qquad (1)\\\\
    0 = r_i \\cdot \\dot r_i + \\tfrac{\\gamma}{2} (|r_i|^2 - R^2) ,              \\qquad (2)

with one Lagrange multiplier ``lambda_i`` per free vertex. (2) is the constraint
``|r_i| = R`` differentiated once (velocity level, so that the DAE has index 1, which IDA needs)
plus a Baumgarte stabilisation term of rate ``gamma``: along exact solutions
``d(|r_i|^2 - R^2)/dt = -gamma (|r_i|^2 - R^2)``, so numerical drift off the sphere decays at rate
``gamma`` instead of accumulating. With ``gamma = 0`` drift is removed instead by projecting
``r_i <- R r_i / |r_i|`` at segment restarts (and outputs); which is better is measured in
``studies/sphere``. ``gamma`` is a solver option, carried by the segment's
:class:`~vertexpulse.model.Switches`.

IDA's algebraic equation is (2) with ``r_i'`` taken from (1) (the semi-explicit index-1 form, see
:meth:`SphereConstraint.residual`).

Eliminating the multiplier from (1)-(2),

.. math::

    \\lambda_i = \\frac{r_i \\cdot \\nabla_i E - \\tfrac{\\gamma}{2} (|r_i|^2 - R^2)}{|r_i|^2},
    \\qquad
    \\dot r_i = -(I - \\hat r_i \\hat r_i^T) \\nabla_i E
        - \\frac{\\gamma}{2} \\frac{|r_i|^2 - R^2}{|r_i|^2} r_i ,

the ODE that CVODE, DOP853 and explicit Euler integrate (:meth:`SphereConstraint.constrain`);
Euler then projects radially after every step, which is the paper's scheme. ``A0``/``P0`` follow
the same equations as in the plane; prescribed vertices (tissue border) are not constrained and
follow their data.

IDA's unknowns are ``Y = (r_free, A0, P0, lambda)`` (:meth:`SphereConstraint.dae_layout`) with
the residual ``F(t, Y, Y')`` of :meth:`SphereConstraint.residual`; its sparse Jacobian
``dF/dY + c_j dF/dY'`` is :meth:`SphereConstraint.residual_jacobian_values`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from vertexpulse.model.layout import StateLayout
from vertexpulse.physics.sparse import CSCAssembler
from vertexpulse.space.sphere import Sphere

__all__ = ["SphereConstraint", "constraint_for"]


def _dot(a, b):
    return np.einsum("ia,ia->i", a, b)


@dataclass(frozen=True)
class SphereConstraint:
    """The free vertices held on ``|r| = R`` (module docstring).

    Parameters
    ----------
    radius : float
        ``R``.
    """

    radius: float

    #: absolute tolerance of the multipliers, relative to ``atol / R`` (a multiplier error
    #: ``d lambda`` moves a vertex at ``R d lambda``)
    MULTIPLIER_ATOL: ClassVar[float] = 1.0

    # ------------------------------------------------------------------ manifold
    def project(self, layout: StateLayout, y: np.ndarray) -> np.ndarray:
        """``y`` with every free vertex moved radially onto the sphere (a copy):
        ``r_i <- R r_i / |r_i|``."""
        y = np.array(y, dtype=float)
        r = y[layout.positions].reshape(-1, 3)
        r *= (self.radius / np.sqrt(_dot(r, r)))[:, None]
        return y

    def drift(self, layout: StateLayout, y: np.ndarray) -> float:
        """Largest ``| |r_i| - R | / R`` over the free vertices of state ``y``."""
        r = np.asarray(y)[layout.positions].reshape(-1, 3)
        if not len(r):
            return 0.0
        return float(np.max(np.abs(np.sqrt(_dot(r, r)) - self.radius)) / self.radius)

    # ------------------------------------------------------------------ ODE
    def constrain(self, r: np.ndarray, f: np.ndarray, gamma: float) -> np.ndarray:
        """Add ``lambda_i r_i`` to the free forces ``f`` (Vf, 3) in place; return ``lambda``
        (Vf,) (module docstring: ``lambda_i = (-r_i . f_i - gamma e_i / 2) / |r_i|^2`` with
        ``f = -grad E`` and ``e_i = |r_i|^2 - R^2``)."""
        rr = _dot(r, r)
        lam = (-_dot(r, f) - 0.5 * gamma * (rr - self.radius ** 2)) / rr
        f += lam[:, None] * r
        return lam

    # ------------------------------------------------------------------ DAE
    @staticmethod
    def dae_layout(layout: StateLayout) -> StateLayout:
        """The ODE layout plus one multiplier per free vertex."""
        return StateLayout(layout.n_vertices, layout.free, layout.n_cells, layout.evolve_A0,
                           layout.evolve_P0, 3, n_multipliers=len(layout.free))

    def multiplier_atol(self, atol: float, gamma: float) -> float:
        """Absolute tolerance of the multipliers: ``MULTIPLIER_ATOL * atol / R``, floored at the
        stabilisation term's round-off. That term, ``gamma (|r|^2 - R^2) / 2``, carries
        round-off ~ ``gamma R^2 eps``, i.e. ~ ``gamma eps / 2`` in the multipliers whatever R
        is; below it IDA's error test (which includes algebraic variables) fails on noise
        (R = 1e4, rtol 1e-10: 96 011 steps instead of 854)."""
        return max(self.MULTIPLIER_ATOL * atol / self.radius,
                   10.0 * gamma * np.finfo(float).eps)

    @staticmethod
    def residual_assembler(dl: StateLayout, n: int, jac_rows: np.ndarray,
                           jac_cols: np.ndarray) -> tuple[CSCAssembler, np.ndarray]:
        """Assembler of IDA's iteration matrix from the ODE Jacobian's contributions
        (``jac_rows``, ``jac_cols``; ``n`` ODE unknowns), and for each contribution the position
        row it scales in ``F_lambda`` (see :meth:`residual_jacobian_values`)."""
        nf = dl.n_multipliers
        npos = 3 * nf
        pos = np.arange(npos)
        mult = dl.multipliers.start + np.repeat(np.arange(nf), 3)
        diag = np.arange(n)
        jr, jc = jac_rows, jac_cols
        # F_lambda_i picks r_i^T times the rows of the ODE Jacobian that belong to vertex i
        lam_rows = np.where((jr >= 0) & (jr < npos), dl.multipliers.start + jr // 3, -1)
        lam_src = np.where((jr >= 0) & (jr < npos), jr, 0)
        mdiag = dl.multipliers.start + np.arange(nf)
        rows = [jr, diag, pos, lam_rows, mult, mdiag]
        cols = [jc, diag, mult, jc, pos, mdiag]
        return CSCAssembler(np.concatenate(rows), np.concatenate(cols), (dl.size, dl.size)), \
            lam_src

    def residual(self, dl: StateLayout, n: int, Y: np.ndarray, Yp: np.ndarray, gamma: float,
                 out: np.ndarray) -> np.ndarray:
        """``F(t, Y, Y')`` of Eqs. (1)-(2) and the ``A0``/``P0`` equations, shape (dae size,),
        written into ``out``, whose first ``n`` entries hold the unconstrained rates
        ``f = (-grad E, X0 rates)`` at ``Y[:n]`` on entry.

        ``F_r = r' - f - lambda r``; ``F_X0 = X0' - (rate of X0)``;
        ``F_lambda = r . (f + lambda r) + gamma (|r|^2 - R^2) / 2``: Eq. (2) with ``r'`` taken
        from Eq. (1), the semi-explicit index-1 form, so that ``lambda`` is a function of the
        positions alone (with IDA's ``r'`` instead it would carry ``c_j`` times its round-off).
        Large ``gamma`` still makes tight tolerances expensive (``studies/sphere``: ``gamma =
        1e4`` at rtol 1e-10 stalls).
        """
        f = out[:n]
        r = Y[dl.positions].reshape(-1, 3)
        lam = Y[dl.multipliers]
        fr = f[dl.positions].reshape(-1, 3)
        fr += lam[:, None] * r
        rr = _dot(r, r)
        out[dl.multipliers] = _dot(r, fr) + 0.5 * gamma * (rr - self.radius ** 2)
        np.subtract(Yp[:n], f, out=f)
        return out

    @staticmethod
    def residual_jacobian_values(dl: StateLayout, n: int, Y: np.ndarray, jf: np.ndarray,
                                 f: np.ndarray, cj: float, gamma: float,
                                 lam_src: np.ndarray) -> np.ndarray:
        """Contributions to ``dF/dY + c_j dF/dY'`` in the order of :meth:`residual_assembler`.

        With ``J_f = df/dy`` of the unconstrained flow (contributions ``jf``) and ``f`` the free
        forces ``-grad E`` (Vf, 3): ``dF/dy = c_j I - J_f`` on the ODE unknowns, minus
        ``lambda_i I`` on the position blocks; ``dF_r_i/dlambda_i = -r_i``;
        ``dF_lambda_i/dy = r_i^T J_f[i, :] + (f_i + (2 lambda_i + gamma) r_i)^T`` on ``r_i``;
        ``dF_lambda_i/dlambda_i = |r_i|^2``.
        """
        lam = Y[dl.multipliers]
        r = Y[dl.positions].reshape(-1, 3)
        d = np.full(n, float(cj))
        d[dl.positions] -= np.repeat(lam, 3)
        rflat = r.ravel()
        lam_vals = rflat[lam_src] * jf
        diag_lam = f + (2.0 * lam + gamma)[:, None] * r
        return np.concatenate([-jf, d, -rflat, lam_vals, diag_lam.ravel(), _dot(r, r)])


def constraint_for(space) -> SphereConstraint | None:
    """The constraint a tissue's space imposes on its free vertices: a
    :class:`SphereConstraint` on a :class:`~vertexpulse.space.Sphere`, None in a flat space."""
    if isinstance(space, Sphere):
        return SphereConstraint(float(space.radius))
    return None
