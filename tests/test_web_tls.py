"""`carctl cert` and the HUD over https/wss, served by the real-time simulator on 127.0.0.1."""

from __future__ import annotations

import asyncio
import io
import re
import ssl
import stat
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import aiohttp
import pytest
from cryptography import x509

from carctl.cli import main
from carctl.config import Config, parse_config
from carctl.errors import ConfigError, UsageError
from carctl.params import ParamStore
from carctl.runtime.loops import Runtime
from carctl.sim.devices import SimulatedCar
from carctl.sim.runner import Referee
from carctl.sim.track import load_track
from carctl.sim.world import World
from carctl.stack.simulated import RealTimeOptions, run_protocol
from carctl.web.tls import CERT_NAME, KEY_NAME, server_context, write_certificate


def test_cert_command_writes_a_private_key_and_the_names(tmp_path: Path) -> None:
    out = tmp_path / "tls"
    assert main(["cert", "--out", str(out), "--host", "car.local", "--host", "10.1.2.3"]) == 0
    key, cert = out / KEY_NAME, out / CERT_NAME
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    parsed = x509.load_pem_x509_certificate(cert.read_bytes())
    san = parsed.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost", "car.local"]
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "10.1.2.3"]
    before = (cert.read_bytes(), key.read_bytes())
    assert main(["cert", "--out", str(out)]) == 2  # refuses to overwrite
    assert (cert.read_bytes(), key.read_bytes()) == before
    assert main(["cert", "--out", str(out), "--force"]) == 0
    assert key.read_bytes() != before[1]


def test_cert_refuses_bad_names_before_touching_anything(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="host name or an IP"):
        write_certificate(tmp_path / "tls", ["bad name"])
    with pytest.raises(UsageError, match="1-3650"):
        write_certificate(tmp_path / "tls", [], days=0)
    assert not (tmp_path / "tls").exists()


def _tls_config(tmp_path: Path, cert: str, key: str) -> Config:
    return parse_config(
        {
            "paths": {"data_dir": str(tmp_path / "data")},
            "web": {"port": 0, "tls_cert": cert, "tls_key": key},
        }
    )


def test_missing_unreadable_or_wrong_files_are_clear_config_errors(tmp_path: Path) -> None:
    files = write_certificate(tmp_path / "tls", [])
    with pytest.raises(ConfigError, match=r"web\.tls_cert.*does not exist.*carctl cert"):
        server_context(_tls_config(tmp_path, str(tmp_path / "nope.pem"), str(files.key)))
    with pytest.raises(ConfigError, match=r"web\.tls_key.*is a folder"):
        server_context(_tls_config(tmp_path, str(files.cert), str(tmp_path)))
    with pytest.raises(ConfigError, match="not a PEM certificate and its key"):
        server_context(_tls_config(tmp_path, str(files.key), str(files.key)))
    other = write_certificate(tmp_path / "other", [])
    with pytest.raises(ConfigError, match="not a PEM certificate and its key"):
        server_context(_tls_config(tmp_path, str(files.cert), str(other.key)))
    # Relative names are under data_dir, like the other files.
    write_certificate(tmp_path / "data" / "tls", [])
    config = _tls_config(tmp_path, "tls/hud-cert.pem", "tls/hud-key.pem")
    assert isinstance(server_context(config), ssl.SSLContext)
    assert server_context(parse_config({})) is None


@asynccontextmanager
async def simulated_hud(config: Config) -> AsyncIterator[str]:
    """`carctl sim` as it runs (simulator, runtime, HUD); yields the URL it prints."""
    world = World(load_track("seed"), config, [], seed=0)
    referee = Referee(world, 1000, track_name="seed", driver_name="wf5")
    stop, ready = asyncio.Event(), asyncio.Event()
    out = io.StringIO()

    def on_ready(car: SimulatedCar, runtime: Runtime | None) -> None:
        ready.set()

    sim = asyncio.create_task(
        run_protocol(
            world,
            config,
            ParamStore(),
            referee,
            RealTimeOptions(
                autodrive=False,
                until_done=False,
                on_ready=on_ready,
                stop=stop,
                out=out,
                hud=True,
            ),
        )
    )
    try:
        await asyncio.wait_for(ready.wait(), 10.0)
        match = re.search(r"^HUD: (\S+)$", out.getvalue(), re.MULTILINE)
        assert match, out.getvalue()
        yield match.group(1)
    finally:
        stop.set()
        await asyncio.wait_for(sim, 10.0)


async def test_hud_serves_https_and_wss_with_the_generated_certificate(tmp_path: Path) -> None:
    files = write_certificate(tmp_path / "tls", [])
    config = _tls_config(tmp_path, str(files.cert), str(files.key))
    async with simulated_hud(config) as url:
        match = re.fullmatch(r"(https://127\.0\.0\.1:\d+)/#token=(\S+)", url)
        assert match, url
        base, token = match.groups()
        assert (tmp_path / "data" / "hud-token").read_text().strip() == token  # kept
        trust = ssl.create_default_context(cafile=str(files.cert))
        async with aiohttp.ClientSession() as http:
            async with http.get(base + "/", ssl=trust) as page:
                assert page.status == 200 and "hud.js" in await page.text()
            async with http.ws_connect(base + "/ws", ssl=trust, headers={"Origin": base}) as ws:
                await ws.send_json({"type": "auth", "token": token})
                hello = await ws.receive_json(timeout=5.0)
                assert hello["type"] == "hello" and hello["role"] == "driver"
            with pytest.raises(aiohttp.ClientConnectorError):  # not trusted without the CA
                await http.get(base + "/", ssl=ssl.create_default_context())
            with pytest.raises(aiohttp.ClientError):  # and no plain http on that port
                await http.get(base.replace("https:", "http:") + "/")
    # A second start reuses the stored token, so a phone's saved URL keeps working.
    async with simulated_hud(config) as url_again:
        assert url_again.endswith(f"#token={token}")
