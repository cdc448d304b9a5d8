from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import pytest

from carctl.cli import main
from carctl.params import ParamStore
from carctl.sim.obstacles import auto_obstacles, parse_obstacles
from carctl.sim.track import load_track

KEYS = {
    "track",
    "driver",
    "laps",
    "crashes",
    "completed",
    "distance_m",
    "v_max",
    "v_avg",
    "sim_time_s",
    "wall_time_s",
}


def _headless(capsys: pytest.CaptureFixture[str], *extra: str) -> dict[str, object]:
    rc = main(["sim", "--headless", "--laps", "1", "--driver", "disparity", "--json", *extra])
    out = capsys.readouterr()
    assert rc == 0, out.err
    result: dict[str, object] = json.loads(out.out)
    return result


def test_headless_json_contract_and_lap_lines(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "--headless", "--laps", "1", "--driver", "disparity", "--json"])
    out = capsys.readouterr()
    assert rc == 0
    result = json.loads(out.out)
    assert set(result) >= KEYS
    assert result["completed"] == 1 and result["crashes"] == 0
    assert result["track"] == "seed-racetrack" and result["driver"] == "disparity"
    # The figures agree with each other and with the track, not only exist: one lap of
    # about the track's length, inside the simulated time, at a mean speed that is the
    # distance over that time and below the top speed.
    (lap,) = result["laps"]
    assert 0.0 < lap <= result["sim_time_s"]
    length = load_track("seed").length
    assert 0.9 * length < result["distance_m"] < 1.1 * length
    assert result["v_avg"] == pytest.approx(result["distance_m"] / result["sim_time_s"], abs=2e-3)
    assert 0.0 < result["v_avg"] < result["v_max"]
    assert out.err.startswith(f"Lap 1: 0:{lap:05.2f}, average: 0:{lap:05.2f}\n")


def test_fast_mode_is_deterministic_for_a_seed(capsys: pytest.CaptureFixture[str]) -> None:
    a = _headless(capsys, "--seed", "3")
    b = _headless(capsys, "--seed", "3")
    c = _headless(capsys, "--seed", "4")
    for r in (a, b, c):
        r.pop("wall_time_s")
    assert a == b
    assert a != c


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "nope=1"], "nope: unknown parameter"),
        (["--set", "dynamic_friction=9"], "less than or equal to 1.5"),
        (["--set", "dynamic_friction"], "expected NAME=VALUE"),
        (["--obstacles", "auto:x"], "auto:N"),
        (["--mu", "0"], "--mu"),
        (["--track", "missing.json"], "no such file"),
        (["--laps", "0"], "at least 1"),
    ],
)
def test_bad_usage_exits_2(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    assert main(["sim", "--headless", *args]) == 2
    assert message in capsys.readouterr().err


def test_params_file_and_group_names(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"general": {"driver": "disparity"}}))
    rc = main(
        [
            "sim",
            "--headless",
            "--laps",
            "1",
            "--params",
            str(params),
            "--json",
            "--set",
            "disparity.disparity_max_speed=4.0",
        ]
    )
    out = capsys.readouterr()
    assert rc == 0
    result = json.loads(out.out)
    assert result["driver"] == "disparity"
    assert result["v_max"] <= 4.0 + 0.2


