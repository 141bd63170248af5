"""The simulated Pepper's tablet as a real headless Chromium: ``showWebview`` navigates it, for real.

:class:`ChromiumTablet` is what :class:`sim.pepper.SimulatedPepper` takes as ``tablet_browser``; the
``chromium`` fixture starts the browser (or fails in CI, skips elsewhere, when it is not installed).
"""
from __future__ import annotations

import os
import threading
from collections.abc import Iterator

import pytest

from tests.chromium import Chromium, DevToolsPage, find_chromium


@pytest.fixture
def chromium(tmp_path) -> Iterator[Chromium]:
    binary = find_chromium()
    if binary is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (the Makefile's system-deps target installs it)")
        pytest.skip("chromium is not installed (make system-deps)")
    browser = Chromium(binary, tmp_path / "chromium-profile").start()
    yield browser
    browser.stop()


class ChromiumTablet:
    """A tablet browser: ``show(url)`` loads the page, ``hide()`` blanks it (calls come from qi threads)."""

    def __init__(self, browser: Chromium) -> None:
        self.page: DevToolsPage = browser.page()
        self.shown: list[str] = []
        self._lock = threading.Lock()

    def show(self, url: str) -> None:
        with self._lock:
            self.shown.append(url)
            self.page.call("Page.navigate", url=url)

    def hide(self) -> None:
        with self._lock:
            self.page.call("Page.navigate", url="about:blank")

    def close(self) -> None:
        with self._lock:
            self.page.close()


@pytest.fixture
def tablet_browser(chromium: Chromium) -> Iterator[ChromiumTablet]:
    tablet = ChromiumTablet(chromium)
    yield tablet
    tablet.close()
