"""The message bus of the wire contract (docs/wire-contract.md): JSON puts, a control queryable, liveliness.

``Bus`` holds everything both backends share: the JSON codec (:mod:`adapters.codec`), dropping and
counting payloads that are not JSON objects, error replies for bad requests and failing handlers,
and handing callbacks from transport threads to the owner's asyncio loop. A backend only supplies
byte-level primitives: ``adapters.zenoh_bus.ZenohBus`` on an eclipse-zenoh 1.x session;
``adapters.memory_bus.InMemoryBus`` on an in-process hub, for unit tests.

Threads. Without ``loop=`` a callback runs on the transport thread that received the data (for
``ZenohBus``: one thread per subscription, draining what zenoh has received; for ``InMemoryBus``:
the publisher's thread). With ``loop=`` it runs on that loop; arrivals are queued and one
``call_soon_threadsafe`` drains every message queued since the last drain, so a burst of poses
costs one loop wake-up, not one each. ``subscribe_batch`` hands such a burst to its callback as
one list (without a loop: what the transport had received when its thread woke up);
``direct=True`` skips the loop for a callback that is itself thread-safe.
Queryable handlers run on the loop too, when there is one. After a subscription (or the bus) is
closed none of its callbacks run.

Rule: do not call ``query_sync`` on the bus's own loop thread (it would block the loop that has to
run the handler); ``await bus.query(...)`` there instead.
"""
from __future__ import annotations

import asyncio
import logging
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import zenoh

from adapters.codec import Payload, decode, encode

logger = logging.getLogger(__name__)

Callback = Callable[[str, Payload], None]
BatchCallback = Callable[[list[tuple[str, Payload]]], None]
Handler = Callable[[str, Payload], Payload]
LivelinessCallback = Callable[[str, bool], None]
# Primitive signatures a backend implements.
RawSample = Callable[[str, bytes], None]
RawSamples = Callable[[list[tuple[str, bytes]]], None]  # a burst, in arrival order
Respond = Callable[["bytes | None"], None]  # None: finish the query without a reply
RawQuery = Callable[[str, "bytes | None", Respond], None]
RawReply = Callable[["bytes | None", "str | None"], None]
Undeclare = Callable[[], None]

QUERY_GRACE_S = 1.0  # waited beyond a query's timeout for the transport to report it finished
_DROP_LOG_FIRST = 10  # drops logged one by one, then every _DROP_LOG_EVERY-th
_DROP_LOG_EVERY = 1000


class BusClosed(RuntimeError):
    """An operation on a bus that was closed."""


def check_key(key_expr: str) -> str:
    """``key_expr`` if zenoh accepts it as a key expression, else a one-line ValueError."""
    try:
        zenoh.KeyExpr(key_expr)
    except (zenoh.ZError, TypeError) as exc:
        reason = str(exc).split(" at /")[0]
        raise ValueError(f"invalid key expression {key_expr!r}: {reason}") from None
    return key_expr


def check_concrete(key: str) -> str:
    """A key to put on must name one resource: no wildcards, so receivers can tell the robot."""
    if "*" in check_key(key):
        raise ValueError(f"cannot publish on {key!r}: a wildcard key expression, not a key")
    return key


def reply_key(queryable_expr: str, asked: str) -> str:
    """The key a reply carries: the asked key when the queryable covers it, else the queryable's."""
    return asked if zenoh.KeyExpr(queryable_expr).includes(asked) else queryable_expr


