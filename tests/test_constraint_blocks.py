"""The sphere constraint (vertexpulse.model.constraint) on small caps of radius R = 3, checked
against closed forms and finite differences built here:

- the drift ``max | |r_i| - R | / R`` of vertices put at known radii, and 0 on a cap without a
  free vertex (where the model has no position block at all);
- the projection puts every free vertex at ``|r| = R`` along its own direction;
- the constrained velocity obeys Eq. (2), ``r_i . r_i' = -gamma (|r_i|^2 - R^2) / 2``, for a
  state off the sphere (so ``R^2``, not ``R`` or ``R^3``, is what the Baumgarte term measures),
  and its multiplier is the closed form of the module docstring;
- the DAE iteration matrix ``dF/dY + c_j dF/dY'`` equals central differences of the residual,
  column by column, on a cap of 14 free vertices.
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse import Protocol, Pulse, VertexEnergy, VertexModel
from vertexpulse.model.constraint import SphereConstraint
from vertexpulse.tissue import spherical_cap_tissue

R = 3.0


def cap_model(n_cells=40, angle=0.9, protocol=None):
    cap = spherical_cap_tissue(n_cells, radius=R, cap_angle=angle, seed=1)
    pr = Protocol(t_final=1.0, nu_A=0.5) if protocol is None else protocol
    return VertexModel(cap, VertexEnergy(cap, K_A=1.0, K_P=0.7, J=0.2), pr)


def off_sphere_state(model, scale):
    """The initial state with free vertex ``i`` at radius ``R (1 + scale_i)``."""
    y = model.initial_state()
    r = y[model.layout.positions].reshape(-1, 3)
    r *= (1.0 + np.asarray(scale))[:, None]
    return y


def test_drift_is_the_largest_relative_radius_error():
    """14 free vertices at radii ``R (1 + s_i)`` with s from -0.03 to 0.02: the drift is 0.03;
    on the sphere it is round-off."""
    m = cap_model()
    nf = len(m.tissue.free)
    assert nf == 14
    s = np.linspace(-0.03, 0.02, nf)
    assert m.drift(off_sphere_state(m, s)) == pytest.approx(0.03, rel=1e-9)
    assert m.drift(m.initial_state()) < 1e-14


def test_drift_without_free_vertices_is_zero():
    """A cap of 12 cells whose 38 vertices are all prescribed (border cells only): no position
    block, nothing to drift."""
    m = cap_model(20, 0.8)
    assert m.constrained and len(m.tissue.free) == 0 and m.layout.positions.stop == 0
    assert m.drift(m.initial_state()) == 0.0
    assert SphereConstraint(R).drift(m.layout, m.initial_state()) == 0.0


def test_projection_puts_the_free_vertices_on_the_sphere_along_their_directions():
    m = cap_model()
    s = np.linspace(-0.2, 0.3, len(m.tissue.free))
    y = off_sphere_state(m, s)
    p = m.project(y)
    r0 = y[m.layout.positions].reshape(-1, 3)
    r1 = p[m.layout.positions].reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm(r1, axis=1), R, rtol=1e-14)
    np.testing.assert_allclose(r1, r0 / (1.0 + s)[:, None], rtol=1e-13)
    np.testing.assert_array_equal(p[m.layout.A0], y[m.layout.A0])


@pytest.mark.parametrize("gamma", [0.0, 7.0])
def test_constrained_velocity_obeys_the_velocity_level_constraint(gamma):
    """Off the sphere (radii ``R (1 +- 1e-2)``): ``r_i . r_i' = -gamma (|r_i|^2 - R^2) / 2``
    for every free vertex (Eq. 2), the multipliers are
    ``(r . grad E - gamma (|r|^2 - R^2) / 2) / |r|^2`` with ``grad E`` from the energy, and
    the A0 rates are untouched by the constraint."""
    m = cap_model()
    nf = len(m.tissue.free)
    y = off_sphere_state(m, 1e-2 * np.where(np.arange(nf) % 2, 1.0, -1.0))
    seg, y = m.segment(0.0, 0.5, y, stabilisation=gamma)
    f = m.rhs(0.2, y, seg)
    lay = m.layout
    r = y[lay.positions].reshape(-1, 3)
    v = f[lay.positions].reshape(-1, 3)
    rr = np.einsum("ia,ia->i", r, r)
    e = rr - R ** 2
    assert np.abs(e).min() > 0.1
    np.testing.assert_allclose(np.einsum("ia,ia->i", r, v), -0.5 * gamma * e,
                               rtol=1e-10, atol=1e-12)
    A0, P0 = m.references(y, seg)
    st = m.energy.evaluate(m.positions(0.2, y), A0, P0)
    g = st.gradient[m.tissue.free]
    lam_ref = (np.einsum("ia,ia->i", r, g) - 0.5 * gamma * e) / rr
    np.testing.assert_allclose(m.multipliers(0.2, y, seg), lam_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(v, -g + lam_ref[:, None] * r, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(f[lay.A0], 0.5 * (st.geometry.area - y[lay.A0]), rtol=1e-12)


def test_dae_iteration_matrix_equals_central_differences():
    """A cap of 14 free vertices with A0 and P0 evolving, a state and derivative off their
    consistent values, Baumgarte rate 5 and ``c_j = 2.3``: every column of the assembled
    ``dF/dY + c_j dF/dY'`` equals ``(F(Y + h e_k, Y' + c_j h e_k) - F(Y - h e_k, Y' - c_j h
    e_k)) / 2h`` (the multiplier columns included: ``dF_r/dlambda = -r``)."""
    pr = Protocol(t_final=1.0, nu_A=0.5, nu_P=0.3,
                  pulses=(Pulse(2, "A", 0.0, 1.0, 0.3), Pulse(3, "P", 0.0, 1.0, 0.3)))
    m = cap_model(protocol=pr)
    seg, y = m.segment(0.0, 0.4, m.initial_state(), stabilisation=5.0)
    lay, dl = m.layout, m.dae_layout
    rng = np.random.default_rng(4)
    y[lay.positions] += 1e-2 * rng.standard_normal(lay.positions.stop)
    Y, Yp, _ = m.consistent_state(0.1, y, seg)
    Y = Y + 1e-2 * rng.standard_normal(dl.size)
    Yp = Yp + 1e-1 * rng.standard_normal(dl.size)
    cj, h = 2.3, 1e-6
    J = m.residual_jacobian_matrix(0.1, Y, Yp, cj, seg).toarray()
    fd = np.empty_like(J)
    for k in range(dl.size):
        ek = np.zeros(dl.size)
        ek[k] = h
        fd[:, k] = (m.residual(0.1, Y + ek, Yp + cj * ek, seg)
                    - m.residual(0.1, Y - ek, Yp - cj * ek, seg)) / (2 * h)
    np.testing.assert_allclose(J, fd, rtol=0, atol=1e-7 * np.abs(J).max())
    # the multiplier columns: -r_i on vertex i's rows
    r = Y[dl.positions].reshape(-1, 3)
    for i in range(len(r)):
        np.testing.assert_allclose(fd[3 * i:3 * i + 3, dl.multipliers.start + i], -r[i],
                                   rtol=1e-7)
