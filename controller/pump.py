"""The triggers of a machine's model, handled one at a time in the order they came, and the model's
background tasks (speech, gestures, control queries), kept until done, their failures recorded.

A bus event, a finished speech or a timeout only queues its trigger (or a callable deciding on one
when its turn comes); the pump fires it if the active state answers it, so a trigger fired while a
transition runs comes after it. :meth:`TriggerPump.quiet` tells when nothing is left to do.
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from controller.tasks import spawn

logger = logging.getLogger(__name__)

Item = str | Callable[[], str | None]


class Machine(Protocol):
    @property
    def state(self) -> str: ...

    def answers(self) -> tuple[str, ...]: ...

    async def fire(self, trigger: str) -> None: ...


class TriggerPump:
    """Queued triggers for ``machine`` and the tasks of its model; failures are appended to ``errors``."""

    def __init__(self, machine: Machine, errors: list[str]) -> None:
        self.machine, self.errors = machine, errors
        self.tasks: set[asyncio.Task[Any]] = set()
        self._inbox: asyncio.Queue[Item] = asyncio.Queue()
        self._task: asyncio.Task[Any] | None = None
        self._busy = False

    @property
    def open(self) -> bool:
        """Pumping: started and not closed."""
        return self._task is not None and not self._task.done()

    def start(self) -> None:
        """Start pumping (on the running loop); what was queued before comes first."""
        self._task = self.spawn(self._pump(), "trigger pump")

    def put(self, item: Item) -> None:
        """Queue a trigger, or a callable deciding on the trigger when its turn comes (None: nothing)."""
        self._inbox.put_nowait(item)

    def spawn(self, coro: Awaitable[Any], what: str) -> asyncio.Task[Any]:
        """Run ``coro`` beside the machine until it ends (or :meth:`close`); a failure is recorded."""
        return spawn(coro, what, self.tasks, self.errors)

    def quiet(self) -> bool:
        """Nothing left to do now: no trigger queued or being handled, no task under way (a state's
        timer may still be running)."""
        return (self._inbox.empty() and not self._busy
                and all(t is self._task or t.done() for t in self.tasks))

    async def close(self, grace_s: float) -> None:
        """Stop pumping; what is under way (the farewell, hiding the tablet) gets ``grace_s`` to finish."""
        if self._task is not None:
            self._task.cancel()
        tasks = [t for t in self.tasks if not t.done()]
        under_way = [t for t in tasks if t is not self._task]
        if under_way:
            await asyncio.wait(under_way, timeout=grace_s)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self.tasks.clear()

    async def _pump(self) -> None:
        while True:
            item = await self._inbox.get()
            self._busy = True
            try:
                await self._handle(item)
            finally:
                self._busy = False

    async def _handle(self, item: Item) -> None:
        trigger = item() if callable(item) else item
        if trigger is None:
            return
        if trigger not in self.machine.answers():
            logger.debug("%s ignores %s", self.machine.state, trigger)
            return
        try:
            await self.machine.fire(trigger)
        except Exception as exc:  # a failing callback must not stop the session's event handling
            logger.exception("trigger %s failed in %s", trigger, self.machine.state)
            self.errors.append(f"{trigger} in {self.machine.state}: {exc}")
