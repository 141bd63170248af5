"""The wire's codec: strict JSON objects in UTF-8 (no NaN), orjson when it can say for sure.

Both bus backends (:mod:`adapters.bus`) and the benchmarks encode and decode through here, so a
payload means the same on every path; the contract itself is docs/wire-contract.md.
"""
from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

Payload = dict[str, Any]

JSON_ENCODING = "application/json"


def encode(payload: Payload) -> bytes:
    """Strict JSON (no NaN), UTF-8, compact; a payload that is not JSON-ready raises ValueError.

    orjson when it can say for sure: it writes NaN as ``null`` rather than refusing it, so a
    payload whose orjson text holds a ``null`` (a None, or a NaN) is written again by the
    standard library, which refuses NaN; so is anything orjson does not take (a non-string key,
    an integer beyond 64 bits, a float subclass).
    """
    if not isinstance(payload, dict):
        raise ValueError(f"payload must be a dict, got {type(payload).__name__}")
    if _dumps is not None:
        try:
            data = _dumps(payload)
        except TypeError:
            data = None
        if data is not None and b"null" not in data:
            return data
    try:
        text = json.dumps(payload, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"payload is not JSON-ready: {exc}") from None
    return text.encode("utf-8")


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


try:
    import orjson

    _dumps: Callable[[Any], bytes] | None = orjson.dumps

    def _loads(data: bytes) -> Any:
        try:
            return orjson.loads(data)
        except orjson.JSONDecodeError as exc:  # a ValueError; keep the message to one line
            raise ValueError(str(exc).splitlines()[0]) from None
except ImportError:  # pragma: no cover - orjson is a dependency; the standard library still works
    _dumps = None

    def _loads(data: bytes) -> Any:
        return json.loads(data, parse_constant=_reject_constant)


def decode(data: bytes) -> Payload:
    """The JSON object in ``data``; anything else (bad UTF-8, bad JSON, NaN, a list) raises ValueError.

    orjson when installed (strict JSON too: no NaN, integers within 64 bits, nesting within
    1024), several times faster on the 3,000 poses a second a fleet sends.
    """
    try:
        value = _loads(data)
    except RecursionError:
        raise ValueError("JSON nested too deeply") from None
    if not isinstance(value, dict):
        raise ValueError(f"expected a JSON object, got {type(value).__name__}")
    return value


__all__ = ["JSON_ENCODING", "Payload", "decode", "encode"]
