"""The shipped learned drivers drive a lap of the seed track through the command line."""

from __future__ import annotations

import json

import pytest

from carctl.cli import main
from carctl.pipeline.registry import DRIVERS


@pytest.mark.parametrize("driver", ["ql", "imitation"])
def test_driver_laps_the_seed_track(driver: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert driver in DRIVERS
    assert main(["sim", "--headless", "--laps", "1", "--driver", driver, "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["driver"] == driver
    assert result["completed"] == 1 and result["crashes"] == 0 and result["ended"] == "laps"
    assert 15.0 < result["laps"][0] < 30.0
