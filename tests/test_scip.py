"""SCIP 2.0 codec: docs/protocols.md byte examples, round trips and a parser that never breaks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carctl.hw import scip
from carctl.hw.scip import Reply, ScipParser

UST_PP = scip.encode_reply(
    b"PP",
    b"00",
    [
        scip.encode_key_value_line(k, v)
        for k, v in [
            ("MODL", "UST-10LX"),
            ("DMIN", "20"),
            ("DMAX", "30000"),
            ("ARES", "1440"),
            ("AMIN", "0"),
            ("AMAX", "1080"),
            ("AFRT", "540"),
            ("SCAN", "2400"),
        ]
    ],
)


def scan_bytes(
    ranges: np.ndarray, timestamp: int = 1234, echo: bytes = b"MD0000108001000"
) -> bytes:
    return scip.encode_scan_reply(echo, b"99", timestamp, ranges)


def sample_ranges(seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 30001, 1081)


def stream_of_replies() -> tuple[bytes, list[Reply]]:
    parts = [
        scip.encode_reply(b"QT", b"00"),
        UST_PP,
        scip.encode_reply(b"BM", b"02"),
        scip.encode_reply(b"MD0000108001000", b"00"),
        scan_bytes(sample_ranges(1), 100),
        scan_bytes(sample_ranges(2), 125),
    ]
    data = b"".join(parts)
    replies = ScipParser().feed(data)
    assert len(replies) == len(parts)
    return data, replies


# --- docs/protocols.md examples---------------------------------------------------------------


def test_checksum_examples() -> None:
    assert scip.with_checksum(b"00") == b"00P"
    assert scip.with_checksum(b"99") == b"99b"


def test_value_examples() -> None:
    assert scip.encode_value(5432, 3) == b"1Dh"
    assert scip.decode_value(b"1Dh") == 5432
    assert scip.encode_value(16_000_000, 4) == b"m2@0"
    assert scip.decode_value(b"m2@0") == 16_000_000


def test_md_request_example() -> None:
    assert scip.md_command(0, 1080, 1, 0, 0) == b"MD0000108001000\n"
    assert scip.encode_command("QT") == b"QT\n"
    assert scip.encode_command("VV", tag="abc") == b"VV;abc\n"
    with pytest.raises(ValueError):
        scip.encode_command("VV", tag="x" * 17)


def test_full_ust_scan_is_3243_chars_in_51_lines() -> None:
    reply = scan_bytes(sample_ranges())
    lines = reply.split(b"\n")
    data_lines = lines[3:-2]
    assert [len(line) - 1 for line in data_lines] == [64] * 50 + [43]
    assert sum(len(line) - 1 for line in data_lines) == 3243
    assert 3300 < len(reply) < 3500


def test_key_value_checksum_excludes_semicolon() -> None:
    line = scip.encode_key_value_line("DMIN", "20")
    assert line[:-1] == b"DMIN:20;"
    assert line[-1] == scip.checksum(b"DMIN:20")


def test_ust_pp_gives_geometry() -> None:
    (reply,) = ScipParser().feed(UST_PP)
    params = scip.SensorParams.from_reply(reply)
    assert (params.dmin, params.dmax, params.ares, params.afrt) == (20, 30000, 1440, 540)
    assert params.step_angle(0) == pytest.approx(-math.radians(135))
    assert params.step_angle(1080) == pytest.approx(math.radians(135))
    assert params.angle_resolution == pytest.approx(math.radians(0.25))
    assert params.scan_rate == pytest.approx(40.0)


def test_pp_without_keys_is_a_protocol_error() -> None:
    (reply,) = ScipParser().feed(
        scip.encode_reply(b"PP", b"00", [scip.encode_key_value_line("MODL", "X")])
    )
    with pytest.raises(scip.ScipProtocolError):
        scip.SensorParams.from_reply(reply)


# --- status codes ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("status", "kind"),
    [
        (b"0E", scip.UnknownCommandError),
        (b"0F", scip.UnknownCommandError),
        (b"0M", scip.SensorUnstableError),
        (b"10", scip.CommandDeniedError),
        (b"50", scip.HardwareFaultError),
        (b"97", scip.HardwareFaultError),
        (b"04", scip.CommandParameterError),
        (b"98", scip.ScipStatusError),
    ],
)
def test_status_codes_are_typed(status: bytes, kind: type[Exception]) -> None:
    (reply,) = ScipParser().feed(scip.encode_reply(b"GD0000108001", status))
    with pytest.raises(kind) as info:
        reply.raise_for_status()
    assert isinstance(info.value, scip.ScipStatusError)
    assert info.value.status == status


def test_bm_already_on_is_accepted_when_asked() -> None:
    (reply,) = ScipParser().feed(scip.encode_reply(b"BM", b"02"))
    reply.raise_for_status(b"00", b"02")
    with pytest.raises(scip.ScipStatusError):
        reply.raise_for_status()


# --- values and scans -----------------------------------------------------------------------


@given(st.sampled_from([2, 3, 4]), st.data())
def test_value_round_trip(width: int, data: st.DataObject) -> None:
    value = data.draw(st.integers(0, (1 << (6 * width)) - 1))
    encoded = scip.encode_value(value, width)
    assert len(encoded) == width
    assert all(0x30 <= c <= 0x6F for c in encoded)
    assert scip.decode_value(encoded) == value


@given(st.sampled_from([2, 3]), st.lists(st.integers(0, 4095), max_size=200))
def test_values_round_trip(width: int, values: list[int]) -> None:
    decoded, bad = scip.decode_values(scip.encode_values(values, width), width)
    assert decoded.tolist() == values
    assert not bad.any()


def test_value_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError):
        scip.encode_value(4096, 2)
    with pytest.raises(ValueError):
        scip.decode_value(b"\x20")


def test_scan_decodes_ranges_and_timestamp() -> None:
    ranges = sample_ranges()
    (reply,) = ScipParser().feed(scan_bytes(ranges, 777))
    scan = scip.decode_scan(reply)
    assert scan.timestamp == 777
    assert (scan.start, scan.end, scan.cluster, scan.remaining) == (0, 1080, 1, 0)
    assert np.array_equal(scan.ranges_mm, ranges)
    assert not scan.corrupt.any()


def test_me_scan_carries_intensities() -> None:
    ranges = sample_ranges()
    intens = np.arange(1081) % 4000
    data = scip.encode_scan_reply(b"ME0000108001000", b"99", 5, ranges, intens)
    (reply,) = ScipParser().feed(data)
    scan = scip.decode_scan(reply)
    assert np.array_equal(scan.ranges_mm, ranges)
    assert scan.intensities is not None
    assert np.array_equal(scan.intensities, intens)


def test_cluster_and_two_char_scans() -> None:
    values = np.arange(541) % 4096
    data = scip.encode_scan_reply(b"MS0000108002000", b"99", 9, values, width=2)
    (reply,) = ScipParser().feed(data)
    assert np.array_equal(scip.decode_scan(reply).ranges_mm, values)


def test_corrupt_data_line_marks_only_its_steps() -> None:
    ranges = sample_ranges()
    data = bytearray(scan_bytes(ranges))
    lines = bytes(data).split(b"\n")
    # flip a bit in the 11th data line (chars 640..703 -> steps 213..234 overlap)
    first_data = sum(len(line) + 1 for line in lines[:3])
    pos = first_data + 10 * 66 + 5
    data[pos] ^= 0x01
    parser = ScipParser()
    (reply,) = parser.feed(bytes(data))
    assert reply.bad_lines == (10,)
    scan = scip.decode_scan(reply)
    steps = np.flatnonzero(scan.corrupt)
    assert steps.min() == 640 // 3 and steps.max() == 703 // 3
    good = ~scan.corrupt
    assert np.array_equal(scan.ranges_mm[good], ranges[good])
    assert parser.stats.corrupt_data_lines == 1


def test_crlf_lines_are_accepted() -> None:
    data = scan_bytes(sample_ranges()).replace(b"\n", b"\r\n")
    (reply,) = ScipParser().feed(data)
    assert np.array_equal(scip.decode_scan(reply).ranges_mm, sample_ranges())


def test_tm1_and_state_replies() -> None:
    tm = scip.encode_reply(b"TM1", b"00", [scip.with_checksum(scip.encode_value(4242, 4))])
    st_reply = scip.encode_reply(b"%ST", b"00", [scip.with_checksum(b"004")])
    r1, r2 = ScipParser().feed(tm + st_reply)
    assert scip.parse_time(r1) == 4242
    assert scip.parse_sensor_state(r2) == 4
    assert scip.sensor_state_name(4) == "multi scan"
    assert scip.sensor_state_name(150) == "moving to unstable"


def test_vv_reply() -> None:
    lines = [
        scip.encode_key_value_line("VEND", "Hokuyo"),
        scip.encode_key_value_line("FIRM", "1.2"),
    ]
    (reply,) = ScipParser().feed(scip.encode_reply(b"VV", b"00", lines))
    info = scip.VersionInfo.from_reply(reply)
    assert info.vendor == "Hokuyo" and info.firmware == "1.2"


def test_request_parsing() -> None:
    req = scip.parse_request(b"MD0000108001000;t1")
    assert req == scip.Request(b"MD", b"0000108001000", b"t1")
    assert req.echo == b"MD0000108001000;t1"
    pct = scip.parse_request(b"%ST")
    assert pct is not None and pct.command == b"%ST"
    assert scip.parse_request(b"\x00\xff") is None
    assert scip.parse_request(b"md") is None


# --- timestamps -----------------------------------------------------------------------------


def test_timestamp_unwraps_across_the_24_bit_wrap() -> None:
    u = scip.TimestampUnwrapper()
    top = scip.TIMESTAMP_MODULUS
    seq = [top - 50, top - 25, 0, 25, 20, 50]
    assert [u.unwrap(t) for t in seq] == [top - 50, top - 25, top, top + 25, top + 20, top + 50]


@given(st.integers(0, 2**40), st.lists(st.integers(0, 2**22), min_size=1, max_size=50))
def test_timestamp_unwrap_recovers_monotonic_time(start: int, steps: list[int]) -> None:
    u = scip.TimestampUnwrapper()
    first = u.unwrap(start % scip.TIMESTAMP_MODULUS)
    t = start
    for dt in steps:
        t += dt
        assert u.unwrap(t % scip.TIMESTAMP_MODULUS) - first == t - start


# --- the stream parser ----------------------------------------------------------------------


def test_several_replies_in_one_read() -> None:
    _, replies = stream_of_replies()
    assert [r.status for r in replies] == [b"00", b"00", b"02", b"00", b"99", b"99"]


@given(st.lists(st.integers(1, 400), max_size=60))
def test_any_chunking_gives_the_same_replies(cuts: list[int]) -> None:
    data, expected = stream_of_replies()
    parser = ScipParser()
    got: list[Reply] = []
    pos = 0
    for n in cuts:
        got += parser.feed(data[pos : pos + n])
        pos += n
    got += parser.feed(data[pos:])
    assert got == expected
    assert parser.stats.dropped_lines == 0


def test_byte_by_byte() -> None:
    data, expected = stream_of_replies()
    parser = ScipParser()
    got = [r for i in range(len(data)) for r in parser.feed(data[i : i + 1])]
    assert got == expected


def _matches_original(reply: Reply, originals: list[Reply]) -> bool:
    """Every checksum-verified line of ``reply`` is exactly as sent (a reply cut short by
    truncation may lack its last lines: SCIP replies carry no length)."""
    for orig in originals:
        if (reply.status, reply.timestamp) != (orig.status, orig.timestamp):
            continue
        if len(reply.lines) > len(orig.lines):
            continue
        bad = set(reply.bad_lines)
        pairs = zip(reply.lines, orig.lines[: len(reply.lines)], strict=True)
        if all(a == b for k, (a, b) in enumerate(pairs) if k not in bad):
            return True
    return False


def _present_in(reply: Reply, raw: bytes) -> bool:
    """The reply's verified lines, with their checksums, really occur in the input."""
    kv = reply.command in scip.KEY_VALUE_COMMANDS
    bad = set(reply.bad_lines)
    lines = [
        (line + b";" + bytes((scip.checksum(line),))) if kv else scip.with_checksum(line)
        for k, line in enumerate(reply.lines)
        if k not in bad
    ]
    return all(part in raw for part in [scip.with_checksum(reply.status), *lines])


