"""Topics, JSON schemas and the JSON encoding of everything a recording holds.

Scans use Foxglove's ``foxglove.LaserScan`` schema so a recording opens in Foxglove
Studio as a laser scan; what replay needs beyond it (the exact angle increment, the host
and sensor stamps, which beams were ``inf`` or ``nan``) rides in an extra ``carctl``
object that Foxglove ignores. Every payload is strict JSON (no ``Infinity``): non-finite
numbers are written as the strings ``"inf"``, ``"-inf"`` and ``"nan"`` and read back
exactly, so a replay sees bit-for-bit the floats the car saw.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from carctl.messages import DriveRequest, FloatArray, Scan, parse_limit
from carctl.pipeline.base import VehicleEstimate

SCAN = "/scan"
DRIVER = "/driver/output"
PARAMS = "/params"
CONTROL = "/control/status"
GAMEPAD = "/gamepad"
VESC = "/vesc"

_NUMBER_OR_TEXT: dict[str, Any] = {
    "type": ["number", "string"],
    "description": "a number; non-finite as the string inf, -inf or nan",
}


def _obj(title: str, description: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object", "properties": props}


_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}

LASER_SCAN_SCHEMA = _obj(
    "foxglove.LaserScan",
    "A single scan from a planar laser range-finder",
    {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of scan",
        },
        "frame_id": {"type": "string", "description": "Frame of reference"},
        "pose": {
            "type": "object",
            "title": "foxglove.Pose",
            "properties": {"position": _VEC3, "orientation": _QUAT},
            "description": "Origin of scan relative to frame of reference",
        },
        "start_angle": {"type": "number", "description": "Bearing of first point, in radians"},
        "end_angle": {"type": "number", "description": "Bearing of last point, in radians"},
        "ranges": {
            "type": "array",
            "items": {"type": "number"},
            "description": "Distance of detections from origin; invalid returns are 0",
        },
        "intensities": {
            "type": "array",
            "items": {"type": "number"},
            "description": "Intensity of detections",
        },
        "carctl": {
            "type": "object",
            "description": "carctl: what an exact replay needs (Foxglove ignores it)",
            "properties": {
                "step": {"type": "integer"},
                "stamp": {"type": "number", "description": "host clock, s"},
                "sensor_stamp": {"type": ["number", "null"], "description": "sensor, s"},
                "angle_increment": {"type": "number"},
                "range_min": {"type": "number"},
                "range_max": {"type": "number"},
                "inf": {"type": "array", "items": {"type": "integer"}},
                "nan": {"type": "array", "items": {"type": "integer"}},
            },
        },
    },
)

_REQUEST = {
    "type": ["object", "null"],
    "properties": {
        "speed": _NUMBER_OR_TEXT,
        "steering": _NUMBER_OR_TEXT,
        "stamp": _NUMBER_OR_TEXT,
        "speed_limit": _NUMBER_OR_TEXT,
        "limited_by": {"type": "string"},
    },
}

DRIVER_SCHEMA = _obj(
    "carctl.DriverOutput",
    "One pipeline step: the estimate the runtime passed, the driver's request or its fault",
    {
        "step": {"type": "integer", "description": "the scan message with the same step"},
        "driver": {"type": "string"},
        "estimate": {
            "type": "object",
            "properties": {
                "speed": _NUMBER_OR_TEXT,
                "steering": _NUMBER_OR_TEXT,
                "measured_speed": {
                    "type": ["number", "string", "null"],
                    "description": "the VESC's wheel speed, m/s (null: no fresh reading)",
                },
            },
        },
        "request": _REQUEST,
        "error": {"type": "string", "description": "why there is no request; empty if none"},
    },
)

PARAMS_SCHEMA = _obj(
    "carctl.Params",
    "Live parameters: the full set when recording starts, then each accepted change",
    {
        "kind": {"type": "string", "enum": ["snapshot", "change"]},
        "values": {"type": "object", "description": "group.name: value"},
    },
)

CONTROL_SCHEMA = _obj(
    "carctl.ControlStatus",
    "The control loop's mode and why, recorded when either changes",
    {
        "mode": {"type": "string"},
        "reason": {"type": "string"},
        "speed": _NUMBER_OR_TEXT,
        "steering": _NUMBER_OR_TEXT,
        "braking": {"type": "boolean"},
        "filters": {"type": "object"},
    },
)

GAMEPAD_SCHEMA = _obj(
    "carctl.GamepadState",
    "The gamepad as the runtime saw it: sticks -1..1, triggers 0..1, held buttons",
    {
        "connected": {"type": "boolean"},
        "stamp": {"type": "number"},
        "name": {"type": "string"},
        "left_x": {"type": "number"},
        "left_y": {"type": "number"},
        "right_x": {"type": "number"},
        "right_y": {"type": "number"},
        "left_trigger": {"type": "number"},
        "right_trigger": {"type": "number"},
        "buttons": {"type": "array", "items": {"type": "string"}},
    },
)

VESC_SCHEMA = _obj(
    "carctl.VescState",
    "One GET_VALUES reply in SI units",
    {
        k: {"type": "number"}
        for k in (
            "stamp",
            "erpm",
            "speed",
            "v_in",
            "motor_current",
            "input_current",
            "duty",
            "temp_fet",
            "temp_motor",
            "tachometer",
            "fault",
        )
    },
)

SCHEMAS: dict[str, dict[str, Any]] = {
    SCAN: LASER_SCAN_SCHEMA,
    DRIVER: DRIVER_SCHEMA,
    PARAMS: PARAMS_SCHEMA,
    CONTROL: CONTROL_SCHEMA,
    GAMEPAD: GAMEPAD_SCHEMA,
    VESC: VESC_SCHEMA,
}


def num(value: float) -> float | str:
    """A float as strict JSON allows it: finite as is, otherwise a string."""
    if math.isfinite(value):
        return value
    return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")


def unnum(value: object) -> float:
    """The inverse of :func:`num`; anything else is a malformed recording."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ValueError(f"expected a number, got {value!r}")
    return float(value)


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)  # built once, not per call


