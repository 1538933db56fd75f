"""DESIGN.md's layers: each package imports only from the layers below it."""

from __future__ import annotations

import ast
from pathlib import Path

import hybridnav

PACKAGE = Path(hybridnav.__file__).parent
# rank of each top-level module or package: an import must go to a strictly lower rank
# (or stay inside its own package); rl and robot are side by side, neither sees the other
RANK = {
    "__init__": 0, "configs": 0, "geometry": 0, "shipped": 0,
    "scenes": 1, "sim": 2, "planners": 3, "rl": 4, "robot": 4, "eval": 5, "ros": 5,
    "analysis": 6, "manifest": 6, "demo": 7, "cli": 8, "__main__": 9,
}  # fmt: skip


def _imports(path: Path) -> set[str]:
    """Top-level hybridnav modules `path` imports (type-checking imports included)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for n in names:
            parts = n.split(".")
            if parts[0] == "hybridnav":
                out.add(parts[1] if len(parts) > 1 else "__init__")
    return out


def test_every_module_imports_only_from_the_layers_below_it():
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) > 40
    wrong = []
    for f in files:
        rel = f.relative_to(PACKAGE)
        own = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        assert own in RANK, f"{rel}: a new top-level module; give it a layer in RANK"
        for dst in _imports(f) - {own}:
            if RANK[dst] >= RANK[own]:
                wrong.append(f"{rel} imports hybridnav.{dst}")
    assert not wrong, "imports against DESIGN.md's layers:\n" + "\n".join(wrong)
