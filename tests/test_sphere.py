"""Numbers from the sphere space: geometry, the one VertexEnergy's exact gradient and exact Hessian
(through the normal) against central finite differences, rotation invariance, the planar limit
R -> inf, the same energy on plane, periodic box and sphere, tangent-plane anisotropy and the
synthetic spherical-cap builder."""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.tissue import builders
from vertexpulse.physics import VertexEnergy
from vertexpulse.errors import TissueError
from vertexpulse.space import (Sphere, area_hessian_blocks, polygon_geometry, sphere_geometry,
                               tangent_plane_corners)
from vertexpulse.physics import anisotropy
from vertexpulse.tissue import spherical_cap_tissue
from vertexpulse.tissue import Tissue
from vertexpulse.mesh import Topology

# the oracle checks on both kernels: compiled (the default) and numpy (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("each_kernels")

SQRT3 = np.sqrt(3.0)


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def cap(seed=1):
    return spherical_cap_tissue(40, radius=2.0, cap_angle=0.8, seed=seed)


def single_polygon(k=7, radius=1.5, seed=3):
    """One irregular spherical k-gon (vertices pushed slightly off the sphere too)."""
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * np.arange(k) / k + 0.3 * rng.uniform(-1, 1, k) * np.pi / k
    x = 0.5 * np.stack([np.cos(ang), np.sin(ang), np.zeros(k)], axis=1)
    x[:, 2] = radius
    v = radius * x / np.linalg.norm(x, axis=1)[:, None]
    v = v @ _rotation([0.3, -1.0, 0.4], 0.9).T
    v += 0.02 * rng.standard_normal(v.shape)
    return Tissue(Topology.from_cells(k, [list(range(k))]), v, Sphere(radius))


def cases():
    t = cap()
    rng = np.random.default_rng(0)
    r_cap = t.vertices + 0.01 * rng.standard_normal(t.vertices.shape)   # off the sphere too
    s = single_polygon()
    return [("cap", t, r_cap), ("polygon", s, s.vertices)]


def _setup(t, r, K_A=1.3, K_P=0.7, J=0.4):
    e = VertexEnergy(t, K_A=K_A, K_P=K_P, J=J)
    g = sphere_geometry(e.corner_positions(r), t.topology)
    return e, 0.9 * g.area, 1.1 * g.perimeter


def _fd_gradient(e, r, A0, P0, h=1e-6):
    g = np.zeros_like(r)
    for v in range(r.shape[0]):
        for a in range(3):
            rp, rm = r.copy(), r.copy()
            rp[v, a] += h
            rm[v, a] -= h
            g[v, a] = (e.energy(rp, A0, P0) - e.energy(rm, A0, P0)) / (2 * h)
    return g


def _fd_hessian(e, r, A0, P0, h=1e-6):
    n = r.size
    H = np.zeros((n, n))
    for j in range(n):
        rp, rm = r.copy().ravel(), r.copy().ravel()
        rp[j] += h
        rm[j] -= h
        H[:, j] = (e.gradient(rp.reshape(r.shape), A0, P0)
                   - e.gradient(rm.reshape(r.shape), A0, P0)).ravel() / (2 * h)
    return H


# -- space ----------------------------------------------------------------------------------------
def test_sphere_space_interface():
    s = Sphere(2.5)
    assert s.dim == 3 and s.periodic is False
    assert s.corner_offsets(np.zeros((4, 2), int)).shape == (4, 3)
    assert not s.corner_offsets(np.zeros((4, 2), int)).any()
    assert s.to_dict() == {"kind": "sphere", "radius": 2.5}
    with pytest.raises(TissueError):
        Sphere(-1.0)
    with pytest.raises(TissueError):
        spherical_cap_tissue(40, cap_angle=4.0)


# -- geometry -------------------------------------------------------------------------------------
def test_area_is_fan_projected_on_centroid_normal():
    t = single_polygon()
    p = t.corner_positions()
    g = sphere_geometry(p, t.topology)
    m = p.mean(axis=0)
    n = m / np.linalg.norm(m)
    fan = sum(0.5 * np.dot(n, np.cross(p[i] - p[0], p[i + 1] - p[0])) for i in range(1, 6))
    assert g.area[0] == pytest.approx(fan, rel=1e-13)
    chords = sum(np.linalg.norm(p[(i + 1) % 7] - p[i]) for i in range(7))
    assert g.perimeter[0] == pytest.approx(chords, rel=1e-13)
    np.testing.assert_allclose(g.normal[0], n, atol=1e-15)
    # the tangent-plane projection has the same (shoelace) area
    q = tangent_plane_corners(p, t.topology)
    shoelace = 0.5 * np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1])
    assert shoelace == pytest.approx(g.area[0], rel=1e-12)


