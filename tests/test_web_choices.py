"""Enum parameters: real choices with labels in the schema, a <select> in the HUD, and
values outside the choices refused with the reason."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from carctl import params as P
from tests.browser import missing
from tests.hud_fixtures import TOKEN, running_hud

AUTH = {"Authorization": f"Bearer {TOKEN}"}
SELECT = '[data-name="wall_following.target_method"] select'


def test_schema_has_choices_with_labels() -> None:
    by_name = {f"{p['group']}.{p['name']}": p for p in P.schema()}
    tm = by_name["wall_following.target_method"]
    assert tm["type"] == "enum" and tm["choices"] == [0, 1, 2]
    assert tm["labels"][0].startswith("0: track centre")
    assert "tangents" in tm["labels"][1] and "straight line" in tm["labels"][2]
    assert "min" not in tm and "step" not in tm  # no slider metadata any more
    driver = by_name["general.driver"]
    assert driver["choices"][:3] == ["wf5", "wf2", "disparity"]
    assert "disparity" in driver["labels"][2]
    # Every driver has a real label, so a new driver cannot show up as a bare name.
    assert set(driver["choices"]) == set(P.DRIVER_LABELS)
    assert driver["labels"] == [P.DRIVER_LABELS[c] for c in driver["choices"]]
    enums = [p for p in P.schema() if p["type"] == "enum"]
    assert all(len(p["labels"]) == len(p["choices"]) for p in enums)


@pytest.mark.parametrize("bad", [3, -1, 1.5, "1", True, None])
def test_values_outside_the_choices_are_refused(bad: object) -> None:
    store = P.ParamStore()
    with pytest.raises(P.ParamError) as err:
        store.update({"target_method": bad, "max_speed": 4.0})
    assert "target_method" in str(err.value)
    assert store.current == P.LiveParams()  # all or nothing: max_speed not applied either


def test_each_choice_is_accepted_and_kept_an_int() -> None:
    store = P.ParamStore()
    for choice in (2, 1, 0):
        assert store.set("target_method", choice) == choice
        assert type(store.current.wall_following.target_method) is int


async def test_http_refusal_names_the_choices(tmp_path: Path) -> None:
    async with running_hud(tmp_path) as hud:
        r = await hud.client.post("/api/params", json={"target_method": 7}, headers=AUTH)
        assert r.status == 400
        reason = (await r.json())["reason"]
        assert "target_method" in reason and "0, 1 or 2" in reason
        assert hud.store.current.wall_following.target_method == 0
        r = await hud.client.post("/api/params", json={"target_method": 2}, headers=AUTH)
        assert r.status == 200 and hud.store.current.wall_following.target_method == 2


@pytest.mark.skipif(missing() is not None, reason=missing() or "")
async def test_enum_is_a_select_in_the_browser(tmp_path: Path) -> None:
    from tests.test_web_browser import eventually, hud_page

    async with hud_page(tmp_path, TOKEN) as (hud, page):
        select = page.locator(SELECT)
        assert await select.count() == 1
        assert await page.locator('[data-name="wall_following.target_method"] input').count() == 0
        labels = await page.locator(f"{SELECT} option").all_text_contents()
        assert labels[0].startswith("0: track centre") and len(labels) == 3
        await select.scroll_into_view_if_needed()
        await select.select_option(index=1)
        await eventually(lambda: hud.store.current.wall_following.target_method == 1)
        # A change made elsewhere shows in the select once nobody is touching it.
        await page.locator("#speed").click()
        hud.store.set("target_method", 2)
        for _ in range(100):
            if await select.input_value() == "2":
                break
            await asyncio.sleep(0.05)
        assert await select.input_value() == "2"
        driver = page.locator('[data-name="general.driver"] select option')
        assert "disparity extender" in await driver.all_text_contents()
