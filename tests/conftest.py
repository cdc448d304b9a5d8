"""Shared fixtures: a private home, the f1tenth tracks (from ../shared or $CARCTL_TRACKS;
GPL-3.0, so never copied into the repo), and the strict mode of .ci/run (tests/strict.py)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings

from carctl.bench import shared_tracks_candidates, shared_tracks_dir

pytest_plugins = ["pytester", "tests.strict"]


@pytest.fixture(autouse=True, scope="session")
def _private_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Tests using the default data_dir (~/.local/share/carctl, e.g. the HUD's stored token)
    write into a temporary home, never the developer's; caches stay where they were."""
    saved = {k: os.environ.get(k) for k in ("HOME", "XDG_CACHE_HOME")}
    os.environ.setdefault("XDG_CACHE_HOME", str(Path.home() / ".cache"))
    os.environ["HOME"] = str(tmp_path_factory.mktemp("home"))
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture
def f1tenth_tracks() -> Path:
    path = shared_tracks_dir()
    if path is None:
        where = " or ".join(str(p) for p in shared_tracks_candidates())
        pytest.skip(
            f"the f1tenth tracks are not at {where}: set CARCTL_TRACKS to the folder of "
            "github.com/f1tenth/f1tenth_racetracks (GPL-3.0, not shipped with carctl)"
        )
    return path


# In CI, property tests run a fixed set of examples (no flaky red builds from a new draw)
# and no per-example deadline (a loaded machine is not a failing codec).
settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
