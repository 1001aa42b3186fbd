"""What every benchmark prints about the conditions it ran under (machine, load)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_name() -> str:
    """The CPU's model name from /proc/cpuinfo (or what platform knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def load_average(sep: str = " ") -> str:
    """The 1/5/15-minute load averages, or 'n/a'."""
    try:
        return sep.join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "n/a"
