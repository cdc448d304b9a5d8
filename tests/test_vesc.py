"""VESC codec (docs/protocols.md frames, round trips, resync) and the client against the fake."""

from __future__ import annotations

import asyncio
import math
import os
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from carctl.clock import MonotonicClock
from carctl.config import CarConfig
from carctl.hw import vesc_codec as codec
from carctl.hw.vesc import VescClient, VescState
from carctl.messages import MotorCommand
from carctl.sim.fake_vesc import Battery, FakeVesc, MotorDemand, PlantReadings, SimplePlant
from tests.ticks import eventually

FW5 = codec.FirmwareVersion(5, 3, "FOCBOX")

# --- docs/protocols.md examples---------------------------------------------------------------


def test_crc_check_value() -> None:
    assert codec.crc16(b"123456789") == 0x31C3


@pytest.mark.parametrize(
    ("payload", "frame"),
    [
        (codec.get_values(), "02 01 04 40 84 03"),
        (codec.fw_version(), "02 01 00 00 00 03"),
        (codec.alive(), "02 01 1E F3 FF 03"),
        (codec.set_servo_pos(0.5), "02 03 0C 01 F4 E9 CB 03"),
        (codec.set_rpm(4614), "02 05 08 00 00 12 06 07 FA 03"),
    ],
)
def test_example_frames(payload: bytes, frame: str) -> None:
    raw = bytes.fromhex(frame)
    assert codec.encode_frame(payload) == raw
    assert codec.FrameDecoder().feed(raw) == [payload]


def test_current_commands_scale_by_1000() -> None:
    assert codec.set_current(1.5) == bytes((6,)) + (1500).to_bytes(4, "big", signed=True)
    assert codec.set_current_brake(20.0) == bytes((7,)) + (20000).to_bytes(4, "big")


def test_long_frame_layout() -> None:
    payload = bytes(300)
    raw = codec.encode_frame(payload)
    assert raw[:3] == b"\x03\x01\x2c" and raw[-1] == 3
    assert codec.FrameDecoder().feed(raw) == [payload]


# --- firmware families ----------------------------------------------------------------------


def test_command_ids_by_firmware() -> None:
    legacy = codec.command_ids(codec.FirmwareVersion(2, 18))
    assert (legacy.set_servo_pos, legacy.alive, legacy.set_rpm) == (11, 29, 8)
    modern = codec.command_ids(codec.FirmwareVersion(3, 7))
    assert (modern.set_servo_pos, modern.alive) == (12, 30)
    assert codec.command_ids(codec.FirmwareVersion(6, 5)) == modern
    assert codec.set_servo_pos(0.5, legacy)[0] == 11


@pytest.mark.parametrize("version", [(3, 2), (1, 0), (0, 0)])
def test_unknown_old_firmware_is_refused(version: tuple[int, int]) -> None:
    fw = codec.FirmwareVersion(*version)
    with pytest.raises(codec.UnsupportedFirmware):
        codec.command_ids(fw)
    with pytest.raises(codec.UnsupportedFirmware):
        codec.values_length(fw)


@pytest.mark.parametrize(
    ("version", "length"),
    [
        ((2, 18), 56),
        ((3, 40), 59),
        ((3, 48), 65),
        ((3, 59), 65),
        ((3, 60), 73),
        ((5, 2), 73),
        ((5, 3), 74),
        ((6, 2), 74),
    ],
)
def test_values_layout_lengths(version: tuple[int, int], length: int) -> None:
    fw = codec.FirmwareVersion(*version)
    assert codec.values_length(fw) == length
    assert len(codec.encode_values(sample_values(), fw)) == length


def test_fw_version_reply() -> None:
    fw = codec.FirmwareVersion(5, 3, "FOCBOX", bytes(range(12)))
    assert codec.decode_fw_version(codec.encode_fw_version(fw)) == fw
    assert codec.decode_fw_version(bytes((0, 2, 18))) == codec.FirmwareVersion(2, 18)
    assert str(fw) == "5.03 FOCBOX"
    with pytest.raises(ValueError):
        codec.decode_fw_version(b"\x04\x01")


