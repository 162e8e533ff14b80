"""The fish's lab twin (bridges/twins/fish.py, pymunk): closed forms of its drag, its walls, determinism, its
gap to softsim's fish; the fish behind the emulated STM32 through the bytes (bridges/fish_plant.py); a
recording through it (bridges/record.py); one-line errors."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from bridges.errors import ConfigError, LimitViolation
from bridges.fish_plant import EmulatedFishPlant, FishLinkTiming, TankCamera
from bridges.fish_protocol import ANGLE_LSB_RAD, RATE_LSB_RAD_S
from bridges.record import record
from bridges.twins.fish import FishTwin, FishTwinPlant
from softsim.datagen import draw_episode, get_robot
from softsim.datasets import DatasetStore
from softsim.fish.observe import OBS_SPEC

pytest.importorskip("pymunk")

REST = np.array([0.0, 0.5, 0.0])
"""No tail beat: amplitude 0, bias 0 (the oscillator runs at 0.5 Hz with nothing to drive)."""
LONG_TANK = (-10.0, 10.0, -1.0, 1.0)
"""A tank long enough that a towed or gliding fish never meets a wall [m]."""


def _run(plant, u, steps):
    return np.array([plant.step(u)[0] for _ in range(steps)])


def _straight(dt=0.001, **changes):
    """A twin whose tail, at rest, gives no force (the fin aligned): only the body's drag acts."""
    return FishTwin(fin_misalignment=0.0, dt=dt, tank_bounds=LONG_TANK, **changes)


@pytest.mark.parametrize("force", [0.3, 1.0])
def test_a_tow_force_settles_where_drag_balances_it_and_follows_tanh_to_first_order_in_dt(force):
    """Towed from rest by F along the body: u(t) = u* tanh(t / tau), u* = sqrt(F / (1/2 rho C_D A)), tau = m /
    sqrt(F 1/2 rho C_D A). pymunk's Euler step is explicit in the drag: the steady state is exact, and the
    transient's error is first order in dt, under dt x the largest acceleration F / m (0.18 of it measured;
    halving dt halves it)."""
    errors = []
    for dt in (0.001, 0.0005):
        twin = _straight(dt)
        plant = twin.plant()
        plant.tow_force = force
        obs = _run(plant, REST, 600)  # 12 s: 16 tau at 0.3 N
        t = 0.02 * np.arange(1, 601)
        terminal = twin.terminal_speed(force)
        assert terminal == pytest.approx(math.sqrt(force / (0.5 * 1000.0 * 1.9 * twin.frontal_area)))
        tau = twin.mass / math.sqrt(force * twin.drag["surge"])
        errors.append(np.abs(obs[:, 3] - terminal * np.tanh(t / tau)).max())
        assert errors[-1] < 0.5 * dt * force / twin.mass
        assert obs[-1, 3] == pytest.approx(terminal, rel=1e-12)
        assert not np.abs(obs[:, [1, 2, 4]]).any()  # straight: no sway, no turn
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.05)


def test_without_thrust_a_glide_and_a_spin_decay_as_quadratic_drag_says():
    """Glide from U0: U = U0 / (1 + k U0 t / m), x = (m / k) ln(1 + k U0 t / m); spin from w0 (no fin drag,
    so only the yaw drag c acts): w = w0 / (1 + c w0 t / I), heading = (I / c) ln(1 + c w0 t / I); each to
    within dt x its largest deceleration."""
    twin = _straight()
    plant = twin.plant()
    plant.reset(velocity=(0.3, 0.0, 0.0))
    obs = _run(plant, REST, 100)
    t = 0.02 * np.arange(1, 101)
    k, m = twin.drag["surge"], twin.mass
    a0 = k * 0.3**2 / m
    np.testing.assert_allclose(obs[:, 3], 0.3 / (1 + k * 0.3 * t / m), atol=0.5 * twin.dt * a0)
    np.testing.assert_allclose(obs[:, 0], m / k * np.log1p(k * 0.3 * t / m), atol=0.5 * twin.dt * 0.3)
    assert obs[-1, 3] < 0.3 / 2  # halved within 2 s (models.md 2.4.3: 1.2 s for softsim's C_D 0.8)
    spin = _straight(fin_drag_coefficient=0.0)
    plant = spin.plant()
    plant.reset(velocity=(0.0, 0.0, 2.0))
    obs = _run(plant, REST, 100)
    c, inertia = spin.yaw_drag, spin.yaw_inertia
    np.testing.assert_allclose(obs[:, 4], 2.0 / (1 + c * 2.0 * t / inertia), atol=0.5 * spin.dt * c * 4 / inertia)
    np.testing.assert_allclose(obs[:, 2], inertia / c * np.log1p(c * 2.0 * t / inertia), atol=0.5 * spin.dt * 2.0)


