"""``coach feedback``: score an attempt against a reference performance, rep by rep and joint by joint."""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from adapters.coach_frame import read_keypoints
from controller.recorded import reference_rep
from gwr.body25 import JOINTS
from gwr.enrolment import NoRepError
from gwr.params import GWRParams
from gwr.scoring import SequenceScore
from gwr.store import atomic_write_bytes, load_model
from gwr.subnode import SubnodeGWR, learning_needed

logger = logging.getLogger(__name__)

BASELINE_USER = "baseline"
NO_REP_NOTE = ("no complete rep found: the person must leave standing, go through the exercise and come back to "
               "standing within the recording; nothing was scored as an error")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("feedback", help="score an attempt (OpenPose JSON folder) against a reference",
                       description="Train a Subnode-GWR on the reference performance (or load a model), learn "
                                   "the user's baseline through subnodes when given, and score the attempt rep by "
                                   "rep, each frame at its own phase of the exercise.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--reference", type=Path, help="OpenPose JSON folder of the correct performance")
    src.add_argument("--model", type=Path, help="a model saved by coach train / coach record")
    p.add_argument("--exercise", default="squat", help="the exercise in --model to score against (default squat)")
    p.add_argument("--attempt", required=True, type=Path, help="OpenPose JSON folder of the performance to score")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--baseline", type=Path, help="OpenPose JSON folder of the user's own correct performance")
    who.add_argument("--user", help="score against this enrolled user's subnodes in --model")
    p.add_argument("--fps", type=float, default=30.0, help="the attempt's frame rate (default 30)")
    p.add_argument("--reference-fps", type=float, default=30.0, help="the reference's frame rate (default 30)")
    p.add_argument("--baseline-fps", type=float, default=30.0, help="the baseline's frame rate (default 30)")
    p.add_argument("--width", type=int, default=GWRParams.width, help="frame width in pixels (default %(default)s)")
    p.add_argument("--height", type=int, default=GWRParams.height, help="frame height in pixels (default %(default)s)")
    p.add_argument("--flag-fraction", type=float, default=0.1,
                   help="flag a joint in a rep when red in at least this fraction of its frames (default 0.1)")
    p.add_argument("--epochs", type=int, default=GWRParams.n_epochs, help="training epochs")
    p.add_argument("--out", type=Path, help="write the result as JSON to this file instead of a table")
    p.set_defaults(func=run)


