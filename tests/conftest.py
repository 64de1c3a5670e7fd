"""Test configuration: the ``slow`` marker, the killifish data lookup, and the shared 48-cell run.

Slow tests
----------
Tests marked ``slow`` are skipped unless ``--run-slow`` is given.

The killifish data
------------------
Tests that need the tracked killifish tissue (paper Sec. V) take the ``killifish_data`` fixture,
the folder holding ``pos0``, ``pulsoPer.txt``, ``APinicial_m_3.txt``, ... . It is looked up once,
by :func:`killifish_lookup`, in this order:

1. the environment variable ``VERTEXPULSE_KILLIFISH_DATA``, if set: a non-empty value is the
   folder (``~`` expanded; relative to the current directory), and the run stops with a usage
   error at start if that folder does not exist; an empty value means "no data" (the data tests
   are skipped, as if the data were absent);
2. else ``../shared/data/killifish`` beside the repository root, the root being the folder that
   holds ``pyproject.toml`` (for a checkout ``/work/main`` that is ``/work/shared/data/killifish``;
   CI clones the repository next to a copy of ``shared/``).

If neither gives a folder, every test that takes ``killifish_data`` is skipped with a reason that
names the place looked at, and the end of the run says, in a banner, how many tests were skipped
for that reason and how to point the lookup at the data. Tests that take the fixture, directly or
through another fixture, carry the ``data`` marker (added here if the test does not say it), so
``-m data`` runs exactly them and ``-m "not data"`` leaves them out.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

#: Property-based tests (tests/test_properties.py) draw the same examples on every default run
#: and in CI, so a landing is never blocked by a newly drawn one; ``--hypothesis-profile=explore``
#: draws fresh, more examples (keep what it finds as a fixed test).
settings.register_profile("fixed", derandomize=True, max_examples=50)
settings.register_profile("explore", derandomize=False, max_examples=500)
settings.load_profile("fixed")

#: environment variable naming the killifish data folder ("" = no data)
DATA_ENV = "VERTEXPULSE_KILLIFISH_DATA"
#: the data folder, relative to the folder that holds the repository root
DEFAULT_RELATIVE = Path("shared") / "data" / "killifish"
#: start of the skip reason of every test skipped because the data are absent
SKIP_PREFIX = "killifish data absent"

#: where the lookup's result (folder or None, what was looked at) is kept on the config
LOOKUP = pytest.StashKey[tuple]()

#: target cell of the shared 48-cell run
RUN48_TARGET = 20


def repository_root(start: Path = Path(__file__)) -> Path:
    """The nearest folder at or above ``start`` that holds ``pyproject.toml``.

    Raises
    ------
    FileNotFoundError
        If there is none (the tests are not inside a checkout).
    """
    for folder in [start.resolve(), *start.resolve().parents]:
        if (folder / "pyproject.toml").is_file():
            return folder
    raise FileNotFoundError(f"no pyproject.toml at or above {start}")


def killifish_lookup(environ=os.environ, root: Path | None = None) -> tuple[Path | None, str]:
    """Find the killifish data folder (rules in the module docstring).

    Parameters
    ----------
    environ : mapping of str to str
        Where ``VERTEXPULSE_KILLIFISH_DATA`` is read (default ``os.environ``).
    root : Path, optional
        The repository root (default :func:`repository_root`); the default folder is
        ``root.parent / "shared" / "data" / "killifish"``.

    Returns
    -------
    folder : Path or None
        The data folder, or None when the data are absent.
    where : str
        What was looked at, for messages.

    Raises
    ------
    pytest.UsageError
        ``VERTEXPULSE_KILLIFISH_DATA`` is set to a folder that does not exist.
    """
    value = environ.get(DATA_ENV)
    if value is not None:
        if value == "":
            return None, f"{DATA_ENV} is set to '', which means no data"
        folder = Path(value).expanduser().resolve()
        if not folder.is_dir():
            raise pytest.UsageError(f"{DATA_ENV}={value!r}: no such folder ({folder}); point it at "
                                    f"the killifish data folder, or set it to '' to skip the "
                                    f"data tests")
        return folder, f"{DATA_ENV}={value}"
    folder = (root if root is not None else repository_root()).parent / DEFAULT_RELATIVE
    return (folder if folder.is_dir() else None), f"{DATA_ENV} unset, default folder {folder}"


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run tests marked slow")


#: Warms numba's disk cache (:func:`_warm_numba_cache`): one part per process, the two parts of
#: about equal cold compile time here (trust-exact alone 14 s; the eleven force, Hessian, DAE and
#: geometry kernels and the hard-disk moves 17 s).
_WARM_PARTS = (
    "from vertexpulse.paper import trust_exact; trust_exact.compiled()",
    "from vertexpulse.physics import kernels; [kernels.compiled(n) for n in kernels.SIGNATURES]; "
    "from vertexpulse.tissue import voronoi; voronoi._compiled()",
)


def _warm_numba_cache() -> None:
    """Compile (or load) every kernel once, before the test workers start, in two processes at
    once. In a fresh clone (``.ci/run``) the cache is empty, and both xdist workers and the
    command-line subprocesses of the tests compiled the same kernels, each until the first
    cache was written: ~50 s of the run's wall time on the 2-core machine, against 26 s here.
    With a warm cache each process only loads (~2 s, side by side). Failures are left to the
    tests (numba missing: the kernels' own tests say so)."""
    import importlib.util
    import subprocess
    import sys
    if importlib.util.find_spec("numba") is None:
        return
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL) for code in _WARM_PARTS]
    for proc in procs:
        try:
            proc.wait(timeout=300)
        except subprocess.TimeoutExpired:
            proc.kill()


