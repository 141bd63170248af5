"""``Bus`` on an eclipse-zenoh 1.x session: the byte-level primitives :class:`adapters.bus.Bus` asks for.

Receiving: each subscription has zenoh queue its samples (a FIFO channel, no Python on zenoh's
network threads) and one thread of its own drain them a burst at a time, so that a fleet's poses
cost one wake-up per burst, not a thread and a GIL hand-over per pose (a subscriber with a Python
callback gets a thread of its own from zenoh, and 300 of them fought over the GIL). When the
channel is full (``SAMPLE_QUEUE`` samples waiting), zenoh's network thread waits for room.
A wildcard subscription declares each concrete key it receives on (``declare_keyexpr``, up to
``DECLARED_KEYS_MAX``): zenoh caches the route of a declared key, and computed the route of every
other one sample by sample (about 40 us of its network thread per pose, for 300 robots' keys).

Congestion: puts on keys whose last chunk is in ``blocking_kinds`` (default: ``events`` and
``feedback``) wait for room in a full transmit queue, since a lost verdict or event would be
missed by the session; all others (poses) are dropped there, as fresh frames matter more than
stale ones.
"""
from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable

import zenoh

from adapters.bus import (
    Bus,
    RawQuery,
    RawReply,
    RawSample,
    RawSamples,
    Undeclare,
    reply_key,
)
from adapters.codec import JSON_ENCODING
from adapters.zenoh_config import bound_locators, default_config, one_line_error

logger = logging.getLogger(__name__)

SAMPLE_QUEUE = 16384  # samples a subscription holds before zenoh waits: ~2 s of 300 robots at 30 fps
# samples handed over in one call at most: a burst handled where it is received keeps the next
# poses waiting in zenoh, their arrival not yet seen (at ~300 us a pose, 1024 take 0.3 s: well
# within the service's 1 s before a person counts as lost)
BURST_MAX = 1024
CLOSE_ATTEMPTS = 100  # 10 ms apart: a second for callbacks still inside the session to return
DECLARED_KEYS_MAX = 4096  # concrete keys declared for the wildcard subscriptions' routes, at most


