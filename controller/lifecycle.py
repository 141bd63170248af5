"""What every long-running command shares: stop signals and the feedback service's clock.

``coach run``/``simulate``/``demo`` (through :mod:`controller.host`) and ``coach serve`` stop and
tick the same way. Kept apart from the host so that ``coach serve``, a headless service, loads
neither the robot's adapters nor the tablet.

- :class:`StopSignals`: SIGINT/SIGTERM end the session as a head touch does (farewell, tablet hidden,
  the robot's settings restored, report written); a second signal, or a session that has not ended
  ``STOP_GRACE_S`` after the first, cancels what is left (the cleanup still runs). Without a
  session (``coach serve``) the first signal cancels the command's main task at once.
- :func:`tick_forever`: ``FeedbackService.tick()`` on a timer (``person_lost``, ``positioning``).
"""
from __future__ import annotations

import asyncio
import logging
import signal
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from controller.session import CoachSession
    from gwr.service import FeedbackService

logger = logging.getLogger(__name__)

TICK_S = 0.02  # real seconds between the in-process feedback service's timer ticks
STOP_GRACE_S = 15.0  # after a stop signal, the session has this long to say goodbye


class StopSignals:
    """SIGINT/SIGTERM while a command runs: ask the session to end (farewell), then give up after a grace."""

    def __init__(self, grace_s: float = STOP_GRACE_S) -> None:
        self.grace_s = grace_s
        self.received: str | None = None
        self.session: CoachSession | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._main: asyncio.Task[Any] | None = None

    def __enter__(self) -> StopSignals:
        self._loop, self._main = asyncio.get_running_loop(), asyncio.current_task()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._loop.add_signal_handler(sig, self._on_signal, sig)
            except (RuntimeError, ValueError):  # not the main thread (tests running a command in a thread)
                logger.debug("cannot handle %s here", sig.name)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._loop.remove_signal_handler(sig)
            except (RuntimeError, ValueError):
                pass

    def _on_signal(self, sig: signal.Signals) -> None:
        first = self.received is None
        self.received = self.received or sig.name
        session = self.session
        if first and session is not None and session.running:
            logger.warning("%s: ending the session (again to stop at once)", sig.name)
            session.request_stop(sig.name)
            self._loop.call_later(self.grace_s, self._cancel)
        else:
            logger.warning("%s: stopping now", sig.name)
            self._cancel()

    def _cancel(self) -> None:
        if self._main is not None and not self._main.done():
            self._main.cancel()


async def tick_forever(service: Callable[[], FeedbackService | None], period_s: float = TICK_S) -> None:
    """The feedback service's clock: ``tick()`` every ``period_s`` while ``service()`` gives one."""
    while True:
        current = service()
        if current is not None:
            current.tick()
        await asyncio.sleep(period_s)


__all__ = ["STOP_GRACE_S", "TICK_S", "StopSignals", "tick_forever"]
