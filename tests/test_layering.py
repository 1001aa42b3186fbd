"""Imports flow one way (DESIGN.md): sim -> client, service -> client; client imports
nothing of the project; only the service's offline tools may import sim."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Service modules that are offline tools (knowledge-base building, DQN training and
#: evaluation, LLM fine-tuning) and may therefore read recordings and drive episodes.
SERVICE_OFFLINE_PREFIXES = ("service/retrieval/", "service/policy/", "service/llm/finetune/", "service/cli.py")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package,forbidden", [("client", {"sim", "service"}), ("sim", {"service"})])
def test_package_does_not_import(package: str, forbidden: set[str]) -> None:
    bad = {str(p.relative_to(ROOT)): sorted(_imports(p) & forbidden) for p in _files(package)}
    assert {k: v for k, v in bad.items() if v} == {}


def test_only_offline_service_tools_import_sim() -> None:
    online = [p for p in _files("service")
              if not str(p.relative_to(ROOT)).startswith(SERVICE_OFFLINE_PREFIXES) and "sim" in _imports(p)]
    assert [str(p.relative_to(ROOT)) for p in online] == []
