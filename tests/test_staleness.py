"""Staleness of the studies' committed outputs: every artefact says what made it, and each
study's quick variant, rerun today, gives the numbers committed in
``studies/NAME/reference_quick/``.

- Default run: every committed artefact under ``studies/`` carries its provenance (a new one
  from the day it is committed); the references are not git-ignored; the comparison reports a
  changed number, a changed text and a missing variable, and leaves the provenance and timings
  alone; the README tables marked as generated are those the scripts make from the artefacts.
- ``--run-slow``: one test per reference reruns the quick steps that make it (into a temporary
  folder, never into the studies) and compares every variable, coordinate and attribute with the
  reference (``studies/regenerate.py``: tolerances and why); and one test changes the model on
  purpose (K_P 0.1 % larger) and shows the check failing.

After a deliberate change of results: ``python studies/regenerate.py --quick --update``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vertexpulse.io import artefacts

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
#: the studies' step list (a script, not a module of the package: loaded by its path)
regenerate = artefacts.load_script(STUDIES / "regenerate.py", "regenerate")

#: Artefact files; README.md files are prose, not artefacts.
SUFFIXES = (".nc", ".png", ".md", ".json")
#: Kept by another piece of work, with its own record of what made it.
NOT_OURS = {"studies/killifish/tables_authors_code.md"}
#: What every provenance must say.
FIELDS = ("version", "commit", "date", "command", "t1", "solver")


def _git_files() -> list[str]:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "studies"],
                             capture_output=True, text=True, check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip("not a git checkout: the committed artefacts cannot be listed")
    return sorted(set(out.split()))


def study_artefacts() -> list[Path]:
    return [ROOT / n for n in _git_files()
            if Path(n).suffix in SUFFIXES and Path(n).name != "README.md"
            and n not in NOT_OURS and (ROOT / n).is_file()]


def test_every_committed_study_artefact_records_its_provenance():
    paths = study_artefacts()
    assert len(paths) > 50, paths            # the studies' netCDF, PNG, tables and JSON
    missing, incomplete = [], []
    for p in paths:
        prov = artefacts.read_provenance(p)
        rel = p.relative_to(ROOT).as_posix()
        if not prov:
            missing.append(rel)
        elif [f for f in FIELDS if f not in prov]:
            incomplete.append(f"{rel}: no {[f for f in FIELDS if f not in prov]}")
    assert not missing, ("no provenance (write it with vertexpulse.io.artefacts, or run "
                         f"studies/retrofit_provenance.py): {missing}")
    assert not incomplete, incomplete


def test_the_references_are_tracked_files_git_does_not_ignore():
    paths = [r.path for r in regenerate.REFERENCES]
    res = subprocess.run(["git", "-C", str(ROOT), "check-ignore", *map(str, paths)],
                         capture_output=True, text=True)
    assert res.stdout.strip() == "", f"ignored by .gitignore: {res.stdout}"
    assert all(p.is_file() for p in paths), [str(p) for p in paths if not p.is_file()]
    # small: the whole set stays under 2 MB
    assert sum(p.stat().st_size for p in paths) < 2e6


def _reference(name):
    return next(r for r in regenerate.REFERENCES if r.name == name and r.study == "stability")


def test_the_check_reports_a_change_and_only_a_change(tmp_path):
    """The check failing on purpose: a copy of a committed reference with one number moved by
    1e-4 relative (far above the 1e-6 tolerance) is reported, with the variable, where, and
    both values; a move of 1e-9 relative, new provenance and a new wall time are not."""
    import xarray as xr

    ref = _reference("results_quick.nc")
    with xr.open_dataset(ref.path) as ds:
        ds = ds.load()
    assert artefacts.compare(ref.path, ref.path) == []

    def variant(name, change):
        d = ds.copy(deep=True)
        change(d)
        path = tmp_path / f"{name}.nc"
        d.to_netcdf(path)
        return artefacts.compare(ref.path, path, rtol=ref.rtol, atol=ref.atol)

    def scale(factor):
        def change(d):
            d["dt_correct"].values[0] *= factor
        return change

    diffs = variant("moved", scale(1 + 1e-4))
    assert len(diffs) == 1 and diffs[0].startswith("variable dt_correct: max |diff|"), diffs
    assert "at (0,)" in diffs[0] and "(reference) vs" in diffs[0]
    assert variant("round_off", scale(1 + 1e-9)) == []

    def bookkeeping(d):
        d.attrs["provenance_commit"] = "0" * 40
        d.attrs["provenance_date"] = "2099-01-01T00:00:00Z"
        d["cvode_wall"].values[:] *= 3.0
    assert variant("bookkeeping", bookkeeping) == []

    def text(d):
        d.attrs["config"] = d.attrs["config"].replace("J = 0.1", "J = 0.2")
    assert [x.split(":")[0] for x in variant("text", text)] == ["attribute config"]
    assert variant("dropped", lambda d: d.__delitem__("dt_blowup")) == [
        "variable dt_blowup: in the reference only"]


def test_the_check_reports_a_changed_json_value(tmp_path):
    ref = next(r for r in regenerate.REFERENCES if r.path.suffix == ".json")
    data = json.loads(ref.path.read_text())

    def first_number(obj, path=()):
        if isinstance(obj, dict):
            items = obj.items()
        elif isinstance(obj, list):
            items = enumerate(obj)
        else:
            return None
        for k, v in items:
            if k == "provenance" or (isinstance(k, str) and artefacts.TIMING.search(k)):
                continue
            if isinstance(v, float) and np.isfinite(v) and v != 0:
                return path + (k,)
            found = first_number(v, path + (k,))
            if found:
                return found
        return None

    where = first_number(data)
    assert where is not None
    obj = data
    for k in where[:-1]:
        obj = obj[k]
    obj[where[-1]] *= 1 + 1e-3
    data["provenance"] = {"commit": "elsewhere"}
    moved = tmp_path / ref.name
    moved.write_text(json.dumps(data))
    diffs = artefacts.compare(ref.path, moved, rtol=ref.rtol, atol=ref.atol)
    assert len(diffs) == 1 and diffs[0].startswith("/" + "/".join(map(str, where))), diffs


# --------------------------------------------------------------------------- the slow check
@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    """Runs each quick step once per module (a reference that needs an earlier step's output,
    the plasticity study's, reuses it); returns ``run(steps, data) -> out``."""
    out = tmp_path_factory.mktemp("quick")
    done = set()

    def run(steps, data):
        for step in steps:
            if step not in done:
                regenerate.run_step(step, out, data)
                done.add(step)
        return out
    return run


def _param(ref):
    marks = [pytest.mark.slow]
    if ref.data:
        marks.append(pytest.mark.data)
    return pytest.param(ref, id=f"{ref.study}/{ref.name}", marks=marks)


@pytest.mark.parametrize("ref", [_param(r) for r in regenerate.REFERENCES])
def test_the_quick_variant_reproduces_its_committed_reference(ref, quick_runs, request):
    """Measured on the shared 2-core machine: 3-26 s each, 2 min 57 s for this module with
    --run-slow (the killifish references included; 6 s without --run-slow)."""
    data = request.getfixturevalue("killifish_data") if ref.data else None
    out = quick_runs(ref.steps, data)
    diffs = regenerate.check(ref, out)
    assert not diffs, (f"{ref.study}'s quick variant no longer gives "
                       f"{ref.path.relative_to(ROOT)} (tolerance rtol {ref.rtol:g}: "
                       f"{ref.why}):\n  " + "\n  ".join(diffs[:30])
                       + "\nIf the change is meant: python studies/regenerate.py --quick "
                         "--update, and regenerate the study's full outputs")


#: Runs the stability study's quick variant with K_P 0.1 % larger than the model says.
CHANGED_MODEL = """
import runpy, sys
import vertexpulse.physics.energy as energy
init = energy.VertexEnergy.__init__
def changed(self, tissue, K_A=1.0, K_P=1.0, J=0.0, kernels=None):
    init(self, tissue, K_A, K_P * 1.001, J, kernels)
energy.VertexEnergy.__init__ = changed
sys.argv = ["studies/stability/run.py", "--quick", "--out", sys.argv[1]]
runpy.run_path("studies/stability/run.py", run_name="__main__")
"""


@pytest.mark.slow
def test_a_change_of_the_model_fails_the_check(tmp_path):
    """The check failing on purpose, on a real change of behaviour: the stability study's quick
    variant (~3 s) run with every K_P 0.1 % larger differs from its reference, and the check
    names the variables (the Hessian's largest eigenvalue, Euler's limits, CVODE's counters)."""
    ref = _reference("results_quick.nc")
    res = subprocess.run([sys.executable, "-c", CHANGED_MODEL, str(tmp_path / "stability")],
                         cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    diffs = regenerate.check(ref, tmp_path)
    changed = {d.split(":")[0] for d in diffs}
    assert {"variable lambda_max_initial", "variable dt_predicted"} <= changed, diffs
    # and the same run without the change reproduces the reference
    regenerate.run_step(ref.steps[0], tmp_path / "plain", None)
    assert regenerate.check(ref, tmp_path / "plain") == []


# ------------------------------------------------------------------------- the provenance
def test_provenance_says_what_made_it():
    from vertexpulse import __version__
    from vertexpulse._meta import provenance, provenance_attrs
    from vertexpulse.solve import SolverOptions, T1Options

    prov = provenance("python studies/x/run.py --quick", t1=T1Options(threshold=0.02,
                                                                       new_length=0.03),
                      solver=SolverOptions(method="cvode-bdf", rtol=1e-8), seed=3)
    assert prov["version"] == __version__ and prov["package"] == "vertexpulse"
    assert prov["command"] == "python studies/x/run.py --quick"
    assert prov["t1"] == {"enabled": True, "threshold": 0.02, "new_length": 0.03,
                          "max_flip_flops": 5}
    assert prov["solver"]["method"] == "cvode-bdf" and prov["solver"]["rtol"] == 1e-8
    assert prov["seed"] == 3 and prov["date"].endswith("Z")
    # from this checkout: git's HEAD and the dirty flag
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    if head:
        assert prov["commit"] == head and isinstance(prov["dirty"], bool)
    attrs = provenance_attrs(prov)
    assert all(k.startswith("provenance_") and isinstance(v, str) for k, v in attrs.items())
    assert json.loads(attrs["provenance_t1"])["threshold"] == 0.02
    assert attrs["provenance_dirty"] in ("true", "false", "unknown")
    json.dumps(prov)                                    # JSON-able as it is


def test_provenance_outside_a_checkout_says_unknown(monkeypatch):
    from vertexpulse import _meta

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")
    monkeypatch.setattr(_meta.subprocess, "run", no_git)
    _meta._checkout.cache_clear()
    try:
        prov = _meta.provenance("x")
    finally:
        _meta._checkout.cache_clear()
    assert prov["commit"] == prov["dirty"] == prov["modified"] == "unknown"
    assert prov["version"] == _meta.__version__


def test_each_artefact_kind_round_trips_its_provenance(tmp_path):
    import xarray as xr
    from matplotlib.figure import Figure

    prov = artefacts.provenance("python studies/x/run.py", t1=artefacts.T1_NONE, solver="none")
    nc = tmp_path / "a.nc"
    artefacts.stamp(xr.Dataset({"x": ("i", [1.0, 2.0])}), prov).to_netcdf(nc)
    png = tmp_path / "a.png"
    fig = Figure(figsize=(1, 1))
    fig.subplots().plot([0, 1])
    fig.savefig(png, metadata=artefacts.png_metadata(prov))
    md = tmp_path / "a.md"
    md.write_text(artefacts.with_footer("| a |\n|---|\n| 1 |", prov))
    js = tmp_path / "a.json"
    js.write_text(json.dumps(artefacts.with_provenance({"x": 1}, prov)))
    for p in (nc, png, md, js):
        got = artefacts.read_provenance(p)
        assert got["command"] == prov["command"] and got["t1"] == prov["t1"], p
    assert "_Generated: made by `python studies/x/run.py`" in md.read_text()
    # a PNG stamped after the fact keeps its pixels
    plain = tmp_path / "b.png"
    fig.savefig(plain)
    from PIL import Image
    before = np.asarray(Image.open(plain))
    artefacts.stamp_png(plain, prov)
    assert artefacts.read_provenance(plain)["command"] == prov["command"]
    np.testing.assert_array_equal(np.asarray(Image.open(plain)), before)


def test_a_readme_block_is_replaced_between_its_markers(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- generated: t -->\n| old |\n<!-- end generated: t -->\nend\n")
    assert artefacts.write_block(readme, "t", "| new |", source="s.py from r.nc")
    text = readme.read_text()
    assert "| old |" not in text and "| new |" in text and text.endswith("end\n")
    assert "<!-- generated: t (by s.py from r.nc;" in text
    assert artefacts.read_block(readme, "t") == "| new |"
    assert not artefacts.write_block(readme, "other", "x", source="s.py")   # no such block


#: Generated README blocks: (README, block, script, its function, artefact, reader).
BLOCKS = [("stability", ("measured",), "plot.py", "readme_table", "results.nc"),
          ("sphere", ("numbers", "cheapest", "gamma"), "plot.py", "readme_blocks", "results.nc"),
          ("t1", ("rtol", "dt", "sensitivity", "cost"), "run.py", "readme_blocks", "results.nc"),
          ("t1", ("killifish-rtol", "killifish-dt", "killifish-sensitivity", "killifish-cost"),
           "killifish.py", "readme_blocks", "results_killifish.json"),
          ("t1", ("patch",), "patch.py", "table", "results_patch.nc"),
          ("own_movie", ("tables",), "run.py", "tables", "results.json"),
          ("pulse_detection", ("summary", "pulses", "thresholds"), "run.py", "readme_blocks",
           "results.json")]


@pytest.mark.parametrize("study, names, script, function, source", BLOCKS,
                         ids=[f"{b[0]}/{b[2]}:{b[1][0]}" for b in BLOCKS])
def test_the_generated_readme_tables_are_those_of_the_committed_artefacts(
        study, names, script, function, source):
    """Nobody typed them: each block is what the script writes from the committed artefact."""
    import xarray as xr

    sys.path.insert(0, str(STUDIES / study))         # t1/killifish.py imports t1/run.py
    try:
        mod = artefacts.load_script(STUDIES / study / script, f"blocks_{study}_{script[:-3]}")
    finally:
        sys.path.remove(str(STUDIES / study))
    path = STUDIES / study / source
    if path.suffix == ".json":
        made = getattr(mod, function)(json.loads(path.read_text()))
    else:
        with xr.open_dataset(path) as ds:
            made = getattr(mod, function)(ds.load())
    if isinstance(made, str):
        made = {names[0]: made}
    for name in names:
        assert artefacts.read_block(STUDIES / study / "README.md", name) == \
            made[name].strip("\n"), f"{study}/README.md block {name}: rerun {script}"
