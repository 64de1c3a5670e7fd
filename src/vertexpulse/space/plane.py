"""The flat spaces: the open plane and the rectangular periodic box (2-D positions)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vertexpulse.errors import TissueError
from vertexpulse.space.base import Space
from vertexpulse.space.polygon import polygon_geometry

__all__ = ["Plane", "PeriodicBox"]


@dataclass(frozen=True)
class Plane(Space):
    """The open plane: a finite patch with a free (or prescribed) border."""

    dim: int = 2
    periodic: bool = False

    def corner_offsets(self, corner_shift):
        return np.zeros((len(corner_shift), 2))

    def geometry(self, p, topo):
        return polygon_geometry(p, topo)

    def planar_corners(self, p, topo):
        return np.asarray(p, dtype=float)

    def to_dict(self):
        return {"kind": "plane"}


@dataclass(frozen=True)
class PeriodicBox(Space):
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

    def geometry(self, p, topo):
        return polygon_geometry(p, topo)

    def planar_corners(self, p, topo):
        return np.asarray(p, dtype=float)

    def area(self):
        return self.lengths[0] * self.lengths[1]

    def to_dict(self):
        return {"kind": "periodic", "box": list(self.lengths)}
