"""JSON from clients, refused with a one-line reason when it is odd.

Python's ``json`` takes a 5000-digit integer (and then fails to convert it with a
traceback), ``NaN`` and ``Infinity``, and nests as deep as the recursion limit. Nothing the
HUD accepts needs any of that: numbers have at most :data:`MAX_DIGITS` digits and stay
finite, and messages nest at most :data:`MAX_DEPTH` deep. Every refusal is a
:class:`BadInput` whose text fits on one line, so a client can never put a traceback or a
line break into the car's log.
"""

from __future__ import annotations

import json
import math
from typing import Any

MAX_DIGITS = 20  # an int64 has 19; a parameter needs a handful
MAX_FLOAT_TEXT = 40  # characters of one number with a fraction or an exponent
MAX_DEPTH = 6  # {"changes": {"name": value}} is 2 deep


class BadInput(ValueError):
    """Client input that is refused; ``str()`` is a one-line reason."""


def one_line(text: str, limit: int = 200) -> str:
    """Whitespace runs (newlines too) become one space; long text is cut."""
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_DIGITS:
        raise BadInput(f"a number of more than {MAX_DIGITS} digits")
    return int(text)


def _float(text: str) -> float:
    if len(text) > MAX_FLOAT_TEXT:
        raise BadInput(f"a number written with more than {MAX_FLOAT_TEXT} characters")
    value = float(text)
    if not math.isfinite(value):
        raise BadInput("a number too large for a float")
    return value


def _constant(text: str) -> Any:
    raise BadInput(f"{text} is not a JSON number")


def _depth_ok(value: Any) -> bool:
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children: Any = item.values()
        elif isinstance(item, list):
            children = item
        else:
            continue
        if depth > MAX_DEPTH:
            return False
        stack.extend((child, depth + 1) for child in children)
    return True


def loads(data: str | bytes) -> Any:
    """Parse ``data`` (UTF-8 when bytes) or raise :class:`BadInput`."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        value = json.loads(text, parse_int=_int, parse_float=_float, parse_constant=_constant)
    except BadInput:
        raise
    except RecursionError:
        raise BadInput(f"nested more than {MAX_DEPTH} deep") from None
    except json.JSONDecodeError as exc:
        raise BadInput(f"not valid JSON: {exc.msg} at character {exc.pos}") from None
    except (UnicodeDecodeError, ValueError):
        raise BadInput("not valid JSON text") from None
    if not _depth_ok(value):
        raise BadInput(f"nested more than {MAX_DEPTH} deep")
    return value


def loads_object(data: str | bytes) -> dict[str, Any]:
    value = loads(data)
    if not isinstance(value, dict):
        raise BadInput("expected a JSON object")
    return value
