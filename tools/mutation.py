#!/usr/bin/env python
"""Mutation testing of the modules where a wrong number hurts.

A small runner of our own (mutmut 3 and cosmic-ray do not fit: mutmut rewrites every function
into a trampoline, which numba's ``@njit`` kernels cannot compile, and runs its own test
selection; cosmic-ray mutates the working tree in place, which several people edit at once).

What it does
------------
1. **Mutants, generated systematically from the AST** of every file of the modules listed in
   ``tools/mutation_config.toml`` (``[modules.NAME] files``). One mutant is one token changed:

   ========== ==========================================================================
   operator   change
   ========== ==========================================================================
   arith      ``+`` <-> ``-``, ``*`` <-> ``/``, ``//`` -> ``/``, ``%`` -> ``//``,
              ``**`` -> ``*``, ``&`` <-> ``|``, ``^`` -> ``|`` (also in ``+=`` etc.)
   compare    ``<`` <-> ``<=``, ``>`` <-> ``>=``, ``==`` <-> ``!=``, ``is`` <-> ``is not``,
              ``in`` <-> ``not in``
   number     an int ``n`` -> ``n + 1``; a float ``x`` -> ``1.01 x`` (``0.0`` -> ``1.0``);
              a complex ``xj`` -> ``1.01 xj``
   bool       ``True`` <-> ``False``
   unary      ``-x`` -> ``x``, ``not x`` -> ``x``, ``~x`` -> ``x``
   boolop     ``and`` <-> ``or``
   ========== ==========================================================================

   Not mutated: strings, docstrings, f-strings, the arguments of ``raise`` (error messages), of
   ``warnings.warn`` / logging / ``print`` calls and of ``assert`` messages, type annotations,
   decorators, ``__all__``, ``if TYPE_CHECKING:`` blocks, blocks marked ``# pragma: no cover``,
   string concatenation and ``%`` formatting. A candidate that does not change the AST is
   dropped. Each mutant has a stable id ``FILE:LINE:COL:OPERATOR:OLD->NEW`` (the position of the
   changed token), so a run is reproducible and a survivor can be looked up again.

2. **Each mutant runs in a private copy of the tree** (``src/``, ``tests/``, ``studies/`` and
   ``pyproject.toml``, copied once per worker into a temporary folder): the one file is
   mutated there, ``pytest -x -q -p no:cacheprovider -n 0`` runs the module's tests (the
   config's ``tests``, fastest first) with ``PYTHONPATH`` at the copy's ``src`` -- a pytest
   plugin of this script stops the run if ``vertexpulse`` is imported from anywhere else -- and
   the file is restored (with its time stamp). Python writes no bytecode
   (``PYTHONDONTWRITEBYTECODE``: a same-size mutant in the same second would otherwise load the
   stale ``.pyc``); numba caches in the worker's own ``NUMBA_CACHE_DIR``, and a mutant of a file
   with compiled kernels gets a fresh, throw-away cache dir, so a mutated kernel is compiled
   and never poisons any cache. The killifish data are found as in the checkout
   (``VERTEXPULSE_KILLIFISH_DATA``, else ``../shared/data/killifish``).

   Before its mutants, every module's tests run once unmutated in the copy (the baseline: they
   must pass; their time sets the timeout, ``--timeout`` or ``3 x baseline + 20 s``).

3. **Outcome**: *killed* (a test failed or the mutant broke the import), *timeout* (counted as
   killed, as mutmut does, and reported apart) or *survived*. The score of a module is
   ``(killed + timeout) / run``; the adjusted score leaves out the survivors the config's
   ``[survivors]`` table classifies as equivalent (no observable change).

Usage
-----
::

    python tools/mutation.py --list                         # count the mutants per module
    python tools/mutation.py --sample 20 --seed 0           # 20 mutants of every module
    python tools/mutation.py --module physics --module io   # every mutant of two modules
    python tools/mutation.py --sample 20 --seed 0 --resume  # go on after an interruption
    python tools/mutation.py --report                       # rewrite the Markdown only
    python tools/mutation.py --self-test                    # check the mutant generator

Results go to ``tools/mutation_results.json`` (every mutant, written after each one) and
``tools/mutation_results.md`` (scores per module, survivors with their classification, the
command, the package commit, date and sample settings). Run it niced on a shared machine
(``nice -n 15``). It is not part of the default test run.
"""

from __future__ import annotations

import argparse
import ast
import datetime as _dt
import hashlib
import io
import json
import os
import random
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tokenize
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "tools" / "mutation_config.toml"
DEFAULT_OUT = ROOT / "tools" / "mutation_results.json"
#: what a worker copies from the checkout (tests read studies/ and tests/data/)
COPY = ("src", "tests", "studies", "pyproject.toml")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", ".pytest_cache")
#: exit code of the probe plugin when ``vertexpulse`` was imported from outside the copy
PROBE_EXIT = 97

