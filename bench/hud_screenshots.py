"""Screenshots of the HUD for the README: a phone (390×844, also sideways) and a laptop (1366×768).

Runs the HUD on 127.0.0.1 fed by the tests' fake runtime (or, with ``--sim``, by
`carctl sim`'s real-time simulator, driven by holding the button) and photographs it in Debian's
headless chromium through Python playwright (no browser download). Run from the checkout:
``.venv/bin/python bench/hud_screenshots.py [--sim [--voxel]]`` → docs/hud-phone.png,
docs/hud-phone-landscape.png and docs/hud-laptop.png.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
from pathlib import Path
from typing import Any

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


async def _shoot(browser: Any, url: str, out: Path, hold: float) -> None:
    for name, options in SHOTS.items():
        page = await browser.new_page(**options)
        await page.goto(url)
        await page.wait_for_selector("body[data-ready='1']")
        if hold > 0:  # drive the simulated car while photographing it
            await page.locator("#hold").hover()
            await page.mouse.down()
            await asyncio.sleep(hold)
        else:
            await asyncio.sleep(3.0)  # a few seconds of history in the plots
        await page.screenshot(path=str(out / name))
        await page.mouse.up()
        print(f"wrote {out / name}")
        await page.close()


async def _sim_url(port: int, extra: list[str]) -> tuple[asyncio.subprocess.Process, str]:
    config = Path(tempfile.mkdtemp()) / "hud.toml"
    config.write_text(f'[web]\nport = {port}\ntoken = "{TOKEN}"\n')
    sim = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "carctl", "sim", "--config", str(config), *extra,
        stdout=asyncio.subprocess.PIPE,
    )  # fmt: skip
    assert sim.stdout is not None
    while line := (await sim.stdout.readline()).decode():
        if line.startswith("HUD: "):
            return sim, line.removeprefix("HUD: ").strip()
    raise RuntimeError("carctl sim ended before serving the HUD")


async def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sim", action="store_true", help="photograph the real-time simulator")
    ap.add_argument("--port", type=int, default=18080)
    ap.add_argument(
        "--voxel",
        action="store_true",
        help="with --sim: WF5 on the recognition chain (use_voxel), so voxels show",
    )
    args = ap.parse_args()
    why = missing()
    if why:
        print(f"cannot take screenshots: {why}", file=sys.stderr)
        return 1
    from playwright.async_api import async_playwright

    out = ROOT / "docs"
    out.mkdir(exist_ok=True)
    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            if args.sim:
                extra = ["--set", "use_voxel=true"] if args.voxel else []
                sim, url = await _sim_url(args.port, extra)
                try:
                    await _shoot(browser, url, out, hold=6.0)
                finally:
                    sim.terminate()
                    await sim.wait()
                return 0
            with tempfile.TemporaryDirectory() as tmp:
                async with running_hud(Path(tmp)) as hud:
                    hud.store.update({"max_speed": 6.5, "dynamic_friction": 0.8})
                    publisher = asyncio.create_task(publish_forever(hud.hub, hz=25.0))
                    try:
                        await _shoot(browser, f"{hud.base}#token={TOKEN}", out, hold=0.0)
                    finally:
                        publisher.cancel()
        finally:
            await browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(asyncio.run(main()))
