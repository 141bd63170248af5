"""Issue 10 (item 8) and issue 12 targets on the real recordings, as checks that say what they found.

Each ``check_*`` function runs the public ``coach`` command line on clips of ``tests/data/real/``
and returns a :class:`Result`; ``tests/test_real_recordings.py`` asserts the ones the clips can
check. ``python -m tests.real_targets`` prints every target's state.

Targets (from the issues), and the clips they use:

- a person's own rep after a 10-frame lead-in flags at most 1 joint (the rep itself, and the same
  person's next rep, against rep 1 as the reference);
- a rep twice as fast is reported faster: ``reps[].too_fast`` or ``tempo`` >= 1.3. No clip has a
  real faster rep by the same person, so the faster rep is DERIVED (every second frame of rep 2);
- a multi-rep video is counted right: all its complete reps, one fewer when rep 1 is the
  reference (the issue's "3-rep home video gives 3 reps" needs a 3-rep clip, which we lack);
- ``coach record`` finds the reps of a home video and 1 rep in a 1-rep gym video (the issue's
  "3 squats and walking off" needs a clip with both, which we lack: ``tests/test_record_video.py``
  renders one);
- a visible forward lean flags the torso or the hips: on the UI-PRMD clips' real leans (below), and
  on the video clips with a DERIVED lean (``tests.real_data.forward_lean``: the person's own rep 1
  with the upper body pitched forward about the mid hip, growing to ``LEAN_DEG`` at the bottom,
  projected for the clip's view), against rep 1 (or their ``coach record`` demonstration) as the
  reference; in the trunk-plane projection (default) and the flat one (``cos θ`` only, the least
  visible), with the smallest lean that flags the torso found by a sweep.

Subjects 4-10 of UI-PRMD (``MOCAP_NEW``, added after the figures on subjects 1-3 were set) add the
own-rep, next-rep and 3-rep checks on seven more people (``bench/bench_real_subjects.py`` measures
every target on all ten). The UI-PRMD motion-capture clips (keypoints of a frontal virtual camera, no video) add: the own-rep
and next-rep checks on two more people; a recording with three complete reps counted (3 reps,
and 2 once rep 1, the reference, is cut off); a forward lean (two people's "incorrect" squats,
which also bring the knees in and lower the arms; subject 3's also go less deep) against their
own correct rep 1; and, with another subject's rep 1 as the reference, a subject's rep 1 (after
its lead-in) as their baseline (``coach feedback --baseline``): that very recording scored against
the subnodes it made flags nothing and finds its rep where it is annotated, their rep 2 flags at
most 1 joint, and their forward-leaning rep still flags the torso or the hips.
"""
from __future__ import annotations

import contextlib
import io
import itertools
import json
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.cli import main
from tests import real_data
from tests.real_data import Clip, every_other_frame, load, write

HOME, GYM, GYM_1REP = "cdc_half_squat_home", "fitnessscape_back_squat_gym", "fitnessscape_back_squat_gym_1rep"
MOCAP_S01, MOCAP_S02, MOCAP_S03 = "uiprmd_deep_squat_s01", "uiprmd_deep_squat_s02", "uiprmd_deep_squat_s03"
MOCAP_SUBJECTS = (MOCAP_S01, MOCAP_S02, MOCAP_S03)
MOCAP_NEW = tuple(f"uiprmd_deep_squat_s{n:02d}" for n in range(4, 11))  # added later, not tuned on
MOCAP_LEAN = {MOCAP_S02: "uiprmd_deep_squat_s02_incorrect", MOCAP_S03: "uiprmd_deep_squat_s03_incorrect"}
TORSO_OR_HIPS = ("Neck", "RShoulder", "LShoulder", "MidHip", "RHip", "LHip")
LEAD_IN = 10
MAX_FLAGGED = 1
FASTER_TEMPO = 1.3
LEAN_DEG = 30.0  # the derived lean at the bottom of the rep: a person who folds forward
MAX_LEAN_SWEPT = 45
LEAN_LEAD_IN = LEAD_IN  # the attempt's standing lead-in, also where the lean's standing pose is taken
REP_PLACE_SHARE = 0.15  # a rep found within this share of its length of where it is annotated


