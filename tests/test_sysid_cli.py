"""``carctl sysid`` refuses what it cannot fit from with the reason (exit 2, nothing
written), and the fragment it writes is a configuration ``--config`` accepts."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from carctl.cli import main
from carctl.config import Config, load_config
from carctl.sysid.fit import FitResult
from carctl.sysid.fragment import render_fragment, write_fragment
from carctl.sysid.model import PARAMS, current_values

CFG = Config()


def test_a_file_that_is_not_a_recording_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a recording\n")
    out = tmp_path / "fit.toml"
    assert main(["sysid", str(bad), "--out", str(out), "--workers", "1"]) == 2
    assert "notes.mcap" in capsys.readouterr().err
    assert not out.exists()


def test_a_too_short_drive_is_refused_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = tmp_path / "short.mcap"
    # The calibration drive cut short by its distance limit after 5 m: a few seconds moving.
    code = main(
        [
            "sim",
            "--headless",
            "--calibrate",
            "--no-fit",
            "--record",
            str(rec),
            "--set",
            "calibration.calib_max_distance=5",
        ]
    )
    assert code == 0 and rec.exists()
    assert "distance limit" in capsys.readouterr().out
    out, report = tmp_path / "fit.toml", tmp_path / "fit.html"
    args = ["sysid", str(rec), "--out", str(out), "--report", str(report), "--workers", "1"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "short.mcap" in err and "moved for only" in err and "carctl calibrate" in err
    assert not out.exists() and not report.exists()


def test_invalid_options_are_refused() -> None:
    assert main(["sysid", "x.mcap", "--hold-out", "0.9", "--workers", "1"]) == 2
    assert main(["sysid", "x.mcap", "--max-iterations", "0"]) == 2


def _result(values: dict[str, float]) -> FitResult:
    return FitResult(
        values=values,
        start=current_values(CFG.car, CFG.sim),
        sigma={p.name: 0.01 * abs(values[p.name]) for p in PARAMS},
        identified={p.name: p.name != "servo_rate" for p in PARAMS},
        cost=1.0,
        residual_rms={"position_m": 0.004, "yaw_rad": 0.001, "speed_mps": 0.05},
        segments=20,
        nfev=12,
    )


def test_the_fragment_is_a_configuration_with_the_fitted_values(tmp_path: Path) -> None:
    values = {k: v * 1.1 for k, v in current_values(CFG.car, CFG.sim).items()}
    text = render_fragment(_result(values), CFG.car, CFG.sim, [Path("drive.mcap")])
    path = tmp_path / "car-fit.toml"
    write_fragment(path, text)
    cfg = load_config(path)
    assert math.isclose(cfg.sim.mu, values["mu"], rel_tol=1e-3)
    assert math.isclose(cfg.sim.tyres.rear_grip, values["rear_grip"], rel_tol=1e-3)
    assert math.isclose(cfg.car.speed_to_erpm_gain, values["speed_to_erpm_gain"], rel_tol=1e-3)
    assert math.isclose(cfg.sim.actuation_delay, values["actuation_delay"], rel_tol=1e-2)
    # A constant the drive did not show stays as configured, and the file says so.
    assert "servo_rate = " in text and "kept: not shown by the drive" in text
    assert "# ± " in text
