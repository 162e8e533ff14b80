"""A colour-marker tracker on an Intel RealSense depth camera: aligned colour and depth in, pose datagrams out.

The arm's tip pose comes from a RealSense camera as a separate sensor (research/bridges.md 5). Here the
marker is a blob of one flat colour rather than a fiducial: it needs no OpenCV, and the depth stream
gives the third coordinate. Per frame set: the pixels of the marker's colour (:func:`detect_marker`),
their centroid, the median depth under them (:func:`marker_depth`), the centroid deprojected through the
colour stream's pinhole model (:func:`deproject`), mapped to the lab frame (:class:`CameraToLab`) and
sent as a pose datagram of :mod:`bridges.pose` for the host's :class:`~bridges.pose.PoseSource`. A blob
has no orientation: every pose carries the identity quaternion.

All but the camera I/O is numpy (:func:`locate`, :class:`MarkerTracker`) and is tested on synthetic
frames; :class:`RealSenseTracker` imports ``pyrealsense2`` (the ``realsense`` extra) when it opens.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from bridges.errors import ConfigError, LinkLost
from bridges.pose import encode_pose
from bridges.transport import UDP_SCHEME, Transport, open_transport

IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)
"""Orientation sent with every pose (x, y, z, w)."""

FRAME_TIMEOUT_S = 1.0
"""Longest wait for a frame set [s] before the camera counts as lost (30 frame periods at 30 fps [choice])."""


def _int_in(name: str, v, low: int, high: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or not low <= v <= high:
        raise ConfigError(f"{name} = {v!r} must be an integer in {low}..{high}")


def _finite(name: str, v, *, positive: bool = False) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or (positive and v <= 0):
        raise ConfigError(f"{name} = {v!r} must be a finite number{' > 0' if positive else ''}")


@dataclass(frozen=True, kw_only=True)
class MarkerConfig:
    """The marker: a blob of one colour in the colour image.

    Raises:
        ConfigError: naming the field.
    """

    color_rgb: tuple[int, int, int]
    """R, G, B in 0..255 as the camera sees the marker (no default: it is the marker's paint under the lab's
    light; read it off a frame)."""
    tolerance: float = 60.0
    """Largest Euclidean RGB distance of a marker pixel from ``color_rgb`` [choice: wide enough for the
    shading across a matte marker]."""
    min_pixel_count: int = 30
    """Fewest matching pixels that count as the marker [choice: a 20 mm disc at 0.8 m covers about 175
    pixels at a 600 px focal length; 30 leaves room for partial occlusion and rejects specks]."""
    marker_id: int = 0
    """Marker id on the wire, 0..255 (0: the tip, :class:`~bridges.pose.PoseSource`'s default)."""

    def __post_init__(self):
        rgb = self.color_rgb
        if not isinstance(rgb, tuple | list) or len(rgb) != 3:
            raise ConfigError(f"color_rgb = {rgb!r} must be three integers in 0..255")
        for c in rgb:
            _int_in("color_rgb", c, 0, 255)
        object.__setattr__(self, "color_rgb", tuple(int(c) for c in rgb))
        _finite("tolerance", self.tolerance, positive=True)
        _int_in("min_pixel_count", self.min_pixel_count, 1, 1 << 31)
        _int_in("marker_id", self.marker_id, 0, 255)


@dataclass(frozen=True, kw_only=True)
class Intrinsics:
    """A stream's pinhole intrinsics in RealSense's names (``rs2_intrinsics`` without distortion) [px].

    Raises:
        ConfigError: naming the field.
    """

    width: int
    height: int
    fx: float
    """Focal length in pixel widths [px]."""
    fy: float
    """Focal length in pixel heights [px]."""
    ppx: float
    """Principal point's column [px] (pixel centres at integer coordinates)."""
    ppy: float
    """Principal point's row [px]."""

    def __post_init__(self):
        _int_in("width", self.width, 1, 1 << 16)
        _int_in("height", self.height, 1, 1 << 16)
        for name in ("fx", "fy", "ppx", "ppy"):
            _finite(name, getattr(self, name), positive=name in ("fx", "fy"))


@dataclass(frozen=True, kw_only=True)
class CameraToLab:
    """The camera's pose in the lab: ``p_lab = rotation @ p_camera + translation_m``; the camera frame is
    RealSense's (x right, y down, z forward along the optical axis) [m].

    Raises:
        ConfigError: if ``rotation`` is not a finite 3x3 orthonormal matrix with determinant +1 within 1e-6,
            or ``translation_m`` not three finite numbers.
    """

    rotation: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    """Rotation from camera to lab axes, the rows of a 3x3 matrix [1]."""
    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The camera's optical centre in the lab frame [m]."""

    def __post_init__(self):
        r, t = np.asarray(self.rotation, dtype=float), np.asarray(self.translation_m, dtype=float)
        if r.shape != (3, 3) or not np.isfinite(r).all():
            raise ConfigError(f"rotation must be a finite 3x3 matrix, got shape {r.shape}")
        off, det = float(np.abs(r @ r.T - np.eye(3)).max()), float(np.linalg.det(r))
        if off > 1e-6 or abs(det - 1.0) > 1e-6:
            raise ConfigError(
                f"rotation must be orthonormal with det +1 within 1e-6: |RR^T - I| {off:.2g}, det {det:.6g}"
            )
        if t.shape != (3,) or not np.isfinite(t).all():
            raise ConfigError(f"translation_m = {self.translation_m!r} must be three finite numbers [m]")
        object.__setattr__(self, "rotation", tuple(tuple(float(c) for c in row) for row in r))
        object.__setattr__(self, "translation_m", tuple(float(c) for c in t))

    def apply(self, p_camera) -> np.ndarray:
        """Points in the lab frame [m], of the shape of ``p_camera`` ((3,) or (N, 3), camera frame [m])."""
        return np.asarray(p_camera, dtype=float) @ np.asarray(self.rotation).T + np.asarray(self.translation_m)


def detect_marker(rgb: np.ndarray, config: MarkerConfig) -> tuple[float, float, np.ndarray] | None:
    """The marker's pixels and centroid in a colour image.

    Args:
        rgb: the image, (H, W, 3) uint8, R, G, B.
        config: the marker.

    Returns:
        ``(u, v, mask)``: the centroid's column and row [px] (pixel centres at integer coordinates, as
        RealSense's) and the (H, W) bool mask of pixels within ``tolerance`` of the colour; None if fewer
        than ``min_pixel_count`` match.

    Raises:
        ValueError: if ``rgb`` is not an (H, W, 3) uint8 array.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    diff = rgb.astype(np.int32) - np.asarray(config.color_rgb, dtype=np.int32)
    mask = np.einsum("hwc,hwc->hw", diff, diff) <= config.tolerance**2
    rows, cols = np.nonzero(mask)
    if rows.size < config.min_pixel_count:
        return None
    return float(cols.mean()), float(rows.mean()), mask


def deproject(u: float, v: float, depth_m: float, intrinsics: Intrinsics) -> tuple[float, float, float]:
    """The camera-frame point [m] seen at pixel (u, v) [px] at depth ``depth_m`` [m] (z, along the axis).

    The pinhole model: x = (u - ppx) / fx * z, y = (v - ppy) / fy * z, z = depth; distortion is not
    modelled. This is the SDK's ``rs2_deproject_pixel_to_point`` for a stream that reports zero distortion
    coefficients (tested against the SDK); a stream's non-zero coefficients are ignored here [choice: check
    ``intrinsics.coeffs`` of the camera at hand].
    """
    z = float(depth_m)
    return (u - intrinsics.ppx) / intrinsics.fx * z, (v - intrinsics.ppy) / intrinsics.fy * z, z


def marker_depth(depth_raw: np.ndarray, mask: np.ndarray, depth_scale: float) -> float | None:
    """The median of the valid (non-zero) depth pixels under ``mask`` [m], or None if there are none.

    Args:
        depth_raw: the depth image aligned to the colour image, (H, W), in depth units (0: no data).
        mask: the marker's pixels, (H, W) bool.
        depth_scale: metres per depth unit (the camera reports it).
    """
    values = np.asarray(depth_raw)[mask]
    values = values[values > 0]
    return float(np.median(values)) * depth_scale if values.size else None


def locate(
    rgb, depth_raw, depth_scale: float, intrinsics: Intrinsics, marker: MarkerConfig, extrinsics: CameraToLab
) -> tuple[float, float, float] | None:
    """The marker's position ``(x, y, z)`` in the lab frame [m] from one aligned colour and depth pair.

    The point is the marker's visible surface on the ray through its centroid: exact for a flat marker
    facing the camera; for a sphere it is nearer to the camera than the centre, by up to the radius.

    Args:
        rgb: the colour image, (H, W, 3) uint8.
        depth_raw: the depth image aligned to it, (H, W), in depth units (0: no data).
        depth_scale: metres per depth unit.
        intrinsics: the colour stream's.
        marker: the marker.
        extrinsics: the camera's pose in the lab.

    Returns:
        The position, or None if the marker is not seen or has no valid depth.

    Raises:
        ValueError: if the images' sizes differ from each other or from the intrinsics'.
    """
    if np.shape(depth_raw) != np.shape(rgb)[:2] or np.shape(depth_raw) != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth {np.shape(depth_raw)}, colour {np.shape(rgb)[:2]} and intrinsics must agree")
    found = detect_marker(rgb, marker)
    z = None if found is None else marker_depth(depth_raw, found[2], depth_scale)
    if z is None:
        return None
    return tuple(float(c) for c in extrinsics.apply(deproject(found[0], found[1], z, intrinsics)))


class MarkerTracker:
    """The camera-free half of the tracker: one frame pair in, one pose datagram out.

    A frame without the marker gives an untracked pose (flag clear: :class:`~bridges.pose.PoseSource`
    counts it as ``untracked`` and ignores it) carrying the last position found, NaN before the first
    [choice: sending it shows the host the tracker is alive while the marker is hidden].

    Args:
        intrinsics: the colour stream's.
        depth_scale: metres per depth unit.
        marker: the marker.
        extrinsics: the camera's pose in the lab; identity if None.

    Raises:
        ConfigError: if ``depth_scale`` is not a finite number > 0.
    """

    def __init__(
        self, intrinsics: Intrinsics, depth_scale: float, marker: MarkerConfig, extrinsics: CameraToLab | None = None
    ):
        _finite("depth_scale", depth_scale, positive=True)
        self.intrinsics, self.depth_scale, self.marker = intrinsics, float(depth_scale), marker
        self.extrinsics = extrinsics if extrinsics is not None else CameraToLab()
        self.seq = 0
        """Sequence number of the next datagram."""
        self.last_position: tuple[float, float, float] | None = None
        """The newest position found [m], lab frame."""
        self.tracked_count = 0
        """Frames with the marker found."""
        self.lost_count = 0
        """Frames without it."""

    def track(self, rgb, depth_raw, time_s: float) -> tuple[tuple[float, float, float] | None, bytes]:
        """The position found in one aligned frame pair taken at ``time_s`` [s] (or None), and its datagram.

        Raises:
            ValueError: if the images' sizes differ from each other or from the intrinsics'.
        """
        position = locate(rgb, depth_raw, self.depth_scale, self.intrinsics, self.marker, self.extrinsics)
        if position is None:
            self.lost_count += 1
        else:
            self.tracked_count += 1
            self.last_position = position
        sent = self.last_position if self.last_position is not None else (math.nan,) * 3
        tracked, marker_id = position is not None, self.marker.marker_id
        wire = encode_pose(self.seq, time_s, sent, IDENTITY_QUATERNION, marker_id=marker_id, tracked=tracked)
        self.seq += 1
        return position, wire


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    """The streams: colour (rgb8) and depth (z16) of one size and rate [choice: 640 x 480 at 30 fps, a mode
    of the D400 cameras' streams [guess]; a pose every 33 ms, three within PoseSource's 0.1 s].

    Raises:
        ConfigError: naming the field.
    """

    width: int = 640
    """Image width [px]."""
    height: int = 480
    """Image height [px]."""
    fps: int = 30
    """Frame rate [Hz]."""

    def __post_init__(self):
        _int_in("width", self.width, 1, 1 << 16)
        _int_in("height", self.height, 1, 1 << 16)
        _int_in("fps", self.fps, 1, 1000)


class RealSenseTracker:
    """The tracker on a RealSense camera: streams colour and depth, aligns depth to colour, sends poses.

    Args:
        transport: where the poses go: ``udp://host:port`` (the host's PoseSource) or an open datagram
            transport (the caller's).
        marker: the marker.
        extrinsics: the camera's pose in the lab; identity if None.
        camera: stream size and rate; :class:`CameraConfig` if None.
        setting: name of the setting the URL came from, for error messages.

    Raises:
        ConfigError: if the transport is not a datagram one or cannot be opened, ``pyrealsense2`` cannot be
            imported, no camera is connected, or the streams cannot start.
    """

    def __init__(
        self,
        transport: Transport | str,
        *,
        marker: MarkerConfig,
        extrinsics: CameraToLab | None = None,
        camera: CameraConfig | None = None,
        setting: str = "--pose-url",
    ):
        self.camera = c = camera if camera is not None else CameraConfig()
        if isinstance(transport, str) and not transport.startswith(UDP_SCHEME + ":"):
            raise ConfigError(f"{setting} {transport}: poses go out as datagrams; expected udp://HOST:PORT")
        if not isinstance(transport, str) and not transport.datagram:
            raise ConfigError(f"{setting}: poses go out as datagrams; {transport!r} is a byte stream")
        try:
            import pyrealsense2 as rs
        except ImportError as err:  # a missing package, or its native library (libusb) missing
            why = "" if isinstance(err, ModuleNotFoundError) else f" (importing it failed: {err})"
            raise ConfigError(
                f"the RealSense tracker needs pyrealsense2: pip install 'softsim[realsense]'{why}"
            ) from err
        if len(rs.context().query_devices()) == 0:
            raise ConfigError("no RealSense camera found")
        self._owned, self._started = isinstance(transport, str), False
        self.transport = open_transport(transport, setting=setting) if self._owned else transport
        self._pipeline, config = rs.pipeline(), rs.config()
        config.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
        config.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
        try:
            try:
                profile = self._pipeline.start(config)
            except RuntimeError as err:
                raise ConfigError(f"RealSense: cannot stream {c.width}x{c.height} at {c.fps} fps: {err}") from err
            self._started = True
            self._align = rs.align(rs.stream.color)  # depth resampled onto the colour image's pixels
            i = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
            intrinsics = Intrinsics(width=i.width, height=i.height, fx=i.fx, fy=i.fy, ppx=i.ppx, ppy=i.ppy)
            depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()
            self.tracker = MarkerTracker(intrinsics, depth_scale, marker, extrinsics)
            """The pose computation and its counts."""
        except BaseException:
            self.close()
            raise

    def step(self) -> tuple[float, float, float] | None:
        """Wait for the next frame set and send its pose; return the position found [m], lab frame, or None.

        The time sent is the colour frame's timestamp (RealSense gives milliseconds). A frame set missing
        its colour or depth frame sends nothing.

        Raises:
            LinkLost: if no frame set arrives within :data:`FRAME_TIMEOUT_S`.
        """
        try:
            frames = self._align.process(self._pipeline.wait_for_frames(round(FRAME_TIMEOUT_S * 1000)))
        except RuntimeError as err:
            raise LinkLost(f"RealSense: no frames within {FRAME_TIMEOUT_S} s: {err}") from err
        color, depth = frames.get_color_frame(), frames.get_depth_frame()
        if not color or not depth:
            return None
        rgb, depth_raw = np.asanyarray(color.get_data()), np.asanyarray(depth.get_data())
        position, wire = self.tracker.track(rgb, depth_raw, color.get_timestamp() / 1e3)
        self.transport.send(wire)
        return position

    def run(self, seconds: float) -> int:
        """Track for ``seconds`` [s] of wall time; return the number of frame sets handled.

        Raises:
            LinkLost: if the camera stops delivering frames.
        """
        deadline, count = time.monotonic() + seconds, 0
        while time.monotonic() < deadline:
            self.step()
            count += 1
        return count

    def close(self) -> None:
        """Stop the streams, and close the transport if this tracker opened it; idempotent."""
        if self._started:
            self._started = False
            self._pipeline.stop()
        if self._owned:
            self._owned = False
            self.transport.close()

    def __enter__(self) -> RealSenseTracker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
