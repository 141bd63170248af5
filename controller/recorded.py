"""What a recorded demonstration becomes: analysed, refused, or learnt into the model; and said.

Shared by ``coach record --from`` (:mod:`controller.commands.record`) and ``coach record --robot``
(:mod:`controller.recording`): :func:`analyse_demonstration` finds and compares the reps
(:func:`gwr.demonstration.analyse`, aligned to the exercise's trajectory when the model has it),
:func:`refusal` says why it cannot be learnt, :func:`learn_and_save` learns it as the exercise
(a new model, or a further exercise, or the exercise recorded again) and writes the model
atomically, and :class:`Recorded` reports it as a table or JSON. :func:`reference_rep` is the
same learning for ``coach feedback --reference`` and ``coach train --reference``: an expert's
whole set learnt as the one rep ``coach record`` would.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.errors import UsageError
from controller.models import coaching_model
from gwr.demonstration import Demonstration, DemonstrationParams, analyse
from gwr.enrolment import NoRepError
from gwr.params import GWRParams
from gwr.store import load_model, save_model
from gwr.subnode import SubnodeGWR
from gwr.verdict import too_fast

logger = logging.getLogger(__name__)

DEFAULT_FPS = 30.0
DEFAULT_KEEP = "consensus"  # measured against "best" in bench/bench_record.py (docs/recording.md)


@dataclass
class Recorded:
    """What one ``coach record`` did, for the table and ``--json``."""

    exercise: str
    model: Path
    source: str
    demo: Demonstration
    keep: str
    created: bool
    params: DemonstrationParams
    gwr: GWRParams
    expected_reps: int | None = None
    dropped_users: list[str] = field(default_factory=list)
    exercises: list[str] = field(default_factory=list)  # the model's, after this one
    live: dict[str, Any] | None = None  # a live recording: the states entered, what Pepper said

    def warnings(self) -> list[str]:
        """Why the demonstration may be worth doing again, one line each."""
        demo, p, out = self.demo, self.params, []
        if demo.consistency_px is not None and demo.consistency_px > p.warn_px:
            joints = ", ".join(demo.worst_joints(p.warn_px))
            out.append(f"the reps disagree: {joints} differ by up to {demo.consistency_px:.1f} px between reps "
                       f"(more than {p.warn_px:g} px); consider recording the demonstration again")
        ref = demo.rep
        for r in demo.reps:
            if r is ref:
                continue
            tempo = _duration(demo, ref) / max(_duration(demo, r), 1e-6)
            if too_fast(tempo, self.gwr) or too_fast(1.0 / max(tempo, 1e-6), self.gwr):
                out.append(f"rep {r.index} took {_duration(demo, r):.1f} s, rep {ref.index} (learnt) "
                           f"{_duration(demo, ref):.1f} s: the tempo differs")
        for a, b in demo.shallow:
            out.append(f"frames {a}-{b}: a movement less than {p.min_depth_share:.0%} as deep as the deepest rep, "
                       "not counted as a rep")
        if self.expected_reps is not None and len(demo.reps) > self.expected_reps:
            out.append(f"{len(demo.reps)} reps found, {self.expected_reps} expected")
        if self.dropped_users:
            out.append(f"exercise recorded again: {', '.join(self.dropped_users)} must enrol in it again")
        return out

    def to_json(self) -> dict[str, Any]:
        demo, r = self.demo, self.demo.rep
        consistency = demo.consistency_px
        return {
            "exercise": self.exercise, "reps_found": len(demo.reps),
            "rep_used": {"index": r.index, "start_frame": r.start_frame, "end_frame": r.end_frame},
            "consistency_px": None if consistency is None else round(consistency, 2),
            "model": str(self.model),
            "source": self.source, "keep": self.keep, "created": self.created, "fps": demo.fps,
            "frames": int(len(demo.raw)), "reps_by": "tracker" if demo.by_tracker else "standing pose",
            "reps": [{"index": x.index, "start_frame": x.start_frame, "end_frame": x.end_frame,
                      "duration_s": round(_duration(demo, x), 3),
                      "spread_px": _round(float(np.nanmax(demo.spread_px[k]))) if len(demo.reps) > 1 else None}
                     for k, x in enumerate(demo.reps)],
            "part_spread_px": {k: _round(v) for k, v in demo.part_spread_px().items()},
            "consistency_warn_px": self.params.warn_px, "consistency_max_px": self.params.max_px,
            "warnings": self.warnings(), "users_dropped": self.dropped_users, "exercises": self.exercises,
            **({"live": self.live} if self.live is not None else {}),
        }

    def table(self) -> str:
        demo, r = self.demo, self.demo.rep
        how = "aligned to the exercise's trajectory" if demo.by_tracker else "from the standing pose"
        spans = ", ".join(f"{x.start_frame}-{x.end_frame}" for x in demo.reps)
        why = ("the rep the tracker follows best" if demo.by_tracker else "the rep closest to the others")
        if len(demo.reps) == 1:
            why = "the only rep"
        kept = f"rep {r.index} (frames {r.start_frame}-{r.end_frame}, {_duration(demo, r):.1f} s), {why}"
        if self.keep == "consensus" and len(demo.reps) > 1:
            kept = f"the consensus of the reps at the steps of {kept}"
        if demo.consistency_px is None:
            agree = "one rep only: record two or more to check that they agree"
        else:
            part, px = demo.worst_part()
            agree = (f"every joint within {demo.consistency_px:.1f} px of the learnt rep, the {part} the most "
                     f"({px:.1f} px on average; warned above {self.params.warn_px:g} px at a joint, refused above "
                     f"{self.params.max_px:g} px for a body part)")
        lines = [f"{'created' if self.created else 'updated'} {self.model}: exercise {self.exercise!r} from "
                 f"{self.source} ({len(demo.raw)} frames, {demo.fps:g} fps); its exercises: "
                 f"{', '.join(self.exercises)}",
                 f"reps found: {len(demo.reps)} ({how}; frames {spans})",
                 f"learnt: {kept}",
                 f"consistency: {agree}"]
        lines += [f"WARNING: {w}" for w in self.warnings()]
        return "\n".join(lines)


def _round(value: float) -> float | None:
    return round(value, 2) if math.isfinite(value) else None


def _duration(demo: Demonstration, rep: Any) -> float:
    t = demo.prepared.times
    return float(t[rep.end_frame] - t[rep.start_frame])


def open_model(path: Path, exercise: str, replace: bool) -> SubnodeGWR | None:
    """The model to learn into (None: to be created); read only, never moved or rewritten here."""
    if not path.exists():
        if path.parent.exists() and not path.parent.is_dir():
            raise UsageError(f"--model {path}: {path.parent} is not a folder")
        return None
    model = load_model(path)  # StoreError (a ValueError): corrupt or newer, one line
    if not isinstance(model, SubnodeGWR):
        raise UsageError(f"--model {path}: holds a {type(model).__name__}, not a Subnode-GWR")
    if exercise in model.trajectories_ and not replace:
        users = sorted(model.subnodes_.get(exercise, {}))
        raise UsageError(f"--model {path} already has exercise {exercise!r}"
                         f"{f' ({len(users)} users enrolled)' if users else ''}; give --replace to record it again")
    return model


def learn(model: SubnodeGWR | None, exercise: str, demo: Demonstration, keep: str,
          params: GWRParams) -> tuple[SubnodeGWR, list[str]]:
    """The demonstration's rep learnt as ``exercise``: into a new model, or as a further exercise
    (replacing it when the model has it; its users are returned, their subnodes dropped)."""
    X = demo.training(keep)
    if model is None:
        return coaching_model(params).fit(X, exercise, fps=demo.fps), []
    dropped = model.remove_exercise(exercise) if exercise in model.trajectories_ else []
    return model.add_exercise(X, exercise, fps=demo.fps), dropped


def analyse_demonstration(args: argparse.Namespace, model: SubnodeGWR | None, keypoints: np.ndarray, fps: float,
                          source: str, stamps: np.ndarray | None = None) -> Demonstration:
    """The reps of a demonstration, aligned to the exercise's trajectory when the model has it."""
    existing = model is not None and args.exercise in model.trajectories_
    return analyse(keypoints, fps=fps, stamps=stamps, name=source,
                   trajectory=model.reference_poses(args.exercise) if existing else None,
                   trajectory_fps=model.exercise_fps(args.exercise) if existing else DEFAULT_FPS,
                   params=DemonstrationParams(), gwr=model.params_ if model is not None else GWRParams())


