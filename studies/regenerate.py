"""Regenerate every study's outputs, in dependency order, printing wall times; or rerun every
study's quick variant and compare it with its committed reference (the staleness check).

    python studies/regenerate.py --list                  # every step, with its estimated time
    python studies/regenerate.py                         # every full output (hours: see --list)
    python studies/regenerate.py --only t1,stability     # some studies (their steps, in order)
    python studies/regenerate.py --quick                 # quick variants into a temporary
                                                         # folder, compared with reference_quick/
    python studies/regenerate.py --quick --update        # ... and copied onto reference_quick/
    python studies/regenerate.py --data DIR              # the killifish data (default
                                                         # ../shared/data/killifish)

Full steps write the committed artefacts next to each study's scripts (netCDF, PNG, tables, the
README blocks between ``<!-- generated: ... -->`` markers); their caches and raw outputs go to the
studies' git-ignored ``output/`` folders, and several steps resume from them: delete a study's
``output/`` to recompute it from scratch. Steps that need the killifish data are skipped, with
a line saying so, when the data are absent.

Quick steps write only into a temporary folder (or ``--out``). Each study keeps the numeric
outputs of its quick variant in ``studies/NAME/reference_quick/``; ``tests/test_staleness.py``
reruns them (``pytest --run-slow tests/test_staleness.py``) and fails on any difference beyond
the stated tolerance, so a change of the model's behaviour shows up as a failing check instead
of a stale table. After a deliberate change of results, remake the references with
``python studies/regenerate.py --quick --update`` (and the full outputs with this script) and
say so in the commit.

Kernels: since 2026-12-25 the compiled (numba) kernels are the package's default; every
committed study output and quick reference was made before that with the numpy kernels, except
the full outputs whose READMEs say ``VERTEXPULSE_KERNELS=numba`` (the nonlinear sweep, the sphere
study, the killifish profiles). Each step runs with the kernels its outputs were made with
(``Step.kernels``), so that a rerun reproduces them and the staleness check stays a check of the
code's behaviour. With the other kernels the numbers agree to the solver's tolerance, not to
round-off: the quick variants on the compiled kernels (2026-12-25) moved by up to 2.2e-9 (linear
response Q), 1.6e-5 (the sphere's gamma error), 6e-5 h (a T1 time of the patch), 12-65 steps of
the killifish replays, and 0.4-0.6 % in the twin-noise crossings, where two coverage flags
flipped.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "killifish"
#: Folder (in each study) of the committed quick references.
REFERENCE_DIR = "reference_quick"


@dataclass(frozen=True)
class Step:
    """One command of a study: ``args`` after ``python``, with ``{out}`` (the quick output
    folder) and ``{data}`` (the killifish data folder) filled in; ``minutes``: its wall time on
    the shared 2-core machine (full steps: as measured in the study's README, or estimated,
    ``measured=False``; quick steps: measured on 2026-12-24 one after another, machine loaded)."""

    study: str
    args: tuple[str, ...]
    minutes: float
    data: bool = False
    measured: bool = True
    note: str = ""
    #: the energy kernels its committed outputs were made with, set as VERTEXPULSE_KERNELS when
    #: it runs (module notes: "Kernels")
    kernels: str = "numpy"

    def command(self, out: Path | None = None, data: Path | None = None) -> list[str]:
        fill = {"out": str(out) if out else "", "data": str(data) if data else ""}
        return [sys.executable, *[a.format(**fill) for a in self.args]]


@dataclass(frozen=True)
class Reference:
    """A committed quick reference: ``output`` (relative to the quick folder) is compared with
    ``studies/<study>/reference_quick/<name>`` at ``rtol``/``atol`` (``why``: the reason for the
    tolerance), leaving out the variables/keys matching ``ignore`` (regular expressions; the
    provenance and timings are always left out)."""

    study: str
    output: str
    name: str
    script: str = ""
    rtol: float = 1e-6
    atol: float = 1e-12
    ignore: tuple[str, ...] = ()
    why: str = ("same code, same machine: the numbers repeat to round-off; 1e-6 leaves room "
                "for another BLAS or CPU, far below any change of the model that matters")

    @property
    def path(self) -> Path:
        return HERE / self.study / REFERENCE_DIR / self.name

    @property
    def steps(self) -> list[Step]:
        """The quick steps that make it, in order (the plasticity study's evolutions resume the
        nonlinear study's quick sweep, so that one comes first)."""
        script = self.script or f"studies/{self.study}/run.py"
        pre = [s for s in QUICK if s.study == "nonlinear"] if self.study == "plasticity" else []
        return pre + [s for s in QUICK if s.study == self.study and s.args[0] == script]

    @property
    def data(self) -> bool:
        return any(s.data for s in self.steps)


def _s(*a):
    return tuple(a)


#: Full steps, in dependency order (a step may read what an earlier one wrote).
FULL: tuple[Step, ...] = (
    Step("single_cell", _s("studies/single_cell/run.py"), 0.4),
    Step("single_cell", _s("studies/single_cell/plot.py"), 0.3),
    Step("single_cell", _s("studies/single_cell/free.py"), 14.2),
    Step("linear_response", _s("studies/linear_response/run.py"), 0.8),
    Step("linear_response", _s("studies/linear_response/run.py", "--about", "equilibrium"), 1.6),
    Step("linear_response", _s("studies/linear_response/plot.py",
                               "studies/linear_response/linear_response.nc",
                               "--about-equilibrium",
                               "studies/linear_response/linear_response_equilibrium.nc"), 0.5,
         measured=False),
    Step("nonlinear", _s("studies/nonlinear/run.py"), 14.3, kernels="numba"),
    Step("nonlinear", _s("studies/nonlinear/plot.py"), 0.2, measured=False),
    Step("plasticity", _s("studies/plasticity/run.py"), 2.0, measured=False,
         note="resumes the nonlinear sweep (nothing recomputed), then the evolutions"),
    Step("plasticity", _s("studies/plasticity/plot.py"), 0.2, measured=False),
    Step("plasticity", _s("studies/plasticity/extremes.py"), 12.0),
    Step("work_precision", _s("studies/work_precision/run.py"), 3.0),
    Step("work_precision", _s("studies/work_precision/plot.py"), 0.2, measured=False),
    Step("stability", _s("studies/stability/run.py"), 2.0),
    Step("stability", _s("studies/stability/plot.py"), 0.2, measured=False),
    Step("sphere", _s("studies/sphere/run.py"), 6.8, kernels="numba"),
    Step("sphere", _s("studies/sphere/plot.py"), 0.2, measured=False),
    Step("t1", _s("studies/t1/run.py"), 0.7),
    Step("t1", _s("studies/t1/plot.py"), 0.2, measured=False),
    Step("t1", _s("studies/t1/patch.py"), 0.3),
    Step("t1", _s("studies/t1/killifish.py", "--data", "{data}"), 15.0, data=True),
    Step("killifish", _s("studies/killifish/run.py", "--data", "{data}"), 1.6, data=True),
    Step("killifish", _s("studies/killifish/facts.py", "--data", "{data}"), 0.2, data=True,
         measured=False),
    Step("killifish", _s("studies/killifish/fig1b.py", "--data", "{data}"), 0.1, data=True),
    Step("killifish_fit", _s("studies/killifish_fit/run.py", "--data", "{data}"), 29.5,
         data=True, note="the stages ref ... profile (1768 s with --workers 1 on 2026-12-25, "
                         "the machine shared)"),
    Step("killifish_fit", _s("studies/killifish_fit/run.py", "--data", "{data}", "--stages",
                             "t1ref,refit,t1cells"), 20.0, data=True),
    Step("killifish_fit", _s("studies/killifish_fit/scheme.py", "--data", "{data}"), 25.0,
         data=True),
    Step("killifish_fit", _s("studies/killifish_fit/profiles_t1.py", "--data", "{data}"), 35.0,
         data=True, measured=False, kernels="numba",
         note="with the round-2 profiles (--about best) and --report: about 50 min in all"),
    Step("killifish", _s("studies/killifish/fig10.py", "--data", "{data}"), 6.0, data=True,
         note="reads the t1cells fits of killifish_fit (its output/)"),
    Step("twin_noise", _s("studies/twin_noise/run.py"), 18.0),
    Step("own_movie", _s("studies/own_movie/run.py"), 11.3),
    Step("own_movie", _s("studies/own_movie/killifish_images.py", "--data", "{data}"), 2.3,
         data=True),
    Step("pulse_detection", _s("studies/pulse_detection/run.py", "--data", "{data}"), 0.25,
         data=True),
    Step("pulse_detection", _s("studies/pulse_detection/fit_tables.py", "--data", "{data}"),
         25.0, data=True, note="the second table's fit takes most of it"),
)

#: Quick steps, in dependency order, writing only under ``{out}``.
QUICK: tuple[Step, ...] = (
    Step("single_cell", _s("studies/single_cell/run.py", "--quick", "--out", "{out}/single_cell",
                           "--jobs", "1"), 0.13),
    Step("single_cell", _s("studies/single_cell/free.py", "--quick", "--out",
                           "{out}/single_cell_free"), 0.28),
    Step("linear_response", _s("studies/linear_response/run.py", "--quick", "--out",
                               "{out}/linear_response", "--jobs", "1"), 0.29),
    Step("nonlinear", _s("studies/nonlinear/run.py", "--quick", "--out", "{out}/pj/sweep",
                         "--workers", "1"), 0.59),
    Step("plasticity", _s("studies/plasticity/run.py", "--quick", "--out", "{out}/pj",
                          "--workers", "1"), 0.12, note="resumes the quick sweep just made"),
    Step("work_precision", _s("studies/work_precision/run.py", "--quick", "--out",
                              "{out}/work_precision"), 0.07),
    Step("stability", _s("studies/stability/run.py", "--quick", "--out", "{out}/stability"),
         0.04),
    Step("sphere", _s("studies/sphere/run.py", "--quick", "--out", "{out}/sphere"), 0.13),
    Step("t1", _s("studies/t1/run.py", "--quick", "--out", "{out}/t1"), 0.22),
    Step("t1", _s("studies/t1/patch.py", "--quick", "--out", "{out}/t1"), 0.05),
    Step("t1", _s("studies/t1/killifish.py", "--quick", "--data", "{data}", "--out",
                  "{out}/t1"), 0.25, data=True),
    Step("killifish", _s("studies/killifish/run.py", "--quick", "--data", "{data}", "--out",
                         "{out}/killifish"), 0.17, data=True),
    Step("killifish_fit", _s("studies/killifish_fit/run.py", "--quick", "--data", "{data}",
                             "--out", "{out}/killifish_fit"), 0.12, data=True),
    Step("twin_noise", _s("studies/twin_noise/run.py", "--quick", "--out", "{out}/twin_noise"),
         0.82),
    Step("own_movie", _s("studies/own_movie/run.py", "--quick", "--out", "{out}/own_movie"),
         1.3),
)

#: The committed quick references.
REFERENCES: tuple[Reference, ...] = (
    Reference("single_cell", "single_cell/single_cell.nc", "single_cell.nc"),
    Reference("single_cell", "single_cell_free/free_hexagon.nc", "free_hexagon.nc",
              script="studies/single_cell/free.py"),
    Reference("linear_response", "linear_response/linear_response_quick.nc",
              "linear_response_quick.nc"),
    Reference("nonlinear", "pj/sweep/maps.nc", "maps.nc"),
    Reference("plasticity", "pj/evolution.nc", "evolution.nc"),
    Reference("work_precision", "work_precision/results_quick.nc", "results_quick.nc"),
    Reference("stability", "stability/results_quick.nc", "results_quick.nc"),
    Reference("sphere", "sphere/results_quick.nc", "results_quick.nc"),
    Reference("t1", "t1/results_quick.nc", "results_quick.nc"),
    Reference("t1", "t1/results_patch_quick.nc", "results_patch_quick.nc",
              script="studies/t1/patch.py"),
    Reference("t1", "t1/results_killifish_quick.json", "results_killifish_quick.json",
              script="studies/t1/killifish.py"),
    Reference("killifish", "killifish/results_quick.json", "results_quick.json"),
    Reference("killifish_fit", "killifish_fit/results_quick.json", "results_quick.json"),
    Reference("own_movie", "own_movie/results.json", "results.json", rtol=1e-5,
              ignore=(r"import_s_per_frame",),
              why="least-squares fits, as twin_noise: where the optimiser stops can move with "
                  "the last bits of another BLAS; the import itself repeats exactly"),
    Reference("twin_noise", "twin_noise/quick/results.json", "results.json", rtol=1e-5,
              why="least-squares fits: where the optimiser stops (its xtol/ftol 1e-8 on a flat "
                  "valley) can move with the last bits of another BLAS or CPU; 1e-5 is still "
                  "far below the 5 % the study asks about"),
)

#: Studies whose steps need the killifish data.
DATA_STUDIES = ("killifish", "killifish_fit", "pulse_detection")


def studies() -> list[str]:
    """Every study, in the order of its first full step."""
    return list(dict.fromkeys(s.study for s in FULL))


def references(study: str) -> list[Reference]:
    return [r for r in REFERENCES if r.study == study]


def have_data(data: Path) -> bool:
    """Whether ``data`` holds the killifish data."""
    return (Path(data) / "pos_time_sindrift_esfera.txt").is_file()


#: The caches (git-ignored) that full steps resume from: ``--fresh`` removes them first.
CACHES = ("output", "quick")


def run_step(step: Step, out: Path | None, data: Path | None, env=None) -> float:
    """Run one step from the repository root, with ``VERTEXPULSE_KERNELS`` set to the kernels
    its committed outputs were made with (``step.kernels``); returns its wall time; raises on
    failure."""
    cmd = step.command(out, data)
    shown = " ".join(cmd[1:])
    print(f"$ VERTEXPULSE_KERNELS={step.kernels} python {shown}", flush=True)
    env = dict(os.environ if env is None else env, VERTEXPULSE_KERNELS=step.kernels)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"regenerate.py: `python {shown}` failed (exit {res.returncode}) "
                         f"after {wall:.0f} s")
    print(f"  {wall:.1f} s", flush=True)
    return wall


