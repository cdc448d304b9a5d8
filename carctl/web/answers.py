"""How the HUD answers: refusals and the headers every response carries.

A refusal is an HTTP status and ``{"ok": false, "reason": …}``; the reason is one line (a
client's odd input can never add a line to anything), short enough to show in a toast,
and says what to do where there is something to do.
"""

from __future__ import annotations

import json

from aiohttp import web

from carctl.web.strict_json import one_line

CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'"
)


def secure(response: web.StreamResponse) -> None:
    """The security headers, set before the response is prepared."""
    response.headers.setdefault("Content-Security-Policy", CSP)
    response.headers.setdefault("X-Content-Type-Options", "nosniff")
    response.headers.setdefault("Referrer-Policy", "no-referrer")


def refusal(
    kind: type[web.HTTPException], reason: str, headers: dict[str, str] | None = None
) -> web.HTTPException:
    """An exception to raise (or a response to return) with a JSON reason."""
    body = json.dumps({"ok": False, "reason": one_line(reason)})
    return kind(text=body, content_type="application/json", headers=headers)


def refusal_response(
    status: int, reason: str, headers: dict[str, str] | None = None
) -> web.Response:
    """The same as a response to return (one that can still be told to close)."""
    return web.json_response(
        {"ok": False, "reason": one_line(reason)}, status=status, headers=headers
    )