def refusal(demo: Demonstration, source: str, expected: int | None = None) -> str | None:
    """Why the demonstration cannot be learnt, in one line; None when it can. ``expected``: the reps
    the recording must hold (``--reps`` of a recording; a live one ends when the expert says)."""
    params = DemonstrationParams()
    if expected is not None and len(demo.reps) < expected:
        return (f"{source}: {len(demo.reps)} complete rep(s) found, {expected} expected (--reps); "
                "each rep must go from standing through the exercise and back while in view")
    worst = demo.worst_part()
    if worst is not None and worst[1] > params.max_px:
        part, px = worst
        rep = int(np.nanargmax(np.nanmax(demo.spread_px, axis=1)))
        return (f"{source}: the reps disagree: the {part} of rep {demo.reps[rep].index} depart from rep "
                f"{demo.rep.index} by {px:.1f} px on average ({', '.join(demo.worst_joints(params.warn_px))}), "
                f"more than {params.max_px:g} px; record the demonstration again")
    return None


def learn_and_save(args: argparse.Namespace, model: SubnodeGWR | None, demo: Demonstration,
                   source: str) -> Recorded:
    """Learn the demonstration's rep as exercise ``args.exercise`` and write the model atomically."""
    gwr = model.params_ if model is not None else GWRParams()
    learnt, dropped = learn(model, args.exercise, demo, args.keep, gwr)
    save_model(learnt, args.model)
    return Recorded(args.exercise, args.model, source, demo, args.keep, model is None, DemonstrationParams(), gwr,
                    args.reps, dropped, learnt.exercises_)


