"""Dynamics on the sphere ``|r| = R``: the constrained gradient flow as an ODE and as a DAE.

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
``studies/sphere``.

IDA's algebraic equation is (2) with ``r_i'`` taken from (1) (the semi-explicit index-1 form, see
:meth:`SphereModel.residual`).

Eliminating the multiplier from (1)-(2),

.. math::

    \\lambda_i = \\frac{r_i \\cdot \\nabla_i E - \\tfrac{\\gamma}{2} (|r_i|^2 - R^2)}{|r_i|^2},
    \\qquad
    \\dot r_i = -(I - \\hat r_i \\hat r_i^T) \\nabla_i E
        - \\frac{\\gamma}{2} \\frac{|r_i|^2 - R^2}{|r_i|^2} r_i ,

the ODE that CVODE and explicit Euler integrate (:meth:`SphereModel.rhs`); Euler then projects
radially after every step, which is the paper's scheme. ``A0``/``P0`` follow the same equations
as in the plane (:mod:`vertexpulse.model`); prescribed vertices (tissue border) are not
constrained and follow their data.

IDA's unknowns are ``Y = (r_free, A0, P0, lambda)`` (:attr:`SphereModel.dae_layout`) with the
residual ``F(t, Y, Y')`` of :meth:`SphereModel.residual`; its sparse Jacobian
``dF/dY + c_j dF/dY'`` is :meth:`SphereModel.residual_jacobian`.
"""

from __future__ import annotations

import numpy as np

from vertexpulse.model.layout import StateLayout
from vertexpulse.model.model import VertexModel
from vertexpulse.physics.sparse import CSCAssembler

__all__ = ["SphereModel"]


