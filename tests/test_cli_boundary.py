"""The command-line boundary (issue 15, items 1 and 3): every bad argument or path exits 2 with
one line before any work, nothing is written or replaced, no traceback reaches the user, and an
output is locked so that two writers cannot lose a result.

Each case of the issue that used to end in a traceback is one parametrized row below; the work
the command would have done (building a tissue, integrating, starting dask, drawing) is replaced
by a function that fails loudly, so a check that came too late shows up as exit 1.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import xarray as xr

import vertexpulse.cli as cli
from vertexpulse.cli import main
from vertexpulse.io import atomic_path, lock_path, output_lock
from vertexpulse.paper import synthetic_tracks, write_tracks

from test_cli import SMALL

SCENE = SMALL            # the 48-cell scene of test_cli (9 outputs to t = 2)
#: what the commands would do once their checks passed; none of it may run for bad input
#: (the command line imports them where a command uses them: patched where they are defined)
WORK = ("vertexpulse.app.scene.build", "vertexpulse.app.runner.run_built",
        "vertexpulse.tracking.replay.build_replay", "vertexpulse.tracking.replay.replay",
        "vertexpulse.app.sweep.open_client", "vertexpulse.tracking.fit.fit",
        "vertexpulse.tracking.fit.fit_cells", "vertexpulse.tracking.fit.compare_activities",
        "vertexpulse.plot.figures.save_run_figure", "vertexpulse.plot.figures.save_animation",
        "vertexpulse.plot.figures.save_replay_figure")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A scene, its run, synthetic tracks and their replay (a few seconds, once)."""
    d = tmp_path_factory.mktemp("inputs")
    scene = d / "scene.toml"
    scene.write_text(SCENE)
    assert main(["run", str(scene), "-o", str(d / "run.nc")]) == 0
    tracks = write_tracks(synthetic_tracks(n_cells=30, t_final=2.0, n_pulses=1, seed=2),
                          d / "tracks.nc")
    assert main(["killifish", "replay", "--data", str(tracks), "--t-final", "1", "-o",
                 str(d / "replay.nc")]) == 0
    (d / "scene_bad_bytes.toml").write_bytes(b'[tissue]\nkind = "hexagon\xff"\n')
    (d / "pulses_bad_bytes.txt").write_bytes(b"# cell t0 dT C1 fraction\n3 0.5 1.6\xfe 0.4\n")
    return {"dir": d, "scene": scene, "run": d / "run.nc", "tracks": tracks,
            "replay": d / "replay.nc", "bad_scene": d / "scene_bad_bytes.toml",
            "bad_pulses": d / "pulses_bad_bytes.txt"}


@pytest.fixture
def no_work(monkeypatch):
    """Replace the work of every subcommand by a function that fails (exit 1, not 2)."""
    def work(*args, **kwargs):
        raise AssertionError("work started before the arguments were checked")

    for name in WORK:
        monkeypatch.setattr(name, work)


def _snapshot(*folders):
    """Every file of ``folders`` (hidden ones included) with its size and mtime."""
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) for d in folders
            for p in Path(d).rglob("*") if p.is_file()}


def _one_line(err: str, needle: str):
    assert err.count("\n") == 1 and err.startswith("vertexpulse: error: "), err
    assert "Traceback" not in err and needle in err, err


