"""SCIP 2.0 (Hokuyo URG/UST) codec: framing, checksums, value encodings, reply parsing.

Pure bytes in, values out, so the TCP client, the fake sensor, the fuzzer and the benches
all run the same code. The stream parser never raises on what arrives from the wire: a
malformed line or reply is dropped and counted, and parsing resumes at the next reply.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

DATA_LINE_LENGTH = 64
"""Payload characters per data line before its checksum character."""

TIMESTAMP_MODULUS = 1 << 24
"""The sensor's millisecond counter wraps here (about 4 h 40 min)."""

SCAN_COMMANDS: dict[bytes, int] = {b"MD": 3, b"MS": 2, b"ME": 6, b"GD": 3, b"GS": 2, b"GE": 6}
"""Commands whose replies carry scans, with the characters per step (ME/GE: range+intensity)."""

KEY_VALUE_COMMANDS = frozenset({b"VV", b"PP", b"II"})
KNOWN_COMMANDS = frozenset(
    {*SCAN_COMMANDS, *KEY_VALUE_COMMANDS, b"BM", b"QT", b"RS", b"RT", b"TM", b"SS", b"CR"}
    | {b"HS", b"DB", b"%ST", b"%SL"}
)

_MAX_BLOCK = 32 * 1024
_MAX_LINES = 256
_TAG_RE = re.compile(rb"^[\x21-\x3a\x3c-\x7e]{0,16}$")
_STATUS_RE = re.compile(rb"^[0-9A-Z]{2}$")
_TEXT_RE = re.compile(rb"^[\x20-\x7e]*$")
_NO_BODY = frozenset({b"QT", b"BM", b"RS", b"RT", b"%SL"} | set(SCAN_COMMANDS))


# --- errors -------------------------------------------------------------------------------


class ScipError(Exception):
    """Anything that went wrong speaking SCIP."""


class ScipProtocolError(ScipError):
    """A reply that is well framed but does not say what it must (missing key, bad value)."""


class ScipStatusError(ScipError):
    """The sensor refused a command; ``status`` is its two-character code."""

    def __init__(self, command: bytes, status: bytes) -> None:
        self.command = command
        self.status = status
        super().__init__(
            f"{command.decode('ascii', 'replace')}: status {status.decode('ascii', 'replace')}"
        )


class UnknownCommandError(ScipStatusError):
    """0E/0F: the sensor does not know or support the command."""


class CommandParameterError(ScipStatusError):
    """01..49: a parameter of the command is malformed or out of range."""


class SensorUnstableError(ScipStatusError):
    """0M: the sensor is not stable yet (motor speeding up, booting)."""


class CommandDeniedError(ScipStatusError):
    """10: not allowed in the current state (e.g. GD with the laser off)."""


class HardwareFaultError(ScipStatusError):
    """50..97: a fault of the sensor itself; it needs attention, not retries."""


def status_error(command: bytes, status: bytes) -> ScipStatusError:
    """The typed exception for a non-OK status code."""
    if status in (b"0E", b"0F"):
        return UnknownCommandError(command, status)
    if status == b"0M":
        return SensorUnstableError(command, status)
    if status == b"10":
        return CommandDeniedError(command, status)
    if status.isdigit():
        code = int(status)
        if 50 <= code <= 97:
            return HardwareFaultError(command, status)
        if 1 <= code <= 49:
            return CommandParameterError(command, status)
    return ScipStatusError(command, status)


# --- checksums and value encodings --------------------------------------------------------


def checksum(data: bytes) -> int:
    """The SCIP checksum character: low 6 bits of the byte sum, plus 0x30."""
    return (sum(data) & 0x3F) + 0x30


def with_checksum(payload: bytes) -> bytes:
    return payload + bytes((checksum(payload),))


def encode_value(value: int, width: int) -> bytes:
    """``value`` as ``width`` characters of 6 bits each, most significant first."""
    if width not in (2, 3, 4):
        raise ValueError(f"width must be 2, 3 or 4, not {width}")
    if not 0 <= value < 1 << (6 * width):
        raise ValueError(f"{value} does not fit in {width} characters")
    return bytes(((value >> (6 * (width - 1 - i))) & 0x3F) + 0x30 for i in range(width))


def decode_value(chars: bytes) -> int:
    """The inverse of :func:`encode_value`; ``ValueError`` on characters outside 0x30..0x6F."""
    value = 0
    for c in chars:
        if not 0x30 <= c <= 0x6F:
            raise ValueError(f"character {c:#04x} is not a SCIP value character")
        value = (value << 6) | (c - 0x30)
    return value