# ---------------------------------------------------------------------------------------------
# the mutant generator
# ---------------------------------------------------------------------------------------------

_ARITH = {ast.Add: ("+", "-"), ast.Sub: ("-", "+"), ast.Mult: ("*", "/"), ast.Div: ("/", "*"),
          ast.FloorDiv: ("//", "/"), ast.Mod: ("%", "//"), ast.Pow: ("**", "*"),
          ast.BitAnd: ("&", "|"), ast.BitOr: ("|", "&"), ast.BitXor: ("^", "|")}
_COMPARE = {ast.Lt: ("<", "<="), ast.LtE: ("<=", "<"), ast.Gt: (">", ">="),
            ast.GtE: (">=", ">"), ast.Eq: ("==", "!="), ast.NotEq: ("!=", "=="),
            ast.Is: ("is", "is not"), ast.IsNot: ("is not", "is"),
            ast.In: ("in", "not in"), ast.NotIn: ("not in", "in")}
_UNARY = {ast.USub: "-", ast.Not: "not", ast.Invert: "~"}
_BOOLOP = {ast.And: ("and", "or"), ast.Or: ("or", "and")}
#: calls whose arguments are messages, not numbers that matter
_MESSAGE_CALLS = {"warn", "print", "debug", "info", "warning", "error", "exception", "critical"}


@dataclass(frozen=True)
class Mutant:
    """One token changed in one file.

    ``line``/``col`` are 1-based/0-based character positions of the changed token; ``end`` its
    end ``(line, col)``; ``old``/``new`` the token's text before and after."""

    file: str           # relative to the repository root, POSIX separators
    line: int
    col: int
    end_line: int
    end_col: int
    operator: str
    old: str
    new: str

    @property
    def id(self) -> str:
        return f"{self.file}:{self.line}:{self.col}:{self.operator}:{self.old}->{self.new}"

    def apply(self, source: str) -> str:
        """The source with this mutation applied."""
        lines = source.splitlines(keepends=True)
        start = sum(len(s) for s in lines[:self.line - 1]) + self.col
        stop = sum(len(s) for s in lines[:self.end_line - 1]) + self.end_col
        if source[start:stop] != self.old:
            raise ValueError(f"{self.id}: found {source[start:stop]!r}, not {self.old!r} "
                             f"(the file changed since the mutants were listed)")
        return source[:start] + self.new + source[stop:]


class _Tokens:
    """The file's tokens, searchable by character position."""

    def __init__(self, source: str):
        self.lines = source.splitlines(keepends=True)
        self.tokens = [t for t in tokenize.generate_tokens(io.StringIO(source).readline)
                       if t.type in (tokenize.OP, tokenize.NAME)]

    def char_col(self, line: int, byte_col: int) -> int:
        """AST columns are UTF-8 byte offsets; tokens count characters."""
        return len(self.lines[line - 1].encode("utf-8")[:byte_col].decode("utf-8"))

    def start(self, node) -> tuple[int, int]:
        return node.lineno, self.char_col(node.lineno, node.col_offset)

    def end(self, node) -> tuple[int, int]:
        return node.end_lineno, self.char_col(node.end_lineno, node.end_col_offset)

    def find(self, lo, hi, words: list[str]):
        """The first run of tokens ``words`` (consecutive) starting in ``[lo, hi)``: its start
        and end positions, or None."""
        n = len(words)
        for i, tok in enumerate(self.tokens):
            if tok.start < lo:
                continue
            if tok.start >= hi:
                return None
            if [t.string for t in self.tokens[i:i + n]] == words:
                return tok.start, self.tokens[i + n - 1].end
        return None


def _is_str(node) -> bool:
    return isinstance(node, ast.JoinedStr) or (isinstance(node, ast.Constant)
                                               and isinstance(node.value, (str, bytes)))


def _call_name(node: ast.Call) -> str:
    f = node.func
    return f.attr if isinstance(f, ast.Attribute) else (f.id if isinstance(f, ast.Name) else "")


