"""Parameter persistence: written in a thread (the loop keeps its period while a slow
disk fsyncs), applied only once saved, atomic and kill -9 safe, leftovers swept at start."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from carctl import params as P
from carctl.files import create_atomically, sweep_temp_files, sweep_temp_folder, write_atomically


async def test_saving_runs_off_the_loop_and_applies_once_saved(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = P.ParamStore(persist_to=tmp_path / "params.json")
    disk_free = threading.Event()  # the "SD card" finishes its fsync when this is set
    writers: list[str] = []
    real_write = write_atomically

    def slow_write(path: Path, data: str | bytes, mode: int | None = None) -> None:
        writers.append(threading.current_thread().name)
        assert disk_free.wait(10.0)
        real_write(path, data, mode)

    monkeypatch.setattr(P, "write_atomically", slow_write)
    saving = asyncio.create_task(store.update_async({"max_speed": 4.0}, source="hud"))
    ticks = 0
    while not writers or ticks < 20:  # the loop goes on turning while the disk is busy
        await asyncio.sleep(0)
        ticks += 1
    assert writers and writers[0] != threading.current_thread().name
    assert store.current.wall_following.max_speed == 9.0  # not applied before it is saved
    disk_free.set()
    assert await saving == {"wall_following.max_speed": 4.0}
    assert store.current.wall_following.max_speed == 4.0
    saved = json.loads((tmp_path / "params.json").read_text())
    assert saved == {"wall_following": {"max_speed": 4.0}}


async def test_a_change_made_while_saving_is_not_lost(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = P.ParamStore(persist_to=tmp_path / "params.json")
    entered = threading.Event()
    go_on = threading.Event()
    real_write = write_atomically
    calls = 0

    def write(path: Path, data: str | bytes, mode: int | None = None) -> None:
        nonlocal calls
        calls += 1
        if calls == 1:
            entered.set()
            assert go_on.wait(10.0)
        real_write(path, data, mode)

    monkeypatch.setattr(P, "write_atomically", write)
    saving = asyncio.create_task(store.update_async({"max_speed": 4.0}))
    await asyncio.to_thread(entered.wait, 10.0)
    store.set("pid_p", 2.0)  # the command line, say: applied and saved at once
    go_on.set()
    await saving
    assert store.current.wall_following.max_speed == 4.0
    assert store.current.wall_following.pid_p == 2.0
    saved = json.loads((tmp_path / "params.json").read_text())
    assert saved == {"wall_following": {"max_speed": 4.0, "pid_p": 2.0}}


async def test_an_unsaved_async_change_applies_nothing(tmp_path: Path) -> None:
    (tmp_path / "blocker").write_text("a file where the folder should be")
    store = P.ParamStore(persist_to=tmp_path / "blocker" / "params.json")
    with pytest.raises(OSError):
        await store.update_async({"max_speed": 3.0})
    with pytest.raises(OSError):
        await store.reset_async(["wall_following"])
    assert store.current == P.LiveParams()


def test_leftovers_of_a_killed_save_are_swept_at_start(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_text('{"wall_following": {"max_speed": 5.0}}\n')
    left = tmp_path / ".params.json.k3j2.tmp"
    left.write_text('{"wall_following": {"max_sp')  # killed mid-write
    other = tmp_path / ".other.json.x.tmp"
    other.write_text("not ours")
    store = P.ParamStore(P.read_params_file(path), persist_to=path)
    assert not left.exists() and other.exists()
    assert store.current.wall_following.max_speed == 5.0


def test_sweeps_spare_fresh_files_when_asked(tmp_path: Path) -> None:
    path = tmp_path / "hud-token"
    fresh = tmp_path / ".hud-token.abc.tmp"
    fresh.write_text("being written by another start")
    assert sweep_temp_files(path, min_age=60.0) == []
    old = tmp_path / ".hud-token.old.tmp"
    old.write_text("left by a kill")
    os.utime(old, (1.0, 1.0))
    assert sweep_temp_files(path, min_age=60.0) == [old]
    (tmp_path / ".preset.json.q.tmp").write_text("x")
    assert len(sweep_temp_folder(tmp_path)) == 2  # the fresh token temp and the preset's
    assert not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())


def test_create_atomically_never_replaces(tmp_path: Path) -> None:
    path = tmp_path / "token"
    assert create_atomically(path, "first\n") is True
    assert create_atomically(path, "second\n") is False
    assert path.read_text() == "first\n"
    assert oct(path.stat().st_mode & 0o777) == oct(0o600)
    assert [p.name for p in tmp_path.iterdir()] == ["token"]


WRITER = """
import itertools, json, sys
from pathlib import Path
from carctl.files import write_atomically
path = Path(sys.argv[1])
for i in itertools.count():
    write_atomically(path, json.dumps({"n": i, "pad": "x" * 50000}))
    if i == 3:
        print("writing", flush=True)
"""


def test_a_kill_9_mid_write_leaves_the_old_file_or_the_new(tmp_path: Path) -> None:
    """A writer saving in a loop is killed with SIGKILL: the file is always one whole
    version, and the next start sweeps the temporary file it may have left."""
    path = tmp_path / "params.json"
    for _ in range(3):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout is not None and proc.stdout.readline() == "writing\n"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        data = json.loads(path.read_text())  # whole: parses, and is all there
        assert data["n"] >= 3 and len(data["pad"]) == 50000
    sweep_temp_files(path)
    assert [p.name for p in tmp_path.iterdir()] == ["params.json"]
