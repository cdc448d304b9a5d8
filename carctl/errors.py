"""Errors that the command line turns into exit code 2 with a precise message."""

from __future__ import annotations


class UsageError(Exception):
    """Bad input from the user (file, key and reason); the CLI exits with code 2."""

    def __init__(self, source: str, key: str, reason: str) -> None:
        self.source = source
        self.key = key
        self.reason = reason
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {reason}")


class ConfigError(UsageError):
    """The configuration file is invalid; nothing was started."""