@pytest.mark.parametrize("name,t,r", cases(), ids=["cap", "polygon"])
def test_area_and_perimeter_gradients_fd(name, t, r):
    topo = t.topology
    p = r[topo.corner_vertex]
    g = sphere_geometry(p, topo)
    h = 1e-6
    for i in range(0, topo.n_corners, max(1, topo.n_corners // 25)):
        c = topo.corner_cell[i]
        for a in range(3):
            pp, pm = p.copy(), p.copy()
            pp[i, a] += h
            pm[i, a] -= h
            gp, gm = sphere_geometry(pp, topo), sphere_geometry(pm, topo)
            assert (gp.area[c] - gm.area[c]) / (2 * h) == pytest.approx(
                g.grad_area[i, a], abs=1e-8)
            assert (gp.perimeter[c] - gm.perimeter[c]) / (2 * h) == pytest.approx(
                g.grad_perimeter[i, a], abs=1e-8)


def test_area_hessian_blocks_fd():
    t = single_polygon(k=5)
    P = t.corner_positions()[None]
    k = P.shape[1]
    B = area_hessian_blocks(P)[0].transpose(0, 2, 1, 3).reshape(3 * k, 3 * k)
    topo = Topology.from_cells(k, [list(range(k))])
    h = 1e-5
    fd = np.zeros_like(B)
    x = P[0].ravel()
    for j in range(3 * k):
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        fd[:, j] = (sphere_geometry(xp.reshape(k, 3), topo).grad_area.ravel()
                    - sphere_geometry(xm.reshape(k, 3), topo).grad_area.ravel()) / (2 * h)
    assert np.abs(B - B.T).max() < 1e-14
    assert np.linalg.norm(B - fd) <= 1e-8 * np.linalg.norm(B)
    # the normal's terms matter: they couple non-consecutive corners
    assert np.abs(B[0:3, 6:9]).max() > 1e-3


# -- energy ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,t,r", cases(), ids=["cap", "polygon"])
def test_gradient_fd(name, t, r):
    e, A0, P0 = _setup(t, r)
    g = e.gradient(r, A0, P0)
    fd = _fd_gradient(e, r, A0, P0)
    assert np.linalg.norm(g - fd) <= 1e-6 * np.linalg.norm(g)
    assert np.linalg.norm(g) > 1e-2


@pytest.mark.parametrize("name,t,r", cases(), ids=["cap", "polygon"])
def test_hessian_fd(name, t, r):
    e, A0, P0 = _setup(t, r)
    H = e.hessian(r, A0, P0)
    assert H.shape == (r.size, r.size)
    Hd = H.toarray()
    fd = _fd_hessian(e, r, A0, P0)
    assert np.linalg.norm(Hd - fd) <= 1e-6 * np.linalg.norm(Hd)
    assert np.abs(Hd - Hd.T).max() <= 1e-12 * np.abs(Hd).max()
    rows, cols = e.hessian_positions()
    vals = e.hessian_values(e.evaluate(r, A0, P0))
    assert rows.shape == cols.shape == vals.shape
    out = np.empty_like(vals)
    np.testing.assert_array_equal(e.hessian_values(e.evaluate(r, A0, P0), out=out,
                                                   scale=-2.0), -2.0 * vals)


def test_line_tension_counts_each_edge_once():
    t = cap()
    e = VertexEnergy(t, K_A=0.0, K_P=0.0, J=0.8)
    st = e.evaluate(t.vertices, 0.0, 0.0)
    edges = t.topology.edges
    a, b = edges.vertices.T
    total = np.linalg.norm(t.vertices[b] - t.vertices[a], axis=1).sum()
    assert st.energy == pytest.approx(0.8 * total, rel=1e-13)


@pytest.mark.parametrize("name,t,r", cases(), ids=["cap", "polygon"])
def test_rotation_invariance(name, t, r):
    e, A0, P0 = _setup(t, r)
    st = e.evaluate(r, A0, P0)
    for axis in ([0, 0, 1], [1, 0, 0], [0.4, -0.7, 0.2]):
        Rm = _rotation(axis, 0.83)
        er = e.energy(r @ Rm.T, A0, P0)
        assert abs(er - st.energy) <= 1e-12 * abs(st.energy)
        np.testing.assert_allclose(e.gradient(r @ Rm.T, A0, P0), st.gradient @ Rm.T,
                                   atol=1e-12 * np.abs(st.gradient).max())
    torque = np.cross(r, st.gradient).sum(axis=0)
    assert np.abs(torque).max() <= 1e-12 * np.abs(r).max() * np.abs(st.gradient).sum()
    assert np.abs(st.gradient).max() > 1e-2


# -- planar limit ---------------------------------------------------------------------------------
def _to_sphere(xy, R):
    """Radial projection of the tangent plane at the north pole onto the sphere of radius R."""
    x = np.column_stack([xy, np.full(len(xy), float(R))])
    return R * x / np.linalg.norm(x, axis=1)[:, None]


def test_planar_limit_regular_hexagon():
    a = 1.0
    hexa = builders.hexagon(a)
    for R in (10.0, 100.0, 1000.0):
        v = _to_sphere(hexa.vertices, R)
        t = Tissue(hexa.topology, v, Sphere(R))
        g = sphere_geometry(t.corner_positions(), t.topology)
        assert abs(g.area[0] / (1.5 * SQRT3 * a * a) - 1) <= 2 * a * a / R ** 2
        assert abs(g.perimeter[0] / (6 * a) - 1) <= 2 * a * a / R ** 2
        assert abs(g.area[0] / (1.5 * SQRT3 * a * a) - 1) > 0.1 * a * a / R ** 2


def _flower():
    ang = np.pi / 2 + np.arange(6) * np.pi / 3
    hexa = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    centres = [(0.0, 0.0)] + [(SQRT3 * np.cos(t), SQRT3 * np.sin(t))
                              for t in np.arange(6) * np.pi / 3]
    t = builders.from_polygons([np.asarray(c) + hexa for c in centres])
    rng = np.random.default_rng(5)
    v = t.vertices + 0.05 * rng.standard_normal(t.vertices.shape)
    return Tissue(t.topology, v, t.space)


def test_planar_limit_energy_and_gradient():
    flat = _flower()
    ve = VertexEnergy(flat, K_A=1.0, K_P=0.5, J=0.3)
    C = flat.topology.n_cells
    A0, P0 = np.full(C, 2.2), np.full(C, 5.0)
    st_flat = ve.evaluate(flat.vertices, A0, P0)
    de, dg = [], []
    for R in (30.0, 300.0, 3000.0):
        v = _to_sphere(flat.vertices, R)
        t = Tissue(flat.topology, v, Sphere(R))
        st = VertexEnergy(t, K_A=1.0, K_P=0.5, J=0.3).evaluate(v, A0, P0)
        de.append(abs(st.energy - st_flat.energy) / st_flat.energy)
        dg.append(np.linalg.norm(st.gradient[:, :2] - st_flat.gradient)
                  / np.linalg.norm(st_flat.gradient))
    # energy and gradient (tangent components) both converge as 1/R^2 (patch size / R)^2
    assert de[0] < 5e-2 and dg[0] < 1e-1
    assert de[1] < de[0] / 50 and de[2] < de[1] / 50
    assert dg[1] < dg[0] / 50 and dg[2] < dg[1] / 50


# -- one energy, three spaces --------------------------------------------------------------------
def test_periodic_box_is_the_plane_of_its_corners():
    """The same VertexEnergy on a periodic box and on the open patch of its unwrapped corners
    (every corner its own vertex, line tension J/2 per corner as on the shared edges): the same
    energy, and gradient and Hessian pulled back through the corner -> vertex map."""
    box = builders.regular_tissue(4, 6, seed=1)
    topo = box.topology
    r = box.vertices + 0.03 * np.random.default_rng(2).standard_normal(box.vertices.shape)
    p = box.corner_positions(r)
    off = topo.cell_offsets
    patch = Tissue.from_cells(p, [np.arange(a, b) for a, b in zip(off[:-1], off[1:])])
    assert box.space.periodic and not patch.space.periodic
    eb = VertexEnergy(box, K_A=1.3, K_P=0.5, J=0.4)
    ep = VertexEnergy(patch, K_A=1.3, K_P=0.5, J=0.4)
    np.testing.assert_array_equal(eb.line_tension, 0.2)        # every edge of the box is shared
    ep.line_tension = np.full(topo.n_corners, 0.2)
    g = polygon_geometry(p, topo)
    A0, P0 = 0.9 * g.area, 1.1 * g.perimeter
    sb, sp = eb.evaluate(r, A0, P0), ep.evaluate(p, A0, P0)
    assert sb.energy == pytest.approx(sp.energy, rel=1e-14)
    dof = (2 * topo.corner_vertex[:, None] + np.arange(2)).ravel()
    pull = np.zeros((p.size, r.size))
    pull[np.arange(p.size), dof] = 1.0
    np.testing.assert_allclose(pull.T @ sp.gradient.ravel(), sb.gradient.ravel(), rtol=0,
                               atol=1e-13 * np.abs(sb.gradient).max())
    Hb, Hp = eb.hessian(r, A0, P0).toarray(), ep.hessian(p, A0, P0).toarray()
    np.testing.assert_allclose(pull.T @ Hp @ pull, Hb, rtol=0, atol=1e-13 * np.abs(Hb).max())


def test_flat_tissue_far_from_the_centre_is_planar():
    """The same VertexEnergy on the sphere's space, for a flat tissue in the plane z = R: the
    normals tend to z as 1/R, so energy, tangent gradient and the tangent block of the Hessian
    tend to the planar ones as 1/R^2; the Hessian stays exactly symmetric."""
    flat = _flower()
    V, C = flat.n_vertices, flat.n_cells
    A0, P0 = np.full(C, 2.2), np.full(C, 5.0)
    ve = VertexEnergy(flat, K_A=1.0, K_P=0.5, J=0.3)
    st0 = ve.evaluate(flat.vertices, A0, P0)
    H0 = ve.hessian(flat.vertices, A0, P0).toarray()
    xy = (3 * np.arange(V)[:, None] + np.arange(2)).ravel()
    errors = []
    for R in (1e2, 1e3, 1e4):
        v = np.column_stack([flat.vertices, np.full(V, R)])
        e = VertexEnergy(Tissue(flat.topology, v, Sphere(R)), K_A=1.0, K_P=0.5, J=0.3)
        st = e.evaluate(v, A0, P0)
        H = e.hessian(v, A0, P0).toarray()
        assert np.abs(H - H.T).max() <= 1e-14 * np.abs(H).max()
        errors.append((abs(st.energy / st0.energy - 1), max_rel(st.gradient[:, :2], st0.gradient),
                       max_rel(H[np.ix_(xy, xy)], H0)))
        with pytest.raises(ValueError, match="shape"):
            e.evaluate(flat.vertices, A0, P0)               # planar positions on the sphere
    with pytest.raises(ValueError, match="shape"):
        ve.evaluate(v, A0, P0)                              # 3-D positions in the plane
    errors = np.array(errors)
    assert (errors[0] < 1e-3).all()
    np.testing.assert_allclose(errors[1:] / errors[:-1], 1e-2, rtol=0.05)     # order 1/R^2


def max_rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


# -- anisotropy -----------------------------------------------------------------------------------
def test_tangent_plane_Q_of_regular_hexagon():
    R, a = 3.0, 0.7
    ang = np.arange(6) * np.pi / 3 + 0.2
    v = np.stack([a * np.cos(ang), a * np.sin(ang), np.full(6, np.sqrt(R * R - a * a))], axis=1)
    topo = Topology.from_cells(6, [list(range(6))])
    sphere = Sphere(R)
    for axis, angle in (([1, 0, 0], 0.0), ([1, 2, 3], 1.1), ([0, 1, 0], np.pi / 2)):
        p = v @ _rotation(axis, angle).T
        assert anisotropy(p, topo, space=sphere)[0] == pytest.approx(1.0, abs=1e-12)
        assert anisotropy(p, topo, method="vertex", space=sphere)[0] == pytest.approx(
            1.0, abs=1e-12)
        g = sphere_geometry(p, topo)
        assert g.area[0] == pytest.approx(1.5 * SQRT3 * a * a, rel=1e-13)
    # a stretched hexagon: Q below 1, and the same from any orientation
    w = v.copy()
    w[:, 0] *= 1.5
    q0 = anisotropy(w, topo, space=sphere)[0]
    assert q0 < 0.8
    assert anisotropy(w @ _rotation([1, 2, 3], 1.1).T, topo, space=sphere)[0] == pytest.approx(
        q0, rel=1e-12)


# -- cap builder ----------------------------------------------------------------------------------
def test_cap_builder_reproducible_and_positive():
    t1, t2 = cap(seed=7), cap(seed=7)
    assert t1.topology.n_cells == t2.topology.n_cells
    np.testing.assert_array_equal(t1.vertices, t2.vertices)
    np.testing.assert_array_equal(t1.topology.corner_vertex, t2.topology.corner_vertex)
    np.testing.assert_array_equal(t1.prescribed, t2.prescribed)
    t3 = cap(seed=8)
    assert t3.vertices.shape != t1.vertices.shape or not np.allclose(t3.vertices, t1.vertices)
    for t in (t1, t3, spherical_cap_tissue(120, radius=5.0, cap_angle=1.2, seed=0)):
        assert isinstance(t.space, Sphere)
        R = t.space.radius
        np.testing.assert_allclose(np.linalg.norm(t.vertices, axis=1), R, rtol=1e-12)
        g = sphere_geometry(t.corner_positions(), t.topology)
        assert (g.area > 0).all() and (t.topology.cell_sizes >= 3).all()
        assert t.topology.n_cells >= 10
        edges = t.topology.edges
        border_v = np.unique(edges.vertices[edges.is_border])
        assert np.isin(border_v, t.prescribed).all()
        assert len(t.prescribed) < t.topology.n_vertices
        # cells tile the cap: normals point outwards, close to the vertex directions
        assert (np.einsum("ca,ca->c", g.normal, g.centroid) > 0).all()
