"""Replicas of the feedback service that share a fleet: each robot served by exactly one, fail-over.

``coach serve --robots auto``: a replica serves every robot that publishes poses (or asks for a
control) and that it owns. Ownership is rendezvous hashing over the live replicas: robot ``r``
belongs to the replica ``i`` with the highest ``hash(i, r)``, so every replica computes the same
owner from the same membership, a replica that joins takes about ``1/n`` of the robots and one
that leaves hands only its own robots on. Everything travels on the bus (the transport's own
machinery, no broker), under verbatim ``@`` chunks that no robot's wildcard matches:

- ``<prefix>/@replica/<model digest>/<replica id>``: a liveliness token per replica (membership;
  it vanishes when the process dies, as the transport sees its link close), and a queryable on
  the same key answering what model the replica serves;
- ``<prefix>/@owner/<robot>/<replica id>``: a liveliness token per robot a replica serves; it is
  declared together with the robot's ``<prefix>/<robot>/service`` token (whose appearance makes
  the robot's controller send ``start`` again, :mod:`controller.session`), withdrawn together.

Handing a robot over: a replica that sees it no longer owns a robot (another joined) withdraws
both tokens first; the new owner claims a robot only once no other replica's owner token for it
is alive. A robot is therefore never served twice, and between the two there is a gap of one
round trip during which its poses go unanswered. When a replica dies its tokens vanish, the
others recompute and the new owner claims at once (well within a second on a router).

Two replicas whose views of the membership differ for a moment (both claimed the same robot):
the one that is not the owner in its own view lets go. Replicas serving another model (another
exercise set, format or reference; the digest differs) are refused at start
(:meth:`Replica.start` raises) and reported, never counted as members.

What a robot loses at fail-over: its live state (the person's standing pose, the rep in
progress, the recording of an enrolment in progress). The controller pauses on the lost token
and, on the new one, sends ``start`` (or ``enroll``, which records again from the start) to the
new owner, which reads the users' profiles from the shared data directory.
"""
from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from gwr.messages import DEFAULT_PREFIX
from gwr.service import FeedbackService, check_robot_id
from gwr.subnode import SubnodeGWR

logger = logging.getLogger(__name__)

SETTLE_S = 0.5  # how long a starting replica listens for the others before it takes robots


def model_identity(model: SubnodeGWR, format_version: int | None = None) -> dict[str, Any]:
    """What replicas must agree on: the exercises, their trajectories and frame rates, the
    parameters and the file's format version; ``digest`` sums them up (16 hex digits)."""
    h = hashlib.blake2b(digest_size=8)
    exercises = list(model.trajectories_)
    for name in exercises:
        h.update(name.encode())
        h.update(np.ascontiguousarray(model.reference_poses(name), dtype=np.float64).tobytes())
        h.update(repr(float(model.exercise_fps(name))).encode())
    h.update(json.dumps(model.params_.to_dict(), sort_keys=True).encode())
    h.update(repr(format_version).encode())
    return {"digest": h.hexdigest(), "exercises": exercises, "format_version": format_version}


def rank(replica: str, robot: str) -> int:
    """Rendezvous score of ``replica`` for ``robot`` (the same in every process)."""
    return int.from_bytes(hashlib.blake2b(f"{replica}\x00{robot}".encode(), digest_size=8).digest(), "big")


def owner(robot: str, replicas: list[str] | set[str]) -> str | None:
    """The replica that serves ``robot`` among ``replicas`` (None when there is none)."""
    return max(replicas, key=lambda r: (rank(r, robot), r), default=None)


class ModelMismatch(ValueError):
    """Another live replica serves a different model."""


