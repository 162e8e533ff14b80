"""Markers along the arm: the observation's layout, where the markers sit on the rod, what the camera does to
them, and the ``arm-markers`` data-generation entry and its state map."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softsim.arm import datagen as arm_datagen
from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.observe import OBS_NAMES, TipCamera, marker_positions, obs_spec, observe
from softsim.arm.plant import ArmPlant
from softsim.datagen import generate, get_robot, robot_names
from softsim.datasets import DatasetStore

REPO = Path(__file__).resolve().parents[2]
CONFIG = RodArmConfig()
N = CONFIG.element_count
# 1/3 and 2/3 fall inside elements 13 and 26 (s = 13.33, 26.67), 0.51 inside element 20 (s = 20.4), 0.5 on node 20
FRACTIONS = (1.0 / 3.0, 2.0 / 3.0, 0.51, 0.5, 1.0)
BEND = np.array([[1.0, 0.0, -1.0, 0.0], [0.0, 0.6, 0.3, -0.6]])  # two worlds bent in different planes [rad]
STEPS = 15  # 0.3 s at 20 ms: the tip has moved tens of mm, the capstans are still slewing


def _run(markers=(), camera=None, seed=0, steps=STEPS):
    """Observations (steps + 1, 2, obs_dim) of two arms driven by BEND, and the plant."""
    plant = ArmPlant(CONFIG, world_count=2, device="cpu", seed=seed, camera=camera, markers=markers)
    obs = [plant.reset()]
    for _ in range(steps):
        obs.append(plant.step(BEND))
    return np.array(obs), plant


@pytest.fixture(scope="module")
def bent():
    """A noise-free run with markers at FRACTIONS, and the plant it ended in."""
    return _run(FRACTIONS)


# ---- the default observation ----------------------------------------------------------------------
def test_without_markers_the_observation_is_the_tip_pose_and_the_capstans():
    obs, plant = _run()
    assert obs.shape == (STEPS + 1, 2, 11)
    assert plant.obs_spec == obs_spec(CONFIG) and plant.obs_spec.names == OBS_NAMES
    state = plant.state
    expected = np.concatenate(
        [
            state.node_position.numpy()[:, -1],
            state.element_orientation.numpy()[:, -1],
            state.capstan_angle.numpy(),
        ],
        axis=1,
    ).astype(np.float64)
    np.testing.assert_array_equal(obs[-1], expected)
    np.testing.assert_array_equal(observe(plant.model, state), expected)
    assert np.abs(obs[-1, :, :3] - obs[0, :, :3]).max() > 0.01  # the arms moved: the comparison means something


def test_markers_leave_the_first_eleven_entries_unchanged_with_a_noisy_late_camera(bent):
    camera = CameraConfig(noise_std=1e-3, latency=0.04)
    plain, _ = _run(camera=camera, seed=4)
    marked, _ = _run(FRACTIONS, camera=camera, seed=4)
    assert marked.shape == (STEPS + 1, 2, 11 + 3 * len(FRACTIONS))
    np.testing.assert_array_equal(marked[..., :11], plain[..., :11])
    np.testing.assert_array_equal(bent[0][..., :11], _run()[0])


def test_spec_names_and_units_of_the_markers():
    spec = obs_spec(CONFIG, (0.25, 0.75))
    assert spec.names[:11] == OBS_NAMES and spec.dim == 17
    assert spec.names[11:] == ("marker_1_x", "marker_1_y", "marker_1_z", "marker_2_x", "marker_2_y", "marker_2_z")
    assert spec.units[11:] == ("m",) * 6 and spec.units[:11] == obs_spec(CONFIG).units
    assert all(math.isinf(v) for v in spec.low[11:] + spec.high[11:])


# ---- where the markers sit ------------------------------------------------------------------------
def test_a_marker_at_the_whole_length_is_the_tip_and_one_on_a_node_is_that_node(bent):
    obs, plant = bent
    tip = obs[:, :, :3]
    np.testing.assert_array_equal(obs[:, :, 11 + 3 * 4 : 11 + 3 * 5], tip)  # f = 1
    np.testing.assert_array_equal(obs[-1, :, 11 + 3 * 3 : 11 + 3 * 4], plant.node_positions()[:, N // 2])  # f = 0.5


def test_markers_lie_on_their_element_at_their_material_arc_length(bent):
    """Found by geometry: the segment of the deformed polyline a marker lies on, and how far along it."""
    obs, plant = bent
    x = plant.node_positions().astype(np.float64)  # (2, N + 1, 3), bent: not a straight line
    a, b = x[:, :-1], x[:, 1:]
    for j, f in enumerate(FRACTIONS):
        p = obs[-1, :, 11 + 3 * j : 14 + 3 * j]
        for w in range(2):
            seg = b[w] - a[w]
            t = np.clip(np.einsum("ij,ij->i", p[w] - a[w], seg) / np.einsum("ij,ij->i", seg, seg), 0.0, 1.0)
            distance = np.linalg.norm(a[w] + t[:, None] * seg - p[w], axis=1)
            i = int(np.argmin(distance))
            assert distance[i] < 1e-12  # on the rod's centreline, between nodes i and i + 1
            # element i has rest length L / N: a point a fraction t along it is at rest arc length (i + t) L / N
            assert i + t[i] == pytest.approx(f * N, abs=1e-9)
    # the rod really is bent: every inner marker is more than 5 mm (7-14 mm) off the base-tip chord's point at f
    for j, f in enumerate(FRACTIONS[:-1]):
        chord_point = x[:, 0] + f * (x[:, -1] - x[:, 0])
        assert (np.linalg.norm(obs[-1, :, 11 + 3 * j : 14 + 3 * j] - chord_point, axis=1) > 5e-3).all()


def test_on_the_straight_rest_rod_a_marker_is_its_fraction_of_the_tip_distance():
    plant = ArmPlant(CONFIG, device="cpu", markers=FRACTIONS)
    obs = plant.reset()
    base = np.asarray(CONFIG.base_position)
    tip = np.linalg.norm(obs[0, :3] - base)
    for j, f in enumerate(FRACTIONS):
        assert np.linalg.norm(obs[0, 11 + 3 * j : 14 + 3 * j] - base) == pytest.approx(f * tip, rel=1e-12)


def test_marker_positions_interpolate_linearly_between_nodes():
    x = np.zeros((1, 3, 3))
    x[0, 1] = (1.0, 0.0, 0.0)
    x[0, 2] = (1.0, 2.0, 0.0)  # two elements, the second twice as long (stretched)
    got = marker_positions(x, (0.25, 0.5, 0.75, 1.0))
    np.testing.assert_allclose(got[0], [[0.5, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 2.0, 0.0]])


@pytest.mark.parametrize(
    ("markers", "fragment"),
    [
        ((0.0,), r"markers\[0\] = 0.0 is outside \(0, 1\]"),
        ((0.5, 1.2), r"markers\[1\] = 1.2 is outside \(0, 1\]"),
        ((-0.1,), r"markers\[0\]"),
        ((float("nan"),), r"markers\[0\] = nan"),
        ((0.5, "tip"), r"markers\[1\] = 'tip' is not a number"),
        ((True,), r"markers\[0\] = True is not a number"),
        (0.5, r"markers = 0.5 must be a sequence"),
    ],
)
def test_bad_marker_fractions_are_refused_naming_the_argument(markers, fragment):
    with pytest.raises(ValueError, match=fragment):
        ArmPlant(CONFIG, device="cpu", markers=markers)
    with pytest.raises(ValueError, match=fragment):
        obs_spec(CONFIG, markers)
    with pytest.raises(ValueError, match=fragment):
        arm_datagen.make_entry(markers=markers)


# ---- the camera -----------------------------------------------------------------------------------
def test_the_camera_delays_markers_like_the_tip_and_leaves_the_capstans_on_time():
    rng = np.random.default_rng(1)
    truth = rng.normal(size=(12, 3, 11 + 3 * 2))  # 12 frames of 3 worlds with 2 markers
    camera = TipCamera(CameraConfig(latency=0.06), control_dt=0.02, world_count=3, marker_count=2)
    assert camera.delay_steps == 3
    seen = np.array([camera(frame) for frame in truth])
    late = truth[np.maximum(np.arange(12) - 3, 0)]  # the first frame is repeated until the delay has passed
    np.testing.assert_array_equal(seen[:, :, :7], late[:, :, :7])
    np.testing.assert_array_equal(seen[:, :, 11:], late[:, :, 11:])
    np.testing.assert_array_equal(seen[:, :, 7:11], truth[:, :, 7:11])


def test_a_late_camera_delays_the_plant_markers_by_whole_periods(bent):
    late, _ = _run(FRACTIONS, camera=CameraConfig(latency=0.04))
    truth = bent[0]
    np.testing.assert_array_equal(late[2:, :, 11:], truth[:-2, :, 11:])
    np.testing.assert_array_equal(late[:2, :, 11:], truth[:1, :, 11:].repeat(2, axis=0))
    np.testing.assert_array_equal(late[:, :, 7:11], truth[:, :, 7:11])


def test_camera_noise_on_markers_has_the_tips_std_and_is_independent_of_it():
    std, worlds, frames, markers = 2e-3, 400, 50, 2
    truth = np.zeros((worlds, 11 + 3 * markers))
    truth[:, 6] = 1.0
    camera = TipCamera(CameraConfig(noise_std=std), control_dt=0.02, world_count=worlds, seed=3, marker_count=markers)
    seen = np.array([camera(truth) for _ in range(frames)])
    tip, marker = seen[..., :3].ravel(), seen[..., 11:].ravel()
    # 20 000 and 40 000 Gaussian draws: the std estimate's relative standard error is 1/sqrt(2 n) < 0.5 %
    assert marker.std() == pytest.approx(std, rel=0.03) and tip.std() == pytest.approx(std, rel=0.03)
    assert abs(marker.mean()) < 5 * std / math.sqrt(marker.size)
    np.testing.assert_array_equal(seen[..., 3:11], np.broadcast_to(truth[:, 3:11], seen[..., 3:11].shape))
    # each coordinate's noise is its own: tip and marker 1, marker 1 and marker 2 are uncorrelated
    m = seen[..., 11:].reshape(-1, markers, 3)
    for u, v in ((seen[..., :3].reshape(-1, 3), m[:, 0]), (m[:, 0], m[:, 1])):
        assert abs(np.corrcoef(u.ravel(), v.ravel())[0, 1]) < 0.03
    # reseeding replays the same noise
    camera.reset(3)
    np.testing.assert_array_equal(camera(truth), seen[0])


def test_the_camera_refuses_an_observation_of_the_wrong_width():
    camera = TipCamera(CameraConfig(), control_dt=0.02, world_count=1, marker_count=1)
    with pytest.raises(ValueError, match=r"shape \(1, 14\), got \(1, 11\)"):
        camera(np.zeros((1, 11)))
    with pytest.raises(ValueError, match="marker_count"):
        TipCamera(CameraConfig(), control_dt=0.02, world_count=1, marker_count=-1)


# ---- the arm-markers entry and its state map ------------------------------------------------------
def test_the_arm_markers_entry_is_the_arm_entry_plus_markers():
    entry, arm = arm_datagen.MARKER_ENTRY, arm_datagen.ENTRY
    assert get_robot("arm-markers") is entry and get_robot("arm") is arm
    assert (entry.name, arm.name) == ("arm-markers", "arm")
    assert entry.obs_spec == obs_spec(CONFIG, arm_datagen.MARKERS) and arm.obs_spec == obs_spec(CONFIG)
    assert entry.act_spec == arm.act_spec and entry.control_dt == arm.control_dt
    assert dict(entry.parameter_ranges) == dict(arm.parameter_ranges) == arm_datagen.PARAMETER_RANGES
    assert (entry.act_rate_limit, entry.excitation_hold) == (arm.act_rate_limit, arm.excitation_hold)
    assert arm.state_map is arm_datagen.STATE_MAP and arm.state_map.dim == 10
    plant = entry.make_plant(1, {}, 0, "cpu")
    assert plant.markers == arm_datagen.MARKERS and plant.obs_spec == entry.obs_spec


def test_arm_markers_states_extend_the_arm_states():
    dt = arm_datagen.CONTROL_DT
    smap = arm_datagen.MARKER_ENTRY.states
    obs = np.random.default_rng(2).normal(size=(30, 17))
    states = smap(obs, dt)
    assert states.shape == (29, 22) and smap.lag == arm_datagen.STATE_MAP.lag == 1
    assert smap.names[:10] == arm_datagen.STATE_NAMES
    np.testing.assert_array_equal(states[:, :10], arm_datagen.STATE_MAP(obs, dt))
    for j in range(2):
        position, velocity = states[:, 10 + 6 * j : 13 + 6 * j], states[:, 13 + 6 * j : 16 + 6 * j]
        marker = obs[:, 11 + 3 * j : 14 + 3 * j]
        np.testing.assert_array_equal(position, marker[1:])
        np.testing.assert_allclose(velocity, (marker[1:] - marker[:-1]) / dt, rtol=1e-12)
        assert smap.names[10 + 6 * j : 16 + 6 * j] == tuple(
            f"marker_{j + 1}_{c}" for c in ("x", "y", "z", "vx", "vy", "vz")
        )
    with pytest.raises(ValueError, match="11 \\+ 3 M columns"):
        smap(obs[:, :13], dt)


def test_each_group_points_at_its_positions():
    smap = arm_datagen.MARKER_ENTRY.states
    groups = dict(smap.groups)
    assert list(groups) == ["tip_position", "marker_1_position", "marker_2_position"]
    assert groups["tip_position"] == dict(arm_datagen.STATE_MAP.groups)["tip_position"] == (0, 1, 2)
    for name, components in groups.items():
        prefix = name.removesuffix("_position")
        assert tuple(smap.names[c] for c in components) == (f"{prefix}_x", f"{prefix}_y", f"{prefix}_z")
    # the position states carry the observation's names, so training finds their unit (m) in the store's spec
    spec = arm_datagen.MARKER_ENTRY.obs_spec
    units = dict(zip(spec.names, spec.units, strict=True))
    assert [units.get(smap.names[c]) for components in groups.values() for c in components] == ["m"] * 9


def test_arm_markers_stores_hold_the_arm_stores_observations_plus_the_markers(tmp_path):
    kw = dict(episodes=2, seconds=0.4, device="cpu", seed=3, world_count=2, workers=1, progress=False)
    generate("arm", out=tmp_path / "arm.zarr", **kw)
    generate("arm-markers", out=tmp_path / "markers.zarr", **kw)
    arm = DatasetStore.open(tmp_path / "arm.zarr", mode="r")
    marked = DatasetStore.open(tmp_path / "markers.zarr", mode="r")
    assert marked.robot == "arm-markers" and marked.obs_spec == arm_datagen.MARKER_ENTRY.obs_spec
    for a, m in zip(arm.episodes(), marked.episodes(), strict=True):
        assert m.obs.shape == (21, 17)
        np.testing.assert_array_equal(m.obs[:, :11], a.obs)
        np.testing.assert_array_equal(m.act, a.act)
        assert np.ptp(m.obs[:, 11:], axis=0).max() > 1e-4  # the markers move with the arm


def test_a_fresh_process_finds_arm_markers_by_name():
    """``softsim datagen arm-markers`` and training resolve the entry before anything imported the arm."""
    code = (
        "from softsim import datagen as d; assert 'arm-markers' in d.robot_names(); "
        "print(d.get_robot('arm-markers').obs_spec.dim)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-1] == "17"
    assert "arm-markers" in robot_names()
