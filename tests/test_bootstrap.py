"""tools/bootstrap_venv.py (the Makefile's first step): what it cannot install itself stops
it at once with the apt-get line; a machine without ensurepip still gets pip."""

from __future__ import annotations

import importlib.util
import platform
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path
from types import ModuleType

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "tools" / "bootstrap_venv.py"


@pytest.fixture
def boot() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bootstrap_venv", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_an_old_python_is_refused_with_what_to_run(
    boot: ModuleType, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr(sys, "version_info", (3, 10, 12, "final", 0))
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(boot.Unmet) as err:
        boot.check_python()
    assert "needs Python >= 3.11" in str(err.value) and "is 3.10.12" in str(err.value)
    assert "sudo apt-get install python3.11" in str(err.value)
    assert "make PYTHON=python3.11" in str(err.value)
    monkeypatch.setattr(shutil, "which", lambda name: f"/usr/bin/{name}")
    with pytest.raises(boot.Unmet, match=r"run: make PYTHON=python3\.13"):
        boot.check_python()  # a newer one on PATH is named


def test_off_x86_64_a_compiler_and_the_headers_are_asked_for(
    boot: ModuleType, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    monkeypatch.setattr(shutil, "which", lambda name: None)
    monkeypatch.setattr(sysconfig, "get_paths", lambda: {"include": str(tmp_path)})
    with pytest.raises(boot.Unmet) as err:
        boot.check_compiler()
    v = f"{sys.version_info[0]}.{sys.version_info[1]}"
    assert str(err.value).endswith(f"sudo apt-get install gcc python{v}-dev")
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    boot.check_compiler()  # evdev-binary is prebuilt there: nothing needed


def test_failures_come_before_anything_is_made(tmp_path: Path) -> None:
    """A too-old Python stops with exit 1 before it creates or downloads anything (which
    is what keeps the failure within the first second)."""
    shim = tmp_path / "sitecustomize.py"
    shim.write_text("import sys\nsys.version_info = (3, 9, 0, 'final', 0)\n")
    done = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "venv")],
        capture_output=True, text=True, env={"PYTHONPATH": str(tmp_path), "PATH": ""},
    )  # fmt: skip
    assert done.returncode == 1 and "needs Python >= 3.11" in done.stderr
    assert not (tmp_path / "venv").exists()
