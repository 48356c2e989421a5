"""The layout's rules, checked like any other behaviour (docs/ARCHITECTURE.md).

- The import contract in pyproject.toml (``[tool.importlinter]``): the layers of ``gcs``, the
  bus that never imports formation or flight code, ``links`` and ``sim`` that never import
  ``gcs``, ``sim`` that shares only the clock with ``links``.
- No import hidden inside a function unless a comment on it (or just above it) says why.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "links", "sim")


def test_import_contract_is_kept() -> None:
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))[
        "tool"]["importlinter"]["contracts"]
    lint = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    # Every contract of the file was checked, and kept.
    assert f"Contracts: {len(contracts)} kept, 0 broken." in proc.stdout, proc.stdout[-2000:]


def _function_imports(path: Path) -> list[tuple[int, str]]:
    """(line, source line) of each import inside a function body, outside TYPE_CHECKING."""
    lines = path.read_text(encoding="utf-8").splitlines()
    found: list[tuple[int, str]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            inner = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if in_function and isinstance(child, ast.Import | ast.ImportFrom):
                found.append((child.lineno, lines[child.lineno - 1]))
            visit(child, inner)

    visit(ast.parse("\n".join(lines)), False)
    return found


def _explained(path: Path, lineno: int) -> bool:
    lines = path.read_text(encoding="utf-8").splitlines()
    here = lines[lineno - 1]
    above = lines[lineno - 2].strip() if lineno >= 2 else ""
    return "#" in here or above.startswith("#")


def test_no_unexplained_import_inside_a_function() -> None:
    hidden = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for lineno, text in _function_imports(path):
                if not _explained(path, lineno):
                    hidden.append(f"{path.relative_to(ROOT)}:{lineno}: {text.strip()}")
    assert not hidden, "imports inside functions without a comment saying why:\n" + "\n".join(
        hidden)


def test_the_scan_finds_an_unexplained_import(tmp_path: Path) -> None:
    path = tmp_path / "m.py"
    path.write_text("from typing import TYPE_CHECKING\n"
                    "if TYPE_CHECKING:\n    import os\n"
                    "def f():\n    import json\n    # numpy is slow to import\n"
                    "    import numpy\n    import sys  # optional\n", encoding="utf-8")
    found = _function_imports(path)
    assert [line for line, _ in found] == [5, 7, 8]
    assert [_explained(path, line) for line, _ in found] == [False, True, True]
