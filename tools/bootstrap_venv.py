"""Create the project's virtual environment with nothing but ``python3`` (>= 3.11).

`make` runs this before installing carctl. A fresh Debian 12 / Ubuntu 22.04+ machine has
no ensurepip (it comes with the separate python3-venv package), so without it the venv is
made with ``--without-pip`` and pip is installed from its own wheel on PyPI (a pip wheel can
run itself: ``python pip.whl/pip install pip.whl``). What no package can replace is checked
first, and reported in the first second with the exact ``apt-get install`` line.

Kept runnable by an old python3, so that even a too-old one prints what to do.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import ssl
import subprocess
import sys
import sysconfig
import tempfile
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

MINIMUM = (3, 11)
PIP_JSON = "https://pypi.org/pypi/pip/json"
# evdev-binary (prebuilt) has wheels for x86_64 only; elsewhere (the Jetson: aarch64) the
# gamepad driver's evdev is built from source at install time (pyproject.toml's markers).
PREBUILT_EVDEV = {"x86_64", "amd64"}


class Unmet(Exception):
    """A prerequisite this script cannot install itself; the message says how to."""


def _version(info: tuple[int, ...]) -> str:
    return ".".join(str(part) for part in info[:3])


def _newer_pythons() -> list[str]:
    return [
        name
        for name in ("python3.13", "python3.12", "python3.11")
        if shutil.which(name) is not None
    ]


def check_python() -> None:
    if sys.version_info >= MINIMUM:
        return
    found = _newer_pythons()
    if found:
        hint = f"run: make PYTHON={found[0]}"
    else:
        hint = (
            "install one (Ubuntu 22.04: sudo apt-get install python3.11), then run: "
            "make PYTHON=python3.11"
        )
    raise Unmet(
        f"carctl needs Python >= {_version(MINIMUM)}; {sys.executable} is "
        f"{_version(tuple(sys.version_info))}: {hint}"
    )


def _python_package(suffix: str) -> str:
    """The Debian/Ubuntu package of this interpreter's ``suffix`` part (python3.11-dev)."""
    return f"python{sys.version_info[0]}.{sys.version_info[1]}-{suffix}"


def check_venv_module() -> None:
    try:
        import venv  # noqa: F401
    except ImportError:
        raise Unmet(
            "this Python has no venv module: sudo apt-get install " + _python_package("venv")
        ) from None


def check_compiler() -> None:
    """Where evdev has no prebuilt wheel, pip compiles it: a C compiler and Python.h."""
    if sys.platform != "linux" or platform.machine().lower() in PREBUILT_EVDEV:
        return
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    compiler = shutil.which(os.environ.get("CC", cc).split()[0]) or shutil.which("cc")
    headers = Path(sysconfig.get_paths()["include"]) / "Python.h"
    missing = []
    if compiler is None:
        missing.append("gcc")
    if not headers.exists():
        missing.append(_python_package("dev"))
    if missing:
        raise Unmet(
            f"on {platform.machine()} the gamepad driver's evdev is built from source and "
            f"needs a C compiler and the Python headers: sudo apt-get install {' '.join(missing)}"
        )


def has_ensurepip() -> bool:
    try:
        import ensurepip  # noqa: F401
    except ImportError:
        return False
    return True


def _fetch(url: str) -> bytes:
    try:
        with urllib.request.urlopen(url, timeout=60) as reply:
            data: bytes = reply.read()
            return data
    except urllib.error.URLError as exc:
        reason = exc.reason
        if isinstance(reason, ssl.SSLCertVerificationError):
            raise Unmet(
                f"cannot verify {url} (no CA certificates): sudo apt-get install ca-certificates"
            ) from None
        raise Unmet(
            f"cannot download pip from PyPI ({url}: {reason}); with no network access, "
            f"install it from the distribution: sudo apt-get install {_python_package('venv')}"
        ) from None


def pip_wheel() -> tuple[str, str, str]:
    """(file name, URL, sha256) of the newest pip wheel, from PyPI's JSON API."""
    release = json.loads(_fetch(PIP_JSON))
    for item in release["urls"]:
        if item["packagetype"] == "bdist_wheel" and item["filename"].endswith("-py3-none-any.whl"):
            url = urllib.parse.urljoin(PIP_JSON, item["url"])  # a mirror may answer relative
            return item["filename"], url, item["digests"]["sha256"]
    raise Unmet(f"{PIP_JSON} lists no pip wheel: install {_python_package('venv')}")


def install_pip(python: Path) -> None:
    name, url, sha256 = pip_wheel()
    data = _fetch(url)
    if hashlib.sha256(data).hexdigest() != sha256:
        raise Unmet(f"{url}: the download does not match PyPI's sha256; try again")
    with tempfile.TemporaryDirectory(prefix="carctl-pip-") as tmp:
        wheel = Path(tmp) / name
        wheel.write_bytes(data)
        subprocess.run(
            [str(python), str(wheel / "pip"), "install", "--quiet", str(wheel)], check=True
        )


def has_pip(python: Path) -> bool:
    probe = subprocess.run([str(python), "-c", "import pip"], capture_output=True)
    return probe.returncode == 0


def bootstrap(venv: Path) -> None:
    check_python()
    check_venv_module()
    check_compiler()
    python = venv / "bin" / "python"
    if not python.exists():
        with_pip = has_ensurepip()
        how = [] if with_pip else ["--without-pip"]
        print(f"creating {venv} with {sys.executable}" + ("" if with_pip else " (no ensurepip)"))
        subprocess.run([sys.executable, "-m", "venv", *how, str(venv)], check=True)
    if not has_pip(python):
        print(f"installing pip into {venv} from its wheel on PyPI")
        install_pip(python)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: bootstrap_venv.py VENV_DIR", file=sys.stderr)
        return 2
    try:
        bootstrap(Path(argv[0]))
    except Unmet as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except subprocess.CalledProcessError as exc:
        print(f"error: {' '.join(map(str, exc.cmd))} failed ({exc.returncode})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