def encode_values(values: npt.ArrayLike, width: int) -> bytes:
    """Many values, each in ``width`` characters (vectorised for whole scans)."""
    v = np.asarray(values, dtype=np.int64)
    if v.size and (v.min() < 0 or v.max() >= 1 << (6 * width)):
        raise ValueError(f"values do not fit in {width} characters")
    shifts = np.arange(width - 1, -1, -1, dtype=np.int64) * 6
    chars = ((v[:, None] >> shifts[None, :]) & 0x3F) + 0x30
    return chars.astype(np.uint8).tobytes()


def decode_values(data: bytes, width: int) -> tuple[IntArray, BoolArray]:
    """Values of ``width`` characters each, and a mask of those holding invalid characters."""
    if len(data) % width:
        raise ValueError(f"{len(data)} characters are not a multiple of {width}")
    raw = np.frombuffer(data, dtype=np.uint8).reshape(-1, width).astype(np.int64) - 0x30
    bad: BoolArray = np.asarray(((raw < 0) | (raw > 63)).any(axis=1))
    values = raw[:, 0]
    for k in range(1, width):
        values = (values << 6) | raw[:, k]
    return values, bad


def encode_data_lines(payload: bytes, line_length: int = DATA_LINE_LENGTH) -> list[bytes]:
    """Split a data payload into lines of ``line_length`` characters plus checksums."""
    return [
        with_checksum(payload[i : i + line_length]) for i in range(0, len(payload), line_length)
    ]


# --- timestamps ---------------------------------------------------------------------------


class TimestampUnwrapper:
    """Turns the 24-bit millisecond counter into a monotonic count across wraps.

    A step back of more than half the range is a wrap; a small one is jitter and kept.
    """

    def __init__(self) -> None:
        self._last: int | None = None
        self._offset = 0

    def unwrap(self, raw: int) -> int:
        raw %= TIMESTAMP_MODULUS
        if self._last is not None:
            if raw - self._last < -TIMESTAMP_MODULUS // 2:
                self._offset += TIMESTAMP_MODULUS
            elif raw - self._last > TIMESTAMP_MODULUS // 2 and self._offset:
                self._offset -= TIMESTAMP_MODULUS
        self._last = raw
        return raw + self._offset

    def reset(self) -> None:
        self._last = None
        self._offset = 0


# --- requests -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Request:
    """One command line as a sensor reads it."""

    command: bytes
    params: bytes
    tag: bytes

    @property
    def echo(self) -> bytes:
        """The line as it is echoed back (tag included)."""
        return self.command + self.params + (b";" + self.tag if self.tag else b"")


def encode_command(command: str, params: str = "", tag: str = "") -> bytes:
    """``CMD[params][;tag]\\n``; the tag (≤ 16 printable chars) comes back in the echo."""
    tag_b = tag.encode("ascii")
    if not _TAG_RE.match(tag_b):
        raise ValueError(f"invalid tag {tag!r}")
    line = command.encode("ascii") + params.encode("ascii")
    if b"\n" in line or b";" in line:
        raise ValueError(f"invalid command {line!r}")
    return line + (b";" + tag_b if tag_b else b"") + b"\n"


def md_command(
    start: int = 0,
    end: int = 1080,
    cluster: int = 1,
    interval: int = 0,
    count: int = 0,
    *,
    intensity: bool = False,
    tag: str = "",
) -> bytes:
    """An MD (or ME with ``intensity``) request; ``count`` 0 streams until QT."""
    if not (0 <= start <= end <= 9999 and 0 <= cluster <= 99):
        raise ValueError("start/end/cluster out of range")
    if not (0 <= interval <= 9 and 0 <= count <= 99):
        raise ValueError("interval/count out of range")
    params = f"{start:04d}{end:04d}{cluster:02d}{interval:d}{count:02d}"
    return encode_command("ME" if intensity else "MD", params, tag)


def parse_request(line: bytes) -> Request | None:
    """A received command line (without LF), or ``None`` if it is not one."""
    line = line.rstrip(b"\r")
    body, sep, tag = line.partition(b";")
    if sep and not _TAG_RE.match(tag):
        return None
    if body.startswith(b"%"):
        command, params = body[:3], body[3:]
    else:
        command, params = body[:2], body[2:]
    if len(command) < 2 or not command.lstrip(b"%").isalpha() or not command.isupper():
        return None
    if not all(0x20 <= c <= 0x7E for c in params):
        return None
    return Request(command, params, tag)


