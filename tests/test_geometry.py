"""Numbers from vertexpulse.space.polygon and vertexpulse.physics.shape: closed forms, finite
differences and invariants (the box tiling, precision far from the origin)."""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.tissue import builders
from vertexpulse.space import (
    cell_areas,
    cell_centroids,
    cell_perimeters,
    centroid_jacobian,
    edge_vectors,
    polygon_geometry,
    second_moments,
    vertex_centroids,
)
from vertexpulse.physics import METHODS, fit_ellipse
from vertexpulse.tissue import Tissue

SQRT3 = np.sqrt(3.0)


# -- tissues --------------------------------------------------------------------------------------
def flower(noise: float = 0.05, seed: int = 5) -> Tissue:
    """Seven noisy pointy-top hexagons (a centre and its ring) on the open plane."""
    return builders.flower(noise, seed)


@pytest.fixture(scope="module")
def regular():
    return builders.regular_tissue(6, 8, seed=1)


@pytest.fixture(scope="module")
def voronoi():
    return builders.voronoi_tissue(48, seed=1)


@pytest.fixture(scope="module", params=["regular", "voronoi", "flower"])
def tissue(request):
    if request.param == "flower":
        return flower()
    return request.getfixturevalue(request.param)


def polygon(points) -> Tissue:
    """One counter-clockwise polygon on the open plane."""
    points = np.asarray(points, dtype=float)
    return Tissue.from_cells(points, [list(range(len(points)))])


def regular_ngon(n: int, scale=(1.0, 1.0)) -> Tissue:
    ang = 2 * np.pi * np.arange(n) / n
    return polygon(np.stack([scale[0] * np.cos(ang), scale[1] * np.sin(ang)], axis=1))


