"""Imports only go down: no module of dvl_deeponet imports from a layer above its own (docs/design.md lists them)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "dvl_deeponet"


def layers() -> dict[str, int]:
    """{module pattern: layer index} from the layers table of docs/design.md (row order, top = 0)."""
    table = (REPO / "docs" / "design.md").read_text().split("## Layers", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in table.splitlines() if line.startswith("| ") and "`" in line.split("|")[2]]
    return {name: i for i, row in enumerate(rows) for name in re.findall(r"`([\w.*]+)`", row.split("|")[2])}


def layer_of(module: str, table: dict[str, int]) -> int | None:
    """The layer of `module` (dotted, below dvl_deeponet), matching `models.*`-style patterns too."""
    for pattern, index in table.items():
        if module == pattern or (pattern.endswith(".*") and module.startswith(pattern[:-1])):
            return index
    return None


def imports(path: Path) -> set[str]:
    """The dvl_deeponet modules a file imports (at the top or inside functions), dotted below dvl_deeponet."""
    own = path.relative_to(PACKAGE).with_suffix("").parts
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from .x import y / from ..x import y
                base = list(own[: len(own) - node.level])
                target = ".".join([*base, *(node.module.split(".") if node.module else [])])
            elif node.module and node.module.startswith("dvl_deeponet"):
                target = node.module.removeprefix("dvl_deeponet").lstrip(".")
            else:
                continue
            names = [target] if node.module else [f"{target}.{a.name}".lstrip(".") for a in node.names]
            found.update(names)
        elif isinstance(node, ast.Import):
            found.update(a.name.removeprefix("dvl_deeponet.") for a in node.names if a.name.startswith("dvl_deeponet."))
    return {m for m in found if m and not m.startswith("conf")}


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py")


def test_every_module_has_a_layer():
    table = layers()
    assert len(set(table.values())) == 5
    missing = [str(p.relative_to(PACKAGE)) for p in MODULES
               if layer_of(".".join(p.relative_to(PACKAGE).with_suffix("").parts), table) is None]
    assert missing == [], "add them to the layers table of docs/design.md"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_only_go_down(path):
    table = layers()
    module = ".".join(path.relative_to(PACKAGE).with_suffix("").parts)
    own = layer_of(module, table)
    upward = [m for m in imports(path) if (layer_of(m, table) or 0) > own]
    assert upward == [], f"{module} (layer {own}) imports from a layer above: {upward}"
