"""The HUD in a real headless Chromium against a server on 127.0.0.1 fed by a fake runtime."""

from __future__ import annotations

import asyncio
import contextlib
import io
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest

from carctl.messages import DriveRequest
from carctl.params import GROUPS
from carctl.web.api import flat_values
from tests.browser import CHROMIUM, CHROMIUM_ARGS, missing, open_page
from tests.hud_fixtures import TOKEN, Hud, publish_forever, running_hud

pytestmark = pytest.mark.skipif(missing() is not None, reason=missing() or "")
SLIDER = '[data-name="wall_following.max_speed"] input[type=range]'
BOX = '[data-name="wall_following.max_speed"] input[type=number]'


@contextlib.asynccontextmanager
async def hud_page(tmp_path: Path, token: str) -> AsyncIterator[tuple[Hud, Any]]:
    async with running_hud(tmp_path) as hud:
        publisher = asyncio.create_task(publish_forever(hud.hub, hz=25.0))
        try:
            async with open_page(f"{hud.base}#token={token}") as page:
                await page.wait_for_selector("body[data-ready='1']")
                await page.wait_for_selector("#conn.ok")
                yield hud, page
        finally:
            publisher.cancel()


async def eventually(check: Callable[[], bool]) -> None:
    """Poll ``check`` for up to 5 s (the browser and the server share one slow machine)."""
    for _ in range(250):
        if check():
            return
        await asyncio.sleep(0.02)
    raise AssertionError("condition not met within 5 s")


async def box_shows(page: Any, value: float) -> None:
    """Poll from Python: the HUD's CSP (no eval) rules out string predicates in the page."""
    for _ in range(100):
        if float(await page.input_value(BOX)) == value:
            return
        await asyncio.sleep(0.05)
    raise AssertionError(f"the box shows {await page.input_value(BOX)}, not {value}")


async def drag_slider(page: Any, fraction: float) -> None:
    slider = page.locator(SLIDER)
    await slider.scroll_into_view_if_needed()
    box = await slider.bounding_box()
    y = box["y"] + box["height"] / 2
    await page.mouse.move(box["x"] + box["width"] * 0.45, y)
    await page.mouse.down()
    for step in range(1, 11):
        x0 = 0.45 + (fraction - 0.45) * step / 10
        await page.mouse.move(box["x"] + box["width"] * x0, y)
    await page.mouse.up()


async def test_hud_loads_updates_and_tunes(tmp_path: Path) -> None:
    async with hud_page(tmp_path, TOKEN) as (hud, page):
        first = await page.text_content("#speed")
        await asyncio.sleep(0.3)
        assert await page.text_content("#speed") != first  # the value is live
        assert await page.text_content("#mode") == "AUTONOMOUS"
        assert await page.locator("#plot-speed canvas").count() >= 1
        assert await page.locator("#param-groups details.group").count() == len(GROUPS)

        await drag_slider(page, 0.2)
        await eventually(lambda: hud.store.current.wall_following.max_speed < 9.0)
        shown = float(await page.input_value(SLIDER))
        await eventually(lambda: hud.store.current.wall_following.max_speed == shown)
        value = hud.store.current.wall_following.max_speed  # the slider's last value won
        assert 0.0 < value < 9.0
        await box_shows(page, value)

        await page.fill(BOX, "99")
        await page.press(BOX, "Enter")
        await page.wait_for_selector("#toast.bad:not([hidden])")
        assert "20" in (await page.text_content("#toast") or "")  # the reason: ≤ 20
        assert hud.store.current.wall_following.max_speed == value  # nothing applied
        await box_shows(page, value)


async def test_slider_stays_put_when_the_reply_overtakes_the_echo(tmp_path: Path) -> None:
    """The server replies to a change at once and echoes it with the hub's next round; on a
    slow hub the reply comes first, and the slider must not jump back to the value the last
    echo carried (this made the test above flaky)."""
    async with hud_page(tmp_path, TOKEN) as (hud, page):
        loop = asyncio.get_running_loop()
        publish = hud.hub.publish_params

        def slow_round(values: dict[str, Any], changed: dict[str, Any], source: str) -> None:
            # Like the hub, a late round sends the newest values, not the ones of its time.
            loop.call_later(0.4, lambda: publish(flat_values(hud.store.current), {}, source))

        hud.hub.publish_params = slow_round  # type: ignore[method-assign]
        await drag_slider(page, 0.2)
        shown = float(await page.input_value(SLIDER))
        seen = set()
        for _ in range(40):  # 0.8 s: past the replies and the late echoes
            seen.add(float(await page.input_value(SLIDER)))
            await asyncio.sleep(0.02)
        assert seen == {shown}
        await eventually(lambda: hud.store.current.wall_following.max_speed == shown)
        await box_shows(page, shown)


async def test_hold_to_drive_beats_and_release_stops(tmp_path: Path) -> None:
    async with hud_page(tmp_path, TOKEN) as (hud, page):
        hold = page.locator("#hold")
        await hold.scroll_into_view_if_needed()
        await hold.hover()
        await page.mouse.down()
        await asyncio.sleep(0.5)
        held = len(hud.beats)
        assert held >= 6, held  # every 50 ms while held
        await page.mouse.up()
        await eventually(lambda: len(hud.releases) >= 1)
        after = len(hud.beats)
        await asyncio.sleep(0.3)
        assert len(hud.beats) == after  # releasing stops the heartbeats

        await page.keyboard.down("Space")
        await asyncio.sleep(0.3)
        assert len(hud.beats) >= after + 3
        await page.keyboard.up("Space")
        await eventually(lambda: len(hud.releases) >= 2)
        stopped = len(hud.beats)
        await asyncio.sleep(0.2)
        assert len(hud.beats) == stopped


