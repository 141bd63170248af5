"""Background tasks of a session: kept until done, their failures logged and recorded, never lost."""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable
from typing import Any

logger = logging.getLogger(__name__)


def spawn(coro: Awaitable[Any], what: str, tasks: set[asyncio.Task[Any]], errors: list[str]) -> asyncio.Task[Any]:
    """Run ``coro`` as a task held in ``tasks`` until it ends; a failure is logged and appended to
    ``errors`` as ``"<what>: <exception>"``."""
    task = asyncio.ensure_future(coro)
    tasks.add(task)

    def done(t: asyncio.Task[Any]) -> None:
        tasks.discard(t)
        if not t.cancelled() and t.exception() is not None:
            logger.error("%s failed: %s", what, t.exception())
            errors.append(f"{what}: {t.exception()}")
    task.add_done_callback(done)
    return task
