"""Headless Chromium for the viewer's browser tests, benchmark and screenshots.

Drives the system's Chromium (Debian package ``chromium``) with the ``playwright`` Python package
through ``executable_path``, with a fresh profile each time. Both are optional: importing this
module needs neither; :func:`open_browser` raises :class:`BrowserUnavailable` when one is missing.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "BrowserUnavailable", "browser_missing", "open_browser"]

#: Where Debian's ``chromium`` package installs the browser.
CHROMIUM = Path(os.environ.get("HEADWAY_CHROMIUM", "/usr/bin/chromium"))
#: No sandbox (we run as root in containers), no GPU, and nothing that would reach the network.
CHROMIUM_ARGS: tuple[str, ...] = (
    "--no-sandbox", "--headless", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
)


class BrowserUnavailable(RuntimeError):
    """Chromium or playwright is not installed."""


def browser_missing() -> str | None:
    """Why no browser can be opened here, or ``None`` when one can."""
    if not CHROMIUM.is_file():
        return f"{CHROMIUM} not found (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install playwright)"
    return None


@contextmanager
def open_browser(width: int = 1280, height: int = 900) -> Iterator[Any]:
    """A playwright browser context (fresh profile, given viewport in CSS pixels)."""
    reason = browser_missing()
    if reason:
        raise BrowserUnavailable(reason)
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="headway-chromium-") as profile, \
            sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=str(CHROMIUM), headless=True, args=list(CHROMIUM_ARGS),
            viewport={"width": width, "height": height},
        )
        try:
            yield ctx
        finally:
            ctx.close()