def sample_values(**kw: float) -> codec.Values:
    base = dict(
        temp_fet=31.5,
        temp_motor=40.1,
        motor_current=12.34,
        input_current=3.21,
        id_current=0.5,
        iq_current=12.0,
        duty=0.456,
        erpm=-12345.0,
        v_in=11.9,
        amp_hours=0.1234,
        amp_hours_charged=0.01,
        watt_hours=1.5,
        watt_hours_charged=0.1,
        tachometer=-98765,
        tachometer_abs=123456,
        fault=0,
        pid_pos=12.5,
        controller_id=3,
        temp_mos=(31.0, 32.0, 33.0),
        vd=1.25,
        vq=-2.5,
        status=1,
    )
    base.update(kw)
    return codec.Values(**base)  # type: ignore[arg-type]


def test_values_offsets_match_protocols() -> None:
    payload = codec.encode_values(sample_values(), FW5)
    assert payload[0] == 4
    assert int.from_bytes(payload[23:27], "big", signed=True) == -12345
    assert int.from_bytes(payload[27:29], "big", signed=True) == 119
    assert int.from_bytes(payload[45:49], "big", signed=True) == -98765
    assert payload[53] == 0 and payload[58] == 3 and payload[73] == 1


@pytest.mark.parametrize("version", [(3, 40), (3, 50), (4, 1), (5, 3)])
def test_values_round_trip(version: tuple[int, int]) -> None:
    fw = codec.FirmwareVersion(*version)
    v = codec.decode_values(codec.encode_values(sample_values(), fw), fw)
    assert v.erpm == -12345 and v.v_in == pytest.approx(11.9)
    assert v.motor_current == pytest.approx(12.34) and v.duty == pytest.approx(0.456)
    assert v.tachometer == -98765 and v.controller_id == 3
    assert (v.temp_mos is not None) == (version >= (3, 48))
    assert math.isnan(v.vd) == (version < (3, 60))
    assert (v.status is not None) == (version >= (5, 3))


def test_legacy_values_round_trip() -> None:
    fw = codec.FirmwareVersion(2, 18)
    v = codec.decode_values(codec.encode_values(sample_values(), fw), fw)
    assert v.erpm == -12345 and v.v_in == pytest.approx(11.9)
    assert v.temp_fet == pytest.approx(31.5) and math.isnan(v.temp_motor)


def test_longer_replies_are_accepted_and_short_ones_refused() -> None:
    future = codec.FirmwareVersion(7, 1)
    payload = codec.encode_values(sample_values(), future) + bytes(40)
    assert codec.decode_values(payload, future).erpm == -12345
    with pytest.raises(ValueError):
        codec.decode_values(payload[:60], FW5)


@given(
    st.floats(-1e5, 1e5, allow_nan=False),
    st.floats(0, 60, allow_nan=False),
    st.floats(-1, 1, allow_nan=False),
    st.integers(-(2**31), 2**31 - 1),
)
def test_values_round_trip_property(erpm: float, v_in: float, duty: float, tacho: int) -> None:
    v = sample_values(erpm=erpm, v_in=v_in, duty=duty, tachometer=tacho)
    out = codec.decode_values(codec.encode_values(v, FW5), FW5)
    assert out.erpm == round(erpm)
    assert out.v_in == pytest.approx(v_in, abs=0.051)
    assert out.duty == pytest.approx(duty, abs=0.00051)
    assert out.tachometer == tacho


@given(st.floats(-1e6, 1e6, allow_nan=False), st.floats(0, 1, allow_nan=False))
def test_command_round_trips(value: float, servo: float) -> None:
    assert codec.decode_command(codec.set_rpm(value)) == codec.Command("set_rpm", round(value))
    cur = codec.decode_command(codec.set_current(value / 1000))
    assert cur is not None and cur.value == pytest.approx(value / 1000, abs=0.0006)
    brake = codec.decode_command(codec.set_current_brake(abs(value) / 1000))
    assert brake is not None and brake.name == "set_current_brake"
    pos = codec.decode_command(codec.set_servo_pos(servo))
    assert pos is not None and pos.value == pytest.approx(servo, abs=0.0006)
    assert codec.decode_command(b"") is None
    assert codec.decode_command(b"\x08\x01") is None


