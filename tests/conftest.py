"""Shared fixtures: the f1tenth tracks from ../shared, skipped with a reason when absent."""

from __future__ import annotations

from pathlib import Path

import pytest

from carctl.bench import shared_tracks_dir


@pytest.fixture
def f1tenth_tracks() -> Path:
    path = shared_tracks_dir()
    if path is None:
        pytest.skip("../shared/tracks/f1tenth_racetracks is not beside this checkout")
    return path
