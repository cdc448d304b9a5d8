"""VESC/FOCBOX serial codec: packet framing, CRC-16/XMODEM, commands and GET_VALUES layouts.

Pure bytes in, values out: the serial client, the fake VESC on a pty, the fuzzer and the
benches share it. Command ids and the GET_VALUES layout depend on the firmware, so both are
chosen from the FW_VERSION reply, never assumed.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass, fields

SHORT_START = 0x02
LONG_START = 0x03
END = 0x03
DEFAULT_MAX_PAYLOAD = 1024


def crc16(data: bytes) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0, no reflection, no final xor); C-speed."""
    return binascii.crc_hqx(data, 0)


def encode_frame(payload: bytes) -> bytes:
    """``02 len payload crc 03`` up to 255 bytes, ``03 len16 payload crc 03`` above."""
    n = len(payload)
    if n == 0 or n > 0xFFFF:
        raise ValueError(f"payload length {n} out of range")
    crc = crc16(payload).to_bytes(2, "big")
    if n <= 0xFF:
        return bytes((SHORT_START, n)) + payload + crc + b"\x03"
    return bytes((LONG_START,)) + n.to_bytes(2, "big") + payload + crc + b"\x03"


@dataclass
class DecoderStats:
    frames: int = 0
    crc_errors: int = 0
    garbage_bytes: int = 0


class FrameDecoder:
    """Incremental frame decoder that resynchronises after garbage.

    On any inconsistency (bad length, CRC, end byte) it skips one byte and searches for the
    next start byte, so a valid frame following junk is not lost. A frame cut short can still
    pass by borrowing its last CRC or END byte from the next frame's header, which puts the
    decoder out of step; so where no valid frame follows an accepted one, a valid frame that
    starts in its last three bytes is decoded next. Only a frame already complete in the buffer
    counts: the END byte always reads as a long-frame start, and waiting for that length would
    hold back every frame. For the same reason a long-frame header still waiting for its bytes
    gives way to a complete frame starting right behind its start byte. Never raises on input.
    """

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        self._buf = bytearray()
        self._max = max_payload
        # The buffer starts with the END byte of a frame already given out, kept because it
        # may also start a long frame (see ``feed``): not garbage if it is skipped.
        self._held = False
        self.stats = DecoderStats()

    def reset(self) -> None:
        self._buf.clear()
        self._held = False

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        out: list[bytes] = []
        i = 0
        n = len(buf)
        # `last` is where the frame accepted last ends. A valid frame starts there when the
        # stream is in step, so finding none there is the sign of an overlap (a header cut
        # short cannot hide a complete one), and the frames' own path pays nothing for it.
        last = -1
        # A stray END byte before a short frame 02 LL reads as a long header of 512+ bytes;
        # waiting for them would hold the frame back for several polls, so a complete frame
        # right behind a waiting long header's start byte wins (``skipped``). Its bytes would
        # have completed a long frame behind it, which the overlap rule then finds; so from
        # there on, where an accepted frame may have lost its END byte and ends on the start
        # of a long frame still arriving, that END byte is kept for it (``after_skip``).
        skipped = after_skip = False
        held = self._held
        self._held = False
        mx = self._max
        stats = self.stats
        while i < n:
            total = _frame_at(buf, i, n, mx)
            if total > 0:
                header = 2 if buf[i] == SHORT_START else 3
                out.append(bytes(buf[i + header : i + total - 3]))
                stats.frames += 1
                i += total
                last = i
                after_skip = skipped
                continue
            garbage = not (held and i == 0)
            if i == last and (j := _overlapping(buf, i, n, mx)) >= 0:
                i = j
            elif i == last and after_skip and _frame_at(buf, i - 1, n, mx) == _INCOMPLETE:
                break
            elif total == _NOT_START:
                nxt = _next_start(buf, i + 1)
                stats.garbage_bytes += nxt - i
                i = nxt
            elif total == _INCOMPLETE:
                if buf[i] == LONG_START and i + 1 < n and _frame_at(buf, i + 1, n, mx) > 0:
                    stats.garbage_bytes += garbage
                    i += 1
                    skipped = True
                    continue
                break
            else:
                if total == _BAD_FRAME and garbage:
                    stats.crc_errors += 1
                stats.garbage_bytes += garbage
                i += 1
        if i == last and after_skip:
            i -= 1
            self._held = True
        elif i == 0 and held:
            self._held = True  # still waiting on the byte kept last time
        del buf[:i]
        return out