@dataclass
class Result:
    """A target's outcome: ``status`` is "pass", "fail" or "no data" (no clip to check it on)."""

    target: str
    status: str
    detail: str
    data: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.status == "pass"


def _coach(*args: str | Path) -> tuple[int, str]:
    """Run ``coach ARGS`` in this process; its exit status and what it printed."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        try:
            status = main([str(a) for a in args])
        except SystemExit as exc:  # argparse: an unknown command or option
            status = exc.code if isinstance(exc.code, int) else 2
    return status, out.getvalue()


def feedback(reference: np.ndarray, attempt: np.ndarray, *extra: str) -> dict[str, Any]:
    """``coach feedback --reference R --attempt A --out F`` on keypoint arrays; the JSON it wrote."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        out = root / "result.json"
        status, printed = _coach("feedback", "--reference", write(root / "reference", reference),
                                 "--attempt", write(root / "attempt", attempt), "--out", out, *extra)
        if status != 0:
            raise RuntimeError(f"coach feedback exited {status}: {printed.strip()[-300:]}")
        return json.loads(out.read_text(encoding="utf-8"))


def baseline_feedback(reference: np.ndarray, attempt: np.ndarray, baseline: np.ndarray) -> dict[str, Any]:
    """``coach feedback --reference R --attempt A --baseline B``: the attempt on the baseline's subnodes."""
    with tempfile.TemporaryDirectory() as tmp:
        return feedback(reference, attempt, "--baseline", str(write(Path(tmp) / "baseline", baseline)))


def _rep_summary(result: dict[str, Any]) -> str:
    reps = result.get("reps")
    if reps is None:
        return "no reps in the JSON"
    return f"{len(reps)} reps " + ", ".join(
        f"[{r.get('start_frame')}-{r.get('end_frame')} tempo {r.get('tempo')} too_fast {r.get('too_fast')}]"
        for r in reps)


def _flag_check(name: str, reference: np.ndarray, attempt: np.ndarray, what: str) -> Result:
    result = feedback(reference, attempt)
    flagged = result["flagged"]
    status = "pass" if len(flagged) <= MAX_FLAGGED else "fail"
    return Result(name, status, f"{what}: {len(flagged)} joints flagged ({', '.join(flagged) or 'none'}); "
                                f"{_rep_summary(result)}", {"flagged": flagged, "reps": result.get("reps")})


def check_own_rep_after_lead_in(clip: str = HOME, rep: int = 1) -> Result:
    """The reference rep itself, with the recording's own 10 standing frames in front."""
    c = load(clip)
    return _flag_check(f"own rep after lead-in ({clip} rep {rep})", c.rep_keypoints(rep),
                       c.rep_keypoints(rep, lead_in=LEAD_IN), f"rep {rep} vs itself after {LEAD_IN} standing frames")


def check_next_rep_after_lead_in(clip: str = HOME) -> Result:
    """Rep 2 (with its lead-in) scored against rep 1 of the same person."""
    c = load(clip)
    return _flag_check(f"same person's next rep ({clip})", c.rep_keypoints(1), c.rep_keypoints(2, lead_in=LEAD_IN),
                       f"rep 2 after {LEAD_IN} standing frames vs rep 1")


def _tempo_of(result: dict[str, Any]) -> tuple[float | None, bool | None]:
    reps = result.get("reps") or []
    if not reps:
        return None, None
    rep = max(reps, key=lambda r: (r.get("end_frame") or 0) - (r.get("start_frame") or 0))
    return rep.get("tempo"), rep.get("too_fast")


