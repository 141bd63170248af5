"""What a coaching session keeps: each repetition as the session judged it, the session's record
(the material of ``report.json`` and of the user's history) and the summary Pepper says at the end.

A repetition's issues are the body-part groups (:data:`gwr.body25.GROUPS`) of the joints red in at
least ``coaching.issue_fraction`` of its frames, and "tempo" when the service said it was the
issue; its dominant issue is the service's (one rule, :mod:`gwr.verdict`). The session corrects an
issue once it was an issue in ``coaching.correct_after`` reps in a row (:func:`persistent_issue`);
its main issue is the most frequent dominant one (:func:`main_issue`).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from behaviours.schema import ISSUES
from gwr.body25 import GROUPS, INDEX
from gwr.messages import RepDone

ISSUE_ORDER = ISSUES  # ties between issues go to the first in this order


@dataclass
class RepRecord:
    """One repetition as the session judged it."""

    index: int
    flagged: list[str]  # joints red in at least coaching.issue_fraction of the rep's frames
    issues: list[str]  # body-part groups of the flagged joints (and "tempo" when it was the issue)
    dominant: str | None
    tempo: float
    mean_error_px: float | None
    red_fraction: dict[str, float]
    feedback: list[str] = field(default_factory=list)  # what Pepper said about it
    group_error_px: dict[str, float | None] = field(default_factory=dict)  # per body-part group, mean joint error
    duration_s: float | None = None

    def to_report(self) -> dict[str, Any]:
        return {"index": self.index, "flagged": self.flagged, "issues": self.issues, "dominant": self.dominant,
                "tempo": self.tempo, "mean_error_px": self.mean_error_px, "group_error_px": self.group_error_px,
                "duration_s": self.duration_s, "feedback": " ".join(self.feedback)}


@dataclass
class SessionRecord:
    """Everything a session did, in order: the material of report.json."""

    user: str
    exercise: str = "squat"
    states: list[str] = field(default_factory=list)
    said: list[str] = field(default_factory=list)
    gestures: list[dict[str, Any]] = field(default_factory=list)
    tablet: list[str] = field(default_factory=list)
    reps: list[RepRecord] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    profile_saved: bool = False
    enrollment: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    errors: list[str] = field(default_factory=list)

    def to_report(self) -> dict[str, Any]:
        return {"states": list(self.states), "said": list(self.said), "gestures": list(self.gestures),
                "tablet": list(self.tablet), "reps": [r.to_report() for r in self.reps], "user": self.user,
                "exercise": self.exercise,
                "profile_saved": self.profile_saved, "enrollment": self.enrollment, "summary": self.summary,
                "errors": list(self.errors)}


def rep_verdict(event: RepDone | Mapping[str, Any], index: int, issue_fraction: float) -> RepRecord:
    """One ``rep_done`` event (typed, or its payload) as the session judges it: the joints red in at
    least ``issue_fraction`` of the rep's frames and their groups are its issues (how persistent an
    issue must be for Pepper to speak of it, the designer's choice); the dominant issue is the
    service's (one rule, :mod:`gwr.verdict`) when it is one of them, or the rep's tempo."""
    if not isinstance(event, RepDone):
        event = RepDone.from_fields(dict(event))
    red_fraction = {name: j.red_fraction for name, j in event.joints.items()}
    flagged = [name for name in INDEX if red_fraction.get(name, 0.0) >= issue_fraction]
    issues = [g for g in GROUPS if any(j in flagged for j in GROUPS[g])]
    dominant = event.dominant_issue
    if dominant == "tempo":
        issues.append("tempo")
    elif dominant not in issues:
        dominant = None
    joint_error = {name: j.mean_error_px for name, j in event.joints.items() if j.mean_error_px is not None}
    errors = list(joint_error.values())
    group_error = {}
    for group, names in GROUPS.items():
        seen = [joint_error[n] for n in names if n in joint_error]
        group_error[group] = round(sum(seen) / len(seen), 3) if seen else None
    return RepRecord(index=index, flagged=flagged, issues=issues, dominant=dominant, tempo=event.tempo,
                     mean_error_px=round(sum(errors) / len(errors), 3) if errors else None,
                     red_fraction=red_fraction, group_error_px=group_error, duration_s=event.duration_s)


def main_issue(reps: list[RepRecord]) -> tuple[str | None, int]:
    """The most frequent dominant issue over ``reps`` (ties: the first in ``ISSUE_ORDER``) and the
    number of reps it dominated; (None, 0) without one."""
    counts: dict[str, int] = {}
    for r in reps:
        if r.dominant is not None:
            counts[r.dominant] = counts.get(r.dominant, 0) + 1
    if not counts:
        return None, 0
    main = max(counts, key=lambda i: (counts[i], -ISSUE_ORDER.index(i)))
    return main, counts[main]


def persistent_issue(reps: list[RepRecord], n: int) -> str | None:
    """The dominant issue of the last rep if it was an issue in each of the last ``n`` reps (else
    the first such issue in ``ISSUE_ORDER``); None when no issue persisted that long."""
    recent = reps[-n:]
    if not recent or len(recent) < n:
        return None
    persistent = [i for i in ISSUE_ORDER if all(i in r.issues for r in recent)]
    if not persistent:
        return None
    last = recent[-1]
    return last.dominant if last.dominant in persistent else persistent[0]


def summarize(reps: list[RepRecord], target: int) -> dict[str, Any]:
    """Reps done, the main issue (the most frequent dominant issue over the reps) and the progress
    since the first rep (its mean joint error minus the last one's)."""
    main, main_reps = main_issue(reps)
    first = reps[0].mean_error_px if reps else None
    last = reps[-1].mean_error_px if reps else None
    progress = round(first - last, 3) if first is not None and last is not None else None
    return {"reps": len(reps), "target": target, "main_issue": main, "main_issue_reps": main_reps,
            "clean_reps": sum(1 for r in reps if not r.issues),
            "first_rep_error_px": first, "last_rep_error_px": last, "progress_px": progress}


def summary_line(summary: Mapping[str, Any]) -> str:
    """The tablet's last line: "5 reps, main issue: arms, error 2.1 -> 1.4 px"."""
    parts = [f"{summary['reps']} reps"]
    parts.append(f"main issue: {summary['main_issue']}" if summary["main_issue"] else "no issue")
    if summary["progress_px"] is not None:
        parts.append(f"error {summary['first_rep_error_px']:.1f} -> {summary['last_rep_error_px']:.1f} px")
    return ", ".join(parts)