def _mutate_number(value):
    """The number a constant becomes, or None."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return 1.0 if value == 0.0 else value * 1.01
    if isinstance(value, complex):
        return value * 1.01 if value else 1j
    return None


def _number_text(value) -> str:
    if isinstance(value, bool):
        return repr(value)
    if isinstance(value, complex):
        return f"{value.imag!r}j"
    return repr(value)


class _Generator(ast.NodeVisitor):
    def __init__(self, file: str, source: str):
        self.file, self.source = file, source
        self.tok = _Tokens(source)
        self.out: list[Mutant] = []

    # -- what is skipped ----------------------------------------------------------------------
    def _pragma(self, node) -> bool:
        line = self.tok.lines[node.lineno - 1] if hasattr(node, "lineno") else ""
        return "pragma: no cover" in line

    def visit(self, node):
        if isinstance(node, ast.stmt) and self._pragma(node):
            return None                           # a block coverage leaves out
        return super().visit(node)

    def visit_Expr(self, node):
        if _is_str(node.value):                   # docstrings and bare strings
            return
        self.generic_visit(node)

    def visit_JoinedStr(self, node):              # f-strings: messages
        return

    def visit_Raise(self, node):                  # error messages
        return

    def visit_Assert(self, node):
        self.visit(node.test)                     # the condition counts, the message not

    def visit_Call(self, node):
        if _call_name(node) in _MESSAGE_CALLS:
            return
        self.generic_visit(node)

    def visit_FunctionDef(self, node):
        for d in node.args.defaults + [d for d in node.args.kw_defaults if d is not None]:
            self.visit(d)                         # defaults count; annotations, decorators not
        for s in node.body:
            self.visit(s)

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_Lambda(self, node):
        for d in node.args.defaults + [d for d in node.args.kw_defaults if d is not None]:
            self.visit(d)
        self.visit(node.body)

    def visit_ClassDef(self, node):
        for s in node.body:
            self.visit(s)

    def visit_AnnAssign(self, node):
        if node.value is not None:
            self.visit(node.value)

    def visit_Assign(self, node):
        if any(isinstance(t, ast.Name) and t.id in ("__all__", "__slots__")
               for t in node.targets):
            return
        self.generic_visit(node)

    def visit_If(self, node):
        test = node.test
        name = test.attr if isinstance(test, ast.Attribute) else getattr(test, "id", "")
        if name == "TYPE_CHECKING":
            for s in node.orelse:
                self.visit(s)
            return
        if (isinstance(test, ast.Compare) and isinstance(test.left, ast.Name)
                and test.left.id == "__name__"):
            return
        self.generic_visit(node)

    # -- the mutations ------------------------------------------------------------------------
    def _add(self, span, operator, old, new):
        (l0, c0), (l1, c1) = span
        self.out.append(Mutant(self.file, l0, c0, l1, c1, operator, old, new))

    def _between(self, a, b, words):
        return self.tok.find(self.tok.end(a), self.tok.start(b), words)

    def visit_BinOp(self, node):
        self.generic_visit(node)
        if type(node.op) not in _ARITH or _is_str(node.left) or _is_str(node.right):
            return
        old, new = _ARITH[type(node.op)]
        span = self._between(node.left, node.right, [old])
        if span:
            self._add(span, "arith", old, new)

    def visit_AugAssign(self, node):
        self.generic_visit(node)
        if type(node.op) not in _ARITH or _is_str(node.value):
            return
        old, new = _ARITH[type(node.op)]
        span = self._between(node.target, node.value, [old + "="])
        if span:
            self._add(span, "arith", old + "=", new + "=")

    def visit_Compare(self, node):
        self.generic_visit(node)
        left = node.left
        for op, right in zip(node.ops, node.comparators):
            if type(op) in _COMPARE:
                old, new = _COMPARE[type(op)]
                span = self._between(left, right, old.split())
                if span:
                    self._add(span, "compare", old, new)
            left = right

    def visit_BoolOp(self, node):
        self.generic_visit(node)
        old, new = _BOOLOP[type(node.op)]
        for a, b in zip(node.values[:-1], node.values[1:]):
            span = self._between(a, b, [old])
            if span:
                self._add(span, "boolop", old, new)

    def visit_UnaryOp(self, node):
        self.generic_visit(node)
        if type(node.op) not in _UNARY:
            return
        word = _UNARY[type(node.op)]
        span = self.tok.find(self.tok.start(node), self.tok.start(node.operand), [word])
        if span:
            # "not x" -> "x": the word and the blanks after it go
            (l0, c0), (l1, c1) = span
            rest = self.tok.lines[l1 - 1][c1:]
            c1 += len(rest) - len(rest.lstrip(" "))
            self._add(((l0, c0), (l1, c1)), "unary", self.tok.lines[l0 - 1][c0:c1], "")

    def visit_Constant(self, node):
        if node.lineno != node.end_lineno:
            return
        new = _mutate_number(node.value)
        if new is None:
            return
        span = (self.tok.start(node), self.tok.end(node))
        old = self.tok.lines[node.lineno - 1][span[0][1]:span[1][1]]
        self._add(span, "bool" if isinstance(node.value, bool) else "number", old,
                  _number_text(new))


def _dump(tree) -> str:
    return ast.dump(tree, include_attributes=False)


def generate(path: Path, root: Path = ROOT, source: str | None = None) -> list[Mutant]:
    """Every mutant of one file, in the order of the file, each checked to parse and to change
    the AST."""
    source = path.read_text(encoding="utf-8") if source is None else source
    rel = path.resolve().relative_to(root.resolve()).as_posix() if path.is_absolute() \
        else path.as_posix()
    gen = _Generator(rel, source)
    gen.visit(ast.parse(source))
    base = _dump(ast.parse(source))
    seen, out = set(), []
    for m in sorted(gen.out, key=lambda m: (m.line, m.col, m.operator, m.new)):
        if m.id in seen:
            continue
        seen.add(m.id)
        try:
            tree = ast.parse(m.apply(source))
        except SyntaxError:
            continue
        if _dump(tree) != base:
            out.append(m)
    return out


# ---------------------------------------------------------------------------------------------
# configuration and selection
# ---------------------------------------------------------------------------------------------

def load_config(path: Path = CONFIG) -> dict:
    with open(path, "rb") as fh:
        cfg = tomllib.load(fh)
    for name, mod in cfg["modules"].items():
        for key in ("files", "tests", "numba_files"):
            for p in mod.get(key, []) + (sum(mod.get("file_tests", {}).values(), [])
                                         if key == "tests" else []):
                if not (ROOT / p).exists():
                    raise SystemExit(f"{path}: modules.{name}.{key}: {p} does not exist")
    return cfg


def module_mutants(cfg: dict, name: str, root: Path = ROOT) -> list[Mutant]:
    """Every mutant of a module's files, as they are under ``root`` (the checkout, or a
    worker's snapshot of it: the ids are the same for the same text)."""
    return [m for f in cfg["modules"][name]["files"]
            for m in generate(root / f, root=root)]


