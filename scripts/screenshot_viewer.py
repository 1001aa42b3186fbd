"""A PNG of an experiment's report.html at a decision with a plan, in Debian's chromium.

    .venv/bin/python scripts/screenshot_viewer.py out/experiment/report.html docs/figures/viewer.png

Picks the first recorded episode of ``--mode`` (default rl-llm-trajectory) that has LLM
waypoints and scrubs to its first decision with them.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--mode", default="rl-llm-trajectory")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=shutil.which("chromium") or "/usr/bin/chromium",
                                    headless=True, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1200, "height": 1100})
        page.goto(args.report.resolve().as_uri())
        found = page.evaluate("""(mode) => {
          for (let i = 0; i < DATA.length; i++) {
            const e = DATA[i]; if (e.mode !== mode) continue;
            const d = e.decisions.find(x => x.waypoints.length);
            if (!d) continue;
            const pick = document.getElementById('episode'); pick.value = i; pick.dispatchEvent(new Event('change'));
            const k = e.t.findIndex(t => t >= d.t + 1.0);
            const s = document.getElementById('scrub'); s.value = k; s.dispatchEvent(new Event('input'));
            return true;
          }
          return false; }""", args.mode)
        if not found:
            raise SystemExit(f"no recorded {args.mode} episode with waypoints in {args.report}")
        top = page.locator("h2:text('Episodes')").bounding_box()["y"] - 10
        args.out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(args.out), full_page=True, clip={"x": 0, "y": top, "width": 1200, "height": 540})
        browser.close()
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