def dumps(obj: dict[str, Any]) -> bytes:
    return _ENCODER.encode(obj).encode("utf-8")


def stamp_ns(seconds: float) -> int:
    """A clock time as MCAP's unsigned nanoseconds (clamped at 0)."""
    return max(0, round(seconds * 1e9))


_MM_LIMIT = 65536  # mm: beyond every SCIP range of the UST-10LX (30 m)
_mm_text: list[str] = []


def _mm_table() -> list[str]:
    """JSON text of every whole-millimetre range (built once, ~4 MB)."""
    if not _mm_text:
        _mm_text.extend(repr(i / 1000.0) for i in range(_MM_LIMIT))
    return _mm_text


def _ranges_json(safe: FloatArray) -> str:
    """The ranges as JSON text; whole millimetres (what the Hokuyo client produces) come
    from a table, 5x faster than formatting floats, and read back as the very same floats."""
    if safe.size:
        mm = np.rint(safe * 1000.0)
        if mm.min() >= 0.0 and mm.max() < _MM_LIMIT and np.array_equal(mm / 1000.0, safe):
            text = ",".join(map(_mm_table().__getitem__, mm.astype(np.int64).tolist()))
            return f"[{text}]"
    return _ENCODER.encode(safe.tolist())


def encode_scan(scan: Scan, step: int, frame_id: str = "laser") -> bytes:
    r = scan.ranges
    finite = np.isfinite(r)
    if bool(finite.all()):
        safe = r
        inf: list[int] = []
        nan: list[int] = []
    else:
        safe = np.where(finite, r, 0.0)
        inf = np.flatnonzero(np.isposinf(r)).tolist()
        nan = np.flatnonzero(~finite & ~np.isposinf(r)).tolist()
    ns = stamp_ns(scan.stamp)
    msg = {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "frame_id": frame_id,
        "pose": {
            "position": {"x": 0.0, "y": 0.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
        "start_angle": scan.angle_min,
        "end_angle": scan.angle_max,
        "intensities": [],
        "carctl": {
            "step": step,
            "stamp": scan.stamp,
            "sensor_stamp": scan.sensor_stamp,
            "angle_increment": scan.angle_increment,
            "range_min": scan.range_min,
            "range_max": scan.range_max,
            "inf": inf,
            "nan": nan,
        },
    }
    head = _ENCODER.encode(msg)  # "ranges" spliced in last: key order means nothing in JSON
    return f'{head[:-1]},"ranges":{_ranges_json(safe)}}}'.encode()


def decode_scan(data: dict[str, Any]) -> tuple[int, Scan]:
    """A recorded scan as the driver saw it, and its step number."""
    extra = data["carctl"]
    ranges = np.asarray(data["ranges"], dtype=np.float64)
    if ranges.ndim != 1:
        raise ValueError("ranges must be a list of numbers")
    ranges[np.asarray(extra["inf"], dtype=np.int64)] = np.inf
    ranges[np.asarray(extra["nan"], dtype=np.int64)] = np.nan
    sensor = extra["sensor_stamp"]
    scan = Scan(
        ranges=ranges,
        angle_min=float(data["start_angle"]),
        angle_increment=float(extra["angle_increment"]),
        stamp=float(extra["stamp"]),
        range_min=float(extra["range_min"]),
        range_max=float(extra["range_max"]),
        sensor_stamp=None if sensor is None else float(sensor),
    )
    return int(extra["step"]), scan


def request_json(req: DriveRequest | None) -> dict[str, Any] | None:
    if req is None:
        return None
    return {
        "speed": num(req.speed),
        "steering": num(req.steering),
        "stamp": num(req.stamp),
        "speed_limit": num(req.speed_limit),
        "limited_by": req.limit_label,
    }


def encode_driver(
    step: int, driver: str, est: VehicleEstimate, req: DriveRequest | None, error: str
) -> bytes:
    measured = None if est.measured_speed is None else num(est.measured_speed)
    return dumps(
        {
            "step": step,
            "driver": driver,
            "estimate": {
                "speed": num(est.speed),
                "steering": num(est.steering),
                "measured_speed": measured,
            },
            "request": request_json(req),
            "error": error,
        }
    )


@dataclass(frozen=True)
class RecordedOutput:
    """A decoded ``/driver/output`` message."""

    step: int
    driver: str
    estimate: VehicleEstimate
    request: DriveRequest | None
    error: str


def decode_driver(data: dict[str, Any]) -> RecordedOutput:
    est = data["estimate"]
    measured = est.get("measured_speed")  # recordings before the field: no wheel speed
    r = data["request"]
    req = None
    if r is not None:
        limit, adjusted = parse_limit(str(r["limited_by"]))
        req = DriveRequest(
            speed=unnum(r["speed"]),
            steering=unnum(r["steering"]),
            stamp=unnum(r["stamp"]),
            speed_limit=unnum(r["speed_limit"]),
            limited_by=limit,
            adjusted=adjusted,
        )
    return RecordedOutput(
        step=int(data["step"]),
        driver=str(data["driver"]),
        estimate=VehicleEstimate(
            speed=unnum(est["speed"]),
            steering=unnum(est["steering"]),
            measured_speed=None if measured is None else unnum(measured),
        ),
        request=req,
        error=str(data["error"]),
    )


def encode_params(kind: str, values: dict[str, Any]) -> bytes:
    return dumps({"kind": kind, "values": values})
