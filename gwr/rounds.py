"""A batch of poses, round by round: filtered, gated, tracked, scored, published, and the reps and
enrolments they complete (the feedback service's pose path, :mod:`gwr.service`).

A round holds at most one pose per robot (the next of each); the robots of a round are
independent, so each stage runs vectorised across them — the 1-euro filters, the stillness
windows, the phase trackers, one batched distance computation — and a robot tracked alone or
among 300 gets identical results. Each round's feedback is published before its bookkeeping
(the wobble, the rep in progress and its verdict, enrolment).

:class:`PoseRounds` is the service's pose path as a base class: it reads the service's
``model``, ``params``, ``robots``, ``bus``, ``_keys``, ``profiles``, ``scorer``, ``red_window``
and ``_trajectories``, and emits events through its ``_emit``.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable
from itertools import compress
from typing import Any

import numpy as np

from gwr.body25 import JOINTS, N_JOINTS
from gwr.depth import deeper_errors
from gwr.feedback import red_joints, rescale
from gwr.filters import filter_many
from gwr.intake import _Frame, fast_poses
from gwr.live import (
    ENROLL_BUFFER_FRAMES,
    STANDING_PLAUSIBLE_PX,
    Followed,
    RobotState,
    rep_verdicts,
)
from gwr.messages import (
    EnrollmentDone,
    MessageError,
    Pose,
    RepDone,
    Selected,
    feedback_dict,
)
from gwr.phase import PhaseReference, interpolate, track_many
from gwr.phase_kernels import prepare_many
from gwr.poses import drop_unreliable
from gwr.positioning import usable_mask
from gwr.rows import round_to, stack_rows
from gwr.scoring import candidate_phases, unlike_standing
from gwr.spikes import despike_many
from gwr.stillness import update_many
from gwr.subnode import learning_needed
from gwr.swaps import update_many as swaps_back

logger = logging.getLogger(__name__)

ENROLL_TAIL_S = 0.4  # recorded after the enrolment rep ends, before it is learnt
# robots in a round whose trackers' next transition is prepared once the feedback is out (the latency's
# case); a larger round leaves it to the next round, where the beliefs are stacked once, not twice
PREPARE_MAX_ROBOTS = 8
OWN_BODY_JOINT_FACTOR = 2.0  # a user on their own subnodes is learnt again when a joint is this × d_t,pose off
Scorer = Callable[..., np.ndarray]  # (observed, expected, params, *, roll) -> errors, like joint_errors


class PoseRounds:
    """The feedback service's pose path (module docstring)."""

    def _rounds(self, items: list[tuple]) -> list[list[tuple]]:
        """A run of poses split into rounds, a round holding at most one pose per robot (the next
        pose of each): the robots of a round are independent, each robot's rounds in its order."""
        if len(items) == 1:  # a pose alone (the latency's case)
            return [items]
        rounds: list[list[tuple]] = []
        seen: dict[str, int] = {}
        for item in items:
            k = seen.get(item[1], 0)
            seen[item[1]] = k + 1
            if k == len(rounds):
                rounds.append([])
            rounds[k].append(item)
        return rounds

    def _parse_round(self, items: list[tuple]) -> list[_Frame]:
        """One pose per robot: parse each, then filter and track them all at once (what the
        feedback needs; the rest waits for :meth:`_after_round`)."""
        checked = fast_poses([p for _, _, p, _ in items])
        parsed = [self._parse(r, p, t, fast) for (_, r, p, t), fast in zip(items, checked)]
        frames = self._frames([a for a in parsed if a is not None])
        live = [f for f in frames if f.mode != "idle" and f.usable]
        if live:
            filtered = filter_many([f.state.filter for f in live], stack_rows([f.raw for f in live]),
                                   [f.pose.stamp for f in live])
            for f, kp in zip(live, filtered):
                f.keypoints = kp
        # the stillness gate decides the selection now; once a robot is tracked it only marks
        # the still frames the wobble is measured on, after the feedback is out
        waiting = [f for f in frames if f.mode != "idle" and f.state.tracker is None]
        for f in waiting:
            if f.state.before_control and f.usable:
                f.state.stood_before(f.keypoints, self.params.d_pose_px)
        for f, still in zip(waiting, [] if not waiting else update_many([f.state.still for f in waiting],
                                                 [f.keypoints if f.usable else None for f in waiting],
                                                 [f.pose.stamp for f in waiting])):
            f.still, f.gated = still, True
        tracked = [f for f in frames if f.mode != "idle" and self._gate(f)]
        if tracked:
            updates = track_many([f.state.tracker for f in tracked], stack_rows([f.keypoints for f in tracked]),
                                 [f.pose.stamp for f in tracked])
            for f, update in zip(tracked, updates):
                f.update, f.phase, f.reps = update, update.phase, f.state.reps
                # causally only the time since the last frame is known: half of it, as a whole rep uses
                f.tolerance = 0.5 * update.dt * f.state.followed.reference.fps
        return frames

    def _after_round(self, frames: list[_Frame]) -> None:
        """What a round's feedback did not wait for, in pose order: the stillness gate of the
        tracked robots, the wobble and thresholds, the rep in progress and its verdict, enrolment;
        and, in a small round, the part of each tracker's next step that its belief alone decides."""
        tracked = [f.state.tracker for f in frames if f.update is not None]
        if len(tracked) <= PREPARE_MAX_ROBOTS:
            prepare_many(tracked)
        later = [f for f in frames if f.mode != "idle" and not f.gated]
        # the wobble is measured on still frames outside reps only (RobotState.tracked): a frame
        # in a rep is taken into its gate's window without measuring its speed
        for f, still in zip(later, update_many([f.state.still for f in later],
                                               [f.keypoints if f.usable else None for f in later],
                                               [f.pose.stamp for f in later],
                                               [f.update is not None and f.update.measures_wobble for f in later])):
            f.still = still
        done: list[_Frame] = []  # the frames that finish a rep: their verdicts worked out together
        for f in frames:
            if f.update is not None:
                f.state.tracked(f.update, f.keypoints, f.still, self.params)
            if f.expected is not None and f.mode == f.state.mode == "exercise" and self._rep_so_far(f):
                done.append(f)
        verdicts = dict(zip(map(id, done), rep_verdicts([f.state for f in done], self.params,
                                                         [f.update.rep.tempo for f in done],
                                                         [f.thresholds for f in done],
                                                         [f.update.rep.depth for f in done]))) if done else {}
        for f in frames:  # events in pose order
            if id(f) in verdicts:
                self._rep_done(f, verdicts[id(f)])
            elif f.expected is not None and f.mode == f.state.mode == "enroll":
                self._enroll_frame(f)

    def _parse(self, robot: str, payload: Any, arrival: float,
               fast: tuple[Pose, np.ndarray] | None = None) -> tuple[RobotState, Pose, np.ndarray, float] | None:
        """Validate one pose (``fast``: it and its keypoints when plainly valid,
        :func:`gwr.intake.fast_poses`), scale it to the model's frame; the robot's arrival
        bookkeeping. Its robot, the pose, its keypoints (25, 3) and arrival; None: dropped."""
        st = self.robots.get(robot)
        if st is None:  # no longer served here (another replica took it): not ours to answer
            return None
        st.stats["poses_in"] += 1
        if fast is not None:
            pose, kp = fast
        else:  # not plainly valid: the contract's validator decides and says why
            try:
                pose = Pose.from_dict(payload)
            except (MessageError, OverflowError) as exc:  # OverflowError: an integer beyond float range
                st.stats["dropped"] += 1
                logger.warning("%s: pose dropped (%s); %d dropped so far", robot, exc, st.stats["dropped"])
                return None
            kp = np.array(pose.keypoints, dtype=np.float64)
        st.last_pose = (kp, pose.width, pose.height, arrival)
        if pose.width != self.params.width or pose.height != self.params.height:
            kp = kp.copy()
            kp[:, 0] *= self.params.width / pose.width
            kp[:, 1] *= self.params.height / pose.height
        return st, pose, kp, arrival

    def _frames(self, arrived: list[tuple[RobotState, Pose, np.ndarray, float]]) -> list[_Frame]:
        """The round's valid poses (:meth:`_parse`, distinct robots) as frames: the estimator's
        guesses dropped, the sides it swapped put back, its spikes taken as missing
        (:mod:`gwr.spikes`) and the person's presence judged for all at once (row by row the
        numbers of one pose alone; these ran per pose, 15-20 us of a fleet's)."""
        if not arrived:
            return []
        kps = drop_unreliable(stack_rows([a[2] for a in arrived]), self.params.min_confidence)  # missing now
        present = usable_mask(kps).tolist()  # a swap moves joints with their confidences: the same counts
        stamps = [a[1].stamp for a in arrived]
        kps = swaps_back([a[0].swaps for a in arrived], kps, stamps)  # sides put back
        kps = despike_many([a[0].spikes for a in arrived], kps, stamps)  # spikes missing
        frames = []
        for (st, pose, _, arrival), kp, is_usable in zip(arrived, kps, present):
            if is_usable:
                st.last_seen, st.lost = arrival, False
            frames.append(_Frame(st, pose, kp, raw=kp, mode=st.mode, usable=is_usable))
            if is_usable:  # in every mode: a control's first poses may stand on them (RobotState.reset)
                st.recent_raw.append((kp, pose.stamp))
        return frames

    def _gate(self, frame: _Frame) -> bool:
        """The selection for a filtered pose past the stillness gate; True when it is to be tracked."""
        st, filtered, pose = frame.state, frame.keypoints, frame.pose
        if st.tracker is None and frame.still:
            self._select(st, pose.seq)
        frame.reps = st.reps
        if st.tracker is None:  # not standing still yet: what it would follow now, no rep tracked
            frame.expected = (self.model.would_follow(filtered[None], st.exercise, st.user or None) if frame.usable
                              else self.model.reference_poses(st.exercise))
            return False
        # a snapshot: a later pose of the same batch may see another selection
        frame.expected, frame.bottom, frame.user = st.followed.expected, st.followed.bottom, st.selection.user
        frame.roll, frame.scale, frame.thresholds = st.roll, st.scale, st.thresholds
        frame.phase = st.tracker.phase
        return frame.usable

    def _followed(self, exercise: str, user: str | None, expected: np.ndarray) -> Followed:
        """The prepared trajectory of ``(exercise, user)``, shared by robots; rebuilt when it changed."""
        cached = self._trajectories.get((exercise, user))
        if cached is None or cached.expected.shape != expected.shape or not np.array_equal(cached.expected, expected):
            cached = Followed(expected, PhaseReference(expected, fps=self.model.exercise_fps(exercise)))
            self._trajectories[(exercise, user)] = cached
        return cached

    def _select(self, st: RobotState, seq: int) -> None:
        """Algorithm 2 lines 1-2 once the person stands still; the phase tracker follows the choice."""
        window = st.still.window
        parent_first = self.model.reference_poses(st.exercise)[0]
        far = float(unlike_standing(window[-1:], parent_first, self.params)[0])
        if far > STANDING_PLAUSIBLE_PX:  # still, but not standing (the bottom of a squat)
            logger.debug("%s: still %.1f px from standing: not a standing pose", st.robot, far)
            return
        frame_s = st.still.frame_s
        st.still.reset()  # after a person_lost, they must stand still again
        chosen = self.model.select(window, st.exercise, st.user or None)
        st.begin(chosen, self._followed(st.exercise, chosen.user, chosen.expected), window, self.params, frame_s)
        own = bool(st.user) and chosen.user == st.user  # their body may have changed: a wider margin
        needed, reason = learning_needed(chosen, self.params, self.model.learning_trigger,
                                         joint_px=OWN_BODY_JOINT_FACTOR * self.params.d_pose_px if own else None)
        logger.info("%s: following %s for %s (%s)", st.robot, chosen.user or "the parent trajectory",
                    st.exercise, reason)
        self._emit(st, Selected(
            user=st.user or None, followed=chosen.user, exercise=st.exercise, mode=st.mode,
            seq=seq, first_frame_d_pose_px=round(chosen.d_pose_px, 3),
            max_joint_px=round(chosen.max_joint_px, 3) if math.isfinite(chosen.max_joint_px) else None,
            learning_needed=bool(needed), learning_rule=reason, scale=round(st.scale, 4)))

    def _score(self, items: list[tuple]) -> None:
        """Handle a run of poses round by round: each round tracked, scored in one batched
        distance computation and its feedback published, then its bookkeeping; order kept."""
        for one_round in self._rounds(items):
            frames = self._parse_round(one_round)
            self._publish_feedback([f for f in frames if f.expected is not None and f.mode == "exercise"])
            self._after_round(frames)

    def _publish_feedback(self, active: list[_Frame]) -> None:
        """Score the frames of a round at their phases (within the timing tolerance) and publish."""
        if not active:
            return
        tol = np.maximum(self.params.timing_tolerance_steps, [f.tolerance for f in active])
        phases = candidate_phases(np.array([f.phase for f in active]), tol)  # (k, n)
        k, n = phases.shape
        obs = rescale(stack_rows([f.keypoints for f in active]), np.array([f.scale for f in active]))
        groups = _same_trajectory(active)
        if len(groups) == 1:  # one trajectory (a robot alone): its poses at every row's phases
            expected = interpolate(active[0].expected, phases)
        else:
            expected = np.empty((k, n, N_JOINTS, 2))
            for rows in groups:
                expected[:, rows] = interpolate(active[rows[0]].expected, phases[:, rows])
        rolls = np.array([f.roll for f in active])
        errors = self.scorer(np.concatenate([obs] * k), expected.reshape((-1,) + expected.shape[2:]), self.params,
                             roll=np.tile(rolls, k))
        errors = np.fmin.reduce(errors.reshape(k, n, -1), axis=0)
        for rows in groups:  # a person deeper than the trajectory's bottom: as the rep verdict judges it
            tracked = [i for i in rows if active[i].bottom is not None]  # (not before the selection)
            if tracked:
                deep, nearer = deeper_errors(self.scorer, obs[tracked], expected[:, tracked], active[tracked[0]].bottom,
                                             self.params, rolls[tracked])
                if deep.size:
                    at = np.asarray(tracked)[deep]
                    errors[at] = np.fmin(errors[at], nearer)
        red = red_joints(errors, self.params, stack_rows([self._default_thresholds() if f.thresholds is None
                                                          else f.thresholds for f in active]))
        present = ~np.isnan(errors)
        count = present.sum(axis=1)
        if np.count_nonzero(present) == present.size:  # every joint seen: the masks change no number
            d = errors.sum(axis=1) / count
        else:
            d = np.where(count > 0, np.where(present, errors, 0.0).sum(axis=1) / np.maximum(count, 1), 0.0)
        rounded, shown = round_to(errors, 3).tolist(), self._debounced([f.state for f in active], red).tolist()
        for f, e, r, row, joint_red, mean, complete in zip(active, errors, red, rounded, shown, d.tolist(),
                                                          (count == N_JOINTS).tolist()):
            f.errors, f.red = e, r
            self._feedback(f, row, joint_red, mean, complete)

    def _default_thresholds(self) -> np.ndarray:
        """``d_t,pose`` for every joint (25,): the red threshold before a person's own is measured."""
        return np.full(N_JOINTS, self.params.d_pose_px)

    def _debounced(self, states: list[RobotState], red: np.ndarray) -> np.ndarray:
        """Red on the tablet (n, 25) for a round's robots (distinct) whose joints are ``red`` (n, 25)
        now: over the joint's threshold in most of the robot's last ``red_window`` frames.

        One frame of keypoint jitter past the threshold would otherwise make joints flicker red;
        the majority vote costs one frame (33 ms at 30 fps) before a real error shows. The rep
        summaries use every frame's own verdict. Each robot keeps its last frames' red joints and
        their counts (bool + bool is "or", so counts are uint8 sums); the round's counts are
        added and compared at once.
        """
        window = self.red_window
        if window <= 1:
            return red
        votes = np.array([st.red_votes for st in states])  # a copy, even of one robot's
        votes += red
        need: list[int] = []  # the majority of each robot's frames so far
        gone: list[int] = []
        oldest: list[np.ndarray] = []
        first: list[int] = []  # a robot's first frame: its own verdict
        majority = window // 2 + 1
        for i, st in enumerate(states):
            recent = st.recent_red
            recent.append(red[i])
            if len(recent) > window:
                gone.append(i)
                oldest.append(recent.popleft())
            elif len(recent) == 1:
                first.append(i)
            need.append(min(len(recent), majority))
            st.red_votes = votes[i]  # a view of the round's counts, each robot its own row
        if gone:
            votes[gone] -= np.array(oldest)
        shown = votes >= (need[0] if len(need) == 1 else np.array(need)[:, None])
        if first:
            shown[first] = red[first]
        return shown

    def _feedback(self, f: _Frame, rounded: list[float], joint_red: list[bool], d: float, complete: bool) -> None:
        """Publish one pose's feedback (``rounded``: its errors to 3 decimals, ``joint_red``: the
        joints shown red, ``d`` the errors' mean, ``complete``: every joint seen)."""
        st, u = f.state, f.update
        n_steps = len(f.expected)
        tempo = u.tempo if u is not None else 0.0
        message = feedback_dict(
            f.pose.seq, st.rep_frame if u is not None and u.in_rep else 0,
            rounded if complete else [None if math.isnan(e) else e for e in rounded],
            joint_red, list(compress(JOINTS, joint_red)), round(d, 3), f.reps,
            round(min(max(f.phase / max(n_steps - 1, 1), 0.0), 1.0), 4), round(tempo, 4))
        keys = self._keys.get(st.robot)
        if keys is None:
            return  # removed meanwhile
        self.bus.publish(keys["feedback"], message)
        st.stats["feedback_out"] += 1

    def _rep_so_far(self, f: _Frame) -> bool:
        """Keep a tracked frame for its rep; True when it finishes the rep (its verdict is due)."""
        st, u = f.state, f.update
        if u is None:
            return False
        st.rep_so_far(f.raw, f.pose.stamp, u)
        return u.finished and u.rep is not None

    def _rep_done(self, f: _Frame, verdict: dict[str, Any]) -> None:
        """A finished rep's verdict (:func:`gwr.live.rep_verdicts`) goes out (``rep_done``)."""
        st = f.state
        st.stats["reps"] = f.reps
        self._emit(st, RepDone.from_fields({"rep": f.reps, "user": f.user, "exercise": st.exercise, **verdict}))
        st.rep = []

    # ------------------------------------------------------------------ enrolment
    def _enroll_frame(self, f: _Frame) -> None:
        st, u = f.state, f.update
        if st.tracker is None:
            return  # not standing still yet: walking into place is no part of the baseline
        if not st.enroll_frames:  # the still frames the standing pose was taken from come first
            for raw, stamp in list(st.recent_raw)[:-1]:
                st.enroll_frames.append(raw)
                st.enroll_stamps.append(stamp)
        st.enroll_frames.append(f.raw)
        st.enroll_stamps.append(f.pose.stamp)
        if u is not None and u.finished and st.enroll_until is None:
            # a little standing after the rep, so that the baseline's own alignment sees it end
            st.enroll_until = u.clock + ENROLL_TAIL_S
        if st.enroll_until is None or u is None or u.clock < st.enroll_until:
            return
        st.enroll_until = None
        if len(st.enroll_frames) >= ENROLL_BUFFER_FRAMES:
            logger.warning("%s: enrolment recording too long; waiting for the next rep", st.robot)
            st.forget_person()
            return
        frames, stamps = np.array(st.enroll_frames), np.array(st.enroll_stamps)
        try:
            result = self.model.learn_user(st.user, frames, st.exercise, stamps=stamps, force=True)
        except ValueError as exc:  # no complete rep in what was recorded: record the next one
            logger.warning("%s: enrolment of %s not learnt from %d frames (%s); waiting for the next rep",
                           st.robot, st.user, len(frames), exc)
            st.enroll_frames.clear()
            st.enroll_stamps.clear()
            return
        self._trajectories.pop((st.exercise, st.user), None)
        self.profiles.record(st.user, {
            "event": "enrolled", "exercise": st.exercise, "triggered": result.triggered,
            "first_frame_d_pose_px": round(result.first_frame_d_pose_px, 3), "frames": int(len(frames))})
        saved = self.profiles.save(st.user)
        self._emit(st, EnrollmentDone(
            user=st.user, exercise=st.exercise, triggered=result.triggered,
            first_frame_d_pose_px=round(result.first_frame_d_pose_px, 3), profile_saved=saved))
        st.reset("idle", st.user, st.exercise)


def _same_trajectory(frames: list[_Frame]) -> list[list[int]]:
    """Indices of the frames grouped by the trajectory they follow (the same array object)."""
    groups: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        groups.setdefault(id(f.expected), []).append(i)
    return list(groups.values())
