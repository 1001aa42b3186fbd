"""The experiment as one self-contained HTML page: Table I, the figures, and a replay of each
recorded episode (play, pause, scrub) with, at each decision, the DQN's action, the safety
verdict and the LLM's reason.

No CDN and no server: the page's script, style, data (``sim.replay`` JSON) and figures
(PNG as data URLs) are inside the file, so it works from ``file://`` on an offline
machine. ``tests/sim/experiment/test_viewer_browser.py`` opens it in Debian's chromium.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path

from sim.experiment.runner import EpisodeResult
from sim.experiment.table import ModeSummary, table_rows

#: The page's script: canvas drawing of the road frame, controls, the decision panel.
_SCRIPT = r"""
const DATA = JSON.parse(document.getElementById('replays').textContent);
const canvas = document.getElementById('scene'), ctx = canvas.getContext('2d');
const pick = document.getElementById('episode'), scrub = document.getElementById('scrub');
const play = document.getElementById('play'), clock = document.getElementById('clock');
const panel = document.getElementById('decision');
let ep = null, k = 0, timer = null;
DATA.forEach((e, i) => {
  const o = document.createElement('option');
  o.value = i; o.textContent = `${e.mode} | recording ${e.recording_id}, ego ${e.ego_id} | ${e.termination}`;
  pick.appendChild(o);
});
function select(i) {
  ep = DATA[i]; k = 0; scrub.max = ep.t.length - 1; scrub.value = 0; draw();
}
function decisionAt(t) {
  let d = null;
  for (const x of ep.decisions) { if (x.t <= t + 1e-6) d = x; else break; }
  return d;
}
function draw() {
  if (!ep) return;
  const W = canvas.width, m = ep.markings_y_m, verge = 2.0;
  const sx = W / 120.0, sy = canvas.height / (m[m.length - 1] - m[0] + 2 * verge);  // 120 m in view
  const [ex, ey] = ep.ego[k], x0 = ex - 40.0, top = m[0] - verge;
  const px = x => (x - x0) * sx, py = y => (y - top) * sy;
  ctx.fillStyle = '#3a7d2c'; ctx.fillRect(0, 0, W, canvas.height);
  ctx.fillStyle = '#555'; ctx.fillRect(0, py(m[0]), Math.min(W, px(ep.road_end_m)), (m[m.length - 1] - m[0]) * sy);
  ctx.strokeStyle = '#fff';
  m.forEach((y, i) => {
    ctx.setLineDash(i === 0 || i === m.length - 1 ? [] : [6 * sx, 12 * sx]); ctx.lineWidth = i % (m.length - 1) ? 1 : 2;
    ctx.beginPath(); ctx.moveTo(0, py(y)); ctx.lineTo(W, py(y)); ctx.stroke();
  });
  ctx.setLineDash([]);
  const box = (x, y, l, w, fill, stroke) => {
    const r = [px(x) - l * sx / 2, py(y) - w * sy / 2, Math.max(2, l * sx), Math.max(2, w * sy)];
    if (fill) { ctx.fillStyle = fill; ctx.fillRect(...r); }
    if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.strokeRect(...r); }
  };
  for (const [id, x, y] of ep.traffic[k]) { const s = ep.sizes[id]; box(x, y, s[0], s[1], '#d33'); }
  // the path driven so far (blue) and the LLM's waypoints of the decision in force (green)
  ctx.strokeStyle = '#39f'; ctx.lineWidth = 2; ctx.beginPath();
  ep.ego.slice(0, k + 1).forEach(([x, y], i) => i ? ctx.lineTo(px(x), py(y)) : ctx.moveTo(px(x), py(y)));
  ctx.stroke();
  const t = ep.t[k], d = decisionAt(t);
  if (d) for (const [x, y] of d.waypoints) box(x, y, ep.ego_size_m[0], ep.ego_size_m[1], null, '#2f2');
  box(ex, ey, ep.ego_size_m[0], ep.ego_size_m[1], '#000', '#fff');
  clock.textContent = `t = ${t.toFixed(1)} s`;
  panel.innerHTML = '';
  const rows = d ? [['decision at', `${d.t.toFixed(1)} s`], ['proposed (DQN in the RL modes)', d.action],
                    ['executed', d.executed], ['safety verdict', d.verdict || '(no safety check)'],
                    ['answered by', d.source || 'policy'],
                    ['reason', d.reason || '']] : [['decision', 'none yet']];
  for (const [a, b] of rows) {
    const tr = document.createElement('tr'), th = document.createElement('th'), td = document.createElement('td');
    th.textContent = a; td.textContent = b; tr.append(th, td); panel.appendChild(tr);
  }
}
function stop() { clearInterval(timer); timer = null; play.textContent = 'Play'; }
play.addEventListener('click', () => {
  if (timer) return stop();
  play.textContent = 'Pause';
  timer = setInterval(() => {
    if (k >= ep.t.length - 1) return stop();
    k += 1; scrub.value = k; draw();
  }, 1000 * ep.dt_s);
});
scrub.addEventListener('input', () => { k = Number(scrub.value); draw(); });
pick.addEventListener('change', () => { stop(); select(Number(pick.value)); });
if (DATA.length) select(0); else clock.textContent = 'no episode was recorded';
"""

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em; max-width: 1100px; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: left; vertical-align: top; }
canvas { border: 1px solid #999; width: 100%; }
#controls { display: flex; gap: 1em; align-items: center; margin: 0.5em 0; }
#scrub { flex: 1; } #clock { font-variant-numeric: tabular-nums; min-width: 6em; }
img { max-width: 100%; }
"""


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _png(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()


def write_viewer(results: Sequence[EpisodeResult], summaries: list[ModeSummary], out: Path,
                 figures: Sequence[Path] = (), title: str = "HighwayLLM experiment") -> Path:
    """``out/report.html``: Table I, ``figures`` (PNG files, embedded) and the recorded replays."""
    header, rows = table_rows(summaries)
    replays = [r.replay.to_json() for r in results if r.replay is not None]
    # "</" would end the script element early; JSON allows the escaped slash.
    data = json.dumps(replays, separators=(",", ":")).replace("</", "<\\/")
    figs = "".join(f'<figure><img alt="{html.escape(p.stem)}" src="{_png(p)}"><figcaption>{html.escape(p.name)}'
                   "</figcaption></figure>" for p in figures if p.exists())
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title><style>{_STYLE}</style></head>
<body>
<h1>{html.escape(title)}</h1>
<h2>Table I</h2>
{_table(header, rows)}
<h2>Episodes</h2>
<p>Replay of the first episodes of each mode: traffic (red), the ego (black), the path it drove (blue) and the
LLM's waypoints of the decision in force (green). {len(replays)} episodes recorded.</p>
<div id="controls"><select id="episode"></select><button id="play">Play</button>
<input id="scrub" type="range" min="0" max="0" value="0" step="1"><span id="clock"></span></div>
<canvas id="scene" width="1000" height="180"></canvas>
<table id="decision"></table>
<h2>Figures</h2>
{figs or "<p>(none: the experiment ran with --no-figures)</p>"}
<script type="application/json" id="replays">{data}</script>
<script>{_SCRIPT}</script>
</body></html>
"""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