_NOT_START = -1
_INCOMPLETE = -2
_BAD_LENGTH = -3
_BAD_FRAME = -4


def _frame_at(buf: bytearray, i: int, n: int, max_payload: int) -> int:
    """Length of the complete, valid frame starting at ``i`` (start byte to END byte), or
    why there is none: not a start byte, too few bytes yet, a length out of range, or a
    CRC or END byte that fails."""
    start = buf[i]
    if start == SHORT_START:
        if n - i < 2:
            return _INCOMPLETE
        length, header = buf[i + 1], 2
    elif start == LONG_START:
        if n - i < 3:
            return _INCOMPLETE
        length, header = (buf[i + 1] << 8) | buf[i + 2], 3
    else:
        return _NOT_START
    if length == 0 or length > max_payload:
        return _BAD_LENGTH
    total = header + length + 3
    if n - i < total:
        return _INCOMPLETE
    p = i + header
    crc = (buf[p + length] << 8) | buf[p + length + 1]
    if buf[i + total - 1] != END or crc16(bytes(buf[p : p + length])) != crc:
        return _BAD_FRAME
    return total


def _overlapping(buf: bytearray, e: int, n: int, max_payload: int) -> int:
    """Start of a complete, valid frame among the 3 bytes before ``e`` (a frame's CRC and
    END bytes), or -1."""
    if n - e < 3:
        return -1  # the shortest frame from e - 3 ends at e + 3
    for j in range(e - 3, e):
        if _frame_at(buf, j, n, max_payload) > 0:
            return j
    return -1


def _next_start(buf: bytearray, i: int) -> int:
    a = buf.find(SHORT_START, i)
    b = buf.find(LONG_START, i)
    if a < 0 and b < 0:
        return len(buf)
    if a < 0:
        return b
    if b < 0:
        return a
    return min(a, b)


# --- firmware and command ids -------------------------------------------------------------


class UnsupportedFirmware(Exception):
    """A firmware whose command ids or value layout this codec does not know."""


@dataclass(frozen=True)
class FirmwareVersion:
    """The FW_VERSION reply: version, hardware name and UUID (older firmware omits both)."""

    major: int
    minor: int
    hw_name: str = ""
    uuid: bytes = b""

    @property
    def version(self) -> tuple[int, int]:
        return (self.major, self.minor)

    def __str__(self) -> str:
        name = f" {self.hw_name}" if self.hw_name else ""
        return f"{self.major}.{self.minor:02d}{name}"


@dataclass(frozen=True)
class CommandIds:
    """Command ids of one firmware family."""

    fw_version: int = 0
    get_values: int = 4
    set_duty: int = 5
    set_current: int = 6
    set_current_brake: int = 7
    set_rpm: int = 8
    set_pos: int = 9
    set_servo_pos: int = 12
    alive: int = 30


MODERN_IDS = CommandIds()
"""Firmware 3.07 and later."""

LEGACY_IDS = CommandIds(set_servo_pos=11, alive=29)
"""Firmware 2.x: the ids shift from 10 on."""


def command_ids(fw: FirmwareVersion) -> CommandIds:
    if fw.major == 2:
        return LEGACY_IDS
    if fw.version >= (3, 7):
        return MODERN_IDS
    raise UnsupportedFirmware(f"firmware {fw.major}.{fw.minor:02d} is not supported")


def values_length(fw: FirmwareVersion) -> int:
    """The shortest GET_VALUES payload this firmware sends (longer ones are accepted)."""
    if fw.major == 2:
        return 56
    v = fw.version
    if v < (3, 7):
        raise UnsupportedFirmware(f"firmware {fw.major}.{fw.minor:02d} is not supported")
    if v < (3, 48):
        return 59
    if v < (3, 60):
        return 65
    if v < (5, 3):
        return 73
    return 74


def decode_fw_version(payload: bytes) -> FirmwareVersion:
    if len(payload) < 3 or payload[0] != 0:
        raise ValueError("not a FW_VERSION reply")
    name, uuid = "", b""
    rest = payload[3:]
    if rest:
        raw_name, sep, tail = rest.partition(b"\x00")
        name = raw_name.decode("ascii", "replace")
        if sep and len(tail) >= 12:
            uuid = tail[:12]
    return FirmwareVersion(payload[1], payload[2], name, uuid)


