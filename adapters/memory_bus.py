"""An in-process ``Bus`` backend for unit tests: the same interface and behaviour as ``ZenohBus``.

Key expressions match as zenoh matches them (``zenoh.KeyExpr.intersects``); delivery is on the
publisher's thread unless the bus was given a loop. Not for production: nothing leaves the process.
"""
from __future__ import annotations

import asyncio
import itertools
import logging
import threading
from collections.abc import Callable

import zenoh

from adapters.bus import (
    QUERY_GRACE_S,
    Bus,
    RawQuery,
    RawReply,
    RawSample,
    Respond,
    Undeclare,
    check_concrete,
    check_key,
    reply_key,
)

logger = logging.getLogger(__name__)


class InMemoryHub:
    """The in-process 'network' that ``InMemoryBus`` instances sharing it talk over."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ids = itertools.count()
        self.subscribers: dict[int, tuple[zenoh.KeyExpr, RawSample]] = {}
        self.queryables: dict[int, tuple[zenoh.KeyExpr, RawQuery]] = {}
        self.watchers: dict[int, tuple[zenoh.KeyExpr, Callable[[str, bool], None]]] = {}
        self.tokens: dict[str, int] = {}

    def add(self, table: dict, key_expr: str, callback: Callable) -> Undeclare:
        with self._lock:
            return self._add_locked(table, key_expr, callback)

    def matching(self, table: dict, key: str) -> list[tuple[zenoh.KeyExpr, Callable]]:
        with self._lock:
            return [entry for entry in table.values() if entry[0].intersects(key)]

    def add_token(self, key: str) -> Undeclare:
        with self._lock:
            self.tokens[key] = self.tokens.get(key, 0) + 1
            appeared = self.tokens[key] == 1
        if appeared:
            self._notify(key, True)
        removed = threading.Event()

        def remove() -> None:
            with self._lock:
                if removed.is_set():
                    return
                removed.set()
                self.tokens[key] -= 1
                gone = self.tokens[key] == 0
                if gone:
                    del self.tokens[key]
            if gone:
                self._notify(key, False)
        return remove

    def add_watcher(self, key_expr: str, on_change: Callable[[str, bool], None]) -> Undeclare:
        """Register and snapshot the present tokens atomically, so no change falls in between."""
        expr = zenoh.KeyExpr(key_expr)
        with self._lock:
            remove = self._add_locked(self.watchers, key_expr, on_change)
            present = [key for key in self.tokens if expr.intersects(key)]
        for key in present:
            on_change(key, True)
        return remove

    def _add_locked(self, table: dict, key_expr: str, callback: Callable) -> Undeclare:
        ident = next(self._ids)
        table[ident] = (zenoh.KeyExpr(key_expr), callback)

        def remove() -> None:
            with self._lock:
                table.pop(ident, None)
        return remove

    def _notify(self, key: str, alive: bool) -> None:
        for _expr, on_change in self.matching(self.watchers, key):
            on_change(key, alive)


class InMemoryBus(Bus):
    """``Bus`` without a network, for unit tests; buses sharing a ``hub`` see each other.

    Deliveries without a loop happen synchronously on the publisher's thread. Payloads still go
    through the JSON codec, so receivers get their own copies and non-JSON payloads fail as they
    would on zenoh.
    """

    def __init__(self, *, loop: asyncio.AbstractEventLoop | None = None,
                 hub: InMemoryHub | None = None) -> None:
        super().__init__(loop=loop)
        self.hub = hub if hub is not None else InMemoryHub()

    def put_raw(self, key: str, data: bytes) -> None:
        """Bytes as a foreign publisher would put them (tests of the receiving side)."""
        self._check_open()
        self._put(check_concrete(key), data)

    def query_raw(self, key: str, data: bytes, timeout: float = 2.0) -> list[bytes | str]:
        """Raw replies (bytes, or an error string) to raw request bytes (tests of queryables)."""
        self._check_open()
        replies: list[bytes | str] = []
        finished = threading.Event()
        self._get_raw(check_key(key), data, timeout,
                      lambda body, error: replies.append(body if error is None else error), finished.set)
        finished.wait(timeout + QUERY_GRACE_S)
        return replies

    def _put(self, key: str, data: bytes) -> None:
        for _expr, on_sample in self.hub.matching(self.hub.subscribers, key):
            on_sample(key, data)

    def _subscribe_raw(self, key_expr: str, on_sample: RawSample) -> Undeclare:
        return self.hub.add(self.hub.subscribers, key_expr, on_sample)

    def _queryable_raw(self, key_expr: str, on_query: RawQuery) -> Undeclare:
        return self.hub.add(self.hub.queryables, key_expr, on_query)

    def _get_raw(self, key: str, data: bytes, timeout: float, on_reply: RawReply,
                 on_done: Callable[[], None]) -> None:
        targets = self.hub.matching(self.hub.queryables, key)
        lock = threading.Lock()
        state = {"pending": len(targets), "done": False}

        def finish() -> None:
            with lock:
                if state["done"]:
                    return
                state["done"] = True
            timer.cancel()
            on_done()

        def responder() -> Respond:
            answered = threading.Event()

            def respond(body: bytes | None) -> None:
                if answered.is_set():
                    return
                answered.set()
                with lock:
                    if state["done"]:
                        return
                    state["pending"] -= 1
                    last = state["pending"] == 0
                    if body is not None:  # None: declined, no reply
                        on_reply(body, None)
                if last:
                    finish()
            return respond

        timer = threading.Timer(timeout, finish)
        timer.daemon = True
        if not targets:
            on_done()
            return
        timer.start()
        for expr, on_query in targets:
            on_query(reply_key(str(expr), key), data, responder())

    def _token_raw(self, key: str) -> Undeclare:
        return self.hub.add_token(key)

    def _watch_raw(self, key_expr: str, on_change: Callable[[str, bool], None]) -> Undeclare:
        return self.hub.add_watcher(key_expr, on_change)

    def _close_transport(self) -> None:
        pass  # every declaration was closed by Bus.close; the hub may serve other buses
