"""VertexEnergy.corner_positions in a periodic box, against the corner rule written in the
tissue format (vertexpulse.io.formats, module docstring): a corner's position is
``vertex + shift * box``, computed here by hand from the topology's integers and the box, not
through the package's own corner bookkeeping. A lattice of regular hexagons of side 1 (model note,
"Tissues") has every edge of length 1 once each corner is placed in its cell's frame, which
checks the seam crossings independently of the formula."""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.physics import VertexEnergy
from vertexpulse.tissue import regular_tissue

# the oracle checks on both kernels: compiled (the default) and numpy (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("each_kernels")


@pytest.fixture(scope="module")
def lattice():
    return regular_tissue(4, 4, noise=0.0, seed=0)


def test_corner_positions_are_vertex_plus_shift_times_box(lattice):
    topo = lattice.topology
    shifts = np.asarray(topo.corner_shift)
    assert (shifts != 0).any()                      # some corners do cross the seam
    rng = np.random.default_rng(4)
    r = lattice.vertices + 0.05 * rng.standard_normal(lattice.vertices.shape)
    box = np.asarray(lattice.box, dtype=float)
    expect = r[topo.corner_vertex] + shifts * box
    energy = VertexEnergy(lattice, 1.0, 0.5, 0.1)
    np.testing.assert_allclose(energy.corner_positions(r), expect, rtol=0, atol=1e-13)


def test_corner_positions_of_the_regular_lattice_make_unit_edges(lattice):
    """Consecutive corners of every cell, in the cell's frame, are 1 apart (side a = 1)."""
    topo = lattice.topology
    p = VertexEnergy(lattice, 1.0, 0.5, 0.1).corner_positions(lattice.vertices)
    lengths = np.linalg.norm(p[topo.corner_next] - p, axis=1)
    np.testing.assert_allclose(lengths, 1.0, rtol=1e-12)
