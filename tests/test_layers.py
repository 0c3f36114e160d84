"""The packages depend one way: model ← solve ← quality ← workflows / report ← cli; adapters only from workflows up.

Read from the source with ``ast`` (imports inside functions count too), so a lazy import cannot hide
a dependency that points the wrong way.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PLUGIN = Path(__file__).resolve().parents[1] / "plugin"
# package -> the orthoap packages its modules may import (besides the shared top-level modules)
ALLOWED = {
    "model": {"model", "solve.linalg"},  # collinearity packs its Jacobian blocks with linalg (CameraBlock, sdot)
    "solve": {"model", "solve"},
    "quality": {"model", "solve", "quality"},
    "report": {"model", "solve", "quality", "report"},
}
SHARED = {"errors", "atomic", "memory", "progress", "compiled", "threads"}


def _imports(path: Path, package: str) -> set[str]:
    """The orthoap modules ``path`` imports, as dotted paths below orthoap (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    here = ["orthoap", package] if path.name != "__init__.py" else ["orthoap", package]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [mod] if node.module else [f"{mod}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out |= {n[len("orthoap.") :] for n in names if n.startswith("orthoap.")}
    return out


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_point_down_the_pipeline(package):
    bad = []
    for path in sorted((PLUGIN / package).glob("*.py")):
        for mod in _imports(path, package):
            top = mod.split(".")[0]
            if top in SHARED or any(mod == a or mod.startswith(a + ".") for a in ALLOWED[package]):
                continue
            bad.append(f"{path.name} imports orthoap.{mod}")
    assert not bad, bad
