"""The end-of-run banner of tests/conftest.py (issue 24): when tests are skipped because the
killifish data are absent, the summary says how many and how to point the lookup at the data,
with one process (``-n 0``) and under pytest-xdist (``-n 2``, the default run's ``-n auto``)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import conftest
from conftest import DATA_ENV, DEFAULT_RELATIVE, LOOKUP, SKIP_PREFIX


class _Reporter:
    """What pytest_terminal_summary uses of a TerminalReporter: ``stats``, ``write_sep`` and
    ``write_line``; the lines written are kept."""

    def __init__(self, skipped):
        self.stats = {"skipped": skipped, "passed": [object()]}
        self.lines: list[str] = []

    def write_sep(self, sep, title, **markup):
        self.lines.append(f"{sep * 3} {title} {sep * 3}")

    def write_line(self, line, **markup):
        self.lines.append(line)


class _Config:
    def __init__(self, lookup):
        self.stash = {LOOKUP: lookup}


def _skip(reason: str, nodeid: str = "tests/test_x.py::test_a"):
    return pytest.TestReport(nodeid, ("tests/test_x.py", 3, "test_a"), {}, "skipped",
                             ("tests/test_x.py", 4, f"Skipped: {reason}"), "setup")


def test_banner_counts_only_the_data_skips_and_says_how_to_point_at_the_data():
    where = f"{DATA_ENV} is set to '', which means no data"
    reps = [_skip(f"{SKIP_PREFIX} ({where}; set {DATA_ENV} to the data folder)", f"t::d{i}")
            for i in range(3)] + [_skip("slow: use --run-slow", "t::slow")]
    rep = _Reporter(reps)
    assert conftest._skipped_for_data(rep) == 3
    conftest.pytest_terminal_summary(rep, 0, _Config((None, where)))
    text = "\n".join(rep.lines)
    assert "3 test(s) SKIPPED: killifish data absent" in text
    assert f"lookup: {where}" in text
    assert f"{DATA_ENV}=/path/to/killifish" in text and str(DEFAULT_RELATIVE) in text


def test_no_banner_without_data_skips():
    rep = _Reporter([_skip("slow: use --run-slow")])
    conftest.pytest_terminal_summary(rep, 0, _Config((None, "x")))
    assert rep.lines == []


@pytest.mark.parametrize("workers", ["0", pytest.param("2", marks=pytest.mark.slow)])
def test_banner_appears_in_a_real_run(tmp_path, workers):
    """A copy of this conftest with one test that needs the data and one that does not, run
    with VERTEXPULSE_KILLIFISH_DATA='' in one process (1.5 s) and on two xdist workers (5 s,
    so ``slow``): the banner (in the controller's summary) counts the one skip."""
    if workers != "0":
        pytest.importorskip("xdist")
    shutil.copy(Path(conftest.__file__), tmp_path / "conftest.py")
    (tmp_path / "pyproject.toml").write_text(
        '[tool.pytest.ini_options]\naddopts = ["--strict-markers"]\n'
        'markers = ["slow: slow", "data: needs the killifish data"]\n')
    (tmp_path / "test_data_needed.py").write_text(
        "def test_needs(killifish_data):\n    pass\n\n\ndef test_free():\n    pass\n")
    env = {**os.environ, DATA_ENV: ""}
    env.pop("PYTEST_ADDOPTS", None)
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "-n", workers, "-p", "no:randomly", str(tmp_path)],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 test(s) SKIPPED: killifish data absent" in out.stdout, out.stdout
    assert f"to run them: {DATA_ENV}=/path/to/killifish" in out.stdout
    assert "1 passed, 1 skipped" in out.stdout
