"""Boundaries of the T1 swap's arguments (vertexpulse.tissue.t1), each against the rule in the
docstrings of :func:`~vertexpulse.tissue.t1_swap`, :func:`~vertexpulse.tissue.swap_refusal` and
:func:`~vertexpulse.tissue.swap_short_edges`: ``l_new > 0``, ``l_new < 2 R`` on a sphere (the
chord of the new edge cannot exceed the diameter), vertex ids in ``0..V-1``, and
``new_length > min_length > 0``. Each refusal is checked by its own message, so a value that
slipped past the check and failed later for another reason is caught.

The geometry on a sphere of radius R != 1 is checked against the construction of the model note
("T1 transitions"): both new vertices on |r| = R, chord l_new, perpendicular to the old chord and
centred on the old midpoint's direction.
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.errors import T1Error
from vertexpulse.tissue import (
    flower,
    regular_tissue,
    spherical_cap_tissue,
    swap_refusal,
    swappable_edges,
    t1_swap,
)
from vertexpulse.tissue.t1 import swap_short_edges


@pytest.fixture(scope="module")
def patch():
    return flower(noise=0.05, seed=3)


@pytest.fixture(scope="module")
def cap():
    return spherical_cap_tissue(40, radius=2.0, cap_angle=0.9, seed=2)


def first_swappable(tissue):
    a, b = swappable_edges(tissue)[0]
    return int(a), int(b)


# ---------------------------------------------------------------------------- l_new
@pytest.mark.parametrize("l_new", [0.0, -0.1, np.nan, np.inf])
def test_l_new_must_be_positive_and_finite(patch, l_new):
    """``l_new > 0`` (t1_swap): zero is refused as such, not built as a point-like edge."""
    a, b = first_swappable(patch)
    with pytest.raises(T1Error, match="l_new must be a positive number"):
        t1_swap(patch, patch.vertices, a, b, l_new)


@pytest.fixture(scope="module")
def small_cap():
    return spherical_cap_tissue(40, radius=0.5, cap_angle=0.9, seed=2)


@pytest.mark.parametrize("which, diameter", [("cap", "4.0"), ("small_cap", "1.0")])
@pytest.mark.parametrize("factor", [2.0, 2.5])
def test_l_new_at_or_above_the_sphere_diameter_is_refused(which, diameter, factor, request):
    """A chord is at most the diameter 2 R; ``l_new = 2 R`` (both vertices antipodal) and
    ``2.5 R`` (no such chord) are refused with the diameter in the message, on R = 2 and on
    R = 1/2 (where 2 R and 2 / R differ the other way)."""
    tissue = request.getfixturevalue(which)
    R = tissue.space.radius
    assert repr(2 * R) == diameter
    a, b = first_swappable(tissue)
    with pytest.raises(T1Error, match=rf"is not shorter than the sphere's diameter {diameter}"):
        t1_swap(tissue, tissue.vertices, a, b, factor * R)


def test_sphere_new_edge_by_construction(cap):
    """On R = 2: both moved vertices at |r| = R, chord l_new, the new chord perpendicular to the
    old one and its midpoint on the ray through the old midpoint (model note)."""
    R = cap.space.radius
    a, b = first_swappable(cap)
    l_new = 0.3
    _, r, _ = t1_swap(cap, cap.vertices, a, b, l_new)
    np.testing.assert_allclose(np.linalg.norm(r[[a, b]], axis=1), R, rtol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(r[a] - r[b]), l_new, rtol=1e-13)
    old = cap.vertices[b] - cap.vertices[a]
    assert abs(np.dot(old, r[b] - r[a])) <= 1e-13 * np.linalg.norm(old) * l_new
    m_old = cap.vertices[a] + cap.vertices[b]
    m_new = r[a] + r[b]
    np.testing.assert_allclose(m_new / np.linalg.norm(m_new), m_old / np.linalg.norm(m_old),
                               atol=1e-14)
    # chord l_new on radius R: the midpoint lies at R cos(t), sin(t) = l_new / (2 R)
    np.testing.assert_allclose(np.linalg.norm(m_new) / 2,
                               R * np.sqrt(1 - (l_new / (2 * R)) ** 2), rtol=1e-13)


# ---------------------------------------------------------------------------- vertex ids
def test_vertex_id_v_is_out_of_range(patch):
    """Vertex ids are ``0..V-1``: ``V`` itself is named as no vertex id, by swap_refusal and by
    t1_swap."""
    V = patch.n_vertices
    msg = swap_refusal(patch, V, 0)
    assert msg == f"T1 refused: vertex {V} is not a vertex id in 0..{V - 1}"
    with pytest.raises(T1Error, match=rf"vertex {V} is not a vertex id in 0\.\.{V - 1}"):
        t1_swap(patch, patch.vertices, 0, V, 0.1)
    assert swap_refusal(patch, -1, 0).startswith("T1 refused: vertex -1 is not a vertex id")


# ---------------------------------------------------------------------------- swap_short_edges
@pytest.mark.parametrize("min_length, new_length", [(0.1, 0.1), (0.0, 0.1), (-0.1, 0.1),
                                                    (0.2, 0.1)])
def test_swap_short_edges_needs_new_longer_than_min_longer_than_zero(min_length, new_length):
    """``new_length > min_length > 0`` strictly: equal lengths (a swapped edge that is at once
    short again) and a zero threshold are refused."""
    with pytest.raises(ValueError, match="new_length > min_length > 0"):
        swap_short_edges(regular_tissue(4, 4, noise=0.1, seed=1), min_length, new_length)


def test_swap_short_edges_accepts_the_strict_order():
    """The reference for the refusals above: a strict order runs (no edge of the noisy lattice
    is below 1e-6, so nothing is swapped and the same tissue comes back)."""
    t = regular_tissue(4, 4, noise=0.1, seed=1)
    out, swaps = swap_short_edges(t, 1e-6, 1.5e-6)
    assert out is t and swaps == []