def sample(mutants: list[Mutant], n: int | None, seed: int, module: str) -> list[Mutant]:
    """A reproducible sample of ``n`` mutants of one module (all with None), in file order."""
    if n is None or n >= len(mutants):
        return list(mutants)
    chosen = set(random.Random(f"{seed}:{module}").sample(range(len(mutants)), n))
    return [m for i, m in enumerate(mutants) if i in chosen]


# ---------------------------------------------------------------------------------------------
# the runner
# ---------------------------------------------------------------------------------------------

PROBE = '''\
"""pytest plugin of tools/mutation.py: vertexpulse must come from the worker's copy."""
import os, sys
import pytest

def pytest_collection_finish(session):
    mod = sys.modules.get("vertexpulse")
    want = os.environ["VP_MUTATION_SRC"]
    if mod is not None and not os.path.realpath(mod.__file__).startswith(want):
        print(f"\\nmutation probe: vertexpulse imported from {mod.__file__}, not {want}")
        os._exit(%d)
''' % PROBE_EXIT


def _data_folder() -> str:
    value = os.environ.get("VERTEXPULSE_KILLIFISH_DATA")
    if value is not None:
        return value
    default = ROOT.parent / "shared" / "data" / "killifish"
    return str(default) if default.is_dir() else ""


class Worker:
    """A private copy of the tree in which one mutant at a time is applied and tested."""

    def __init__(self, base: Path, index: int):
        self.dir = base / f"w{index}"
        for name in COPY:
            src = ROOT / name
            if src.is_dir():
                shutil.copytree(src, self.dir / name, ignore=IGNORE)
            else:
                self.dir.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, self.dir / name)
        (self.dir / "_plugins").mkdir()
        (self.dir / "_plugins" / "vp_mutation_probe.py").write_text(PROBE)
        self.numba_cache = self.dir / "_numba_cache"
        self.numba_cache.mkdir()
        self.src = os.path.realpath(self.dir / "src")
        self.env = dict(os.environ)
        for k in ("VERTEXPULSE_KERNELS", "PYTHONSTARTUP", "PYTEST_ADDOPTS", "COV_CORE_SOURCE"):
            self.env.pop(k, None)
        self.env.update(PYTHONPATH=os.pathsep.join([self.src, str(self.dir / "_plugins")]),
                        PYTHONDONTWRITEBYTECODE="1", NUMBA_CACHE_DIR=str(self.numba_cache),
                        VP_MUTATION_SRC=self.src, MPLBACKEND="Agg",
                        VERTEXPULSE_KILLIFISH_DATA=_data_folder(), OMP_NUM_THREADS="1",
                        OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
        out = subprocess.run([sys.executable, "-c",
                              "import vertexpulse, os; print(os.path.realpath(vertexpulse.__file__))"],
                             cwd=self.dir, env=self.env, capture_output=True, text=True)
        if not out.stdout.strip().startswith(self.src):
            raise SystemExit(f"worker copy not imported: vertexpulse from {out.stdout!r} "
                             f"{out.stderr[-2000:]}")

    def pytest(self, tests: list[str], timeout: float, env: dict | None = None):
        """Run the tests; (status, seconds, first failing test or '', output tail)."""
        cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-n", "0",
               "-p", "vp_mutation_probe", "-o", "console_output_style=classic", *tests]
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, cwd=self.dir, env=env or self.env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
        self.proc = proc
        try:
            out, _ = proc.communicate(timeout=timeout)
            rc = proc.returncode
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
            return "timeout", time.monotonic() - t0, "", out[-3000:]
        dt = time.monotonic() - t0
        if rc == PROBE_EXIT:
            raise SystemExit(f"the tests imported vertexpulse from outside the copy:\n{out}")
        failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", out, re.M)
        if rc == 0:
            return "survived", dt, "", out[-3000:]
        if rc in (1, 2):        # 1: a test failed; 2: interrupted (a collection/import error)
            return "killed", dt, failed[0] if failed else f"pytest exit {rc}", out[-3000:]
        return "error", dt, f"pytest exit {rc}", out[-3000:]

    def stop(self):
        """Kill the running pytest, if any (its whole process group)."""
        self.stopping = True
        proc = getattr(self, "proc", None)
        if proc is not None and proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def baseline(self, tests: list[str], fresh_numba: bool):
        """The tests unmutated (with a throw-away numba cache when ``fresh_numba``)."""
        tmp_cache = tempfile.mkdtemp(prefix="numba-", dir=self.dir) if fresh_numba else None
        env = dict(self.env, NUMBA_CACHE_DIR=tmp_cache) if tmp_cache else self.env
        try:
            return self.pytest(tests, 1800, env)
        finally:
            if tmp_cache:
                shutil.rmtree(tmp_cache, ignore_errors=True)

    def run_mutant(self, m: Mutant, tests: list[str], timeout: float, fresh_numba: bool):
        path = self.dir / m.file
        original = path.read_text(encoding="utf-8")
        stat = path.stat()
        env = self.env
        tmp_cache = None
        if fresh_numba:
            tmp_cache = tempfile.mkdtemp(prefix="numba-", dir=self.dir)
            env = dict(self.env, NUMBA_CACHE_DIR=tmp_cache)
        try:
            path.write_text(m.apply(original), encoding="utf-8")
            return self.pytest(tests, timeout, env)
        finally:
            path.write_text(original, encoding="utf-8")
            os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
            if tmp_cache:
                shutil.rmtree(tmp_cache, ignore_errors=True)


