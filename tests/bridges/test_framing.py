"""Framing (bridges/framing.py): the CRC is CRC-16/CCITT-FALSE (check value 0x29B1), COBS round-trips
and matches the published examples, and the streaming decoder returns every valid frame and nothing
invalid under random garbage, split reads, flipped bits, truncated and concatenated frames."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridges.errors import FrameError
from bridges.framing import (
    HEADER,
    MAX_PAYLOAD_BYTES,
    REJECT_REASONS,
    Frame,
    FrameDecoder,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    decode_frame,
    encode_frame,
    max_encoded_bytes,
)

PROPERTY = settings(max_examples=150, deadline=None, derandomize=True)

frames = st.builds(
    lambda seq, msg_type, payload: Frame(1, seq, msg_type, payload),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFF),
    st.binary(max_size=MAX_PAYLOAD_BYTES),
)


def _wire(frame: Frame) -> bytes:
    return encode_frame(frame.seq, frame.msg_type, frame.payload)


def _reference_crc(data: bytes) -> int:
    """Bit-by-bit CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def _feed_split(decoder: FrameDecoder, stream: bytes, cuts: list[int]) -> list[Frame]:
    out, last = [], 0
    for cut in sorted(set(c % (len(stream) + 1) for c in cuts)) + [len(stream)]:
        out += decoder.feed(stream[last:cut])
        last = cut
    return out


def test_crc_check_value_is_0x29b1():
    """The catalogue check value of CRC-16/CCITT-FALSE; the reflected MCRF4XX variant gives 0x6F91."""
    assert crc16_ccitt_false(b"123456789") == 0x29B1


@PROPERTY
@given(st.binary(max_size=300))
def test_crc_matches_a_bitwise_reference(data):
    assert crc16_ccitt_false(data) == _reference_crc(data)


@pytest.mark.parametrize(
    ("data", "encoded"),
    [
        (b"", b"\x01"),
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
        (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255))),
        (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    ],
)
def test_cobs_matches_the_published_examples(data, encoded):
    """The examples of Cheshire and Baker's COBS (as listed on Wikipedia's COBS page)."""
    assert cobs_encode(data) == encoded
    assert cobs_decode(encoded) == data


@PROPERTY
@given(st.binary(max_size=1200))
def test_cobs_round_trips_without_zero_bytes(data):
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + len(data) // 254 + 1
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize("bad", [b"\x05\x11\x22", b"\x03\x11\x00\x01", b"\x00"])
def test_cobs_decode_refuses_malformed_input(bad):
    with pytest.raises(FrameError) as err:
        cobs_decode(bad)
    assert err.value.reason == "cobs"


@PROPERTY
@given(frames)
def test_frames_round_trip(frame):
    wire = _wire(frame)
    assert wire.endswith(b"\x00") and 0 not in wire[:-1]
    assert len(wire) == HEADER.size + len(frame.payload) + 2 + 1 + 1  # COBS adds one byte below 254
    assert decode_frame(wire[:-1]) == frame


def test_frame_size_limit():
    encode_frame(0, 0, bytes(MAX_PAYLOAD_BYTES))
    with pytest.raises(ValueError, match="exceeds the frame limit"):
        encode_frame(0, 0, bytes(MAX_PAYLOAD_BYTES + 1))
    with pytest.raises(ValueError):
        encode_frame(1 << 16, 0)
    assert len(encode_frame(0, 0, bytes(MAX_PAYLOAD_BYTES))) - 1 == max_encoded_bytes()


@PROPERTY
@given(
    st.lists(st.tuples(frames, st.binary(max_size=300)), max_size=8),
    st.lists(st.integers(0, 10_000), max_size=12),
)
def test_stream_with_garbage_and_split_reads_yields_exactly_the_frames(items, cuts):
    """Frames separated by random garbage (each garbage run ended by a 0x00), the stream cut at random
    points: the decoder returns exactly the frames, in order, and counts one rejection per non-empty
    garbage piece."""
    stream, expected, garbage_pieces = b"", [], 0
    for frame, garbage in items:
        stream += garbage + b"\x00" + _wire(frame)
        garbage_pieces += sum(1 for piece in garbage.split(b"\x00") if piece)
        expected.append(frame)
    decoder = FrameDecoder()
    assert _feed_split(decoder, stream, cuts) == expected
    assert decoder.rejected_count == garbage_pieces
    assert set(decoder.rejected) <= set(REJECT_REASONS)
    assert decoder.pending_bytes == 0