async def test_wrong_token_gets_nothing(tmp_path: Path) -> None:
    """A wrong token: the page is told so, nothing is streamed, nothing drives or changes."""
    async with running_hud(tmp_path) as hud:
        before = hud.store.current
        publisher = asyncio.create_task(publish_forever(hud.hub, hz=25.0))
        try:
            async with open_page(f"{hud.base}#token=wrong-token") as page:
                await page.wait_for_selector("body[data-auth='refused']")
                await page.wait_for_selector("#toast.bad:not([hidden])")
                assert "token" in (await page.text_content("#toast") or "")
                assert await page.text_content("#conn") == "no access"
                await hud_hold(page, 0.3)
                # Nothing reached the page: no live value, no parameter panel, no events.
                assert await page.text_content("#speed") == "0.00"
                assert await page.locator("#param-groups details.group").count() == 0
                assert hud.hub.counters.frames_sent == 0
                assert hud.hub.counters.auth_refused >= 1
        finally:
            publisher.cancel()
        assert hud.beats == []
        assert hud.store.current == before


async def test_spectator_watches_and_cannot_drive(tmp_path: Path) -> None:
    from tests.hud_fixtures import SPECTATOR

    async with hud_page(tmp_path, SPECTATOR) as (hud, page):
        await page.wait_for_selector("body.spectator")
        assert await page.text_content("#conn") == "live · spectator"
        first = await page.text_content("#speed")
        for _ in range(100):  # the values are live: a new row changes the speed
            if await page.text_content("#speed") != first:
                break
            await asyncio.sleep(0.05)
        assert await page.text_content("#speed") != first
        assert await page.locator("#hold").is_disabled()
        await page.keyboard.down("Space")  # the key is no way around the button
        await asyncio.sleep(0.2)
        await page.keyboard.up("Space")
        assert hud.beats == []


async def hud_hold(page: Any, seconds: float) -> None:
    await page.locator("#hold").hover()
    await page.mouse.down()
    await asyncio.sleep(seconds)
    await page.mouse.up()


def asks_for(request: DriveRequest | None, max_speed: float) -> bool:
    """The driver's request is ``max_speed``, limited by that parameter (WF5's term)."""
    return (
        request is not None
        and request.limited_by.split("+")[0] == "max_speed"
        and abs(request.speed - max_speed) < 1e-9
    )


@pytest.mark.realtime
async def test_hold_to_drive_moves_the_simulated_car() -> None:
    """The whole stack as `carctl sim` runs it: simulator, runtime, safety supervisor, the
    HUD it serves, Chromium."""
    from playwright.async_api import async_playwright

    from carctl.config import Config
    from carctl.params import ParamStore
    from carctl.runtime.loops import Runtime
    from carctl.sim.devices import SimulatedCar
    from carctl.sim.runner import Referee
    from carctl.sim.track import load_track
    from carctl.sim.world import World
    from carctl.stack.simulated import RealTimeOptions, run_protocol

    base = Config()
    config = base.model_copy(
        update={"web": base.web.model_copy(update={"port": 0, "token": TOKEN})}
    )
    store = ParamStore()
    world = World(load_track("seed"), config, [], seed=0)
    referee = Referee(world, 1000, track_name="seed", driver_name="wf5")
    stop, ready = asyncio.Event(), asyncio.Event()
    runtimes: list[Runtime] = []
    out = io.StringIO()

    def on_ready(car: SimulatedCar, runtime: Runtime | None) -> None:
        assert runtime is not None
        runtimes.append(runtime)
        ready.set()

    sim = asyncio.create_task(
        run_protocol(
            world,
            config,
            store,
            referee,
            RealTimeOptions(
                autodrive=False,
                until_done=False,
                on_ready=on_ready,
                stop=stop,
                out=out,
                hud=True,
            ),
        )
    )
    try:
        await asyncio.wait_for(ready.wait(), 10.0)
        runtime = runtimes[0]
        url = next(
            line.removeprefix("HUD: ") for line in out.getvalue().splitlines()
            if line.startswith("HUD: ")
        )  # fmt: skip
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = await browser.new_page(viewport={"width": 1366, "height": 768})
                await page.goto(url)
                await page.wait_for_selector("#conn.ok")
                await page.wait_for_selector("body[data-ready='1']")
                await eventually(lambda: runtime.status.mode == "LOCKED")
                assert world.state.speed < 0.05  # nobody holds the dead-man: the car stands

                await drag_slider(page, 0.1)  # max_speed: about 2 m/s, below every curve's
                shown = float(await page.input_value(SLIDER))
                await eventually(lambda: runtime.store.current.wall_following.max_speed == shown)
                assert 0.5 < shown < 9.0

                await page.locator("#hold").hover()
                await page.mouse.down()
                await eventually(lambda: world.state.speed > 0.5)
                assert runtime.status.mode == "AUTONOMOUS"
                # The running driver read the slider: it asks for the slider's speed, and
                # says that is what limits it.
                await eventually(lambda: asks_for(runtime.request, shown))
                assert world.state.speed < shown + 0.3
                await page.mouse.up()
                await eventually(lambda: runtime.status.mode == "LOCKED")
                await eventually(lambda: world.state.speed < 0.1)  # releasing brakes
            finally:
                await browser.close()
    finally:
        stop.set()
        await asyncio.wait_for(sim, 10.0)
