"""The state layout: which block of the flat state vector holds what.

The state vector holds the free vertices' coordinates (vertex-major, ``x, y`` interleaved), then
the reference areas ``A0`` and the reference perimeters ``P0`` *only when they evolve*
(plasticity, pulses or expansion). A scene without any of those integrates the positions alone.
A differential-algebraic formulation (the sphere in IDA) appends one Lagrange multiplier per free
vertex.
The layout is built once per topology and scene, and is the only place that knows the offsets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["StateLayout"]


@dataclass(frozen=True, eq=False)
class StateLayout:
    """Blocks of the state vector.

    Parameters
    ----------
    n_vertices : int
        Number of vertices V of the tissue.
    free : ndarray of int, shape (Vf,)
        Vertices whose positions are integrated.
    n_cells : int
    evolve_A0, evolve_P0 : bool
        Whether ``A0`` / ``P0`` are states.
    dim : int
        Coordinates per vertex.
    n_multipliers : int
        Lagrange multipliers appended after ``P0`` (0 for an ODE state).

    Attributes
    ----------
    positions, A0, P0, multipliers : slice
        The blocks (``A0``/``P0``/``multipliers`` are empty slices when not states).
    size : int
        Length of the state vector.
    vertex_dof : ndarray of int, shape (V * dim,)
        State index of vertex dof ``dim * v + alpha``, or ``-1`` for a prescribed vertex.
    """

    n_vertices: int
    free: np.ndarray
    n_cells: int
    evolve_A0: bool = False
    evolve_P0: bool = False
    dim: int = 2
    n_multipliers: int = 0
    positions: slice = field(init=False)
    A0: slice = field(init=False)
    P0: slice = field(init=False)
    multipliers: slice = field(init=False)
    size: int = field(init=False)
    vertex_dof: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        nf = self.dim * len(self.free)
        pos = slice(0, nf)
        a_end = nf + (self.n_cells if self.evolve_A0 else 0)
        a0 = slice(nf, a_end)
        p_end = a_end + (self.n_cells if self.evolve_P0 else 0)
        p0 = slice(a_end, p_end)
        mult = slice(p_end, p_end + int(self.n_multipliers))
        dof = -np.ones((self.n_vertices, self.dim), dtype=np.int64)
        dof[self.free] = np.arange(nf).reshape(-1, self.dim)
        for name, val in (("positions", pos), ("A0", a0), ("P0", p0), ("multipliers", mult),
                          ("size", mult.stop), ("vertex_dof", dof.ravel())):
            object.__setattr__(self, name, val)

    @property
    def blocks(self) -> dict[str, slice]:
        """The non-empty blocks by name."""
        out = {"positions": self.positions}
        if self.evolve_A0:
            out["A0"] = self.A0
        if self.evolve_P0:
            out["P0"] = self.P0
        if self.n_multipliers:
            out["multipliers"] = self.multipliers
        return out

    def pack(self, free_positions: np.ndarray, A0=None, P0=None) -> np.ndarray:
        """State vector from the free vertices' positions (Vf, dim) and ``A0``/``P0`` (C,);
        multipliers, if any, are zero."""
        y = np.zeros(self.size)
        y[self.positions] = np.asarray(free_positions).ravel()
        if self.evolve_A0:
            y[self.A0] = A0
        if self.evolve_P0:
            y[self.P0] = P0
        return y

    def free_positions(self, y: np.ndarray) -> np.ndarray:
        """View of the free vertices' positions, shape (Vf, dim)."""
        return y[self.positions].reshape(-1, self.dim)

    def atol(self, positions: float, A0: float | None = None, P0: float | None = None,
             multipliers: float | None = None):
        """Per-state absolute tolerances, shape (size,)."""
        a = np.empty(self.size)
        a[self.positions] = positions
        a[self.A0] = positions if A0 is None else A0
        a[self.P0] = positions if P0 is None else P0
        a[self.multipliers] = positions if multipliers is None else multipliers
        return a

    def describe(self) -> str:
        return ", ".join(f"{k}[{s.start}:{s.stop}]" for k, s in self.blocks.items())
