"""The arm as a plant behind its wire protocol (bridges.arm_plant): the same observations as the Warp arm
where the protocol adds nothing, every command through the bytes, limits refused by name, seeded runs
identical."""

from __future__ import annotations

import time

import numpy as np
import pytest

from bridges.arm_plant import EmulatedArmPlant, LinkTiming
from bridges.arm_protocol import MotorGeometry
from bridges.errors import ConfigError, LimitViolation
from softsim.arm.plant import ArmPlant

USTEPS_PER_RAD = MotorGeometry().usteps_per_rad


def slow_commands(steps: int, worlds: int, seed: int = 0) -> np.ndarray:
    """Capstan commands (steps, worlds, 4) [rad] a stepper follows within a period: 0.2 rad sines of 2 s."""
    phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, (1, worlds, 4))
    t = np.arange(1, steps + 1)[:, None, None] * 0.02
    return 0.2 * np.sin(np.pi * t + phase) * np.minimum(1.0, t / 0.5)


def test_the_first_observation_is_the_warp_arms_to_float32_and_markers_come_through():
    emulated = EmulatedArmPlant(world_count=2, markers=(0.5,))
    direct = ArmPlant(world_count=2, markers=(0.5,))
    first = emulated.reset()
    assert first.shape == (2, 14) == direct.reset().shape
    np.testing.assert_allclose(first, direct.reset(), atol=1e-7)  # float32 on the tracker's wire
    emulated.close()


def test_under_slow_commands_the_tip_follows_the_warp_arm_within_the_steppers_lag():
    """Commands a motor reaches within a period: the tip stays within 1.5 mm of the arm driven directly, and
    the capstans the encoders report are the commands to within the lag of one ramp. The difference is the
    protocol's: each command leaves one state round trip (10 ms at 115200 baud) into its period and ramps
    from there, in microsteps (1.1 mm measured; 0.12 mm when the host skips the state request and the
    capstans it reads are a period old instead)."""
    steps = 100
    U = slow_commands(steps, 2)
    parameters = {"youngs_modulus": np.array([1.0e6, 1.3e6])}
    emulated = EmulatedArmPlant(world_count=2, parameters=parameters)
    direct = ArmPlant(world_count=2, parameters=parameters)
    emulated.reset(), direct.reset()
    worst_tip, worst_capstan = 0.0, 0.0
    for u in U:
        a, b = emulated.step(u), direct.step(u)
        worst_tip = max(worst_tip, float(np.abs(a[:, :3] - b[:, :3]).max()))
        worst_capstan = max(worst_capstan, float(np.abs(a[:, 7:11] - u).max()))
    assert worst_tip < 1.5e-3
    assert worst_capstan < 0.02
    np.testing.assert_allclose(emulated.node_positions(), direct.node_positions(), atol=1.5e-3)
    # the stiffer arm in world 1 moved less: the per-world parameters reached the arms behind the devices
    assert not np.allclose(emulated.node_positions()[0], emulated.node_positions()[1], atol=1e-3)
    emulated.close()


def test_every_period_is_one_set_targets_through_the_bytes_at_the_commanded_microsteps():
    steps = 25
    U = slow_commands(steps, 1, seed=3)
    plant = EmulatedArmPlant(world_count=1)
    plant.reset()
    for u in U:
        plant.step(u)
    device = plant.devices[0]
    executed = [e.usteps for e in device.executed]
    assert executed == [tuple(round(a * USTEPS_PER_RAD) for a in u[0]) for u in U]
    stats = plant.link_statistics()
    assert stats["frames_sent"] >= 2 * steps  # a SET_TARGETS and a state request each period
    assert stats["device_rejected"] == 0 and stats["watchdog_trips"] == 0
    # the round trip of a state request at 115200 baud with 1 ms each way: a few ms, under a period
    assert 0.002 < stats["rtt_mean_s"] < 0.02
    plant.close()
    assert plant.link_statistics() == stats  # kept after the links close


def test_a_longer_link_latency_lengthens_the_round_trip():
    rtts = []
    for latency in (0.001, 0.005):
        plant = EmulatedArmPlant(timing=LinkTiming(serial_latency_s=latency))
        plant.reset()
        for u in slow_commands(5, 1):
            plant.step(u)
        rtts.append(plant.link_statistics()["rtt_mean_s"])
        plant.close()
    assert rtts[1] - rtts[0] == pytest.approx(2 * 0.004, abs=0.0015)