def check_faster_rep_reported_faster(clip: str = HOME) -> Result:
    """Rep 2 at twice its speed (DERIVED: every second frame) against rep 1; and at its own speed."""
    c = load(clip)
    reference, attempt = c.rep_keypoints(1), c.rep_keypoints(2, lead_in=LEAD_IN)
    normal, fast = feedback(reference, attempt), feedback(reference, every_other_frame(attempt))
    (t_normal, f_normal), (t_fast, f_fast) = _tempo_of(normal), _tempo_of(fast)
    name = f"twice as fast reported faster ({clip}, derived)"
    if t_fast is None:
        return Result(name, "fail", f"no reps in the JSON (own speed: {_rep_summary(normal)})",
                      {"flagged_fast": fast["flagged"], "flagged_normal": normal["flagged"]})
    ok = (f_fast is True or t_fast >= FASTER_TEMPO) and f_normal is not True
    return Result(name, "pass" if ok else "fail",
                  f"own speed: tempo {t_normal} too_fast {f_normal}; twice as fast: tempo {t_fast} too_fast {f_fast}",
                  {"tempo": t_normal, "tempo_fast": t_fast})


def check_reps_counted(clip: str = HOME) -> Result:
    """The whole recording as the attempt, rep 1 as the reference: every complete rep is found."""
    c = load(clip)
    result = feedback(c.rep_keypoints(1), c.keypoints.copy())
    expected = [(r.start, r.end) for r in c.reps]
    found = result.get("reps")
    name = f"reps counted ({clip}: {len(expected)} complete reps)"
    if found is None:
        return Result(name, "fail", f"no reps in the JSON; flagged {len(result['flagged'])} joints",
                      {"flagged": result["flagged"]})
    got = [(r.get("start_frame"), r.get("end_frame")) for r in found]
    return Result(name, "pass" if len(got) == len(expected) else "fail", f"expected {expected}, found {got}",
                  {"found": got})


def _record(clip: Clip) -> Result:
    """``coach record --from VIDEO --json`` on a clip's video: the reps it finds beside the annotated ones."""
    name = f"coach record finds {len(clip.reps)} rep(s) ({clip.name})"
    with tempfile.TemporaryDirectory() as tmp:
        status, printed = _coach("record", "--exercise", "squat", "--from", clip.video,
                                 "--model", Path(tmp) / "model.npz", "--json")
    if status != 0:
        return Result(name, "fail", f"exit {status}: {printed.strip().splitlines()[-1] if printed.strip() else ''}")
    try:
        result = json.loads(printed[printed.index("{"):printed.rindex("}") + 1])
        found = result["reps_found"]
    except (ValueError, KeyError) as exc:
        return Result(name, "fail", f"no reps_found in the output ({exc})")
    spans = [(r["start_frame"], r["end_frame"]) for r in result.get("reps", [])]
    return Result(name, "pass" if found == len(clip.reps) else "fail",
                  f"reps_found {found} {spans}, annotated {[(r.start, r.end) for r in clip.reps]}; "
                  f"consistency {result.get('consistency_px')} px",
                  {"reps_found": found, "spans": spans, "result": result})


def check_record_home_video() -> Result:
    return _record(load(HOME))


def check_record_gym_one_rep() -> Result:
    return _record(load(GYM_1REP))


def check_three_rep_home_video() -> Result:
    return Result("3-rep home video gives 3 reps", "no data",
                  "no clip with 3 complete reps; cdc_half_squat_home has 2 and a third cut off")


def leaning_rep(clip: str, lean_deg: float, *, flat: bool = False) -> np.ndarray:
    """Rep 1 after its 10-frame lead-in with a DERIVED forward lean of ``lean_deg`` at the bottom,
    projected for the clip's view as measured on the rep itself (:func:`tests.real_data.measured_view`)."""
    c = load(clip)
    attempt = c.rep_keypoints(1, lead_in=LEAN_LEAD_IN)
    standing = np.median(attempt[:LEAN_LEAD_IN], axis=0)
    view = real_data.measured_view(attempt, standing)
    return real_data.forward_lean(attempt, lean_deg, view, standing=standing, flat=flat)