def test_track_info_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["track", "info", "seed", "--mu", "0.5", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["mu"] == 0.5
    assert 15.0 < info["limit_lap_s"] < 40.0
    assert info["min_radius_m"] > 0.5
    assert len(info["profile"]["s_m"]) == len(info["profile"]["v_mps"])
    assert main(["track", "info", "seed", "--mu", "0.9", "--json"]) == 0
    faster = json.loads(capsys.readouterr().out)
    assert faster["limit_lap_s"] < info["limit_lap_s"]


def test_auto_obstacles_leave_the_gap() -> None:
    track = load_track("seed")
    boxes = auto_obstacles(track, 6, seed=2)
    assert len(boxes) == 6
    for k, box in enumerate(boxes):
        s, lateral = track.progress(box.x, box.y)
        i = round(s / track.length * len(track.centerline)) % len(track.centerline)
        if k % 2 == 0:
            gap = track.width_right[i] + lateral - box.width / 2  # free space to the right
        else:
            gap = track.width_left[i] - lateral - box.width / 2
        assert gap >= 0.6 - 0.02
    assert auto_obstacles(track, 6, seed=2) == boxes


def test_obstacle_file_and_errors(tmp_path: Path) -> None:
    track = load_track("seed")
    good = tmp_path / "o.json"
    good.write_text(json.dumps([{"x": 1.0, "y": 2.0, "length": 0.5, "width": 0.3, "yaw": 0.1}]))
    (box,) = parse_obstacles(str(good), track)
    assert (box.x, box.y, box.yaw) == (1.0, 2.0, 0.1)
    bad = tmp_path / "b.json"
    bad.write_text(json.dumps([{"x": 1.0, "y": 2.0, "length": -1, "width": 0.3}]))
    with pytest.raises(Exception, match="positive"):
        parse_obstacles(str(bad), track)
    bad.write_text(json.dumps([{"x": 1.0, "y": 2.0, "length": 1, "width": 0.3, "z": 1}]))
    with pytest.raises(Exception, match="unknown key"):
        parse_obstacles(str(bad), track)


def test_a_blocked_track_trips_the_estop_and_without_it_is_a_crash(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    track = load_track("seed")
    s, _ = track.progress(track.start_pose().x, track.start_pose().y)
    p, _ = track.point_at(s + 4.0)
    wall = tmp_path / "block.json"
    wall.write_text(
        json.dumps([{"x": float(p[0]), "y": float(p[1]), "length": 0.3, "width": 3.0, "yaw": 0.0}])
    )
    # The car's supervisor is in the loop: its emergency stop halts the car short of the
    # wall, and the JSON says so.
    result = _headless(capsys, "--obstacles", str(wall))
    assert result["crashes"] == 0 and result["completed"] == 0 and result["ended"] == "stuck"
    trips = result["safety_trips"]
    assert isinstance(trips, dict) and trips["count"] >= 1
    assert trips["first"][0]["kind"] == "estop"
    # Without it (a configuration that turns it off), the same drive is a crash.
    off = tmp_path / "no-estop.toml"
    off.write_text("[safety]\nemergency_stop = false\n")
    result = _headless(capsys, "--obstacles", str(wall), "--config", str(off))
    assert result["crashes"] == 1 and result["completed"] == 0


def test_a_car_driving_the_wrong_way_ends_the_run() -> None:
    from carctl.config import Config
    from carctl.messages import MotorCommand
    from carctl.sim.runner import SimSession
    from carctl.sim.world import World

    class Reverse:
        def on_scan(self, world: World) -> None:
            """Needs no scan."""

        def on_tick(self, world: World, dt: float) -> MotorCommand:
            return MotorCommand(servo=0.5, erpm=-0.5 * world.config.car.speed_to_erpm_gain)

    world = World(load_track("seed"), Config())
    session = SimSession(world, Reverse(), 1, track_name="seed", driver_name="reverse")
    while not session.done:
        session.step()
    assert session.ended == "wrong way"
    assert session.result().completed == 0


def test_doctor_command_reports_what_to_fix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    with socket.socket() as s:  # a loopback port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = tmp_path / "car.toml"
    cfg.write_text(
        f'[lidar]\nhost = "127.0.0.1"\nport = {port}\n[vesc]\nport = "{tmp_path / "no-vesc"}"\n'
    )
    assert main(["doctor", "--config", str(cfg)]) == 1
    out = capsys.readouterr().out
    assert "LiDAR" in out and "VESC" in out


def test_headless_telemetry_csv_and_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = tmp_path / "run.csv"
    result = _headless(capsys, "--telemetry", str(csv))
    lines = csv.read_text().splitlines()
    header = lines[0].split(";")
    rows = [dict(zip(header, line.split(";"), strict=True)) for line in lines[1:]]
    sim_time = float(str(result["sim_time_s"]))
    assert len(rows) == pytest.approx(sim_time / 0.05, abs=2)  # one row per 50 ms
    assert rows[-1]["Lap"] == "1"
    laps = result["laps"]
    assert isinstance(laps, list)
    assert float(rows[-1]["LapTime"]) == pytest.approx(laps[0], abs=1e-3)
    assert float(rows[-1]["Distance"]) == pytest.approx(float(str(result["distance_m"])), rel=0.05)
    report = tmp_path / "report.html"
    assert main(["report", str(csv), "-o", str(report)]) == 0
    assert "<svg" in report.read_text()


def test_interactive_sim_keeps_hud_tuning_across_runs_headless_does_not(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import carctl.stack.simulated as protocol
    from carctl.sim.runner import RunResult

    seen: list[float] = []

    async def fake_run(
        world: object, config: object, store: ParamStore, *a: object, **k: object
    ) -> RunResult:
        seen.append(store.current.wall_following.max_speed)
        store.set("wall_following.max_speed", 6.5)  # what a slider on the HUD does
        return RunResult("seed", "wf5", ended="stopped")

    monkeypatch.setattr(protocol, "run_protocol", fake_run)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[paths]\ndata_dir = "{tmp_path / "data"}"\n[web]\nport = 0\n')
    assert main(["sim", "--config", str(cfg), "--laps", "1"]) == 0
    assert main(["sim", "--config", str(cfg), "--laps", "1"]) == 0
    assert seen == [ParamStore().current.wall_following.max_speed, 6.5]
    saved = json.loads((tmp_path / "data" / "sim-params.json").read_text())
    assert saved["wall_following"]["max_speed"] == 6.5
    assert not (tmp_path / "data" / "params.json").exists()  # the car's file is untouched
    # A headless run is reproducible: defaults, and it writes nothing.
    out = io.StringIO()
    monkeypatch.setattr(sys, "stdout", out)
    assert (
        main(["sim", "--config", str(cfg), "--headless", "--protocol", "--laps", "1", "--json"])
        == 0
    )
    assert seen[-1] == ParamStore().current.wall_following.max_speed