def test_a_command_past_the_soft_limit_is_refused_by_name_and_never_reaches_the_device():
    plant = EmulatedArmPlant(world_count=2)
    plant.reset()
    plant.step(np.zeros((2, 4)))
    before = [len(d.executed) for d in plant.devices]
    over = np.zeros((2, 4))
    over[0, 2] = 2 * np.pi + 0.1  # a turn and a bit: past the travel
    with pytest.raises(LimitViolation, match="soft_limit_max"):
        plant.step(over)
    assert len(plant.devices[0].executed) == before[0]
    assert all(max(abs(x) for e in d.executed for x in e.usteps) < 6.4 * USTEPS_PER_RAD for d in plant.devices)
    plant.close()


@pytest.mark.parametrize(
    ("u", "fragment"),
    [(np.zeros((1, 4)), r"shape \(1, 4\); expected \(2, 4\)"), (np.full((2, 4), np.nan), "NaN")],
)
def test_bad_commands_are_refused(u, fragment):
    plant = EmulatedArmPlant(world_count=2)
    plant.reset()
    with pytest.raises(ValueError, match=fragment):
        plant.step(u)
    plant.close()


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="serial_latency_s"):
        LinkTiming(serial_latency_s=0.3)
    with pytest.raises(ConfigError, match="pose_loss_rate"):
        LinkTiming(pose_loss_rate=1.0)
    with pytest.raises(ValueError, match="world_count"):
        EmulatedArmPlant(world_count=0)
    with pytest.raises(ValueError, match="youngs_modulus"):
        EmulatedArmPlant(world_count=3, parameters={"youngs_modulus": np.ones(2)})
    with pytest.raises(RuntimeError, match="reset"):
        EmulatedArmPlant().step(np.zeros((1, 4)))


def test_two_seeded_runs_are_identical_and_another_seed_draws_other_noise():
    from softsim.arm.config import CameraConfig

    def run(seed):
        plant = EmulatedArmPlant(world_count=2, seed=seed, camera=CameraConfig(noise_std=1e-3))
        out = [plant.reset()] + [plant.step(u) for u in slow_commands(10, 2)]
        plant.close()
        return np.array(out)

    a, b, c = run(4), run(4), run(5)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[:, :, :3], c[:, :, :3])


def test_realtime_paces_each_period_to_the_wall_clock():
    plant = EmulatedArmPlant(realtime=True)
    plant.reset()
    start = time.perf_counter()
    for u in slow_commands(10, 1):
        plant.step(u)
    assert time.perf_counter() - start >= 10 * 0.02 - 1e-3
    assert plant.overruns < 10  # a period computes in a few ms; on a loaded machine some may overrun
    plant.close()
    fast = EmulatedArmPlant()
    fast.reset()
    for u in slow_commands(10, 1):
        fast.step(u)
    assert fast.overruns == 0  # counted only when paced


def test_the_link_statistics_of_parts_join_into_those_of_the_whole():
    from bridges.arm_plant import join_link_statistics

    a = {
        "worlds": 2,
        "frames_sent": 10,
        "device_rejected": 1,
        "rtt_mean_s": 0.01,
        "rtt_max_s": 0.02,
        "watchdog_trips": 0,
    }
    b = {
        "worlds": 1,
        "frames_sent": 4,
        "device_rejected": 0,
        "rtt_mean_s": 0.04,
        "rtt_max_s": 0.05,
        "watchdog_trips": 1,
    }
    joined = join_link_statistics([a, b])
    assert joined == {**joined, "worlds": 3, "frames_sent": 14, "device_rejected": 1, "rtt_max_s": 0.05}
    assert joined["rtt_mean_s"] == pytest.approx(0.02) and joined["watchdog_trips"] == 1


def test_frame_times_are_the_periods_own_unless_the_trackers_frame_was_lost():
    clean = EmulatedArmPlant(world_count=2)
    clean.reset()
    lossy = EmulatedArmPlant(world_count=2, timing=LinkTiming(pose_loss_rate=0.2))  # its first frames arrive
    lossy.reset()
    late = 0
    for k, u in enumerate(slow_commands(20, 2), start=1):
        clean.step(u)
        lossy.step(u)
        np.testing.assert_allclose(clean.frame_times, k * 0.02, atol=1e-6)
        assert (lossy.frame_times <= k * 0.02 + 1e-6).all()
        late += int((lossy.frame_times < k * 0.02 - 1e-6).sum())
    assert late > 0  # some frames lost: the host held an older pose
    clean.close(), lossy.close()