def check_forward_lean(clip: str = HOME, lean_deg: float = LEAN_DEG, *, flat: bool = False) -> Result:
    """Rep 1 leaning forward (DERIVED) against rep 1: the torso or the hips flagged, and the same rep
    without the lean flags at most ``MAX_FLAGGED`` joints (so the lean is what is flagged)."""
    reference = load(clip).rep_keypoints(1)
    model = "flat" if flat else "trunk plane"
    name = f"visible forward lean flags the torso or the hips ({clip}, {lean_deg:g} deg, {model}, derived)"
    lean, control = feedback(reference, leaning_rep(clip, lean_deg, flat=flat)), feedback(reference, leaning_rep(clip, 0.0))
    hit = [j for j in lean["flagged"] if j in TORSO_OR_HIPS]
    reps = lean.get("reps") or []
    dominant = [r.get("dominant_issue") for r in reps]
    ok = bool(hit) and len(control["flagged"]) <= MAX_FLAGGED
    return Result(name, "pass" if ok else "fail",
                  f"leaning: {len(lean['flagged'])} joints flagged ({', '.join(lean['flagged']) or 'none'}), torso/hips "
                  f"{hit or 'none'}, dominant issue {dominant}; without the lean: {len(control['flagged'])} flagged",
                  {"flagged": lean["flagged"], "torso_or_hips": hit, "dominant": dominant,
                   "control_flagged": control["flagged"], "reps": reps})


