"""Record the provenance of committed study artefacts made before artefacts recorded it.

    python studies/retrofit_provenance.py [--dry-run]

For every committed artefact under ``studies/`` (netCDF, PNG, markdown tables, JSON) that carries
no provenance yet, this writes one without touching its numbers or pixels: ``provenance_*``
global attributes (netCDF, in place), a ``provenance`` text chunk (PNG, pixels untouched), the
footer lines (markdown), the key ``provenance`` (JSON). What it records is what git knows, marked
``"recorded": "retrofitted ..."``: the commit that last changed the file and its date, the
package version at that commit, the command that makes the file (``regenerate.py``'s step) and
the T1 settings in force then (before commit 6be29f4, 2026-12-18, there were no T1
transitions); the Python and library versions and the dirty flag are ``"unknown"``. Regenerating
a study (``regenerate.py``) replaces these with the real provenance; then this script has nothing
left to do.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
from datetime import datetime, timezone
from pathlib import Path

import netCDF4

from regenerate import FULL          # this script's folder, first on sys.path when it runs
from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent

ROOT = HERE.parent
#: The commit that brought T1 transitions into the driver.
T1_COMMIT = "6be29f4"
#: Artefacts that belong to someone else's work (their own provenance).
SKIP = {"studies/killifish/tables_authors_code.md"}
SUFFIXES = (".nc", ".png", ".md", ".json")

#: Artefact name -> the script that writes it (path relative to the repository root).
MAKERS = {
    "single_cell": {"single_cell.nc": "run.py", "free_hexagon.nc": "free.py",
                    "free_hexagon.png": "free.py", "free_tables.md": "free.py"},
    "linear_response": {"linear_response.nc": "run.py",
                        "linear_response_equilibrium.nc": "run.py --about equilibrium"},
    "nonlinear": {"maps.nc": "run.py"},
    "plasticity": {"evolution.nc": "run.py", "extremes.md": "extremes.py",
                   "extremes.png": "extremes.py"},
    "work_precision": {"results.nc": "run.py"},
    "stability": {"results.nc": "run.py"},
    "sphere": {"results.nc": "run.py"},
    "t1": {"results.nc": "run.py", "tables.md": "run.py", "results_killifish.json":
           "killifish.py", "tables_killifish.md": "killifish.py",
           "t1_times_killifish.png": "killifish.py"},
    "killifish": {"facts.md": "facts.py", "fig1b.md": "fig1b.py", "fig1b.png": "fig1b.py",
                  "fig10.md": "fig10.py", "fig10.png": "fig10.py"},
    "killifish_fit": {"tables_scheme.md": "scheme.py", "profiles_scheme.png": "scheme.py",
                      "tables_profiles_t1.md": "profiles_t1.py",
                      "profiles_t1.png": "profiles_t1.py",
                      "tables_t1.md": "run.py --stages t1ref,refit,t1cells",
                      "replay_paper_t1.png": "run.py --stages t1ref,refit,t1cells",
                      "replay_refit_t1.png": "run.py --stages t1ref,refit,t1cells",
                      "cells_medial_vs_perimeter_t1.png": "run.py --stages t1ref,refit,t1cells"},
    "twin_noise": {},
}
#: Each study's T1 settings once T1 transitions existed (the decision in its README).
T1_AFTER = {
    "single_cell": artefacts.T1_NONE,
    "linear_response": "package defaults in the relaxation to t = 1 and the check/probe runs; "
                       "off in the relaxation to the equilibrium (--about equilibrium)",
    "nonlinear": "package defaults (enabled, l_T1 0.01, l_new 0.015 x the mean initial edge)",
    "plasticity": "package defaults (enabled, l_T1 0.01, l_new 0.015 x the mean initial edge)",
    "work_precision": "package defaults (enabled, l_T1 0.01, l_new 0.015 x the mean initial "
                      "edge)",
    "stability": "off (T1Options(enabled=False))",
    "sphere": "package defaults (enabled, l_T1 0.01, l_new 0.015 x the mean initial edge)",
    "t1": "the subject of the study: package defaults, varied in (b), off in (c)'s comparison",
    "killifish": "package defaults (enabled, l_T1 0.01, l_new 0.015 x the mean initial edge) "
                 "unless a run says 'without T1s'",
    "killifish_fit": "package defaults (enabled, l_T1 0.01, l_new 0.015 x the mean initial "
                     "edge) in the stages t1ref, refit, t1cells, scheme.py's accurate stage "
                     "and profiles_t1.py",
    "twin_noise": "package defaults (enabled, l_T1 0.01, l_new 0.015 x the mean initial edge)",
}
#: Artefacts whose T1 settings differ from their study's.
T1_FILE = {
    "facts.md": "not applicable: measurements of the tracked data, no simulation",
    "fig1b.md": "not applicable: measured shapes, no simulation",
    "fig1b.png": "not applicable: measured shapes, no simulation",
    "linear_response_equilibrium.nc": "off (T1Options(enabled=False)): the equilibrium of the "
                                      "generated topology",
    "extremes.md": "package defaults in its own wide grid; its sweep part reads "
                   "studies/nonlinear/maps.nc, made before T1 transitions existed",
    "extremes.png": "package defaults in its own wide grid; its sweep part reads "
                    "studies/nonlinear/maps.nc, made before T1 transitions existed",
}
T1_BEFORE = ("none: made before T1 transitions existed (commit 6be29f4, 2026-12-18); an edge "
             "that collapsed stopped the run")


def git(*args) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                          check=True).stdout


def committed() -> list[Path]:
    names = git("ls-files", "studies").split()
    return [ROOT / n for n in names
            if Path(n).suffix in SUFFIXES and Path(n).name != "README.md" and n not in SKIP
            and "/reference_quick/" not in n]


def command_of(study: str, name: str) -> str:
    script = MAKERS.get(study, {}).get(name)
    if script is None:                  # figures and tables: the study's plot.py, else run.py
        for cand in ("plot.py", "run.py"):
            if (HERE / study / cand).exists():
                script = cand
                break
    first, *rest = script.split(" ", 1)
    step = next((s for s in FULL if s.study == study and s.args[0].endswith("/" + first)
                 and (rest[0] in " ".join(s.args[1:]) if rest else
                      not any(a.startswith("--") and a not in ("--data",) for a in s.args[1:]))),
                None)
    if step is not None:
        return "python " + " ".join(step.args).replace("{data}", "../shared/data/killifish")
    return f"python studies/{study}/{script}"


def version_at(commit: str) -> str:
    m = re.search(r'^version\s*=\s*"([^"]+)"', git("show", f"{commit}:pyproject.toml"), re.M)
    return m.group(1) if m else "unknown"


def retro(path: Path) -> dict:
    rel = path.relative_to(ROOT).as_posix()
    study = rel.split("/")[1]
    commit = git("log", "-1", "--format=%H", "--", rel).strip()
    date = git("log", "-1", "--format=%cI", "--", rel).strip()
    after = subprocess.run(["git", "-C", str(ROOT), "merge-base", "--is-ancestor", T1_COMMIT,
                            commit]).returncode == 0
    when = datetime.fromisoformat(date).astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    today = datetime.now(timezone.utc).strftime("%Y-%m-%d")
    return {"package": "vertexpulse", "version": version_at(commit), "commit": commit,
            "dirty": "unknown", "modified": "unknown", "date": when, "python": "unknown",
            "numpy": "unknown", "scikit_sundae": "unknown", "sundials": "unknown",
            "command": command_of(study, path.name),
            "t1": (T1_FILE.get(path.name, T1_AFTER[study]) if after or study == "single_cell"
                   else T1_BEFORE),
            "solver": "see the study's config.toml and README at that commit (and, in netCDF "
                      "files, the attributes the study wrote)",
            "recorded": f"retrofitted on {today} by studies/retrofit_provenance.py from git "
                        "history: the file was made before artefacts recorded their provenance; "
                        "commit and date are those of the commit that last changed it; not rerun"}


def write(path: Path, prov: dict) -> None:
    if path.suffix == ".nc":
        with netCDF4.Dataset(path, "a") as nc:
            for k, v in artefacts.provenance_attrs(prov).items():
                nc.setncattr(k, v)
    elif path.suffix == ".png":
        artefacts.stamp_png(path, prov)
    elif path.suffix == ".md":
        path.write_text(artefacts.with_footer(path.read_text(encoding="utf-8"), prov),
                        encoding="utf-8")
    elif path.suffix == ".json":
        data = json.loads(path.read_text())
        path.write_text(json.dumps(artefacts.with_provenance(data, prov), indent=1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dry-run", action="store_true", help="list, write nothing")
    args = ap.parse_args(argv)
    n = 0
    for path in committed():
        if not path.exists() or artefacts.read_provenance(path):
            continue
        prov = retro(path)
        n += 1
        print(f"{path.relative_to(ROOT)}: {prov['commit'][:10]} {prov['date']} "
              f"{prov['command']}; T1: {prov['t1'][:40]}")
        if not args.dry_run:
            write(path, prov)
    print(f"{n} artefacts {'would be ' if args.dry_run else ''}stamped")


if __name__ == "__main__":
    main()