def pytest_configure(config):
    # the lookup runs once, at start: a wrong VERTEXPULSE_KILLIFISH_DATA stops the run here
    config.stash[LOOKUP] = killifish_lookup()
    if not hasattr(config, "workerinput"):          # the controller, before any worker starts
        _warm_numba_cache()


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "killifish_data" in getattr(item, "fixturenames", ()) and \
                item.get_closest_marker("data") is None:
            item.add_marker(pytest.mark.data)
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow: use --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="module", params=["numba", "numpy"])
def each_kernels(request):
    """Run a module's tests twice: on the compiled kernels (the default) and on the numpy
    reference path (``VERTEXPULSE_KERNELS``, restored after the module). For the oracle modules
    (finite differences, closed forms, the independent implementation, the golden run), so that
    the numpy path stays checked against them now that it is not the default."""
    old = os.environ.get("VERTEXPULSE_KERNELS")
    os.environ["VERTEXPULSE_KERNELS"] = request.param
    yield request.param
    if old is None:
        del os.environ["VERTEXPULSE_KERNELS"]
    else:
        os.environ["VERTEXPULSE_KERNELS"] = old


@pytest.fixture(scope="module")
def compiled_kernels():
    """Run a module's models on the compiled kernels (``VERTEXPULSE_KERNELS=numba``, restored
    after the module) even in a run that sets ``VERTEXPULSE_KERNELS=numpy``. For the fit modules, whose replays on small spherical caps spend half
    their time in the numpy sphere path's per-call overhead: the twin fit 30 s -> 17 s. The
    kernels equal the numpy path to round-off (``test_kernels.py``), which moves a fit's path by
    a few evaluations, not its optimum."""
    old = os.environ.get("VERTEXPULSE_KERNELS")
    os.environ["VERTEXPULSE_KERNELS"] = "numba"
    yield
    if old is None:
        del os.environ["VERTEXPULSE_KERNELS"]
    else:
        os.environ["VERTEXPULSE_KERNELS"] = old


@pytest.fixture(scope="session")
def killifish_data(pytestconfig) -> Path:
    """The killifish data folder (module docstring); skips the test when the data are absent."""
    folder, where = pytestconfig.stash[LOOKUP]
    if folder is None:
        pytest.skip(f"{SKIP_PREFIX} ({where}; set {DATA_ENV} to the data folder)")
    return folder


def _skipped_for_data(terminalreporter) -> int:
    n = 0
    for rep in terminalreporter.stats.get("skipped", []):
        longrepr = getattr(rep, "longrepr", None)
        if isinstance(longrepr, tuple) and len(longrepr) == 3 and \
                SKIP_PREFIX in str(longrepr[2]):
            n += 1
    return n


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    n = _skipped_for_data(terminalreporter)
    if not n:
        return
    _, where = config.stash[LOOKUP]
    terminalreporter.write_sep("!", f"{n} test(s) SKIPPED: killifish data absent", red=True,
                               bold=True)
    terminalreporter.write_line(f"lookup: {where}")
    terminalreporter.write_line(f"to run them: {DATA_ENV}=/path/to/killifish (the folder with "
                                f"pos0, pulsoPer.txt, ...), or put the data at ../"
                                f"{DEFAULT_RELATIVE} beside the repository root")


@pytest.fixture(scope="session")
def run48():
    """A 48-cell periodic run as a dataset: relaxation to t = 5, perimeter contraction
    (alpha_P = 0.5) of cell 20 to t = 10, outputs every 0.1 (CVODE BDF, rtol = atol = 1e-8)."""
    import numpy as np

    from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
    from vertexpulse.tissue import regular_tissue

    t = regular_tissue(6, 8, seed=1)
    m = VertexModel(t, VertexEnergy(t, 1.0, 0.5, 0.1),
                    Protocol(t_final=10, t_relax=5, target_cells=(RUN48_TARGET,), alpha_P=0.5))
    opt = SolverOptions(method="cvode-bdf", rtol=1e-8, atol=1e-8)
    ds = integrate(m, opt, np.linspace(0, 10, 101)).to_xarray()
    ds.attrs.update(t_relax=5.0, t_final=10.0)
    return ds