def demonstration_feedback(clip: str, attempts: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """``coach record`` on the clip's keypoints (its reps' consensus learnt as the exercise), then
    ``coach feedback --model`` on each attempt: the JSON of each, by its key."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        model = root / "model.npz"
        status, printed = _coach("record", "--exercise", "squat", "--from", load(clip).keypoint_dir, "--model", model)
        if status != 0:
            raise RuntimeError(f"coach record exited {status}: {printed.strip()[-300:]}")
        results = {}
        for key, attempt in attempts.items():
            out = root / f"{key}.json"
            status, printed = _coach("feedback", "--model", model, "--attempt", write(root / key, attempt), "--out", out)
            if status != 0:
                raise RuntimeError(f"coach feedback exited {status}: {printed.strip()[-300:]}")
            results[key] = json.loads(out.read_text(encoding="utf-8"))
        return results


def check_forward_lean_against_demonstration(clip: str = HOME, lean_deg: float = LEAN_DEG) -> Result:
    """As :func:`check_forward_lean`, the reference the person's ``coach record`` demonstration of the
    whole clip; rep 1 with 10 frames after it, and cut on its last annotated frame (one rep in each)."""
    c = load(clip)
    rep = c.rep_keypoints(1, lead_in=LEAN_LEAD_IN, tail=LEAN_LEAD_IN)
    standing = np.median(rep[:LEAN_LEAD_IN], axis=0)
    leaning = real_data.forward_lean(rep, lean_deg, real_data.measured_view(rep, standing), standing=standing)
    cut = rep[:len(rep) - LEAN_LEAD_IN]  # the recording stops on the rep's last annotated frame
    got = demonstration_feedback(clip, {"lean": leaning, "control": rep, "cut": cut})
    lean, control = got["lean"], got["control"]
    hit = [j for j in lean["flagged"] if j in TORSO_OR_HIPS]
    ok = (bool(hit) and len(control["reps"]) == len(lean["reps"]) == len(got["cut"]["reps"]) == 1
          and len(control["flagged"]) <= MAX_FLAGGED)
    return Result(f"visible forward lean flags the torso or the hips ({clip}, {lean_deg:g} deg, against the "
                  f"coach record demonstration, derived)", "pass" if ok else "fail",
                  f"leaning: {len(lean['flagged'])} joints flagged ({', '.join(lean['flagged']) or 'none'}), "
                  f"{_rep_summary(lean)}; without the lean: {len(control['flagged'])} flagged, {_rep_summary(control)}; "
                  f"cut on the rep's last frame: {_rep_summary(got['cut'])}",
                  {"flagged": lean["flagged"], "torso_or_hips": hit, "control_flagged": control["flagged"],
                   "reps": lean["reps"], "control_reps": control["reps"]})


def check_smallest_lean_flagged(clip: str = HOME, *, flat: bool = False) -> Result:
    """The smallest DERIVED lean (whole degrees at the bottom) that flags any joint, and the torso or hips."""
    reference = load(clip).rep_keypoints(1)
    model = "flat" if flat else "trunk plane"
    first_any = first_torso = None
    for angle in range(MAX_LEAN_SWEPT + 1):
        flagged = feedback(reference, leaning_rep(clip, float(angle), flat=flat))["flagged"]
        if flagged and first_any is None:
            first_any = angle
        if any(j in TORSO_OR_HIPS for j in flagged):
            first_torso = angle
            break
    ok = first_torso is not None and first_torso <= LEAN_DEG and first_torso > 0
    return Result(f"smallest forward lean flagged ({clip}, {model}, derived)", "pass" if ok else "fail",
                  f"first flagged at {first_any} deg, the torso or hips at {first_torso} deg "
                  f"(swept 0..{MAX_LEAN_SWEPT} deg in 1 deg steps)", {"any": first_any, "torso": first_torso})


def check_three_rep_recording(clip: str = MOCAP_S01) -> Result:
    """A recording with 3 complete reps gives 3 reps; 2 when rep 1 (the reference) is cut off."""
    c = load(clip)
    reference, after = c.rep_keypoints(1), c.reps[0].end + 1
    whole, rest = feedback(reference, c.keypoints.copy()), feedback(reference, c.frames(after, len(c.keypoints) - 1))
    got = [[(r.get("start_frame"), r.get("end_frame")) for r in (res.get("reps") or [])] for res in (whole, rest)]
    expected = [[(r.start, r.end) for r in c.reps], [(r.start - after, r.end - after) for r in c.reps[1:]]]
    ok = [len(g) for g in got] == [len(e) for e in expected]
    return Result(f"3-rep recording gives 3 reps, 2 after the reference rep ({clip}, motion capture)",
                  "pass" if ok else "fail",
                  f"whole: expected {expected[0]}, found {got[0]} ({len(whole['flagged'])} joints flagged); "
                  f"after rep 1: expected {expected[1]}, found {got[1]} ({len(rest['flagged'])} joints flagged)",
                  {"found": got, "expected": expected, "flagged": [whole["flagged"], rest["flagged"]]})


def check_forward_lean_mocap(clip: str = MOCAP_S02, tail: int = LEAD_IN) -> Result:
    """The same person's forward-leaning rep 1 (10 standing frames before, ``tail`` after) vs their rep 1."""
    reference, lean = load(clip).rep_keypoints(1), MOCAP_LEAN[clip]
    result = feedback(reference, load(lean).rep_keypoints(1, lead_in=LEAD_IN, tail=tail))
    flagged = result["flagged"]
    hit = [j for j in TORSO_OR_HIPS if j in flagged]
    return Result(f"visible forward lean flags the torso or the hips ({lean} rep 1, {tail} frames after)",
                  "pass" if hit else "fail",
                  f"torso/hip joints flagged: {', '.join(hit) or 'none'}; {len(flagged)} joints flagged in all; "
                  f"{_rep_summary(result)}", {"flagged": flagged, "reps": result.get("reps")})


def check_baseline_on_its_own_subnodes(reference: str = MOCAP_S01, subject: str = MOCAP_S02, rep: int = 1) -> Result:
    """``subject``'s rep 1 after its lead-in as their baseline against ``reference``'s rep 1; scored on
    the subnodes it made, that very recording (``rep`` 1) flags nothing, their rep 2 at most
    ``MAX_FLAGGED`` joints; one rep, found within ``REP_PLACE_SHARE`` of its length of its annotation."""
    c = load(subject)
    result = baseline_feedback(load(reference).rep_keypoints(1), c.rep_keypoints(rep, lead_in=LEAD_IN),
                               c.rep_keypoints(1, lead_in=LEAD_IN))
    flagged, reps, n = result["flagged"], result.get("reps") or [], c.rep(rep).n_frames
    placed = len(reps) == 1 and abs(reps[0]["start_frame"] - LEAD_IN) <= REP_PLACE_SHARE * n and \
        abs(reps[0]["end_frame"] - (LEAD_IN + n - 1)) <= REP_PLACE_SHARE * n
    ok = placed and len(flagged) <= (0 if rep == 1 else MAX_FLAGGED)
    what = "the baseline itself" if rep == 1 else f"rep {rep}"
    return Result(f"{what} on the baseline's own subnodes ({subject} rep 1 as the baseline, {reference} the reference)",
                  "pass" if ok else "fail",
                  f"{len(flagged)} joints flagged ({', '.join(flagged) or 'none'}); {_rep_summary(result)} "
                  f"(annotated {LEAD_IN}-{LEAD_IN + n - 1})", {"flagged": flagged, "reps": reps})


def check_forward_lean_on_own_subnodes(reference: str = MOCAP_S01, subject: str = MOCAP_S02) -> Result:
    """``subject``'s forward-leaning rep against the subnodes of their rep 1 (the baseline) on ``reference``'s rep 1."""
    c, lean = load(subject), MOCAP_LEAN[subject]
    result = baseline_feedback(load(reference).rep_keypoints(1), load(lean).rep_keypoints(1, lead_in=LEAD_IN, tail=LEAD_IN),
                               c.rep_keypoints(1, lead_in=LEAD_IN))
    flagged = result["flagged"]
    hit = [j for j in TORSO_OR_HIPS if j in flagged]
    return Result(f"visible forward lean flags the torso or the hips on the person's own subnodes ({lean}, "
                  f"{reference} the reference)", "pass" if hit else "fail",
                  f"torso/hip joints flagged: {', '.join(hit) or 'none'}; {len(flagged)} joints flagged in all; "
                  f"{_rep_summary(result)}", {"flagged": flagged, "reps": result.get("reps")})


TARGETS: tuple[Callable[[], Result], ...] = (
    check_own_rep_after_lead_in,
    lambda: check_own_rep_after_lead_in(GYM),
    check_next_rep_after_lead_in,
    lambda: check_next_rep_after_lead_in(GYM),
    check_faster_rep_reported_faster,
    lambda: check_faster_rep_reported_faster(GYM),
    check_reps_counted,
    lambda: check_reps_counted(GYM),
    check_three_rep_home_video,
    check_record_home_video,
    check_record_gym_one_rep,
    check_forward_lean,
    *(lambda c=c: check_own_rep_after_lead_in(c) for c in (MOCAP_S01, MOCAP_S02, MOCAP_S03)),
    *(lambda c=c: check_next_rep_after_lead_in(c) for c in (MOCAP_S01, MOCAP_S02, MOCAP_S03)),
    *(lambda c=c: check_three_rep_recording(c) for c in (MOCAP_S01, MOCAP_S02, MOCAP_S03)),
    *(lambda c=c, check=check: check(c) for c in MOCAP_NEW
      for check in (check_own_rep_after_lead_in, check_next_rep_after_lead_in, check_three_rep_recording)),
    *(lambda c=c, t=t: check_forward_lean_mocap(c, t) for c in MOCAP_LEAN for t in (LEAD_IN, 0)),
    *(lambda r=r, s=s, n=n: check_baseline_on_its_own_subnodes(r, s, n)
      for r, s in itertools.permutations(MOCAP_SUBJECTS, 2) for n in (1, 2)),
    *(lambda r=r, s=s: check_forward_lean_on_own_subnodes(r, s) for s in MOCAP_LEAN for r in MOCAP_SUBJECTS if r != s),
    lambda: check_forward_lean(GYM),
    lambda: check_forward_lean(HOME, flat=True),
    lambda: check_forward_lean(GYM, flat=True),
    check_forward_lean_against_demonstration,
    lambda: check_forward_lean_against_demonstration(GYM),
    check_smallest_lean_flagged,
    lambda: check_smallest_lean_flagged(GYM),
    lambda: check_smallest_lean_flagged(HOME, flat=True),
    lambda: check_smallest_lean_flagged(GYM, flat=True),
    *(lambda f=f: check_smallest_lean_flagged(MOCAP_S01, flat=f) for f in (False, True)),  # a frontal view
)


def run_all() -> list[Result]:
    return [target() for target in TARGETS]


if __name__ == "__main__":
    import logging

    logging.disable(logging.WARNING)
    for r in run_all():
        print(f"{r.status.upper():8} {r.target}\n         {r.detail}")
