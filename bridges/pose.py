"""The arm's tip pose as a camera tracker sends it: one UDP datagram per pose, and the host's reader.

The lab tracks a marker on the arm's tip with a depth camera (research/bridges.md 5: a RealSense-class
camera and a fiducial); the tracker process sends each pose as it computes it. Each datagram is one
frame of :mod:`bridges.framing` of type :data:`POSE_TYPE` with the body :data:`POSE_BODY`: the tracker's
timestamp, the marker id, a tracked flag, the position [m] and the orientation (unit quaternion x, y, z,
w) in the lab frame. :class:`PoseSource` is the host's end (a ros2_control Sensor): it listens, checks
each pose and keeps the newest. The emulated arm (:mod:`bridges.emulators.arm`) sends the softsim
arm's tip this way.
"""

from __future__ import annotations

import math
import struct
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from bridges.errors import ConfigError
from bridges.framing import SEQ_MODULUS, FrameDecoder, encode_frame
from bridges.transport import Transport, open_transport

POSE_TYPE = 0xA0
"""Message type of a pose frame."""

POSE_BODY = struct.Struct("<QBB3f4f")
"""POSE (38 bytes): time_us u64 (the tracker's clock), marker_id u8, flags u8 (:data:`POSE_TRACKED`),
x, y, z f32 [m], qx, qy, qz, qw f32 (lab frame)."""

POSE_TRACKED = 0x01
"""Flag: the marker was seen in this image (otherwise the pose is the tracker's last and is ignored)."""

UNIT_TOLERANCE = 1e-3
"""Largest | |q| - 1 | accepted (float32 rounding is about 1e-7)."""


def encode_pose(seq: int, time_s: float, position, orientation, *, marker_id: int = 0, tracked: bool = True) -> bytes:
    """The datagram of one pose.

    Args:
        seq: frame sequence number (0..65535).
        time_s: the tracker's time of the image [s] (whole microseconds on the wire).
        position: x, y, z [m], lab frame.
        orientation: unit quaternion x, y, z, w.
        marker_id: the marker (0..255).
        tracked: whether the marker was seen.
    """
    body = POSE_BODY.pack(
        max(0, round(time_s * 1e6)),
        marker_id,
        POSE_TRACKED if tracked else 0,
        *(float(v) for v in position),
        *(float(v) for v in orientation),
    )
    return encode_frame(seq % SEQ_MODULUS, POSE_TYPE, body)


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One accepted pose."""

    time_s: float
    """The tracker's time of the image [s]."""
    received_s: float
    """The host clock when it arrived [s]."""
    marker_id: int
    position: tuple[float, float, float]
    """x, y, z [m], lab frame."""
    orientation: tuple[float, float, float, float]
    """Unit quaternion x, y, z, w."""


class PoseSource:
    """The host's reader of a pose stream.

    Args:
        transport: a URL to listen on (``udp://0.0.0.0:5006``), or an open datagram transport (the caller's).
        marker_id: the marker to follow (the tip's); poses of markers not followed are counted and ignored.
        markers: further marker ids to follow (e.g. markers along the arm); :meth:`fresh` takes the id.
        clock: monotonic time source [s].
        max_age_s: :meth:`fresh` returns None once the newest pose arrived longer ago than this [s]
            (0.1 s: a few frames of a 30-60 Hz camera [choice]).

    Raises:
        ConfigError: if the URL cannot be opened, or ``max_age_s`` is not a positive number.
    """

    def __init__(
        self,
        transport: Transport | str,
        *,
        marker_id: int = 0,
        markers: Sequence[int] = (),
        clock: Callable[[], float] = time.monotonic,
        max_age_s: float = 0.1,
        setting: str = "--pose-url",
    ):
        if not isinstance(max_age_s, int | float) or not math.isfinite(max_age_s) or max_age_s <= 0:
            raise ConfigError(f"max_age_s = {max_age_s!r} s must be a finite number > 0")
        if isinstance(transport, str):
            self.transport = open_transport(transport, listen=True, setting=setting)
            self._owned = True
        else:
            self.transport, self._owned = transport, False
        self.marker_id = marker_id
        self.markers = (marker_id, *(m for m in markers if m != marker_id))
        """Every marker followed, ``marker_id`` first."""
        self.newest: dict[int, PoseSample] = {}
        """The newest accepted pose of each marker followed."""
        self.clock = clock
        self.max_age_s = float(max_age_s)
        self._decoder = FrameDecoder()
        self.accepted = 0
        """Poses accepted."""
        self.rejected: Counter[str] = self._decoder.rejected
        """Refused datagrams by reason: framing (``crc``, ...), ``type``, ``malformed``, ``marker``,
        ``untracked``, ``not_finite``, ``not_unit``, ``old`` (not newer than the newest accepted)."""

    def poll(self) -> int:
        """Read every datagram that has arrived; return the number of poses accepted."""
        count = 0
        data = self.transport.receive(0.0)
        while data:
            frames = self._decoder.feed(data)
            if self.transport.datagram:
                self._decoder.flush()
            for frame in frames:
                reason = self._accept(frame)
                if reason is None:
                    count += 1
                else:
                    self.rejected[reason] += 1
            data = self.transport.receive(0.0)
        self.accepted += count
        return count

    @property
    def latest(self) -> PoseSample | None:
        """The newest accepted pose of ``marker_id``, or None."""
        return self.newest.get(self.marker_id)

    def fresh(self, marker_id: int | None = None) -> PoseSample | None:
        """The newest pose of ``marker_id`` (default: the followed ``marker_id``) if it arrived within
        ``max_age_s``, else None (after :meth:`poll`)."""
        sample = self.newest.get(self.marker_id if marker_id is None else marker_id)
        if sample is None or self.clock() - sample.received_s > self.max_age_s:
            return None
        return sample

    def close(self) -> None:
        """Close the transport if this reader opened it."""
        if self._owned:
            self.transport.close()

    def _accept(self, frame) -> str | None:
        if frame.msg_type != POSE_TYPE:
            return "type"
        if len(frame.payload) != POSE_BODY.size:
            return "malformed"
        time_us, marker, flags, *values = POSE_BODY.unpack(frame.payload)
        if marker not in self.markers:
            return "marker"
        if not flags & POSE_TRACKED:
            return "untracked"
        if not all(math.isfinite(v) for v in values):
            return "not_finite"
        q = values[3:]
        if abs(math.sqrt(sum(c * c for c in q)) - 1.0) > UNIT_TOLERANCE:
            return "not_unit"
        t = time_us / 1e6
        last = self.newest.get(marker)
        if last is not None and t <= last.time_s:
            return "old"
        self.newest[marker] = PoseSample(t, self.clock(), marker, tuple(values[:3]), tuple(q))
        return None
