"""The live view on Pepper's tablet: the camera frame with the skeleton drawn green/red, and its trace.

The paper mirrors the camera on the tablet with the OpenPose skeleton drawn on it, each joint red
when its error exceeds ``d_t,pose``. :class:`LiveView` listens to ``coach/<robot>/pose`` and
``coach/<robot>/feedback``, draws the latest pose on the latest camera frame (shared with the pose
loop through an :class:`~adapters.frames.FrameFeed`, or a plain background) with
:func:`adapters.overlay.draw_overlay`, and hands it to the :class:`~adapters.tablet.TabletServer` a
few times a second; drawing and JPEG encoding run in a worker thread, off the event loop. Poses and
feedback are decoded once into :class:`~gwr.messages.Pose` and :class:`~gwr.messages.Feedback`;
one that does not follow the wire contract is dropped and counted (:attr:`LiveView.dropped`). When
it stops, the tablet server stops streaming (the session's page is dead).
It also keeps, per repetition, what the session report plots: the per-frame ``d_pose`` and the
frame with the most red joints.
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from adapters.frames import FrameFeed
from adapters.overlay import draw_overlay
from adapters.robot import grey_frame
from adapters.tablet import TabletServer
from gwr.messages import DEFAULT_PREFIX, Feedback, MessageError, Pose, key

logger = logging.getLogger(__name__)

REFRESH_S = 0.1  # tablet refresh period (the page's stream sends the latest frame)
FEEDBACK_FRESH_S = 0.5  # red/green from feedback older than this is no longer drawn
POSE_MEMORY = 256  # poses kept to pair a feedback with the pose it scored


@dataclass
class RepTrace:
    """One repetition's feedback, as the report plots it (service rep numbering, 1-based)."""

    index: int
    d_pose_px: list[float] = field(default_factory=list)
    red_counts: list[int] = field(default_factory=list)
    worst: tuple[int, list[list[float]], list[bool]] | None = None  # red count, keypoints, joint_red


