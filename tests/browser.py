"""Debian's chromium driven by Python playwright, for the HUD's end-to-end tests.

Playwright never downloads a browser here: it launches /usr/bin/chromium by path. Both are
optional; the tests skip with the reason when either is missing, and fail with it under
``CARCTL_STRICT=1`` (tests/strict.py; .ci/run installs chromium).
"""

from __future__ import annotations

import contextlib
import importlib.util
import shutil
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def missing() -> str | None:
    """Why the browser tests cannot run, or None."""
    if importlib.util.find_spec("playwright") is None:
        return "Python playwright is not installed (pip install playwright)"
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        return f"{CHROMIUM} is missing (apt-get install -y chromium)"
    return None


@contextlib.asynccontextmanager
async def open_page(url: str, width: int = 1366, height: int = 768) -> AsyncIterator[Any]:
    """A chromium page at ``url``; the test fails if a script on it raised, even when every
    element the test waited for turned up."""
    from playwright.async_api import async_playwright

    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = await browser.new_page(viewport={"width": width, "height": height})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            await page.goto(url)
            yield page
            assert errors == [], errors
        finally:
            await browser.close()
