from __future__ import annotations

from pathlib import Path

import pytest

from carctl.cli import main
from carctl.config import Config, load_config
from carctl.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_config_validates_and_matches_defaults() -> None:
    assert load_config(ROOT / "config.toml") == Config()


def test_shipped_config_mentions_every_key() -> None:
    text = (ROOT / "config.toml").read_text()

    def walk(model: type, prefix: str) -> list[str]:
        keys = []
        for name, info in model.model_fields.items():  # type: ignore[attr-defined]
            ann = info.annotation
            if isinstance(ann, type) and hasattr(ann, "model_fields"):
                keys.extend(walk(ann, f"{prefix}{name}."))
            else:
                keys.append(name)
        return keys

    missing = [k for k in walk(Config, "") if f"\n{k} =" not in text]
    assert missing == []


@pytest.mark.parametrize(
    ("toml", "key", "reason"),
    [
        ("[car]\nwheelbas = 0.3\n", "car.wheelbas", "unknown key"),
        ("[bogus]\nx = 1\n", "bogus", "unknown key"),
        ('[car]\nmass = "heavy"\n', "car.mass", "valid number"),
        ("[car]\nmass = -1.0\n", "car.mass", "greater than 0.1"),
        ("[sim]\nmu = 5.0\n", "sim.mu", "less than or equal to 2"),
        ("[lidar]\nport = 70000\n", "lidar.port", "less than or equal to 65535"),
        ("[car]\nservo_min = 0.9\nservo_max = 0.1\n", "car", "servo_min must be below"),
    ],
)
def test_invalid_config_names_file_key_and_reason(
    tmp_path: Path, toml: str, key: str, reason: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert exc.value.source == str(path)
    assert exc.value.key == key
    assert reason in exc.value.reason


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[car\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_cli_exits_2_with_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[car]\nwheelbase = true\nextra = 1\n")
    assert main(["sim", "--headless", "--laps", "1", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "car.wheelbase" in err


def test_conversions_round_trip() -> None:
    car = Config().car
    assert car.erpm_to_speed(car.speed_to_erpm(2.0)) == pytest.approx(2.0)
    assert car.servo_to_steering(car.steering_to_servo(0.2)) == pytest.approx(0.2)
    assert car.steering_to_servo(0.0) == car.servo_center
    assert car.speed_to_erpm(1e9) == car.max_erpm
