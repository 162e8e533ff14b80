"""The RealSense tracker (bridges/realsense.py) without a camera: a synthetic pinhole frame with a marker
disc at a known 3D position is located to within a pixel's footprint plus the depth quantisation; the
deprojection inverts the pinhole projection and agrees with the SDK's; bad settings raise ConfigError
naming the field; the camera half reports a missing package or camera in one line; and the datagrams are
the pose stream :class:`bridges.pose.PoseSource` reads."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridges.errors import ConfigError
from bridges.linkdouble import LinkDouble, SimClock
from bridges.pose import PoseSource
from bridges.realsense import (
    CameraConfig,
    CameraToLab,
    Intrinsics,
    MarkerConfig,
    MarkerTracker,
    RealSenseTracker,
    deproject,
    detect_marker,
    locate,
    marker_depth,
)

PROPERTY = settings(max_examples=150, deadline=None, derandomize=True)

CAMERA = Intrinsics(width=640, height=480, fx=600.0, fy=600.0, ppx=320.0, ppy=240.0)
DEPTH_SCALE = 0.001
"""Metres per depth unit: 1 mm [choice]."""
MARKER = MarkerConfig(color_rgb=(230, 40, 200), tolerance=40.0, min_pixel_count=30, marker_id=0)
BACKGROUND_RGB = (90, 100, 80)
BACKGROUND_M = 0.8

QUARTER_TURN_Z = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
"""90 degrees about z: camera x becomes lab y, camera y becomes lab -x."""
LAB = CameraToLab(rotation=QUARTER_TURN_Z, translation_m=(0.1, 0.2, 0.3))


def render(center_m, radius_m: float, *, holes: bool = False):
    """A colour image and its aligned depth image [mm] of a flat background at 0.8 m and a disc facing
    the camera, centred at ``center_m`` (camera frame [m]): a pixel whose ray (through its centre) hits
    the disc gets the marker's colour and the disc's depth, rounded to whole depth units.

    ``holes``: drop the depth of every 5th marker pixel (0, as RealSense marks no data) and give the
    disc's rim (its outermost pixel ring) the background's depth, as edge pixels of aligned depth often
    do; the median under the mask must see through both."""
    cx, cy, cz = center_m
    u, v = np.meshgrid(np.arange(CAMERA.width), np.arange(CAMERA.height))
    x, y = (u - CAMERA.ppx) / CAMERA.fx * cz, (v - CAMERA.ppy) / CAMERA.fy * cz  # the ray at the disc's plane
    r = np.hypot(x - cx, y - cy)
    inside = r <= radius_m
    rgb = np.empty((CAMERA.height, CAMERA.width, 3), np.uint8)
    rgb[...] = BACKGROUND_RGB
    rgb[inside] = MARKER.color_rgb
    depth = np.full((CAMERA.height, CAMERA.width), round(BACKGROUND_M / DEPTH_SCALE), np.uint16)
    depth[inside] = round(cz / DEPTH_SCALE)
    if holes:
        depth[inside & (r > radius_m - cz / CAMERA.fx)] = round(BACKGROUND_M / DEPTH_SCALE)
        rows, cols = np.nonzero(inside)
        depth[rows[::5], cols[::5]] = 0
    return rgb, depth


def position_tolerance(p_camera) -> float:
    """How far :func:`locate` may be off [m]: the centroid of a pixel-sampled disc lies within half a pixel
    of the projected centre on each axis, at most sqrt(2)/2 < 1 pixel footprint (z / f) laterally; the
    depth is rounded to 1 mm (+-0.5 mm), which moves the point along its ray by 0.5 mm x |p| / z. The
    rotation to the lab frame keeps lengths, so the bound holds there too."""
    p = np.asarray(p_camera)
    return p[2] / CAMERA.fx + 0.5 * DEPTH_SCALE * float(np.linalg.norm(p)) / p[2]


@pytest.mark.parametrize("holes", [False, True])
@pytest.mark.parametrize("center_m", [(0.05, -0.03, 0.6234), (-0.12, 0.08, 0.4517), (0.0, 0.0, 0.7)])
def test_locate_recovers_the_discs_position_in_the_lab_frame(center_m, holes):
    rgb, depth = render(center_m, 0.01, holes=holes)
    found = locate(rgb, depth, DEPTH_SCALE, CAMERA, MARKER, LAB)
    expected = np.asarray(QUARTER_TURN_Z) @ center_m + np.array([0.1, 0.2, 0.3])
    error = float(np.linalg.norm(np.asarray(found) - expected))
    assert error <= position_tolerance(center_m), (found, expected)
    # the lab axes really are turned: camera x lies along lab y
    assert found[1] - 0.2 == pytest.approx(center_m[0], abs=position_tolerance(center_m))


def test_the_centroid_is_in_pixel_coordinates_u_column_v_row_centres_at_integers():
    rgb = np.zeros((20, 30, 3), np.uint8)
    rgb[5, 7] = MARKER.color_rgb
    u, v, mask = detect_marker(rgb, MarkerConfig(color_rgb=MARKER.color_rgb, min_pixel_count=1))
    assert (u, v) == (7.0, 5.0) and mask.sum() == 1 and mask[5, 7]
    rgb[10:12, 20:22] = MARKER.color_rgb
    rgb[5, 7] = 0
    assert detect_marker(rgb, MarkerConfig(color_rgb=MARKER.color_rgb, min_pixel_count=4))[:2] == (20.5, 10.5)
    assert detect_marker(rgb, MarkerConfig(color_rgb=MARKER.color_rgb, min_pixel_count=5)) is None


def test_the_colour_tolerance_is_a_euclidean_rgb_distance():
    rgb = np.zeros((1, 3, 3), np.uint8)
    rgb[0, 0] = (230 + 24, 40 - 32, 200)  # distance 40: inside
    rgb[0, 1] = (230 + 24, 40 - 33, 200)  # distance 40.8: outside
    rgb[0, 2] = (230 - 23, 40 + 23, 200 + 23)  # distance 39.8 (each channel within 23): inside
    _, _, mask = detect_marker(rgb, MarkerConfig(color_rgb=MARKER.color_rgb, tolerance=40.0, min_pixel_count=1))
    assert mask.tolist() == [[True, False, True]]


def test_no_marker_in_the_image_gives_none():
    rgb, depth = render((0.0, 0.0, 0.6), 0.01)
    rgb[...] = BACKGROUND_RGB
    assert detect_marker(rgb, MARKER) is None
    assert locate(rgb, depth, DEPTH_SCALE, CAMERA, MARKER, LAB) is None


def test_a_marker_smaller_than_min_pixel_count_gives_none():
    rgb, depth = render((0.0, 0.0, 0.6), 0.0015)  # radius 1.5 px: about 9 pixels
    assert 0 < (rgb == MARKER.color_rgb).all(axis=-1).sum() < MARKER.min_pixel_count
    assert locate(rgb, depth, DEPTH_SCALE, CAMERA, MARKER, LAB) is None


def test_a_marker_without_valid_depth_gives_none():
    rgb, depth = render((0.02, 0.01, 0.6), 0.01)
    _, _, mask = detect_marker(rgb, MARKER)
    depth[mask] = 0
    assert marker_depth(depth, mask, DEPTH_SCALE) is None
    assert locate(rgb, depth, DEPTH_SCALE, CAMERA, MARKER, LAB) is None


def test_the_marker_depth_is_the_median_of_the_valid_pixels_scaled():
    depth = np.array([[0, 600, 601], [0, 900, 602]], np.uint16)
    mask = np.array([[True, True, True], [True, False, True]])
    assert marker_depth(depth, mask, 0.001) == pytest.approx(0.601)
    assert marker_depth(depth, mask, 0.0001) == pytest.approx(0.0601)


def test_images_of_other_sizes_are_refused():
    rgb, depth = render((0.0, 0.0, 0.6), 0.01)
    with pytest.raises(ValueError, match="must agree"):
        locate(rgb, depth[:-1], DEPTH_SCALE, CAMERA, MARKER, LAB)
    with pytest.raises(ValueError, match="uint8"):
        detect_marker(rgb.astype(np.float32), MARKER)


@PROPERTY
@given(
    x=st.floats(-2.0, 2.0),
    y=st.floats(-2.0, 2.0),
    z=st.floats(0.05, 10.0),
    fx=st.floats(100.0, 2000.0),
    fy=st.floats(100.0, 2000.0),
    ppx=st.floats(0.0, 1280.0),
    ppy=st.floats(0.0, 720.0),
)
def test_deproject_inverts_the_pinhole_projection(x, y, z, fx, fy, ppx, ppy):
    intrinsics = Intrinsics(width=1280, height=720, fx=fx, fy=fy, ppx=ppx, ppy=ppy)
    u, v = fx * x / z + ppx, fy * y / z + ppy
    assert deproject(u, v, z, intrinsics) == pytest.approx((x, y, z), rel=1e-12, abs=1e-12)


@settings(max_examples=50, deadline=None, derandomize=True)
@given(u=st.floats(0.0, 639.0), v=st.floats(0.0, 479.0), z=st.floats(0.1, 5.0))
def test_deproject_is_the_sdks_deprojection_with_zero_distortion(u, v, z):
    """A stream reporting Inverse Brown-Conrady with all coefficients zero; the SDK computes in float32, hence
    the relative tolerance of a few float32 epsilons."""
    rs = pytest.importorskip("pyrealsense2", exc_type=ImportError)
    sdk = rs.intrinsics()
    sdk.width, sdk.height, sdk.fx, sdk.fy, sdk.ppx, sdk.ppy = 640, 480, 613.2, 612.9, 321.4, 238.7
    sdk.model, sdk.coeffs = rs.distortion.inverse_brown_conrady, [0.0] * 5
    ours = Intrinsics(width=640, height=480, fx=613.2, fy=612.9, ppx=321.4, ppy=238.7)
    assert deproject(u, v, z, ours) == pytest.approx(
        rs.rs2_deproject_pixel_to_point(sdk, [u, v], z), rel=1e-5, abs=1e-6
    )


def test_camera_to_lab_defaults_to_the_identity_and_maps_batches():
    p = np.array([[0.1, -0.2, 0.7], [0.0, 0.0, 1.0]])
    assert np.array_equal(CameraToLab().apply(p), p)
    assert LAB.apply(p[0]) == pytest.approx([0.1 + 0.2, 0.2 + 0.1, 0.3 + 0.7])
    assert LAB.apply(p) == pytest.approx(np.stack([LAB.apply(p[0]), LAB.apply(p[1])]))


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: MarkerConfig(color_rgb=(256, 0, 0)), "color_rgb"),
        (lambda: MarkerConfig(color_rgb=(0, -1, 0)), "color_rgb"),
        (lambda: MarkerConfig(color_rgb=(0, 0)), "color_rgb"),
        (lambda: MarkerConfig(color_rgb=(0.5, 0, 0)), "color_rgb"),
        (lambda: MarkerConfig(color_rgb=(0, 0, 0), tolerance=0), "tolerance"),
        (lambda: MarkerConfig(color_rgb=(0, 0, 0), tolerance=-3.0), "tolerance"),
        (lambda: MarkerConfig(color_rgb=(0, 0, 0), tolerance=math.nan), "tolerance"),
        (lambda: MarkerConfig(color_rgb=(0, 0, 0), min_pixel_count=0), "min_pixel_count"),
        (lambda: MarkerConfig(color_rgb=(0, 0, 0), marker_id=256), "marker_id"),
        (lambda: CameraToLab(rotation=((1, 0, 0), (0, 2, 0), (0, 0, 1))), "rotation"),
        (lambda: CameraToLab(rotation=((1, 0, 0), (0, 1, 0), (0, 0, -1))), "rotation"),  # a reflection
        (lambda: CameraToLab(rotation=((1, 1e-5, 0), (0, 1, 0), (0, 0, 1))), "rotation"),
        (lambda: CameraToLab(rotation=((1, 0), (0, 1))), "rotation"),
        (lambda: CameraToLab(translation_m=(0, math.inf, 0)), "translation_m"),
        (lambda: Intrinsics(width=640, height=480, fx=-600.0, fy=600.0, ppx=320.0, ppy=240.0), "fx"),
        (lambda: Intrinsics(width=640, height=480, fx=600.0, fy=0.0, ppx=320.0, ppy=240.0), "fy"),
        (lambda: Intrinsics(width=640, height=480, fx=600.0, fy=600.0, ppx=math.nan, ppy=240.0), "ppx"),
        (lambda: Intrinsics(width=0, height=480, fx=600.0, fy=600.0, ppx=320.0, ppy=240.0), "width"),
        (lambda: CameraConfig(fps=0), "fps"),
        (lambda: MarkerTracker(CAMERA, 0.0, MARKER), "depth_scale"),
    ],
)
def test_bad_settings_raise_config_error_naming_the_field(make, field):
    with pytest.raises(ConfigError, match=rf"^{field}\b") as info:
        make()
    assert "\n" not in str(info.value)


def test_a_rotation_orthonormal_within_1e_6_is_accepted():
    a = 1e-7  # a rotation by 1e-7 rad about z, rounded to float: |RR^T - I| ~ 1e-16
    turn = CameraToLab(rotation=((math.cos(a), -math.sin(a), 0), (math.sin(a), math.cos(a), 0), (0, 0, 1)))
    assert turn.rotation[1][0] == pytest.approx(1e-7)


def test_the_datagrams_are_the_pose_stream_pose_source_reads():
    """Lost before the first sighting (NaN, untracked), seen, lost (the last position, untracked), seen
    again: the host accepts the two sightings, with the frames' times and the marker's id."""
    clock = SimClock()
    link = LinkDouble(clock, seed=0)
    source = PoseSource(link.host, marker_id=3, clock=clock)
    tracker = MarkerTracker(CAMERA, DEPTH_SCALE, MarkerConfig(color_rgb=MARKER.color_rgb, marker_id=3), LAB)
    seen_a, seen_b = render((0.05, -0.03, 0.6234), 0.01), render((-0.02, 0.04, 0.55), 0.01)
    empty = (np.full_like(seen_a[0], 90), seen_a[1])
    results = []
    for k, (rgb, depth) in enumerate([empty, seen_a, empty, seen_b]):
        position, wire = tracker.track(rgb, depth, 100.0 + k / 30)
        results.append(position)
        link.device.send(wire)
        clock.advance(1 / 30)
    assert results[0] is None and results[2] is None and None not in (results[1], results[3])
    assert source.poll() == 2
    assert source.rejected["untracked"] == 2 and sum(source.rejected.values()) == 2
    pose = source.latest
    assert pose.marker_id == 3 and pose.time_s == pytest.approx(100.0 + 3 / 30, abs=1e-6)
    assert pose.position == pytest.approx(results[3], abs=1e-6)  # float32 on the wire: ~1e-7 m here
    assert pose.orientation == (0.0, 0.0, 0.0, 1.0)
    assert (tracker.tracked_count, tracker.lost_count, tracker.seq) == (2, 2, 4)
    assert tracker.last_position == results[3]


def test_without_pyrealsense2_the_tracker_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # makes `import pyrealsense2` fail
    link = LinkDouble(SimClock(), seed=0)
    with pytest.raises(ConfigError) as info:
        RealSenseTracker(link.device, marker=MARKER)
    assert str(info.value) == "the RealSense tracker needs pyrealsense2: pip install 'softsim[realsense]'"


def test_a_pyrealsense2_that_fails_to_load_is_reported_with_the_reason(monkeypatch):
    """An installed wheel without its native library (libusb-1.0) raises ImportError, not
    ModuleNotFoundError: the message keeps the install hint and adds the loader's reason."""
    real_import = __import__

    def failing_import(name, *args, **kwargs):
        if name == "pyrealsense2":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "pyrealsense2", raising=False)
    monkeypatch.setattr("builtins.__import__", failing_import)
    with pytest.raises(ConfigError, match=r"^the RealSense tracker needs pyrealsense2: .*libusb-1\.0\.so\.0") as info:
        RealSenseTracker(LinkDouble(SimClock(), seed=0).device, marker=MARKER)
    assert "\n" not in str(info.value)


def test_with_pyrealsense2_and_no_camera_the_tracker_says_so():
    rs = pytest.importorskip("pyrealsense2", exc_type=ImportError)
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    link = LinkDouble(SimClock(), seed=0)
    with pytest.raises(ConfigError) as info:
        RealSenseTracker(link.device, marker=MARKER)
    assert str(info.value) == "no RealSense camera found"


def test_the_pose_stream_must_be_a_datagram_transport():
    with pytest.raises(ConfigError, match=r"^--pose-url socket://127\.0\.0\.1:5006: .*udp://HOST:PORT"):
        RealSenseTracker("socket://127.0.0.1:5006", marker=MARKER)
    with pytest.raises(ConfigError, match="byte stream"):
        RealSenseTracker(LinkDouble(SimClock(), seed=0, datagram=False).device, marker=MARKER)
