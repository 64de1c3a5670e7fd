"""The ``vertexpulse`` console script: :func:`vertexpulse.cli.main` behind a guard that no
Ctrl-C can get past as a traceback.

Importing the command line takes a few tenths of a second, and the interpreter's shutdown
after a command (atexit handlers of numba, dask, netCDF) can take as long: a Ctrl-C in either
would otherwise print Python's ``KeyboardInterrupt`` traceback. This module imports nothing but
``sys`` before its guard, and the package's ``__init__`` imports
nothing eagerly, so the guard is in place a few milliseconds after the interpreter starts.
"""

import sys                  # (loaded with the interpreter: free; the rest is imported in main)


def _redeliver_interrupt(unraisable, default=sys.unraisablehook) -> None:
    """A Ctrl-C that lands in a callback Python cannot raise from (the import system's module
    locks use weak-reference callbacks) would be printed as "Exception ignored" and lost: it is
    delivered again, to be raised at the next ordinary line."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        import signal
        signal.raise_signal(signal.SIGINT)
    else:
        default(unraisable)


def main() -> int:
    """Run the command line and return its exit code: 130 with one line for a Ctrl-C while the
    command line imports; once the command has finished (its output written), a Ctrl-C during
    the interpreter's shutdown ends the process at once with the command's own exit code."""
    try:
        import os
        import signal

        sys.unraisablehook = _redeliver_interrupt
        from vertexpulse.cli import main as cli_main
    except BaseException as exc:            # noqa: BLE001 - only an interrupt is handled
        from vertexpulse.errors import interrupted
        if not interrupted(exc):
            raise
        print("vertexpulse: interrupted", file=sys.stderr)
        return 130
    code = cli_main()

    def finished(signum, frame):            # the work is done: only the shutdown is cut short
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)

    try:
        signal.signal(signal.SIGINT, finished)
    except (ValueError, OSError):           # not the main thread: nothing to guard
        pass
    return code
