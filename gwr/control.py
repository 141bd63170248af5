"""A control request for one robot (``<prefix>/<robot>/control``): checked against the model, then
applied to the robot's live state (:mod:`gwr.live`), answered with the contract's reply.

``start`` and ``enroll`` begin a new session in that mode for the requesting user (their profile
read, or created); ``stop`` goes back to ``idle``, the reps of an exercising user's session
recorded in their history. A refused request (not a control, an unknown exercise, a user id that
is not one) changes nothing and its reply says why. The feedback service calls :func:`answer`
under its lock, in order with the poses (:mod:`gwr.service`).
"""
from __future__ import annotations

import logging
from typing import Any

from gwr.live import RobotState
from gwr.messages import ControlReply, ControlRequest
from gwr.profiles import Profiles
from gwr.subnode import SubnodeGWR, check_user_id

logger = logging.getLogger(__name__)


def answer(st: RobotState | None, robot: str, payload: Any, model: SubnodeGWR,
           profiles: Profiles) -> dict[str, Any]:
    """Check and apply one control request for ``robot`` (``st``: its state, None when it is not
    served here); the reply dict, refusals included."""
    if st is None:
        return ControlReply(False, f"robot {robot!r} is not served by this replica").to_dict()
    st.stats["controls"] += 1
    try:
        req = ControlRequest.from_dict(payload)
        if req.exercise not in model.trajectories_:
            raise ValueError(f"exercise: unknown {req.exercise!r} (learned: {', '.join(model.trajectories_)})")
        if req.user or req.cmd == "enroll":
            try:
                check_user_id(req.user)
            except ValueError as exc:
                raise ValueError(f"user: {exc}") from None
        reply = _command(st, req, model, profiles)
    except ValueError as exc:  # MessageError included
        st.stats["control_errors"] += 1
        logger.warning("%s: control refused: %s", robot, exc)
        return ControlReply(False, str(exc)).to_dict()
    return reply.to_dict()


def _command(st: RobotState, req: ControlRequest, model: SubnodeGWR, profiles: Profiles) -> ControlReply:
    """Apply a checked request: a new session (``start``, ``enroll``) or back to idle (``stop``)."""
    if req.cmd == "stop":
        reps, was = st.reps, st.mode
        if was == "exercise" and st.user:
            profiles.record(st.user, {"event": "session", "exercise": st.exercise, "reps": reps})
        st.reset("idle", st.user, st.exercise)
        return ControlReply(True, fields={"reps": reps, "was": was})
    if req.user:
        profiles.ensure(req.user)
    st.reset("exercise" if req.cmd == "start" else "enroll", req.user, req.exercise)
    enrolled = bool(req.user) and req.user in model.subnodes_[req.exercise]
    logger.info("%s: %s user=%r exercise=%s", st.robot, req.cmd, req.user, req.exercise)
    return ControlReply(True, fields={"mode": st.mode, "enrolled": enrolled})


__all__ = ["answer"]
