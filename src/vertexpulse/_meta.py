"""The package's version and the provenance of what it makes, in a module of its own so that any
layer can record them.

:func:`provenance` says what made an artefact (a dataset, a figure, a table): the package version
and, when run from a git checkout of this repository, its commit and whether the working tree
differed from it; the UTC date; the Python, numpy, scikit-sundae and SUNDIALS versions; the command
line; and whatever settings the caller names (the T1 and solver settings of a study).
:func:`provenance_attrs` flattens it into ``provenance_*`` string attributes (netCDF global
attributes, PNG text chunks).
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import json
import os
import platform
import shlex
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

try:
    __version__ = version("vertexpulse")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"

__all__ = ["__version__", "provenance", "provenance_attrs", "PROVENANCE_PREFIX", "UNKNOWN"]

#: Prefix of the flattened provenance attributes (:func:`provenance_attrs`).
PROVENANCE_PREFIX = "provenance_"
#: The value of a field that could not be found out (no git, not a checkout, ...).
UNKNOWN = "unknown"
#: Changed paths listed in ``modified`` at most (the count is always given).
_MAX_MODIFIED = 30


def _git(root: Path, *args: str) -> str:
    res = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                         timeout=20, check=True)
    return res.stdout


@functools.lru_cache(maxsize=1)
def _checkout() -> dict:
    """Commit, dirty flag and changed paths of the checkout this module was imported from.

    ``"unknown"`` for all three when git is missing or fails, or when this file is not the
    ``src/vertexpulse/_meta.py`` of the repository git finds (an installed copy inside some other
    repository, e.g. a virtual environment in a checkout). Cached: one look per process.
    """
    here = Path(__file__).resolve()
    unknown = {"commit": UNKNOWN, "dirty": UNKNOWN, "modified": UNKNOWN}
    try:
        top = Path(_git(here.parent, "rev-parse", "--show-toplevel").strip())
        if (top / "src" / "vertexpulse" / "_meta.py").resolve() != here:
            return unknown
        commit = _git(top, "rev-parse", "HEAD").strip()
        # tracked changes anywhere, and files git does not ignore yet (a new module counts)
        status = _git(top, "status", "--porcelain", "--untracked-files=all")
    except (OSError, subprocess.SubprocessError, ValueError):
        return unknown
    paths = sorted({line[3:].split(" -> ")[-1] for line in status.splitlines() if line.strip()},
                   key=lambda p: (not p.startswith("src/"), p))    # the package's own first
    shown = paths[:_MAX_MODIFIED]
    more = f" (and {len(paths) - len(shown)} more)" if len(paths) > len(shown) else ""
    return {"commit": commit, "dirty": bool(paths),
            "modified": ", ".join(shown) + more}


def _version_of(dist: str) -> str:
    try:
        return version(dist)
    except PackageNotFoundError:
        return UNKNOWN


def _sundials() -> str:
    try:
        import sksundae
        return str(sksundae.SUNDIALS_VERSION)
    except (ImportError, AttributeError):  # pragma: no cover - scikit-sundae is a dependency
        return UNKNOWN


def _command(argv) -> str:
    """The command line, the script path relative to the current folder when inside it."""
    argv = list(argv)
    if not argv:
        return UNKNOWN
    script = Path(argv[0])
    if script.suffix == ".py":
        try:
            shown = str(script.resolve().relative_to(Path.cwd().resolve()))
        except ValueError:
            shown = str(script)
        argv = ["python", shown, *argv[1:]]
    return shlex.join(str(a) for a in argv)


def _plain(value):
    """A JSON-able form of a setting: dataclasses as dicts, paths and the rest as text."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if hasattr(value, "item"):           # numpy scalars
        return value.item()
    return str(value)


def provenance(command: str | None = None, *, t1=None, solver=None, **settings) -> dict:
    """What made an artefact, as a plain dict (JSON-able).

    Parameters
    ----------
    command : str, optional
        The command line; default ``sys.argv`` joined (``python <script> ...`` with the script
        relative to the current folder).
    t1 : T1Options, dict or str, optional
        The T1 settings used (``enabled``, ``threshold``, ``new_length``, ...), or a sentence
        saying why there are none (an isolated hexagon has no edge to swap) or where they vary.
    solver : SolverOptions, dict or str, optional
        The solver settings used, or where they vary.
    **settings
        Anything else the artefact depends on (made JSON-able: dataclasses become dicts).

    Returns
    -------
    dict
        ``package``, ``version``, ``commit`` (git HEAD, ``"unknown"`` outside a checkout),
        ``dirty`` (the working tree differed from the commit: tracked changes, or files git does
        not ignore), ``modified`` (those paths), ``date`` (UTC, ISO 8601), ``python``, ``numpy``,
        ``scikit_sundae``, ``sundials``, ``command``, ``kernels`` (``VERTEXPULSE_KERNELS``, the
        energy's implementation wherever it is not chosen in code; ``"numba"`` when unset, the
        default, which falls back to numpy where numba cannot run),
        then ``t1``, ``solver`` and ``settings`` where given.
    """
    out = {"package": "vertexpulse", "version": __version__, **_checkout(),
           "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "python": platform.python_version(), "numpy": _version_of("numpy"),
           "scikit_sundae": _version_of("scikit-sundae"), "sundials": _sundials(),
           "command": command if command is not None else _command(sys.argv),
           # the hot path's implementation where not chosen in code (VertexEnergy(kernels=None)):
           # the compiled and numpy kernels differ in round-off, which adaptive step sequences
           # and located event times can carry to ~rtol
           "kernels": os.environ.get("VERTEXPULSE_KERNELS", "") or "numba"}
    if t1 is not None:
        out["t1"] = _plain(t1)
    if solver is not None:
        out["solver"] = _plain(solver)
    out.update({k: _plain(v) for k, v in settings.items()})
    return out


def provenance_attrs(prov: dict) -> dict[str, str]:
    """``prov`` as ``provenance_<field>`` text attributes (dicts and lists as JSON, booleans as
    ``"true"``/``"false"``), for netCDF global attributes and PNG text chunks."""
    def text(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (dict, list)):
            return json.dumps(v, sort_keys=True)
        return str(v)
    return {f"{PROVENANCE_PREFIX}{k}": text(v) for k, v in prov.items()}
