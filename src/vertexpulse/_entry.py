"""The ``vertexpulse`` console script: :func:`vertexpulse.cli.main` behind a guard that no
Ctrl-C (or SIGTERM) can get past as a traceback.

Importing the command line takes a few tenths of a second, and the interpreter's shutdown
after a command (atexit handlers of numba, dask, netCDF) can take as long: a Ctrl-C in either
would otherwise print Python's ``KeyboardInterrupt`` traceback. This module imports nothing but
``sys`` before its guard, and the package's ``__init__`` imports
nothing eagerly, so the guard is in place a few milliseconds after the interpreter starts.
"""

import sys                  # (loaded with the interpreter: free; the rest is imported in main)


def _redeliver_interrupt(unraisable, default=sys.unraisablehook) -> None:
    """A Ctrl-C that lands in a callback Python cannot raise from (the import system's module
    locks use weak-reference callbacks, finalizers, the garbage collector's callbacks) would be
    printed as "Exception ignored" and lost: the same signal is delivered again a few
    milliseconds later from a helper thread, once this hook has returned (raised in the hook,
    it would be ignored again), to be raised at the next ordinary line. The handler counts
    signals and ignores a second one: the lost one is taken off that count first."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        import signal
        import threading
        import _thread
        sig = _RECEIVED.pop() if _RECEIVED else signal.SIGINT
        timer = threading.Timer(REDELIVERY_DELAY, _thread.interrupt_main, args=(sig,))
        timer.daemon = True
        try:
            timer.start()
        except RuntimeError:            # the interpreter is shutting down: nothing to cut short
            pass
    else:
        default(unraisable)


#: Seconds after a lost Ctrl-C at which it is delivered again (:func:`_redeliver_interrupt`).
REDELIVERY_DELAY = 0.005


#: The signals the handler received, in order; once the command line is imported, the same
#: list is :data:`vertexpulse.errors.RECEIVED_SIGNALS` (no import inside the handler).
_RECEIVED: list = []


def _install_signal_handlers(signal) -> None:
    """SIGINT raises ``KeyboardInterrupt`` and SIGTERM :class:`~vertexpulse.errors.Terminated`
    (a ``KeyboardInterrupt``: the same cleanup, exit 143). Once one has arrived, the cleanup it
    starts (locks released, temporary files removed, a dask cluster closed) is not cut short by
    a second signal: a second one is ignored, a third ends the process at once (exit 130 or
    143), for a cleanup that hangs."""
    received = _RECEIVED

    def handler(signum, frame):
        received.append(signum)
        if len(received) == 1:
            if signum == signal.SIGTERM:
                from vertexpulse.errors import Terminated
                raise Terminated()
            raise KeyboardInterrupt()
        if len(received) >= 3:
            import os
            sys.stderr.flush()
            os._exit(143 if received[0] == signal.SIGTERM else 130)

    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) not in (signal.SIG_IGN, None):     # keep nohup's and the like
            signal.signal(sig, handler)


def _open_closed_streams() -> None:
    """A command started with a standard stream closed (``2>&-``, ``>&-``, ``<&-``) gets
    ``os.devnull`` on that descriptor, so that (a) the next file the command opens (its output,
    say) does not take descriptor 1 or 2, where the netCDF/HDF5 library and Python write their
    messages, and (b) ``sys.stderr`` is not ``None``, which makes ``print(file=sys.stderr)``
    write to stdout and libraries that ask ``sys.stderr.isatty()`` fail. What the user closed
    stays discarded."""
    import os
    for fd, name, mode in ((0, "stdin", "r"), (1, "stdout", "w"), (2, "stderr", "w")):
        try:
            os.fstat(fd)
            continue
        except OSError:
            pass
        null = os.open(os.devnull, os.O_RDWR)
        if null != fd:
            os.dup2(null, fd)
            os.close(null)
        if getattr(sys, name) is None:
            setattr(sys, name, open(fd, mode, closefd=False, encoding="utf-8",
                                    errors="backslashreplace"))


def main() -> int:
    """Run the command line and return its exit code: 130 (143 for SIGTERM) with one line for
    a Ctrl-C while the command line imports; once the command has finished (its output
    written), Ctrl-C and SIGTERM are ignored during the interpreter's shutdown, which then ends
    with the command's own exit code."""
    try:
        import signal

        _open_closed_streams()
        sys.unraisablehook = _redeliver_interrupt
        _install_signal_handlers(signal)
        from vertexpulse.cli import main as cli_main
        import vertexpulse.errors as errors
        errors.RECEIVED_SIGNALS = _RECEIVED
    except BaseException as exc:            # noqa: BLE001 - only an interrupt is handled
        from vertexpulse.errors import interrupt_exit, interrupted
        if not interrupted(exc):
            raise
        code, word = interrupt_exit(exc)
        print(f"vertexpulse: {word}", file=sys.stderr)
        _quiet_shutdown(silence=True)
        return code
    code = cli_main(own_process=True)
    _quiet_shutdown(silence=code in (130, 143))
    return code


def _quiet_shutdown(silence: bool = False) -> None:
    """The work is done and its output written (or the command was interrupted and cleaned
    up): Ctrl-C and SIGTERM are ignored during the interpreter's shutdown (atexit handlers,
    module teardown). A Python-level handler would not do: the interpreter resets those to the
    default action while it finalises, so a Ctrl-C then killed the process with SIGINT (exit
    -2) instead of ending it with the command's own code.

    The garbage collector's objects are frozen (:func:`gc.freeze`): the interpreter's
    finalisation then skips its collections over, and the freeing of, the objects numba, scipy
    and xarray leave (some 200 000: 0.4-0.5 s of a 2 s ``vertexpulse run``). Nothing is lost:
    the outputs are closed by now, atexit handlers (temporary folders, the HDF5 library's)
    still run, and Python never promised to finalise the objects left at exit.

    ``silence`` (an interrupted command, whose one line is printed): standard error goes to
    ``os.devnull`` for the shutdown, so that what libraries' atexit handlers say about the work
    cut short (dask's cluster closing while its workers were still starting, a traceback) does
    not follow our line."""
    import gc
    import signal
    gc.freeze()
    if silence:
        import os
        try:
            sys.stderr.flush()
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 2)
            os.close(null)
        except (OSError, ValueError, AttributeError):
            pass
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    except (ValueError, OSError):           # not the main thread: nothing to guard
        pass