def encode_fw_version(fw: FirmwareVersion) -> bytes:
    """The reply a VESC sends (fakes); firmware 2.x sends the version alone."""
    head = bytes((0, fw.major, fw.minor))
    if fw.major == 2:
        return head
    uuid = fw.uuid.ljust(12, b"\x00")[:12]
    return head + fw.hw_name.encode("ascii") + b"\x00" + uuid + b"\x00\x00"


# --- GET_VALUES ---------------------------------------------------------------------------

FAULT_NAMES = {
    0: "none",
    1: "over voltage",
    2: "under voltage",
    3: "DRV",
    4: "absolute over current",
    5: "FET over temperature",
    6: "motor over temperature",
}


def fault_name(code: int) -> str:
    return FAULT_NAMES.get(code, f"fault {code}")


@dataclass(frozen=True)
class Values:
    """A GET_VALUES reply in SI units; fields a firmware lacks are NaN / ``None``."""

    temp_fet: float
    temp_motor: float
    motor_current: float
    input_current: float
    id_current: float
    iq_current: float
    duty: float
    erpm: float
    v_in: float
    amp_hours: float
    amp_hours_charged: float
    watt_hours: float
    watt_hours_charged: float
    tachometer: int
    tachometer_abs: int
    fault: int
    pid_pos: float = math.nan
    controller_id: int = 0
    temp_mos: tuple[float, float, float] | None = None
    vd: float = math.nan
    vq: float = math.nan
    status: int | None = None


_MODERN = struct.Struct(">hhiiiihihiiiiiiBiB")
_MOS = struct.Struct(">hhh")
_VDQ = struct.Struct(">ii")
_LEGACY = struct.Struct(">7hiihihiiiiiiB")


def _i32(x: float, scale: float) -> int:
    return max(-(2**31), min(2**31 - 1, round(x * scale)))


def _i16(x: float, scale: float) -> int:
    return max(-(2**15), min(2**15 - 1, round(x * scale)))


def decode_values(payload: bytes, fw: FirmwareVersion) -> Values:
    """Decode a GET_VALUES payload (id byte first) by the firmware's layout."""
    need = values_length(fw)
    if len(payload) < need:
        raise ValueError(f"GET_VALUES payload of {len(payload)} bytes, need {need}")
    if fw.major == 2:
        t = _LEGACY.unpack_from(payload, 1)
        return Values(
            temp_fet=max(t[0:6]) / 10.0,
            temp_motor=math.nan,
            motor_current=t[7] / 100.0,
            input_current=t[8] / 100.0,
            id_current=math.nan,
            iq_current=math.nan,
            duty=t[9] / 1000.0,
            erpm=float(t[10]),
            v_in=t[11] / 10.0,
            amp_hours=t[12] / 1e4,
            amp_hours_charged=t[13] / 1e4,
            watt_hours=t[14] / 1e4,
            watt_hours_charged=t[15] / 1e4,
            tachometer=t[16],
            tachometer_abs=t[17],
            fault=t[18],
        )
    m = _MODERN.unpack_from(payload, 1)
    mos = None
    vd = vq = math.nan
    status = None
    if need >= 65:
        a, b, c = _MOS.unpack_from(payload, 59)
        mos = (a / 10.0, b / 10.0, c / 10.0)
    if need >= 73:
        d, q = _VDQ.unpack_from(payload, 65)
        vd, vq = d / 1000.0, q / 1000.0
    if need >= 74:
        status = payload[73]
    return Values(
        temp_fet=m[0] / 10.0,
        temp_motor=m[1] / 10.0,
        motor_current=m[2] / 100.0,
        input_current=m[3] / 100.0,
        id_current=m[4] / 100.0,
        iq_current=m[5] / 100.0,
        duty=m[6] / 1000.0,
        erpm=float(m[7]),
        v_in=m[8] / 10.0,
        amp_hours=m[9] / 1e4,
        amp_hours_charged=m[10] / 1e4,
        watt_hours=m[11] / 1e4,
        watt_hours_charged=m[12] / 1e4,
        tachometer=m[13],
        tachometer_abs=m[14],
        fault=m[15],
        pid_pos=m[16] / 1e6,
        controller_id=m[17],
        temp_mos=mos,
        vd=vd,
        vq=vq,
        status=status,
    )