@dataclass
class Result:
    id: str
    module: str
    file: str
    line: int
    operator: str
    old: str
    new: str
    source: str          # the original line, stripped
    status: str          # killed / timeout / survived / error
    seconds: float
    killed_by: str = ""
    tail: str = ""       # the end of pytest's output, for survivors and errors only


def _git(*args) -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True,
                              text=True).stdout.strip()
    except OSError:
        return ""


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


class Results:
    """The JSON results file, written after every mutant (atomically)."""

    def __init__(self, path: Path, meta: dict, resume: bool):
        self.path = path
        self.data = {"meta": meta, "modules": {}, "mutants": {}}
        if resume and path.exists():
            old = json.loads(path.read_text())
            self.data["mutants"] = old.get("mutants", {})
            self.data["modules"] = old.get("modules", {})
            meta["resumed_from"] = old.get("meta", {}).get("date")
        self.lock = threading.Lock()

    def save(self):
        with self.lock:
            tmp = self.path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(self.data, indent=1, sort_keys=False) + "\n")
            os.replace(tmp, self.path)


def run(args, cfg: dict) -> Results:
    modules = args.module or list(cfg["modules"])
    meta = {
        "command": "python tools/mutation.py " + " ".join(shlex.quote(a) for a in args.argv),
        "commit": _git("rev-parse", "HEAD"),
        "tree_dirty": bool(_git("status", "--porcelain", "--", "src", "tests")),
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "python": sys.version.split()[0],
        "sample": args.sample, "seed": args.seed, "jobs": args.jobs, "timeout": args.timeout,
        "modules": modules,
    }
    results = Results(Path(args.out), meta, args.resume)
    base = Path(tempfile.mkdtemp(prefix="vp-mutation-"))
    try:
        workers: list[Worker] = []
        for i in range(args.jobs):
            workers.append(Worker(base, i))
        for name in modules:
            mod = cfg["modules"][name]
            tests = mod["tests"]
            # the mutants of the snapshot the workers copied (others may edit the checkout)
            snap = workers[0].dir
            allm = module_mutants(cfg, name, root=snap)
            chosen = sample(allm, args.sample, args.seed, name)
            if args.id:
                chosen = [m for m in allm if m.id in args.id]
                if not chosen:
                    continue
            info = results.data["modules"].setdefault(name, {})
            info.update(files={f: _sha(snap / f) for f in mod["files"]}, tests=tests,
                        mutants_total=len(allm), mutants_sampled=len(chosen))
            done = results.data["mutants"]
            todo = [m for m in chosen if m.id not in done or done[m.id]["status"] == "error"]
            if not todo:
                continue
            # the tests of each file: the module's, or the config's file_tests
            file_tests = {f: args.tests or mod.get("file_tests", {}).get(f, tests)
                          for f in mod["files"]}
            baselines = info.setdefault("baseline_s", {})
            ok = True
            for t in {tuple(v) for f, v in file_tests.items() if any(m.file == f for m in todo)}:
                key = " ".join(t)
                if key in baselines:
                    continue
                # with a fresh numba cache where a mutant will have one (compiling is timed)
                numba = any(f in mod.get("numba_files", []) and tuple(v) == t
                            for f, v in file_tests.items())
                status, dt, who, tail = workers[0].baseline(list(t), numba)
                if status != "survived":
                    print(f"[{name}] the unmutated tests {key} do not pass ({status}, {who}); "
                          f"module skipped\n{tail}", flush=True)
                    info["baseline_failed"] = f"{key}: {status}: {who}"
                    ok = False
                    break
                baselines[key] = round(dt, 2)
                info.pop("baseline_failed", None)
                results.save()
            if not ok:
                continue
            timeouts = {f: args.timeout or 3 * baselines[" ".join(v)] + 20
                        for f, v in file_tests.items() if " ".join(v) in baselines}
            fresh = set(mod.get("numba_files", []))
            print(f"[{name}] {len(todo)} of {len(chosen)} sampled mutants to run "
                  f"({len(allm)} in all); baselines {baselines}", flush=True)
            queue = list(todo)
            qlock = threading.Lock()

            def work(w: Worker):
                while True:
                    with qlock:
                        if not queue:
                            return
                        m = queue.pop(0)
                    try:
                        status, dt, who, tail = w.run_mutant(m, file_tests[m.file],
                                                             timeouts[m.file], m.file in fresh)
                    except Exception as exc:     # recorded, not counted; the run goes on
                        status, dt, who, tail = "error", 0.0, repr(exc), ""
                    if getattr(w, "stopping", False):
                        return                   # interrupted: this one is not recorded
                    src = (snap / m.file).read_text().splitlines()[m.line - 1].strip()
                    r = Result(m.id, name, m.file, m.line, m.operator, m.old, m.new, src,
                               status, round(dt, 2), who,
                               tail if status in ("survived", "error") else "")
                    with results.lock:
                        results.data["mutants"][m.id] = asdict(r)
                    results.save()
                    print(f"  {status:8s} {dt:6.1f}s {m.id}  {who}", flush=True)

            threads = [threading.Thread(target=work, args=(w,), daemon=True) for w in workers]
            for t in threads:
                t.start()
            for t in threads:
                while t.is_alive():
                    t.join(0.5)
    finally:
        for w in workers:
            w.stop()
        shutil.rmtree(base, ignore_errors=True)
    results.data["meta"]["finished"] = _dt.datetime.now().astimezone().isoformat(
        timespec="seconds")
    results.save()
    return results