class Subscription:
    """Handle of one declaration (subscriber, queryable, token, watch); ``close`` undeclares it."""

    def __init__(self, bus: Bus, what: str) -> None:
        self._bus = bus
        self.what = what
        self._undeclare: Undeclare | None = None
        self._lock = threading.Lock()
        self.closed = False

    def close(self) -> None:
        """Undeclare; idempotent, and no callback of this declaration runs afterwards."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            undeclare, self._undeclare = self._undeclare, None
        self._bus._forget(self)
        if undeclare is not None:
            try:
                undeclare()
            except Exception:  # the transport may already be gone; nothing left to undo
                logger.debug("bus: undeclaring %s failed", self.what, exc_info=True)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<Subscription {self.what}{' closed' if self.closed else ''}>"


class _Inbox:
    """Items from transport threads, delivered in order; with a loop, one drain per burst."""

    def __init__(self, loop: asyncio.AbstractEventLoop | None, deliver: Callable[[list], None],
                 subscription: Subscription) -> None:
        self._loop = loop
        self._deliver = deliver
        self._subscription = subscription
        self._items: list = []
        self._lock = threading.Lock()
        self._scheduled = False

    def push(self, item: Any) -> None:
        self.push_many([item])

    def push_many(self, items: list) -> None:
        if self._loop is None:
            self._run(items)
            return
        with self._lock:
            self._items.extend(items)
            if self._scheduled:
                return
            self._scheduled = True
        try:
            self._loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # loop closed: the owner is gone
            with self._lock:
                self._items.clear()
                self._scheduled = False
            logger.debug("bus: loop closed, dropped a delivery for %s", self._subscription.what)

    def _drain(self) -> None:
        with self._lock:
            items, self._items = self._items, []
            self._scheduled = False
        self._run(items)

    def _run(self, items: list) -> None:
        if items and not self._subscription.closed:
            self._deliver(items)


class Bus(ABC):
    """The wire contract's transport: JSON-object payloads on full key expressions.

    Attributes
    ----------
    dropped : int
        Received payloads (samples and replies) dropped because they were not JSON objects.
    """

    def __init__(self, *, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self._loop = loop
        self.dropped = 0
        self._lock = threading.Lock()
        self._declared: dict[Subscription, None] = {}  # insertion-ordered set
        self._keys_checked: set[str] = set()
        self._closed = False
        self._transport_closed = False

    # ---- byte-level primitives a backend supplies -------------------------------------------
    @abstractmethod
    def _put(self, key: str, data: bytes) -> None: ...

    @abstractmethod
    def _subscribe_raw(self, key_expr: str, on_sample: RawSample) -> Undeclare: ...

    def _subscribe_raw_batch(self, key_expr: str, on_samples: RawSamples) -> Undeclare:
        """Samples a burst at a time; a backend that can tell a burst overrides this."""
        return self._subscribe_raw(key_expr, lambda key, data: on_samples([(key, data)]))

    @abstractmethod
    def _queryable_raw(self, key_expr: str, on_query: RawQuery) -> Undeclare: ...

    @abstractmethod
    def _get_raw(self, key: str, data: bytes, timeout: float, on_reply: RawReply,
                 on_done: Callable[[], None]) -> None:
        """Send a query; ``on_reply(data, error)`` per reply, then ``on_done()`` exactly once."""

    @abstractmethod
    def _token_raw(self, key: str) -> Undeclare: ...

    @abstractmethod
    def _watch_raw(self, key_expr: str, on_change: Callable[[str, bool], None]) -> Undeclare:
        """Report existing tokens as alive, then every appearance and disappearance."""

    @abstractmethod
    def _close_transport(self) -> None: ...

    # ---- the interface ----------------------------------------------------------------------
    @property
    def loop(self) -> asyncio.AbstractEventLoop | None:
        return self._loop

    @property
    def closed(self) -> bool:
        return self._closed

    def publish(self, key: str, payload: Payload) -> None:
        """Put ``payload`` as JSON on ``key`` (a concrete key, e.g. ``messages.key(robot, "pose")``)."""
        self._check_open()
        if key not in self._keys_checked:  # checked once per key: a fleet publishes thousands a second
            check_concrete(key)
            self._keys_checked.add(key)
        self._put(key, encode(payload))

    def subscribe(self, key_expr: str, callback: Callback, *, direct: bool = False) -> Subscription:
        """``callback(key, payload)`` for each JSON object put on a key matching ``key_expr``."""
        sub = self._new(f"subscriber {key_expr}")
        return self._subscribe_decoded(sub, key_expr, _one_by_one(sub, callback), direct)

    def subscribe_batch(self, key_expr: str, callback: BatchCallback, *,
                        direct: bool = False, keep: Callable[[str], bool] | None = None) -> Subscription:
        """``callback([(key, payload), ...])`` with everything that arrived since the last call.

        With a loop, a burst becomes one call; without one (or ``direct``) each list has one item.
        ``keep(key)`` False drops a sample before it is decoded (the poses of robots served
        elsewhere, on a wildcard: a key check each, not a decode).
        """
        def deliver(items: list[tuple[str, Payload]]) -> None:
            try:
                callback(items)
            except Exception:
                logger.exception("bus: batch callback on %s failed", key_expr)

        sub = self._new(f"batch subscriber {key_expr}")
        return self._subscribe_decoded(sub, key_expr, deliver, direct, keep)

    def declare_queryable(self, key_expr: str, handler: Handler, *, may_decline: bool = False) -> Subscription:
        """Serve queries on ``key_expr`` with ``handler(key, request) -> reply``.

        A request that is not a JSON object, a handler that raises, or a reply that is not a
        JSON-ready dict gets ``{"ok": false, "error": "..."}``; the queryable keeps serving.
        An absent request payload is read as ``{}``. With ``may_decline``, a handler returning
        None sends no reply at all (the query is for another queryable on the same keys: one
        replica of several answers for a robot).
        """
        sub = self._new(f"queryable {key_expr}")

        def on_query(key: str, data: bytes | None, respond: Respond) -> None:
            try:
                request = {} if not data else decode(data)
            except ValueError as exc:
                logger.warning("bus: bad request on %s: %s", key, exc)
                respond(encode({"ok": False, "error": f"request: {exc}"}))
                return

            def serve() -> None:
                if sub.closed:
                    respond(encode({"ok": False, "error": "queryable closed"}))
                    return
                respond(self._serve(handler, key, request, may_decline))

            if self._loop is None:
                serve()
                return
            try:
                self._loop.call_soon_threadsafe(serve)
            except RuntimeError:
                respond(encode({"ok": False, "error": "service loop is closed"}))

        return self._declare(sub, lambda: self._queryable_raw(check_key(key_expr), on_query))

    async def query(self, key: str, payload: Payload, timeout: float = 2.0) -> list[Payload]:
        """Every queryable's reply to ``payload`` on ``key`` within ``timeout`` seconds."""
        self._check_open()
        loop = asyncio.get_running_loop()
        done = loop.create_future()
        replies: list[Payload] = []

        def on_done() -> None:
            try:
                loop.call_soon_threadsafe(lambda: done.done() or done.set_result(None))
            except RuntimeError:
                pass  # the caller's loop is gone; nobody waits

        self._get_raw(check_key(key), encode(payload), timeout, self._collector(key, replies), on_done)
        await asyncio.wait({done}, timeout=timeout + QUERY_GRACE_S)
        if not done.done():
            logger.warning("bus: query on %s did not finish within %.1f s", key, timeout)
        return list(replies)

    def query_sync(self, key: str, payload: Payload, timeout: float = 2.0) -> list[Payload]:
        """Blocking ``query``, for CLI commands and threads other than the bus loop's."""
        self._check_open()
        if self._loop is not None and _running_loop() is self._loop:
            raise RuntimeError("query_sync on the bus loop thread would block it; use 'await bus.query(...)'")
        finished = threading.Event()
        replies: list[Payload] = []
        self._get_raw(check_key(key), encode(payload), timeout, self._collector(key, replies), finished.set)
        if not finished.wait(timeout + QUERY_GRACE_S):
            logger.warning("bus: query on %s did not finish within %.1f s", key, timeout)
        return list(replies)

    def declare_token(self, key: str) -> Subscription:
        """A liveliness token on ``key``, present until ``close()`` (or the bus closes)."""
        sub = self._new(f"token {key}")
        return self._declare(sub, lambda: self._token_raw(check_key(key)))

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback, *,
                         direct: bool = False) -> Subscription:
        """``callback(key, alive)`` for tokens already present and every change after."""
        sub = self._new(f"liveliness watch {key_expr}")
        inbox = _Inbox(None if direct else self._loop, _one_by_one(sub, callback), sub)
        return self._declare(sub, lambda: self._watch_raw(check_key(key_expr),
                                                          lambda key, alive: inbox.push((key, alive))))

    def close(self) -> None:
        """Undeclare everything (tokens last, so own watchers stay quiet), then the transport."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            declared = list(self._declared)
        for sub in sorted(declared, key=lambda s: s.what.startswith("token ")):
            sub.close()
        try:
            self._close_transport()
            self._transport_closed = True
        except Exception:
            logger.warning("bus: closing the transport failed", exc_info=True)

    @property
    def transport_closed(self) -> bool:
        """Whether :meth:`close` closed the transport too (a zenoh session left open can hold the
        interpreter's exit: see ``coach serve``)."""
        return self._transport_closed

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ---- shared machinery -------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise BusClosed(f"{type(self).__name__} is closed")

    def _new(self, what: str) -> Subscription:
        self._check_open()
        return Subscription(self, what)

    def _declare(self, sub: Subscription, declare: Callable[[], Undeclare]) -> Subscription:
        sub._undeclare = declare()
        with self._lock:
            registered = not self._closed
            if registered:
                self._declared[sub] = None
        if not registered:  # the bus closed while this was being declared
            sub.close()
            self._check_open()
        return sub

    def _forget(self, sub: Subscription) -> None:
        with self._lock:
            self._declared.pop(sub, None)

    def _subscribe_decoded(self, sub: Subscription, key_expr: str, deliver: Callable[[list], None],
                           direct: bool, keep: Callable[[str], bool] | None = None) -> Subscription:
        inbox = _Inbox(None if direct else self._loop, deliver, sub)

        def on_samples(samples: list[tuple[str, bytes]]) -> None:
            items = []
            for key, data in samples:
                if keep is not None and not keep(key):
                    continue
                try:
                    items.append((key, decode(data)))
                except ValueError as exc:
                    self._count_drop(key, exc)
            if items:
                inbox.push_many(items)

        return self._declare(sub, lambda: self._subscribe_raw_batch(check_key(key_expr), on_samples))

    def _collector(self, key: str, replies: list[Payload]) -> RawReply:
        def on_reply(data: bytes | None, error: str | None) -> None:
            if error is not None:
                replies.append({"ok": False, "error": error})
                return
            try:
                replies.append(decode(data or b""))
            except ValueError as exc:
                self._count_drop(key, exc)
        return on_reply

    def _serve(self, handler: Handler, key: str, request: Payload, may_decline: bool = False) -> bytes | None:
        try:
            reply = handler(key, request)
            if reply is None and may_decline:
                return None
            return encode(reply)
        except ValueError as exc:  # a MessageError from the handler, or a reply that is not JSON
            logger.warning("bus: request on %s refused: %s", key, exc)
            return encode({"ok": False, "error": str(exc)})
        except Exception as exc:
            logger.exception("bus: handler on %s failed", key)
            return encode({"ok": False, "error": f"handler failed: {type(exc).__name__}: {exc}"})

    def _count_drop(self, key: str, reason: Exception) -> None:
        with self._lock:
            self.dropped += 1
            count = self.dropped
        if count <= _DROP_LOG_FIRST or count % _DROP_LOG_EVERY == 0:
            logger.warning("bus: dropped payload on %s: %s (%d dropped so far)", key, reason, count)


def _one_by_one(sub: Subscription, callback: Callable[[str, Any], None]) -> Callable[[list], None]:
    """Deliver a drained list item by item, stopping if ``sub`` closes; a raising callback is
    logged and the next item still delivered."""
    def deliver(items: list[tuple[str, Any]]) -> None:
        for key, value in items:
            if sub.closed:
                return
            try:
                callback(key, value)
            except Exception:
                logger.exception("bus: callback of %s failed on %s", sub.what, key)
    return deliver


def _running_loop() -> asyncio.AbstractEventLoop | None:
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        return None