@PROPERTY
@given(st.lists(frames, min_size=1, max_size=10), st.lists(st.integers(0, 10_000), max_size=8))
def test_concatenated_frames_in_one_read_all_come_out(items, cuts):
    stream = b"".join(_wire(f) for f in items)
    decoder = FrameDecoder()
    assert decoder.feed(stream) == items
    decoder2 = FrameDecoder()
    assert _feed_split(decoder2, stream, cuts) == items
    assert decoder.rejected_count == decoder2.rejected_count == 0


@PROPERTY
@given(
    st.lists(frames, min_size=1, max_size=8),
    st.lists(st.integers(0, 1 << 30), min_size=1, max_size=6),
    st.lists(st.integers(0, 10_000), max_size=6),
)
def test_flipped_bits_never_give_a_wrong_frame(items, flips, cuts):
    """Flip random bits of a stream of frames: every decoded frame is one of the sent frames, in order,
    and every frame whose bytes and whose preceding delimiter are untouched is decoded."""
    wires = [_wire(f) for f in items]
    stream = bytearray(b"".join(wires))
    positions = sorted({p % (8 * len(stream)) for p in flips})
    for p in positions:
        stream[p >> 3] ^= 1 << (p & 7)
    hit = {p >> 3 for p in positions}
    spans, start = [], 0
    for w in wires:
        spans.append((start, start + len(w)))
        start += len(w)
    intact = []
    for i, (a, b) in enumerate(spans):
        prev_delimiter_ok = i == 0 or (spans[i - 1][1] - 1) not in hit
        if prev_delimiter_ok and not any(a <= h < b for h in hit):
            intact.append(items[i])
    decoded = _feed_split(FrameDecoder(), bytes(stream), cuts)
    it = iter(items)
    assert all(any(d == f for f in it) for d in decoded), "a decoded frame is not a sent frame in order"
    for frame in intact:
        assert frame in decoded


@PROPERTY
@given(frames, frames, st.integers(1, 1000))
def test_truncated_frame_is_rejected_and_the_next_one_decoded(first, second, cut):
    wire = _wire(first)
    keep = cut % (len(wire) - 1)  # drop at least one byte before the delimiter
    decoder = FrameDecoder()
    out = decoder.feed(wire[:keep] + b"\x00" + _wire(second))
    assert out == [second]
    assert decoder.rejected_count == (1 if keep else 0)


def test_datagram_flush_drops_an_unterminated_frame():
    """A datagram whose final 0x00 was lost must not swallow the next datagram's frame."""
    decoder = FrameDecoder()
    assert decoder.feed(_wire(Frame(1, 1, 2, b"abc"))[:-1]) == []
    decoder.flush()
    assert decoder.rejected == {"unterminated": 1}
    assert decoder.feed(_wire(Frame(1, 2, 2, b"def"))) == [Frame(1, 2, 2, b"def")]


def test_rejection_reasons_are_counted():
    decoder = FrameDecoder()
    good = _wire(Frame(1, 7, 9, b"payload"))
    other_version = encode_frame(7, 9, b"payload", version=2)
    bad_crc = bytearray(good)
    bad_crc[6] ^= 0x01  # a payload byte (not a COBS code byte)
    run = b"\x01" * (max_encoded_bytes() + 10)
    out = decoder.feed(b"\x01\x00" + other_version + bytes(bad_crc) + b"\x05\x11\x00" + run + b"\x00" + good)
    assert out == [Frame(1, 7, 9, b"payload")]
    assert decoder.rejected == {"short": 1, "version": 1, "crc": 1, "cobs": 1, "oversize": 1}


def test_a_stream_without_delimiters_does_not_grow_the_buffer():
    decoder = FrameDecoder()
    for _ in range(100):
        decoder.feed(b"\x07" * 1000)
    assert decoder.pending_bytes <= max_encoded_bytes()
    assert decoder.feed(b"\x00" + _wire(Frame(1, 1, 1, b""))) == [Frame(1, 1, 1, b"")]
    assert decoder.rejected == {"oversize": 1}
