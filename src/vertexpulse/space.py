"""The spaces a tissue lives in: the open plane and the periodic box.

A space knows how to turn vertex positions into the positions of cell *corners*: a corner is one
appearance of a vertex in a cell's cycle, and in a periodic box it carries an integer image shift,
so that ``corner = vertex + shift * box``. Positions are never wrapped into the box during
integration (an adaptive solver cannot follow the jump); the shifts make every cell a contiguous
polygon instead. Energies and geometry work on corner positions only and never ask which space
they are in. The sphere (3-D positions) adds a space of its own in :mod:`vertexpulse.sphere`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import TissueError

__all__ = ["Space", "Plane", "PeriodicBox"]


class Space:
    """Interface of a space.

    Attributes
    ----------
    dim : int
        Number of coordinates per vertex.
    periodic : bool
        Whether corners carry image shifts.
    """

    dim: int = 2
    periodic: bool = False

    def corner_offsets(self, corner_shift: np.ndarray) -> np.ndarray:
        """Constant offsets added to vertex positions to give corner positions.

        Parameters
        ----------
        corner_shift : ndarray of int, shape (K, 2)
            Image shift of every corner.

        Returns
        -------
        ndarray of shape (K, dim)
        """
        raise NotImplementedError

    def area(self) -> float | None:
        """Area the tissue must tile (periodic box) or None (open patch)."""
        return None

    def to_dict(self) -> dict:
        raise NotImplementedError


@dataclass(frozen=True)
class Plane(Space):
    """The open plane: a finite patch with a free (or prescribed) border."""

    dim: int = 2
    periodic: bool = False

    def corner_offsets(self, corner_shift):
        return np.zeros((len(corner_shift), 2))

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

    def area(self):
        return self.lengths[0] * self.lengths[1]

    def to_dict(self):
        return {"kind": "periodic", "box": list(self.lengths)}