# --- replies ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Reply:
    """One reply block: echo, status and payload lines (checksums already verified).

    ``bad_lines`` lists payload lines of a scan whose checksum failed; they are kept at
    full length so the scan decoder can mark exactly the steps they hold as corrupt.
    """

    echo: bytes
    status: bytes
    lines: tuple[bytes, ...] = ()
    timestamp: int | None = None
    bad_lines: tuple[int, ...] = ()

    @property
    def request(self) -> Request:
        parsed = parse_request(self.echo)
        assert parsed is not None  # the parser only yields parsable echoes
        return parsed

    @property
    def command(self) -> bytes:
        return self.request.command

    @property
    def ok(self) -> bool:
        return self.status in (b"00", b"99")

    def raise_for_status(self, *ok: bytes) -> None:
        """Raise the typed error unless the status is in ``ok`` (default ``00``)."""
        if self.status not in (ok or (b"00",)):
            raise status_error(self.command, self.status)


def encode_reply(
    echo: bytes, status: bytes, lines: Sequence[bytes] = (), timestamp: int | None = None
) -> bytes:
    """A whole reply as a sensor sends it; ``lines`` must already carry checksums."""
    parts = [echo, with_checksum(status)]
    if timestamp is not None:
        parts.append(with_checksum(encode_value(timestamp % TIMESTAMP_MODULUS, 4)))
    parts.extend(lines)
    return b"\n".join(parts) + b"\n\n"


def encode_key_value_line(key: str, value: str) -> bytes:
    """``KEY:value;C`` — the checksum excludes the ``;``."""
    body = f"{key}:{value}".encode("ascii")
    return body + b";" + bytes((checksum(body),))


def encode_scan_reply(
    echo: bytes,
    status: bytes,
    timestamp: int,
    ranges_mm: npt.ArrayLike,
    intensities: npt.ArrayLike | None = None,
    width: int = 3,
) -> bytes:
    """A scan reply (MD/MS/ME/GD/GS/GE) with its timestamp and data lines."""
    r = np.asarray(ranges_mm, dtype=np.int64)
    if intensities is None:
        payload = encode_values(r, width)
    else:
        both = np.stack([r, np.asarray(intensities, dtype=np.int64)], axis=1).reshape(-1)
        payload = encode_values(both, 3)
    return encode_reply(echo, status, encode_data_lines(payload), timestamp)


@dataclass
class ParserStats:
    """What the stream parser had to throw away, for diagnostics."""

    replies: int = 0
    dropped_replies: int = 0
    dropped_lines: int = 0
    corrupt_data_lines: int = 0
    overflows: int = 0


def _line_ok(line: bytes) -> bool:
    return len(line) >= 2 and line[-1] == (sum(line[:-1]) & 0x3F) + 0x30


def _kv_line_ok(line: bytes) -> bool:
    return len(line) >= 3 and line[-2] == 0x3B and line[-1] == (sum(line[:-2]) & 0x3F) + 0x30


def _bad_shape(command: bytes, params: bytes, status: bytes, body: list[bytes]) -> bool:
    """Replies of known fixed shape (%ST: one code line, TM1: one time line) that differ."""
    if status != b"00":
        return False
    if command == b"%ST":
        return len(body) != 1 or not body[0][:3].isdigit()
    if command == b"TM":
        return len(body) != (1 if params == b"1" else 0)
    return False


def scan_geometry(request: Request) -> tuple[int, int, int, int] | None:
    """(start, end, cluster, characters per step) of a scan request, if well formed."""
    width = SCAN_COMMANDS.get(request.command)
    p = request.params
    if width is None or len(p) < 10 or not p[:10].isdigit():
        return None
    start, end, cluster = int(p[0:4]), int(p[4:8]), int(p[8:10])
    if end < start:
        return None
    return start, end, max(cluster, 1), width


def scan_length(request: Request) -> int | None:
    """How many data characters a scan reply to ``request`` carries."""
    geo = scan_geometry(request)
    if geo is None:
        return None
    start, end, cluster, width = geo
    return math.ceil((end - start + 1) / cluster) * width


