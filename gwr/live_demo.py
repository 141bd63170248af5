"""A demonstration recorded live: kept from the moment the expert stands still, its reps counted as they come.

``coach record --robot`` asks the expert to stand still and then perform the exercise N times,
counting each rep aloud. :class:`LiveDemonstration` takes the poses as the camera delivers them:

- it keeps nothing until the person has held one pose for ``hold_s`` (within ``hold_share`` of
  their body height, :func:`gwr.demonstration.is_held`): longer than the bottom of a squat is
  held, so a recording that starts while the person is already moving still starts standing,
  and the first frames are the standing pose :mod:`gwr.demonstration` measures excursions from;
- every ``recount_s`` it finds the reps of what it kept with :func:`gwr.demonstration.find_demo_reps`,
  the very rule the recording is judged by at the end, on the same poses (:meth:`steady`: the
  camera's uneven frames, 8-30 a second, resampled to ``STEADY_FPS``), so the reps counted aloud
  are the reps found (a count only ever grows: a rep once announced stays announced).

Numpy only; the caller runs :meth:`LiveDemonstration.update` off its event loop.
"""
from __future__ import annotations

import logging
import math
from collections import deque

import numpy as np

from gwr.demonstration import DemonstrationParams, find_demo_reps, is_held, uniform
from gwr.feedback import body_height
from gwr.positioning import usable

logger = logging.getLogger(__name__)

HOLD_S = 1.0
RECOUNT_S = 0.5
STEADY_FPS = 30.0  # the camera's uneven frames are resampled to this rate before reps are found
MAX_FRAME_GAP_S = 1.0  # a joint unseen for longer is not interpolated across (the tracker's max_gap_s)


class LiveDemonstration:
    """The poses of a live demonstration and its reps so far (module docstring).

    Parameters
    ----------
    params : DemonstrationParams, default=DemonstrationParams()
    hold_s : float, default=HOLD_S
        How long the person must hold a pose before the recording starts.
    recount_s : float, default=RECOUNT_S
    """

    def __init__(self, params: DemonstrationParams | None = None, *, hold_s: float = HOLD_S,
                 recount_s: float = RECOUNT_S) -> None:
        if not (math.isfinite(hold_s) and hold_s > 0 and math.isfinite(recount_s) and recount_s >= 0):
            raise ValueError(f"hold_s={hold_s!r} must be > 0 and recount_s={recount_s!r} >= 0")
        self.params = (params or DemonstrationParams()).check()
        self.hold_s, self.recount_s = float(hold_s), float(recount_s)
        self.reps = 0
        self._waiting: deque[tuple[np.ndarray, float]] = deque()
        self._poses: list[np.ndarray] = []
        self._stamps: list[float] = []
        self._counted_at = -math.inf

    @property
    def started(self) -> bool:
        """The person has stood still: poses are kept."""
        return bool(self._poses)

    @property
    def keypoints(self) -> np.ndarray:
        """The poses kept (n, 25, 3)."""
        return np.stack(self._poses) if self._poses else np.zeros((0, 25, 3))

    @property
    def stamps(self) -> np.ndarray:
        """Their stamps (n,) s."""
        return np.asarray(self._stamps, dtype=np.float64)

    @property
    def fps(self) -> float:
        """The rate the poses came at: one over the median interval (30 before two poses)."""
        gaps = np.diff(self.stamps)
        gaps = gaps[gaps > 0]
        return float(1.0 / np.median(gaps)) if gaps.size else 30.0

    def steady(self) -> np.ndarray:
        """The poses kept, resampled to one every ``1 / STEADY_FPS`` s (m, 25, 3)."""
        return uniform(self.keypoints, self.stamps, STEADY_FPS, max_gap_s=MAX_FRAME_GAP_S)

    def update(self, keypoints: np.ndarray, stamp: float) -> int:
        """Take the next pose (25, 3) taken at ``stamp`` s; the number of reps it completed (0 or more)."""
        kp = np.asarray(keypoints, dtype=np.float64)
        if not self.started:
            self._wait(kp, float(stamp))
            return 0
        if stamp <= self._stamps[-1]:
            return 0  # a repeated or older frame: no new information
        self._poses.append(kp)
        self._stamps.append(float(stamp))
        if stamp - self._counted_at < self.recount_s:
            return 0
        self._counted_at = float(stamp)
        found = find_demo_reps(self.steady(), fps=STEADY_FPS, params=self.params)
        new = max(len(found.reps) - self.reps, 0)
        self.reps += new
        return new

    def _wait(self, kp: np.ndarray, stamp: float) -> None:
        """Before the start: keep the last ``hold_s`` of usable poses; start once they are held."""
        if not usable(kp):
            self._waiting.clear()
            return
        if self._waiting and stamp <= self._waiting[-1][1]:
            return
        self._waiting.append((kp, stamp))
        while self._waiting and stamp - self._waiting[0][1] > self.hold_s:
            self._waiting.popleft()
        window = np.stack([p for p, _ in self._waiting])
        covered = stamp - self._waiting[0][1] >= self.hold_s * 0.9
        if len(window) >= 3 and covered:
            tolerance = self.params.hold_share * max(body_height(window[-1]), 1.0)
            if is_held(window, tolerance):
                self._poses = [p for p, _ in self._waiting]
                self._stamps = [t for _, t in self._waiting]
                self._waiting.clear()
                logger.info("the person stands still: recording the demonstration")
