"""The telemetry CSV: format, flushing, kill -9 safety, rotation and the disk-space guard."""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest

from carctl.config import Config
from carctl.report.runs import read_run
from carctl.telemetry import COLUMNS, CsvLog, TelemetryFrame, TelemetryStats
from carctl.telemetry import csvlog as csvlog_module

START = datetime(2026, 3, 11, 16, 35, 1)


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def rows(n: int) -> list[Any]:
    stats = TelemetryStats()
    return [
        stats.update(
            TelemetryFrame(time=i * 0.05, speed=0.1 * i, max_speed=4.0, steering=0.01 * i,
                           erpm=346.5 * i, drive_mode="MANUAL", safety="ok", lap=i // 50)
        )
        for i in range(n)
    ]  # fmt: skip


def data_lines(path: Path) -> list[str]:
    return path.read_text().splitlines()[1:]


def test_file_name_header_and_values(tmp_path: Path) -> None:
    clock = FakeClock()
    with CsvLog(tmp_path, "sim", START, clock=clock, min_free_bytes=0) as log:
        for row in rows(30):
            log.write(row)
    path = tmp_path / "sim-20260311-163501.csv"
    assert log.status.files == (path,)
    lines = path.read_text().splitlines()
    assert lines[0] == ";".join(COLUMNS)
    assert len(lines) == 31 and all(len(line.split(";")) == len(COLUMNS) for line in lines)
    run = read_run(path)
    assert run.column("Datapoint").tolist() == list(range(30))
    assert run.column("Speed")[-1] == pytest.approx(2.9)
    assert run.text("DriveMode")[0] == "MANUAL"
    assert not run.has("VIn")  # None is written as an empty field
    assert log.status.rows_written == 30 and log.status.problem == ""


def test_buffers_until_the_flush_interval(tmp_path: Path) -> None:
    clock = FakeClock()
    log = CsvLog(tmp_path, "run", START, clock=clock, flush_interval=0.5, min_free_bytes=0)
    path = log.status.files[0]
    for i, row in enumerate(rows(9)):
        clock.t = i * 0.05
        log.write(row)
    assert data_lines(path) == []  # still in memory: 0.4 s have passed
    clock.t = 0.5
    log.write(rows(1)[0])
    assert len(data_lines(path)) == 10
    log.close()
    log.close()


def test_second_run_in_the_same_second_gets_its_own_file(tmp_path: Path) -> None:
    a = CsvLog(tmp_path, "run", START, min_free_bytes=0)
    b = CsvLog(tmp_path, "run", START, min_free_bytes=0)
    assert a.status.path != b.status.path
    a.close()
    b.close()


def test_bad_prefix_is_a_programming_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        CsvLog(tmp_path, "../escape", START)


def test_rotation_continues_in_numbered_parts(tmp_path: Path) -> None:
    clock = FakeClock()
    log = CsvLog(tmp_path, "long", START, clock=clock, rotate_bytes=8000, min_free_bytes=0)
    for i, row in enumerate(rows(200)):
        clock.t = i * 0.05
        log.write(row)
    log.close()
    files = log.status.files
    assert len(files) >= 3
    assert files[1].name == "long-20260311-163501-part2.csv"
    assert files[2].name == "long-20260311-163501-part3.csv"
    header = ";".join(COLUMNS)
    for f in files:
        assert f.read_text().splitlines()[0] == header
        assert f.stat().st_size <= 8000
    # The report reads the parts as one run.
    run = read_run(files[0])
    assert run.column("Datapoint").tolist() == list(range(200))


def test_disk_guard_stops_writing_and_never_raises(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = FakeClock()
    free = {"bytes": 10**9}
    real = shutil.disk_usage

    def fake_usage(path: Any) -> Any:
        return real(path)._replace(free=free["bytes"])

    monkeypatch.setattr(csvlog_module.shutil, "disk_usage", fake_usage)
    log = CsvLog(tmp_path, "run", START, clock=clock, min_free_bytes=50_000_000)
    for i, row in enumerate(rows(40)):
        clock.t = i * 0.05
        if i == 20:
            free["bytes"] = 10_000_000
        log.write(row)
    log.close()
    status = log.status
    assert not status.writing
    assert "disk nearly full" in status.problem and "50 MB floor" in status.problem
    assert status.rows_written + status.rows_dropped == 40
    assert 0 < status.rows_written < 40
    assert len(data_lines(status.files[0])) == status.rows_written


def test_full_disk_at_start(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = shutil.disk_usage
    monkeypatch.setattr(csvlog_module.shutil, "disk_usage", lambda p: real(p)._replace(free=1000))
    log = CsvLog(tmp_path, "run", START, min_free_bytes=1_000_000)
    log.write(rows(1)[0])
    log.close()
    assert log.status.files == () and log.status.rows_dropped == 1
    assert "disk nearly full" in log.status.problem


def test_write_errors_are_reported_not_raised(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = FakeClock()
    log = CsvLog(tmp_path, "run", START, clock=clock, min_free_bytes=0)

    def enospc(fd: int, data: Any) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(csvlog_module.os, "write", enospc)
    clock.t = 1.0
    log.write(rows(1)[0])
    log.write(rows(1)[0])
    log.close()
    assert not log.status.writing
    assert "No space left" in log.status.problem
    assert log.status.rows_dropped == 2


def test_unwritable_data_dir_is_reported_not_raised(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    log = CsvLog(blocker / "telemetry", "run", START)
    log.write(rows(1)[0])
    log.close()
    assert not log.status.writing and log.status.problem.startswith("cannot write")


CHILD = textwrap.dedent(
    """
    import sys
    from datetime import datetime
    from pathlib import Path
    from carctl.telemetry import CsvLog, TelemetryFrame, TelemetryStats

    stats = TelemetryStats()
    log = CsvLog(Path(sys.argv[1]), "killed", datetime(2026, 1, 1), flush_interval=0.02,
                 min_free_bytes=0)
    print(log.status.path, flush=True)
    i = 0
    while True:
        log.write(stats.update(TelemetryFrame(time=i * 0.05, speed=1.0 + i % 7,
                                              max_speed=9.0, steering=0.1, erpm=1.0,
                                              drive_mode="AUTONOMOUS; x")))
        i += 1
        if i % 50 == 0:  # tell the test how far the file has got
            print(log.status.path.stat().st_size, flush=True)
    """
)


def test_kill_9_leaves_a_parseable_file(tmp_path: Path) -> None:
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        path = Path(child.stdout.readline().strip())
        for line in child.stdout:  # until the child has written 300 KB, then kill it
            if int(line) >= 300_000:
                break
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    assert child.returncode == -signal.SIGKILL
    text = path.read_text()
    # The file ends on a complete line, or - when the kill landed inside a flush of several
    # pages, which the kernel stops between pages - on the start of one, which the reader
    # drops: never on a line with a wrong cell in it.
    complete, torn = text[: text.rfind("\n") + 1], text[text.rfind("\n") + 1 :]
    assert len(torn.split(";")) <= len(COLUMNS)
    lines = complete.splitlines()
    assert len(lines) > 100
    assert all(len(line.split(";")) == len(COLUMNS) for line in lines)
    run = read_run(path)
    assert len(run) == len(lines) - 1
    assert run.column("Datapoint").tolist() == list(range(len(run)))
    assert run.text("DriveMode")[0] == "AUTONOMOUS, x"


def test_a_line_cut_short_by_a_kill_is_dropped_by_the_reader(tmp_path: Path) -> None:
    # What a kill inside a flush of several pages leaves: the start of a line, no newline.
    with CsvLog(tmp_path, "cut", START, clock=FakeClock(), min_free_bytes=0) as log:
        for row in rows(10):
            log.write(row)
    assert log.status.path is not None
    data = log.status.path.read_bytes()
    last = data.rstrip(b"\n").rfind(b"\n") + 1
    log.status.path.write_bytes(data[: last + 20])
    run = read_run(log.status.path)
    assert run.column("Datapoint").tolist() == list(range(9))


def test_config_section_feeds_the_writer(tmp_path: Path) -> None:
    cfg = Config.model_validate(
        {"paths": {"data_dir": str(tmp_path)}, "telemetry": {"prefix": "car", "length": 7}}
    )
    assert cfg.telemetry.resolved_dir(cfg.paths) == tmp_path / "telemetry"
    log = CsvLog.for_config(cfg, START, clock=FakeClock())
    log.close()
    assert log.status.path == tmp_path / "telemetry" / "car-20260311-163501.csv"
    stats = TelemetryStats.for_config(cfg)
    row = stats.update(TelemetryFrame(time=0.0, speed=1.0, max_speed=2.0, steering=0.0, erpm=0))
    assert (row.average_time, row.average_smooth) == (7, 10)
    assert row.rpm == cfg.car.speed_to_erpm_gain
    explicit = CsvLog.for_config(cfg, START, path=tmp_path / "given.csv")
    explicit.close()
    assert explicit.status.path == tmp_path / "given.csv"


def test_to_file_replaces_the_file_and_its_old_parts(tmp_path: Path) -> None:
    target = tmp_path / "run.csv"
    clock = FakeClock()
    first = CsvLog.to_file(target, clock=clock, rotate_bytes=5000, min_free_bytes=0)
    for i, row in enumerate(rows(100)):
        clock.t = i * 0.05
        first.write(row)
    first.close()
    assert len(first.status.files) > 2
    unrelated = tmp_path / "run-partial.csv"
    unrelated.write_text("keep me")
    second = CsvLog.to_file(target, clock=clock, min_free_bytes=0)
    for row in rows(5):
        second.write(row)
    second.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run-partial.csv", "run.csv"]
    assert len(read_run(target)) == 5


def test_a_renamed_runs_parts_follow_its_name(tmp_path: Path) -> None:
    CsvLog(tmp_path, "run", START, min_free_bytes=0).close()
    clock = FakeClock()
    log = CsvLog(tmp_path, "run", START, clock=clock, rotate_bytes=5000, min_free_bytes=0)
    for i, row in enumerate(rows(60)):
        clock.t = i * 0.05
        log.write(row)
    log.close()
    names = [p.name for p in log.status.files]
    assert names[:2] == ["run-20260311-163501_2.csv", "run-20260311-163501_2-part2.csv"]
    assert len(read_run(log.status.files[0])) == 60
