"""Exceptions raised by vertexpulse.

Every error a user can cause carries a message that names *what* is wrong and *where* (the cell,
the vertex, the scene key or the time), so the command-line interface can print it as one line.
"""

from __future__ import annotations


class VertexPulseError(Exception):
    """Base class of every error raised on purpose by vertexpulse."""


class TissueError(VertexPulseError, ValueError):
    """A tissue is malformed: bad indices, orientation, self-intersection, tiling, coordinates."""


class SceneError(VertexPulseError, ValueError):
    """A scene file has an unknown key, a wrong type or a value out of range."""


class SolverError(VertexPulseError, RuntimeError):
    """Integration stopped before its final time; ``time`` says where, the message says why."""

    def __init__(self, message: str, time: float | None = None):
        super().__init__(message)
        self.time = time
