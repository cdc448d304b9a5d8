"""The HUD's access token, kept across starts.

With ``[web] token`` empty, the first start generates a token and stores it under
``paths.data_dir``; later starts reuse it, so a phone that opened the URL once stays
logged in after the car reboots. The file is private (mode 0600) and appears atomically
(written beside it, then hard-linked into place, which never replaces an existing file: two
processes starting at once end up with the same token). A file that cannot be read or
does not hold a token stops the start with the path and the reason; it is never
overwritten, so nothing is lost.
"""

from __future__ import annotations

import re
import stat
from pathlib import Path

from carctl.config import Config
from carctl.errors import ConfigError
from carctl.files import create_atomically, sweep_temp_files
from carctl.web.auth import generate_token

TOKEN_TEXT = re.compile(r"[A-Za-z0-9_\-.~]{16,256}")
RACE_SPARE_S = 60.0


def _read_token(path: Path) -> str | None:
    """The stored token, None when there is none yet; ConfigError when it is unusable."""
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ConfigError(str(path), "", f"cannot read the HUD token: {reason}") from None
    token = text.strip()
    if not TOKEN_TEXT.fullmatch(token):
        raise ConfigError(
            str(path),
            "",
            "does not hold a HUD token (16-256 URL-safe characters); delete it to get a "
            "new one at the next start, or set [web] token",
        )
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:  # someone loosened it: the token is a password, keep it private
        path.chmod(0o600)
    return token


def stored_token(path: Path) -> tuple[str, bool]:
    """The token in ``path``, created at the first call; (token, created now)."""
    token = _read_token(path)
    if token is not None:
        return token, False
    try:
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        # A start killed while creating the token left its temporary file; one racing us
        # right now has a fresh one, which stays.
        sweep_temp_files(path, min_age=RACE_SPARE_S)
        fresh = generate_token()
        if create_atomically(path, fresh + "\n", 0o600):
            return fresh, True
    except OSError as exc:
        raise ConfigError(
            str(path), "", f"cannot store the HUD token: {exc.strerror or exc}"
        ) from None
    token = _read_token(path)  # another start won the race: use its token
    if token is None:
        raise ConfigError(str(path), "", "the HUD token vanished while it was created")
    return token, False


def hud_token(config: Config) -> tuple[str, bool]:
    """``[web] token`` if set (a configured token wins), else the stored one."""
    if config.web.token:
        return config.web.token, False
    return stored_token(config.web.resolved_token_file(config.paths))
