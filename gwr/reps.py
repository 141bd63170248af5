"""Reps from a stream of phases: where each starts and ends, and its tempo (:mod:`gwr.phase`).

A rep starts when the phase passes the trajectory's ``start_step`` (``leave_fraction`` of its
excursion from standing) and is done when it passes ``return_step`` (within
``return_fraction`` of its end pose) — or comes back to the start from past ``peak_step``, the
deepest point (the way up near standing looks like the way down near it); its
frames are those past ``leave_step``. Tempo is the expert's time between the two
``leave_fraction`` crossings (``duration_s``) over this rep's, crossing times interpolated
between frames: 1.0 the expert's speed, 2.0 twice as fast.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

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
        if self.in_rep and phase <= ref.leave_step:
            if self._prev is not None and self._prev[0] >= getattr(ref, "peak_step", ref.finish_step):
                # back at standing from past the bottom: the way up near standing looks like the start
                finished = self._finish(*self._prev, frame - 1)
            else:
                self.in_rep, aborted = False, True
                logger.debug("rep broken off at frame %d", frame)
        if not self.in_rep:
            if ref.leave_step < phase < ref.return_step and self._first_frame < 0:
                self._first_frame = frame
            if phase <= ref.leave_step:
                self._first_frame = -1
            if ref.start_step <= phase < ref.return_step and (self._prev is None or self._prev[0] < ref.start_step):
                self.in_rep, started = True, True
                self._t_start = self._cross(ref.start_step, phase, stamp)
                if self._first_frame < 0:
                    self._first_frame = frame
        if self.in_rep:
            if phase >= ref.finish_step and math.isnan(self._t_finish):
                self._t_finish = self._cross(ref.finish_step, phase, stamp)
            if phase >= ref.return_step:
                finished = self._finish(phase, stamp, frame)
        self._prev = (phase, stamp)
        return started, finished, aborted

    def _finish(self, phase: float, stamp: float, frame: int) -> bool:
        """Close the rep in progress on ``frame``."""
        if math.isnan(self._t_finish):
            self._t_finish = stamp
        self.reps += 1
        duration = max(self._t_finish - self._t_start, 1e-6)
        self.spans.append(RepSpan(self.reps, self._first_frame, frame, self._t_start, self._t_finish,
                                  self.ref.duration_s / duration))
        self.in_rep = False
        self._first_frame, self._t_finish = -1, math.nan
        return True

    def close(self, frame: int) -> bool:
        """The recording ended: a rep past its way-up crossing (``finish_step``) counts as done."""
        if self.in_rep and self._prev is not None and self._prev[0] >= self.ref.finish_step:
            return self._finish(*self._prev, frame)
        return False

    @property
    def tempo(self) -> float:
        return self.spans[-1].tempo if self.spans else 0.0