class ScipParser:
    """Incremental SCIP reply parser for a byte stream chunked in any way.

    ``feed`` returns every reply completed by the new bytes. Nothing received raises: lines
    and replies that fail a checksum or make no sense are dropped and counted in ``stats``,
    and a reply whose first line is broken is searched for a later echo to resynchronise.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.stats = ParserStats()

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> list[Reply]:
        if b"\r" in data:
            data = data.replace(b"\r", b"")
        buf = self._buf
        buf += data
        out: list[Reply] = []
        start = 0
        while True:
            while start < len(buf) and buf[start] == 0x0A:
                start += 1
            end = buf.find(b"\n\n", start)
            if end < 0:
                break
            self._parse_block(bytes(buf[start:end]).split(b"\n"), out)
            start = end + 2
        del buf[:start]
        if len(buf) > _MAX_BLOCK:
            self.stats.overflows += 1
            self.stats.dropped_lines += buf.count(b"\n") + 1
            buf.clear()
        return out

    def _parse_block(self, lines: list[bytes], out: list[Reply]) -> None:
        if len(lines) > _MAX_LINES:
            self.stats.dropped_replies += 1
            self.stats.dropped_lines += len(lines)
            return
        for i in range(len(lines) - 1):
            reply = self._parse_reply(lines, i)
            if reply is not None:
                self.stats.dropped_lines += i
                self.stats.replies += 1
                out.append(reply)
                return
        self.stats.dropped_replies += 1
        self.stats.dropped_lines += len(lines)

    def _parse_reply(self, lines: list[bytes], i: int) -> Reply | None:
        request = parse_request(lines[i])
        if request is None:
            return None
        if request.command not in KNOWN_COMMANDS and len(lines) != i + 2:
            return None  # an unknown command's reply (0E) has no payload
        status_line = lines[i + 1]
        if len(status_line) != 3 or not _line_ok(status_line):
            return None
        status = status_line[:2]
        if not _STATUS_RE.match(status):
            return None
        if request.command not in KNOWN_COMMANDS and status not in (b"0E", b"0F"):
            return None  # a sensor answers commands it does not know only with 0E/0F
        body = lines[i + 2 :]
        command = request.command
        if command in SCAN_COMMANDS:
            carries_scan = status == b"99" or (status == b"00" and command[:1] == b"G")
            if carries_scan != bool(body):
                return None
            if body:
                return self._parse_scan(lines[i], request, status, body)
        if not all(_TEXT_RE.match(line) for line in body):
            return None
        # The 6-bit checksum misses some flips; the known shape of each reply catches more.
        if body and (command in _NO_BODY or status != b"00"):
            return None
        if command in KEY_VALUE_COMMANDS:
            if not all(_kv_line_ok(line) for line in body):
                return None
            return Reply(lines[i], status, tuple(line[:-2] for line in body))
        if not all(_line_ok(line) for line in body):
            return None
        if _bad_shape(command, request.params, status, body):
            return None
        return Reply(lines[i], status, tuple(line[:-1] for line in body))

    def _parse_scan(
        self, echo: bytes, request: Request, status: bytes, body: list[bytes]
    ) -> Reply | None:
        ts_line = body[0]
        if len(ts_line) != 5 or not _line_ok(ts_line):
            return None
        try:
            timestamp = decode_value(ts_line[:4])
        except ValueError:
            return None
        expected = scan_length(request)
        data = body[1:]
        if expected is None or sum(len(line) - 1 for line in data) != expected:
            return None
        full = DATA_LINE_LENGTH + 1
        last = data[-1] if data else b""
        if not data or not 2 <= len(last) <= full:
            return None
        head = b"".join(data[:-1])
        if len(head) != full * (len(data) - 1):
            return None
        bad: list[int] = []
        if head:
            # One vectorised pass over the full lines keeps a whole scan well under 0.2 ms.
            rows = np.frombuffer(head, dtype=np.uint8).reshape(-1, full)
            chars = rows[:, :-1]
            sums = chars.sum(axis=1, dtype=np.uint32)
            wrong = ((sums & 0x3F) + 0x30) != rows[:, -1]
            wrong |= (chars.min(axis=1) < 0x30) | (chars.max(axis=1) > 0x6F)
            if wrong.any():
                bad.extend(int(k) for k in np.flatnonzero(wrong))
        if not _line_ok(last) or min(last[:-1]) < 0x30 or max(last[:-1]) > 0x6F:
            bad.append(len(data) - 1)
        if bad:
            self.stats.corrupt_data_lines += len(bad)
        return Reply(
            echo,
            status,
            tuple(line[:-1] for line in data),
            timestamp,
            tuple(bad),
        )


# --- typed replies ------------------------------------------------------------------------


def key_values(reply: Reply) -> dict[str, str]:
    """``KEY:value`` lines of a VV/PP/II reply as a mapping."""
    out: dict[str, str] = {}
    for line in reply.lines:
        key, sep, value = line.decode("ascii", "replace").partition(":")
        if sep:
            out[key] = value
    return out


@dataclass(frozen=True)
class VersionInfo:
    """The VV reply: who made the sensor and what it runs."""

    vendor: str
    product: str
    firmware: str
    protocol: str
    serial: str

    @classmethod
    def from_reply(cls, reply: Reply) -> VersionInfo:
        reply.raise_for_status()
        kv = key_values(reply)
        return cls(
            kv.get("VEND", ""),
            kv.get("PROD", ""),
            kv.get("FIRM", ""),
            kv.get("PROT", ""),
            kv.get("SERI", ""),
        )


@dataclass(frozen=True)
class SensorParams:
    """The PP reply: range limits (mm) and angular geometry (steps)."""

    model: str
    dmin: int
    dmax: int
    ares: int
    amin: int
    amax: int
    afrt: int
    scan_rpm: int

    @classmethod
    def from_reply(cls, reply: Reply) -> SensorParams:
        reply.raise_for_status()
        kv = key_values(reply)
        try:
            ints = {k: int(kv[k]) for k in ("DMIN", "DMAX", "ARES", "AMIN", "AMAX", "AFRT", "SCAN")}
        except (KeyError, ValueError) as exc:
            raise ScipProtocolError(f"PP reply lacks a valid {exc}") from None
        params = cls(
            kv.get("MODL", ""),
            ints["DMIN"],
            ints["DMAX"],
            ints["ARES"],
            ints["AMIN"],
            ints["AMAX"],
            ints["AFRT"],
            ints["SCAN"],
        )
        if not (params.ares > 0 and params.amin <= params.amax and params.scan_rpm > 0):
            raise ScipProtocolError(f"PP values make no sense: {params}")
        if not 0 <= params.dmin < params.dmax:
            raise ScipProtocolError(f"PP range limits make no sense: {params}")
        return params

    def step_angle(self, step: float) -> float:
        """Radians of ``step``, 0 straight ahead, counter-clockwise positive."""
        return (step - self.afrt) * 2.0 * math.pi / self.ares

    @property
    def angle_resolution(self) -> float:
        return 2.0 * math.pi / self.ares

    @property
    def scan_rate(self) -> float:
        """Scans per second (one per revolution)."""
        return self.scan_rpm / 60.0


@dataclass(frozen=True)
class ScanData:
    """One decoded scan: raw millimetres, optional intensities, and the corrupt steps."""

    start: int
    end: int
    cluster: int
    remaining: int
    timestamp: int
    ranges_mm: IntArray
    corrupt: BoolArray
    intensities: IntArray | None = field(default=None)


def decode_scan(reply: Reply) -> ScanData:
    """The scan in an MD/MS/ME/GD/GS/GE reply (from :class:`ScipParser`)."""
    request = reply.request
    geo = scan_geometry(request)
    if geo is None or reply.timestamp is None:
        raise ScipProtocolError(f"not a scan reply: {reply.echo!r}")
    start, end, cluster, width = geo
    remaining = int(request.params[11:13]) if request.params[11:13].isdigit() else 0
    data = b"".join(reply.lines)
    values, corrupt = decode_values(data, 3 if width == 6 else width)
    if reply.bad_lines:
        char_bad = np.zeros(len(data), dtype=np.bool_)
        offset = 0
        bad = set(reply.bad_lines)
        for k, line in enumerate(reply.lines):
            if k in bad:
                char_bad[offset : offset + len(line)] = True
            offset += len(line)
        corrupt = corrupt | char_bad.reshape(-1, 3 if width == 6 else width).any(axis=1)
    intensities: IntArray | None = None
    if width == 6:
        intensities = values[1::2]
        values = values[0::2]
        corrupt = corrupt[0::2] | corrupt[1::2]
    return ScanData(start, end, cluster, remaining, reply.timestamp, values, corrupt, intensities)


def parse_time(reply: Reply) -> int:
    """The sensor time in a TM1 reply (ms, 24 bits)."""
    reply.raise_for_status()
    if not reply.lines or len(reply.lines[0]) != 4:
        raise ScipProtocolError("TM1 reply without a time line")
    try:
        return decode_value(reply.lines[0])
    except ValueError as exc:
        raise ScipProtocolError(str(exc)) from None


SENSOR_STATES = {
    0: "standby",
    1: "booting",
    2: "time adjustment",
    3: "single scan",
    4: "multi scan",
    5: "sleep",
    6: "waking up",
    900: "error",
}


def parse_sensor_state(reply: Reply) -> int:
    """The 3-digit state code of a %ST reply (000 standby … 004 multi scan, 900 error)."""
    reply.raise_for_status()
    if not reply.lines or not reply.lines[0][:3].isdigit():
        raise ScipProtocolError("%ST reply without a state line")
    return int(reply.lines[0][:3])


def sensor_state_name(code: int) -> str:
    if 100 <= code <= 199:
        return "moving to unstable"
    return SENSOR_STATES.get(code, f"unknown ({code:03d})")
