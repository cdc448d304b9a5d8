"""HTML reports: the seed's .dat logs and carctl's CSV, every plot and summary figure present."""

from __future__ import annotations

import math
from datetime import datetime
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from carctl.cli.report import cmd_report
from carctl.report import generate_report, read_run, summarize
from carctl.report.svg import downsample, nice_ticks
from carctl.telemetry import CsvLog, TelemetryFrame, TelemetryStats

# The seed's real-car logs, shipped with their licence (tests/data/telemetry/README.md).
SAMPLES = Path(__file__).parent / "data" / "telemetry"
RUN_PLOTS = ("speed-t", "speed-d", "limit-t", "limit-d", "accel-t", "accel-d", "steering-t")
COMPARISON_PLOTS = ("cmp-speed-t", "cmp-speed-d", "cmp-accel-t", "cmp-accel-d")


class Page(HTMLParser):
    """Collects svg ids, external references and the text of classed table cells."""

    def __init__(self) -> None:
        super().__init__()
        self.svgs: dict[str, int] = {}
        self.external: list[str] = []
        self.cells: dict[str, list[str]] = {}
        self._cell: str | None = None
        self._svg: str | None = None
        self.open_tags: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag in ("script", "link", "img", "iframe") or any(
            (v or "").startswith(("http:", "https:", "//")) for k, v in attrs if k != "xmlns"
        ):
            self.external.append(tag)
        if tag == "svg":
            self._svg = a.get("id") or ""
            self.svgs[self._svg] = 0
        if tag == "path" and self._svg is not None:
            self.svgs[self._svg] += (a.get("d") or "").count("L")
        if tag == "td" and a.get("class"):
            self._cell = a["class"]
        if tag not in ("path", "line", "rect", "meta", "br"):
            self.open_tags.append(tag)

    def handle_endtag(self, tag: str) -> None:
        if tag == "svg":
            self._svg = None
        if tag == "td":
            self._cell = None
        if tag in self.open_tags:
            while self.open_tags.pop() != tag:
                pass

    def handle_data(self, data: str) -> None:
        if self._cell:
            self.cells.setdefault(self._cell, []).append(data)


