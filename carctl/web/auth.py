"""The token and Origin rules: anyone on the track's Wi-Fi can reach the car.

Every request that changes something carries the token (``Authorization: Bearer …`` over
HTTP, a ``token`` field in websocket messages); it is compared in constant time so its
length and prefix cannot be probed by timing. Browsers always send ``Origin`` on a
websocket handshake and on cross-site POSTs, so checking it stops another web page the
phone has open from driving the car; non-browser clients send none and still need the token.
"""

from __future__ import annotations

import hmac
import secrets
from urllib.parse import urlsplit

from aiohttp import web


def generate_token() -> str:
    """A fresh random token for a first start (URL-safe, 128 bits)."""
    return secrets.token_urlsafe(16)


def token_ok(given: object, expected: str) -> bool:
    if not isinstance(given, str) or not expected:
        return False
    return hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8"))


def request_token(request: web.Request) -> str | None:
    header = request.headers.get("Authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value:
        return value.strip()
    return None


def origin_ok(request: web.Request, allowed: frozenset[str] | None) -> bool:
    """True when the request has no Origin or one that is allowed (same host by default)."""
    origin = request.headers.get("Origin")
    if origin is None:
        return True
    origin = origin.rstrip("/").lower()
    if allowed is not None:
        return origin in allowed
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and parts.netloc == request.host.lower()


def require_token(request: web.Request, expected: str) -> None:
    """401 without a token, 403 with a wrong one (the message says which)."""
    given = request_token(request)
    if given is None:
        raise web.HTTPUnauthorized(
            text="a token is required (Authorization: Bearer TOKEN)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if not token_ok(given, expected):
        raise web.HTTPForbidden(text="wrong token")