@settings(max_examples=300)
@given(st.data())
def test_low_bit_flips_never_yield_wrong_data_and_resync(data: st.DataObject) -> None:
    stream, originals = stream_of_replies()
    corrupted = bytearray(stream)
    pos = data.draw(st.integers(0, len(stream) - 1))
    corrupted[pos] ^= 1 << data.draw(st.integers(0, 5))
    parser = ScipParser()
    tail = scan_bytes(sample_ranges(9), 999)
    got = parser.feed(bytes(corrupted) + b"\n\n" + tail)
    for reply in got[:-1]:
        assert _matches_original(reply, originals)
    assert got[-1] == ScipParser().feed(tail)[0]


@settings(max_examples=300)
@given(st.data())
def test_many_bit_flips_never_raise_and_resync(data: st.DataObject) -> None:
    stream, _ = stream_of_replies()
    corrupted = bytearray(stream)
    flips = data.draw(st.lists(st.integers(0, len(stream) * 8 - 1), min_size=1, max_size=40))
    for bit in flips:
        corrupted[bit // 8] ^= 1 << (bit % 8)
    parser = ScipParser()
    tail = scan_bytes(sample_ranges(9), 999)
    got = parser.feed(bytes(corrupted) + b"\n\n" + tail)
    for reply in got[:-1]:
        assert _present_in(reply, bytes(corrupted).replace(b"\r", b""))
    assert got[-1] == ScipParser().feed(tail)[0]


@settings(max_examples=300)
@given(st.binary(max_size=3000), st.sampled_from([b"\n", b"\n\n"]))
def test_garbage_never_raises_and_resyncs(garbage: bytes, sep: bytes) -> None:
    parser = ScipParser()
    got = parser.feed(garbage + sep + UST_PP)
    assert got, "the valid reply after the garbage must come through"
    assert got[-1] == ScipParser().feed(UST_PP)[0]
    for reply in got[:-1]:
        assert _present_in(reply, garbage.replace(b"\r", b""))


@settings(max_examples=200)
@given(st.data())
def test_truncated_replies_are_dropped_then_resync(data: st.DataObject) -> None:
    stream, originals = stream_of_replies()
    cut = data.draw(st.integers(0, len(stream)))
    parser = ScipParser()
    got = parser.feed(stream[:cut] + b"\n\n" + UST_PP)
    assert got[-1] == ScipParser().feed(UST_PP)[0]
    for reply in got[:-1]:
        assert _matches_original(reply, originals)


def test_endless_garbage_without_newlines_does_not_grow_the_buffer() -> None:
    parser = ScipParser()
    for _ in range(20):
        assert parser.feed(b"x" * 10_000) == []
    assert len(parser._buf) <= 40_000
    assert parser.stats.overflows >= 1
    assert parser.feed(b"\n\n" + UST_PP)[-1].status == b"00"
