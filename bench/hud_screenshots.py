"""Screenshots of the HUD for the README: a phone (390×844, also sideways) and a laptop (1366×768).

Runs the HUD on 127.0.0.1 fed by the tests' fake runtime and photographs it in Debian's
headless chromium through Python playwright (no browser download). Run from the checkout:
``.venv/bin/python bench/hud_screenshots.py`` → docs/hud-phone.png,
docs/hud-phone-landscape.png and docs/hud-laptop.png.
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.browser import CHROMIUM, CHROMIUM_ARGS, missing  # noqa: E402
from tests.hud_fixtures import TOKEN, publish_forever, running_hud  # noqa: E402

SHOTS = {
    "hud-phone.png": {
        "viewport": {"width": 390, "height": 844},
        "device_scale_factor": 2,
        "is_mobile": True,
        "has_touch": True,
    },
    "hud-phone-landscape.png": {
        "viewport": {"width": 844, "height": 390},
        "device_scale_factor": 2,
        "is_mobile": True,
        "has_touch": True,
    },
    "hud-laptop.png": {"viewport": {"width": 1366, "height": 768}},
}


async def main() -> int:
    why = missing()
    if why:
        print(f"cannot take screenshots: {why}", file=sys.stderr)
        return 1
    from playwright.async_api import async_playwright

    out = ROOT / "docs"
    out.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        async with running_hud(Path(tmp)) as hud, async_playwright() as pw:
            hud.store.update({"max_speed": 6.5, "dynamic_friction": 0.8})
            publisher = asyncio.create_task(publish_forever(hud.hub, hz=25.0))
            browser = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                for name, options in SHOTS.items():
                    page = await browser.new_page(**options)  # type: ignore[arg-type]
                    await page.goto(f"{hud.base}#token={TOKEN}")
                    await page.wait_for_selector("body[data-ready='1']")
                    await asyncio.sleep(3.0)  # a few seconds of history in the plots
                    await page.screenshot(path=str(out / name))
                    print(f"wrote {out / name}")
                    await page.close()
            finally:
                publisher.cancel()
                await browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(asyncio.run(main()))
