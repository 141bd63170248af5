"""Subnode-GWR: exercise trajectories (Eq. store_exercise) and per-user subnodes (Algorithm 2)."""
from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gwr.body25 import JOINTS
from gwr.clock import utc_now
from gwr.enrolment import HOLD_POSE_FACTOR, best_rep, own_standing, steps_from_rep
from gwr.feedback import body_scale, joint_errors, mean_error, rescale
from gwr.filters import smooth_sequence
from gwr.network import NO_EDGE, GrowingNetwork, as_poses
from gwr.params import GWRParams
from gwr.phase import Alignment, PhaseReference, align
from gwr.poses import drop_unreliable, fill_missing, mirror_image
from gwr.scoring import (
    Prepared,
    SequenceScore,
    check_performance,
    prepare,
    score_performance,
    sized,
)
from gwr.spikes import despike_sequence
from gwr.stillness import STILL_FRAMES
from gwr.swaps import unswap_sequence

logger = logging.getLogger(__name__)

USER_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
EXERCISE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
SELECTIONS = ("first_frame", "user", "window")
UNKNOWN_MARGIN_PX = 0.5  # selection="user": how much better another's subnodes must fit someone not enrolled
TRIGGERS = ("mean", "any_joint")
DEFAULT_FPS = 30.0  # also the frame rate of an exercise loaded from a file that did not store it
MAX_FPS = 1000.0
ROOM_PER_FRAME = 2  # free node slots made per frame of a further exercise (one rep grows ~1.5 nodes a frame)


def check_user_id(user: str) -> str:
    """User ids name profile files: letters, digits, ``_ . -``, at most 64, no leading dot."""
    if not isinstance(user, str) or not USER_ID.match(user):
        raise ValueError(f"user id {user!r} must be 1-64 letters, digits, '_', '.' or '-' "
                         "and start with a letter or digit")
    return user


def check_exercise(name: str) -> str:
    """Exercise names are plain identifiers: a letter, then letters, digits or ``_``, at most 64."""
    if not isinstance(name, str) or not EXERCISE_NAME.match(name):
        raise ValueError(f"exercise name {name!r} must be a plain identifier: a letter, then letters, "
                         "digits or '_' (at most 64)")
    return name