def max_rel(a, b) -> float:
    """``max |a - b| / max |b|``."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(b).max())


# -- closed forms ---------------------------------------------------------------------------------
@pytest.mark.parametrize("side", [1.0, 2.5])
def test_hexagon_area_perimeter_centroid(side):
    t = builders.hexagon(side)
    p, topo = t.corner_positions(), t.topology
    g = polygon_geometry(p, topo)
    np.testing.assert_allclose(g.area, [1.5 * SQRT3 * side ** 2], rtol=1e-14)
    np.testing.assert_allclose(g.perimeter, [6 * side], rtol=1e-14)
    np.testing.assert_allclose(g.length, side, rtol=1e-14)
    np.testing.assert_allclose(cell_areas(p, topo), g.area, rtol=1e-15)
    np.testing.assert_allclose(cell_perimeters(p, topo), g.perimeter, rtol=1e-15)
    np.testing.assert_allclose(cell_centroids(p, topo), [[0.0, 0.0]], atol=1e-14 * side)
    np.testing.assert_allclose(vertex_centroids(p, topo), [[0.0, 0.0]], atol=1e-14 * side)
    # the exact derivatives of a regular hexagon: dA/dp_i = (sqrt(3)/2) a * outward radial unit,
    # dP/dp_i = u_{i-1} - u_i = radial unit (interior angle 120 degrees)
    radial = p / side
    np.testing.assert_allclose(g.grad_area, 0.5 * SQRT3 * side * radial, atol=1e-14 * side)
    np.testing.assert_allclose(g.grad_perimeter, radial, atol=1e-14)


@pytest.mark.parametrize("side", [1.0, 2.5])
@pytest.mark.parametrize("method", METHODS)
def test_hexagon_is_isotropic(side, method):
    t = builders.hexagon(side)
    ell = fit_ellipse(t.corner_positions(), t.topology, method)
    np.testing.assert_allclose(ell.Q, [1.0], rtol=1e-12)
    if method == "area":
        np.testing.assert_allclose(ell.a, [2 * np.sqrt(5 / 24) * side], rtol=1e-12)
        np.testing.assert_allclose(ell.b, [2 * np.sqrt(5 / 24) * side], rtol=1e-12)
    if method == "vertex":      # corner covariance of a regular hexagon: a^2 / 2 on both axes
        np.testing.assert_allclose(ell.a, [side], rtol=1e-12)


def test_ellipse_like_polygon_gives_its_semi_axes():
    t = regular_ngon(400, scale=(3.0, 1.0))
    p, topo = t.corner_positions(), t.topology
    ell = fit_ellipse(p, topo, "area")
    assert abs(ell.Q[0] - 1 / 3) < 1e-3
    np.testing.assert_allclose(ell.a, [3.0], rtol=1e-3)
    np.testing.assert_allclose(ell.b, [1.0], rtol=1e-3)
    assert abs(np.sin(ell.angle[0])) < 1e-9           # major axis along x
    # points uniform in angle on the ellipse: the corner covariance is exact
    ell_v = fit_ellipse(p, topo, "vertex")
    np.testing.assert_allclose([ell_v.a[0], ell_v.b[0]], [3.0, 1.0], rtol=1e-12)
    # and the polygon's area tends to pi a b
    np.testing.assert_allclose(cell_areas(p, topo), [3 * np.pi], rtol=1e-3)


@pytest.mark.parametrize("angle", [0.0, 0.4])
def test_rectangle_second_moments(angle):
    w, h = 3.0, 1.2
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]]) @ rot.T + [5.0, -2.0]
    t = polygon(corners)
    m, area = second_moments(t.corner_positions(), t.topology)
    np.testing.assert_allclose(area, [w * h], rtol=1e-14)
    expect = rot @ np.diag([w ** 3 * h / 12, w * h ** 3 / 12]) @ rot.T
    np.testing.assert_allclose(m[0], expect, atol=1e-13)
    centroid = rot @ [w / 2, h / 2] + [5.0, -2.0]
    np.testing.assert_allclose(cell_centroids(t.corner_positions(), t.topology)[0], centroid,
                               atol=1e-13)


def test_clockwise_cell_has_negative_area():
    ang = -2 * np.pi * np.arange(5) / 5          # clockwise pentagon
    pts = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    from vertexpulse.mesh import Topology
    topo = Topology.from_cells(5, [list(range(5))])
    area = cell_areas(pts, topo)
    np.testing.assert_allclose(area, [-2.5 * np.sin(2 * np.pi / 5)], rtol=1e-14)


# -- tissues --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["regular", "voronoi"])
def test_periodic_cell_areas_tile_the_box(name, request):
    t = request.getfixturevalue(name)
    p = t.corner_positions()
    box_area = t.space.area()
    assert abs(cell_areas(p, t.topology).sum() - box_area) < 1e-12 * box_area
    g = polygon_geometry(p, t.topology)
    assert abs(g.area.sum() - box_area) < 1e-12 * box_area


def test_polygon_geometry_is_consistent(tissue):
    p, topo = tissue.corner_positions(), tissue.topology
    g = polygon_geometry(p, topo)
    np.testing.assert_array_equal(g.edge, edge_vectors(p, topo))
    np.testing.assert_allclose(g.length, np.hypot(g.edge[:, 0], g.edge[:, 1]), rtol=1e-15)
    np.testing.assert_allclose(g.unit * g.length[:, None], g.edge, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(g.area, cell_areas(p, topo), rtol=1e-13)
    np.testing.assert_allclose(g.perimeter, cell_perimeters(p, topo), rtol=1e-14)
    np.testing.assert_allclose(np.add.reduceat(g.length, topo.cell_offsets[:-1]), g.perimeter,
                               rtol=1e-14)
    # per-cell sums of the gradients vanish (translation invariance of A and P)
    scale = np.abs(g.grad_area).max()
    assert np.abs(np.add.reduceat(g.grad_area, topo.cell_offsets[:-1])).max() < 1e-13 * scale
    assert np.abs(np.add.reduceat(g.grad_perimeter, topo.cell_offsets[:-1])).max() < 1e-13


def _fd_corner_derivative(fun, p, topo, h=1e-6):
    """Central differences of a per-cell quantity ``fun(p) -> (C, ...)`` with respect to every
    corner coordinate, as ``(K, ..., 2)`` (the derivative of the corner's own cell)."""
    cell = topo.corner_cell
    base = fun(p)
    out = np.empty((len(p),) + base.shape[1:] + (2,))
    for i in range(len(p)):
        for b in range(2):
            pp, pm = p.copy(), p.copy()
            pp[i, b] += h
            pm[i, b] -= h
            out[i, ..., b] = (fun(pp)[cell[i]] - fun(pm)[cell[i]]) / (2 * h)
    return out


def test_area_and_perimeter_gradients_against_finite_differences(tissue):
    p, topo = tissue.corner_positions(), tissue.topology
    g = polygon_geometry(p, topo)
    fd_a = _fd_corner_derivative(lambda q: cell_areas(q, topo), p, topo)
    fd_p = _fd_corner_derivative(lambda q: cell_perimeters(q, topo), p, topo)
    assert max_rel(g.grad_area, fd_a) < 1e-6
    assert max_rel(g.grad_perimeter, fd_p) < 1e-6


def test_centroid_jacobian_against_finite_differences(tissue):
    p, topo = tissue.corner_positions(), tissue.topology
    jac = centroid_jacobian(p, topo)
    fd = _fd_corner_derivative(lambda q: cell_centroids(q, topo), p, topo)
    assert jac.shape == (topo.n_corners, 2, 2)
    assert max_rel(jac, fd) < 1e-6
    # the centroid follows a rigid translation: per cell the Jacobians sum to the identity
    tot = np.add.reduceat(jac, topo.cell_offsets[:-1], axis=0)
    np.testing.assert_allclose(tot, np.broadcast_to(np.eye(2), tot.shape), atol=1e-12)


def test_geometry_keeps_its_precision_far_from_the_origin():
    t = builders.hexagon(1.0)
    topo = t.topology
    far = t.corner_positions() + np.array([3e7, -2e7])
    g = polygon_geometry(far, topo)
    # coordinates relative to the first corner: only the rounding of the positions is left
    np.testing.assert_allclose(g.area, [1.5 * SQRT3], rtol=1e-7)
    np.testing.assert_allclose(cell_areas(far, topo), [1.5 * SQRT3], rtol=1e-7)
    np.testing.assert_allclose(cell_centroids(far, topo), [[3e7, -2e7]], atol=1e-7)
    m, area = second_moments(far, topo)
    np.testing.assert_allclose(np.diag(m[0]), 5 * SQRT3 / 16, rtol=1e-6)
