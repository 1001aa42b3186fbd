"""The README's result tables are rendered from the committed result files (scripts/render_results.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("render_results", ROOT / "scripts" / "render_results.py")
assert _spec is not None and _spec.loader is not None
render_results = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(render_results)


@pytest.mark.parametrize("doc", render_results.DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_result_tables_match_the_result_files(doc: Path) -> None:
    text = doc.read_text()
    assert "<!-- results:" in text
    assert render_results.render(text) == text, "stale: run .venv/bin/python scripts/render_results.py"


def test_a_hand_edited_figure_is_caught() -> None:
    text = (ROOT / "README.md").read_text()
    start = text.index("<!-- results:traffic_modes -->")
    edited = text[:start] + text[start:].replace("| DQN | replay |", "| DQN | replay | 9.99 |", 1)
    assert render_results.render(edited) == text != edited


def test_an_unknown_block_is_an_error() -> None:
    with pytest.raises(ValueError, match="no renderer"):
        render_results.render("<!-- results:nope -->\n<!-- /results:nope -->")
