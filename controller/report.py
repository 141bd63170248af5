"""The session report: ``report.json`` (what happened, machine-readable) and ``report.html``.

``report.json`` holds the visited states, what Pepper said, the gestures, the tablet URLs, one entry
per rep (``index``, ``flagged`` joints, ``tempo``, the ``feedback`` Pepper gave), the user and
whether their profile was saved. ``report.html`` is a self-contained page (images inline) with the
summary, a plot of every rep's per-frame error against ``d_t,pose`` and a skeleton snapshot of each
rep's worst frame, red joints as on the tablet. Both are written atomically.
"""
from __future__ import annotations

import base64
import html
import json
import logging
import math
from pathlib import Path
from typing import Any

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from adapters.overlay import draw_overlay
from adapters.robot import grey_frame
from controller.figures import png_base64
from controller.liveview import RepTrace
from gwr.params import GWRParams
from gwr.store import atomic_write_bytes

logger = logging.getLogger(__name__)

REPORT_JSON, REPORT_HTML = "report.json", "report.html"


def _clean(value: Any) -> Any:
    """JSON-ready copy: NaN/inf become null, numpy scalars plain numbers."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_report(out: Path, report: dict[str, Any], traces: dict[int, RepTrace] | None = None,
                 params: GWRParams | None = None) -> tuple[Path, Path]:
    """Write ``out/report.json`` and ``out/report.html``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    data = _clean(report)
    json_path, html_path = out / REPORT_JSON, out / REPORT_HTML
    atomic_write_bytes(json_path, (json.dumps(data, indent=1, allow_nan=False) + "\n").encode())
    atomic_write_bytes(html_path, render_html(data, traces or {}, params or GWRParams()).encode())
    logger.info("report written to %s and %s", json_path, html_path)
    return json_path, html_path


def rep_plot(traces: dict[int, RepTrace], threshold_px: float, n_reps: int | None = None) -> str | None:
    """Per-rep mean joint error over the rep's frames (base64 PNG), or None without data.

    Only the reps the session counted (the frames after the last one are no rep)."""
    reps = [t for i, t in sorted(traces.items()) if t.d_pose_px and (n_reps is None or i <= n_reps)]
    if not reps:
        return None
    fig, axes = plt.subplots(1, len(reps), figsize=(2.6 * len(reps), 2.4), sharey=True, squeeze=False)
    for ax, trace in zip(axes[0], reps):
        ax.plot(trace.d_pose_px, color="tab:blue", lw=1.2, label="mean joint error")
        ax.plot(trace.red_counts, color="tab:red", lw=0.8, alpha=0.7, label="red joints")
        ax.axhline(threshold_px, color="grey", ls="--", lw=0.8, label="d_t,pose")
        ax.set_title(f"rep {trace.index}", fontsize=9)
        ax.set_xlabel("frame", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("px / count", fontsize=8)
    axes[0][-1].legend(fontsize=6, loc="upper right")
    return png_base64(fig)


def snapshot(trace: RepTrace) -> str | None:
    """The rep's worst frame drawn as on the tablet (base64 PNG), or None."""
    if trace.worst is None:
        return None
    _, keypoints, red = trace.worst
    image = draw_overlay(grey_frame(), np.asarray(keypoints, dtype=np.float64), red, rep=trace.index)
    ok, buf = cv2.imencode(".png", image)
    return base64.b64encode(buf.tobytes()).decode() if ok else None


def reports_of(folder: Path, user: str) -> list[Path]:
    """Session reports under ``folder`` of ``user``: each ``report.json`` naming them and its page."""
    found = []
    for path in sorted(folder.rglob(REPORT_JSON)):
        try:
            report = json.loads(path.read_bytes())
        except (OSError, ValueError) as exc:
            logger.debug("%s: not a readable report (%s)", path, exc)
            continue
        if isinstance(report, dict) and report.get("user") == user:
            found.append(path)
            if (path.parent / REPORT_HTML).is_file():
                found.append(path.parent / REPORT_HTML)
    return found


def render_html(report: dict[str, Any], traces: dict[int, RepTrace], params: GWRParams) -> str:
    """The self-contained summary page."""
    e = html.escape
    s = report.get("summary") or {}
    rows = []
    for rep in report.get("reps", []):
        trace = traces.get(rep["index"])
        snap = snapshot(trace) if trace is not None else None
        img = f'<img alt="rep {rep["index"]}" src="data:image/png;base64,{snap}" width="240">' if snap else ""
        tempo = rep.get("tempo")
        rows.append(f"<tr><td>{rep['index']}</td><td>{e(', '.join(rep['flagged']) or 'none')}</td>"
                    f"<td>{'' if tempo is None else f'{tempo:.2f}'}</td><td>{e(rep['feedback'])}</td><td>{img}</td></tr>")
    plot = rep_plot(traces, params.d_pose_px, len(report.get("reps", [])))
    plot_html = f'<img alt="per-rep error" src="data:image/png;base64,{plot}">' if plot else "<p>no feedback recorded</p>"
    said = "".join(f"<li>{e(t)}</li>" for t in report.get("said", []))
    states = " &rarr; ".join(e(x) for x in report.get("states", []))
    main = s.get("main_issue") or "none"
    progress = s.get("progress_px")
    progress_text = "n/a" if progress is None else f"{progress:+.1f} px mean joint error (first rep to last)"
    errors = "".join(f"<li>{e(x)}</li>" for x in report.get("errors", []))
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Coaching session: {e(str(report.get('user')))}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:70em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;vertical-align:top}}.states{{font-size:85%;color:#444}}</style>
</head><body>
<h1>Coaching session: {e(str(report.get('user')))}</h1>
<p><b>{s.get('reps', len(report.get('reps', [])))}</b> of {s.get('target', '?')} reps,
{s.get('clean_reps', 0)} without an issue; main issue: <b>{e(str(main))}</b>; progress: {e(progress_text)};
profile saved: {'yes' if report.get('profile_saved') else 'no'}.</p>
<h2>Repetitions</h2>
{plot_html}
<table><tr><th>rep</th><th>flagged joints</th><th>tempo</th><th>Pepper said</th><th>worst frame</th></tr>
{''.join(rows)}</table>
<h2>What Pepper said</h2><ol>{said}</ol>
<h2>States</h2><p class="states">{states}</p>
<h2>Tablet</h2><p>{e(', '.join(report.get('tablet', [])) or 'not shown')}</p>
{f'<h2>Problems</h2><ul>{errors}</ul>' if errors else ''}
</body></html>
"""