#: (argv with {placeholders}, the words of the one line)
CASES = {
    "scene not UTF-8": (["run", "{bad_scene}", "-o", "{out}/o.nc"],
                        "scene_bad_bytes.toml: not utf-8 text: byte 0xff at offset 24"),
    "pulses not UTF-8": (["killifish", "replay", "--data", "{tracks}", "--pulses",
                          "{bad_pulses}", "-o", "{out}/k.nc"],
                         "pulses_bad_bytes.txt: not utf-8 text: byte 0xfe at offset 34"),
    "-o existing directory": (["run", "{scene}", "-o", "{out}"],
                              "names an existing directory; give the output file's name (e.g. "
                              "-o {out}/scene.nc)"),
    "-o dir/": (["run", "{scene}", "-o", "{out}/new/"], "names a directory (trailing slash)"),
    "-o unwritable place": (["run", "{scene}", "-o", "/proc/vertexpulse-test.nc"],
                            "cannot write in the folder /proc"),
    "-o the input scene": (["run", "{scene}", "-o", "{scene}"], "is the input"),
    "-o a device": (["run", "{scene}", "-o", "/dev/null"], "/dev/null: is a character device"),
    "plot a replay": (["plot", "{replay}", "-o", "{out}/p.png"],
                      "not a run dataset (no variable 'cell_area'; it is a replay: draw it "
                      "with 'vertexpulse killifish plot'"),
    "plot a scene": (["plot", "{scene}", "-o", "{out}/p.png"], "cannot read a netCDF"),
    "plot -o p.xyz": (["plot", "{run}", "-o", "{out}/p.xyz"],
                      "matplotlib cannot write a figure with the suffix '.xyz'"),
    "plot -o nodir/p.png": (["plot", "{run}", "-o", "{out}/nodir/p.png"],
                            "nodir does not exist"),
    "plot --times 100": (["plot", "{run}", "-o", "{out}/p.png", "--times", "100"],
                         "--times 100: outside the run's output times 0 .. 2"),
    "plot --times nan": (["plot", "{run}", "-o", "{out}/p.png", "--times", "nan"],
                         "--times nan: must be finite"),
    "animate --fps 0": (["animate", "{run}", "-o", "{out}/a.gif", "--fps", "0"],
                        "--fps must be > 0, got 0"),
    "killifish plot a run": (["killifish", "plot", "{run}", "-o", "{out}/k.png"],
                             "not a replay (no variable 'area'; it is a run"),
    "replay --rtol 0": (["killifish", "replay", "--data", "{tracks}", "--rtol", "0", "-o",
                         "{out}/k.nc"], "--rtol must be in [1e-15, 1): below 1e-15 is finer "
                                        "than double precision resolves, 1 or more asks for "
                                        "no accuracy, got 0.0"),
    "replay euler --dt 0": (["killifish", "replay", "--data", "{tracks}", "--method", "euler",
                             "--dt", "0", "-o", "{out}/k.nc"], "--dt must be > 0, got 0.0"),
    "replay -o its data": (["killifish", "replay", "--data", "{tracks}", "-o", "{tracks}"],
                           "is the input"),
    "fit --workers 0": (["fit", "--data", "{tracks}", "--global", "K_P", "--workers", "0",
                         "--out", "{out}/fit"], "--workers must be > 0, got 0"),
    "fit --max-nfev 0": (["fit", "--data", "{tracks}", "--global", "K_P", "--max-nfev", "0",
                          "--out", "{out}/fit"], "--max-nfev must be > 0, got 0"),
    "fit dead --scheduler": (["fit", "--data", "{tracks}", "--global", "K_P", "--scheduler",
                              "tcp://127.0.0.1:9", "--out", "{out}/fit"],
                             "--scheduler tcp://127.0.0.1:9: cannot connect"),
    "fit --pulse-params colour": (["fit", "--data", "{tracks}", "--pulse-params", "colour",
                                   "--out", "{out}/fit"],
                                  "--pulse-params colour: unknown parameter name(s)"),
    "fit --out a file": (["fit", "--data", "{tracks}", "--global", "K_P", "--out", "{scene}"],
                         "is a file, not a folder"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_exits_2_with_one_line_before_any_work(case, files, tmp_path, no_work,
                                                         capsys):
    argv, needle = CASES[case]
    fill = {k: str(v) for k, v in files.items()} | {"out": str(tmp_path)}
    argv = [a.format(**fill) for a in argv]
    before = _snapshot(files["dir"], tmp_path)
    start = time.perf_counter()
    assert main(argv) == 2
    elapsed = time.perf_counter() - start
    _one_line(capsys.readouterr().err, needle.format(**fill))
    assert _snapshot(files["dir"], tmp_path) == before      # nothing written, nothing replaced
    assert elapsed < 2.0, elapsed                             # checked before any work
    assert not (tmp_path / "fit").exists()                    # no cache file, no folder
    assert Path("/dev/null").is_char_device()


def test_killifish_folder_with_bad_bytes_names_the_file(killifish_data, tmp_path, capsys):
    """A copy of the data folder with one byte of pulsoPer.txt made invalid."""
    data = tmp_path / "killifish"
    shutil.copytree(killifish_data, data)
    raw = bytearray((data / "pulsoPer.txt").read_bytes())
    raw[10] = 0xFF
    (data / "pulsoPer.txt").write_bytes(bytes(raw))
    assert main(["killifish", "replay", "--data", str(data), "-o", str(tmp_path / "k.nc")]) == 2
    _one_line(capsys.readouterr().err, "pulsoPer.txt: not utf-8 text: byte 0xff at offset 10")
    assert not (tmp_path / "k.nc").exists() and not lock_path(tmp_path / "k.nc").exists()


def test_unexpected_error_is_one_line_and_debug_gives_the_traceback(files, tmp_path,
                                                                    monkeypatch, capsys):
    def broken(*args, **kwargs):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr("vertexpulse.app.scene.build", broken)
    argv = ["run", str(files["scene"]), "-o", str(tmp_path / "o.nc")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err == ("vertexpulse: internal error: RuntimeError: boom second line (rerun with "
                   "--debug or VERTEXPULSE_DEBUG=1 for the traceback)\n")
    for debug_argv, env in ((["--debug", *argv], None), ([*argv, "--debug"], None), (argv, "1")):
        if env:
            monkeypatch.setenv("VERTEXPULSE_DEBUG", env)
        assert main(debug_argv) == 1
        err = capsys.readouterr().err
        assert err.startswith("Traceback") and "RuntimeError: boom" in err
        assert err.splitlines()[-1].startswith("vertexpulse: internal error: RuntimeError")
    assert list(tmp_path.iterdir()) == []                     # no output, no lock, no temporary


WRITER = """
import sys, time
import vertexpulse.cli as cli
import vertexpulse.app.runner as runner
run_built = runner.run_built
def slow(*args, **kwargs):          # hold the lock long enough for the second writer to try
    print("running", flush=True)
    time.sleep(float(sys.argv[1]))
    return run_built(*args, **kwargs)
runner.run_built = slow
sys.exit(cli.main(sys.argv[2:]))
"""


def test_two_writers_one_wins_the_other_exits_2_naming_the_lock(files, tmp_path, capsys):
    out = tmp_path / "run.nc"
    argv = ["run", str(files["scene"]), "-o", str(out)]
    a = subprocess.Popen([sys.executable, "-c", WRITER, "0.5", *argv], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        assert a.stdout.readline() == "running\n"            # A holds the lock and computes
        assert lock_path(out).read_text().split() == [str(a.pid)]
        start = time.perf_counter()
        assert main(argv) == 2                                # B, at once
        assert time.perf_counter() - start < 1.0
        _one_line(capsys.readouterr().err, f"another writer (pid {a.pid}) is writing it "
                                           f"(lock {lock_path(out)})")
    finally:
        rest, err = a.communicate(timeout=60)
    assert a.returncode == 0, err
    assert f"wrote {out.resolve()}" in rest
    with xr.open_dataset(out) as ds:                          # A's complete result
        assert ds.sizes["time"] == 9 and ds.attrs["status"] == "success"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.nc"]   # lock removed


KILLED = """
import sys, time
from vertexpulse.io import atomic_path, output_lock
with output_lock(sys.argv[1]), atomic_path(sys.argv[1]) as tmp:
    open(tmp, "wb").write(b"half a netCDF file")
    print("writing", flush=True)
    time.sleep(60)
"""


def test_a_killed_writers_temporary_file_is_removed_by_the_next_run(files, tmp_path, capsys):
    out = tmp_path / "run.nc"
    w = subprocess.Popen([sys.executable, "-c", KILLED, str(out)], stdout=subprocess.PIPE,
                         text=True)
    assert w.stdout.readline() == "writing\n"
    os.kill(w.pid, signal.SIGKILL)
    w.wait(timeout=30)
    w.stdout.close()
    left = sorted(p.name for p in tmp_path.iterdir() if p.name != ".run.nc.lock")
    assert lock_path(out).exists() and len(left) == 1          # the dead writer's lock, unlocked,
    assert left[0].startswith(".run.nc.") and left[0].endswith(".tmp.nc")   # and its temporary
    assert main(["run", str(files["scene"]), "-o", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.nc"]
    with xr.open_dataset(out) as ds:
        assert ds.sizes["time"] == 9


def test_a_live_writers_temporary_file_is_kept(tmp_path):
    """Only a lock holder cleans: a temporary file next to a held lock is not touched."""
    from filelock import FileLock

    out = tmp_path / "x.nc"
    with atomic_path(out) as tmp:
        Path(tmp).write_bytes(b"in progress")
        with FileLock(lock_path(out), timeout=0):
            with pytest.raises(cli.OutputError, match="is writing it"):
                with output_lock(out):
                    pass
            assert Path(tmp).exists()


@pytest.mark.parametrize("command", ["fit", "sweep"])
def test_fit_folder_and_sweep_output_are_locked_too(command, files, tmp_path, no_work, capsys):
    from filelock import FileLock

    if command == "fit":
        target = tmp_path / "fit_out"
        argv = ["fit", "--data", str(files["tracks"]), "--global", "K_P", "--out", str(target)]
    else:
        (tmp_path / "s.toml").write_text('[base]\ntissue = {kind = "hexagon"}\n'
                                         '[product]\n"mechanics.J" = [0.1]\n')
        target = tmp_path / "s.nc"
        argv = ["sweep", str(tmp_path / "s.toml"), "--workers", "1"]
    with FileLock(lock_path(target), timeout=0):
        start = time.perf_counter()
        assert main(argv) == 2
        assert time.perf_counter() - start < 2.0
    _one_line(capsys.readouterr().err, f"is writing it (lock {lock_path(target)})")
    assert not target.exists() and not (tmp_path / "s_points").exists()


def test_fit_checks_its_cache_and_arguments(files, tmp_path):
    """The library's fit: max_nfev and the cache lock are checked before any replay."""
    from filelock import FileLock

    from vertexpulse.errors import FitError
    from vertexpulse.paper import FitProblem, PAPER_PARAMETERS, fit, read_tracks

    prob = FitProblem(read_tracks(files["tracks"]), PAPER_PARAMETERS, global_names=("K_P",),
                      t_final=1.0)
    cache = tmp_path / "cache.npz"
    with pytest.raises(FitError, match="max_nfev must be > 0, got 0"):
        fit(prob, cache=cache, max_nfev=0)
    with FileLock(lock_path(cache), timeout=0):
        with pytest.raises(cli.OutputError, match="is writing it"):
            fit(prob, cache=cache)
    assert not cache.exists()


def test_sweep_combine_removes_dead_writers_temporaries(tmp_path, monkeypatch, capsys):
    """Points already written (no dask needed), a killed combine's and a killed point's
    temporary files: the next sweep removes both and writes the combined dataset."""
    from vertexpulse.app.sweep import load_sweep, run_point

    (tmp_path / "s.toml").write_text(
        '[base]\ntissue = {kind = "hexagon"}\n'
        'protocol = {t_relax = 0.5, t_final = 1.0, output_dt = 0.5}\n'
        '[product]\n"mechanics.J" = [0.1, 0.2]\n')
    sweep = load_sweep(tmp_path / "s.toml")
    sweep.claim_output()
    for p in sweep.points:
        run_point(sweep.task, p, sweep.output)
    stale = [tmp_path / ".s.nc.abcdefgh.tmp.nc",
             sweep.output / f".{sweep.points[1].filename}.abcdefgh.tmp.nc"]
    for f in stale:
        f.write_bytes(b"what a killed writer leaves")
    monkeypatch.setattr("vertexpulse.app.sweep.open_client", None)    # nothing to run: no cluster
    assert main(["sweep", str(tmp_path / "s.toml")]) == 0
    assert "nothing to run" in capsys.readouterr().err
    assert not any(f.exists() for f in stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.nc", "s.toml", "s_points"]
    with xr.open_dataset(tmp_path / "s.nc") as ds:
        assert ds.sizes["mechanics.J"] == 2 and (ds.status.values == "success").all()


def test_only_the_targets_own_temporaries_are_stale(tmp_path):
    """A target claims only temporaries with exactly its name and suffix (``run`` never takes
    ``run.nc``'s); a folder target takes those of files directly inside it, not of its
    subfolders and not of a file that another writer holds under its own lock."""
    from filelock import FileLock

    from vertexpulse.io.locks import stale_temporaries

    for name in (".run.nc.abcdefgh.tmp.nc", ".run.q1w2e3r4.tmp", ".other.nc.zz99yy88.tmp.nc",
                 "d/.point-0.nc.abcdefgh.tmp.nc", "d/.held.nc.abcdefgh.tmp.nc",
                 "d/sub/.deep.nc.abcdefgh.tmp.nc"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in stale_temporaries(tmp_path / "run.nc")] == \
        [".run.nc.abcdefgh.tmp.nc"]
    assert [p.name for p in stale_temporaries(tmp_path / "run")] == [".run.q1w2e3r4.tmp"]
    with FileLock(lock_path(tmp_path / "d" / "held.nc"), timeout=0):
        found = stale_temporaries(tmp_path / "d", folder=True)
    assert [p.name for p in found] == [".point-0.nc.abcdefgh.tmp.nc"]


# -- fifth round: a standard stream closed by the caller (``2>&-``, ``>&-``) ---------------------
@pytest.mark.parametrize("redirect", ["2>&-"])    # (">&-" and "<&-" pass too: 4 s each)
def test_a_closed_standard_stream_is_not_an_internal_error(tmp_path, redirect):
    """With stderr closed, ``sys.stderr`` was ``None``: the messages went to stdout and a library
    asking ``sys.stderr.isatty()`` made it "internal error", exit 1. The entry point now puts
    ``os.devnull`` on a closed descriptor: the run succeeds, what the caller closed stays
    discarded (the stderr lines do not move to stdout), and the output file does not take
    descriptor 1 or 2."""
    out = tmp_path / "o.nc"
    entry = "import sys; from vertexpulse._entry import main; sys.exit(main())"
    small = ["--set", 'tissue.kind="hexagonal"', "--set", "tissue.cells=48", "--set",
             "protocol.t_final=1", "--set", "protocol.t_relax=0.5"]
    args = " ".join(f"'{a}'" for a in ["run", *small, "-o", str(out)])
    proc = subprocess.run(["bash", "-c", f"'{sys.executable}' -c '{entry}' {args} {redirect}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    if redirect == "2>&-":
        assert proc.stdout.strip() == f"wrote {out}"      # no stderr line moved to stdout
    if redirect == ">&-":
        assert "wrote" not in proc.stderr and "success" in proc.stderr
    with xr.open_dataset(out) as ds:
        assert ds.sizes["time"] > 1


def test_a_removed_working_directory_is_named(tmp_path, monkeypatch, capsys):
    """Fifth round: started in a folder that was removed, a command said only "[Errno 2] No such
    file or directory"; now exit 2 with one line naming the working directory."""
    gone = tmp_path / "gone"
    gone.mkdir()
    monkeypatch.chdir(gone)
    gone.rmdir()
    assert main(["run", "-o", "o.nc"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the working directory no longer exists" in err
