"""The small subcommands: ``doctor``, ``install-service``, ``cert`` and ``bench``."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

from carctl.cli.common import Command, add_config
from carctl.config import load_config


def _doctor_options(p: argparse.ArgumentParser) -> None:
    add_config(p)


def _doctor(args: argparse.Namespace) -> int:
    from carctl.hw.doctor import run_doctor

    config = load_config(args.config)
    return asyncio.run(run_doctor(config, sys.stdout))


def _service_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", type=Path, default=Path("/"), help="stage under this folder")
    p.add_argument("--dry-run", action="store_true", help="only say what would change")
    p.add_argument("--no-enable", action="store_true", help="do not enable at boot")
    p.add_argument("--start", action="store_true", help="(re)start the service afterwards")


def _service(args: argparse.Namespace) -> int:
    from carctl.daemon.install import install_service

    plan = install_service(
        root=args.root, dry_run=args.dry_run, enable=not args.no_enable, start=args.start
    )
    for line in plan.lines:
        print(line)
    if args.root == Path("/") and not args.dry_run:
        print("next: sudo -u carctl carctl doctor --config /etc/carctl/config.toml")
    return 0


def _cert_options(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--out", type=Path, help="folder for the files (default: data_dir/tls)")
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help="host name or IP address the car is reached by (repeatable)",
    )
    p.add_argument("--days", type=int, default=825, help="validity in days")
    p.add_argument("--force", action="store_true", help="replace existing files")


def _cert(args: argparse.Namespace) -> int:
    from carctl.web.tls import cmd_cert

    return cmd_cert(args.config, args.out, args.host, force=args.force, days=args.days)


def _bench_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="JSON output")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")


def _bench(args: argparse.Namespace) -> int:
    from carctl.bench import format_report, run_benchmarks

    report = run_benchmarks(quick=args.quick)
    print(json.dumps(report) if args.json else format_report(report))
    return 0


DOCTOR = Command(
    "doctor", "check that the LiDAR, VESC and gamepad answer", _doctor_options, _doctor
)
SERVICE = Command(
    "install-service",
    "install the systemd unit, udev rules and /etc/carctl config",
    _service_options,
    _service,
)
CERT = Command("cert", "self-signed TLS certificate and key for the HUD", _cert_options, _cert)
BENCH = Command("bench", "latency and throughput benchmarks", _bench_options, _bench)
