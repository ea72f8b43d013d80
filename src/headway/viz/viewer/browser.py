"""Headless Chromium for the viewer's browser tests, benchmark and screenshots.

Drives the system's Chromium (Debian package ``chromium``) with the ``playwright`` Python package
through ``executable_path``, with a fresh profile each time. Both are optional: importing this
module needs neither; :func:`open_browser` raises :class:`BrowserUnavailable` when one is missing.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "BrowserUnavailable", "browser_missing", "open_browser",
           "screenshot"]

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


def screenshot(
    html: Path | str, png: Path | str, frame: int = 0, pin: str | None = None,
    mode: str | None = None, width: int = 1280, height: int = 900,
) -> None:
    """Save a PNG of a viewer page at ``frame``, optionally with link ``pin`` clicked (its hover
    box kept open) and links coloured by ``mode`` (a label of the "colour by" list)."""
    from headway.core.files import atomic_write_bytes

    with open_browser(width, height) as ctx:
        page = ctx.new_page()
        page.goto(Path(html).resolve().as_uri())
        page.evaluate("window.headwayViewer.ready")
        if mode:
            page.select_option("#hw-mode", label=mode)
        page.evaluate(f"window.headwayViewer.setTick({int(frame)})")
        page.evaluate("() => new Promise((r) => requestAnimationFrame(r))")
        if pin is not None:
            pt = page.evaluate("([l]) => window.headwayViewer.cellPoint(0, l, 0)", [pin])
            page.mouse.click(pt["x"], pt["y"])
        page.evaluate("() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")
        atomic_write_bytes(png, page.screenshot(full_page=True))


def main(argv: list[str] | None = None) -> int:
    """``python -m headway.viz.viewer.browser PAGE.html OUT.png [--frame N] [--pin LINK]``."""
    import argparse

    ap = argparse.ArgumentParser(description="Screenshot of a headway viewer page.")
    ap.add_argument("html", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--frame", type=int, default=0, help="frame to show (0 = first)")
    ap.add_argument("--pin", default=None, help="link id whose hover box to keep open")
    ap.add_argument("--mode", default=None, help='colour by, e.g. "speed [km/h]"')
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=900)
    a = ap.parse_args(argv)
    try:
        screenshot(a.html, a.png, a.frame, a.pin, a.mode, a.width, a.height)
    except BrowserUnavailable as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
