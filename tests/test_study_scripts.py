"""Every study and benchmark script imports only what exists: the package's public modules,
installed libraries, or a script beside it (the folder of a script is first on ``sys.path`` when
it runs). A static check, fast enough for the default run: it caught three plasticity scripts
still importing ``artefacts`` from the studies folder after it moved into the package."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for d in ("studies", "benchmarks", "tools") for p in (ROOT / d).rglob("*.py")
                 if "output" not in p.parts and "reference_quick" not in p.parts)


def _top_imports(tree):
    for node in tree.body:
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_script_imports_resolve(script):
    tree = ast.parse(script.read_text(encoding="utf-8"))
    missing = []
    for name in _top_imports(tree):
        top = name.split(".")[0]
        if (script.parent / f"{top}.py").is_file():
            continue
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            missing.append(name)
    assert not missing, f"{script.relative_to(ROOT)} imports {missing}, which do not exist"
