"""The package's layers: a subpackage imports only the ones below it (README, "Layout"), never one above.

Checked over every import, those inside functions included, so a shortcut that
would make a circle fails here before it fails at import time.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest_slamsqueeze

PACKAGE = Path(pytest_slamsqueeze.__file__).parent
LAYERS = ["core", "datasets", "evaluation", "constraints", "run", "reporting", "surface"]


def imported(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, first subpackage after pytest_slamsqueeze) of every absolute import of the package."""
    found = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"line {node.lineno}: relative import"
            names = [node.module or ""]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "pytest_slamsqueeze" and len(parts) > 1:
                found.append((node.lineno, parts[1]))
    return found


def test_every_subpackage_is_a_layer():
    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file() and p.name != "systems"}
    assert packages == set(LAYERS)


def test_imports_only_point_down():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).parts
        if len(parts) < 2 or parts[0] not in LAYERS:
            continue
        me = LAYERS.index(parts[0])
        for line, target in imported(ast.parse(path.read_text(), str(path))):
            if target in LAYERS and LAYERS.index(target) > me:
                upward.append(f"{path.relative_to(PACKAGE)}:{line}: {parts[0]} imports {target}")
    assert not upward, "\n".join(upward)