def parse(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    page.close()
    return page


@pytest.fixture
def samples() -> list[Path]:
    names = ("latex-data-WF2-500-real.dat", "latex-data-WF5-500-real.dat")
    return [SAMPLES / name for name in names]


def synthetic_run(directory: Path, prefix: str = "sim", *, rotate_bytes: int = 10**9) -> Path:
    """60 s at 20 Hz: laps of 20 s (2 completed), v = 2 ± 1 m/s, a steering sine, a circle."""
    stats = TelemetryStats()
    t = 0.0
    log = CsvLog(directory, prefix, datetime(2026, 5, 1, 9, 0, 0), clock=lambda: t,
                 rotate_bytes=rotate_bytes, min_free_bytes=0)  # fmt: skip
    for i in range(1200):
        t = i * 0.05
        lap = int(t // 20.0)
        v = 2.0 + math.sin(2 * math.pi * t / 10.0)
        log.write(
            stats.update(
                TelemetryFrame(
                    time=t, speed=v, max_speed=v + 0.5, steering=0.2 * math.sin(t),
                    erpm=v * 3465, drive_mode="AUTONOMOUS", safety="ok", v_in=12.0,
                    speed_measured=0.95 * v, lap=lap, lap_time=20.0 - 0.1 * lap if lap else None,
                    sim_x=math.cos(t / 20 * 2 * math.pi), sim_y=math.sin(t / 20 * 2 * math.pi),
                    sim_heading=0.0, sim_speed=v,
                )
            )
        )  # fmt: skip
    log.close()
    return log.status.files[0]


def test_report_of_the_seeds_logs(samples: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "report.html"
    generate_report(samples, out)
    page = parse(out)
    assert page.external == []
    assert page.open_tags == []
    for i in range(len(samples)):
        for kind in RUN_PLOTS:
            assert page.svgs[f"run{i + 1}-{kind}"] > 10, kind
    for pid in COMPARISON_PLOTS:
        assert page.svgs[pid] > 10
    # The figures the seed's README quotes for its 500-row real excerpts.
    wf5 = [p.name for p in samples].index("latex-data-WF5-500-real.dat")
    assert page.cells["v_max"][wf5] == "6.21"
    assert page.cells["v_avg"][wf5] == "3.53"
    assert page.cells["distance"][wf5] == "97.9"
    # Comparison table: one more v_max cell per run.
    assert len(page.cells["v_max"]) == 2 * len(samples)


def test_report_of_a_carctl_csv(tmp_path: Path) -> None:
    run = synthetic_run(tmp_path)
    out = tmp_path / "one.html"
    assert cmd_report([run], out) == 0
    page = parse(out)
    assert page.external == []
    for kind in (*RUN_PLOTS, "path"):
        assert page.svgs[f"run1-{kind}"] > 10, kind
    assert not any(pid.startswith("cmp-") for pid in page.svgs)  # one run: no comparison
    assert page.cells["v_max"] == ["3.00"]
    assert page.cells["v_avg"] == ["2.00"]
    assert page.cells["v_max_measured"] == ["2.85"]
    assert page.cells["laps"] == ["2"]
    assert page.cells["lap_times"] == ["0:19.90, 0:19.80"]
    assert page.cells["best_lap"] == ["0:19.80"]
    assert page.cells["distance"] == ["119.9"]  # 0.05 s × (Σ v − v₀) = 0.05 × (2400 − 2)


def test_mixed_formats_compare(samples: list[Path], tmp_path: Path) -> None:
    runs = [synthetic_run(tmp_path), samples[0]]
    out = tmp_path / "mixed.html"
    generate_report(runs, out)
    page = parse(out)
    for pid in COMPARISON_PLOTS:
        assert page.svgs[pid] > 10
    assert page.svgs["run2-speed-t"] > 10


def test_rotated_run_is_read_whole(tmp_path: Path) -> None:
    first = synthetic_run(tmp_path, rotate_bytes=60_000)
    run = read_run(first)
    assert len(run.paths) > 2
    assert len(run) == 1200
    assert summarize(run).laps == (19.9, 19.8)


def test_a_cut_last_line_is_skipped(tmp_path: Path) -> None:
    path = synthetic_run(tmp_path)
    with path.open("a") as f:
        f.write("1200;100;10;60.00;0.05;2.1")  # what a kill in mid-write could leave
    assert len(read_run(path)) == 1200


def test_cmd_report_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cmd_report([tmp_path / "missing.csv"], tmp_path / "r.html") == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.csv"
    junk.write_text("a;b\n1;2\n")
    assert cmd_report([junk], tmp_path / "r.html") == 2
    assert "not a telemetry log" in capsys.readouterr().err
    assert cmd_report([], tmp_path / "r.html") == 2
    assert not (tmp_path / "r.html").exists()


def test_downsampling_keeps_extremes_and_bounds_points() -> None:
    x = np.arange(36_000) * 0.05
    y = np.sin(x)
    y[12_345] = 40.0  # a one-sample spike must survive
    y[20_000:22_000] = math.nan  # a gap (a stretch without data) must stay a gap
    xs, ys = downsample(x, y, 800)
    assert xs.size <= 4 * 800
    assert np.nanmax(ys) == 40.0 and np.nanmin(ys) == pytest.approx(np.nanmin(y))
    assert np.all(np.diff(xs) >= 0)
    assert np.isnan(ys).any()
    assert not np.isnan(ys[(xs > 1100) & (xs < 1200)]).any()
    short_x, _ = downsample(x[:100], y[:100], 800)
    assert short_x.size == 100


def test_nice_ticks() -> None:
    assert nice_ticks(0.0, 10.0, 6) == [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
    ticks = nice_ticks(-5.3, 5.2, 6)
    assert ticks[0] >= -5.3 and ticks[-1] <= 5.2 and 0.0 in ticks


def test_a_run_without_rows_still_reports(tmp_path: Path) -> None:
    """A run stopped at once (or by a full disk) has only its header; the report still opens."""
    empty = CsvLog(tmp_path, "empty", datetime(2026, 1, 1), min_free_bytes=0)
    empty.close()
    out = tmp_path / "empty.html"
    generate_report([synthetic_run(tmp_path), empty.status.files[0]], out)
    page = parse(out)
    assert page.cells["samples"][1] == "0" and page.cells["v_max"][1] == "–"
    assert "run2-speed-t" in page.svgs and "cmp-speed-t" in page.svgs