@pytest.mark.parametrize("force", [5.0, 200.0])
def test_a_wall_stops_the_fish_and_it_never_passes_through(force):
    """Towed into the x_max wall at up to 4 m/s (4 mm a step against a 0.1 m wall): the nose stops at the wall
    within pymunk's 0.5 mm slop plus a step of approach, the fish comes to rest against it, and contacts are
    counted. A circular obstacle stops it the same way."""
    twin = FishTwin(fin_misalignment=0.0, initial_pose=(1.0, 0.0, 0.0))
    plant = twin.plant()
    plant.tow_force = force
    obs = _run(plant, REST, 150)
    reach = obs[:, 0] + twin.nose  # the capsule's front [m]
    step = twin.terminal_speed(force) * twin.dt
    assert reach.max() <= twin.tank_bounds[1] + 5e-4 + step
    assert reach[-1] > twin.tank_bounds[1] - 5e-3 and abs(obs[-1, 3]) < 1e-3 and plant.contacts > 0
    post = FishTwin(fin_misalignment=0.0, obstacles=((0.6, 0.0, 0.1),)).plant()
    post.tow_force = force
    obs = _run(post, REST, 150)
    assert (obs[:, 0] + twin.nose).max() <= 0.6 - 0.1 + 5e-4 + step and post.contacts > 0


