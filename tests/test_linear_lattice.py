"""First-order response of the perfect hexagonal lattice (studies/linear_response/README.md,
"The perfect lattice"): R_P/R_A = 8p/3 for every j, R_A = alpha (1 - 1/C)/(1 + 4p/3), and the
isolated hexagon's 8p/(3 lambda)."""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse import VertexEnergy
from vertexpulse.paper import tissue_linear_response
from vertexpulse.paper.single_cell import SingleCell, isotropic_branch
from vertexpulse.tissue import regular_tissue

ALPHA = 0.1


@pytest.fixture(scope="module")
def lattice():
    """48 regular hexagons of side 1 in the periodic 6 sqrt(3) x 12 box, and their A0, P0
    (3 sqrt(3)/2 and 6: the lattice is an exact equilibrium for every p, j)."""
    tissue = regular_tissue(6, 8, noise=0.0)
    g = tissue.space.geometry(tissue.corner_positions(tissue.vertices), tissue.topology)
    assert np.allclose(g.area, 1.5 * np.sqrt(3), rtol=1e-13)
    assert np.allclose(g.perimeter, 6.0, rtol=1e-13)
    return tissue, g.area, g.perimeter


@pytest.mark.parametrize("p", [0.1, 0.375, 1.0, 3.0])
def test_lattice_ratio_is_8p_over_3_for_every_j(lattice, p):
    tissue, A0, P0 = lattice
    C = tissue.n_cells
    for j in (0.02, 0.3, 1.0):
        res = tissue_linear_response(VertexEnergy(tissue, 1.0, p, j), tissue.vertices, A0, P0,
                                     ALPHA, targets=[0, 21])
        ra, rp = res["A"], res["P"]
        assert ra.n_cut == 2 and ra.n_negative == 0 and not ra.degenerate
        assert ra.force_residual < 1e-12
        # the measured ratio (first order) and the whole displacement field: dr_P = (8p/3) dr_A
        assert np.allclose(rp.R_linear / ra.R_linear, 8 * p / 3, rtol=1e-9, atol=0)
        assert np.allclose(rp.max_displacement / ra.max_displacement, 8 * p / 3, rtol=1e-9)
        # the medial contraction itself, independent of j
        assert np.allclose(ra.R_linear, ALPHA * (1 - 1 / C) / (1 + 4 * p / 3), rtol=1e-9)


def test_lattice_crossover_and_fivefold(lattice):
    """R_P = R_A at p = 3/8; R_P = 5 R_A at p = 15/8."""
    tissue, A0, P0 = lattice
    for p, ratio in ((3 / 8, 1.0), (15 / 8, 5.0)):
        res = tissue_linear_response(VertexEnergy(tissue, 1.0, p, 0.1), tissue.vertices, A0, P0,
                                     ALPHA, targets=[5])
        assert res["P"].R_linear[0] / res["A"].R_linear[0] == pytest.approx(ratio, rel=1e-9)


@pytest.mark.parametrize("p, j", [(0.2, 0.1), (1.0, 0.1), (1.0, 0.3)])
def test_isolated_hexagon_first_order_ratio(p, j):
    """Sec. III's cell, isotropic branch (j > 0): R_P/R_A -> 8p/(3 lambda) as alpha -> 0, with
    lambda the relaxed side (root of 9 l^3 + (24p - 9) l + 4(j - 6p) = 0)."""
    lam0 = isotropic_branch(SingleCell(p, j)).lam
    assert 9 * lam0 ** 3 + (24 * p - 9) * lam0 + 4 * (j - 6 * p) == pytest.approx(0, abs=1e-12)
    a = 1e-6
    R = {q: 1 - (isotropic_branch(SingleCell(p, j, **{f"alpha_{q}": a})).lam / lam0) ** 2
         for q in "AP"}
    assert R["P"] / R["A"] == pytest.approx(8 * p / (3 * lam0), rel=1e-5)
