"""The artefacts of studies, shared by the scripts of ``studies/``: the provenance of every artefact, README tables generated from
the artefacts, and the comparison of a rerun quick variant with its committed reference.

A study script imports it by its public name::

    from vertexpulse.io import artefacts

Provenance (``vertexpulse.provenance``: package version, git commit and dirty flag, UTC
date, Python / numpy / scikit-sundae / SUNDIALS versions, the command line, the T1 and solver
settings) goes

- into a netCDF file as ``provenance_*`` global attributes (:func:`stamp`),
- into a PNG as the text chunk ``provenance`` (JSON; :func:`png_metadata` for ``savefig``),
- into a markdown table as a last line, visible, plus an HTML comment holding the JSON
  (:func:`md_footer`),
- into a JSON file as the key ``provenance`` (:func:`with_provenance`).

:func:`read_provenance` reads it back from any of the four. :func:`write_block` replaces a
README block between ``<!-- generated: NAME ... -->`` and ``<!-- end generated: NAME -->``;
:func:`compare` lists the differences between a committed reference (netCDF or JSON) and a rerun.
"""

from __future__ import annotations

import json
import math
import re
import struct
import zlib
from pathlib import Path

import numpy as np

# the one provenance implementation (any layer may record it); its artefact formats live here
from .._meta import PROVENANCE_PREFIX, provenance as _provenance, provenance_attrs

__all__ = ["provenance", "derived", "stamp", "png_metadata", "md_footer", "with_footer",
           "with_provenance", "read_provenance", "png_text", "stamp_png", "add_png_text",
           "write_block", "read_block", "compare", "load_script", "project_root", "T1_NONE",
           "PNG_KEY", "MD_MARK", "TIMING"]

#: The PNG text chunk that holds the provenance JSON.
PNG_KEY = "provenance"
#: Start of the markdown comment that holds the provenance JSON.
MD_MARK = "<!-- provenance: "
#: What a study without swappable edges records as its T1 settings.
T1_NONE = "not applicable: no edge can swap (an isolated cell has no three-fold vertex)"
#: Names (variables, attributes, JSON keys) that hold timings or machine facts: never compared.
TIMING = re.compile(r"(^|_)(wall|cpu|walls|seconds|jobs|workers|date)($|_)|_s$",
                    re.IGNORECASE)


def project_root(path) -> Path | None:
    """The nearest folder above ``path`` (a file or folder) that holds a ``pyproject.toml``: the
    repository root for a study script; None outside a project."""
    path = Path(path).resolve()
    for folder in (path, *path.parents):
        if (folder / "pyproject.toml").is_file():
            return folder
    return None


def load_script(path, name: str):
    """Import a study script as module ``name`` (two studies' ``run.py`` would clash as
    ``run``)."""
    import importlib.util
    import sys
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module          # before running it: its dataclasses look it up there
    spec.loader.exec_module(module)
    return module


# --------------------------------------------------------------------------------- provenance
def provenance(command: str | None = None, *, t1, solver, **settings) -> dict:
    """:func:`vertexpulse.provenance` with the T1 and solver settings made compulsory:
    every study says what it used (a T1Options / SolverOptions, a dict, or a sentence saying
    where they vary or why there are none). The command defaults to ``sys.argv`` with the script
    relative to the repository root."""
    if command is None:
        import sys
        argv = list(sys.argv)
        script = Path(argv[0]).resolve() if argv else None
        root = project_root(script) if script is not None else None
        if script is not None and script.suffix == ".py":
            try:
                argv[0] = str(script.relative_to(root)) if root else argv[0]
            except ValueError:
                pass
            import shlex
            command = shlex.join(["python", *argv])
    return _provenance(command, t1=t1, solver=solver, **settings)


def derived(*sources, t1=None, solver=None, **settings) -> dict:
    """The provenance of an artefact made from other artefacts (a figure or table drawn from a
    dataset): this command, and each source's own provenance under ``sources``; the T1 and
    solver settings are the first source's unless given."""
    made = {}
    for src in sources:
        src = Path(src)
        try:
            made[src.name] = read_provenance(src)
        except (OSError, ValueError):
            made[src.name] = None
    first = next((m for m in made.values() if m), {})
    return provenance(t1=t1 if t1 is not None else first.get("t1", "as in the sources"),
                      solver=solver if solver is not None else first.get(
                          "solver", "as in the sources"), sources=made, **settings)


