"""The JY901B parser (bridges/jy901b.py): the frame format and scaling of research/bridges.md 1, and
property tests with random garbage, split reads, truncated frames and flipped bits: every valid frame is
decoded and nothing invalid is accepted. Where random bytes happen to form a frame with a known type and
a matching sum (the format cannot tell those from real frames), the example is discarded: the oracle is
a brute-force search for such windows in the stream."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from bridges.jy901b import (
    FRAME_BYTES,
    KNOWN_TYPES,
    FrameType,
    ImuFrame,
    Jy901bParser,
    accel_frame,
    angle_frame,
    checksum,
    encode,
    gyro_frame,
)

PROPERTY = settings(max_examples=150, deadline=None, derandomize=True)

int16 = st.integers(-32768, 32767)
frames = st.builds(
    lambda t, values: encode(t, values),
    st.sampled_from(sorted(KNOWN_TYPES)),
    st.tuples(int16, int16, int16, int16),
)


def _valid_windows(stream: bytes) -> list[int]:
    """Every offset where 11 bytes form a frame: 0x55, a known type, a matching sum (brute force)."""
    return [
        i
        for i in range(len(stream) - FRAME_BYTES + 1)
        if stream[i] == 0x55 and stream[i + 1] in KNOWN_TYPES and checksum(stream[i : i + 10]) == stream[i + 10]
    ]


def _feed_split(parser: Jy901bParser, stream: bytes, cuts: list[int]) -> list[bytes]:
    out, last = [], 0
    for cut in sorted({c % (len(stream) + 1) for c in cuts}) + [len(stream)]:
        out += [f.to_bytes() for f in parser.feed(stream[last:cut])]
        last = cut
    return out


def test_the_documented_frame_decodes_with_its_scaling():
    """Yaw +90 deg is 16384 (x 180 / 32768); the sum is the low byte of 0x55 + 0x53 + 0x40 = 0xE8: the
    test vector of docs/bridges.md."""
    from pathlib import Path

    text = " ".join((Path(__file__).resolve().parents[2] / "docs" / "bridges.md").read_text().split())
    line = next(x for x in text.split(". ") if x.startswith("Test vector, yaw +90 deg"))
    wire = bytes.fromhex(line.split("`")[1])
    assert wire == bytes.fromhex("55 53 00 00 00 00 00 40 00 00 e8")
    assert angle_frame(0.0, 0.0, math.pi / 2) == wire
    (frame,) = Jy901bParser().feed(wire)
    assert frame.frame_type == FrameType.ANGLE and frame.values == (0, 0, 16384, 0)
    assert frame.to_si()[2] == pytest.approx(math.pi / 2)


def test_si_values_round_trip_within_one_unit_and_saturate():
    g = 9.80665
    (acc,) = Jy901bParser().feed(accel_frame(0.5, -2.0, g, temperature_c=31.25))
    ax, ay, az, temp = acc.to_si()
    lsb = 16 * g / 32768
    assert abs(ax - 0.5) <= lsb / 2 and abs(ay + 2.0) <= lsb / 2 and abs(az - g) <= lsb / 2 and temp == 31.25
    (gyro,) = Jy901bParser().feed(gyro_frame(0.0, 0.0, -1.0))
    assert gyro.to_si()[2] == pytest.approx(-1.0, abs=math.radians(2000) / 32768)
    (sat,) = Jy901bParser().feed(gyro_frame(0.0, 0.0, 100.0))  # beyond 2000 deg/s: the sensor saturates
    assert sat.values[2] == 32767
    with pytest.raises(ValueError, match="int16"):
        encode(FrameType.ACCEL, (40000, 0, 0, 0))
    with pytest.raises(ValueError, match="no SI scaling"):
        ImuFrame(FrameType.TIME, bytes(8)).to_si()


@PROPERTY
@given(st.lists(frames, min_size=1, max_size=20), st.lists(st.integers(0, 10_000), max_size=25))
def test_clean_streams_split_anywhere_give_exactly_the_frames(sent, cuts):
    parser = Jy901bParser()
    assert _feed_split(parser, b"".join(sent), cuts) == sent
    assert parser.garbage_bytes == 0 and parser.pending_bytes == 0 and not parser.rejected


@PROPERTY
@given(
    st.lists(st.tuples(st.binary(max_size=40), frames), min_size=1, max_size=12),
    st.binary(max_size=40),
    st.lists(st.integers(0, 10_000), max_size=25),
)
def test_garbage_between_frames_is_skipped_and_every_frame_decoded(pieces, tail, cuts):
    stream, starts, garbage = b"", [], len(tail)
    for junk, frame in pieces:
        stream += junk
        starts.append(len(stream))
        stream += frame
        garbage += len(junk)
    stream += tail
    assume(_valid_windows(stream) == starts)  # no accidental frame in the garbage
    parser = Jy901bParser()
    assert _feed_split(parser, stream, cuts) == [f for _, f in pieces]
    assert parser.garbage_bytes + parser.pending_bytes == garbage
    assert parser.pending_bytes < FRAME_BYTES


@PROPERTY
@given(st.lists(frames, min_size=1, max_size=15), st.data())
def test_a_flipped_bit_rejects_its_frame_and_no_other(sent, data):
    """One flipped bit per damaged frame: the 8-bit sum changes by 2^k, so the frame is refused (or, with
    the header hit, skipped); every untouched frame still decodes."""
    damaged = data.draw(st.sets(st.integers(0, len(sent) - 1)))
    stream, starts, kept = b"", [], []
    for i, frame in enumerate(sent):
        if i in damaged:
            bit = data.draw(st.integers(0, 8 * FRAME_BYTES - 1))
            frame = bytearray(frame)
            frame[bit // 8] ^= 1 << (bit % 8)
            frame = bytes(frame)
        else:
            starts.append(len(stream))
            kept.append(frame)
        stream += frame
    assume(_valid_windows(stream) == starts)
    cuts = data.draw(st.lists(st.integers(0, 10_000), max_size=10))
    assert _feed_split(Jy901bParser(), stream, cuts) == kept


@PROPERTY
@given(st.lists(st.tuples(frames, st.integers(1, FRAME_BYTES - 1), frames), min_size=1, max_size=8))
def test_a_truncated_frame_does_not_swallow_the_next(triples):
    stream, starts, expected = b"", [], []
    for whole, cut, after in triples:
        for frame in (whole[:cut], after):
            if frame is after:
                starts.append(len(stream))
                expected.append(after)
            stream += frame
    assume(_valid_windows(stream) == starts)
    assert [f.to_bytes() for f in Jy901bParser().feed(stream)] == expected


def test_unknown_types_and_bad_sums_are_counted_and_the_buffer_stays_bounded():
    parser = Jy901bParser()
    bad_sum = bytearray(angle_frame(0.1, 0.2, 0.3))
    bad_sum[-1] ^= 0xFF
    unknown = encode(0x60, (1, 2, 3, 4))
    good = gyro_frame(0.0, 0.0, 0.5)
    assert [f.to_bytes() for f in parser.feed(bytes(bad_sum) + unknown + good)] == [good]
    assert parser.rejected == {"checksum": 1, "type": 1}
    parser.feed(b"\x55" * 5000 + bytes(range(256)) * 20)
    assert parser.pending_bytes < FRAME_BYTES


def test_two_flips_that_cancel_pass_the_8_bit_sum():
    """The format's limit (why the IMU stays on the STM32's own UART, and the radio carries CRC-16 frames):
    +1 in one data byte and -1 in another leave the sum unchanged."""
    frame = bytearray(encode(FrameType.ANGLE, (0x0100, 0, 0, 0)))  # D0L = 0x00, D0H = 0x01
    frame[2] ^= 0x01  # D0L 0x00 -> 0x01: +1
    frame[3] ^= 0x01  # D0H 0x01 -> 0x00: -1
    (decoded,) = Jy901bParser().feed(bytes(frame))
    assert decoded.values[0] == 0x0001  # a wrong value, accepted