def encode_values(v: Values, fw: FirmwareVersion, cmd_id: int = 4) -> bytes:
    """The GET_VALUES reply payload a VESC with firmware ``fw`` sends (fakes, tests)."""

    def nz(x: float) -> float:
        return 0.0 if math.isnan(x) else x

    if fw.major == 2:
        temps = [_i16(v.temp_fet, 10)] * 7
        body = _LEGACY.pack(
            *temps,
            _i32(v.motor_current, 100),
            _i32(v.input_current, 100),
            _i16(v.duty, 1000),
            _i32(v.erpm, 1),
            _i16(v.v_in, 10),
            _i32(v.amp_hours, 1e4),
            _i32(v.amp_hours_charged, 1e4),
            _i32(v.watt_hours, 1e4),
            _i32(v.watt_hours_charged, 1e4),
            v.tachometer,
            v.tachometer_abs,
            v.fault,
        )
        return bytes((cmd_id,)) + body
    need = values_length(fw)
    out = bytes((cmd_id,)) + _MODERN.pack(
        _i16(v.temp_fet, 10),
        _i16(nz(v.temp_motor), 10),
        _i32(v.motor_current, 100),
        _i32(v.input_current, 100),
        _i32(nz(v.id_current), 100),
        _i32(nz(v.iq_current), 100),
        _i16(v.duty, 1000),
        _i32(v.erpm, 1),
        _i16(v.v_in, 10),
        _i32(v.amp_hours, 1e4),
        _i32(v.amp_hours_charged, 1e4),
        _i32(v.watt_hours, 1e4),
        _i32(v.watt_hours_charged, 1e4),
        v.tachometer,
        v.tachometer_abs,
        v.fault,
        _i32(nz(v.pid_pos), 1e6),
        v.controller_id,
    )
    if need >= 65:
        mos = v.temp_mos or (v.temp_fet, v.temp_fet, v.temp_fet)
        out += _MOS.pack(*(_i16(t, 10) for t in mos))
    if need >= 73:
        out += _VDQ.pack(_i32(nz(v.vd), 1000), _i32(nz(v.vq), 1000))
    if need >= 74:
        out += bytes((v.status or 0,))
    return out


VALUE_FIELDS = tuple(f.name for f in fields(Values))


# --- commands -----------------------------------------------------------------------------


def get_values(ids: CommandIds = MODERN_IDS) -> bytes:
    return bytes((ids.get_values,))


def fw_version(ids: CommandIds = MODERN_IDS) -> bytes:
    return bytes((ids.fw_version,))


def alive(ids: CommandIds = MODERN_IDS) -> bytes:
    return bytes((ids.alive,))


def set_rpm(erpm: float, ids: CommandIds = MODERN_IDS) -> bytes:
    return struct.pack(">Bi", ids.set_rpm, _i32(erpm, 1))


def set_current(amps: float, ids: CommandIds = MODERN_IDS) -> bytes:
    return struct.pack(">Bi", ids.set_current, _i32(amps, 1000))


def set_current_brake(amps: float, ids: CommandIds = MODERN_IDS) -> bytes:
    return struct.pack(">Bi", ids.set_current_brake, _i32(amps, 1000))


def set_servo_pos(position: float, ids: CommandIds = MODERN_IDS) -> bytes:
    return struct.pack(">Bh", ids.set_servo_pos, _i16(min(1.0, max(0.0, position)), 1000))


@dataclass(frozen=True)
class Command:
    """A decoded request as a VESC sees it: ``name`` and its value in SI units."""

    name: str
    value: float = 0.0


def decode_command(payload: bytes, ids: CommandIds = MODERN_IDS) -> Command | None:
    """What a request payload asks for, or ``None`` if unknown or malformed."""
    if not payload:
        return None
    cid = payload[0]
    arg = payload[1:]
    if cid in (ids.fw_version, ids.get_values, ids.alive) and not arg:
        names = {ids.fw_version: "fw_version", ids.get_values: "get_values", ids.alive: "alive"}
        return Command(names[cid])
    scaled = {
        ids.set_rpm: ("set_rpm", 1.0),
        ids.set_current: ("set_current", 1000.0),
        ids.set_current_brake: ("set_current_brake", 1000.0),
        ids.set_duty: ("set_duty", 1e5),
    }
    if cid in scaled and len(arg) == 4:
        name, scale = scaled[cid]
        return Command(name, int.from_bytes(arg, "big", signed=True) / scale)
    if cid == ids.set_servo_pos and len(arg) == 2:
        return Command("set_servo_pos", int.from_bytes(arg, "big", signed=True) / 1000.0)
    return None
