"""Who may see and who may drive: tokens, roles and the Origin rule.

Anyone on the track's Wi-Fi can reach the car, so nothing but the page and its static
files is served without a token: the driver's token may change and drive, the spectator's
token (optional) may only watch. Tokens ride in ``Authorization: Bearer …`` over HTTP and in
the websocket's first message, and are compared in constant time so their length and
prefix cannot be probed by timing.

Browsers send ``Origin`` on every websocket handshake and cross-site POST. It is compared
with the configured origins, or else with the server's own addresses and names: the
address the client actually connected to (from the socket, not from the request) and the
machine's host names. The request's ``Host`` header is never trusted — a page using DNS
rebinding controls it. Clients that send no Origin are not browsers and still need a token.
"""

from __future__ import annotations

import enum
import hmac
import ipaddress
import secrets
import socket
from dataclasses import dataclass
from urllib.parse import urlsplit

from aiohttp import web

from carctl.web.answers import refusal

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})


class Role(enum.Enum):
    SPECTATOR = "spectator"  # sees everything live, changes nothing
    DRIVER = "driver"  # also drives (hold-to-drive), tunes, records, downloads runs


def generate_token() -> str:
    """A fresh random token for a first start (URL-safe, 128 bits)."""
    return secrets.token_urlsafe(16)


def token_ok(given: object, expected: str) -> bool:
    if not isinstance(given, str) or not expected:
        return False
    return hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8"))


@dataclass(frozen=True)
class Tokens:
    """The driver's token and the spectators' (empty: no spectator access)."""

    driver: str
    spectator: str = ""

    def role(self, given: object) -> Role | None:
        """Both are always compared, so the timing does not say which one matched."""
        driver = token_ok(given, self.driver)
        spectator = token_ok(given, self.spectator)
        if driver:
            return Role.DRIVER
        return Role.SPECTATOR if spectator else None


def request_token(request: web.Request) -> str | None:
    header = request.headers.get("Authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value:
        return value.strip()
    return None


def require_role(request: web.Request, tokens: Tokens, needed: Role) -> Role:
    """401 without a token, 403 with a wrong one or a spectator's where a driver's is needed."""
    given = request_token(request)
    if given is None:
        raise refusal(
            web.HTTPUnauthorized,
            "a token is required (Authorization: Bearer TOKEN)",
            {"WWW-Authenticate": "Bearer"},
        )
    role = tokens.role(given)
    if role is None:
        raise refusal(web.HTTPForbidden, "wrong token")
    if needed is Role.DRIVER and role is not Role.DRIVER:
        raise refusal(web.HTTPForbidden, "the spectator token can only watch")
    return role


def _address(text: str) -> str:
    """An address in one spelling: IPv4-mapped IPv6 as IPv4, lower case, no brackets."""
    text = text.strip("[]").lower()
    try:
        ip = ipaddress.ip_address(text)
    except ValueError:
        return text.rstrip(".")
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return str(ip)


def machine_names(bind_host: str = "") -> frozenset[str]:
    """The names this machine answers to: its host name (with and without ``.local``, the
    mDNS name phones use) and the configured bind host when it is a name."""
    names = set()
    hostname = socket.gethostname().lower().rstrip(".")
    if hostname:
        short = hostname.split(".")[0]
        names |= {hostname, short, f"{short}.local"}
    if bind_host and bind_host not in ("0.0.0.0", "::"):
        names.add(_address(bind_host))
    return frozenset(names)


@dataclass(frozen=True)
class OriginRule:
    """``allowed`` (configured origins) when set, else the server's own addresses/names."""

    allowed: frozenset[str] | None = None
    names: frozenset[str] = frozenset()

    @classmethod
    def of(cls, allowed: list[str] | tuple[str, ...] | None, names: frozenset[str]) -> OriginRule:
        if not allowed:
            return cls(None, names)
        return cls(frozenset(o.rstrip("/").lower() for o in allowed), names)

    def ok(self, request: web.Request) -> bool:
        """True when the request has no Origin or one that is allowed."""
        origin = request.headers.get("Origin")
        if origin is None:
            return True
        origin = origin.rstrip("/").lower()
        if self.allowed is not None:
            return origin in self.allowed
        try:
            parts = urlsplit(origin)
            host, port = parts.hostname, parts.port
        except ValueError:
            return False
        if parts.scheme not in ("http", "https") or host is None:
            return False
        local = request.transport.get_extra_info("sockname") if request.transport else None
        if not isinstance(local, tuple) or len(local) < 2:
            return False
        local_ip, local_port = _address(str(local[0])), int(local[1])
        if (port or (443 if parts.scheme == "https" else 80)) != local_port:
            return False
        host = _address(host)
        if host == local_ip or host in self.names:
            return True
        return host in LOOPBACK_NAMES and _is_loopback(local_ip)


def _is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return False
