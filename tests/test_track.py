from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from carctl.sim import geometry as geo
from carctl.sim.track import TrackError, load_track


def _circle_csv(path: Path, radius: float, w_right: float, w_left: float, n: int = 120) -> Path:
    rows = ["# x_m, y_m, w_tr_right_m, w_tr_left_m"]
    for k in range(n):
        a = 2 * math.pi * k / n
        rows.append(f"{radius * math.cos(a)}, {radius * math.sin(a)}, {w_right}, {w_left}")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_builtin_seed_track_keeps_attribution() -> None:
    track = load_track("seed")
    assert 105 < track.length < 115
    assert "MIT" in track.license and "ar-tu-do" in track.source
    assert track.width.min() > 1.1 and track.width.max() < 1.5
    # Recentred: the driving line is in the middle of the walls.
    assert np.abs(track.width_left - track.width_right).max() < 0.1


def test_centerline_csv_walls_are_offset_by_the_widths(tmp_path: Path) -> None:
    track = load_track(_circle_csv(tmp_path / "ring_centerline.csv", 10.0, 0.8, 1.2))
    assert track.name == "ring"
    assert track.length == pytest.approx(2 * math.pi * 10.0, rel=0.01)
    # Counter-clockwise ring: left wall inside (r = 8.8), right wall outside (r = 10.8).
    assert np.hypot(*track.left_wall.T) == pytest.approx(10.0 - 1.2, abs=0.02)
    assert np.hypot(*track.right_wall.T) == pytest.approx(10.0 + 0.8, abs=0.02)


def _rounded_square_csv(path: Path, side: float, radius: float, width: float) -> Path:
    """A square with corners of ``radius``; its inner wall at ``width`` > radius folds."""
    pts: list[tuple[float, float]] = []
    h = side / 2 - radius
    corners = ((h, h, 0.0), (-h, h, math.pi / 2), (-h, -h, math.pi), (h, -h, 1.5 * math.pi))
    for k, (cx, cy, a0) in enumerate(corners):
        for a in np.linspace(a0, a0 + math.pi / 2, 8):
            pts.append((cx + radius * math.cos(a), cy + radius * math.sin(a)))
        nx, ny, _ = corners[(k + 1) % 4]
        end = (nx + radius * math.cos(a0 + math.pi / 2), ny + radius * math.sin(a0 + math.pi / 2))
        start = pts[-1]
        for f in np.linspace(0, 1, 20, endpoint=False)[1:]:
            pts.append((start[0] + f * (end[0] - start[0]), start[1] + f * (end[1] - start[1])))
    rows = [f"{x}, {y}, {width}, {width}" for x, y in pts]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_tight_curve_offset_has_no_fold(tmp_path: Path) -> None:
    # 0.5 m corners with the inner wall 1.1 m away: plain offsetting folds back there.
    track = load_track(_rounded_square_csv(tmp_path / "square.csv", 12.0, 0.5, 1.1))
    inner = track.left_wall  # counter-clockwise: the left wall is inside
    dist = geo.NearestPolyline(track.centerline).distance(inner)
    assert len(inner) >= 4
    assert (dist >= 0.97 * 1.1 - 0.02).all()  # nothing crossed the centre of curvature
    outer = track.right_wall
    assert geo.NearestPolyline(track.centerline).distance(outer).min() > 1.05


def test_shared_f1tenth_tracks_load(f1tenth_tracks: Path) -> None:
    for name, length in (("Spielberg", 343.0), ("Oschersleben", 261.0), ("Budapest", 402.0)):
        track = load_track(f1tenth_tracks / f"{name}_centerline.csv")
        assert track.length == pytest.approx(length, rel=0.01)
        assert track.width.min() > 2.1


def test_tracks_are_looked_for_beside_the_checkout_and_its_main_worktree(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from carctl.bench import shared_tracks_candidates

    monkeypatch.delenv("CARCTL_TRACKS", raising=False)
    main, worktree = tmp_path / "repo" / "main", tmp_path / "wt" / "feature"
    (main / ".git" / "worktrees" / "feature").mkdir(parents=True)
    worktree.mkdir(parents=True)
    (worktree / ".git").write_text(f"gitdir: {main / '.git' / 'worktrees' / 'feature'}\n")
    tracks = Path("shared") / "tracks" / "f1tenth_racetracks"
    assert shared_tracks_candidates(main) == [tmp_path / "repo" / tracks]
    assert shared_tracks_candidates(worktree) == [
        tmp_path / "wt" / tracks,
        tmp_path / "repo" / tracks,
    ]
    monkeypatch.setenv("CARCTL_TRACKS", str(tmp_path / "mine"))
    assert shared_tracks_candidates(worktree) == [tmp_path / "mine"]  # the variable alone


def test_start_pose_gates_and_progress() -> None:
    track = load_track("seed")
    pose = track.start_pose()
    gates = track.gates()
    assert len(gates) == 9
    s, lateral = track.progress(pose.x, pose.y)
    assert s == pytest.approx(track.length - 1.0, abs=0.1)
    assert abs(lateral) < 0.01
    # The start pose faces along the finish gate's direction.
    assert math.cos(pose.yaw - math.atan2(gates[0].direction[1], gates[0].direction[0])) > 0.99


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("a.json", "{not json", "not valid JSON"),
        ("b.json", json.dumps({"inner": [[0, 0], [1, 0]], "outer": []}), "at least 4"),
        ("c.json", json.dumps({"inner": "x", "outer": []}), r"list of \[x, y\]"),
        ("d.json", json.dumps([1, 2]), "JSON object"),
        ("e.csv", "0, 0, 1, 1\n1, x, 1, 1\n", "non-numeric"),
        ("f.csv", "0, 0, 1\n", "expected x_m"),
        ("g.csv", "0,0,1,1\n1,0,1,1\n", "at least 4"),
        ("h.txt2", "", "unknown track format"),
    ],
)
def test_bad_track_files_are_rejected_clearly(
    tmp_path: Path, name: str, content: str, message: str
) -> None:
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(TrackError, match=message) as exc:
        load_track(path)
    assert exc.value.source == str(path)


def test_missing_track_lists_builtins(tmp_path: Path) -> None:
    with pytest.raises(TrackError, match="built-in tracks: seed"):
        load_track(tmp_path / "nope.json")