def _gaits(steps, seed=0):
    rng = np.random.default_rng(seed)
    held = rng.uniform([0.0, 0.5, -0.3], [0.5, 3.0, 0.3], (steps // 10, 3))
    return np.repeat(held, 10, axis=0)


def test_two_runs_of_one_seed_are_bit_identical_and_the_seed_moves_only_the_sensors():
    gaits = _gaits(100)
    runs = [np.array([p.step(u)[0] for u in gaits]) for p in (FishTwinPlant(seed=4), FishTwinPlant(seed=4))]
    np.testing.assert_array_equal(runs[0], runs[1])
    other = FishTwinPlant(seed=5)
    third = np.array([other.step(u)[0] for u in gaits])
    np.testing.assert_array_equal(third[:, :5], runs[0][:, :5])  # the physics is the seed's no more than yours
    assert np.abs(third[:, 5:] - runs[0][:, 5:]).max() > 1e-3  # the IMU's noise is
    replay = FishTwinPlant(seed=4)
    replay.reset(seed=4)
    np.testing.assert_array_equal(np.array([replay.step(u)[0] for u in gaits]), runs[0])


def test_the_twin_is_not_softsims_fish_under_the_same_gaits():
    """From the same start: (30 deg, 3 Hz) straight and (20 deg, 2 Hz, 10 deg) turning. Measured: 8.6 and
    9.5 cm apart after 1 s, 38 and 50 cm after 5 s; the twin is the slower (0.30 against 0.38 m/s at the top)
    and turns less, the same way."""
    from softsim.fish import FishConfig, FishPlant

    u = np.array([[math.radians(30.0), 3.0, 0.0], [math.radians(20.0), 2.0, math.radians(10.0)]])
    sim = FishPlant(FishConfig(), world_count=2, device="cpu", control_dt=0.02)
    sim.reset()
    twins = [FishTwinPlant(control_dt=0.02) for _ in u]
    s, t = [], []
    for _ in range(250):
        s.append(sim.step(u)[:, :5])
        t.append(np.concatenate([p.step(g) for p, g in zip(twins, u, strict=True)])[:, :5])
    s, t = np.array(s), np.array(t)
    gap_1s = np.linalg.norm(s[49, :, :2] - t[49, :, :2], axis=-1)
    gap_5s = np.linalg.norm(s[-1, :, :2] - t[-1, :, :2], axis=-1)
    assert (gap_1s > 0.05).all() and (gap_5s > 0.3).all()
    speed_sim, speed_twin = s[-100:, :, 3].mean(0), t[-100:, :, 3].mean(0)
    assert ((speed_twin > 0.6 * speed_sim) & (speed_twin < 0.9 * speed_sim)).all()  # plausible, and slower
    turn_sim, turn_twin = s[-100:, 1, 4].mean(), t[-100:, 1, 4].mean()
    assert turn_sim < turn_twin < 0  # positive bias turns both clockwise
    assert all(p.contacts == 0 for p in twins)


def test_through_the_bytes_the_twin_gives_softsims_observations_the_labs_way():
    """With an exact camera: the position is the twin's at the period's end (float32), the heading and yaw
    rate the IMU's of the plant step 0.14 s earlier (to one JY901B unit: the telemetry of two periods back),
    the forward speed the tracker's displacement over the period; one SET_GAIT per period, as commanded."""
    twin = FishTwin(camera_noise_std=0.0, camera_latency=0.0, pose_loss_rate=0.0)
    plant = EmulatedFishPlant(world_count=2, twin=twin, seed=1)
    first = plant.reset()
    assert first.shape == (2, OBS_SPEC.dim) and plant.obs_spec is OBS_SPEC
    imu = [[] for _ in range(2)]
    for w, fish in enumerate(plant.fish):
        step = fish.step

        def recording(u, step=step, log=imu[w], fish=fish):
            obs = step(u)
            log.append((round(fish.time / 0.02), obs[0].copy()))
            return obs

        fish.step = recording
    gaits = np.stack([_gaits(40, seed=2), _gaits(40, seed=3)], axis=1)
    rows, truths = [], []
    for u in gaits:
        rows.append(plant.step(u))
        truths.append(plant.truth())
    rows, truths = np.array(rows), np.array(truths)
    OBS_SPEC.check(rows)
    np.testing.assert_allclose(rows[:, :, :2], truths[:, :, :2], atol=1e-6)
    for w in range(2):
        by_step = dict(imu[w])
        for k in range(3, len(rows)):
            lagged = by_step[5 * (k + 1) - 7]  # the plant step 0.14 s before the period's end
            assert abs(math.remainder(rows[k, w, 2] - lagged[5], 2 * math.pi)) <= ANGLE_LSB_RAD
            assert abs(rows[k, w, 4] - lagged[6]) <= RATE_LSB_RAD_S
        displacement = np.diff(truths[:, w, :2], axis=0) / 0.1
        along = displacement[:, 0] * np.cos(rows[1:, w, 2]) + displacement[:, 1] * np.sin(rows[1:, w, 2])
        np.testing.assert_allclose(rows[1:, w, 3], along, atol=1e-5)
        executed = [(e.amplitude_cdeg, e.frequency_mhz, e.bias_cdeg) for e in plant.devices[w].executed]
        sent = [
            (round(math.degrees(a) * 100), round(f * 1000), round(math.degrees(b) * 100)) for a, f, b in gaits[:, w]
        ]
        assert executed == sent
    assert plant.link_statistics()["watchdog_trips"] == 0
    again = EmulatedFishPlant(world_count=2, twin=twin, seed=1)
    again.reset()
    np.testing.assert_array_equal(np.array([again.step(u) for u in gaits]), rows)  # seeded, deterministic
    plant.close(), again.close()


def test_softsims_fish_behind_the_bytes_swims_and_starts_as_softsims_plant():
    plant = EmulatedFishPlant(world_count=1, camera=TankCamera(noise_std=1e-3, latency=0.04))
    np.testing.assert_allclose(plant.reset(), 0.0, atol=5e-3)  # at rest at the origin, a noisy camera
    u = np.array([[math.radians(25.0), 2.0, 0.0]])
    rows = np.array([plant.step(u)[0] for _ in range(20)])
    assert rows[-1, 0] > 0.2 and rows[-5:, 3].mean() > 0.1  # it swims forward, by the tracker's reckoning
    with pytest.raises(LimitViolation, match="amplitude"):  # the bridge refuses, nothing is clamped
        plant.step(np.array([[math.radians(45.0), 2.0, 0.0]]))
    plant.close()


def test_a_recording_through_the_twin_says_what_was_behind_the_bridge(tmp_path):
    from control.training import load_trajectories

    stats = record(
        "fish", episodes=2, seconds=2.0, out=tmp_path / "twin", world_count=2, twin=FishTwin(), progress=False
    )
    store = DatasetStore.open(tmp_path / "twin", mode="r")
    assert stats["stored"] == len(store) >= 2 and store.robot == "fish"
    for e in store.episodes():
        p = e.provenance
        assert p["behind"].startswith("lab twin FishTwin(") and p["bridge"] == "bridges.fish.FishBridge"
        assert p["device_id"] == "0xF15E0001" and e.source == "real" and e.parameters == {} and e.seed is None
        np.testing.assert_allclose(np.diff(e.t), 0.1, atol=2e-6)
        start = round(p["device_time_start_s"] / 0.1)
        act = draw_episode(get_robot("fish"), 0, p["episode"], 21)[1][start : start + len(e)]
        np.testing.assert_array_equal(e.act, act.astype(np.float32))
    record("fish", episodes=1, seconds=1.0, out=tmp_path / "sim", world_count=1, progress=False)
    sim = DatasetStore.open(tmp_path / "sim", mode="r")
    assert sim.episode(0).provenance["behind"] == "softsim fish" and len(sim.episode(0)) == 11
    trajs, dt, smap = load_trajectories(sim)
    assert dt == pytest.approx(0.1) and smap.name == "fish_pose_speed_yaw_rate" and len(trajs) == 1


def test_bad_input_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    from softsim.cli import main

    cases = [
        (ValueError, "mass", lambda: FishTwin(mass=0.0)),
        (ValueError, "tank_bounds", lambda: FishTwin(tank_bounds=(1.0, 0.0, -1.0, 1.0))),
        (ValueError, r"obstacles\[0\]", lambda: FishTwin(obstacles=((0.0, 0.0, -0.1),))),
        (ValueError, "servo_rate_limit", lambda: FishTwin(servo_rate_limit=math.nan)),
        (ValueError, "whole number", lambda: FishTwinPlant(control_dt=0.0105)),
        (ValueError, "frequency", lambda: FishTwinPlant().step([0.1, 5.0, 0.0])),
        (ValueError, "shape", lambda: FishTwinPlant().step(np.zeros((2, 3)))),
        (ValueError, "twin sets parameters", lambda: EmulatedFishPlant(twin=FishTwin(), parameters={"fin_mass": 0.1})),
        (
            ValueError,
            "timing.pose_loss_rate",
            lambda: EmulatedFishPlant(twin=FishTwin(), timing=FishLinkTiming(pose_loss_rate=0.1)),
        ),
        (ValueError, "not a per-world parameter", lambda: EmulatedFishPlant(parameters={"fin_span": 0.1})),
        (ValueError, "control_dt", lambda: EmulatedFishPlant(control_dt=0.05)),
        (ConfigError, "whole camera frames", lambda: TankCamera(latency=0.03)),
        (ConfigError, "radio_latency_s", lambda: FishLinkTiming(radio_latency_s=-0.1)),
        (ValueError, "plant = 'serial'", lambda: record("fish", plant="serial", episodes=1, seconds=1, out=tmp_path)),
    ]
    for kind, message, call in cases:
        with pytest.raises(kind, match=message) as err:
            call()
        assert "\n" not in str(err.value)
    argv = [
        "record",
        "fish",
        "--twin",
        "--pose-loss",
        "0.1",
        "--episodes",
        "1",
        "--seconds",
        "1",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 2
    assert "--pose-loss and --twin" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "pymunk", None)
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'softsim\[twin\]'"):
        FishTwinPlant()


def test_the_outline_follows_the_rigid_tail_and_a_scenes_tank_is_the_twins():
    """The body points (softsim's order): straight at rest along the heading, nose to trailing edge the twin's
    length; at a held servo angle the tail's points lie on one line from the servo joint at the fin's angle.
    In a scene's tank the twin takes its walls, the circles of its spheres in the swim plane and its start."""
    from bridges.twins.fish import twin_in_tank
    from softsim.fish.config import FishConfig

    tw = FishTwin(fin_misalignment=0.0)
    plant = FishTwinPlant(tw, seed=0)
    plant.reset(pose=(0.5, -0.2, 0.7))
    points = plant.body_points()
    e = np.array([math.cos(0.7), math.sin(0.7)])
    np.testing.assert_allclose(points[0], np.array([0.5, -0.2]) + tw.nose * e, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(
        points[-1], np.array([0.5, -0.2]) - (tw.joint + tw.tail_length) * e, rtol=1e-5, atol=1e-8
    )
    d = points[1:] - points[0]
    np.testing.assert_allclose(d[:, 0] * e[1] - d[:, 1] * e[0], 0.0, atol=1e-12)  # on the axis
    for _ in range(25):  # a held bias: the servo settles at it
        obs = plant.step([0.0, 0.5, 0.3])
    points, heading = plant.body_points(), obs[0, 2]
    tail = points[2:] - points[1]
    angles = np.arctan2(tail[:, 1], tail[:, 0]) - (heading + math.pi)
    np.testing.assert_allclose(
        np.remainder(angles - plant.servo_angle + math.pi, 2 * math.pi) - math.pi, 0.0, atol=1e-9
    )
    assert np.isclose(np.linalg.norm(tail[-1]), tw.tail_length)

    tank = FishConfig(tank_bounds=(-4.0, 4.0, -2.5, 2.5), obstacles=((1.3, 0.0, 0.0, 0.6), (0, 1, 0.3, 0.5)),
                      initial_pose=(0.0, 0.0, -math.pi / 2))  # fmt: skip
    placed = twin_in_tank(tank)
    assert placed.tank_bounds == (-4.0, 4.0, -2.5, 2.5) and placed.initial_pose == (0.0, 0.0, -math.pi / 2)
    assert placed.obstacles == ((1.3, 0.0, 0.6), (0.0, 1.0, 0.4))
    assert placed.thrust_gain == FishTwin().thrust_gain  # its own physics otherwise
    with pytest.raises(ValueError, match="open water"):
        twin_in_tank(FishConfig(tank_bounds=None))
