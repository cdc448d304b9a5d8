"""Recording and replay: the runtime's steps into MCAP and back through the pipeline.

The round trip runs the real-time simulator through the real protocols (fake Hokuyo on
127.0.0.1, fake VESC on a pty) with carctl's runtime, changes a parameter mid-run, and
replays the file: unchanged parameters must give exactly the recorded requests.
"""

from __future__ import annotations

import asyncio
import io
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from carctl.cli import main
from carctl.config import Config
from carctl.hw.gamepad import GamepadState
from carctl.messages import DriveRequest, Scan
from carctl.params import ParamStore
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.step import StepOutcome
from carctl.record import McapRecorder, ParamEvent, RecordingError, read_recording, schemas
from carctl.record.recorder import RunRecorder
from carctl.record.replay import replay
from carctl.runtime.loops import ControlStatus, Runtime
from carctl.sim.devices import SimulatedCar
from carctl.sim.runner import Referee
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.simulated import RealTimeOptions, run_protocol
from tests.ticks import ControlTicks

CFG = Config()


async def _record_protocol_run(path: Path, ticks: int = 300) -> None:
    """Drive the simulated car in real time, recording, for ``ticks`` control ticks (3 s);
    max_speed changes half-way."""
    world = World(load_track("seed"), CFG, seed=0)
    referee = Referee(world, 5, track_name="seed", driver_name="wf5")
    stop = asyncio.Event()
    store = ParamStore()
    tasks: list[asyncio.Task[None]] = []

    async def script(control: ControlTicks) -> None:
        await control.wait(ticks // 2)
        store.set("max_speed", 4.0, "test")
        await control.wait(ticks // 2)
        stop.set()

    def ready(car: SimulatedCar, runtime: Runtime | None) -> None:
        assert runtime is not None
        tasks.append(asyncio.get_running_loop().create_task(script(ControlTicks(runtime))))

    await run_protocol(
        world,
        CFG,
        store,
        referee,
        RealTimeOptions(autodrive=True, out=io.StringIO(), on_ready=ready, stop=stop, record=path),
    )


@pytest.fixture(scope="module")
def protocol_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "protocol.mcap"
    asyncio.run(_record_protocol_run(path))
    return path


@pytest.mark.realtime
def test_protocol_recording_replays_exactly(protocol_recording: Path) -> None:
    rec = read_recording(protocol_recording)
    assert rec.complete and rec.problem == ""
    steps = rec.steps
    assert len(steps) > 40  # 40 Hz for 3 s, minus the start
    assert all(s.output is not None for s in steps)
    moving = [s for s in steps if s.output and s.output.estimate.speed > 0.5]
    assert moving, "the car never drove"
    changes = [e for e in rec.events if isinstance(e, ParamEvent) and e.kind == "change"]
    assert changes and changes[0].values == {"wall_following.max_speed": 4.0}
    assert rec.counts.get(schemas.VESC, 0) > 10 and rec.counts.get(schemas.CONTROL, 0) >= 1
    assert {m for _, m in ((t, d["mode"]) for t, d in rec.control)} >= {"AUTONOMOUS"}

    report = replay(rec, CFG.car)
    assert report.compared == len(steps)
    assert report.differing == 0 and report.identical
    assert report.steering.max_abs == 0.0 and report.speed.max_abs == 0.0


@pytest.mark.realtime
def test_changed_parameter_shows_deltas(protocol_recording: Path) -> None:
    rec = read_recording(protocol_recording)
    report = replay(rec, CFG.car, {"max_speed": 1.0})
    assert report.differing > 0
    assert report.speed.max_abs > 0.5
    assert report.first_divergence_s is not None and report.first_divergence_s >= 0.0
    assert report.skipped_changes == 1  # the recorded change to max_speed stays overridden
    assert any(w.differing for w in report.windows)
    data = report.to_json()
    assert data["identical"] is False and data["speed"]["max_abs"] == report.speed.max_abs


@pytest.mark.realtime
def test_recording_opens_with_the_mcap_reader_as_foxglove_laserscan(
    protocol_recording: Path,
) -> None:
    with protocol_recording.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        schemas_by_name = {s.name: s for s in summary.schemas.values()}
        laser = schemas_by_name["foxglove.LaserScan"]
        assert laser.encoding == "jsonschema"
        props = json.loads(laser.data)["properties"]
        assert {"timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges"} <= set(props)
        topic = next(c for c in summary.channels.values() if c.topic == schemas.SCAN)
        assert topic.message_encoding == "json"
        schema, channel, message = next(reader.iter_messages(topics=[schemas.SCAN]))
        assert schema is not None and schema.name == "foxglove.LaserScan"
        assert channel.topic == schemas.SCAN
        scan = json.loads(message.data)
        assert len(scan["ranges"]) == 1081
        assert all(isinstance(r, float | int) for r in scan["ranges"])  # strict JSON numbers
        assert scan["timestamp"]["sec"] * 10**9 + scan["timestamp"]["nsec"] == message.log_time


@pytest.mark.realtime
def test_truncated_recording_reads_partially_and_replays(
    protocol_recording: Path, tmp_path: Path
) -> None:
    data = protocol_recording.read_bytes()
    full = len(read_recording(protocol_recording).steps)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rec = read_recording(cut)
    assert not rec.complete and rec.problem
    assert 0 < len(rec.steps) < full
    report = replay(rec, CFG.car)
    assert report.identical and not report.complete
    assert any("cut short" in n or "not closed" in n for n in report.notes)


def test_unreadable_files_are_clear_errors(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not a recording at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(garbage)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError):
        read_recording(empty)
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "missing.mcap")


def _scan(stamp: float) -> Scan:
    ranges = np.linspace(0.5, 9.5, 1081)
    ranges[3] = np.inf
    ranges[7] = np.nan
    return Scan(ranges, -2.356194490192345, 0.004363323129985824, stamp, sensor_stamp=stamp)


def test_recording_left_open_is_read_up_to_its_last_flush(tmp_path: Path) -> None:
    """What a crash leaves: flushed chunks, no summary. Reading it must not need a close."""
    path = tmp_path / "open.mcap"
    rec = McapRecorder(path, flush_interval=0.05, poll=0.01)
    flushed, flush = threading.Event(), rec._flush

    def flush_and_tell(writer: Any) -> None:
        flush(writer)
        if rec.stats.written == 11:
            flushed.set()

    rec._flush = flush_and_tell  # type: ignore[method-assign]
    try:
        rec.put(schemas.PARAMS, 0.0, schemas.encode_params("snapshot", {}), droppable=False)
        for i in range(5):
            scan = _scan(0.025 * i)
            out = schemas.encode_driver(
                i + 1, "wf5", VehicleEstimate(1.0, 0.0), DriveRequest(2.0, 0.1, 0.0), ""
            )
            rec.put_many(
                ((schemas.SCAN, schemas.encode_scan(scan, i + 1)), (schemas.DRIVER, out)),
                scan.stamp,
            )
        assert flushed.wait(5.0), rec.stats  # the writer thread flushed all 11 messages
        got = read_recording(path)
        assert len(got.steps) == 5
        assert not got.complete and "not closed cleanly" in got.problem
        step = got.steps[0]
        assert np.isinf(step.scan.ranges[3]) and np.isnan(step.scan.ranges[7])
        assert np.array_equal(step.scan.ranges[8:], _scan(0.0).ranges[8:])
        assert step.scan.angle_increment == _scan(0.0).angle_increment
    finally:
        rec.close()
    assert read_recording(path).complete


def test_full_queue_drops_and_counts_but_keeps_parameters(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    rec = McapRecorder(path, max_queue=16, poll=30.0)  # the thread sleeps: the queue fills
    payload = schemas.dumps({"x": 1})
    accepted = [rec.put(schemas.VESC, 0.001 * i, payload) for i in range(50)]
    assert sum(accepted) == 16 and rec.stats.dropped == 34
    assert rec.stats.dropped_by_topic == {schemas.VESC: 34}
    assert rec.put(schemas.PARAMS, 1.0, schemas.encode_params("change", {}), droppable=False)
    stats = rec.close()
    assert stats.written == 17 and stats.problem == ""
    got = read_recording(path)
    assert got.complete and got.dropped == 34
    assert got.counts == {schemas.VESC: 16, schemas.PARAMS: 1}


def test_lossless_recorder_waits_for_the_writer_instead_of_dropping(tmp_path: Path) -> None:
    path = tmp_path / "lossless.mcap"
    rec = McapRecorder(path, max_queue=16, poll=30.0, lossless=True)  # woken by a full queue
    payload = schemas.dumps({"x": 1})
    assert all(rec.put(schemas.VESC, 0.001 * i, payload) for i in range(50))
    stats = rec.close()
    assert stats.dropped == 0 and stats.written == 50
    assert read_recording(path).counts == {schemas.VESC: 50}


def test_lossless_recorder_does_not_wait_for_a_failed_writer(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    rec = McapRecorder(blocker / "x.mcap", max_queue=16, poll=0.01, lossless=True)
    assert rec.join(5.0)  # the thread gave up: its folder is a file
    payload = schemas.dumps({"x": 1})
    accepted = [rec.put(schemas.VESC, 0.001 * i, payload) for i in range(40)]
    assert not any(accepted) and "Error" in rec.stats.problem


def _status(t: float) -> ControlStatus:
    return ControlStatus("LOCKED", "ready", 0.0, 0.0, True, True, t)


def _pad(t: float, *buttons: str) -> GamepadState:
    return GamepadState(True, t, name="pad", buttons=frozenset(buttons))


def test_gamepad_button_toggles_recording(tmp_path: Path) -> None:
    config = Config.model_validate({"paths": {"data_dir": str(tmp_path)}})
    assert config.gamepad.record_button == "view"
    now = [0.0]
    recorder = RunRecorder(config, ParamStore(), lambda: now[0])
    presses = [True, False, True, True, False, True, False]  # held at start: no toggle
    states = []
    for i, held in enumerate(presses):
        now[0] = 0.01 * i
        recorder.on_tick(_pad(now[0], "view") if held else _pad(now[0]), None, _status(now[0]))
        if recorder.recording:
            est = VehicleEstimate(0.0)
            outcome = StepOutcome("wf5", DriveRequest(1.0, 0.0, now[0]))
            recorder.on_step(i, _scan(now[0]), est, outcome)
        states.append(recorder.recording)
    assert states == [False, False, True, True, True, False, False]
    recorder.close()
    files = sorted((tmp_path / "recordings").glob("run-*.mcap"))
    assert len(files) == 1
    got = read_recording(files[0])
    assert got.complete and len(got.steps) == 3
    assert got.counts[schemas.GAMEPAD] == 3 and got.snapshot is not None


def test_record_button_must_not_be_a_dead_man() -> None:
    from carctl.config import parse_config
    from carctl.errors import ConfigError

    with pytest.raises(ConfigError, match="dead-man"):
        parse_config({"gamepad": {"record_button": "rb"}})


def test_cli_fast_mode_record_and_replay(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    flush = McapRecorder._flush

    def stalled(self: McapRecorder, writer: Any) -> None:  # a busy disk: the writer lags
        time.sleep(0.3)
        flush(self, writer)

    monkeypatch.setattr(McapRecorder, "_flush", stalled)  # dropped 1,768 messages before
    path = tmp_path / "fast.mcap"
    args = ["sim", "--headless", "--laps", "1", "--record", str(path), "--json"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(["replay", str(path), "--json"]) == 0
    same = json.loads(capsys.readouterr().out)
    assert same["identical"] is True and same["compared"] > 500, same["notes"]
    assert main(["replay", str(path), "--json", "--driver", "wf2"]) == 0
    other = json.loads(capsys.readouterr().out)
    assert other["identical"] is False and other["drivers"] == ["wf2"]
    assert other["steering"]["max_abs"] > 0.0
    assert main(["replay", str(path)]) == 0
    assert "identical" in capsys.readouterr().out
    bad = tmp_path / "bad.mcap"
    bad.write_text("nope")
    assert main(["replay", str(bad)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert main(["replay", str(path), "--set", "no_such_param=1"]) == 2
    assert main(["sim", "--headless", "--laps", "1", "--record", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def _short_recording(path: Path, scans: int = 20) -> None:
    """A 0.5 s recording made the runtime's way: the stepper on simulated scans."""
    from carctl.pipeline.step import ScanStepper

    world = World(load_track("seed"), CFG, seed=3)
    store = ParamStore()
    now = [0.0]
    recorder = RunRecorder(CFG, store, lambda: now[0])
    recorder.start(path)
    stepper = ScanStepper(CFG.car, "wf5")
    est = VehicleEstimate(0.0)
    for i in range(scans):
        now[0] = world.time
        scan = world.scan()
        outcome = stepper.step(scan, store.current, est)
        recorder.on_step(i + 1, scan, est, outcome)
        if outcome.request is not None:
            est = VehicleEstimate(outcome.request.speed * 0.5, outcome.request.steering)
        world.advance(0.025)
    recorder.close()


@pytest.mark.realtime
def test_realtime_replay_with_hud(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "short.mcap"
    _short_recording(path)
    config = tmp_path / "hud.toml"
    config.write_text(f'[web]\nport = 0\n[paths]\ndata_dir = "{tmp_path}"\n')
    t0 = time.monotonic()
    assert main(["replay", str(path), "--hud", "--config", str(config), "--json"]) == 0
    took = time.monotonic() - t0
    captured = capsys.readouterr()
    assert "HUD: http://127.0.0.1:" in captured.err
    result = json.loads(captured.out)
    assert result["identical"] is True and result["compared"] == 20
    assert took >= 0.4  # paced to the recorded 19 scan periods (0.475 s)
    assert main(["replay", str(path), "--realtime", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["identical"] is True


@pytest.mark.parametrize("quantised", [True, False])
def test_scan_encoding_reads_back_bit_for_bit(quantised: bool) -> None:
    rng = np.random.default_rng(5)
    ranges = rng.uniform(0.02, 30.0, 1081)
    if quantised:  # as the Hokuyo client makes them: whole millimetres / 1000
        ranges = np.rint(ranges * 1000.0) / 1000.0
    ranges[[0, 500]] = np.inf
    ranges[9] = np.nan
    scan = Scan(ranges, -2.356194490192345, 0.004363323129985824, 12.5, 0.02, 30.0, 1.25)
    data = json.loads(schemas.encode_scan(scan, 7))  # strict JSON: no Infinity/NaN tokens
    step, back = schemas.decode_scan(data)
    assert step == 7 and back.stamp == 12.5 and back.sensor_stamp == 1.25
    assert np.array_equal(back.ranges, ranges, equal_nan=True)
    assert back.angle_min == scan.angle_min and back.angle_increment == scan.angle_increment
    assert data["ranges"][0] == 0.0 and data["carctl"]["inf"] == [0, 500]
