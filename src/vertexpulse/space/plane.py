"""The flat spaces: the open plane and the rectangular periodic box (2-D positions)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vertexpulse.errors import TissueError
from vertexpulse.space.base import Space
from vertexpulse.space.polygon import (
    _geometry_chunk,
    _GeometryOut,
    _Work,
    as_complex,
    as_pairs,
    polygon_geometry,
)

__all__ = ["Plane", "PeriodicBox"]

#: ``d^2 A / dp_a dp_{a+1} = 1/2 [[0, 1], [-1, 0]]`` by its strictly upper entry.
_PLANAR_COUPLING = np.array([0.5])
_PLANAR_COUPLING.setflags(write=False)


class _Flat(Space):
    """What the plane and the periodic box share: planar geometry (:func:`polygon_geometry`),
    planar vectors as complex numbers in the hot path, a constant area coupling and no other
    area curvature (the normal is constant)."""

    def geometry(self, p, topo):
        return polygon_geometry(p, topo)

    def to_vectors(self, a):
        return as_complex(a)

    def from_vectors(self, z):
        return as_pairs(z)

    def geometry_buffers(self, n_corners, n_cells, pool=None):
        return _GeometryOut(n_corners, n_cells, pool)

    def geometry_work(self, n, n_cells):
        return _Work(n, n_cells)

    def geometry_chunk(self, pv, ch, out, work):
        _geometry_chunk(pv, ch, out, work)

    def area_coupling(self, geometry):
        return _PLANAR_COUPLING

    def planar_corners(self, p, topo):
        return np.asarray(p, dtype=float)


@dataclass(frozen=True)
class Plane(_Flat):
    """The open plane: a finite patch with a free (or prescribed) border."""

    dim: int = 2
    periodic: bool = False

    def corner_offsets(self, corner_shift):
        return np.zeros((len(corner_shift), 2))

    def to_dict(self):
        return {"kind": "plane"}


@dataclass(frozen=True)
class PeriodicBox(_Flat):
    """Rectangular periodic box of size ``(Lx, Ly)``.

    Parameters
    ----------
    lengths : tuple of float
        Box size ``(Lx, Ly)``.
    """

    lengths: tuple[float, float] = (1.0, 1.0)
    dim: int = 2
    periodic: bool = True

    def __post_init__(self):
        lx, ly = (float(v) for v in self.lengths)
        if not (np.isfinite(lx) and np.isfinite(ly) and lx > 0 and ly > 0):
            raise TissueError(f"periodic box lengths must be positive and finite, got "
                              f"{self.lengths}")
        object.__setattr__(self, "lengths", (lx, ly))

    @property
    def box(self) -> np.ndarray:
        """Box size as an array of shape (2,)."""
        return np.asarray(self.lengths)

    def corner_offsets(self, corner_shift):
        return np.asarray(corner_shift, dtype=float) * self.box

    def area(self):
        return self.lengths[0] * self.lengths[1]

    def to_dict(self):
        return {"kind": "periodic", "box": list(self.lengths)}