def stamp(ds, prov: dict):
    """Write ``prov`` into ``ds.attrs`` as ``provenance_*`` attributes; returns ``ds``."""
    for key in [k for k in ds.attrs if k.startswith(PROVENANCE_PREFIX)]:
        del ds.attrs[key]
    ds.attrs.update(provenance_attrs(prov))
    return ds


def png_metadata(prov: dict) -> dict:
    """``savefig(..., metadata=png_metadata(prov))``: the provenance JSON as a PNG text chunk."""
    return {PNG_KEY: json.dumps(prov, sort_keys=True)}


def _short(prov: dict) -> str:
    commit = str(prov.get("commit", "unknown"))
    dirty = prov.get("dirty")
    state = commit[:10] + (" + uncommitted changes" if dirty is True else "")
    t1 = prov.get("t1")
    if isinstance(t1, dict):
        t1_text = ("T1s on (l_T1 {threshold:g}, l_new {new_length:g} x the mean initial edge)"
                   .format(**t1) if t1.get("enabled") else "T1s off")
    else:
        t1_text = f"T1: {t1}"
    return (f"made by `{prov.get('command', '?')}` with vertexpulse {prov.get('version', '?')} "
            f"(commit {state}) on {prov.get('date', '?')}; {t1_text}")


def md_footer(prov: dict) -> str:
    """Two lines for the end of a generated markdown file: what made it, and the same as JSON
    in an HTML comment (:func:`read_provenance`)."""
    return f"\n_Generated: {_short(prov)}._\n{MD_MARK}{json.dumps(prov, sort_keys=True)} -->\n"


def with_footer(text: str, prov: dict) -> str:
    """``text`` (a generated markdown file) with :func:`md_footer` appended."""
    return text.rstrip("\n") + "\n" + md_footer(prov)


def with_provenance(obj: dict, prov: dict) -> dict:
    """A JSON result with the key ``provenance`` (set last)."""
    out = {k: v for k, v in obj.items() if k != PNG_KEY}
    out["provenance"] = prov
    return out