# ---------------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------------

def summarise(data: dict, cfg: dict) -> dict:
    """Scores per module from the results (and the config's survivor classification)."""
    classified = cfg.get("survivors", {})
    rows = {}
    for name, info in data["modules"].items():
        rs = [r for r in data["mutants"].values() if r["module"] == name]
        n = {s: sum(r["status"] == s for r in rs) for s in
             ("killed", "timeout", "survived", "error")}
        run_ = n["killed"] + n["timeout"] + n["survived"]
        equiv = sum(r["status"] == "survived" and classified.get(r["id"], {}).get("kind") ==
                    "equivalent" for r in rs)
        secs = sum(r["seconds"] for r in rs)
        per = secs / len(rs) if rs else 0.0
        rows[name] = dict(total=info.get("mutants_total", 0),
                          sampled=info.get("mutants_sampled", 0), run=run_, **n,
                          equivalent=equiv,
                          score=(n["killed"] + n["timeout"]) / run_ if run_ else None,
                          adjusted=(n["killed"] + n["timeout"]) / (run_ - equiv)
                          if run_ - equiv else None,
                          seconds=secs, full_estimate_s=per * info.get("mutants_total", 0))
    return rows


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def write_markdown(data: dict, cfg: dict, path: Path):
    meta, rows = data["meta"], summarise(data, cfg)
    classified = cfg.get("survivors", {})
    lines = ["# Mutation testing results", "",
             "Made by `tools/mutation.py` (see its docstring and the README's Development "
             "section); do not edit by hand, rerun `python tools/mutation.py --report` after "
             "classifying survivors in `tools/mutation_config.toml`.", "",
             f"- command: `{meta.get('command')}`"
             + (f" (resuming the results of {meta['resumed_from']}: the mutants already in the "
                "JSON were kept, the others run; a survivor is run again by deleting its entry)"
                if meta.get("resumed_from") else ""),
             f"- package commit: `{meta.get('commit')}`"
             + (" (src/ or tests/ had uncommitted changes; the hashes of the mutated files are "
                "in the JSON)" if meta.get("tree_dirty") else ""),
             f"- date: {meta.get('date')}" + (f", finished {meta['finished']}"
                                              if meta.get("finished") else ""),
             f"- sample: {meta.get('sample') or 'all'} mutants per module, seed "
             f"{meta.get('seed')}; jobs {meta.get('jobs')}; timeout "
             f"{meta.get('timeout') or '3 x baseline + 20 s'}",
             "- score = (killed + timeout) / run; adjusted = the same without the survivors "
             "classified as equivalent", "",
             "| module | mutants (all) | run | killed | timeout | survived | equivalent | score "
             "| adjusted | time of the sample | full run (estimate) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    tot = dict(total=0, run=0, killed=0, timeout=0, survived=0, equivalent=0, seconds=0.0,
               full_estimate_s=0.0)
    for name, r in rows.items():
        lines.append(f"| {name} | {r['total']} | {r['run']} | {r['killed']} | {r['timeout']} | "
                     f"{r['survived']} | {r['equivalent']} | {_pct(r['score'])} | "
                     f"{_pct(r['adjusted'])} | {r['seconds'] / 60:.1f} min | "
                     f"{r['full_estimate_s'] / 3600:.1f} h |")
        for k in tot:
            tot[k] += r[k]
    if rows:
        k = tot["killed"] + tot["timeout"]
        lines.append(f"| **all** | {tot['total']} | {tot['run']} | {tot['killed']} | "
                     f"{tot['timeout']} | {tot['survived']} | {tot['equivalent']} | "
                     f"{_pct(k / tot['run'] if tot['run'] else None)} | "
                     f"{_pct(k / (tot['run'] - tot['equivalent']) if tot['run'] - tot['equivalent'] else None)}"
                     f" | {tot['seconds'] / 60:.1f} min | {tot['full_estimate_s'] / 3600:.1f} h |")
    lines += ["", "The full-run estimate is the sample's mean time per mutant times the number "
              "of mutants, for one job on this machine.", ""]
    errors = [r for r in data["mutants"].values() if r["status"] == "error"]
    surv = sorted((r for r in data["mutants"].values() if r["status"] == "survived"),
                  key=lambda r: (r["module"], r["file"], r["line"]))
    lines += ["## Survivors", "",
              "| module | where | mutation | source line | kind | why |",
              "|---|---|---|---|---|---|"]
    for r in surv:
        c = classified.get(r["id"], {})
        src = r["source"].replace("|", "\\|")
        lines.append(f"| {r['module']} | `{r['file']}:{r['line']}` | {r['operator']}: "
                     f"`{r['old'] or ' '}` → `{r['new'] or '(removed)'}` | `{src}` | "
                     f"{c.get('kind', '?')} | {c.get('why', '').replace('|', '/')} |")
    if errors:
        lines += ["", "## Errors (not counted)", ""]
        lines += [f"- `{r['id']}`: {r['killed_by']}" for r in errors]
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# self-test of the generator
# ---------------------------------------------------------------------------------------------