def record(args: argparse.Namespace, model: SubnodeGWR | None, keypoints: np.ndarray, fps: float,
           source: str, stamps: np.ndarray | None = None) -> Recorded:
    """Analyse a demonstration, refuse it (ValueError) or learn it and write the model."""
    demo = analyse_demonstration(args, model, keypoints, fps, source, stamps)
    reason = refusal(demo, source, args.reps)
    if reason is not None:
        raise ValueError(reason)
    return learn_and_save(args, model, demo, source)


def report(result: Recorded, as_json: bool) -> None:
    """Print the result: a table, or JSON."""
    sys.stdout.write((json.dumps(result.to_json(), indent=1) if as_json else result.table()) + "\n")


def reference_rep(reference: np.ndarray, fps: float, params: GWRParams,
                  name: str = "--reference") -> tuple[np.ndarray, dict[str, Any]]:
    """The performance to train on: ``reference`` as recorded when it holds one rep (or none the
    demonstration finder sees: a rep cut at its ends); when it holds several (an expert's whole set,
    standing between), the rep ``coach record`` learns from it, their consensus at the medoid's
    steps (:mod:`gwr.demonstration`), or the medoid alone where a rep is not the exercise (the reps
    disagree past ``max_px``, where ``coach record`` refuses): the trajectory is one rep, and an
    attempt's reps are each followed along it. Also what was found, for the output."""
    try:
        demo = analyse(reference, fps=fps, name=name, gwr=params)
    except NoRepError:
        return reference, {"reps": 0, "learnt": "as recorded"}
    if len(demo.reps) < 2:
        return reference, {"reps": len(demo.reps), "learnt": "as recorded"}
    keep = DEFAULT_KEEP
    worst = demo.worst_part()
    if worst is not None and worst[1] > DemonstrationParams().max_px:  # coach record would refuse it:
        keep = "best"  # a rep is something else (a step, a bow), and only the medoid is learnt
        logger.warning("%s: its reps disagree (the %s by %.1f px); rep %d alone learnt", name, *worst, demo.rep.index)
    logger.info("%s: %d reps; %s learnt (rep %d's steps, frames %d-%d), as coach record does",
                name, len(demo.reps), keep, demo.rep.index, demo.rep.start_frame, demo.rep.end_frame)
    return demo.training(keep), {
        "reps": len(demo.reps), "learnt": keep, "rep": demo.rep.index,
        "frames": [demo.rep.start_frame, demo.rep.end_frame],
        "consistency_px": None if demo.consistency_px is None else round(demo.consistency_px, 2)}
