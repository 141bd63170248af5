"""``coach record --robot URL``: the expert's demonstration recorded live on a Pepper."""
from __future__ import annotations

import argparse
import logging
from typing import Any

logger = logging.getLogger(__name__)


def add_live_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a live recording."""


def record_live(args: argparse.Namespace, model: Any) -> int:
    raise NotImplementedError
