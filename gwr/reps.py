"""Reps from a stream of phases: where each starts and ends, and its tempo (:mod:`gwr.phase`).

A rep starts when the phase passes the trajectory's ``start_step`` (``leave_fraction`` of its
excursion from standing) and is done when it passes ``return_step`` (within
``return_fraction`` of its end pose) — or comes back to the start from past ``peak_step``, the
deepest point (the way up near standing looks like the way down near it), or rests
(``rest_s`` without moving on by a step) past ``finish_step``: a person back up seldom stands
exactly as the trajectory ends, and the path may hold just short of ``return_step`` until the
next rep; the rep then ends where the rest began. Its frames are those past ``leave_step``. A
recording that ends on a rep's way up past ``close_step`` (``close_fraction`` of the excursion
from the end), or past the deepest point with the person back within ``close_fraction`` of
their own deepest pose's distance from standing, counts that rep: it was cut as they stood up. A rep
that turns back before the deepest point, having reached ``shallow_fraction`` of the excursion, and
comes back to standing is a rep too, not deep enough (``RepSpan.depth``): a half squat gets its
verdict, where a bow or a fidget does not. Tempo is the expert's time between the two
``leave_fraction`` crossings (``duration_s``) over this rep's, crossing times interpolated
between frames: 1.0 the expert's speed, 2.0 twice as fast.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)


@dataclass
class RepSpan:
    """One completed rep: frames, crossing times and tempo."""

    index: int  # 1-based
    start_frame: int  # first frame past ``leave_step``
    end_frame: int  # the frame that passed ``return_step``
    start_s: float
    end_s: float
    tempo: float
    depth: float = 1.0  # turned back short of the deepest step: the share of the excursion it reached


class RepCounter:
    """Turns a stream of (phase, stamp) into rep starts and ends (module docstring)."""

    def __init__(self, reference: Any) -> None:
        """``reference``: a :class:`gwr.phase.PhaseReference` (its rep landmarks and ``duration_s``)."""
        self.ref = reference
        self.reps = 0
        self.in_rep = False
        self.spans: list[RepSpan] = []
        self._prev: tuple[float, float] | None = None
        self._first_frame = -1
        self._t_start = self._t_finish = math.nan
        self._rest: tuple[float, float, int] | None = None  # (phase, stamp, frame) the phase last moved on
        self._deepest, self._t_deepest = 0.0, math.nan  # the furthest phase of the rep in progress, reached then

    def _cross(self, level: float, phase: float, stamp: float) -> float:
        """Time the phase passed ``level`` between the previous frame and this one."""
        if self._prev is None:
            return stamp
        p0, t0 = self._prev
        if p0 >= level or phase <= p0:
            return stamp
        return t0 + (level - p0) / (phase - p0) * (stamp - t0)

    def update(self, phase: float, stamp: float, frame: int) -> tuple[bool, bool, bool]:
        """(started, finished, aborted) for this frame."""
        ref = self.ref
        started = finished = aborted = False
        if self._prev is not None and self._prev[0] >= ref.return_step and phase < self._prev[0]:
            self._prev = (0.0, self._prev[1])  # wrapped to the start: the next rep begins from standing
        if self.in_rep and self.back_at_standing(phase):
            if self._prev is not None and self._prev[0] >= getattr(ref, "peak_step", ref.finish_step):
                # back at standing from past the bottom: the way up near standing looks like the start
                finished = self._finish(*self._prev, frame - 1)
            elif self._prev is not None and ref.reach(self._deepest) >= ref.params.shallow_fraction:
                # back at standing from part of the way down: a rep, not deep enough
                finished = self._finish(*self._prev, frame - 1, depth=ref.reach(self._deepest))
            else:
                self.in_rep, aborted = False, True
                logger.debug("rep broken off at frame %d", frame)
        if not self.in_rep:
            if ref.leave_step < phase < ref.return_step and self._first_frame < 0:
                self._first_frame = frame
            if phase <= ref.leave_step or phase >= ref.return_step:  # standing, at either end
                self._first_frame = -1
            if ref.start_step <= phase < ref.return_step and (self._prev is None or self._prev[0] < ref.start_step):
                self.in_rep, started, self._rest, self._deepest, self._t_deepest = True, True, None, phase, stamp
                self._t_start = self._cross(ref.start_step, phase, stamp)
                if self._first_frame < 0:
                    self._first_frame = frame
        if self.in_rep:
            if phase > self._deepest:
                self._deepest, self._t_deepest = phase, stamp
            if phase >= ref.finish_step and math.isnan(self._t_finish):
                self._t_finish = self._cross(ref.finish_step, phase, stamp)
            if phase >= ref.return_step:
                finished = self._finish(phase, stamp, frame)
            elif phase >= ref.finish_step:
                finished = self._resting(phase, stamp, frame)
        self._prev = (phase, stamp)
        return started, finished, aborted

    def _resting(self, phase: float, stamp: float, frame: int) -> bool:
        """Past ``finish_step`` and short of ``return_step``: done once the phase has not moved on
        by a step for ``rest_s``, on the frame the rest began."""
        if self._rest is None or phase - self._rest[0] >= 1.0:
            self._rest = (phase, stamp, frame)
            return False
        if stamp - self._rest[1] < self.ref.params.rest_s:
            return False
        return self._finish(*self._rest)

    def _finish(self, phase: float, stamp: float, frame: int, depth: float = 1.0) -> bool:
        """Close the rep in progress on ``frame``; a shallow one (``depth`` < 1) is timed on its way
        down, against the expert's time over the same steps."""
        ref = self.ref
        if math.isnan(self._t_finish):
            self._t_finish = stamp
        self.reps += 1
        duration = max(self._t_finish - self._t_start, 1e-6)
        tempo = ref.duration_s / duration
        if depth < 1.0:  # timed on its way down, to its deepest step: the way back up reads late on the path
            tempo = (self._deepest - ref.start_step) / ref.fps / max(self._t_deepest - self._t_start, 1e-6)
        self.spans.append(RepSpan(self.reps, self._first_frame, frame, self._t_start, self._t_finish, tempo, depth))
        self.in_rep = False
        self._first_frame, self._t_finish, self._rest = -1, math.nan, None
        return True

    def back_at_standing(self, phase: float) -> bool:
        """A rep in progress is over at ``phase``: at or below ``leave_step``, or below
        ``start_step`` once it went ``shallow_fraction`` of the excursion deep (a standing pose can
        read a few steps into the trajectory, where its first poses hardly differ from it)."""
        ref = self.ref
        return phase <= ref.leave_step or (
            phase < ref.start_step and ref.reach(self._deepest) >= ref.params.shallow_fraction)

    @property
    def first_frame(self) -> int:
        """The first frame of the rep in progress (-1 outside one)."""
        return self._first_frame if self.in_rep else -1

    def close(self, frame: int, returned: float = math.nan) -> bool:
        """The recording ended: a rep on its way up past ``close_step`` counts as done, or past the
        deepest point with the person's last pose ``returned`` to within ``close_fraction`` of
        their deepest in this rep (distances from their standing pose: a phase that lags a pose
        off the trajectory, as in a forward lean, still sees the person come back up)."""
        if not self.in_rep or self._prev is None:
            return False
        phase, ref = self._prev[0], self.ref
        if phase >= ref.close_step or (phase >= ref.peak_step and returned <= ref.params.close_fraction):
            return self._finish(*self._prev, frame)
        return False

    @property
    def tempo(self) -> float:
        return self.spans[-1].tempo if self.spans else 0.0


