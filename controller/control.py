"""The session's requests to the feedback service: ``coach/<robot>/control`` (start, stop, enroll).

The service's mode as the session last asked for it (``idle``, ``exercise``, ``enroll``) is kept
here, so that a state entered twice does not ask twice; a refused or unanswered request is logged
and recorded, never raised (the liveliness watch tells a lost service).
"""
from __future__ import annotations

import logging
from typing import Any

from gwr.messages import ControlReply, ControlRequest, MessageError

logger = logging.getLogger(__name__)

MODE_AFTER = {"start": "exercise", "enroll": "enroll", "stop": "idle"}


class ServiceControl:
    """Requests to one robot's feedback service over ``bus.query``; failures go to ``errors``."""

    def __init__(self, bus: Any, control_key: str, user: str, exercise: str, timeout: float,
                 errors: list[str]) -> None:
        self.bus, self.key, self.user, self.exercise, self.timeout = bus, control_key, user, exercise, timeout
        self.errors = errors
        self.mode = "idle"

    async def send(self, cmd: str) -> ControlReply:
        """Ask the service to ``start`` / ``stop`` / ``enroll``; its reply, or a refusal saying why."""
        request = ControlRequest(cmd, self.user, self.exercise)
        self.mode = MODE_AFTER[cmd]
        try:
            replies = await self.bus.query(self.key, request.to_dict(), self.timeout)
            reply = (ControlReply.from_dict(replies[0]) if replies
                     else ControlReply(False, "no reply (is the feedback service up?)"))
        except MessageError as exc:
            reply = ControlReply(False, f"malformed reply: {exc}")
        except Exception as exc:  # noqa: BLE001 - a closed bus: the liveliness watch handles a lost service
            reply = ControlReply(False, str(exc))
        if not reply.ok:
            logger.error("control %s refused: %s", cmd, reply.error)
            self.errors.append(f"control {cmd}: {reply.error}")
        else:
            logger.info("control %s: %s", cmd, reply.to_dict())
        return reply