def check(ref: Reference, out: Path) -> list[str]:
    """Differences of the quick output under ``out`` from its committed reference."""
    from vertexpulse.io import artefacts
    new = out / ref.output
    if not ref.path.exists():
        return [f"no committed reference {ref.path.relative_to(ROOT)}"]
    if not new.exists():
        return [f"the quick run wrote no {ref.output}"]
    return artefacts.compare(ref.path, new, rtol=ref.rtol, atol=ref.atol, ignore=ref.ignore)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--list", action="store_true", help="print the steps and times, run none")
    ap.add_argument("--only", default="", help="comma-separated studies (default: all)")
    ap.add_argument("--quick", action="store_true",
                    help="quick variants, compared with the committed references")
    ap.add_argument("--update", action="store_true",
                    help="with --quick: copy the quick outputs onto the references")
    ap.add_argument("--out", type=Path, default=None,
                    help="with --quick: the folder of the quick outputs (default: temporary)")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="killifish data folder")
    ap.add_argument("--fresh", action="store_true",
                    help="full steps: first remove the studies' git-ignored caches (output/, "
                         "quick/), which several steps resume from (the p-j sweep's point "
                         "files, the fits' evaluation caches): without it a rerun reuses them")
    args = ap.parse_args(argv)
    names = [s for s in args.only.split(",") if s] or studies()
    bad = sorted(set(names) - set(studies()))
    if bad:
        sys.exit(f"regenerate.py: unknown studies {bad}; choose from {studies()}")
    data_ok = have_data(args.data)
    steps = QUICK if args.quick else FULL
    steps = [s for s in steps
             if s.study in names or (args.quick and "plasticity" in names
                                     and s.study == "nonlinear")]
    if args.list:
        total = 0.0
        for s in steps:
            total += s.minutes
            flag = "" if s.measured else " (estimated)"
            extra = (" [killifish data]" if s.data else "") + (f" - {s.note}" if s.note else "")
            when = f"{s.minutes:6.1f} min" if s.minutes >= 1 else f"{60 * s.minutes:6.0f} s  "
            print(f"{when}{flag:12s} python {' '.join(s.args)}{extra}")
        print(f"{total:6.1f} min in all (one after another on the 2-core machine)")
        return 0
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if not args.quick:
        caches = [HERE / n / c for n in names for c in CACHES if (HERE / n / c).is_dir()]
        for c in caches:
            if args.fresh:
                shutil.rmtree(c)
                print(f"removed {c.relative_to(ROOT)}")
            else:
                print(f"resumes from {c.relative_to(ROOT)} (--fresh removes it first)")
    tmp = None
    out = None
    if args.quick:
        out = args.out or Path(tmp := tempfile.mkdtemp(prefix="vertexpulse_quick_"))
        out.mkdir(parents=True, exist_ok=True)
    times = []
    t_all = time.perf_counter()
    for s in steps:
        if s.data and not data_ok:
            print(f"skipped (no killifish data at {args.data}): python {' '.join(s.args)}")
            continue
        times.append((s, run_step(s, out, args.data, env)))
    print("\nwall times:")
    for s, w in times:
        print(f"{w:8.1f} s  python {' '.join(s.args)}")
    print(f"{time.perf_counter() - t_all:8.1f} s  in all")
    if not args.quick:
        return 0
    failed = False
    for ref in REFERENCES:
        if ref.study not in names or (ref.data and not data_ok):
            continue
        where = f"{ref.study}/{REFERENCE_DIR}/{ref.name}"
        if args.update:
            ref.path.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(out / ref.output, ref.path)
            print(f"updated {where}")
            continue
        diffs = check(ref, out)
        if diffs:
            failed = True
            print(f"STALE {where}:")
            for d in diffs[:20]:
                print(f"    {d}")
            if len(diffs) > 20:
                print(f"    ... and {len(diffs) - 20} more")
        else:
            print(f"ok    {where}")
    if tmp is not None and not failed:
        shutil.rmtree(tmp, ignore_errors=True)
    elif tmp is not None:
        print(f"quick outputs kept in {tmp}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