def check_fps(fps: float) -> float:
    """A recording's frame rate: a finite number in (0, 1000]."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) or not 0 < fps <= MAX_FPS:
        raise ValueError(f"fps={fps!r} must be a number in (0, {MAX_FPS:g}]")
    return float(fps)


@dataclass
class SubnodeSet:
    """One user's subnodes along one exercise trajectory (Eq. new_subnode).

    ``weights[j]`` is the subnode of trajectory step ``j``: ``w_{i,j,l} = w_{i,j} + (x − w_{i,j})``,
    i.e. the user's own pose at that step (the algorithm's sign, docs/design.md resolution 2);
    ``contexts[j]`` is copied from the parent node, since a subnode is always entered from it.
    """

    user: str
    exercise: str
    weights: np.ndarray  # (n_steps, n_features), normalised
    contexts: np.ndarray  # (n_steps, K, n_features)


@dataclass
class Selection:
    """What the first frame(s) of a performance chose to follow: the parent trajectory or a subnode set."""

    user: str | None  # None: the parent nodes (the expert's trajectory)
    d_pose_px: float  # mean joint-wise error of that choice on the selection frames
    expected: np.ndarray  # (n_steps, 25, 2) pixels
    max_joint_px: float = 0.0  # largest joint error of that choice on the first frame
    worst_joint: str | None = None  # the joint with that error
    mirrored: bool = False  # ``expected`` is the mirror image of that choice's trajectory


def learning_needed(chosen: Selection, params: GWRParams, trigger: str,
                    joint_px: float | None = None) -> tuple[bool, str]:
    """Algorithm 2's trigger on a selection, and the rule that decided, in words.

    ``"mean"`` is the paper's test, mean first-frame ``d_pose`` above ``d_t,learning``;
    ``"any_joint"`` also learns when a joint of the first frame would be drawn red (above
    ``d_t,pose``): a body that differs by less than ``d_t,learning`` on average can still differ by
    more than ``d_t,pose`` at a joint and would then be corrected for its own proportions.
    ``joint_px`` replaces ``d_t,pose`` in that rule (the service asks twice it of a user followed on
    their own subnodes: a joint a few pixels off is how a real person stands another day).
    """
    mean, worst = chosen.d_pose_px, chosen.max_joint_px
    limit = params.d_pose_px if joint_px is None else joint_px
    if mean > params.d_learning_px:
        return True, f"mean first-frame d_pose {mean:.1f} px > d_t,learning {params.d_learning_px:g} px"
    if trigger == "any_joint" and worst > limit:
        return True, (f"{chosen.worst_joint} {worst:.1f} px > {limit:g} px on the first frame "
                      f"(any_joint rule; mean {mean:.1f} px)")
    rule = f"every joint within {limit:g} px" if trigger == "any_joint" else "mean rule"
    return False, f"mean first-frame d_pose {mean:.1f} px <= d_t,learning {params.d_learning_px:g} px ({rule})"


@dataclass
class LearningResult:
    triggered: bool
    first_frame_d_pose_px: float
    selected_user: str | None


class SubnodeGWR(GrowingNetwork):
    """Subnode-GWR: a GWR that stores exercises as BMU trajectories and grows subnodes per user.

    Parameters
    ----------
    params : GWRParams, default=GWRParams()  (K = 1)
    random_state : int or None, default=None
    selection : {"first_frame", "user", "window"}, default="first_frame"
        How a performance picks parent or subnodes: ``"first_frame"`` is Algorithm 2 (smallest
        ``d_pose`` on the first frame over the parent and every user's subnodes); ``"user"`` uses
        the given user's own subnodes when that user is enrolled; anyone else follows the parent
        unless another user's subnodes fit their first frame better by more than
        ``UNKNOWN_MARGIN_PX`` (first-frame ``d_pose`` of one body's takes differs by up to about
        that through an estimator, so among many enrolled bodies the nearest is often chance);
        ``"window"`` takes the smallest mean ``d_pose`` over the first
        ``selection_window`` frames, which is less easily fooled by similar bodies.
    selection_window : int, default=10
    learning_trigger : {"mean", "any_joint"}, default="mean"
        When Algorithm 2 grows subnodes: ``"mean"`` is the paper's test, mean first-frame
        ``d_pose`` above ``d_t,learning``; ``"any_joint"`` also learns when any joint of the first
        frame would be drawn red (error above ``d_t,pose``), since a body that differs by less
        than ``d_t,learning`` on average can still differ by more than ``d_t,pose`` at a joint and
        would then be corrected for its own proportions.

    Attributes
    ----------
    trajectories_ : dict of str to ndarray of shape (n_steps,)
        ``P_e``: per exercise, the BMUs of the last training epoch, in order (Eq. store_exercise).
    subnodes_ : dict of str to dict of str to SubnodeSet
        Per exercise, per user id, that user's subnodes.
    fps_ : dict of str to float
        Per exercise, the frame rate its performance was recorded at (absent for exercises loaded
        from a file that did not store it: :meth:`exercise_fps` then gives ``DEFAULT_FPS``).
    history_ : list of dict
        What was learned when, saved with the model: ``{"event": "exercise", "exercise", "steps",
        "fps", "at"}`` per exercise learnt and ``{"event": "enrolled", "user", "exercise",
        "triggered", "first_frame_d_pose_px", "frames", "at"}`` per baseline (``at``: ISO 8601
        UTC; entries of older files may lack ``event`` and ``at``).
    """

    default_n_contexts = 1

    def __init__(self, params: Any = None, *, random_state: int | None = None,
                 selection: str = "first_frame", selection_window: int = 10,
                 learning_trigger: str = "mean") -> None:
        super().__init__(params, random_state=random_state)
        self.selection = selection
        self.selection_window = selection_window
        self.learning_trigger = learning_trigger

    # ------------------------------------------------------------------ training
    def fit(self, X: Any, exercise: str = "squat", *, fps: float = DEFAULT_FPS) -> "SubnodeGWR":
        """Learn the expert's performance ``X`` (n_frames, 25, 2|3) of ``exercise`` (Algorithm 1),
        recorded at ``fps`` frames a second (the trajectory's clock for tempo)."""
        check_exercise(exercise)
        check_fps(fps)
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection={self.selection!r} must be one of {', '.join(SELECTIONS)}")
        if self.learning_trigger not in TRIGGERS:
            raise ValueError(f"learning_trigger={self.learning_trigger!r} must be one of {', '.join(TRIGGERS)}")
        self.trajectories_: dict[str, np.ndarray] = {}
        self.subnodes_: dict[str, dict[str, SubnodeSet]] = {}
        self.history_: list[dict[str, Any]] = []
        self.fps_: dict[str, float] = {}
        super().fit(self._prepared(X, fps))
        self._store_exercise(exercise, fps)
        return self

    def add_exercise(self, X: Any, exercise: str, *, fps: float = DEFAULT_FPS) -> "SubnodeGWR":
        """Learn a further exercise on the same network without moving the earlier ones.

        The nodes of stored trajectories are frozen (no weight updates) and pinned (never pruned),
        so earlier exercises replay exactly as before; new nodes grow for the new movement, in
        room made for them (:meth:`_make_room`) when the node arrays are nearly full. Users'
        subnodes of the earlier exercises are kept; users enrol in the new one on their own.
        """
        self._check_fitted()
        check_exercise(exercise)
        check_fps(fps)
        if exercise in self.trajectories_:
            raise ValueError(f"exercise {exercise!r} is already learned")
        self.frozen_ |= self.pinned_
        F = self.to_features(as_poses(self._prepared(X, fps)))
        self._make_room(ROOM_PER_FRAME * len(F))
        self.last_epoch_bmus_ = np.array(self._train(F, self.params_.n_epochs), dtype=np.int64)
        self._store_exercise(exercise, fps)
        return self

    def remove_exercise(self, exercise: str) -> list[str]:
        """Forget ``exercise``: its trajectory and its users' subnodes (their ids are returned; the
        history says so).

        Its nodes stay, no longer pinned nor frozen unless another exercise's trajectory uses
        them, so a new recording of the exercise can reuse or prune them; the other exercises
        and their users are untouched.
        """
        self._trajectory(exercise)
        users = sorted(self.subnodes_.pop(exercise, {}))
        del self.trajectories_[exercise]
        self.fps_.pop(exercise, None)
        self.pinned_[:] = False
        for traj in self.trajectories_.values():
            self.pinned_[traj] = True
        self.frozen_ &= self.pinned_
        self.history_.append({"event": "removed", "exercise": exercise, "users": users, "at": utc_now()})
        return users

    def _make_room(self, free: int) -> None:
        """Grow the node arrays (and ``params_.max_nodes``) so that ``free`` more nodes fit; node ids,
        weights and edges are kept, so stored trajectories and subnodes are untouched."""
        cap = self.params_.max_nodes
        need = self.n_nodes_ + int(free)
        if need <= cap:
            return
        pad = need - cap
        self._nodes = np.concatenate((self._nodes, np.zeros((pad,) + self._nodes.shape[1:])))
        self.habituation_ = np.concatenate((self.habituation_, np.ones(pad)))
        self.alive_ = np.concatenate((self.alive_, np.zeros(pad, bool)))
        self.pinned_ = np.concatenate((self.pinned_, np.zeros(pad, bool)))
        self.frozen_ = np.concatenate((self.frozen_, np.zeros(pad, bool)))
        edges = np.full((need, need), NO_EDGE, dtype=self.edges_.dtype)
        edges[:cap, :cap] = self.edges_
        self.edges_ = edges
        self.params_ = self.params_.with_(max_nodes=need)
        self._derive()
        logger.info("room made for %d more nodes: max_nodes %d -> %d", free, cap, need)

    def _prepared(self, X: Any, fps: float) -> np.ndarray:
        """The expert's recording as training poses, unreliable joints, swapped sides (:mod:`gwr.swaps`),
        spikes (:mod:`gwr.spikes`), gaps and wobble (zero phase) taken out: the trajectory holds the
        movement and not the noise of one recording."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 3 and X.shape[-1] == 3:
            t = np.arange(len(X)) / fps
            X, _ = despike_sequence(unswap_sequence(drop_unreliable(X, self._resolved_params().min_confidence), t)[0], t)
            return smooth_sequence(fill_missing(X), fps=fps)[..., :2]
        return X

    def _store_exercise(self, exercise: str, fps: float) -> None:
        """Eq. (store_exercise): ``e_i`` = the BMUs of the last epoch; their nodes stay pinned."""
        self.fps_[exercise] = float(fps)
        traj = self.last_epoch_bmus_.copy()
        self.pinned_[:] = False
        self.trajectories_[exercise] = traj
        for t in self.trajectories_.values():
            self.pinned_[t] = True
        self.subnodes_.setdefault(exercise, {})
        self.history_.append({"event": "exercise", "exercise": exercise, "steps": int(len(traj)),
                              "fps": float(fps), "at": utc_now()})

    # --------------------------------------------------------------- expectations
    @property
    def exercises_(self) -> list[str]:
        self._check_fitted()
        return list(self.trajectories_)

    @property
    def users_(self) -> list[str]:
        self._check_fitted()
        return sorted({u for per in self.subnodes_.values() for u in per})

    def _trajectory(self, exercise: str) -> np.ndarray:
        self._check_fitted()
        if exercise not in self.trajectories_:
            raise ValueError(f"unknown exercise {exercise!r} (learned: {', '.join(self.trajectories_)})")
        return self.trajectories_[exercise]

    def exercise_fps(self, exercise: str = "squat") -> float:
        """The frame rate the exercise's trajectory was recorded at (steps per second)."""
        self._trajectory(exercise)
        return float(getattr(self, "fps_", {}).get(exercise, DEFAULT_FPS))

    def reference_poses(self, exercise: str = "squat") -> np.ndarray:
        """The parent nodes along the trajectory as poses (n_steps, 25, 2) in pixels."""
        return self.node_poses(self._trajectory(exercise))

    def user_poses(self, user: str, exercise: str = "squat") -> np.ndarray:
        self._trajectory(exercise)
        if user not in self.subnodes_[exercise]:
            raise ValueError(f"user {user!r} has no subnodes for {exercise!r}")
        return self.to_poses(self.subnodes_[exercise][user].weights)

    def candidates(self, exercise: str = "squat") -> list[tuple[str | None, np.ndarray]]:
        """Parent trajectory first, then each user's subnode set, as (user, poses) pairs."""
        out: list[tuple[str | None, np.ndarray]] = [(None, self.reference_poses(exercise))]
        for user, subs in sorted(self.subnodes_[exercise].items()):
            out.append((user, self.to_poses(subs.weights)))
        return out

    def _choices(self, exercise: str, user: str | None) -> list[tuple[str | None, np.ndarray]]:
        """The candidates :meth:`select` chooses among (``selection="user"``: a user's own alone)."""
        cands = self.candidates(exercise)
        if self.selection == "user" and user is not None:
            mine = [c for c in cands if c[0] == user]
            if mine:
                cands = mine
        return cands

    def would_follow(self, poses: Any, exercise: str = "squat", user: str | None = None) -> np.ndarray:
        """The trajectory (n_steps, 25, 2) :meth:`select` would choose for ``poses``; a choice of one
        taken unscored (every pose before a person stands still asks it: 300 robots starting at once)."""
        cands = self._choices(exercise, user)
        if len(cands) == 1:
            return cands[0][1]
        return self.select(poses, exercise, user).expected

    def select(self, poses: Any, exercise: str = "squat", user: str | None = None, *,
               mirrored: bool = False) -> Selection:
        """Algorithm 2 lines 1-2: choose parent or subnodes from the person's standing frame(s).

        ``poses`` is (k, 25, 2|3) in pixels, still standing frames (the first counts for
        ``"first_frame"``, up to ``selection_window`` for ``"window"``), compared with each
        candidate's first step after scaling the body to that candidate's height
        (:func:`gwr.feedback.body_scale`): how far away a person stands says nothing of their shape.
        With ``mirrored`` the candidates are the mirror images of their trajectories
        (:func:`gwr.poses.mirror_image`: what a person turned the other way, or a mirrored video,
        follows), chosen among by the same ``d_pose``.
        """
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim == 2:
            poses = poses[None]
        if poses.shape[-1] == 2:
            poses = np.concatenate((poses, np.ones(poses.shape[:-1] + (1,))), axis=-1)
        cands = self._choices(exercise, user)
        if mirrored:
            cands = [(u, mirror_image(c)) for u, c in cands]
        window = 1 if self.selection != "window" else max(1, min(self.selection_window, len(poses)))
        obs = poses[:window]
        firsts = np.stack([c[1][0] for c in cands])  # (n_cands, 25, 2)
        n_c, p = len(cands), self.params_
        scaled = np.stack([rescale(obs, body_scale(obs[0], f, p)) for f in firsts])  # (n_cands, window, 25, 3)
        expected = np.broadcast_to(firsts[:, None], (n_c, window) + firsts.shape[1:])
        errors = joint_errors(scaled.reshape((-1,) + obs.shape[1:]), expected.reshape((-1,) + firsts.shape[1:]), p)
        d = np.nanmean(mean_error(errors).reshape(n_c, window), axis=1)
        d = np.where(np.isnan(d), np.inf, d)
        if self.selection == "user" and cands[0][0] is None and len(cands) > 1:  # someone not enrolled
            best = int(np.argmin(d + UNKNOWN_MARGIN_PX * (np.arange(n_c) > 0)))
        else:
            best = int(np.argmin(d))
        first = errors.reshape(n_c, window, -1)[best, 0]
        seen = ~np.isnan(first)
        worst = int(np.nanargmax(first)) if seen.any() else None
        return Selection(user=cands[best][0], d_pose_px=float(d[best]), expected=cands[best][1],
                         max_joint_px=float(first[worst]) if worst is not None else np.inf,
                         worst_joint=JOINTS[worst] if worst is not None else None, mirrored=mirrored)

    # -------------------------------------------------------- continual learning
    def learn_user(self, user: str, X_baseline: Any, exercise: str = "squat", *, stamps: Any = None,
                   fps: float = DEFAULT_FPS, force: bool = False) -> LearningResult:
        """Algorithm 2: grow subnodes from one baseline performance of a new user.

        The baseline's standing pose (the person's own, still and tallest before their best rep:
        :func:`gwr.enrolment.own_standing`) is compared with the trajectory's first node and its
        subnodes (:meth:`select`); when :func:`learning_needed` says so, or
        ``force`` is set, a subnode is created for every trajectory step from the user's pose at
        that step, read off the best rep of the baseline aligned to the parent trajectory
        (:mod:`gwr.enrolment`), so a baseline with a lead-in, another tempo or several reps still
        maps step to step. ``stamps`` (n,) seconds, or ``fps``, time the baseline. A user
        enrolling again replaces their own subnodes only.
        """
        check_user_id(user)
        traj = self._trajectory(exercise)
        as_poses(X_baseline, "baseline")  # shape, length and finiteness, with messages naming it
        # tracked at the trajectory's size (a recording of another camera or resolution); the
        # subnodes are the person's own poses, at their own size
        parent = self.reference_poses(exercise)
        X_baseline, size = sized(check_performance(X_baseline, "baseline", self.params_.min_confidence), parent[0], self.params_, "baseline")
        rec = prepare(X_baseline, stamps, fps, "baseline", standing_like=parent[0], params=self.params_)
        ref = PhaseReference(parent, fps=self.exercise_fps(exercise))
        rec, alignment = self._own_standing(rec, ref)
        chosen = self.select(rec.window, exercise)  # Algorithm 2 lines 1-2
        needed, reason = learning_needed(chosen, self.params_, self.learning_trigger)
        triggered = force or needed
        if triggered:
            scale = body_scale(rec.standing, parent[0], self.params_)
            rep = best_rep(alignment)
            # subnodes are whole poses: a joint the estimator missed for a few frames is filled in time
            complete = fill_missing(rec.keypoints, times=rec.times)
            # a joint the estimator missed in every still frame (a wrist hanging by the hip) is
            # taken as it was filled in time there, not left at the image's corner
            standing = rec.standing.copy()
            gap = standing[:, 2] <= 0
            standing[gap] = complete[rec.standing_frame, gap]
            standing = fill_missing(standing[None])[0]
            if size != 1.0:
                complete, standing = rescale(complete, 1.0 / size), rescale(standing, 1.0 / size)
            poses = steps_from_rep(alignment, rep, complete, rec.times, standing, parent, scale * size,
                                   hold_px=HOLD_POSE_FACTOR * self.params_.d_pose_px)
            self.subnodes_[exercise][user] = SubnodeSet(
                user=user, exercise=exercise, weights=self.to_features(poses),
                contexts=self.contexts_[traj].copy())
        self.history_.append({"event": "enrolled", "user": user, "exercise": exercise,
                              "triggered": bool(triggered), "first_frame_d_pose_px": chosen.d_pose_px,
                              "frames": int(len(rec.keypoints)), "at": utc_now()})
        logger.info("user %s on %s: %s: subnodes %s", user, exercise, reason,
                    "created" if triggered else "not needed")
        return LearningResult(bool(triggered), chosen.d_pose_px, chosen.user)

    def _own_standing(self, rec: Prepared, ref: PhaseReference) -> tuple[Prepared, Alignment]:
        """The baseline aligned to the parent trajectory from the person's own standing
        (:func:`gwr.enrolment.own_standing`: their tallest, stillest frames before their best rep),
        realigned when that is not the standing ``rec`` was prepared with."""
        def aligned(r: Prepared) -> Alignment:
            return align(ref, r.keypoints, r.standing, r.times, body_scale(r.standing, ref.expected[0], self.params_))

        alignment = aligned(rec)
        if not alignment.reps:
            return rec, alignment
        own = own_standing(alignment, best_rep(alignment), rec.keypoints, rec.times, rec.usable)
        if own is None or own[0] == rec.standing_frame:
            return rec, alignment
        end, pose = own
        logger.info("baseline: standing taken from frame %d, the person's own before their rep (not %d)",
                    end, rec.standing_frame)
        rec = replace(rec, standing_frame=end, window=rec.keypoints[max(0, end - STILL_FRAMES):end + 1], standing=pose)
        return rec, aligned(rec)

    def forget_user(self, user: str) -> bool:
        """Remove ``user``'s subnodes of every exercise and their entries in ``history_``.

        Returns whether the model held anything of theirs."""
        held = any(user in per for per in self.subnodes_.values())
        for per in self.subnodes_.values():
            per.pop(user, None)
        kept = [h for h in self.history_ if h.get("user") != user]
        held = held or len(kept) != len(self.history_)
        self.history_ = kept
        return held

    # ------------------------------------------------------------------ scoring
    def score(self, X_attempt: Any, exercise: str = "squat", user: str | None = None, *,
              stamps: Any = None, fps: float = DEFAULT_FPS, flag_fraction: float = 0.1,
              mirror: bool = True) -> SequenceScore:
        """Score an attempt (n_frames, 25, 3) rep by rep against the trajectory chosen on its
        standing pose, or its mirror image (``mirror``), each frame at its own phase
        (:func:`gwr.scoring.score_performance`)."""
        self._check_fitted()
        return score_performance(self, X_attempt, exercise, user, stamps=stamps, fps=fps,
                                 flag_fraction=flag_fraction, mirror=mirror)

