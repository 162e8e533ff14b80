"""One frame format for every link: COBS-encoded, 0x00-delimited, CRC-16/CCITT-FALSE checked.

research/bridges.md sections 0 and 3.2. On the wire::

    wire  := COBS(body || crc16) 0x00
    body  := version:u8 | seq:u16 | type:u8 | payload          (little-endian)
    crc16 := CRC-16/CCITT-FALSE over body, little-endian       (binascii.crc_hqx(body, 0xFFFF))

COBS (consistent overhead byte stuffing, Cheshire and Baker 1999) removes every 0x00 from the encoded
frame, so 0x00 marks frame ends and a receiver resynchronises at the next 0x00 after any garbage. The
check value of the CRC is ``crc16_ccitt_false(b"123456789") == 0x29B1``; Klipper's ``crc16_ccitt`` is
the reflected CRC-16/MCRF4XX (0x6F91), a different code (bridges.md 3.1), so firmware must share that
check-value test.

The same frames travel over byte streams (serial) and datagrams (UDP: one or more whole frames per
datagram). :class:`FrameDecoder` takes bytes as they come: split reads, several frames in one read,
garbage between frames; it returns the valid frames and counts the rejected ones by reason.
"""

from __future__ import annotations

import binascii
import struct
from collections import Counter
from dataclasses import dataclass

from bridges.errors import FrameError

PROTOCOL_VERSION = 1
"""Version byte of the frames this package writes and accepts."""

HEADER = struct.Struct("<BHB")
"""Frame header: version (u8), sequence number (u16), message type (u8)."""

CRC_BYTES = 2
"""Length of the CRC trailer."""

SEQ_MODULUS = 1 << 16
"""Frame sequence numbers count modulo 2**16."""

MAX_PAYLOAD_BYTES = 240
"""Largest payload [bytes] by default. The frame is then at most 246 bytes before COBS and 248 on the
wire, so COBS adds exactly one byte and a frame fits a 256-byte device buffer (the APC220's, bridges.md
section 2). [choice]"""

REJECT_REASONS = ("cobs", "short", "crc", "version", "oversize", "unterminated")
"""Reasons a received frame is rejected, in the order they are checked: malformed COBS; shorter than
header and CRC; CRC mismatch; unknown version byte; longer than the size limit; a datagram's bytes that
ended before a 0x00 (:meth:`FrameDecoder.flush`)."""


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``: polynomial 0x1021, initial value 0xFFFF, not reflected, no final
    XOR; ``crc16_ccitt_false(b"123456789") == 0x29B1`` (stdlib ``binascii.crc_hqx``)."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data``: the result has no 0x00 byte and is at most ``len(data) // 254 + 1`` longer.

    Canonical form: a block of 254 non-zero bytes takes the code 0xFF, and none follows it at the end of
    the data (``cobs_encode(bytes(range(1, 255))) == b"\\xff" + bytes(range(1, 255))``).
    """
    data = bytes(data)
    if len(data) < 254:  # no block can fill 254 bytes: one code byte per zero-separated chunk
        return b"".join(bytes((len(chunk) + 1,)) + chunk for chunk in data.split(b"\x00"))
    out = bytearray()
    chunks = data.split(b"\x00")
    last = len(chunks) - 1
    for i, chunk in enumerate(chunks):
        full_blocks = 0
        while len(chunk) >= 254:
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
            full_blocks += 1
        if i < last or chunk or full_blocks == 0:
            out.append(len(chunk) + 1)
            out += chunk
    return bytes(out)


def cobs_decode(encoded: bytes) -> bytes:
    """Invert :func:`cobs_encode`.

    Raises:
        FrameError: reason ``"cobs"`` if ``encoded`` holds a 0x00 or a block runs past its end.
    """
    encoded = bytes(encoded)
    if 0 in encoded:
        raise FrameError("cobs", f"0x00 inside a COBS frame at byte {encoded.index(0)}")
    parts = []
    i, n = 0, len(encoded)
    while i < n:
        code = encoded[i]
        end = i + code
        if end > n:
            raise FrameError("cobs", f"COBS block at byte {i} runs {end - n} bytes past the frame end")
        parts.append(encoded[i + 1 : end])
        if code != 0xFF and end < n:  # a block shorter than 254 bytes ends at a zero, but the last
            parts.append(b"\x00")
        i = end
    return b"".join(parts)


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded frame."""

    version: int
    """Protocol version byte."""
    seq: int
    """Sequence number of the sender, 0..65535 (wraps)."""
    msg_type: int
    """Message type byte (each device defines its types, e.g. :class:`bridges.backpack.MsgType`)."""
    payload: bytes
    """Payload bytes (the message's fields, little-endian)."""