class SphereModel(VertexModel):
    """The vertex model on a :class:`~vertexpulse.sphere.Sphere` (see the module docstring).

    Parameters
    ----------
    tissue : Tissue
        On a :class:`~vertexpulse.sphere.Sphere`; its free vertices should start on it.
    energy : SphereEnergy
    protocol, motion, A0_init, P0_init
        As for :class:`~vertexpulse.model.VertexModel`.

    Attributes
    ----------
    radius : float
    stabilisation : float
        ``gamma`` of Eq. (2) (set by the solver from its options; 0 = plain velocity level).
    dae_layout : StateLayout
        The ODE layout plus one multiplier per free vertex.
    """

    constrained = True

    def __init__(self, tissue, energy, protocol, motion=None, A0_init=None, P0_init=None):
        from vertexpulse.space.sphere import Sphere

        if not isinstance(tissue.space, Sphere):
            raise TypeError(f"SphereModel needs a tissue on a Sphere, got {tissue.space!r}")
        self.radius = float(tissue.space.radius)
        self.stabilisation = 0.0
        super().__init__(tissue, energy, protocol, motion, A0_init, P0_init)
        lay = self.layout
        n_free = len(tissue.free)
        self.dae_layout = StateLayout(lay.n_vertices, lay.free, lay.n_cells, lay.evolve_A0,
                                      lay.evolve_P0, 3, n_multipliers=n_free)
        self._build_residual_pattern()

    # ------------------------------------------------------------------ geometry
    def geometry(self, r):
        """:func:`~vertexpulse.sphere.sphere_geometry` of all vertex positions ``r`` (V, 3)."""
        from vertexpulse.space.sphere import sphere_geometry

        return sphere_geometry(self.tissue.corner_positions(r), self.topology)

    def shape(self, r, method="area"):
        """Anisotropy ``b/a`` on each cell's tangent plane (model note), shape (C,)."""
        from vertexpulse.physics.shape import sphere_anisotropy

        return sphere_anisotropy(self.tissue.corner_positions(r), self.topology, method)

    def project(self, y):
        """``y`` with every free vertex moved radially onto the sphere (a copy):
        ``r_i <- R r_i / |r_i|``."""
        y = np.array(y, dtype=float)
        r = y[self.layout.positions].reshape(-1, 3)
        r *= (self.radius / np.sqrt(np.einsum("ia,ia->i", r, r)))[:, None]
        return y

    def drift(self, y) -> float:
        """Largest ``| |r_i| - R | / R`` over the free vertices of state ``y``."""
        r = np.asarray(y)[self.layout.positions].reshape(-1, 3)
        if not len(r):
            return 0.0
        return float(np.max(np.abs(np.sqrt(np.einsum("ia,ia->i", r, r)) - self.radius))
                     / self.radius)

    # ------------------------------------------------------------------ ODE
    def _constrain(self, r, f):
        """Add ``lambda_i r_i`` to the free forces ``f`` (Vf, 3) in place; return ``lambda``
        (module docstring: ``lambda_i = (-r_i . f_i - gamma e_i / 2) / |r_i|^2`` with
        ``f = -grad E``)."""
        rr = np.einsum("ia,ia->i", r, r)
        lam = (-np.einsum("ia,ia->i", r, f) - 0.5 * self.stabilisation * (rr - self.radius ** 2)) \
            / rr
        f += lam[:, None] * r
        return lam

    def rhs(self, t, y, out=None):
        """``dy/dt`` of the constrained ODE (module docstring), shape (size,)."""
        out = super().rhs(t, y, out)
        lay = self.layout
        self._constrain(y[lay.positions].reshape(-1, 3), out[lay.positions].reshape(-1, 3))
        return out

    def multipliers(self, t, y) -> np.ndarray:
        """``lambda`` (Vf,) consistent with state ``y`` (the ODE layout)."""
        f = VertexModel.rhs(self, t, y)
        lay = self.layout
        return self._constrain(y[lay.positions].reshape(-1, 3), f[lay.positions].reshape(-1, 3))

    def jtimes_setup(self, t, y):
        raise NotImplementedError("exact Jacobian-vector products are planar only; on the sphere "
                                  "use solver.jtimes = 'dq'")

    # ------------------------------------------------------------------ DAE
    def consistent_state(self, t, y) -> tuple[np.ndarray, np.ndarray]:
        """IDA's ``(Y, Y')`` at ``(t, y)``: the multipliers of Eq. (2) and the velocities of
        Eq. (1) (``lambda' = 0``), so that ``F(t, Y, Y') = 0``."""
        dl = self.dae_layout
        n = self.layout.size
        y = np.asarray(y, dtype=float)
        if y.shape != (n,):
            raise ValueError(f"state of shape {y.shape} does not match the layout "
                             f"{self.layout.describe()} (size {n})")
        Y = np.zeros(dl.size)
        Y[:n] = y
        Yp = np.zeros(dl.size)
        Yp[:n] = self.rhs(t, y)
        Y[dl.multipliers] = self.multipliers(t, y)
        return Y, Yp

    def residual(self, t, Y, Yp, out=None):
        """``F(t, Y, Y')`` of Eqs. (1)-(2) and the ``A0``/``P0`` equations, shape (dae size,).

        ``F_r = r' - f - lambda r`` with ``f = -grad E``; ``F_X0 = X0' - (rate of X0)``;
        ``F_lambda = r . (f + lambda r) + gamma (|r|^2 - R^2) / 2``: Eq. (2) with ``r'`` taken
        from Eq. (1), the semi-explicit index-1 form, so that ``lambda`` is a function of the
        positions alone (with IDA's ``r'`` instead it would carry ``c_j`` times its round-off).
        Large ``gamma`` still makes tight tolerances expensive (``studies/sphere``: ``gamma =
        1e4`` at rtol 1e-10 stalls).
        """
        dl = self.dae_layout
        n = self.layout.size
        if out is None:
            out = np.empty(dl.size)
        y = Y[:n]
        f = out[:n]
        VertexModel.rhs(self, t, y, f)                  # unconstrained: -grad E, X0 rates
        r = y[dl.positions].reshape(-1, 3)
        lam = Y[dl.multipliers]
        fr = f[dl.positions].reshape(-1, 3)
        fr += lam[:, None] * r
        rr = np.einsum("ia,ia->i", r, r)
        out[dl.multipliers] = np.einsum("ia,ia->i", r, fr) \
            + 0.5 * self.stabilisation * (rr - self.radius ** 2)
        np.subtract(Yp[:n], f, out=f)
        return out

    def _build_residual_pattern(self):
        dl = self.dae_layout
        n = self.layout.size
        nf = len(self.tissue.free)
        npos = 3 * nf
        pos = np.arange(npos)
        mult = dl.multipliers.start + np.repeat(np.arange(nf), 3)
        diag = np.arange(n)
        jr, jc = self._jac_rows, self._jac_cols
        # F_lambda_i picks r_i^T times the rows of the ODE Jacobian that belong to vertex i
        lam_rows = np.where((jr >= 0) & (jr < npos), dl.multipliers.start + jr // 3, -1)
        self._lam_src = np.where((jr >= 0) & (jr < npos), jr, 0)
        mdiag = dl.multipliers.start + np.arange(nf)
        rows = [jr, diag, pos, lam_rows, mult, mdiag]
        cols = [jc, diag, mult, jc, pos, mdiag]
        self.residual_assembler = CSCAssembler(np.concatenate(rows), np.concatenate(cols),
                                               (dl.size, dl.size))

    @property
    def residual_pattern(self):
        """Sparsity pattern of IDA's iteration matrix (scipy CSC)."""
        return self.residual_assembler.pattern

    def residual_jacobian_values(self, t, Y, Yp, cj) -> np.ndarray:
        """Contributions to ``dF/dY + c_j dF/dY'`` in the order of the pattern.

        With ``J_f = df/dy`` of the unconstrained flow (:meth:`VertexModel.jacobian_values`):
        ``dF/dy = c_j I - J_f`` on the ODE unknowns, minus ``lambda_i I`` on the position blocks;
        ``dF_r_i/dlambda_i = -r_i``; ``dF_lambda_i/dy = r_i^T J_f[i, :] + (f_i + (2 lambda_i +
        gamma) r_i)^T`` on ``r_i``; ``dF_lambda_i/dlambda_i = |r_i|^2``.
        """
        dl = self.dae_layout
        n = self.layout.size
        y = Y[:n]
        jf, st = self._jacobian_values(t, y)
        lam = Y[dl.multipliers]
        r = y[dl.positions].reshape(-1, 3)
        f = -(st.gradient if self._all_free else st.gradient[self.tissue.free])   # (Vf, 3)
        d = np.full(n, float(cj))
        d[dl.positions] -= np.repeat(lam, 3)
        rflat = r.ravel()
        lam_vals = rflat[self._lam_src] * jf
        diag_lam = f + (2.0 * lam + self.stabilisation)[:, None] * r
        return np.concatenate([-jf, d, -rflat, lam_vals, diag_lam.ravel(),
                               np.einsum("ia,ia->i", r, r)])

    def residual_jacobian(self, t, Y, Yp, cj, out=None):
        """CSC data of ``dF/dY + c_j dF/dY'`` (order of :attr:`residual_pattern`)."""
        return self.residual_assembler.data(self.residual_jacobian_values(t, Y, Yp, cj), out)

    def residual_jacobian_matrix(self, t, Y, Yp, cj):
        return self.residual_assembler.matrix(self.residual_jacobian_values(t, Y, Yp, cj))
