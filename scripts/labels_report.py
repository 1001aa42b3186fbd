"""What the scripts that read rollout-label files share: the files' check and the report's output."""

from __future__ import annotations

import argparse
from pathlib import Path


def check_labels(ap: argparse.ArgumentParser, paths: list[Path]) -> None:
    """Exit with a one-line message naming the missing labels files and how to build one."""
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        ap.error(f"no labels file {', '.join(missing)} (build one with `highwayllm finetune labels --out ...`)")


def emit(lines: list[str], out: Path | None) -> int:
    """Print the markdown report and, with ``out``, write it there too; the exit status 0."""
    text = "\n".join(lines)
    print(text)
    if out is not None:
        out.write_text(text)
    return 0
