"""The ``carctl replay`` command: options, the optional HUD, and the printed report."""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

from carctl.cli.common import Command, add_config, add_params, overrides
from carctl.config import Config, load_config
from carctl.errors import UsageError
from carctl.messages import DriveRequest
from carctl.record.reader import Step, read_recording
from carctl.record.replay import (
    Replayer,
    ReplayReport,
    car_of,
    print_report,
    replay_paced,
    run_through,
)
from carctl.safety.status import DriveMode


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="the recording (.mcap)")
    add_config(p)
    add_params(p, what="overriding the recorded values")
    p.add_argument("--driver", help="replay with this driver instead of the recorded one")
    p.add_argument("--realtime", action="store_true", help="pace to the recorded scan times")
    p.add_argument("--hud", action="store_true", help="serve the HUD (real time) while replaying")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    path: Path = args.file
    if not path.is_file():
        raise UsageError(str(path), "", "no such recording")
    rec = read_recording(path)
    rp = Replayer(rec, car_of(rec, config.car), overrides(args))
    if args.hud:
        report = asyncio.run(_with_hud(rp, config))
    elif args.realtime:
        report = asyncio.run(replay_paced(rp, realtime=True))
    else:
        report = run_through(rp)
    print_report(report, args.json)
    return 0


async def _with_hud(rp: Replayer, config: Config) -> ReplayReport:
    """The HUD shows each replayed scan with the new request; nothing can drive."""
    from carctl.telemetry import TelemetryFrame
    from carctl.telemetry.frame import driver_limit
    from carctl.telemetry.stats import TelemetryStats
    from carctl.web.app import create_app
    from carctl.web.feed import hud_row
    from carctl.web.hub import HudHub
    from carctl.web.hudtoken import hud_token
    from carctl.web.service import hud_settings
    from carctl.web.site import bound_port, hud_url, start_site
    from carctl.web.tls import server_context

    w = config.web
    token, _ = hud_token(config)  # the car's HUD token and TLS, as `carctl run` serves them
    tls = server_context(config)
    hub = HudHub(scan_points=w.scan_points)
    settings = hud_settings(config, token, time.monotonic)
    app = create_app(hub, store=rp.store, settings=settings)  # no drive: a replay never drives
    runner = await start_site(app, w.host, w.port, tls)
    url = hud_url(w.host, bound_port(runner), token, tls=tls is not None)
    print(f"HUD: {url}", file=sys.stderr, flush=True)
    stats = TelemetryStats.for_config(config)

    def show(step: Step, req: DriveRequest | None) -> None:
        frame = TelemetryFrame(
            time=step.time,
            speed=req.speed if req else 0.0,
            max_speed=driver_limit(req),
            steering=req.steering if req else 0.0,
            erpm=0.0,
            drive_mode=DriveMode.REPLAY,
            safety=f"replay of {rp.rec.path.name}",
        )
        hub.publish_telemetry(hud_row(stats.update(frame).as_dict(), {}))
        hub.publish_scan(step.scan, req)

    try:
        return await replay_paced(rp, show, realtime=True)
    finally:
        await runner.cleanup()


COMMAND = Command(
    "replay", "re-run the pipeline on a recording and show what changed", configure, run
)
