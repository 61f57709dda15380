"""The tree's shape: the import layers hold, and every module is one job of modest size.

* ``lint-imports`` (import-linter, contracts in ``pyproject.toml``) must pass on the tree;
  and the contracts must be able to fail: the same check on a copy of the tree with one
  upward import added (a function-level one, the kind that used to dodge the layers)
  must report it.
* Every module of ``protocol``, ``autonomy`` and ``sitl_sim`` opens with a docstring and
  stays under :data:`MAX_LINES` lines.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

PACKAGES = ("protocol", "autonomy", "sitl_sim")
#: a module longer than this is holding two jobs
MAX_LINES = 500


def _lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command;"
           " sys.exit(lint_imports_command())", "--no-cache"]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=120,
                          env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(cwd)})


def _modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py"))


def test_import_layers_hold() -> None:
    r = _lint_imports(REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout


def test_an_upward_import_breaks_the_layers(tmp_path: Path) -> None:
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    cim = tmp_path / "autonomy" / "core" / "cim.py"
    cim.write_text(cim.read_text() + "\n\ndef _dodge() -> object:\n"
                   "    from sitl_sim import fastsim\n\n    return fastsim\n")
    r = _lint_imports(tmp_path)
    assert r.returncode != 0, r.stdout
    assert "autonomy.core.cim -> sitl_sim.fastsim" in r.stdout


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(REPO)))
def test_module_is_one_job(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    doc = ast.get_docstring(ast.parse(text))
    assert doc and doc.strip(), f"{path.relative_to(REPO)} has no opening docstring"
    n = text.count("\n")
    assert n <= MAX_LINES, f"{path.relative_to(REPO)} has {n} lines (> {MAX_LINES})"
