"""``carctl install-service``: unit, udev rules and a starting configuration, idempotently.

Run again after an update and it changes only what changed. What the user owns is never
lost: an existing ``/etc/carctl/config.toml`` is validated and kept, and a unit or rules
file that differs from ours (edited in place instead of with ``systemctl edit``) is
copied aside before it is replaced. ``--root DIR`` stages everything under DIR and runs
no system command, for packaging and for tests.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from carctl.config import parse_config
from carctl.errors import UsageError
from carctl.files import write_atomically

UNIT = "carctl.service"
RULES = "99-carctl.rules"
CONFIG = "config.toml"
SERVICE_USER = "carctl"
GROUPS = ("dialout", "input")
STATE_DIR = "/var/lib/carctl"
_EXEC = re.compile(r"^ExecStart=\S+ run ", re.MULTILINE)


def shipped_files() -> Path:
    """The folder with carctl.service and the rules: the checkout's ``systemd/``, or the
    copy an installed wheel put under ``share/carctl``."""
    checkout = Path(__file__).resolve().parents[2] / "systemd"
    if (checkout / UNIT).is_file():
        return checkout
    shared = Path(sys.prefix) / "share" / "carctl" / "systemd"
    if (shared / UNIT).is_file():
        return shared
    raise UsageError("install-service", str(checkout), "carctl.service not found")


def example_config() -> Path:
    for path in (shipped_files().parent / CONFIG, Path(sys.prefix) / "share" / "carctl" / CONFIG):
        if path.is_file():
            return path
    raise UsageError("install-service", CONFIG, "the example configuration was not found")


def carctl_command() -> str:
    """This carctl's executable, absolute (systemd needs it): the virtualenv's, usually."""
    beside = Path(sys.executable).parent / "carctl"
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    found = shutil.which("carctl")
    if found:
        return str(Path(found).resolve())
    return f"{shlex.quote(sys.executable)} -m carctl"


def render_unit(text: str, command: str) -> str:
    if not _EXEC.search(text):
        raise UsageError("install-service", UNIT, "no 'ExecStart=... run ' line to set")
    return _EXEC.sub(lambda _: f"ExecStart={command} run ", text, count=1)


def render_config(text: str) -> str:
    """The example configuration, with the service's state directory and the HUD reachable
    from the phone (every change still needs the token)."""
    out, n1 = re.subn(
        r'^data_dir = "[^"]*"', f'data_dir = "{STATE_DIR}"', text, count=1, flags=re.M
    )
    web = out.index("\n[web]")
    head, tail = out[:web], out[web:]
    tail, n2 = re.subn(r'^host = "127\.0\.0\.1"', 'host = "0.0.0.0"', tail, count=1, flags=re.M)
    if n1 != 1 or n2 != 1:
        raise UsageError("install-service", CONFIG, "unexpected layout of the example file")
    return head + tail


@dataclass
class Plan:
    """What an install did (or, with ``dry_run``, would do), line by line."""

    root: Path
    dry_run: bool
    lines: list[str] = field(default_factory=list)
    commands: list[list[str]] = field(default_factory=list)

    def say(self, text: str) -> None:
        self.lines.append(text)


def _install_file(plan: Plan, target: Path, text: str, mode: int, *, keep: bool) -> bool:
    """Write ``text`` to ``target`` (under the plan's root); ``True`` if it changed."""
    path = plan.root / target.relative_to("/")
    if path.exists():
        current = path.read_text(encoding="utf-8")
        if current == text:
            plan.say(f"unchanged  {target}")
            return False
        if keep:
            plan.say(f"kept       {target} (yours; the example is {example_config()})")
            return False
        backup = path.with_name(f"{path.name}.{datetime.now():%Y%m%d-%H%M%S}.bak")
        plan.say(f"updated    {target} (the previous one is kept as {backup.name})")
        if not plan.dry_run:
            shutil.copy2(path, backup)
    else:
        plan.say(f"installed  {target}")
    if not plan.dry_run:
        write_atomically(path, text, mode)
    return True


def _check_config(plan: Plan, target: Path) -> None:
    path = plan.root / target.relative_to("/")
    if not path.exists():
        return
    try:
        parse_config(tomllib.loads(path.read_text(encoding="utf-8")), str(target))
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(str(target), "(file)", f"not valid TOML: {exc}") from None


def install_service(
    *,
    root: Path = Path("/"),
    dry_run: bool = False,
    enable: bool = True,
    start: bool = False,
    command: str | None = None,
    run: Callable[[Sequence[str]], int] | None = None,
) -> Plan:
    """Install unit, rules and configuration under ``root``; on the real root also the
    service user, then reload systemd and udev and enable (and optionally start)."""
    plan = Plan(root, dry_run)
    real = root == Path("/")
    if real and not dry_run and os.geteuid() != 0:
        raise UsageError("install-service", "", "needs root: sudo carctl install-service")
    config_path = Path("/etc/carctl") / CONFIG
    _check_config(plan, config_path)  # a broken configuration of yours stops it first
    files = shipped_files()
    unit = render_unit((files / UNIT).read_text(encoding="utf-8"), command or carctl_command())
    unit_changed = _install_file(plan, Path("/etc/systemd/system") / UNIT, unit, 0o644, keep=False)
    rules = (files / RULES).read_text(encoding="utf-8")
    rules_changed = _install_file(plan, Path("/etc/udev/rules.d") / RULES, rules, 0o644, keep=False)
    config = render_config(example_config().read_text(encoding="utf-8"))
    parse_config(tomllib.loads(config), "the installed example")
    _install_file(plan, config_path, config, 0o644, keep=True)
    if real:
        _system_steps(plan, unit_changed, rules_changed, enable, start, run or _run)
    return plan


def _system_steps(
    plan: Plan,
    unit_changed: bool,
    rules_changed: bool,
    enable: bool,
    start: bool,
    run: Callable[[Sequence[str]], int],
) -> None:
    steps: list[list[str]] = []
    if run(["getent", "passwd", SERVICE_USER]) != 0:
        steps.append(
            ["useradd", "--system", "--user-group", "--home-dir", STATE_DIR, "--no-create-home",
             "--shell", "/usr/sbin/nologin", "--groups", ",".join(GROUPS), SERVICE_USER]
        )  # fmt: skip
    else:
        steps.append(["usermod", "--append", "--groups", ",".join(GROUPS), SERVICE_USER])
    if unit_changed:
        steps.append(["systemctl", "daemon-reload"])
    if rules_changed:
        steps += [["udevadm", "control", "--reload-rules"], ["udevadm", "trigger"]]
    if enable:
        steps.append(["systemctl", "enable", UNIT])
    if start:
        steps.append(["systemctl", "restart" if unit_changed else "start", UNIT])
    for step in steps:
        plan.commands.append(step)
        plan.say(("would run  " if plan.dry_run else "run        ") + shlex.join(step))
        if not plan.dry_run and run(step) != 0:
            raise UsageError("install-service", shlex.join(step), "failed (see above)")


def _run(argv: Sequence[str]) -> int:
    return subprocess.run(list(argv), check=False, stdout=subprocess.DEVNULL).returncode