def read_provenance(path) -> dict | None:
    """The provenance recorded in a netCDF, PNG, markdown or JSON artefact, or None."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".nc":
        import netCDF4
        with netCDF4.Dataset(path) as nc:
            attrs = {k: nc.getncattr(k) for k in nc.ncattrs() if k.startswith(PROVENANCE_PREFIX)}
        return {k[len(PROVENANCE_PREFIX):]: v for k, v in attrs.items()} or None
    if suffix == ".png":
        text = png_text(path)
        return json.loads(text[PNG_KEY]) if PNG_KEY in text else None
    if suffix == ".md":
        found = None
        for line in path.read_text(encoding="utf-8").splitlines():
            if line.startswith(MD_MARK) and line.rstrip().endswith("-->"):
                found = json.loads(line[len(MD_MARK):].rstrip()[:-3])
        return found
    if suffix == ".json":
        data = json.loads(path.read_text(encoding="utf-8"))
        return data.get("provenance") if isinstance(data, dict) else None
    raise ValueError(f"{path}: no provenance reader for {suffix!r} files")


def _png_chunks(data: bytes):
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos = 8
    while pos + 8 <= len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        yield data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        pos += 12 + n


def png_text(path) -> dict[str, str]:
    """The text chunks (tEXt, iTXt, zTXt) of a PNG, read without decoding the pixels."""
    out = {}
    for kind, body in _png_chunks(Path(path).read_bytes()):
        if kind == b"tEXt":
            k, _, v = body.partition(b"\0")
            out[k.decode("latin-1")] = v.decode("latin-1")
        elif kind == b"zTXt":
            k, _, v = body.partition(b"\0")
            out[k.decode("latin-1")] = zlib.decompress(v[1:]).decode("latin-1")
        elif kind == b"iTXt":
            k, _, rest = body.partition(b"\0")
            flag, rest = rest[0], rest[2:]
            _, _, rest = rest.partition(b"\0")          # language tag
            _, _, v = rest.partition(b"\0")             # translated keyword
            out[k.decode("latin-1")] = (zlib.decompress(v) if flag else v).decode("utf-8")
    return out


def stamp_png(path, prov: dict) -> None:
    """Record ``prov`` in a PNG written by code that takes no ``metadata`` (a library figure
    function), in place."""
    add_png_text(path, PNG_KEY, json.dumps(prov, sort_keys=True))


def add_png_text(path, key: str, value: str) -> None:
    """Add (or replace) a tEXt/iTXt chunk of a PNG in place, pixels untouched: for artefacts
    that are stamped after the fact (``retrofit.py``)."""
    data = Path(path).read_bytes()
    sig = data[:8]
    chunks = list(_png_chunks(data))
    keyb = key.encode("latin-1")
    chunks = [(k, b) for k, b in chunks
              if not (k in (b"tEXt", b"iTXt", b"zTXt") and b.split(b"\0", 1)[0] == keyb)]
    # iTXt: keyword, 0, compression flag 0, method 0, language "", 0, translated "", 0, UTF-8
    body = keyb + b"\0\0\0" + b"\0" + b"\0" + value.encode("utf-8")
    # before the image data, where readers find it without decoding the pixels
    first = next(i for i, (k, _) in enumerate(chunks) if k in (b"IDAT", b"IEND"))
    chunks.insert(first, (b"iTXt", body))
    out = [sig]
    for k, b in chunks:
        out.append(struct.pack(">I", len(b)) + k + b
                   + struct.pack(">I", zlib.crc32(k + b) & 0xFFFFFFFF))
    Path(path).write_bytes(b"".join(out))


# ------------------------------------------------------------------------------ README blocks
def _markers(name: str):
    start = re.compile(r"<!-- generated: " + re.escape(name) + r"\b[^>]*-->")
    end = f"<!-- end generated: {name} -->"
    return start, end


def write_block(readme, name: str, text: str, *, source: str) -> bool:
    """Replace the README block ``name`` with ``text``.

    The block is everything between a line ``<!-- generated: NAME (...) -->`` and the line
    ``<!-- end generated: NAME -->``; the start line is rewritten to name ``source`` (the
    script and artefact that wrote it). Returns False (and changes nothing) when the README has
    no such block.
    """
    readme = Path(readme)
    content = readme.read_text(encoding="utf-8")
    start, end = _markers(name)
    m = start.search(content)
    j = content.find(end, m.end()) if m else -1
    if m is None or j < 0:
        return False
    head = (f"<!-- generated: {name} (by {source}; do not edit by hand: rerun it) -->")
    new = content[:m.start()] + head + "\n" + text.strip("\n") + "\n" + content[j:]
    if new != content:
        readme.write_text(new, encoding="utf-8")
    return True


def read_block(readme, name: str) -> str | None:
    """The text of the README block ``name`` (see :func:`write_block`), or None."""
    content = Path(readme).read_text(encoding="utf-8")
    start, end = _markers(name)
    m = start.search(content)
    j = content.find(end, m.end()) if m else -1
    return None if m is None or j < 0 else content[m.end():j].strip("\n")


# ---------------------------------------------------------------------------------- compare
def _ignored(name: str, ignore) -> bool:
    return (name.startswith(PROVENANCE_PREFIX) or bool(TIMING.search(name))
            or any(re.fullmatch(p, name) for p in ignore))


def _close(a, b, rtol, atol) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype.kind in "biuf" and b.dtype.kind in "biuf":
        if a.dtype.kind == "b" or b.dtype.kind == "b":
            return bool(np.array_equal(a, b))
        return bool(np.allclose(a.astype(float), b.astype(float), rtol=rtol, atol=atol,
                                equal_nan=True))
    if a.dtype.kind == "M" or b.dtype.kind == "M":
        return bool(np.array_equal(a, b))
    return bool(np.array_equal(a.astype(str), b.astype(str)))


def _worst(a, b) -> str:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return f"shape {a.shape} != {b.shape}"
    if a.dtype.kind in "iuf" and b.dtype.kind in "iuf":
        scalar = a.ndim == 0
        a, b = np.atleast_1d(a.astype(float)), np.atleast_1d(b.astype(float))
        nan = np.isnan(a) != np.isnan(b)
        if nan.any():
            return f"NaN at {int(nan.sum())} places where the other is finite"
        d = np.abs(a - b)
        d = np.where(np.isnan(d), 0.0, d)
        k = np.unravel_index(int(np.argmax(d)), d.shape)
        where = "" if scalar else f" at {tuple(int(i) for i in k)}"
        return (f"max |diff| {float(d[k]):.3g}{where}: "
                f"{float(a[k]):.10g} (reference) vs {float(b[k]):.10g}")
    a, b = a.astype(str), b.astype(str)
    k = np.flatnonzero(a.ravel() != b.ravel())
    i = int(k[0]) if k.size else 0
    x, y = str(a.ravel()[i]), str(b.ravel()[i])
    if "\n" in x or "\n" in y:                     # a long text: its first differing line
        lx, ly = x.splitlines(), y.splitlines()
        n = next((j for j, (p, q) in enumerate(zip(lx, ly)) if p != q), min(len(lx), len(ly)))
        x = lx[n] if n < len(lx) else "(end)"
        y = ly[n] if n < len(ly) else "(end)"
        return f"text differs from line {n + 1}: {x!r} (reference) vs {y!r}"
    return f"{k.size} text values differ, first {x!r} (reference) vs {y!r}"


def _compare_nc(ref_path, new_path, rtol, atol, ignore) -> list[str]:
    import xarray as xr
    diffs = []
    with xr.open_dataset(ref_path) as r, xr.open_dataset(new_path) as n:
        rv = {k for k in [*r.variables] if not _ignored(k, ignore)}
        nv = {k for k in [*n.variables] if not _ignored(k, ignore)}
        for k in sorted(rv - nv):
            diffs.append(f"variable {k}: in the reference only")
        for k in sorted(nv - rv):
            diffs.append(f"variable {k}: in the rerun only")
        for k in sorted(rv & nv):
            a, b = r[k], n[k]
            if a.dims != b.dims:
                diffs.append(f"variable {k}: dims {a.dims} != {b.dims}")
            elif not _close(a.values, b.values, rtol, atol):
                diffs.append(f"variable {k}: {_worst(a.values, b.values)}")
        ra = {k: v for k, v in r.attrs.items() if not _ignored(k, ignore)}
        na = {k: v for k, v in n.attrs.items() if not _ignored(k, ignore)}
        for k in sorted(set(ra) | set(na)):
            if k not in na or k not in ra:
                diffs.append(f"attribute {k}: in the {'reference' if k in ra else 'rerun'} only")
            elif not _close(ra[k], na[k], rtol, atol):
                diffs.append(f"attribute {k}: {_worst(ra[k], na[k])}")
    return diffs


def _compare_json(a, b, rtol, atol, ignore, where="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        diffs = []
        for k in sorted(set(a) | set(b), key=str):
            if _ignored(str(k), ignore) or k == "provenance":
                continue
            if k not in b or k not in a:
                diffs.append(f"{where}/{k}: in the {'reference' if k in a else 'rerun'} only")
            else:
                diffs += _compare_json(a[k], b[k], rtol, atol, ignore, f"{where}/{k}")
        return diffs
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items (reference) vs {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b))
                for d in _compare_json(x, y, rtol, atol, ignore, f"{where}[{i}]")]
    num = (int, float)
    if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        if (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=rtol, abs_tol=atol):
            return []
        return [f"{where}: {a!r} (reference) vs {b!r}"]
    return [] if a == b else [f"{where}: {a!r} (reference) vs {b!r}"]


def compare(reference, rerun, *, rtol: float = 1e-6, atol: float = 0.0,
            ignore=()) -> list[str]:
    """Differences between a committed reference and a rerun (netCDF or JSON), one line each.

    Every variable, coordinate and global attribute (netCDF) or value (JSON) is compared:
    numbers to ``|a - b| <= atol + rtol |b|`` (NaN equals NaN), text and booleans exactly,
    shapes and dims exactly. Left out: the provenance (``provenance_*``, the JSON key
    ``provenance``), timings and machine facts (names matching :data:`TIMING`: wall, cpu,
    seconds, date, jobs, workers) and the names matching a regular expression of ``ignore``.
    An empty list means the rerun reproduces the reference.
    """
    reference, rerun = Path(reference), Path(rerun)
    if reference.suffix == ".nc":
        return _compare_nc(reference, rerun, rtol, atol, ignore)
    if reference.suffix == ".json":
        return _compare_json(json.loads(reference.read_text()), json.loads(rerun.read_text()),
                             rtol, atol, ignore)
    raise ValueError(f"{reference}: compare reads .nc and .json files")
