"""The tree's shape: the import layers hold with no circle, classes are whole, types check.

* ``lint-imports`` (import-linter, contracts in ``pyproject.toml``: layers, forbidden imports,
  no import circles between siblings) must pass on the tree; and the contracts must be able
  to fail: the same check on a copy of the tree with one upward import added (a
  function-level one) must report it.
* Every module of ``protocol``, ``autonomy`` and ``sitl_sim`` opens with a docstring that
  names its job. No class is a mixin (a class is read in one place), and no module imports a
  project module by name at run time (``importlib.import_module``, ``__import__``): the
  contracts would not see it.
* ``mypy`` (configured in ``pyproject.toml``) is clean on the three packages.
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


def test_an_upward_import_and_a_circle_break_the_contracts(tmp_path: Path) -> None:
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    cim = tmp_path / "autonomy" / "core" / "cim.py"
    cim.write_text(cim.read_text() + "\n\ndef _dodge() -> object:\n"
                   "    from sitl_sim import fastsim\n\n    return fastsim\n")
    belief = tmp_path / "autonomy" / "core" / "belief.py"  # cim imports belief: a circle
    belief.write_text(belief.read_text() + "\n\ndef _circle() -> object:\n"
                      "    from autonomy.core import cim\n\n    return cim\n")
    r = _lint_imports(tmp_path)
    assert r.returncode != 0, r.stdout
    assert "autonomy.core.cim -> sitl_sim.fastsim" in r.stdout
    assert "No cycles are allowed in autonomy.core" in r.stdout


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(REPO)))
def test_module_is_one_job_in_whole_classes(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    tree = ast.parse(text)
    rel = path.relative_to(REPO)
    doc = ast.get_docstring(tree)
    assert doc and doc.strip(), f"{rel} has no opening docstring"
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            assert not node.name.endswith("Mixin"), f"{rel}: class {node.name} is a mixin"
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            assert name not in ("import_module", "__import__"), \
                f"{rel}:{node.lineno}: imports a module by name at run time"


def test_types_check() -> None:
    """mypy on protocol, autonomy and sitl_sim (its settings: ``[tool.mypy]``)."""
    r = subprocess.run([sys.executable, "-m", "mypy"], cwd=REPO, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert "Success" in r.stdout