_SELF_TEST_SOURCE = '''\
"""Docstring with 1 + 2."""
from __future__ import annotations
import warnings
__all__ = ["f"]


def f(x: int = 3, *, y: float = 0.5) -> float:
    """Doc."""
    if x < 2 and not y:
        raise ValueError(f"x = {x + 1}")
    warnings.warn("careful", stacklevel=2)
    z = -x * 2.0 + y / 4
    z += 1
    s = "a" + "b"
    assert x >= 0, f"{x - 1}"
    if x is None or x in (1, 2):
        return True
    return z ** 2  # pragma: no cover


def g():  # pragma: no cover
    return 1 + 1
'''


def self_test() -> None:
    ms = generate(Path("example.py"), source=_SELF_TEST_SOURCE)
    got = {(m.line, m.operator, m.old, m.new) for m in ms}
    want = {
        (7, "number", "3", "4"), (7, "number", "0.5", "0.505"),          # defaults
        (9, "compare", "<", "<="), (9, "number", "2", "3"), (9, "boolop", "and", "or"),
        (9, "unary", "not ", ""),
        (12, "unary", "-", ""), (12, "arith", "*", "/"), (12, "number", "2.0", "2.02"),
        (12, "arith", "+", "-"), (12, "arith", "/", "*"), (12, "number", "4", "5"),
        (13, "arith", "+=", "-="), (13, "number", "1", "2"),
        (15, "compare", ">=", ">"), (15, "number", "0", "1"),
        (16, "compare", "is", "is not"), (16, "boolop", "or", "and"),
        (16, "compare", "in", "not in"), (16, "number", "1", "2"), (16, "number", "2", "3"),
        (17, "bool", "True", "False"),
    }
    missing, extra = want - got, got - want
    assert not missing and not extra, f"missing {sorted(missing)}, extra {sorted(extra)}"
    # ids are unique and stable; every mutant applies, parses and changes one token
    ids = [m.id for m in ms]
    assert len(ids) == len(set(ids)) and ids == [m.id for m in generate(
        Path("example.py"), source=_SELF_TEST_SOURCE)]
    for m in ms:
        new = m.apply(_SELF_TEST_SOURCE)
        ast.parse(new)
        assert new != _SELF_TEST_SOURCE
    m = next(m for m in ms if m.line == 12 and m.old == "-")
    assert m.apply(_SELF_TEST_SOURCE).splitlines()[11] == "    z = x * 2.0 + y / 4"
    # a file changed since listing is refused, not mutated at the wrong place
    try:
        m.apply(_SELF_TEST_SOURCE.replace("z = -x", "z = +x"))
    except ValueError:
        pass
    else:
        raise AssertionError("apply() did not notice the changed file")
    # non-ASCII text before a token: columns are characters, not UTF-8 bytes
    ms2 = generate(Path("u.py"), source='s = {"µ": 1}; t = s["µ"] - 2\n')
    assert {(m.old, m.new) for m in ms2} == {("1", "2"), ("-", "+"), ("2", "3")}, ms2
    for m in ms2:
        ast.parse(m.apply('s = {"µ": 1}; t = s["µ"] - 2\n'))
    # the sample is reproducible and a subset
    a = sample(ms, 5, 0, "x")
    assert a == sample(ms, 5, 0, "x") and a != sample(ms, 5, 1, "x") and len(a) == 5
    # the real modules: every mutant applies and parses
    # the real modules: generate() applies and parses every mutant
    cfg = load_config()
    n = sum(len(module_mutants(cfg, name)) for name in cfg["modules"])
    print(f"self-test passed ({len(ms)} mutants of the example; {n} of the listed modules "
          f"apply and parse)")


