"""The feedback service's hand-off from the transport's threads to its one worker thread.

A burst of poses is handled right on the transport's thread when the worker waits for work and
nothing is queued (no hand-off, no thread wake-up, and while it is handled the transport gathers
the next burst); otherwise it is queued, and the worker takes everything pending at once, so the
service can score it in one batch (:mod:`gwr.rounds`). A burst of one is handled on arrival only
when it comes alone (none in the last ``INLINE_GAP_S``): poses handed over one by one in a burst
are cheaper batched by the worker. Controls travel through the same queue, so a ``start``
affects exactly the poses sent after it; their caller waits for the reply, at most
``CONTROL_TIMEOUT_S``. What is queued is handled in order, and only once a burst being handled on arrival is done
(what was queued meanwhile came after it), so a robot's order holds. Before
:meth:`Handoff.start` and once :meth:`Handoff.close` has begun, whatever comes (a transport
thread still delivering) is handled in its caller's thread: nothing is queued where no worker
will take it.

:class:`Handoff` knows nothing of what the messages mean: it is given the service's ``handle``
(a list of messages, in order, handled without raising) and queues ``("pose", robot, payload,
arrival)`` and ``("control", robot, request, future)``, the future for ``handle`` to resolve.
"""
from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

from gwr.messages import ControlReply

logger = logging.getLogger(__name__)

CONTROL_TIMEOUT_S = 5.0
INLINE_GAP_S = 0.002  # a pose this long after the previous one comes alone: handled on arrival
JOIN_TIMEOUT_S = 10.0  # how long close() waits for the worker to finish its batch

Handler = Callable[[list[tuple]], None]  # handles messages in order; must not raise


class Handoff:
    """Messages from any thread to ``handle`` on one worker thread, in order (module docstring).

    Parameters
    ----------
    handle : callable(list of tuples)
        Called with the messages, in order: on the worker thread, on a pose submitter's thread
        (a burst handled on arrival) or, at :meth:`close` and :meth:`drain`, on the caller's.
        Calls may overlap (a burst on arrival while the worker takes what was queued beside it):
        ``handle`` serialises them itself.
    name : str, default="feedback-service"
        The worker thread's name.
    """

    def __init__(self, handle: Handler, *, name: str = "feedback-service") -> None:
        self.handle, self.name = handle, name
        self._queue: deque = deque()
        self._idle = False  # the worker waits for work
        self._inline = False  # a burst is being handled on the transport's thread
        self._last_arrival = -math.inf
        self._in_hand: list[float] = []  # the first arrival of each list being handled
        self._wake = threading.Condition()
        self._worker: threading.Thread | None = None
        self._running = False

    def start(self) -> None:
        """Start the worker thread."""
        self._running = True
        self._worker = threading.Thread(target=self._work, name=self.name, daemon=True)
        self._worker.start()

    def close(self) -> None:
        """Stop the worker once the queue is empty, then handle whatever came meanwhile; what comes
        after this began is handled in its caller's thread."""
        with self._wake:  # under the lock submitters queue with: what they queued is drained below
            self._running = False
            self._wake.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=JOIN_TIMEOUT_S)
            self._worker = None
        self.drain()

    def submit_poses(self, items: list[tuple], now: float) -> None:
        """Hand over a burst of ``("pose", ...)`` messages that arrived at ``now`` (module docstring)."""
        with self._wake:
            alone = len(items) > 1 or now - self._last_arrival >= INLINE_GAP_S
            self._last_arrival = now
            closing = not self._running
            inline = not closing and alone and self._idle and not self._queue and not self._inline
            if inline:
                self._inline = True
                self._in_hand.append(now)
            elif not closing:
                self._queue.extend(items)
                if self._idle:
                    self._wake.notify()
        if closing:  # no worker to take it
            self.handle(items)
        elif inline:
            try:
                self.handle(items)
            finally:
                with self._wake:
                    self._inline = False
                    self._in_hand.remove(now)
                    if self._queue and self._idle:
                        self._wake.notify()  # what came meanwhile waited for this burst

    def ask(self, robot: str, request: Any) -> dict[str, Any]:
        """Queue one control request and wait for its reply; always returns a reply dict."""
        done: Future = Future()
        item = ("control", robot, request, done)
        with self._wake:
            queued = self._running
            if queued:
                self._queue.append(item)
                self._wake.notify()
        if not queued:  # no worker to wait for
            self.handle([item])
        try:
            return done.result(timeout=CONTROL_TIMEOUT_S)
        except FutureTimeout:  # the worker is stuck; the caller still gets a reply
            return ControlReply(False, f"service busy: no answer within {CONTROL_TIMEOUT_S:g} s").to_dict()

    def _work(self) -> None:
        while True:
            with self._wake:
                # Producers notify only while _idle is set; checking the queue and waiting happen
                # under the lock they notify with, so no wake-up is lost.
                # A burst handled on arrival goes first: what was queued behind it came later.
                self._idle = True
                while (not self._queue or self._inline) and self._running:
                    self._wake.wait(0.5)
                self._idle = False
                if not self._queue and not self._running:
                    return
            self.drain()

    def drain(self) -> None:
        """Handle everything queued, in order, in the caller's thread."""
        while True:
            with self._wake:
                items = list(self._queue)
                self._queue.clear()
                if not items:
                    return
                first = _first_arrival(items)
                self._in_hand.append(first)
            try:
                self.handle(items)
            finally:
                with self._wake:
                    self._in_hand.remove(first)

    def handled_until(self, now: float) -> float:
        """The arrival time before which every pose has been handled: ``now`` when nothing waits,
        else the first arrival of what is queued or being handled. The service judges a person
        lost by it, so a backlog (a burst that takes over a second to score) is not a person gone."""
        with self._wake:
            waiting = [*self._in_hand, _first_arrival(self._queue)]
        return min(now, *waiting)


def _first_arrival(items: Any) -> float:
    """The arrival stamp of the first pose among queued messages (``inf`` for controls alone)."""
    return next((item[3] for item in items if item[0] == "pose"), math.inf)


__all__ = ["CONTROL_TIMEOUT_S", "INLINE_GAP_S", "Handoff"]