def _fps(value: float, flag: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{flag} {value:g} must be a frame rate > 0")
    return value


def _learn_baseline(model: SubnodeGWR, baseline: np.ndarray, exercise: str, fps: float) -> dict[str, Any]:
    """Algorithm 2 on the user's baseline: the rule's verdict, and subnodes grown from its best rep.

    A baseline is the user's own correct performance: it is always learnt (as an enrolment in a
    session is); ``triggered`` says whether Algorithm 2's rule alone would have asked for it.
    """
    chosen = model.select(baseline[:1], exercise)
    try:
        result = model.learn_user(BASELINE_USER, baseline, exercise, fps=fps, force=True)
    except NoRepError as exc:
        raise ValueError(f"--baseline: {exc}") from None
    needed, rule = learning_needed(chosen, model.params_, model.learning_trigger)
    return {"triggered": needed, "rule": rule, "subnodes_created": True,
            "first_frame_d_pose_px": result.first_frame_d_pose_px}


def score_performance(reference: np.ndarray | None, attempt: np.ndarray, baseline: np.ndarray | None,
                      params: GWRParams, flag_fraction: float = 0.1, *, model: SubnodeGWR | None = None,
                      exercise: str = "squat", user: str | None = None, fps: float = 30.0,
                      reference_fps: float = 30.0, baseline_fps: float = 30.0) -> tuple[SequenceScore, dict[str, Any]]:
    """Train on ``reference`` (or use ``model``), learn ``baseline`` (Algorithm 2), score ``attempt``."""
    if model is None:
        model = SubnodeGWR(params, learning_trigger="any_joint").fit(reference, exercise, fps=reference_fps)
    learning: dict[str, Any] = {"triggered": False, "first_frame_d_pose_px": None}
    follow = user
    if baseline is not None:
        learning = _learn_baseline(model, baseline, exercise, baseline_fps)
        follow = BASELINE_USER
    if follow is not None:
        model.selection = "user"
    score = model.score(attempt, exercise, follow, fps=fps, flag_fraction=flag_fraction)
    if baseline is None:
        learning["first_frame_d_pose_px"] = score.first_frame_d_pose_px
    return score, learning


def to_json(score: SequenceScore, learning: dict[str, Any], reference: dict[str, Any] | None = None) -> dict[str, Any]:
    frames = []
    for i, (errors, red) in enumerate(zip(score.errors, score.red)):
        frames.append({"index": i, "phase": round(float(score.phase[i]), 3), "in_rep": bool(score.in_rep[i]),
                       "joint_error_px": [None if np.isnan(e) else round(float(e), 3) for e in errors],
                       "joint_red": [bool(r) for r in red]})
    joints = {name: {"mean_error_px": None if s.mean_error_px is None else round(s.mean_error_px, 3),
                     "red_fraction": round(s.red_fraction, 4), "flagged": s.flagged}
              for name, s in score.joints.items()}
    out = {"frames": frames, "joints": joints, "flagged": score.flagged,
           "reps": [{"index": r.index, "start_frame": r.start_frame, "end_frame": r.end_frame,
                     "tempo": round(r.tempo, 3), "too_fast": r.too_fast, "flagged": r.flagged,
                     "dominant_issue": r.summary.get("dominant_issue"), "depth": r.summary.get("depth", 1.0)}
                    for r in score.reps],
           "continual_learning": {k: (round(float(v), 3) if k == "first_frame_d_pose_px" else v)
                                  for k, v in learning.items()},
           "scale": round(score.scale, 4), "mirrored": score.mirrored}
    if reference is not None:
        out["reference"] = reference
    if not score.reps:
        out["reps_note"] = NO_REP_NOTE
    return out


def table(score: SequenceScore, learning: dict[str, Any], reference: dict[str, Any] | None = None) -> str:
    lines = [f"{'joint':<10} {'mean px':>8} {'red %':>6}  verdict", "-" * 36]
    if reference is not None and reference["learnt"] != "as recorded":
        what = "their consensus, at" if reference["learnt"] == "consensus" else "only"
        lines.insert(0, f"reference: {reference['reps']} reps; learnt {what} rep {reference['rep']} "
                        f"(frames {reference['frames'][0]}-{reference['frames'][1]}), as coach record does")
    for name in JOINTS:
        s = score.joints[name]
        mean = "-" if s.mean_error_px is None else f"{s.mean_error_px:8.1f}"
        lines.append(f"{name:<10} {mean:>8} {100 * s.red_fraction:6.0f}  {'RED' if s.flagged else 'ok'}")
    lines.append("-" * 36)
    if not score.reps:
        lines.append(NO_REP_NOTE)
    for r in score.reps:
        speed = "too fast" if r.too_fast else "tempo ok"
        depth = r.summary.get("depth", 1.0)
        shallow = f", not deep enough ({100 * depth:.0f}% of the way down)" if depth < 1.0 else ""
        lines.append(f"rep {r.index}: frames {r.start_frame}-{r.end_frame}, tempo {r.tempo:.2f} ({speed}){shallow}, "
                     f"flagged: {', '.join(r.flagged) or 'none'}")
    lines.append(f"flagged: {', '.join(score.flagged) or 'none'}")
    if score.mirrored:
        lines.append("followed the trajectory's mirror image (the person is turned the other way, or the video mirrored)")
    cl = learning
    made = "subnodes created" if cl.get("subnodes_created") else "no baseline given"
    lines.append(f"continual learning: {made}; Algorithm 2's rule {'fired' if cl['triggered'] else 'did not fire'} "
                 f"(first-frame d_pose {cl['first_frame_d_pose_px']:.1f} px)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if not 0.0 < args.flag_fraction <= 1.0:
        raise ValueError(f"--flag-fraction {args.flag_fraction} must lie in (0, 1]")
    fps = _fps(args.fps, "--fps")
    reference_fps, baseline_fps = _fps(args.reference_fps, "--reference-fps"), _fps(args.baseline_fps, "--baseline-fps")
    if args.user is not None and args.model is None:
        raise ValueError("--user needs --model (the users enrolled in a stored model)")
    params = GWRParams(width=args.width, height=args.height, n_epochs=args.epochs).validate()
    model = reference = None
    if args.model is not None:
        model = load_model(args.model)
        if not isinstance(model, SubnodeGWR):
            raise ValueError(f"{args.model}: holds a {type(model).__name__}, not a Subnode-GWR")
        if args.exercise not in model.trajectories_:
            raise ValueError(f"--exercise: {args.model} has no exercise {args.exercise!r} "
                             f"(it has: {', '.join(model.trajectories_)})")
        if args.user is not None and args.user not in model.subnodes_[args.exercise]:
            raise ValueError(f"--user: {args.user!r} is not enrolled for {args.exercise!r} in {args.model}")
    found = None
    if model is None:
        reference, found = reference_rep(read_keypoints(args.reference, min_frames=2, width=params.width,
                                                        height=params.height), reference_fps, params)
    attempt = read_keypoints(args.attempt, width=params.width, height=params.height)
    baseline = (read_keypoints(args.baseline, min_frames=2, width=params.width, height=params.height)
                if args.baseline else None)
    score, learning = score_performance(reference, attempt, baseline, params, args.flag_fraction, model=model,
                                        exercise=args.exercise, user=args.user, fps=fps,
                                        reference_fps=reference_fps, baseline_fps=baseline_fps)
    if args.out:
        atomic_write_bytes(args.out, json.dumps(to_json(score, learning, found), indent=1).encode("utf-8"))
        logger.info("wrote %s", args.out)
    else:
        sys.stdout.write(table(score, learning, found) + "\n")
    return 0
