"""Ctrl-C anywhere in a command's life ends it with one line, never a Python traceback: while the
command line imports (the first few hundred milliseconds), while it works (exit 130, no output
left behind) and during the interpreter's shutdown after the output is written (the command's
own exit code, the output intact). The console script is :func:`vertexpulse._entry.main`."""

import os
import signal
import subprocess
import sys
import time

import pytest
import xarray as xr

#: The console script as pip writes it, plus a marker file written once the entry module is
#: imported: the interpreter's own start-up (its ``site`` import, finding the package, about
#: 30 ms) comes before any code of the package runs, and a SIGINT there gets Python's own
#: traceback whatever the package does; the test starts its clock at the marker.
ENTRY = ("import os, sys; from vertexpulse._entry import main; "
         "os.close(os.open(sys.argv.pop(1), os.O_CREAT | os.O_WRONLY)); sys.exit(main())")


def _signals(args, times, sig, cwd):
    """Start the console script, send ``sig`` at each of ``times`` (seconds after its entry
    point), return ``(returncode, stderr)``."""
    marker = cwd.parent / f"{cwd.name}.started"
    proc = subprocess.Popen([sys.executable, "-c", ENTRY, str(marker), *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    start = time.monotonic()
    for at in times:
        time.sleep(max(0.0, start + at - time.monotonic()))
        if proc.poll() is None:
            proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, err


def _interrupt(args, delay: float, cwd):
    """One SIGINT ``delay`` seconds after the entry point (:func:`_signals`)."""
    return _signals(args, [delay], signal.SIGINT, cwd)


# (from 10 ms after the marker: a signal in the harness's own few bytecodes between the marker
# and the call of main() would be the harness's traceback, not the package's)
@pytest.mark.parametrize("delay", [0.01, 0.08, 0.3, 0.8])
def test_ctrl_c_at_any_time_is_one_line(tmp_path, delay):
    out = tmp_path / "o.nc"
    rc, err = _interrupt(["run", "--set", "tissue.cells=60", "--set", "protocol.t_final=6",
                          "-o", str(out)], delay, tmp_path)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    if rc == 130:
        assert err.strip().splitlines()[-1] == "vertexpulse: interrupted"
        assert not out.exists()
        assert not [p.name for p in tmp_path.iterdir()]      # no lock or temporary file left
    else:                                                    # it finished before the signal
        assert rc == 0, err
        with xr.open_dataset(out) as ds:
            assert ds.sizes["time"] > 0


def test_ctrl_c_during_shutdown_keeps_the_exit_code(tmp_path):
    """A SIGINT or SIGTERM after the command returned (here sent by the process to itself, as
    one in the atexit handlers would arrive) is ignored: the process ends with the command's
    code, silently, the output intact."""
    script = ("import os, signal, sys\n"
              "from vertexpulse._entry import main\n"
              "code = main()\n"
              "os.kill(os.getpid(), signal.SIGINT)\n"
              "os.kill(os.getpid(), signal.SIGTERM)\n"
              "sys.exit(code)\n")
    proc = subprocess.run([sys.executable, "-c", script, "run", "--set", "tissue.cells=48",
                           "--set", "protocol.t_final=2", "--set", "protocol.t_relax=1",
                           "-o", str(tmp_path / "o.nc")], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "KeyboardInterrupt" not in proc.stderr
    with xr.open_dataset(tmp_path / "o.nc") as ds:
        assert ds.sizes["time"] == 21


def test_the_entry_point_imports_almost_nothing():
    """The guard is in place before any heavy import: importing the entry module loads neither
    the command line nor numpy."""
    code = ("import sys, vertexpulse._entry; "
            "print(sorted(m for m in ('numpy', 'vertexpulse.cli', 'vertexpulse._meta', "
            "'dataclasses') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.stdout.strip() == "[]", proc.stdout + proc.stderr




#: A Ctrl-C whose KeyboardInterrupt lands in a weak-reference callback (as in the import system's
#: module locks): Python reports it to sys.unraisablehook instead of raising it.
LOST_IN_A_CALLBACK = """
import signal, sys, weakref
import vertexpulse._entry as entry
sys.unraisablehook = entry._redeliver_interrupt
entry._install_signal_handlers(signal)
class A:
    pass
a = A()
def callback(ref):
    signal.raise_signal(signal.{sig})
    for _ in range(10):
        pass
ref = weakref.ref(a, callback)
try:
    del a
    for _ in range(10 ** 8):
        pass
    print("lost", entry._RECEIVED)
except KeyboardInterrupt as exc:
    print("raised", type(exc).__name__, entry._RECEIVED)
"""


@pytest.mark.parametrize("sig, name", [("SIGINT", "KeyboardInterrupt"),
                                       ("SIGTERM", "Terminated")])
def test_a_ctrl_c_lost_in_a_callback_is_raised_again_once(sig, name):
    """Delivered again once the hook has returned, and counted once: before, the redelivery
    was raised inside the hook (ignored again) and counted as a second signal, so a run under
    load that took two quick Ctrl-Cs (coalesced into one) ran on to its end with exit 0."""
    proc = subprocess.run([sys.executable, "-c", LOST_IN_A_CALLBACK.format(sig=sig)],
                          capture_output=True, text=True, timeout=120)
    num = int(getattr(signal, sig))
    assert proc.stdout.split() == ["raised", name, f"[{num}]"], proc.stdout + proc.stderr
    assert "Exception ignored" not in proc.stderr, proc.stderr


LONG_RUN = ["run", "--set", "solver.method='euler'", "--set", "solver.dt=0.001", "--set",
            "protocol.t_final=20",
            "--set", "protocol.t_relax=10", "--set", "protocol.output_dt=1"]


def test_sigterm_is_one_line_and_exit_143(tmp_path):
    out = tmp_path / "o.nc"
    rc, err = _signals([*LONG_RUN, "-o", str(out)], [1.5], signal.SIGTERM, tmp_path)
    assert rc == 143, err
    assert err.strip().splitlines()[-1] == "vertexpulse: terminated"
    assert "Traceback" not in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_a_second_ctrl_c_does_not_cut_the_cleanup_short(tmp_path):
    out = tmp_path / "o.nc"
    rc, err = _signals([*LONG_RUN, "-o", str(out)], [1.5, 1.52], signal.SIGINT, tmp_path)
    assert rc == 130, err
    assert err.strip().splitlines()[-1] == "vertexpulse: interrupted"
    assert "Traceback" not in err
    assert not out.exists() and not list(tmp_path.iterdir())
