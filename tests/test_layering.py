"""Imports flow one way (docs/architecture.md):

    highwayllm (the command) -> training -> service, sim -> client

``client`` imports nothing of the project; ``sim`` and ``service`` import only ``client``
(and not each other); ``training`` may import all three.  Imports are read from the
syntax tree: ``import x`` / ``from x import ...`` at any depth (inside functions and
``if TYPE_CHECKING:`` blocks too) and module names given as strings to
``importlib.import_module`` or ``__import__``, or written as dotted string constants
(``"sim.cli"``), which is how a registry names what it will import.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("client", "sim", "service", "training", "highwayllm")

#: What each package may import of the project (besides itself).
ALLOWED: dict[str, set[str]] = {
    "client": set(),
    "sim": {"client"},
    "service": {"client"},
    "training": {"client", "sim", "service"},
    "highwayllm": {"client", "sim", "service", "training"},
}


def _string_module(node: ast.AST) -> str | None:
    """The top-level package named by a string constant that looks like a module path."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        head, _, rest = node.value.partition(".")
        if head in PACKAGES and rest and all(p.isidentifier() for p in rest.split(".")):
            return head
    return None


def imports(path: Path) -> set[str]:
    """Top-level project packages that ``path`` imports or names as a module string."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
        elif (name := _string_module(node)) is not None:
            out.add(name)
    return out & set(PACKAGES)


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_only_what_its_layer_allows(package: str) -> None:
    bad = {str(p.relative_to(ROOT)): sorted(imports(p) - ALLOWED[package] - {package}) for p in _files(package)}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_checker_sees_every_kind_of_import(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text("import importlib\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from sim.x import Y\n"
                   "def f():\n    import training.dqn\n    return importlib.import_module('service.cli')\n"
                   "NAMES = ('highwayllm.cli',)\nTEXT = 'sim is a word, not a module'\n")
    assert imports(src) == {"sim", "training", "service", "highwayllm"}