def encode_frame(
    seq: int, msg_type: int, payload: bytes = b"", *, version: int = PROTOCOL_VERSION, max_payload_bytes=None
) -> bytes:
    """The wire bytes of one frame: ``COBS(header | payload | crc16) 0x00``.

    Args:
        seq: sequence number, 0..65535 (reduce a counter with ``% SEQ_MODULUS``).
        msg_type: message type, 0..255.
        payload: message fields.
        version: protocol version byte.
        max_payload_bytes: size limit; :data:`MAX_PAYLOAD_BYTES` by default.

    Raises:
        ValueError: on a sequence number, type or version out of range, or a payload over the limit.
    """
    limit = MAX_PAYLOAD_BYTES if max_payload_bytes is None else max_payload_bytes
    if not 0 <= seq < SEQ_MODULUS:
        raise ValueError(f"seq = {seq!r} must lie in 0..{SEQ_MODULUS - 1}")
    if not 0 <= msg_type <= 0xFF or not 0 <= version <= 0xFF:
        raise ValueError(f"msg_type = {msg_type!r} and version = {version!r} must lie in 0..255")
    if len(payload) > limit:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the frame limit of {limit} bytes")
    body = HEADER.pack(version, seq, msg_type) + bytes(payload)
    return cobs_encode(body + crc16_ccitt_false(body).to_bytes(CRC_BYTES, "little")) + b"\x00"


def decode_frame(encoded: bytes, *, version: int = PROTOCOL_VERSION, max_payload_bytes=None) -> Frame:
    """Decode one frame's COBS bytes (without the 0x00 delimiter) and check it.

    Raises:
        FrameError: with the first failing reason of :data:`REJECT_REASONS`.
    """
    limit = MAX_PAYLOAD_BYTES if max_payload_bytes is None else max_payload_bytes
    raw = cobs_decode(encoded)
    if len(raw) < HEADER.size + CRC_BYTES:
        raise FrameError("short", f"frame of {len(raw)} bytes is shorter than header and CRC")
    body, crc = raw[:-CRC_BYTES], int.from_bytes(raw[-CRC_BYTES:], "little")
    if crc16_ccitt_false(body) != crc:
        raise FrameError("crc", f"CRC mismatch: frame carries 0x{crc:04X}, body gives 0x{crc16_ccitt_false(body):04X}")
    got_version, seq, msg_type = HEADER.unpack_from(body)
    if got_version != version:
        raise FrameError("version", f"frame version {got_version} is not the supported version {version}")
    payload = body[HEADER.size :]
    if len(payload) > limit:
        raise FrameError("oversize", f"payload of {len(payload)} bytes exceeds the limit of {limit} bytes")
    return Frame(got_version, seq, msg_type, payload)


def max_encoded_bytes(max_payload_bytes: int = MAX_PAYLOAD_BYTES) -> int:
    """Longest COBS encoding (without the delimiter) of a frame with ``max_payload_bytes`` of payload."""
    raw = HEADER.size + max_payload_bytes + CRC_BYTES
    return raw + raw // 254 + 1


class FrameDecoder:
    """Streaming decoder: bytes in, valid frames out, rejected frames counted by reason.

    Feed it whatever the transport returns. A frame split across reads is completed by a later
    :meth:`feed`; several frames in one read all come out; bytes between frames that are not a frame
    (garbage, a truncated frame) are rejected at the next 0x00 and counted, and decoding carries on with
    the frame after it. A run of bytes longer than the largest frame is dropped up to the next 0x00
    (reason ``"oversize"``), so a stream without delimiters cannot grow the buffer without bound. Empty
    frames (two 0x00 in a row) are skipped without counting: a sender may prefix a 0x00 to flush a
    receiver's partial frame.

    Args:
        version: protocol version to accept.
        max_payload_bytes: payload size limit; :data:`MAX_PAYLOAD_BYTES` by default.
    """

    def __init__(self, *, version: int = PROTOCOL_VERSION, max_payload_bytes: int = MAX_PAYLOAD_BYTES):
        self.version = version
        self.max_payload_bytes = max_payload_bytes
        self._max_encoded = max_encoded_bytes(max_payload_bytes)
        self._buffer = bytearray()
        self._skipping = False
        self.rejected: Counter[str] = Counter()
        """Rejected frames by reason (keys of :data:`REJECT_REASONS`)."""
        self.frames_decoded = 0
        """Valid frames returned so far."""

    @property
    def rejected_count(self) -> int:
        """Rejected frames, all reasons."""
        return sum(self.rejected.values())

    @property
    def pending_bytes(self) -> int:
        """Bytes of an unfinished frame held for the next :meth:`feed`."""
        return len(self._buffer)

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the frames they complete, in order."""
        frames: list[Frame] = []
        data = bytes(data)
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                self._hold(data[start:])
                return frames
            piece = data[start:end]
            start = end + 1
            if self._skipping:
                self._skipping = False
                continue
            if self._buffer:
                piece = bytes(self._buffer) + piece
                self._buffer.clear()
            if not piece:
                continue
            if len(piece) > self._max_encoded:
                self.rejected["oversize"] += 1
                continue
            try:
                frame = decode_frame(piece, version=self.version, max_payload_bytes=self.max_payload_bytes)
            except FrameError as err:
                self.rejected[err.reason] += 1
                continue
            self.frames_decoded += 1
            frames.append(frame)

    def flush(self) -> None:
        """Drop an unfinished frame (reason ``"unterminated"``): call at the end of each datagram, whose
        sender always ends it with 0x00, so that a datagram with a damaged delimiter does not swallow the
        first frame of the next one."""
        if self._buffer:
            self.rejected["unterminated"] += 1
            self._buffer.clear()
        self._skipping = False

    def _hold(self, part: bytes) -> None:
        if self._skipping or not part:
            return
        if len(self._buffer) + len(part) > self._max_encoded:
            self.rejected["oversize"] += 1
            self._buffer.clear()
            self._skipping = True
            return
        self._buffer += part