# --- the frame decoder ----------------------------------------------------------------------

payloads = st.binary(min_size=1, max_size=600)


@given(st.lists(payloads, min_size=1, max_size=6), st.lists(st.integers(1, 300), max_size=40))
def test_round_trip_any_chunking(items: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(codec.encode_frame(p) for p in items)
    dec = codec.FrameDecoder()
    got: list[bytes] = []
    pos = 0
    for n in cuts:
        got += dec.feed(stream[pos : pos + n])
        pos += n
    got += dec.feed(stream[pos:])
    assert got == items
    assert dec.stats.crc_errors == 0 and dec.stats.garbage_bytes == 0


RESYNC_PAD = bytes(codec.DEFAULT_MAX_PAYLOAD + 8)  # completes any bogus header, holds no start


@settings(max_examples=300)
@given(st.binary(max_size=2000), payloads)
def test_garbage_then_resync(garbage: bytes, payload: bytes) -> None:
    dec = codec.FrameDecoder()
    got = dec.feed(garbage + codec.encode_frame(payload) + RESYNC_PAD)
    assert got[-1] == payload
    for p in got:
        assert 0 < len(p) <= codec.DEFAULT_MAX_PAYLOAD


@settings(max_examples=300)
@given(st.lists(payloads, min_size=1, max_size=4), st.data())
def test_bit_flips_never_yield_a_wrong_frame(items: list[bytes], data: st.DataObject) -> None:
    stream = bytearray(b"".join(codec.encode_frame(p) for p in items))
    flips = data.draw(st.lists(st.integers(0, len(stream) * 8 - 1), min_size=1, max_size=8))
    for bit in flips:
        stream[bit // 8] ^= 1 << (bit % 8)
    tail = b"\x04tail"
    got = codec.FrameDecoder().feed(bytes(stream) + codec.encode_frame(tail) + RESYNC_PAD)
    assert got[-1] == tail
    for p in got[:-1]:
        assert p in items


@settings(max_examples=200)
@given(st.lists(payloads, min_size=1, max_size=4), st.integers(0, 4 * 606))  # 4 longest frames
@example(items=[b"\x00", b"F"], cut=10)  # b"F" completed by the next frame's 02 03 header
def test_truncation_then_resync(items: list[bytes], cut: int) -> None:
    stream = b"".join(codec.encode_frame(p) for p in items)
    cut %= len(stream) + 1
    got = codec.FrameDecoder().feed(stream[:cut] + codec.encode_frame(b"\x00ok") + RESYNC_PAD)
    assert got[-1] == b"\x00ok"
    for p in got[:-1]:
        assert p in items


def test_frame_cut_short_by_a_borrowed_header_keeps_the_next_frame() -> None:
    # The CRC of b"F" is 28 02, so "02 01 46 28" cut after its first CRC byte takes the
    # next frame's "02 03" as its CRC low byte and END: both frames must come out.
    assert codec.crc16(b"F") == 0x2802
    nxt = codec.encode_frame(b"\x00ok")
    stream = codec.encode_frame(b"\x00") + codec.encode_frame(b"F")[:4] + nxt
    dec = codec.FrameDecoder()
    assert dec.feed(stream) == [b"\x00", b"F", b"\x00ok"]
    assert dec.stats == codec.DecoderStats(frames=3, crc_errors=0, garbage_bytes=0)
    # and in step after it: the following frame and the pad's garbage are counted as such
    assert dec.feed(codec.encode_frame(b"\x04") + RESYNC_PAD) == [b"\x04"]
    assert dec.stats == codec.DecoderStats(frames=4, crc_errors=0, garbage_bytes=len(RESYNC_PAD))


def test_overlapping_frame_is_not_waited_for() -> None:
    # With only the next frame's first two bytes in, b"F" comes out at once: the decoder
    # never holds a valid frame back for an overlap that may still be arriving.
    dec = codec.FrameDecoder()
    assert dec.feed(codec.encode_frame(b"F")[:4] + codec.encode_frame(b"\x00ok")[:2]) == [b"F"]


def test_lost_end_byte_before_a_long_frame_keeps_the_long_frame() -> None:
    # A long frame's start byte 03 is also the END value, so a frame whose END byte was lost
    # ends on it and is accepted; the long frame starting there must still be decoded.
    long_payload = bytes(range(256)) + b"long frame"
    stream = codec.encode_frame(b"\x04")[:-1] + codec.encode_frame(long_payload)
    dec = codec.FrameDecoder()
    assert dec.feed(stream) == [b"\x04", long_payload]
    assert dec.stats == codec.DecoderStats(frames=2, crc_errors=0, garbage_bytes=0)


def test_a_stray_end_byte_does_not_hold_the_next_frame_back() -> None:
    # 03 before a short frame 02 LL reads as a long header of 0x02LL = 512+ bytes: the
    # decoder must not wait for them while the frame behind it is complete.
    reply = codec.encode_frame(codec.encode_values(sample_values(), FW5))
    dec = codec.FrameDecoder()
    assert dec.feed(b"\x03" + reply) == [reply[2:-3]]
    assert dec.stats == codec.DecoderStats(frames=1, crc_errors=0, garbage_bytes=1)
    # Fed a byte at a time, the frame comes out with its last byte, not 512 bytes later.
    first, last = codec.encode_frame(b"\x04"), codec.encode_frame(b"\x05")
    stream = first + b"\x03" + reply + last
    dec = codec.FrameDecoder()
    out = [dec.feed(stream[k : k + 1]) for k in range(len(stream))]
    assert out[len(first) + len(reply)] == [reply[2:-3]]
    assert [p for got in out for p in got] == [b"\x04", reply[2:-3], b"\x05"]
    assert dec.stats == codec.DecoderStats(frames=3, crc_errors=0, garbage_bytes=1)


LONG_600 = bytes(range(256)) * 2 + bytes(88)  # header 03 02 58: a short start byte inside


@pytest.mark.parametrize("chunk", [1, 64, 10_000])
def test_a_long_frame_whose_length_starts_like_a_short_frame_still_decodes(chunk: int) -> None:
    stream = codec.encode_frame(LONG_600) + codec.encode_frame(b"\x04")
    assert stream[1] == codec.SHORT_START
    dec = codec.FrameDecoder()
    got = [p for k in range(0, len(stream), chunk) for p in dec.feed(stream[k : k + chunk])]
    assert got == [LONG_600, b"\x04"]
    assert dec.stats == codec.DecoderStats(frames=2, crc_errors=0, garbage_bytes=0)


@pytest.mark.parametrize("chunk", [1, 64, 10_000])
@pytest.mark.parametrize("between", [[], [b"\x06"], [b"\x06", b"\x07xy"]])
def test_a_frame_after_a_stray_end_byte_that_lost_its_own_keeps_the_long_frame(
    chunk: int, between: list[bytes]
) -> None:
    # 03, then frames (the last of which lost its END byte), then a long frame: that frame
    # ends on the long frame's start byte, and the long frame, maybe still arriving, must be
    # waited for. Before, the wait for the stray byte's 512+ bytes made it complete.
    frames = [codec.encode_frame(p) for p in [*between, b"\x04ab"]]
    frames[-1] = frames[-1][:-1]
    tail = codec.encode_frame(LONG_600) + codec.encode_frame(b"\x05")
    stream = b"\x03" + b"".join(frames) + tail
    dec = codec.FrameDecoder()
    got = [p for k in range(0, len(stream), chunk) for p in dec.feed(stream[k : k + chunk])]
    assert got == [*between, b"\x04ab", LONG_600, b"\x05"]
    assert dec.stats.frames == len(between) + 3


BACK_TO_BACK = [
    codec.get_values(),
    b"F",  # CRC 28 02: a start byte in the CRC
    b"\x04\x00z",  # CRC 03 1D
    codec.alive(),
    codec.set_rpm(4614),
    bytes(range(256)) + bytes(44),  # a long frame
    # 64-byte frames: the long frame (length 02 3b) that the first one's END byte heads ends
    # on the last one's END byte, 575 bytes on; only its CRC tells it from a frame
    *[bytes(58) + bytes((k,)) for k in range(10)],
    codec.encode_fw_version(FW5),
    codec.encode_values(sample_values(), FW5),
]


@pytest.mark.parametrize("chunk", [1, 7, 64, 10_000])
def test_back_to_back_frames_decode_exactly(chunk: int) -> None:
    stream = b"".join(codec.encode_frame(p) for p in BACK_TO_BACK)
    dec = codec.FrameDecoder()
    got: list[bytes] = []
    for pos in range(0, len(stream), chunk):
        got += dec.feed(stream[pos : pos + chunk])
    assert got == BACK_TO_BACK
    assert dec.stats == codec.DecoderStats(frames=len(BACK_TO_BACK), crc_errors=0, garbage_bytes=0)


def test_valid_frame_overlapping_an_in_step_stream_is_ignored() -> None:
    # Build three frames so that the END byte of the first heads a valid long frame (03 02 01
    # ... crc 03) that runs into the third: the stream is in step, so that is chance.
    first, second = codec.encode_frame(b"\x04"), codec.encode_frame(b"\x05")
    head = bytes((codec.LONG_START,)) + (600).to_bytes(2, "big")  # the third frame's header
    body = bytes(range(256)) * 2
    covered = second[2:] + head + body[:506]  # the chance frame's payload, 0x0201 bytes
    assert len(covered) == 0x0201
    third_payload = body[:506] + codec.crc16(covered).to_bytes(2, "big") + b"\x03"
    third_payload += bytes(600 - len(third_payload))
    third = codec.encode_frame(third_payload)
    assert third.startswith(head)
    stream = first + second + third
    assert codec.FrameDecoder().feed(stream[len(first) - 1 :])[0] == covered
    dec = codec.FrameDecoder()
    assert dec.feed(stream) == [b"\x04", b"\x05", third_payload]
    assert dec.stats == codec.DecoderStats(frames=3, crc_errors=0, garbage_bytes=0)


def test_oversized_length_is_skipped() -> None:
    dec = codec.FrameDecoder(max_payload=64)
    frame = codec.encode_frame(b"\x04abc")
    assert dec.feed(b"\x03\xff\xff" + frame) == [b"\x04abc"]
    assert dec.stats.garbage_bytes == 3


# --- the fake's battery and plant -----------------------------------------------------------


def test_battery_sags_under_load_and_falls_with_use() -> None:
    b = Battery(cells=3, capacity_ah=2.0, internal_resistance=0.05)
    assert b.voltage(0.0) == pytest.approx(12.6)
    assert b.voltage(40.0) == pytest.approx(12.6 - 2.0)
    for _ in range(60):
        b.draw(60.0, 1.0)  # one minute at 60 A = 1 Ah of 2
    assert b.soc == pytest.approx(0.5)
    assert 10.5 < b.voltage(0.0) < 12.0
    assert b.amp_hours == pytest.approx(1.0)


class RecordingPlant:
    """A plant that remembers every demand (for command and timeout tests).

    The fake calls it for every command it takes and on every tick of its own simulation
    (``readings``, where it also decides its timeout): :meth:`until` looks again at each."""

    def __init__(self) -> None:
        self.demands: list[MotorDemand] = []
        self.servos: list[float] = []
        self.erpm = 0.0
        self.current = 0.0
        self._called = asyncio.Event()

    def apply(self, demand: MotorDemand) -> None:
        self.demands.append(demand)
        self._called.set()

    def set_servo(self, position: float) -> None:
        self.servos.append(position)
        self._called.set()

    def readings(self) -> PlantReadings:
        self._called.set()
        return PlantReadings(self.erpm, self.current)

    async def until(self, pred: Callable[[], bool], within: float = 2.0) -> None:
        async with asyncio.timeout(within):
            while not pred():
                self._called.clear()
                await self._called.wait()


# --- client against the fake ----------------------------------------------------------------


def make_client(port: str, **kw: float) -> VescClient:
    return VescClient(
        port, MonotonicClock(), CarConfig(), backoff_initial=0.02, backoff_max=0.1, **kw
    )


async def first_state(client: VescClient, within: float = 1.5) -> VescState:
    async with asyncio.timeout(within):
        return await client.state.next()


@pytest.fixture
async def plant_and_fake() -> AsyncIterator[tuple[RecordingPlant, FakeVesc]]:
    plant = RecordingPlant()
    fake = FakeVesc(plant, MonotonicClock(), timeout_msec=150, timeout_brake_current=3.0)
    await fake.start()
    yield plant, fake
    await fake.stop()


@pytest.mark.realtime
async def test_state_and_commands(plant_and_fake: tuple[RecordingPlant, FakeVesc]) -> None:
    plant, fake = plant_and_fake
    plant.erpm, plant.current = 6930.0, 10.0
    client = make_client(fake.port)
    await client.start()
    try:
        state = await first_state(client)
        assert client.firmware == fake.firmware
        assert state.erpm == 6930 and state.speed == pytest.approx(2.0)
        assert state.motor_current == pytest.approx(10.0)
        assert 10.0 < state.v_in <= 12.6 and state.fault == 0
        assert client.send(MotorCommand(servo=0.25, erpm=4614))
        assert client.send(MotorCommand(servo=0.75, brake_current=12.5))
        await plant.until(lambda: plant.servos[-1:] == [0.75])
    finally:
        await client.close()
        await client.close()
    assert plant.demands[-2:] == [MotorDemand("rpm", 4614), MotorDemand("brake", 12.5)]
    assert plant.servos[-2:] == [0.25, 0.75]


@pytest.mark.realtime
async def test_polls_at_least_20_hz(plant_and_fake: tuple[RecordingPlant, FakeVesc]) -> None:
    _, fake = plant_and_fake
    client = make_client(fake.port, poll_rate=50.0)
    await client.start()
    try:
        s0 = await first_state(client)
        for _ in range(10):  # ten newer states (more if one came while this one woke)
            last = await first_state(client)
        elapsed = last.stamp - s0.stamp
    finally:
        await client.close()
    assert 10 / elapsed >= 20.0


@pytest.mark.realtime
async def test_firmware_timeout_brakes_and_alive_resets_it(
    plant_and_fake: tuple[RecordingPlant, FakeVesc],
) -> None:
    plant, fake = plant_and_fake
    client = make_client(fake.port)
    await client.start()
    try:
        await first_state(client)
        client.send(MotorCommand(servo=0.5, erpm=3000))
        clock = MonotonicClock()
        for _ in range(5):  # ALIVE every 50 ms keeps the demand beyond the 150 ms timeout
            await clock.sleep(0.05)
            assert client.send_alive()
            last_alive = clock.now()
        assert not fake.timed_out and plant.demands[-1] == MotorDemand("rpm", 3000)
        await plant.until(lambda: fake.timed_out)  # GET_VALUES and servo don't count
        assert clock.now() - last_alive >= 0.15  # the fake took the ALIVE after it was sent
        assert plant.demands[-1] == MotorDemand("brake", 3.0)
        client.send(MotorCommand(servo=0.5, erpm=1000))
        await plant.until(lambda: plant.demands[-1] == MotorDemand("rpm", 1000))
        assert not fake.timed_out
    finally:
        await client.close()


@pytest.mark.realtime
async def test_timeout_without_brake_current_coasts() -> None:
    plant = RecordingPlant()
    fake = FakeVesc(plant, MonotonicClock(), timeout_msec=50)
    await fake.start()
    try:
        await plant.until(lambda: fake.timed_out)  # nobody ever commanded it
        assert plant.demands[-1] == MotorDemand("coast")
    finally:
        await fake.stop()


@pytest.mark.realtime
async def test_battery_sags_in_get_values() -> None:
    clock = MonotonicClock()
    plant = SimplePlant(clock)
    fake = FakeVesc(plant, clock, battery=Battery(internal_resistance=0.2))
    await fake.start()
    client = make_client(fake.port)
    await client.start()
    try:
        rest = await first_state(client)
        for _ in range(10):  # a command after each reading, as the control loop does
            client.send(MotorCommand(servo=0.5, erpm=30000))
            loaded = await first_state(client)
    finally:
        await client.close()
        await fake.stop()
    assert loaded is not None
    assert loaded.input_current > 1.0
    assert loaded.v_in < rest.v_in - 0.1
    assert loaded.tachometer > 0 and loaded.amp_hours > 0


@pytest.mark.realtime
async def test_legacy_firmware_uses_its_ids() -> None:
    plant = RecordingPlant()
    fake = FakeVesc(plant, MonotonicClock(), firmware=codec.FirmwareVersion(2, 18))
    await fake.start()
    client = make_client(fake.port)
    await client.start()
    try:
        plant.erpm = -500.0
        state = await first_state(client)
        assert state.erpm == -500
        client.send(MotorCommand(servo=0.6, erpm=100))
        await plant.until(lambda: plant.servos != [])
    finally:
        await client.close()
        await fake.stop()
    assert plant.servos == [0.6]
    assert fake.stats.unknown == 0


@pytest.mark.realtime
async def test_future_firmware_with_longer_replies() -> None:
    fake = FakeVesc(
        RecordingPlant(),
        MonotonicClock(),
        firmware=codec.FirmwareVersion(9, 9),
        extra_value_bytes=30,
    )
    await fake.start()
    client = make_client(fake.port)
    await client.start()
    try:
        assert (await first_state(client)).fault == 0
        assert client.stats.bad_replies == 0
    finally:
        await client.close()
        await fake.stop()


@pytest.mark.realtime
async def test_unsupported_firmware_is_reported_not_driven() -> None:
    plant = RecordingPlant()
    fake = FakeVesc(plant, MonotonicClock(), firmware=codec.FirmwareVersion(5, 3))
    fake.firmware = codec.FirmwareVersion(3, 2)  # claims a firmware we do not know
    await fake.start()
    client = make_client(fake.port)
    await client.start()
    try:
        await plant.until(lambda: "UnsupportedFirmware" in client.last_error)
        assert not client.connected
        assert not client.send(MotorCommand(servo=0.5, erpm=1000))
    finally:
        await client.close()
        await fake.stop()
    assert all(d.mode == "coast" for d in plant.demands)


@pytest.mark.realtime
async def test_garbage_on_the_line_is_skipped(
    plant_and_fake: tuple[RecordingPlant, FakeVesc],
) -> None:
    plant, fake = plant_and_fake
    plant.erpm = 1234.0
    client = make_client(fake.port)
    await client.start()
    try:
        await first_state(client)
        assert fake._master is not None
        for _ in range(5):  # junk between replies; the client reads on through it
            os.write(fake._master, b"\x02\x05junk\x03\xffnoise")
            state = await first_state(client)
        stats = client.decoder_stats
    finally:
        await client.close()
    assert state.erpm == 1234
    assert stats is not None and stats.garbage_bytes > 0


@pytest.mark.realtime
async def test_reconnects_when_the_pty_closes_and_returns(tmp_path: Path) -> None:
    link = tmp_path / "vesc"
    clock = MonotonicClock()
    plant = RecordingPlant()
    fake = FakeVesc(plant, clock, link=link)
    await fake.start()
    client = make_client(str(link), reply_timeout=0.2)
    await client.start()
    try:
        await first_state(client)
        await fake.stop()
        await eventually(lambda: not client.connected)  # the client sees the hang-up
        assert not client.send(MotorCommand(servo=0.5, erpm=10))
        plant.erpm = 777.0
        fake = FakeVesc(plant, clock, link=link)
        await fake.start()
        state = await first_state(client, 2.0)
        assert state.erpm == 777
        assert client.stats.connects == 2
    finally:
        await client.close()
        await fake.stop()
    await fake.stop()