class Replica:
    """One replica of the feedback service (module docstring).

    Parameters
    ----------
    bus : object with publish / subscribe / declare_queryable (``may_decline``) / declare_token /
        watch_liveliness / query_sync
    service : FeedbackService
        Started with ``own_intake=False`` and no robots; this class adds and removes them.
    replica_id : str
        Unique among the replicas (a key chunk).
    identity : dict
        :func:`model_identity` of the service's model.
    """

    def __init__(self, bus: Any, service: FeedbackService, replica_id: str, identity: dict[str, Any], *,
                 prefix: str = DEFAULT_PREFIX, settle_s: float = SETTLE_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        check_robot_id(replica_id)
        self.bus, self.service, self.id, self.identity = bus, service, replica_id, identity
        self.prefix, self.settle_s, self.clock = prefix, settle_s, clock
        self.digest = identity["digest"]
        self._lock = threading.RLock()
        self._members: dict[str, str] = {}  # replica id -> digest, of the live replicas
        self._owners: dict[str, set[str]] = {}  # robot -> replicas holding its owner token
        self._known: set[str] = set()  # robots seen on the bus
        self.owned: dict[str, Any] = {}  # robot -> its owner token, None while declared (read without the lock)
        self._handles: list[Any] = []
        self._reported: set[str] = set()
        self._closing = False  # close() has begun: no robot is claimed any more
        self.handovers = 0  # robots claimed after start (fail-over or a join)

    # ------------------------------------------------------------------ keys
    def _member_key(self, digest: str, replica: str) -> str:
        return f"{self.prefix}/@replica/{digest}/{replica}"

    def _owner_key(self, robot: str, replica: str) -> str:
        return f"{self.prefix}/@owner/{robot}/{replica}"

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Replica:
        """Listen for the others, refuse another model, join, and take the robots it owns."""
        self._handles.append(self.bus.watch_liveliness(f"{self.prefix}/@replica/*/*", self._on_member, direct=True))
        self._handles.append(self.bus.watch_liveliness(f"{self.prefix}/@owner/*/*", self._on_owner, direct=True))
        deadline = self.clock() + self.settle_s
        while self.clock() < deadline:
            time.sleep(0.02)
        with self._lock:
            if self.id in self._members:
                raise ValueError(f"replica id {self.id!r} is already live on this network")
            other = next(((r, d) for r, d in self._members.items() if d != self.digest), None)
        if other is not None:
            self.close()
            raise ModelMismatch(self._mismatch(*other))
        member = self._member_key(self.digest, self.id)
        self._handles.append(self.bus.declare_queryable(member, lambda _k, _r: {"ok": True, "replica": self.id,
                                                                               **self.identity}))
        self._handles.append(self.bus.declare_token(member))
        self._handles.append(self.bus.subscribe_batch(f"{self.prefix}/*/pose", self._on_poses, direct=True,
                                                      keep=self._keeps))
        self._handles.append(self.bus.declare_queryable(f"{self.prefix}/*/control", self._on_control,
                                                        may_decline=True))
        with self._lock:
            self._members[self.id] = self.digest
            self._rebalance()
        logger.info("replica %s up (model %s, %d replica(s) live)", self.id, self.digest, len(self._members))
        return self

    def close(self) -> None:
        """Withdraw everything; the robots' tokens go, so the others take them on.

        From its start no robot is claimed or kept: our own owner tokens vanishing, which our
        watcher sees while we are still a member in our own view, must not take them back."""
        with self._lock:
            self._closing = True
            robots = list(self.owned)
        for robot in robots:
            self._release(robot)
        for handle in reversed(self._handles):
            try:
                handle.close()
            except Exception as exc:  # noqa: BLE001 - a closing transport may already have dropped it
                logger.debug("undeclaring failed: %s", exc)
        self._handles = []

    def _mismatch(self, replica: str, digest: str) -> str:
        """One line: what differs between our model and that replica's."""
        theirs: dict[str, Any] = {}
        try:
            replies = self.bus.query_sync(self._member_key(digest, replica), {}, timeout=2.0)
            theirs = next((r for r in replies if r.get("ok")), {})
        except Exception as exc:  # noqa: BLE001 - the message then gives the digests only
            logger.debug("asking replica %s for its model failed: %s", replica, exc)
        ours = self.identity
        parts = []
        if theirs.get("exercises") is not None and theirs["exercises"] != ours["exercises"]:
            parts.append(f"exercises {','.join(ours['exercises'])} here, {','.join(theirs['exercises'])} there")
        if "format_version" in theirs and theirs["format_version"] != ours["format_version"]:
            parts.append(f"format version {ours['format_version']} here, {theirs['format_version']} there")
        if not parts:
            parts.append("same exercises, another reference or parameters")
        return (f"model {self.digest} differs from the one replica {replica!r} serves ({digest}): "
                f"{'; '.join(parts)}; start every replica with the same model file")

    # ------------------------------------------------------------------ bus callbacks
    def _on_member(self, key: str, alive: bool) -> None:
        *_, digest, replica = key.split("/")
        with self._lock:
            if alive:
                self._members[replica] = digest
            else:
                self._members.pop(replica, None)
            joined = self.id in self._members
            if alive and joined and digest != self.digest and replica not in self._reported:
                self._reported.add(replica)
                logger.error("replica %s serves another model (%s, ours %s): not counted as a member; "
                             "its robots may get another reference", replica, digest, self.digest)
            if joined:
                self._rebalance()

    def _on_owner(self, key: str, alive: bool) -> None:
        *_, robot, replica = key.split("/")
        with self._lock:
            holders = self._owners.setdefault(robot, set())
            (holders.add if alive else holders.discard)(replica)
            self._known.add(robot)
            if self.id in self._members:
                self._settle(robot)

    def _keeps(self, key: str) -> bool:
        """Whether a pose is decoded here: its robot is served here (a robot first seen is settled
        now). Every replica receives every pose; the others' cost a key check, not a decode."""
        robot = key.rsplit("/", 2)[-2]
        if robot not in self.owned:
            self._discover(robot)
        return robot in self.owned

    def _on_poses(self, burst: list[tuple[str, Any]]) -> None:
        """A burst of poses: those of the robots served here go to the service as one burst."""
        owned, poses = self.owned, []
        for key, payload in burst:
            robot = key.rsplit("/", 2)[-2]
            if robot in owned:
                poses.append((robot, payload))
            else:
                self._discover(robot)
        if poses:
            self.service.submit_poses(poses)

    def _on_control(self, key: str, request: Any) -> dict[str, Any] | None:
        robot = key.rsplit("/", 2)[-2]
        if robot not in self.owned:
            self._discover(robot)
            if robot not in self.owned:
                return None  # another replica's robot: it answers
        return self.service.submit_control(robot, request)

    def _discover(self, robot: str) -> None:
        if robot in self._known:
            return
        try:
            check_robot_id(robot)
        except ValueError:
            return
        with self._lock:
            self._known.add(robot)
            self._settle(robot)

    # ------------------------------------------------------------------ ownership
    def members(self) -> list[str]:
        """The live replicas serving our model (us included)."""
        with self._lock:
            return sorted(r for r, d in self._members.items() if d == self.digest)

    def _rebalance(self) -> None:
        for robot in sorted(self._known):
            self._settle(robot)

    def _settle(self, robot: str) -> None:
        """Claim, keep or release ``robot`` by the current membership (under the lock)."""
        if self._closing:
            return
        mine = owner(robot, [r for r, d in self._members.items() if d == self.digest]) == self.id
        others = self._owners.get(robot, set()) - {self.id}
        if robot in self.owned:
            if not mine:
                self._release(robot)
            return
        if mine and not others:
            self._claim(robot)

    def _claim(self, robot: str) -> None:
        self.service.add_robot(robot)
        # claimed before its token is declared: a transport that reports our own token at once, in
        # this thread, must find the robot ours (it would be claimed twice, one token left behind)
        self.owned[robot] = None
        try:
            self.owned[robot] = self.bus.declare_token(self._owner_key(robot, self.id))
        except Exception:  # the bus closed meanwhile: not ours after all
            self.owned.pop(robot, None)
            self.service.remove_robot(robot)
            raise
        self.handovers += 1
        logger.info("replica %s: serving %s", self.id, robot)

    def _release(self, robot: str) -> None:
        token = self.owned.pop(robot, None)
        self.service.remove_robot(robot)
        if token is not None:
            try:
                token.close()
            except Exception as exc:  # noqa: BLE001
                logger.debug("undeclaring failed: %s", exc)
        logger.info("replica %s: %s handed over", self.id, robot)


__all__ = ["ModelMismatch", "Replica", "model_identity", "owner", "rank"]
