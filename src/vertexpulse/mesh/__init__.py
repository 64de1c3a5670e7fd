"""Cell topology: counter-clockwise corner cycles, image shifts, derived edges."""

from vertexpulse.mesh.topology import Topology, Edges

__all__ = [
    "Topology",
    "Edges",
]
