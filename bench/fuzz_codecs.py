"""Fuzz both wire codecs with mutated frames: nothing may raise, nothing wrong may come out.

Each codec gets ``--frames`` mutated frames (default 1,000,000): bit flips, inserted,
deleted and duplicated bytes, truncation and spliced garbage, fed in random chunks, with
valid frames interleaved. Counted: crashes (must be 0), frames yielded, frames dropped, and
"invented" frames, yielded but absent from the input bytes (must be 0). VESC also counts
CRC-valid frames the mutations happened to build (CRC-16 of zeros is 0, so zero runs can).
Not part of the test suite. Run: nice python bench/fuzz_codecs.py [--frames N] [--seed S]
"""

from __future__ import annotations

import argparse
import random
import time
import traceback

import numpy as np

from carctl.hw import scip
from carctl.hw import vesc_codec as codec


def mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    for _ in range(rng.randint(1, 3)):
        kind = rng.randrange(6)
        if not b:
            b += bytes([rng.randrange(256)])
            continue
        i = rng.randrange(len(b))
        if kind == 0:
            b[i] ^= 1 << rng.randrange(8)
        elif kind == 1:
            b.insert(i, rng.randrange(256))
        elif kind == 2:
            del b[i]
        elif kind == 3:
            del b[i:]
        elif kind == 4:
            b[i:i] = rng.randbytes(rng.randint(1, 16))
        else:
            j = min(len(b), i + rng.randint(1, 16))
            b[i:i] = b[i:j]
    return bytes(b)


def scip_corpus() -> list[bytes]:
    rng = np.random.default_rng(1)
    kv = [scip.encode_key_value_line(k, v) for k, v in [("DMIN", "20"), ("DMAX", "30000")]]
    return [
        scip.encode_reply(b"QT", b"00"),
        scip.encode_reply(b"BM", b"02"),
        scip.encode_reply(b"PP", b"00", kv),
        scip.encode_reply(b"MD0000108001000", b"00"),
        scip.encode_reply(b"%ST", b"00", [scip.with_checksum(b"004")]),
        scip.encode_scan_reply(b"MD0000009901000", b"99", 77, rng.integers(0, 30000, 100)),
        scip.encode_scan_reply(b"MS0000009902000", b"99", 78, rng.integers(0, 4095, 50), width=2),
        scip.encode_scan_reply(b"MD0000108001000", b"99", 79, rng.integers(0, 30000, 1081)),
    ]


def vesc_corpus() -> list[bytes]:
    fw = codec.FirmwareVersion(5, 3, "FOCBOX", bytes(12))
    values = codec.Values(
        30.0, 35.0, 10.0, 2.0, 0.0, 10.0, 0.3, 12000.0, 12.1, 0.1, 0.0, 1.2, 0.0, 5000, 5000, 0
    )
    return [
        codec.get_values(),
        codec.fw_version(),
        codec.alive(),
        codec.set_rpm(4614),
        codec.set_servo_pos(0.5),
        codec.set_current_brake(10.0),
        codec.encode_fw_version(fw),
        codec.encode_values(values, fw),
        bytes(range(256)) * 2,  # a long frame
    ]


def fuzz_vesc(frames: int, rng: random.Random) -> dict[str, int]:
    corpus = vesc_corpus()
    sent = set(corpus)
    encoded = [codec.encode_frame(p) for p in corpus]
    dec = codec.FrameDecoder()
    crashes = yielded = foreign = invented = 0
    done = 0
    blob = b""
    while done < frames:
        batch = []
        for _ in range(100):
            k = rng.randrange(len(encoded))
            batch.append(mutate(rng, encoded[k]) if rng.random() < 0.8 else encoded[k])
        done += len(batch)
        window = blob[-2 * codec.DEFAULT_MAX_PAYLOAD :]
        blob = b"".join(batch)
        window += blob
        pos = 0
        while pos < len(blob):
            n = rng.randint(1, 512)
            try:
                out = dec.feed(blob[pos : pos + n])
            except Exception:
                crashes += 1
                traceback.print_exc()
                dec = codec.FrameDecoder()
                out = []
            pos += n
            yielded += len(out)
            for p in out:
                if p not in sent:
                    foreign += 1  # a CRC-valid frame the mutations built (e.g. zero runs)
                    if codec.encode_frame(p) not in window:
                        invented += 1
    return {
        "frames": done,
        "crashes": crashes,
        "yielded": yielded,
        "valid_but_not_sent": foreign,
        "invented": invented,
        "crc_rejects": dec.stats.crc_errors,
        "garbage_bytes": dec.stats.garbage_bytes,
    }


def fuzz_scip(frames: int, rng: random.Random) -> dict[str, int]:
    corpus = scip_corpus()
    weights = [4, 4, 4, 4, 4, 3, 3, 1]
    parser = scip.ScipParser()
    crashes = yielded = foreign = 0
    done = 0
    while done < frames:
        batch = []
        for _ in range(50):
            frame = rng.choices(corpus, weights)[0]
            batch.append(mutate(rng, frame) if rng.random() < 0.8 else frame)
        done += len(batch)
        blob = b"".join(batch)
        pos = 0
        while pos < len(blob):
            n = rng.randint(1, 2048)
            chunk = blob[pos : pos + n]
            try:
                out = parser.feed(chunk)
                for reply in out:
                    if reply.timestamp is not None:
                        scip.decode_scan(reply)
                    elif reply.command == b"PP":
                        scip.key_values(reply)
            except Exception:
                crashes += 1
                traceback.print_exc()
                parser = scip.ScipParser()
                out = []
            pos += n
            yielded += len(out)
            clean = blob.replace(b"\r", b"")
            for reply in out:
                if scip.with_checksum(reply.status) not in clean:
                    foreign += 1
    s = parser.stats
    return {
        "frames": done,
        "crashes": crashes,
        "yielded": yielded,
        "invented": foreign,
        "dropped_replies": s.dropped_replies,
        "corrupt_data_lines": s.corrupt_data_lines,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=1_000_000, help="mutated frames per codec")
    ap.add_argument("--seed", type=int, default=4)
    args = ap.parse_args()
    total_crashes = 0
    invented = 0
    for name, fn in (("VESC", fuzz_vesc), ("SCIP", fuzz_scip)):
        t0 = time.perf_counter()
        result = fn(args.frames, random.Random(args.seed))
        wall = time.perf_counter() - t0
        total_crashes += result["crashes"]
        invented += result["invented"]
        figures = ", ".join(f"{k} {v:,}" for k, v in result.items())
        print(f"{name}: {figures}; {wall:.1f} s ({result['frames'] / wall:,.0f} frames/s)")
    print("zero crashes" if total_crashes == 0 else f"{total_crashes} CRASHES")
    return 0 if total_crashes == 0 and invented == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
