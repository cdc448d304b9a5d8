"""Files that must survive a kill -9 or a power cut: written whole or not at all.

Everything the user sets (parameters, presets, the HUD token, keys, unit files) is written
beside its final name as ``.NAME.<random>.tmp``, flushed to the disk and then renamed (or
linked) into place, so a reader only ever sees the old file or the new one. A kill between
the two steps leaves the temporary file behind; :func:`sweep_temp_files` removes those at
the next start. These calls block on the disk (an SD card can take hundreds of ms to
``fsync``): from the event loop, run them in a thread.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from pathlib import Path

TEMP_SUFFIX = ".tmp"


def temp_prefix(path: Path) -> str:
    """The prefix of ``path``'s temporary files (hidden, in the same folder)."""
    return f".{path.name}."


def fsync_dir(folder: Path) -> None:
    """Make a rename or link in ``folder`` durable (the directory entry itself)."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_temp(path: Path, data: bytes, mode: int | None) -> str:
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path), suffix=TEMP_SUFFIX, dir=path.parent)
    try:
        if mode is not None:
            os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return tmp


def _raw(data: str | bytes) -> bytes:
    return data.encode("utf-8") if isinstance(data, str) else data


def write_atomically(path: Path, data: str | bytes, mode: int | None = None) -> None:
    """Replace ``path`` with ``data``: temporary file, fsync, rename, fsync of the folder.

    ``mode`` is set on the temporary file before the first byte (a private key is never
    readable by others, not even for a moment); without it the file is 0600 (mkstemp's).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _write_temp(path, _raw(data), mode)
    try:
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def create_atomically(path: Path, data: str | bytes, mode: int = 0o600) -> bool:
    """Create ``path`` with ``data`` unless it exists; False if it already did.

    Unlike a rename, the hard link never replaces a file another process wrote first, so
    two starts racing for the same new file end up with one of the two, whole.
    """
    tmp = _write_temp(path, _raw(data), mode)
    try:
        try:
            os.link(tmp, path)
        except FileExistsError:
            return False
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    fsync_dir(path.parent)
    return True


def _stale(entry: Path, prefix: str, cutoff: float) -> bool:
    name = entry.name
    if not (name.startswith(prefix) and name.endswith(TEMP_SUFFIX)):
        return False
    try:
        st = entry.lstat()
    except FileNotFoundError:
        return False
    return not entry.is_dir() and st.st_mtime <= cutoff


def _sweep(folder: Path, prefix: str, min_age: float) -> list[Path]:
    if not folder.is_dir():
        return []
    cutoff = time.time() - min_age
    removed: list[Path] = []
    for entry in folder.iterdir():
        if _stale(entry, prefix, cutoff):
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()
                removed.append(entry)
    return removed


def sweep_temp_files(path: Path, min_age: float = 0.0) -> list[Path]:
    """Remove what a killed write of ``path`` left behind; returns what was removed.

    Only ``path``'s own temporary files are touched (``.NAME.*.tmp``), never another file
    of the folder. Call at start, before anything of this process writes ``path``; where
    another process may be writing the same file right now, ``min_age`` (s) spares its
    temporary file.
    """
    return _sweep(path.parent, temp_prefix(path), min_age)


def sweep_temp_folder(folder: Path, min_age: float = 0.0) -> list[Path]:
    """Remove every hidden ``.*.tmp`` file in ``folder`` (a folder only carctl writes to,
    such as the presets), e.g. after a kill during a save."""
    return _sweep(folder, ".", min_age)
