"""The isolated hexagon with all six vertices free (issue 14, item 4): against the affine
analysis of Sec. III (``studies/single_cell/free.py``, README "Free vertices")."""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.paper import SingleCell, free_hexagon_shape, free_minimum_family, minimise
from vertexpulse.physics import fit_ellipse
from vertexpulse.space import cell_areas, cell_perimeters
from vertexpulse.tissue import hexagon


@pytest.fixture(scope="module")
def star():
    """The issue's point: medial activity alpha_A = 0.5 at p = 1, j = 0.1, perturbation 1e-3,
    seed 0."""
    cell = SingleCell(1.0, 0.1, alpha_A=0.5)
    return cell, free_hexagon_shape(cell, perturbation=1e-3, seed=0)


def test_issue_point_is_a_three_pointed_star(star):
    _, f = star
    assert f.success and f.kind == "star"
    r = np.sort(f.radii)
    # radii alternate: three at 1.10-1.15, three at 0.41-0.47 (the issue's "1.10 and 0.45")
    np.testing.assert_allclose(r[3:], [1.1025, 1.1302, 1.1464], atol=5e-4)
    np.testing.assert_allclose(r[:3], [0.4109, 0.4488, 0.4725], atol=5e-4)
    big = f.radii > f.radii.mean()
    assert np.all(big[::2] != big[1::2])          # long and short radii alternate
    assert f.Q == pytest.approx(0.96874, abs=1e-4)
    assert f.alternation == pytest.approx(0.4345, abs=1e-3)
    assert f.affine_residual == pytest.approx(0.999, abs=2e-3)   # orthogonal to the affine modes


def test_issue_point_affine_is_elongated(star):
    cell, _ = star
    m = minimise(cell, scan=False)
    assert m.anisotropic and m.Q_after == pytest.approx(0.249, abs=2e-3)


def test_free_minimum_is_stationary_and_not_above_affine(star):
    cell, f = star
    assert f.gradient_norm <= 1e-8
    e_aff = minimise(cell, scan=False).energy
    assert f.energy <= e_aff + 1e-12
    # the same (A, P) as the affine minimum: A = A0 and P = P0 - J/K_P exactly
    assert f.area == pytest.approx(0.5, abs=1e-10)
    assert f.perimeter == pytest.approx(1 - 0.1 / 6, abs=1e-10)


@pytest.mark.parametrize("p, j", [(0.1, 0.3), (1.0, 0.1), (0.05, 0.0)])
def test_perimeter_activity_keeps_the_regular_hexagon(p, j):
    cell = SingleCell(p, j, alpha_P=0.5)
    f = free_hexagon_shape(cell, seed=1)
    assert f.kind == "regular"
    assert f.Q == pytest.approx(1.0, abs=1e-6)
    assert f.gradient_norm <= 1e-8
    assert f.energy == pytest.approx(minimise(cell, scan=False).energy, abs=1e-12)


def test_medial_isotropic_regime_stays_regular():
    cell = SingleCell(0.1, 0.3, alpha_A=0.5)        # j > j_c = 0.176: affine minimum isotropic
    f = free_hexagon_shape(cell)
    assert f.kind == "regular" and f.Q == pytest.approx(1.0, abs=1e-6)
    assert f.energy == pytest.approx(minimise(cell, scan=False).energy, abs=1e-12)


def test_some_perturbations_give_a_bowtie():
    """Seed 4 at the issue's point: a nearly centrally symmetric, non-affine "Z" (two reflex
    vertices), b/a 0.43, at the same minimum energy: the endpoint depends on the
    perturbation."""
    cell = SingleCell(1.0, 0.1, alpha_A=0.5)
    f = free_hexagon_shape(cell, seed=4)
    assert f.kind == "bowtie"
    assert f.Q == pytest.approx(0.4323, abs=1e-3)
    assert f.central_asymmetry == pytest.approx(0.0110, abs=1e-3) and f.affine_residual > 0.3
    assert f.energy == pytest.approx(minimise(cell, scan=False).energy, abs=1e-12)


def test_free_minimum_family_spans_ellipses_to_the_star():
    cell = SingleCell(1.0, 0.1, alpha_A=0.5)
    fam = free_minimum_family(cell, n_starts=1)
    topo = hexagon().topology
    for v in (fam.star_vertices, fam.min_vertices):
        corners = v[topo.corner_vertex]
        assert cell_areas(corners, topo)[0] == pytest.approx(cell.A0, abs=1e-8)
        assert cell_perimeters(corners, topo)[0] == pytest.approx(6 - 0.1, abs=1e-8)
    np.testing.assert_allclose(fam.star_radii, [1.126992, 0.443659], atol=1e-6)
    assert fit_ellipse(fam.star_vertices[topo.corner_vertex], topo).Q[0] == \
        pytest.approx(1.0, abs=1e-12)
    # below the affine family's least b/a (0.223 at phi = 0)
    assert fam.Q_min == pytest.approx(0.2040, abs=1e-3)
    assert not free_minimum_family(SingleCell(0.1, 0.3, alpha_A=0.5)).reachable
