"""Exceptions raised by vertexpulse, and the checks that raise them with one message format.

Every error a user can cause carries a message that names *what* is wrong and *where* (the cell,
the vertex, the scene key, the parameter or the time), so the command-line interface can print it
as one line. Library messages name parameters (``only_cell``), never command-line flags; the
command line says which flag it passed the value to.
"""

from __future__ import annotations

import math
from pathlib import Path
from numbers import Integral, Real

__all__ = ["interrupted", "interrupt_exit", "Terminated", "VertexPulseError", "TissueError", "T1Error", "T1Warning", "SceneError",
           "ParameterError", "ReplayError", "FitError", "SolverError", "OutputError",
           "OutputLockedError", "check_choice", "check_number", "check_integer", "undecodable",
           "BOUNDS"]


class VertexPulseError(Exception):
    """Base class of every error raised on purpose by vertexpulse."""


class TissueError(VertexPulseError, ValueError):
    """A tissue is malformed: bad indices, orientation, self-intersection, tiling, coordinates."""


class T1Error(TissueError):
    """A T1 transition is refused: the edge is not swappable (a border edge, a prescribed or
    non-three-fold vertex, a losing cell that would keep fewer than three sides) or the new edge
    does not fit; the message names the vertices and cells."""


class T1Warning(UserWarning):
    """A T1 event the run survived but a user should know of: the first flip-flop (an edge
    swapped back before it grew past ``l_new``), with its time, edge and cells."""


class SceneWarning(UserWarning):
    """A legal scene key that does nothing (a step activity on no cell, a pulse after the end):
    the run goes on, and the command line prints the warning as one line."""


class SceneError(VertexPulseError, ValueError):
    """A scene file has an unknown key, a wrong type or a value out of range."""


class ParameterError(VertexPulseError, ValueError):
    """A parameter of a library object (solver options, a pulse) has a wrong type, a value that
    is not one of the allowed ones, or a value out of range."""


class ReplayError(VertexPulseError, ValueError):
    """A replay of a tracked tissue cannot be built as asked: bad parameters, a final time
    outside the tracked frames, an unknown cell or nothing to simulate."""


class FitError(VertexPulseError, ValueError):
    """A fit is ill-posed: unknown parameter names, nothing to fit, no measured data to fit,
    no pulse on the fitted cells."""


class OutputError(VertexPulseError, ValueError):
    """An output target cannot be written: its folder is missing or not writable, it names a
    directory, a device, a fifo or one of the inputs."""


class OutputLockedError(OutputError):
    """Another live writer holds the target's lock.

    Attributes
    ----------
    lock : pathlib.Path
        The lock file (see :mod:`vertexpulse.io.locks`).
    pid : int or None
        The other writer's process id, as written in the lock file (None if unreadable).
    """

    def __init__(self, message: str, lock: Path, pid: int | None):
        super().__init__(message)
        self.lock = lock
        self.pid = pid


class SolverError(VertexPulseError, RuntimeError):
    """Integration stopped before its final time; ``time`` says where, the message says why."""

    def __init__(self, message: str, time: float | None = None):
        super().__init__(message)
        self.time = time


def undecodable(path, exc: UnicodeDecodeError) -> str:
    """The one message for a file whose bytes do not decode as text: ``PATH: not utf-8 text:
    byte 0xff at offset 24``.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    exc : UnicodeDecodeError
        The error of decoding the file's whole content (``exc.object``).
    """
    return (f"{path}: not {exc.encoding} text: byte {exc.object[exc.start]:#04x} at offset "
            f"{exc.start}")


#: Range checks of :func:`check_number`: name -> (test of a bad value, what a good one is).
BOUNDS = {
    "": (lambda v: False, ""),
    "positive": (lambda v: v <= 0, "> 0"),
    "nonnegative": (lambda v: v < 0, ">= 0"),
    "fraction": (lambda v: not 0 <= v < 1, "in [0, 1)"),
    "open_fraction": (lambda v: not 0 < v < 1, "in (0, 1)"),
    # a relative tolerance: below 1e-15 it asks for more than double precision resolves
    # (machine epsilon 2.2e-16), and SUNDIALS would quietly work to its own floor instead
    "tolerance": (lambda v: not 1e-15 <= v < 1, "in [1e-15, 1): below 1e-15 is finer than "
                  "double precision resolves, 1 or more asks for no accuracy"),
    "seed": (lambda v: not 0 <= v < 2 ** 63, "in [0, 2**63)"),
}


def check_choice(where: str, value, choices, error: type[Exception] = ParameterError) -> None:
    """Raise ``error("<where> must be one of 'a', 'b', got 'c'")`` unless ``value`` is one of
    ``choices``."""
    if isinstance(value, bool) or value not in choices:
        raise error(f"{where} must be one of {', '.join(map(repr, choices))}, got {value!r}")


def check_number(where: str, value, bound: str = "",
                 error: type[Exception] = ParameterError) -> None:
    """Raise ``error`` naming ``where`` unless ``value`` is a finite real number (not a bool)
    within ``bound`` (a key of :data:`BOUNDS`: "positive", "nonnegative", "fraction" [0, 1),
    "open_fraction" (0, 1), "tolerance" [1e-15, 1), or "" for any)."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise error(f"{where} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise error(f"{where} must be finite, got {value!r}")
    bad, text = BOUNDS[bound]
    if bad(value):
        raise error(f"{where} must be {text}, got {value!r}")


def check_integer(where: str, value, bound: str = "",
                  error: type[Exception] = ParameterError) -> None:
    """:func:`check_number` for an integer (``numpy`` integers included)."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise error(f"{where} must be an integer, got {value!r}")
    check_number(where, value, bound, error)


def _chain(exc: BaseException):
    """``exc`` and the exceptions it was raised from or during (``__cause__``, else
    ``__context__``), each once."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        yield exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__


def interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` is a Ctrl-C, or was raised because of one: Python wraps a
    ``KeyboardInterrupt`` that lands in a class body's ``__set_name__`` in a ``RuntimeError``,
    which is how an import cut short can surface."""
    return any(isinstance(e, KeyboardInterrupt) for e in _chain(exc))


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like a Ctrl-C (so that every cleanup a Ctrl-C runs runs too) by the
    console script's handler (:mod:`vertexpulse._entry`); the command line ends with exit 143
    and ``vertexpulse: terminated``."""


#: The signals (SIGINT 2, SIGTERM 15) the console script's handler has received, in order
#: (:mod:`vertexpulse._entry`): an error raised after one (dask's futures cancelled because the
#: workers got the same signal) is reported as the interrupt it follows from.
RECEIVED_SIGNALS: list[int] = []


def signal_exit() -> tuple[int, str] | None:
    """``(exit code, word)`` of the first signal received (:data:`RECEIVED_SIGNALS`), or None."""
    if not RECEIVED_SIGNALS:
        return None
    return (143, "terminated") if RECEIVED_SIGNALS[0] == 15 else (130, "interrupted")


def interrupt_exit(exc: BaseException) -> tuple[int, str]:
    """``(exit code, word)`` of an interrupt: ``(143, "terminated")`` for SIGTERM, else
    ``(130, "interrupted")``."""
    if any(isinstance(e, Terminated) for e in _chain(exc)):
        return 143, "terminated"
    return 130, "interrupted"
