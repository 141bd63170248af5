"""Tempo on the real clips, measured: a person's own rep read at the expert's speed, and faster.

For each real clip and its reps 1 and 2, a model is trained on the rep alone
(``controller.commands.train.train_model``, as ``coach feedback`` does) and scores
(``SubnodeGWR.score``) the same rep with the recording's 10 standing frames before it and none or
10 after; then the same rep 1.6 and 2 times as fast (DERIVED: ``tests.real_data.faster``, resampled
in time). Wanted: tempo 1.0 within 5 % and at most one joint flagged, 1.6x ``too_fast``, 2x faster
still. JSON in ``bench/results/real_tempo.json``.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.commands.train import train_model  # noqa: E402
from gwr.params import GWRParams  # noqa: E402
from tests.real_data import clip_names, faster, load  # noqa: E402

import clip_rows  # noqa: E402  (bench/, beside this script)

RESULTS = Path(__file__).parent / "results" / "real_tempo.json"
LEAD_IN = 10
FACTORS = (1.0, 1.6, 2.0)


def measure(name: str, rep: int, tail: int) -> dict[str, Any]:
    clip = load(name)
    model = train_model(clip.rep_keypoints(rep), GWRParams(), fps=clip.fps)
    attempt = clip.rep_keypoints(rep, lead_in=LEAD_IN, tail=tail)
    row: dict[str, Any] = {"clip": name, "rep": rep, "tail": tail}
    for f in FACTORS:
        x = attempt if f == 1.0 else faster(attempt, f)
        score = model.score(x, stamps=np.arange(len(x)) / clip.fps, fps=clip.fps)
        first = score.reps[0] if score.reps else None
        row[f"x{f:g}"] = {"reps": len(score.reps), "tempo": round(first.tempo, 3) if first else None,
                          "too_fast": first.too_fast if first else None, "flagged": len(score.flagged),
                          "scale": round(score.scale, 3)}
    own, fast, fastest = (row[f"x{f:g}"] for f in FACTORS)
    row["ok"] = bool(own["reps"] == 1 and abs(own["tempo"] - 1.0) <= 0.05 and own["flagged"] <= 1
                     and not own["too_fast"] and fast["too_fast"] and fastest["tempo"] > fast["tempo"])
    return row


def _line(r: dict[str, Any]) -> str:
    own, fast, fastest = (r[f"x{f:g}"] for f in FACTORS)
    return (f"{r['clip']:<34} rep {r['rep']} tail {r['tail']:>2}  own {own['tempo']} ({own['flagged']} flagged)  "
            f"1.6x {fast['tempo']} too_fast {fast['too_fast']}  2x {fastest['tempo']}")


def main(argv: list[str] | None = None) -> int:
    return clip_rows.run(__doc__, RESULTS, lambda: [measure(name, rep, tail) for name in clip_names()
                                                    for rep in (1, 2) if rep <= len(load(name).reps)
                                                    for tail in (0, 10) if _has_tail(name, rep, tail)], _line, argv)


def _has_tail(name: str, rep: int, tail: int) -> bool:
    """The recording holds ``tail`` frames after the rep (one UI-PRMD clip stops 9 frames after its last)."""
    clip = load(name)
    return clip.rep(rep).end + tail < len(clip.keypoints)


if __name__ == "__main__":
    raise SystemExit(main())
