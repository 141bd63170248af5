"""Wall-clock stamps for what is stored: ISO 8601 UTC for records, a sortable form for file names."""
from __future__ import annotations

from datetime import datetime, timezone


def utc_now() -> str:
    """Now as ISO 8601 UTC with seconds, e.g. ``2025-03-01T09:30:12Z`` (when something was learnt)."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def file_stamp(moment: datetime | None = None) -> str:
    """A stamp for file names that sorts in time order: ``20250301T093012.123456Z``."""
    return (moment or datetime.now(timezone.utc)).strftime("%Y%m%dT%H%M%S.%fZ")
