"""Debian's chromium driven by Python playwright, for the HUD's end-to-end tests.

Playwright never downloads a browser here: it launches /usr/bin/chromium by path. Both are
optional; the tests skip with the reason when either is missing.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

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
