"""The unit, the udev rules and `carctl install-service`: valid files, an idempotent
install that never loses what the user changed."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

import pytest

from carctl.cli import main
from carctl.config import parse_config
from carctl.daemon.install import (
    RULES,
    UNIT,
    Plan,
    _system_steps,
    install_service,
    render_unit,
    shipped_files,
)

SYSTEMD = shipped_files()


def unit_keys(text: str) -> dict[str, dict[str, list[str]]]:
    """A systemd unit file parsed the way systemd reads it (sections, repeated keys)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        key, sep, value = line.partition("=")
        assert sep and current is not None and re.fullmatch(r"[A-Za-z0-9]+", key), (number, raw)
        current.setdefault(key, []).append(value)
    return sections


def test_the_unit_has_what_the_car_needs() -> None:
    unit = unit_keys((SYSTEMD / UNIT).read_text())
    service = {k: v[-1] for k, v in unit["Service"].items()}
    assert service["Type"] == "notify" and service["NotifyAccess"] == "main"
    assert float(service["WatchdogSec"]) > 0 and service["Restart"] == "on-failure"
    assert service["ExecStart"].endswith(" run --config /etc/carctl/config.toml")
    assert service["User"] == "carctl"
    assert set(service["SupplementaryGroups"].split()) == {"dialout", "input"}
    assert service["StateDirectory"] == "carctl"
    assert service["StandardOutput"] == service["StandardError"] == "journal"
    assert -20 <= int(service["Nice"]) < 0
    assert "CPUSchedulingPolicy" not in service  # never FIFO by default
    assert unit["Install"]["WantedBy"] == ["multi-user.target"]


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="systemd-analyze missing (apt-get install systemd)",
)
def test_systemd_analyze_verifies_the_rendered_unit(tmp_path: Path) -> None:
    command = str(Path(sys.executable).parent / "carctl")
    unit = tmp_path / UNIT
    unit.write_text(render_unit((SYSTEMD / UNIT).read_text(), command))
    done = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    # Only complaints about this unit count; a container without a booted systemd adds
    # noise about its own units and the bus.
    ours = [line for line in done.stderr.splitlines() if line.startswith((UNIT, str(unit)))]
    assert ours == [], done.stderr


UDEV_MATCH = {"SUBSYSTEM", "KERNEL", "ATTRS", "ENV", "ACTION", "SUBSYSTEMS", "DRIVERS"}
UDEV_ASSIGN = {"SYMLINK", "GROUP", "MODE", "OWNER", "TAG", "ENV", "RUN"}
UDEV_TERM = re.compile(
    r'^(?P<key>[A-Z_]+)(\{(?P<attr>[^}]+)\})?(?P<op>==|!=|\+=|-=|:=|=)"(?P<v>[^"]*)"$'
)


def udev_rules(text: str) -> list[list[tuple[str, str | None, str, str]]]:
    rules = []
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        terms = []
        for term in (t.strip() for t in line.split(",")):
            m = UDEV_TERM.match(term)
            assert m, f"not a udev term: {term!r} in {raw!r}"
            key, op = m["key"], m["op"]
            if op in ("==", "!="):
                assert key in UDEV_MATCH, term
            else:
                assert key in UDEV_ASSIGN, term
            terms.append((key, m["attr"], op, m["v"]))
        rules.append(terms)
    return rules


def test_udev_rules_parse_and_name_the_vesc_and_the_gamepad() -> None:
    rules = udev_rules((SYSTEMD / RULES).read_text())
    vesc = next(r for r in rules if ("SYMLINK", None, "+=", "vesc") in r)
    assert ("ATTRS", "idVendor", "==", "0483") in vesc
    assert ("ATTRS", "idProduct", "==", "5740") in vesc
    assert ("GROUP", None, "=", "dialout") in vesc
    pad = next(r for r in rules if ("SUBSYSTEM", None, "==", "input") in r)
    assert ("GROUP", None, "=", "input") in pad and ("MODE", None, "=", "0660") in pad


# Every folder udev reads rules from; the parser check hides them all but one.
UDEV_RULE_DIRS = (
    "/etc/udev/rules.d",
    "/run/udev/rules.d",
    "/usr/local/lib/udev/rules.d",
    "/usr/lib/udev/rules.d",
    "/lib/udev/rules.d",
)


def udev_complaints(rules: Path) -> list[str]:
    """What udev's own parser says about ``rules``, one line per complaint.

    ``udevadm verify`` where udev has it (systemd >= 253); older udev (Debian 12: 252) parses
    rules only as part of ``udevadm test``, which reads the system's folders, so it runs in
    a private mount namespace where the only rules file is this one (root only)."""
    udevadm = shutil.which("udevadm")
    if udevadm is None:
        pytest.skip("udevadm missing (apt-get install udev)")
    if subprocess.run([udevadm, "verify", "--help"], capture_output=True).returncode == 0:
        done = subprocess.run([udevadm, "verify", str(rules)], capture_output=True, text=True)
        lines = (done.stdout + done.stderr).splitlines()
        ours = [line for line in lines if line.startswith(str(rules))]
        return ours if ours or done.returncode == 0 else lines
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        pytest.skip("udevadm < 253 has no verify; its test verb needs root and unshare here")
    return _udevadm_test_alone(udevadm, rules)


