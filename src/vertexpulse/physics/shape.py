"""Cell shape: the fitted ellipse's semi-axes ``a >= b`` and the anisotropy ``Q = b / a``.

Three definitions, selected by name (model note "Geometry and shape"):

- ``"area"`` (default): the ellipse with the same second moments of area as the polygon. With the
  polygon's area ``A`` and the eigenvalues ``mu_max >= mu_min`` of its central second-moment
  tensor, ``a = 2 sqrt(mu_max / A)``, ``b = 2 sqrt(mu_min / A)`` (an ellipse's own moments give
  back its semi-axes; a regular hexagon of side 1 has ``a = b = 2 sqrt(5/24)``).
- ``"vertex"``: the covariance of the corner positions, ``a = sqrt(2 l_max)``, ``b = sqrt(2
  l_min)`` (exact for points spread uniformly in angle on an ellipse).
- ``"edge"``: the edge texture ``M = sum_i e_i e_i^T / l_i``; ``Q = sqrt(l_min / l_max)``, with
  ``a`` and ``b`` scaled so that ``pi a b = A``.

The shape is measured in each cell's own plane: given a ``space``, the corners are first put
there by :meth:`Space.planar_corners <vertexpulse.space.Space.planar_corners>` (the positions
themselves in the plane and the periodic box; the tangent plane through the vertex centroid on
the sphere, model note "Geometry and shape").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vertexpulse.mesh.topology import Topology
from vertexpulse.space.base import Space
from vertexpulse.space.polygon import _cell_sum, cell_areas, second_moments, vertex_centroids

__all__ = ["Ellipse", "fit_ellipse", "anisotropy", "METHODS"]

METHODS = ("area", "vertex", "edge")


@dataclass(frozen=True, eq=False)
class Ellipse:
    """Fitted ellipses, one per cell.

    Attributes
    ----------
    a, b : ndarray of shape (C,)
        Semi-axes, ``a >= b``.
    angle : ndarray of shape (C,)
        Orientation of the major axis in radians, in ``(-pi/2, pi/2]``.
    """

    a: np.ndarray
    b: np.ndarray
    angle: np.ndarray

    @property
    def Q(self) -> np.ndarray:
        """Anisotropy ``b / a`` in ``(0, 1]`` (1 for an isotropic cell)."""
        return self.b / self.a


def _eig2(m: np.ndarray):
    """Eigenvalues (max, min) and major-axis angle of symmetric (C, 2, 2) tensors."""
    xx, yy, xy = m[:, 0, 0], m[:, 1, 1], m[:, 0, 1]
    mean = 0.5 * (xx + yy)
    rad = np.hypot(0.5 * (xx - yy), xy)
    return mean + rad, np.maximum(mean - rad, 0.0), 0.5 * np.arctan2(2 * xy, xx - yy)


def fit_ellipse(p: np.ndarray, topo: Topology, method: str = "area",
                space: Space | None = None) -> Ellipse:
    """Fit an ellipse to every cell.

    Parameters
    ----------
    p : ndarray of shape (K, dim)
        Corner positions (planar, shape (K, 2), without ``space``).
    topo : Topology
    method : {"area", "vertex", "edge"}
        See the module docstring.
    space : Space, optional
        The space of the corners: the fit is made on ``space.planar_corners(p, topo)``.
    """
    if space is not None:
        p = space.planar_corners(p, topo)
    if method == "area":
        m, area = second_moments(p, topo)
        lmax, lmin, ang = _eig2(m)
        return Ellipse(2 * np.sqrt(lmax / area), 2 * np.sqrt(lmin / area), ang)
    if method == "vertex":
        q = p - vertex_centroids(p, topo)[topo.corner_cell]
        m = _cell_sum(q[:, :, None] * q[:, None, :], topo) / topo.cell_sizes[:, None, None]
        lmax, lmin, ang = _eig2(m)
        return Ellipse(np.sqrt(2 * lmax), np.sqrt(2 * lmin), ang)
    if method == "edge":
        e = p[topo.corner_next] - p
        length = np.hypot(e[:, 0], e[:, 1])
        m = _cell_sum(e[:, :, None] * e[:, None, :] / length[:, None, None], topo)
        lmax, lmin, ang = _eig2(m)
        q = np.sqrt(lmin / lmax)
        a = np.sqrt(np.abs(cell_areas(p, topo)) / (np.pi * q))
        return Ellipse(a, q * a, ang)
    raise ValueError(f"unknown ellipse method {method!r}; choose one of {METHODS}")


def anisotropy(p: np.ndarray, topo: Topology, method: str = "area",
               space: Space | None = None) -> np.ndarray:
    """``Q = b / a`` of every cell, shape (C,) (arguments of :func:`fit_ellipse`)."""
    return fit_ellipse(p, topo, method, space).Q

