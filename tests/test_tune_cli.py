"""``carctl tune`` end to end on tiny studies: a real Dask LocalCluster of 2 worker
processes on 127.0.0.1, the study in SQLite, resume, validation, the parameter file (loads
with --params and as a HUD preset) and the offline report."""

from __future__ import annotations

import json
from pathlib import Path

import optuna
import pytest

from carctl.cli import build_parser, main
from carctl.cli.tune import _validation_runs, build_spec, slick_mus
from carctl.config import Config
from carctl.params import LiveParams, read_params_file
from tests.tune_track import write_oval

TINY = [
    "tune",
    "--params-only",
    "max_speed,brake_safety_margin",
    "--range",
    "max_speed=8:10",
    "--seeds",
    "1",
    "--laps",
    "1",
    "--workers",
    "2",
    "--validate-seeds",
    "1",
    "--validate-laps",
    "1",
    "--validate-top",
    "1",
]


@pytest.fixture
def oval(tmp_path: Path) -> str:
    return str(write_oval(tmp_path / "oval.json"))


def _trials(db: Path, study: str) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name=study, storage=f"sqlite:///{db}").get_trials()


@pytest.mark.timeout(900)
def test_a_tiny_study_on_two_local_workers_resumes_validates_and_writes(
    tmp_path: Path, oval: str, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "study.db"
    config = tmp_path / "config.toml"
    config.write_text(f'[paths]\ndata_dir = "{tmp_path / "data"}"\n')
    out = tmp_path / "tuned.json"
    report = tmp_path / "report.html"
    common = [
        *TINY,
        "--tracks",
        oval,
        "--config",
        str(config),
        "--storage",
        f"sqlite:///{db}",
        "--study",
        "t",
    ]
    common += ["--out", str(out), "--report", str(report), "--preset", "tuned"]
    assert main([*common, "--trials", "2"]) == 0
    first = _trials(db, "t")
    assert len(first) == 2 and first[0].user_attrs.get("defaults") is True
    assert first[0].params == {
        "wall_following.max_speed": 9.0,
        "wall_following.brake_safety_margin": 0.45,
    }
    err = capsys.readouterr().err
    assert "workers: 2 (local, 127.0.0.1)" in err and "2/2 trials" in err

    # A second run without --resume refuses to mix into the study; with it, it continues.
    assert main([*common, "--trials", "3"]) == 2
    assert "--resume continues it" in capsys.readouterr().err
    assert main([*common, "--trials", "3", "--resume"]) == 0
    again = _trials(db, "t")
    assert len(again) == 3 and [t.number for t in again[:2]] == [t.number for t in first]
    assert again[:2][0].params == first[0].params

    # Resuming with other settings is refused with the reason.
    assert main([*common, "--trials", "3", "--resume", "--laps", "2"]) == 2
    assert "another runs" in capsys.readouterr().err

    # The written set loads as a parameter file and is the HUD's preset format.
    values = read_params_file(out, LiveParams())
    assert 8.0 <= values.wall_following.max_speed <= 10.0
    preset = tmp_path / "data" / "presets" / "tuned.json"
    assert preset.read_text() == out.read_text()
    assert (
        main(["sim", "--headless", "--laps", "1", "--track", oval, "--params", str(out), "--json"])
        == 0
    )
    assert json.loads(capsys.readouterr().out)["crashes"] == 0

    html = report.read_text()
    for part in ('id="history"', "Validation on seeds", "carctl tune", "defaults (trial 0)"):
        assert part in html
    assert "<script" not in html and "http://" not in html.replace("http://www.w3.org/2000/svg", "")


@pytest.mark.timeout(900)
def test_validation_never_writes_a_set_that_crashes(
    tmp_path: Path, oval: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tuned.json"
    # No steering at all: every candidate, the defaults included, meets the first bend.
    argv = [
        *TINY,
        "--tracks",
        oval,
        "--set",
        "max_steering_angle=0",
        "--trials",
        "2",
        "--out",
        str(out),
    ]
    argv += ["--storage", f"sqlite:///{tmp_path / 's.db'}", "--report", str(tmp_path / "r.html")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "no candidate passed the validation: nothing written" in err
    assert not out.exists()
    assert "nothing (no candidate passed)" in (tmp_path / "r.html").read_text()


def test_validation_adds_a_slicker_floor_first_and_can_be_turned_off() -> None:
    assert slick_mus([0.8, 0.9], 0.05) == [0.76, 0.855, 0.8, 0.9]
    assert slick_mus([0.9], 0.0) == [0.9]
    # A slick floor that is also a searched one is driven once.
    assert slick_mus([0.855, 0.9], 0.05) == [0.812, 0.855, 0.9]


def test_validation_drives_every_track_and_seed_on_the_slick_floor_too(oval: str) -> None:
    args = build_parser().parse_args(
        [*TINY, "--tracks", oval, "--mu", "0.9", "--validate-seeds", "2", "--validate-laps", "3"]
    )
    spec = build_spec(args, Config())
    runs = _validation_runs(spec, args)
    assert [(r.mu, r.seed, r.laps) for r in runs] == [
        (0.855, 101, 3),
        (0.855, 102, 3),
        (0.9, 101, 3),
        (0.9, 102, 3),
    ]


@pytest.mark.parametrize("value", ["-0.1", "0.5"])
def test_a_bad_slick_fraction_is_refused(
    value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "s.db"
    assert main(["tune", "--validate-slick", value, "--storage", f"sqlite:///{db}"]) == 2
    assert "--validate-slick" in capsys.readouterr().err and not db.exists()


def test_ctrl_c_in_the_validation_writes_nothing_and_says_how_to_go_on(
    tmp_path: Path, oval: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from contextlib import nullcontext

    from carctl.tune import cluster, search

    def stop(*_: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(cluster, "connect", lambda *_: nullcontext(None))
    monkeypatch.setattr(cluster, "slots", lambda _: 2)
    monkeypatch.setattr(search, "optimise", lambda *_: search.SearchResult())
    monkeypatch.setattr(search, "validate", stop)
    out = tmp_path / "tuned.json"
    argv = [*TINY, "--tracks", oval, "--trials", "1", "--out", str(out)]
    assert main([*argv, "--storage", f"sqlite:///{tmp_path / 's.db'}"]) == 130
    assert "validation stopped: nothing written" in capsys.readouterr().err
    assert not out.exists()
