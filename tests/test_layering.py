"""The folder tree is the architecture: a package imports only the layers below it (lazy imports included)."""

from __future__ import annotations

import ast
from pathlib import Path

import morse

_LOW = {"utils"}
#: Each sub-package and the morse sub-packages it may import (besides itself).
ALLOWED: dict[str, set[str]] = {
    "utils": set(),
    "tasks": _LOW,
    "envs": _LOW | {"tasks"},
    "weights": _LOW,
    "outer": _LOW,
    "plotting": _LOW,
    "inner": _LOW | {"tasks", "envs"},
    "trainer": _LOW | {"tasks", "envs", "weights", "inner", "outer", "plotting"},
    "integrations": _LOW | {"tasks", "envs", "weights", "inner", "outer", "trainer"},
    "benchmarks": _LOW
    | {"tasks", "envs", "weights", "inner", "outer", "trainer", "integrations", "plotting"},
}


def _imported_subpackages(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        out |= {n.split(".")[1] for n in names if n.startswith("morse.") and n.count(".") >= 1}
    return out


def test_no_package_imports_a_layer_above_it():
    root = Path(morse.__file__).parent
    bad = []
    for pkg, allowed in ALLOWED.items():
        for f in sorted((root / pkg).rglob("*.py")):
            for dep in _imported_subpackages(f) - allowed - {pkg}:
                bad.append(f"{f.relative_to(root)} imports morse.{dep}")
    assert not bad, "\n".join(bad)


def test_every_subpackage_has_a_layer():
    root = Path(morse.__file__).parent
    subpackages = {p.name for p in root.iterdir() if (p / "__init__.py").is_file()}
    assert subpackages == set(ALLOWED)