TIMED_SHARE = 0.8  # a shallow rep is timed to where it reaches this share of its own deepest


def excursion_tempo(ref: Any, away: np.ndarray, times: np.ndarray) -> float | None:
    """The tempo of a rep turned back short of the deepest step, seen whole (offline): the person's
    own way down, from where they pass ``leave_fraction`` of the trajectory's excursion to where
    they reach ``TIMED_SHARE`` of their own deepest, against the expert's time between the steps
    where the trajectory is as far.

    ``away`` (n,) the rep's frames' shares of the trajectory's excursion
    (:meth:`gwr.phase.PhaseReference.departures`), ``times`` (n,) seconds. The path's own steps
    time such a rep poorly: turned back after a few steps it holds or lags by a step or two, and
    a few steps over a few frames is no ratio. The turn itself is left out, as the keypoint
    filter rounds it off. None when the frames do not show the way down.
    """
    away = np.asarray(away, dtype=np.float64)
    if not np.isfinite(away).any():
        return None
    deepest = int(np.nanargmax(away))
    low, high = ref.params.leave_fraction, TIMED_SHARE * float(away[deepest])
    if high <= low:
        return None
    t_low, t_high = (_crossing(away[:deepest + 1], times[:deepest + 1], level) for level in (low, high))
    if t_low is None or t_high is None or not t_high > t_low:
        return None
    steps = ref.step_down(np.array([low, high]))
    return float((steps[1] - steps[0]) / ref.fps / (t_high - t_low))


def _crossing(away: np.ndarray, times: np.ndarray, level: float) -> float | None:
    """When ``away`` (n,) last rose through ``level`` (interpolated between frames), or None."""
    below = np.flatnonzero(np.nan_to_num(away[:-1], nan=np.inf) < level)
    below = below[np.nan_to_num(away[below + 1], nan=-np.inf) >= level]
    if not below.size:
        return None
    i = int(below[-1])
    a, b = away[i], away[i + 1]
    return float(times[i] + (times[i + 1] - times[i]) * (level - a) / (b - a))
