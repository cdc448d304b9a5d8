"""The HUD token: generated at the first start, kept private under data_dir, reused."""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from carctl.config import Config, parse_config
from carctl.errors import ConfigError
from carctl.web.hudtoken import hud_token, stored_token


def _config(data_dir: Path, **web: object) -> Config:
    return parse_config({"paths": {"data_dir": str(data_dir)}, "web": web})


def test_first_start_creates_a_private_token_later_starts_reuse_it(tmp_path: Path) -> None:
    config = _config(tmp_path / "data")
    token, created = hud_token(config)
    assert created and len(token) >= 16
    path = tmp_path / "data" / "hud-token"
    assert path.read_text().strip() == token
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert [p.name for p in path.parent.iterdir()] == ["hud-token"]  # no temporary left
    again, created_again = hud_token(config)
    assert (again, created_again) == (token, False)


def test_a_configured_token_wins_and_writes_nothing(tmp_path: Path) -> None:
    config = _config(tmp_path / "data", token="configured-token-123")
    assert hud_token(config) == ("configured-token-123", False)
    assert not (tmp_path / "data").exists()


def test_token_file_may_be_absolute(tmp_path: Path) -> None:
    target = tmp_path / "elsewhere" / "tok"
    token, _ = hud_token(_config(tmp_path / "data", token_file=str(target)))
    assert target.read_text().strip() == token


def test_a_loosened_file_is_made_private_again(tmp_path: Path) -> None:
    path = tmp_path / "hud-token"
    token, _ = stored_token(path)
    path.chmod(0o644)
    assert stored_token(path) == (token, False)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def test_a_file_without_a_token_is_refused_and_kept(tmp_path: Path) -> None:
    path = tmp_path / "hud-token"
    path.write_text("not a token!\n")
    with pytest.raises(ConfigError) as err:
        stored_token(path)
    assert str(path) in str(err.value) and "delete it" in str(err.value)
    assert path.read_text() == "not a token!\n"  # nothing lost


@contextlib.contextmanager
def unprivileged_folder() -> Iterator[Path]:
    """A fresh folder, and the block run by its owner without root's powers.

    Root reads and writes any file, and CI runs as root: there the block runs with the
    effective user and group ``nobody`` (the folder is theirs), restored afterwards."""
    folder = Path(tempfile.mkdtemp(prefix="carctl-token-"))
    try:
        if os.geteuid() != 0:
            yield folder
            return
        nobody = pwd.getpwnam("nobody")
        os.chown(folder, nobody.pw_uid, nobody.pw_gid)
        groups, gid = os.getgroups(), os.getegid()
        os.setgroups([])
        os.setegid(nobody.pw_gid)
        os.seteuid(nobody.pw_uid)
        try:
            yield folder
        finally:
            os.seteuid(0)
            os.setegid(gid)
            os.setgroups(groups)
    finally:
        shutil.rmtree(folder)


def test_unreadable_or_unwritable_places_are_reported() -> None:
    with unprivileged_folder() as folder:
        assert os.geteuid() != 0  # root would read the file anyway
        path = folder / "hud-token"
        path.write_text("a" * 22)
        path.chmod(0)
        with pytest.raises(ConfigError, match="cannot read the HUD token"):
            stored_token(path)
        locked = folder / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(ConfigError, match="cannot store the HUD token"):
            stored_token(locked / "hud-token")
        assert list(locked.iterdir()) == []  # nothing half-written left behind


def test_a_folder_in_the_way_is_reported(tmp_path: Path) -> None:
    (tmp_path / "hud-token").mkdir()
    with pytest.raises(ConfigError, match="cannot read the HUD token"):
        stored_token(tmp_path / "hud-token")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ConfigError, match="Not a directory"):
        stored_token(blocker / "hud-token")
    assert blocker.read_text() == ""


def test_config_refuses_half_a_tls_setting() -> None:
    with pytest.raises(ConfigError, match="tls_cert and tls_key"):
        parse_config({"web": {"tls_cert": "c.pem"}})
    with pytest.raises(ConfigError, match="token_file"):
        parse_config({"web": {"token_file": ""}})
