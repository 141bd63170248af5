"""The feedback on every UI-PRMD subject, none of them tuned on: the issue's targets, per person.

For each subject with a ``tests/data/real/uiprmd_deep_squat_sNN`` clip, ``coach feedback``'s own
path (``controller.commands.feedback.score_performance`` on the keypoints fitted to the coach's
frame, as the command reads them) scores, with the subject's rep 1 as the reference:

- (a) rep 1 itself after the recording's 10 standing frames: joints flagged (wanted: at most 1);
- (b) reps 2 and 3 after their 10 standing frames: joints flagged (at most 1), tempo, not too fast;
- (c) rep 1 twice as fast (DERIVED: every other frame of the rep, after the same 10 standing
  frames): reported faster (``too_fast`` or tempo >= 1.3);
- (d) the whole recording: 3 reps found, and 2 once rep 1 (the reference) is cut off;
- (e) each rep of the subject's "incorrect" set (10 standing frames before and up to 10 after), when the
  clip is there: the torso or the hips flagged;
- (f) rep 1 turned back at 30-90 % of its depth (DERIVED: ``tests.real_data.turned_back``, the
  person's own poses down to that depth and back up the same way): reps found and joints flagged
  at each share. Wanted: at half the depth, a rep with the hips flagged (a squat not deep enough).

Prints a table and one line per target (how many subjects meet it); JSON in
``bench/results/real_subjects.json``.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from adapters.coach_frame import fit_keypoints  # noqa: E402
from controller.commands.feedback import score_performance  # noqa: E402
from gwr.params import GWRParams  # noqa: E402
from tests.real_data import clip_names, every_other_frame, load, turned_back  # noqa: E402
from tests.real_targets import FASTER_TEMPO, LEAD_IN, MAX_FLAGGED, TORSO_OR_HIPS  # noqa: E402

import clip_rows  # noqa: E402  (bench/, beside this script)

RESULTS = Path(__file__).parent / "results" / "real_subjects.json"
PREFIX = "uiprmd_deep_squat_s"
TARGETS = ("a_own_rep", "b_next_reps", "c_twice_as_fast", "d_reps_counted", "e_incorrect_flags_torso_or_hips",
           "f_turned_back")
SHARES = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
HIPS = ("MidHip", "RHip", "LHip")


def subjects() -> list[str]:
    """The correct-set clips of every UI-PRMD subject shipped, in subject order."""
    return [n for n in clip_names() if n.startswith(PREFIX) and not n.endswith("_incorrect")]


def feedback(reference: np.ndarray, attempt: np.ndarray) -> dict[str, Any]:
    """What ``coach feedback --reference R --attempt A`` finds: flagged joints and the reps."""
    params = GWRParams().validate()
    ref, att = (fit_keypoints(k, what, params.width, params.height)[0] for k, what in
                ((reference, "reference"), (attempt, "attempt")))
    score, _ = score_performance(ref, att, None, params)
    return {"flagged": list(score.flagged),
            "reps": [{"start": r.start_frame, "end": r.end_frame, "tempo": round(r.tempo, 3), "too_fast": r.too_fast}
                     for r in score.reps]}


def _first_rep(result: dict[str, Any]) -> dict[str, Any]:
    return result["reps"][0] if result["reps"] else {"tempo": None, "too_fast": None}


def measure(name: str) -> dict[str, Any]:
    clip = load(name)
    reference = clip.rep_keypoints(1)
    row: dict[str, Any] = {"subject": name[len(PREFIX) - 1:], "clip": name}
    own = feedback(reference, clip.rep_keypoints(1, lead_in=LEAD_IN))
    row["a_own_rep"] = {"flagged": own["flagged"], "reps": len(own["reps"]), "tempo": _first_rep(own)["tempo"]}
    row["a_ok"] = len(own["flagged"]) <= MAX_FLAGGED and len(own["reps"]) == 1
    nxt = {rep: feedback(reference, clip.rep_keypoints(rep, lead_in=LEAD_IN)) for rep in (2, 3)}
    row["b_next_reps"] = {str(rep): {"flagged": r["flagged"], "reps": len(r["reps"]), **{
        k: _first_rep(r)[k] for k in ("tempo", "too_fast")}} for rep, r in nxt.items()}
    row["b_ok"] = all(len(r["flagged"]) <= MAX_FLAGGED and len(r["reps"]) == 1 and not _first_rep(r)["too_fast"]
                      for r in nxt.values())
    rep1 = clip.rep_keypoints(1, lead_in=LEAD_IN)
    fast = feedback(reference, np.concatenate([rep1[:LEAD_IN], every_other_frame(rep1[LEAD_IN:])]))
    first = _first_rep(fast)
    row["c_twice_as_fast"] = {"reps": len(fast["reps"]), "tempo": first["tempo"], "too_fast": first["too_fast"],
                              "flagged": fast["flagged"]}
    row["c_ok"] = bool(fast["reps"]) and (first["too_fast"] is True or (first["tempo"] or 0) >= FASTER_TEMPO)
    after = clip.reps[0].end + 1
    whole, rest = (feedback(reference, k) for k in (clip.keypoints.copy(), clip.frames(after, len(clip.keypoints) - 1)))
    row["d_reps_counted"] = {"whole": [(r["start"], r["end"]) for r in whole["reps"]],
                             "after_rep_1": [(r["start"] + after, r["end"] + after) for r in rest["reps"]],
                             "annotated": [(r.start, r.end) for r in clip.reps],
                             "flagged": [len(whole["flagged"]), len(rest["flagged"])]}
    row["d_ok"] = len(whole["reps"]) == len(clip.reps) and len(rest["reps"]) == len(clip.reps) - 1
    incorrect = f"{name}_incorrect"
    if incorrect in clip_names():
        bad = load(incorrect)
        got = {str(r.index): feedback(reference, bad.rep_keypoints(
            r.index, lead_in=LEAD_IN, tail=min(LEAD_IN, len(bad.keypoints) - 1 - r.end))) for r in bad.reps}
        row["e_incorrect_flags_torso_or_hips"] = {k: {"flagged": len(v["flagged"]), "reps": len(v["reps"]),
                                                      "torso_or_hips": [j for j in TORSO_OR_HIPS if j in v["flagged"]]}
                                                  for k, v in got.items()}
        row["e_ok"] = all(v["torso_or_hips"] for v in row["e_incorrect_flags_torso_or_hips"].values())
    else:
        row["e_incorrect_flags_torso_or_hips"], row["e_ok"] = None, None
    turned = {f"{share:g}": feedback(reference, turned_back(rep1, share, LEAD_IN)) for share in SHARES}
    row["f_turned_back"] = {k: {"reps": len(v["reps"]), "flagged": len(v["flagged"]),
                                "hips": [j for j in HIPS if j in v["flagged"]]} for k, v in turned.items()}
    half = row["f_turned_back"]["0.5"]
    row["f_ok"] = half["reps"] == 1 and bool(half["hips"])
    row["ok"] = bool(row["a_ok"] and row["b_ok"] and row["c_ok"] and row["d_ok"] and row["e_ok"] is not False
                     and row["f_ok"])
    return row


def _line(r: dict[str, Any]) -> str:
    a, b, c, d, e, f = (r[t] for t in TARGETS)
    nxt = " ".join(f"{len(v['flagged'])}j/{v['tempo']}{'!' if v['too_fast'] else ''}" for v in b.values())
    inc = "-" if e is None else " ".join(f"{v['flagged']}j{'+' if v['torso_or_hips'] else '-'}" for v in e.values())
    return (f"s{r['subject'][1:]:<3} (a) {len(a['flagged'])}j tempo {a['tempo']}  (b) {nxt}  "
            f"(c) tempo {c['tempo']} too_fast {c['too_fast']}  (d) {len(d['whole'])}/{len(d['after_rep_1'])} reps  "
            f"(e) {inc}  (f) " + " ".join(f"{k}:{v['reps']}r/{v['flagged']}j" for k, v in f.items()))


def _summary(rows: list[dict[str, Any]]) -> None:
    for key, what in (("a", "own rep after a 10-frame lead-in flags <= 1 joint"),
                      ("b", "reps 2 and 3 against rep 1 flag <= 1 joint, not too fast"),
                      ("c", "rep 1 twice as fast reported faster"),
                      ("d", "3 reps counted, 2 after the reference"),
                      ("e", "every incorrect rep flags the torso or the hips"),
                      ("f", "rep 1 turned back at half its depth: a rep, the hips flagged")):
        had = [r for r in rows if r[f"{key}_ok"] is not None]
        print(f"({key}) {what}: {sum(bool(r[f'{key}_ok']) for r in had)} of {len(had)} subjects")


def main(argv: list[str] | None = None) -> int:
    rows: list[dict[str, Any]] = []

    def measure_rows() -> list[dict[str, Any]]:
        rows.extend(measure(name) for name in subjects())
        return rows

    status = clip_rows.run(__doc__, RESULTS, measure_rows, _line, argv)
    _summary(rows)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