class ZenohBus(Bus):
    """``Bus`` on one zenoh session; ``config`` defaults to ``default_config()`` (loopback peer)."""

    def __init__(self, config: zenoh.Config | None = None, *,
                 loop: asyncio.AbstractEventLoop | None = None,
                 blocking_kinds: tuple[str, ...] = ("events", "feedback")) -> None:
        super().__init__(loop=loop)
        try:
            self._session = zenoh.open(config if config is not None else default_config())
        except zenoh.ZError as exc:  # e.g. "Unable to connect": one line for the CLI, no traceback
            raise OSError(f"zenoh: {one_line_error(exc)}") from None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared_keys: dict[str, zenoh.KeyExpr] = {}
        self._blocking_kinds = frozenset(blocking_kinds)

    @property
    def session(self) -> zenoh.Session:
        """The zenoh session, for what the bus does not wrap (admin space, raw puts in tests)."""
        return self._session

    def locators(self) -> list[str]:
        """Where this session listens (actual ports); needs the admin space, as in default_config."""
        return bound_locators(self._session)

    def routers(self) -> int:
        """How many zenoh routers this session is connected to now (a client's link to the network)."""
        return len(list(self._session.info.routers_zid()))

    def _put(self, key: str, data: bytes) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            with self._lock:
                publisher = self._publishers.get(key)
                if publisher is None:
                    block = key.rsplit("/", 1)[-1] in self._blocking_kinds
                    publisher = self._session.declare_publisher(
                        key, encoding=JSON_ENCODING,
                        congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP)
                    self._publishers[key] = publisher
        try:
            publisher.put(data)
        except zenoh.ZError:
            self._check_open()  # closed by another thread meanwhile: say so plainly
            raise

    def _subscribe_raw(self, key_expr: str, on_sample: RawSample) -> Undeclare:
        def one_by_one(burst: list[tuple[str, bytes]]) -> None:
            for key, data in burst:
                on_sample(key, data)
        return self._subscribe_raw_batch(key_expr, one_by_one)

    def _subscribe_raw_batch(self, key_expr: str, on_samples: RawSamples) -> Undeclare:
        subscriber = self._session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(SAMPLE_QUEUE))
        learn = self._declare_keys if "*" in key_expr else None
        threading.Thread(target=_drain, args=(subscriber.handler, on_samples, key_expr, learn), daemon=True,
                         name=f"zenoh-sub {key_expr}").start()
        return subscriber.undeclare

    def _declare_keys(self, keys: set[str]) -> None:
        """Declare concrete keys a wildcard subscription receives on, so that zenoh caches their
        routes (the declarations live as long as the session)."""
        with self._lock:
            keys = {k for k in keys if k not in self._declared_keys}
            room = DECLARED_KEYS_MAX - len(self._declared_keys)
        for k in sorted(keys)[:max(room, 0)]:
            try:
                declared = self._session.declare_keyexpr(k)
            except zenoh.ZError as exc:  # closing, or not a key: the route is computed per sample
                logger.debug("bus: declaring %s failed: %s", k, exc)
                return
            with self._lock:
                self._declared_keys[k] = declared

    def _queryable_raw(self, key_expr: str, on_query: RawQuery) -> Undeclare:
        def on_zenoh_query(query: zenoh.Query) -> None:
            key = reply_key(key_expr, str(query.key_expr))

            def respond(body: bytes | None) -> None:
                try:
                    if body is not None:
                        query.reply(key, body, encoding=JSON_ENCODING)
                except zenoh.ZError as exc:  # the querier gave up, or the session closed
                    logger.debug("bus: reply on %s not sent: %s", key, exc)
                finally:
                    query.drop()  # finalises the query now rather than at garbage collection

            payload = query.payload
            on_query(key, None if payload is None else payload.to_bytes(), respond)
        return self._session.declare_queryable(key_expr, on_zenoh_query).undeclare

    def _get_raw(self, key: str, data: bytes, timeout: float, on_reply: RawReply,
                 on_done: Callable[[], None]) -> None:
        def on_zenoh_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                on_reply(reply.ok.payload.to_bytes(), None)
            else:
                on_reply(None, reply.err.payload.to_bytes().decode("utf-8", "replace"))
        self._session.get(key, zenoh.handlers.Callback(on_zenoh_reply, on_done), payload=data,
                          encoding=JSON_ENCODING, timeout=timeout, target=zenoh.QueryTarget.ALL,
                          consolidation=zenoh.ConsolidationMode.NONE)

    def _token_raw(self, key: str) -> Undeclare:
        return self._session.liveliness().declare_token(key).undeclare

    def _watch_raw(self, key_expr: str, on_change: Callable[[str, bool], None]) -> Undeclare:
        def on_zenoh_sample(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        return self._session.liveliness().declare_subscriber(key_expr, on_zenoh_sample,
                                                              history=True).undeclare

    def _close_transport(self) -> None:
        with self._lock:
            self._declared_keys = {}
            self._publishers = {}  # session.close undeclares them; undeclaring one here would
            # raise "Already borrowed" if another thread were inside its put
        for attempt in range(CLOSE_ATTEMPTS):
            try:
                self._session.close()
                return
            except RuntimeError:  # "Already borrowed": a callback still inside the session
                if attempt == CLOSE_ATTEMPTS - 1:
                    raise
                time.sleep(0.01)


def _drain(channel: zenoh.handlers.Handler, on_samples: RawSamples, key_expr: str,
           learn: Callable[[set[str]], None] | None) -> None:
    """A subscription's thread: wait for a sample (the GIL released), take every one queued behind
    it, hand the puts over as one list; until the subscriber is undeclared (the channel closes).
    ``learn`` is told the keys not seen before (at most ``DECLARED_KEYS_MAX``)."""
    put = zenoh.SampleKind.PUT
    seen: set[str] = set()
    while True:
        try:
            samples = [channel.recv()]
        except zenoh.ZError:  # closed and empty: undeclared, or the session closed
            return
        while len(samples) < BURST_MAX:
            try:
                sample = channel.try_recv()
            except zenoh.ZError:
                break
            if sample is None:
                break
            samples.append(sample)
        burst = [(str(s.key_expr), s.payload.to_bytes()) for s in samples if s.kind == put]
        if not burst:
            continue
        if learn is not None and len(seen) < DECLARED_KEYS_MAX:
            new = {k for k, _ in burst}.difference(seen)
            if new:
                seen.update(new)
                learn(new)
        try:
            on_samples(burst)
        except Exception:  # the subscription must outlive one failing burst
            logger.exception("bus: delivery on %s failed", key_expr)


__all__ = ["ZenohBus"]