class LiveView:
    """Draws the overlay for the tablet and records the per-rep trace.

    Parameters
    ----------
    bus : Bus
    tablet : TabletServer or None
        None: nothing is drawn, only the trace is kept.
    frames : FrameFeed or None
        The camera's frames (the latest is drawn); None (or no frame yet) draws on a plain background.
        The view is the feed's last consumer: :meth:`stop` stops the feed too.
    """

    def __init__(self, bus: Any, tablet: TabletServer | None, frames: FrameFeed | None = None, *,
                 robot_id: str = "pepper", prefix: str = DEFAULT_PREFIX, refresh_s: float = REFRESH_S) -> None:
        self.bus, self.tablet, self.frames = bus, tablet, frames
        self.keys = {k: key(robot_id, k, prefix) for k in ("pose", "feedback")}
        self.refresh_s = refresh_s
        self.keypoints: np.ndarray | None = None
        self.joint_red: list[bool] | None = None
        self.instruction: str | None = None
        self.rep: int | None = None
        self.traces: dict[int, RepTrace] = {}
        self.frames_drawn = 0
        self.dropped = 0  # poses and feedback that did not follow the wire contract
        self._poses: OrderedDict[int, list[list[float]]] = OrderedDict()
        self._feedback_at = -np.inf
        self._rep_offset = 0
        self._last_rep = 0
        self._handles: list[Any] = []
        self._task: asyncio.Task[None] | None = None

    def start(self) -> LiveView:
        """Subscribe and start drawing (on the running loop)."""
        self._handles = [self.bus.subscribe(self.keys["pose"], self._on_pose),
                         self.bus.subscribe(self.keys["feedback"], self._on_feedback)]
        if self.tablet is not None:
            self._task = asyncio.get_running_loop().create_task(self._draw_loop())
        return self

    async def stop(self) -> None:
        for handle in self._handles:
            handle.close()
        self._handles = []
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
        if self.frames is not None:
            await self.frames.stop()
        if self.tablet is not None:
            self.tablet.end()

    def update(self, change: dict[str, Any]) -> None:
        """What the session wants shown: ``instruction`` (str, "" clears) and/or ``rep``."""
        if "instruction" in change:
            self.instruction = change["instruction"] or None
        if change.get("rep") is not None:
            self.rep = int(change["rep"])

    # ------------------------------------------------------------------ bus input (on the loop)
    def _decoded(self, kind: type[Pose] | type[Feedback], payload: Any) -> Any:
        try:
            return kind.from_dict(payload)
        except MessageError as exc:
            self.dropped += 1
            logger.debug("live view: dropped a %s (%s); %d dropped so far", kind.__name__, exc, self.dropped)
            return None

    def _on_pose(self, _key: str, payload: Any) -> None:
        pose = self._decoded(Pose, payload)
        if pose is None:
            return
        self.keypoints = np.asarray(pose.keypoints, dtype=np.float64)
        self._poses[pose.seq] = pose.keypoints
        while len(self._poses) > POSE_MEMORY:
            self._poses.popitem(last=False)

    def _on_feedback(self, _key: str, payload: Any) -> None:
        feedback = self._decoded(Feedback, payload)
        if feedback is None:
            return
        self.joint_red = list(feedback.joint_red)
        self._feedback_at = time.monotonic()
        rep = feedback.rep
        if rep < self._last_rep:  # the service started counting again (a new start)
            self._rep_offset += self._last_rep
        # feedback during rep k says k - 1 reps are done; the frame that completes rep k already
        # says k, and still belongs to rep k
        finishing = rep > self._last_rep
        self._last_rep = rep
        index = self._rep_offset + rep + (0 if finishing else 1)
        trace = self.traces.setdefault(index, RepTrace(index))
        trace.d_pose_px.append(feedback.d_pose_px)
        n_red = sum(self.joint_red)
        trace.red_counts.append(n_red)
        pose = self._poses.get(feedback.seq)
        in_rep = feedback.frame > 0  # not the standing between reps
        if pose is not None and in_rep and (trace.worst is None or n_red > trace.worst[0]):
            trace.worst = (n_red, pose, list(self.joint_red))

    # ------------------------------------------------------------------ drawing
    def _frame(self) -> np.ndarray:
        latest = self.frames.latest() if self.frames is not None else None
        return latest.image if latest is not None else grey_frame()

    def render(self, frame: np.ndarray) -> np.ndarray:
        """The overlay of the latest pose and feedback on ``frame``."""
        return self._draw(frame, self.keypoints, self._fresh_red(), self.rep, self.instruction)

    def _fresh_red(self) -> list[bool] | None:
        """The latest red/green, while it is fresh (``FEEDBACK_FRESH_S``)."""
        return self.joint_red if time.monotonic() - self._feedback_at < FEEDBACK_FRESH_S else None

    @staticmethod
    def _draw(frame: np.ndarray, keypoints: np.ndarray | None, red: list[bool] | None, rep: int | None,
              instruction: str | None) -> np.ndarray:
        if keypoints is None:
            return frame
        return draw_overlay(frame, keypoints, red, rep=rep, instruction=instruction)

    def _show(self, frame: np.ndarray, keypoints: np.ndarray | None, red: list[bool] | None, rep: int | None,
              instruction: str | None) -> None:
        """Draw and hand to the tablet (JPEG-encoded there): in a worker thread."""
        assert self.tablet is not None
        self.tablet.update(self._draw(frame, keypoints, red, rep, instruction), rep=rep, instruction=instruction or "")

    async def _draw_loop(self) -> None:
        assert self.tablet is not None
        while True:
            # what is drawn is taken here, on the loop; the bus callbacks replace it, never change it
            await asyncio.to_thread(self._show, self._frame(), self.keypoints, self._fresh_red(), self.rep,
                                    self.instruction)
            self.frames_drawn += 1
            await asyncio.sleep(self.refresh_s)
