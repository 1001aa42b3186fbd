"""Counts the reliability tests report (cases generated, requests sent, faults injected).

The conftest's ``pytest_terminal_summary`` prints them after every run, with or
without ``-s``.
"""

from __future__ import annotations

from collections import Counter

#: Keys in the order the summary prints them (others follow, sorted).
ORDER: tuple[str, ...] = ("schemathesis cases generated", "bad inputs sent", "security requests sent",
                          "fault-injection requests sent", "faults injected", "load requests sent",
                          "load requests failed")

COUNTS: Counter[str] = Counter()
#: Measured figures as text (e.g. load latencies), printed after the counts.
FIGURES: dict[str, str] = {}


def count(key: str, n: int = 1) -> None:
    """Add ``n`` to the counter ``key``."""
    COUNTS[key] += n


def note(key: str, text: str) -> None:
    """Record a measured figure ``key``: ``text`` for the summary."""
    FIGURES[key] = text
