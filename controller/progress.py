"""A user's progress across sessions: the HTML page of ``coach history USER --out FILE.html``.

Self-contained (the plots are inline PNGs). One figure per exercise, sessions in time order:
reps done with the flagged ones, the share of flagged reps, the mean joint error per body-part
group, and the tempo of every rep (1 = the expert's; the session's mean joined by a line).
"""
from __future__ import annotations

import html
import logging
from collections.abc import Sequence

from controller.figures import plt, png_base64
from gwr.body25 import GROUPS
from gwr.history import SessionEntry, UserHistory

logger = logging.getLogger(__name__)


def _labels(sessions: Sequence[SessionEntry]) -> list[str]:
    """``1\\n03-01 09:30``: the session's number and its date (UTC)."""
    return [f"{i}\n{s.date[5:10]} {s.date[11:16]}" for i, s in enumerate(sessions, 1)]


def progress_plot(sessions: Sequence[SessionEntry]) -> str | None:
    """The four panels for sessions of one exercise (base64 PNG), or None without sessions."""
    if not sessions:
        return None
    x = list(range(1, len(sessions) + 1))
    fig, axes = plt.subplots(2, 2, figsize=(max(7.0, 0.6 * len(x) + 4), 5.6), squeeze=False)
    (reps_ax, share_ax), (error_ax, tempo_ax) = axes
    reps = [s.reps for s in sessions]
    flagged = [s.flagged_reps for s in sessions]
    reps_ax.bar(x, reps, color="tab:green", label="reps")
    reps_ax.bar(x, flagged, color="tab:red", label="flagged")
    reps_ax.set_title("reps per session", fontsize=9)
    reps_ax.legend(fontsize=7)
    share_ax.plot(x, [100.0 * f / r if r else 0.0 for f, r in zip(flagged, reps)], "o-", color="tab:red")
    share_ax.set_ylim(-5, 105)
    share_ax.set_title("flagged reps (%)", fontsize=9)
    for group in GROUPS:
        values = [s.group_error_px.get(group) for s in sessions]
        if any(v is not None for v in values):
            error_ax.plot(x, [float("nan") if v is None else v for v in values], "o-", ms=3, label=group)
    error_ax.set_title("mean joint error per group (px)", fontsize=9)
    error_ax.legend(fontsize=6)
    for i, s in zip(x, sessions):
        tempo_ax.scatter([i] * len(s.tempo), s.tempo, s=10, color="tab:blue", alpha=0.6)
    means = [sum(s.tempo) / len(s.tempo) if s.tempo else float("nan") for s in sessions]
    tempo_ax.plot(x, means, "-", color="tab:blue", lw=1)
    tempo_ax.axhline(1.0, color="grey", ls="--", lw=0.8)
    tempo_ax.set_title("tempo per rep (1 = the expert's)", fontsize=9)
    for ax in axes.flat:
        ax.set_xticks(x, _labels(sessions), fontsize=6)
        ax.tick_params(axis="y", labelsize=7)
    fig.tight_layout()
    return png_base64(fig)


def _row(s: SessionEntry) -> str:
    e = html.escape
    tempo = f"{sum(s.tempo) / len(s.tempo):.2f}" if s.tempo else ""
    groups = ", ".join(f"{g} {v:.1f}" for g, v in s.group_error_px.items() if v is not None)
    return (f"<tr><td>{e(s.date)}</td><td>{e(s.exercise)}</td><td>{e(s.source)}</td><td>{s.reps}</td>"
            f"<td>{s.flagged_reps}</td><td>{e(s.dominant_issue or 'none')}</td><td>{tempo}</td>"
            f"<td>{e(groups)}</td></tr>")


def progress_page(history: UserHistory) -> str:
    """The page: per exercise, the plot; then every session in a table."""
    e = html.escape
    sessions = history.sessions
    exercises = list(dict.fromkeys(s.exercise for s in sessions))
    parts = []
    for exercise in exercises:
        mine = [s for s in sessions if s.exercise == exercise]
        plot = progress_plot(mine)
        parts.append(f"<h2>{e(exercise)}: {len(mine)} session{'s' if len(mine) != 1 else ''}</h2>"
                     f'<img alt="progress in {e(exercise)}" src="data:image/png;base64,{plot}">')
    aside = (f"<p>{history.set_aside} record(s) could not be read and were set aside; "
             f"{history.newer} of a newer format were skipped.</p>" if history.set_aside or history.newer else "")
    span = f"{e(sessions[0].date)} to {e(sessions[-1].date)}" if sessions else "no sessions yet"
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Progress: {e(history.user)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:70em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;vertical-align:top}}</style>
</head><body>
<h1>Progress: {e(history.user)}</h1>
<p><b>{len(sessions)}</b> session{'s' if len(sessions) != 1 else ''}, {span}.</p>
{aside}
{''.join(parts)}
<h2>Sessions</h2>
<table><tr><th>date (UTC)</th><th>exercise</th><th>from</th><th>reps</th><th>flagged</th><th>main issue</th>
<th>mean tempo</th><th>mean joint error per group (px)</th></tr>
{''.join(_row(s) for s in sessions)}</table>
</body></html>
"""