def _udevadm_test_alone(udevadm: str, rules: Path) -> list[str]:
    empty = rules.parent.parent / "empty"
    empty.mkdir(exist_ok=True)
    hide = [d for d in UDEV_RULE_DIRS if Path(d).is_dir()]
    script = "".join(f'mount --bind "$1" {d} && ' for d in hide)
    script += f'mount --bind "$2" {UDEV_RULE_DIRS[0]} && exec "$3" test /sys/class/tty/tty'
    done = subprocess.run(
        ["unshare", "--mount", "--propagation", "private", "sh", "-c", script, "sh",
         str(empty), str(rules.parent), udevadm],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    out = done.stdout + done.stderr
    installed = f"{UDEV_RULE_DIRS[0]}/{rules.name}"
    read = [line.split(": ", 1)[1] for line in out.splitlines() if "Reading rules file" in line]
    assert read == [installed], out  # the namespace worked: ours and nothing else
    return [line for line in out.splitlines() if line.startswith(f"{installed}:")]


def test_udevs_own_parser_accepts_the_rules(tmp_path: Path) -> None:
    (tmp_path / "rules").mkdir()
    ours = tmp_path / "rules" / RULES
    shutil.copy(SYSTEMD / RULES, ours)
    assert udev_complaints(ours) == []
    # The same check on a broken copy complains, naming the line: it does read the file.
    broken = ours.read_text().replace('ATTRS{idVendor}=="0483"', 'ATTRZ{idVendor}=="0483"')
    ours.write_text(broken)
    complaints = udev_complaints(ours)
    line = 1 + next(i for i, text in enumerate(broken.splitlines()) if "ATTRZ" in text)
    assert any(f":{line} " in c for c in complaints), complaints


def test_the_network_examples_are_for_the_lidar_subnet_only() -> None:
    network = unit_keys((SYSTEMD / "carctl-lidar.network").read_text())
    assert network["Network"]["Address"] == ["192.168.0.15/24"]
    assert "Gateway" not in network["Network"] and "DNS" not in network["Network"]
    netplan = (SYSTEMD / "carctl-lidar.netplan.yaml").read_text()
    settings = [line for line in netplan.splitlines() if not line.lstrip().startswith("#")]
    assert any("192.168.0.15/24" in line for line in settings)
    assert not any(word in line for line in settings for word in ("gateway", "routes", "via"))


def test_install_is_idempotent_and_keeps_the_users_files(tmp_path: Path) -> None:
    root = tmp_path / "root"
    first = install_service(root=root, command="/opt/venv/bin/carctl")
    assert [line.split()[0] for line in first.lines] == ["installed"] * 3
    unit = root / "etc/systemd/system" / UNIT
    assert "ExecStart=/opt/venv/bin/carctl run --config /etc/carctl/config.toml" in (
        unit.read_text()
    )
    assert unit.stat().st_mode & 0o777 == 0o644
    config = root / "etc/carctl/config.toml"
    parsed = parse_config(tomllib.loads(config.read_text()), str(config))
    assert parsed.paths.data_dir == "/var/lib/carctl" and parsed.web.host == "0.0.0.0"

    again = install_service(root=root, command="/opt/venv/bin/carctl")
    assert [line.split()[0] for line in again.lines] == ["unchanged"] * 3

    # The user tuned the config and edited the unit in place: the config stays, the old
    # unit is copied aside before ours replaces it.
    config.write_text(config.read_text() + "\n# mine\n")
    unit.write_text(unit.read_text().replace("Nice=-10", "Nice=-5"))
    third = install_service(root=root, command="/opt/venv/bin/carctl")
    words = {line.split()[1]: line.split()[0] for line in third.lines}
    assert words["/etc/carctl/config.toml"] == "kept" and config.read_text().endswith("# mine\n")
    assert words["/etc/systemd/system/carctl.service"] == "updated"
    backups = list(unit.parent.glob(f"{UNIT}.*.bak"))
    assert len(backups) == 1 and "Nice=-5" in backups[0].read_text()
    assert "Nice=-10" in unit.read_text()


def test_a_broken_config_stops_the_install_with_file_key_and_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "root"
    (root / "etc/carctl").mkdir(parents=True)
    (root / "etc/carctl/config.toml").write_text("[car]\nwheelbase = true\n")
    assert main(["install-service", "--root", str(root)]) == 2
    err = capsys.readouterr().err
    assert "/etc/carctl/config.toml" in err and "car.wheelbase" in err
    assert not (root / "etc/systemd").exists()  # nothing was installed


def test_dry_run_changes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "root"
    assert main(["install-service", "--root", str(root), "--dry-run"]) == 0
    assert "installed  /etc/systemd/system/carctl.service" in capsys.readouterr().out
    assert not root.exists()


def test_system_steps_create_the_user_once_and_reload_only_what_changed() -> None:
    calls: list[list[str]] = []

    def run(user_exists: bool) -> object:
        def runner(argv: Sequence[str]) -> int:
            calls.append(list(argv))
            return 0 if argv[0] != "getent" or user_exists else 2

        return runner

    plan = Plan(Path("/"), dry_run=False)
    _system_steps(plan, True, True, True, False, run(False))  # type: ignore[arg-type]
    assert [c[0] for c in calls] == ["getent", "useradd", "systemctl", "udevadm", "udevadm",
                                     "systemctl"]  # fmt: skip
    assert "--groups" in calls[1] and "dialout,input" in calls[1]
    assert calls[-1] == ["systemctl", "enable", UNIT]
    calls.clear()
    plan = Plan(Path("/"), dry_run=False)
    _system_steps(plan, False, False, True, True, run(True))  # type: ignore[arg-type]
    assert calls == [
        ["getent", "passwd", "carctl"],
        ["usermod", "--append", "--groups", "dialout,input", "carctl"],
        ["systemctl", "enable", UNIT],
        ["systemctl", "start", UNIT],
    ]