# ---------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--module", action="append", help="a module of the config (repeatable; "
                   "default all)")
    p.add_argument("--sample", type=int, help="mutants per module, drawn at random (default: "
                   "all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sample (default 0)")
    p.add_argument("--timeout", type=float, help="seconds per mutant (default 3 x the "
                   "module's baseline + 20)")
    p.add_argument("--jobs", type=int, default=1, help="workers, each with its own copy "
                   "(default 1)")
    p.add_argument("--out", default=str(DEFAULT_OUT), help="results JSON (the Markdown "
                   "summary goes beside it, .md)")
    p.add_argument("--config", default=str(CONFIG))
    p.add_argument("--resume", action="store_true", help="keep the results already in --out "
                   "and run only the missing mutants")
    p.add_argument("--list", action="store_true", help="list the (sampled) mutants and exit")
    p.add_argument("--report", action="store_true", help="only rewrite the Markdown from --out")
    p.add_argument("--id", action="append", help="run only this mutant (repeatable; ids as "
                   "in the results), e.g. to check a survivor against --tests")
    p.add_argument("--tests", nargs="+", help="test files to run instead of the config's "
                   "(for a survivor: does any other test kill it?)")
    p.add_argument("--self-test", action="store_true", help="check the mutant generator")
    args = p.parse_args(argv)
    args.argv = argv
    if args.self_test:
        self_test()
        return 0
    cfg = load_config(Path(args.config))
    if args.id:
        mods = {name for name, mod in cfg["modules"].items()
                for i in args.id if i.split(":")[0] in mod["files"]}
        if not mods:
            p.error("--id: no mutant of the configured files")
        args.module = sorted(mods) if not args.module else args.module
    for name in args.module or []:
        if name not in cfg["modules"]:
            p.error(f"--module {name}: not one of {', '.join(cfg['modules'])}")
    out = Path(args.out)
    if args.list:
        for name in args.module or cfg["modules"]:
            allm = module_mutants(cfg, name)
            chosen = sample(allm, args.sample, args.seed, name)
            ops = {}
            for m in allm:
                ops[m.operator] = ops.get(m.operator, 0) + 1
            print(f"{name}: {len(allm)} mutants ({', '.join(f'{k} {v}' for k, v in sorted(ops.items()))})"
                  + (f"; sample of {len(chosen)}" if args.sample else ""))
            if args.sample:
                for m in chosen:
                    print(f"  {m.id}")
        return 0
    # SIGTERM ends the run like Ctrl-C: the running pytest is killed, the copies removed
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    if args.report:
        data = json.loads(out.read_text())
    else:
        if args.jobs < 1:
            p.error("--jobs must be at least 1")
        try:
            data = run(args, cfg).data
        except KeyboardInterrupt:
            print("interrupted: the results so far are kept (go on with --resume)", flush=True)
            if not out.exists():
                return 130
            data = json.loads(out.read_text())
    write_markdown(data, cfg, out.with_suffix(".md"))
    for name, r in summarise(data, cfg).items():
        print(f"{name:10s} run {r['run']:4d}  killed {r['killed']:4d}  timeout {r['timeout']:3d}"
              f"  survived {r['survived']:3d}  score {_pct(r['score'])}  adjusted "
              f"{_pct(r['adjusted'])}")
    print(f"results: {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
