"""Decoder speed: a full UST-10LX scan (SCIP, ~3.4 kB) and a VESC GET_VALUES frame.

Targets (issue 4): SCIP scan <= 0.2 ms, VESC frame <= 20 us. Run: python bench/decode_speed.py
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from carctl.hw import scip
from carctl.hw import vesc_codec as codec

SCIP_TARGET_MS = 0.2
VESC_TARGET_US = 20.0


def _best_per_call(fn: Callable[[], object], calls: int, repeats: int = 5) -> float:
    """Seconds per call, best of ``repeats`` runs (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best


def bench_scip(calls: int) -> float:
    ranges = np.random.default_rng(0).integers(20, 30000, 1081)
    raw = scip.encode_scan_reply(b"MD0000108001000", b"99", 123456, ranges)
    parser = scip.ScipParser()

    def once() -> object:
        (reply,) = parser.feed(raw)
        return scip.decode_scan(reply)

    assert np.array_equal(scip.decode_scan(parser.feed(raw)[0]).ranges_mm, ranges)
    return _best_per_call(once, calls)


def bench_vesc(calls: int) -> float:
    fw = codec.FirmwareVersion(5, 3)
    values = codec.Values(
        30.0, 35.0, 10.0, 2.0, 0.0, 10.0, 0.3, 12000.0, 12.1, 0.1, 0.0, 1.2, 0.0, 5000, 5000, 0
    )
    raw = codec.encode_frame(codec.encode_values(values, fw))
    decoder = codec.FrameDecoder()

    def once() -> object:
        (payload,) = decoder.feed(raw)
        return codec.decode_values(payload, fw)

    return _best_per_call(once, calls)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    scip_ms = bench_scip(args.calls) * 1e3
    vesc_us = bench_vesc(args.calls * 10) * 1e6
    ok = scip_ms <= SCIP_TARGET_MS and vesc_us <= VESC_TARGET_US
    if args.json:
        print(json.dumps({"scip_scan_ms": scip_ms, "vesc_frame_us": vesc_us, "ok": ok}))
    else:
        print(
            f"SCIP full scan (3372 B, 1081 steps): {scip_ms:.4f} ms  (target <= {SCIP_TARGET_MS})"
        )
        print(f"VESC GET_VALUES frame (80 B):       {vesc_us:.2f} us  (target <= {VESC_TARGET_US})")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
