"""``carctl learn qlearn`` end to end: train, validate, write a model the driver loads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from carctl.cli import main
from carctl.config import Config
from carctl.pipeline.learned.drivers import QlDriver


def test_qlearn_trains_validates_and_writes_a_loadable_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "model" / "ql"
    args = ["learn", "qlearn", "--sector-episodes", "2", "--lap-episodes", "0"]
    args += ["--three-lap-episodes", "0", "--eval-laps", "1", "--train-seeds", "1"]
    args += ["--validate-seeds", "1", "--validate-laps", "1"]
    args += ["--checkpoint", str(tmp_path / "ck"), "--out", str(out)]
    args += ["--curve", str(tmp_path / "curve.svg")]
    assert main(args) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["episodes"] == 2 and result["model"] == str(out)
    assert 15.0 < result["validation_average_s"] < 30.0  # a seed-track lap
    assert "validation: episode 2" in captured.err
    assert (tmp_path / "curve.svg").read_text().startswith("<svg")
    assert (tmp_path / "ck" / "state.json").exists()
    driver = QlDriver(Config().car, out)
    assert driver.margin == result["margin"]
    assert driver.meta["validation"] and driver.meta["validation"][0]["clean"]


def test_qlearn_rejects_bad_seed_lists(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["learn", "qlearn", "--validate-seeds", "1,x"])
    assert "expected seeds like 1,2,3" in capsys.readouterr().err
