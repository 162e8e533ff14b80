"""The cockroach's lab twin (bridges/twins/cockroach.py, pymunk): closed forms of its ground drag, its walls, its
response and habituation law, determinism, its gap to softsim's cockroach; the animal behind the emulated
backpack through the bytes (bridges/backpack_plant.py); a recording through it (bridges/record.py); one-line
errors."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from backpack_rig import TEST_KEY, limit_violations

from bridges.backpack_plant import ArenaCamera, BackpackLinkTiming, EmulatedBackpackPlant, TrainShape
from bridges.errors import ConfigError, LimitViolation
from bridges.record import record
from bridges.twins.cockroach import CockroachTwin
from bridges.twins.cockroach_plant import CockroachTwinPlant
from softsim.cockroach.observe import OBS_SPEC
from softsim.datagen import draw_episode, get_robot
from softsim.datasets import DatasetStore

pytest.importorskip("pymunk")

REST = np.array([0.0, 40.0])
"""No stimulus (the current is then ignored)."""
WIDE = (-5.0, 5.0, -5.0, 5.0)
"""An arena no test animal reaches the walls of [m]."""
QUIET = dict(walk_stop_bouts=False, meander_std=0.0, wrong_direction_probability=0.0, arena_bounds=WIDE)
"""A twin that walks straight, always."""
RELIABLE = dict(QUIET, response_probability=1.0, probability_habituation=0.0)
"""A quiet twin that responds to every train (its magnitude still habituates)."""


def _run(plant, u, steps):
    return np.array([plant.step(u)[0] for _ in range(steps)])


@pytest.mark.parametrize("speed", [0.02, 0.05])
def test_a_constant_drive_settles_where_the_ground_drag_balances_it_first_order_in_dt(speed):
    """Walking from rest with the drive (m / tau_v) v: u = v (1 - exp(-t / tau_v)). pymunk's Euler step is
    explicit in the drag, so the speed settles at v exactly and the transient's error is v dt / (2 e tau_v) to
    first order (halving dt halves it); straight ahead, no sway and no turn."""
    errors = []
    for dt in (0.002, 0.001):
        twin = CockroachTwin(**QUIET, base_speed=speed, dt=dt)
        plant = twin.plant()
        u, x = [], []
        for _ in range(200):  # 10 s: 67 tau_v
            x.append(plant.step(REST)[0])
            u.append(plant.forward_speed)
        t = 0.05 * np.arange(1, 201)
        tau = twin.mass / twin.damping["forward"]
        assert tau == pytest.approx(twin.speed_time_constant)
        errors.append(np.abs(np.array(u) - speed * -np.expm1(-t / tau)).max())
        assert errors[-1] < 1.1 * speed * dt / (2 * math.e * tau)
        assert u[-1] == pytest.approx(speed, rel=1e-12)
        assert not np.abs(np.array(x)[:, 1:]).any()  # y and heading stay exactly 0
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.05)


@pytest.mark.parametrize("speed", [0.05, 0.5])
def test_a_wall_stops_the_animal_and_it_never_passes_through(speed):
    """Walking into the x_max wall (wall-following off): the nose stops at the wall within pymunk's 0.2 mm slop
    plus a step of approach, and the animal rests against it. With wall-following (the default) an animal
    meeting the wall at 60 deg stays in the arena, keeps to the walls and walks on along them, out of the
    corners too; a circular obstacle stops it as a wall does."""
    twin = CockroachTwin(**dict(QUIET, arena_bounds=(-0.5, 0.5, -0.4, 0.4)), base_speed=speed, wall_turn_gain=0.0)
    plant = twin.plant()
    plant.reset(pose=(0.3, 0.0, 0.0))
    obs = _run(plant, REST, 100)
    nose = obs[:, 0] + 0.5 * twin.body_length
    assert nose.max() <= 0.5 + 2e-4 + speed * twin.dt
    assert nose[-1] > 0.5 - 1e-3 and abs(plant.forward_speed) < 1e-3 * speed and plant.contacts > 0
    assert not np.abs(obs[:, 1:]).any()  # head-on: no slide, no turn
    follow = CockroachTwin(**dict(QUIET, arena_bounds=(-0.5, 0.5, -0.4, 0.4)), base_speed=speed).plant()
    follow.reset(pose=(0.3, 0.0, math.radians(60.0)))
    obs, touching = [], []
    for _ in range(200):
        obs.append(follow.step(REST)[0])
        touching.append(follow.contacts)
    obs, r = np.array(obs), 0.5 * twin.body_width
    clearance = np.minimum(0.5 - np.abs(obs[:, 0]), 0.4 - np.abs(obs[:, 1]))  # centre to the nearest wall [m]
    assert (clearance >= r - 5e-4).all()  # inside, whatever the angle
    met = int(np.argmax(np.array(touching) > 0))
    assert touching[-1] > 0 and (clearance[met:] < r + 0.02).all()  # it met the wall and keeps to the walls
    path = np.linalg.norm(np.diff(obs[met:, :2], axis=0), axis=1).sum()
    assert path > 0.25 * speed * 0.05 * (len(obs) - met - 1)  # on along them (turning at each), not stuck
    half = 0.5 * twin.body_length
    post = CockroachTwin(**QUIET, base_speed=speed, wall_turn_gain=0.0, obstacles=((0.15, 0.0, 0.05),)).plant()
    assert (_run(post, REST, 60)[:, 0] + half).max() <= 0.1 + 2e-4 + speed * twin.dt and post.contacts > 0


@pytest.mark.parametrize("current", [80.0, 150.0])
def test_a_rested_turn_is_the_law_in_closed_form_and_contraversive(current):
    """A reliable, rested animal standing still: nothing moves before the latency; then the left antenna turns
    it clockwise, the right antenna counter-clockwise, by g Omega(I) dt / (1 - exp(-dt / tau_turn)) with
    Omega(I) = Omega_ref (100 uA / I)^0.35, to the tail left after 10 s (exp(-9.6 / 1.2) of it, and 1.05 x that
    through the yaw's 0.06 s lag)."""
    twin = CockroachTwin(**RELIABLE, base_speed=0.0)
    expected = twin.turn_angle(current)
    assert expected == pytest.approx(twin.turn_rate * (100.0 / current) ** 0.35 * 1.2, rel=twin.dt / 2.4 + 1e-6)
    for code, sign in ((1.0, -1.0), (2.0, 1.0)):
        plant = twin.plant()
        obs = np.array([plant.step([code, current])[0], *_run(plant, REST, 199)])
        latency = plant.trains[0].latency_s
        assert latency >= twin.latency_min and not obs[: int(latency / 0.05), 2].any()
        assert obs[-1, 2] == pytest.approx(sign * expected, rel=1.1 * math.exp(-(10.0 - latency) / 1.2))
        assert not np.abs(obs[:, :2]).any()  # a turn on the spot


def _series(twin, times, plant_dt=0.05, code=1.0, current=100.0):
    """Trains at ``times`` [s] (whole plant steps), then 10 s; heading after each plant step and the plant."""
    plant = twin.plant()
    onsets = {round(t / plant_dt) for t in times}
    end = max(onsets) + 200
    return np.array([plant.step([code, current] if k in onsets else REST)[0] for k in range(end)]), plant


def test_habituation_falls_with_repeated_trains_faster_at_short_intervals_and_recovers_with_rest():
    """The twin's law: at a train every D, the n-th sees the trace h_n = r (1 - r^n) / (1 - r), r = exp(-D /
    tau_rec), and gain g_n = 1 / (1 + kappa h_n); each turn is g_n x the rested one (each window's heading change
    to the tail of the last, exp(-5.6 / 1.2)); the 6th train's gain is lower at D = 2 s than at 6 s; after 60 s
    of rest the trace is exp(-60 / tau_rec) of what it was, and the turn comes back."""
    twin = CockroachTwin(**RELIABLE, base_speed=0.0, recovery_time=30.0, dt=0.005)  # tau_rec short: a short test
    rested = twin.turn_angle(100.0)
    gains = {}
    for interval in (2.0, 6.0):
        obs, plant = _series(twin, [interval * n for n in range(6)])
        expected = [twin.gain(twin.trace_before(n, interval)) for n in range(6)]
        np.testing.assert_allclose([t.gain for t in plant.trains], expected, rtol=1e-12)
        assert all(np.diff(expected) < 0)
        assert obs[-1, 2] == pytest.approx(-rested * sum(expected), rel=1e-3)  # every turn, summed
        if interval == 6.0:
            k = round(interval / 0.05)
            turns = -np.diff(np.concatenate([[0.0], obs[k - 1 :: k, 2]]))[:6]
            np.testing.assert_allclose(turns, rested * np.array(expected), rtol=0.02)
        gains[interval] = expected[-1]
    assert gains[2.0] < gains[6.0] < 0.5  # faster at the shorter interval
    obs, plant = _series(twin, [0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 70.0])
    trace = (twin.trace_before(5, 2.0) + 1.0) * math.exp(-60.0 / 30.0)
    assert plant.trains[-1].gain == pytest.approx(twin.gain(trace), rel=1e-12)
    assert plant.trains[-1].gain > 0.75 and gains[2.0] < 0.4
    assert obs[-1, 2] - obs[-201, 2] == pytest.approx(-rested * twin.gain(trace), rel=1e-3)


def _stimulation(steps, seed):
    rng = np.random.default_rng(seed)
    u = np.tile(REST, (steps, 1))
    for k in range(0, steps, 30):
        u[k] = (rng.integers(1, 4), rng.uniform(40.0, 160.0))
    return u


def test_two_runs_of_one_seed_are_bit_identical_and_the_seed_is_the_animals_draws():
    """The default twin (bouts, meander, random responses and latencies) under one stimulation: two plants of
    seed 4 and a reset to seed 4 are bit-identical; seed 5 is another walk."""
    u = _stimulation(300, 0)
    runs = [np.array([p.step(a)[0] for a in u]) for p in (CockroachTwinPlant(seed=4), CockroachTwinPlant(seed=4))]
    np.testing.assert_array_equal(runs[0], runs[1])
    replay = CockroachTwinPlant(seed=9)
    replay.reset(seed=4)
    np.testing.assert_array_equal(np.array([replay.step(a)[0] for a in u]), runs[0])
    other = np.array([p.step(a)[0] for p in [CockroachTwinPlant(seed=5)] for a in u])
    assert np.abs(other - runs[0]).max() > 1e-2


def test_the_twin_is_not_softsims_cockroach_under_the_same_stimulation():
    """Both reliable and without wandering, from the same start, at 100 uA. Measured: a rested left-antenna
    train turns the twin 84 deg, softsim's 115 deg; a cercal train adds 10.9 cm in 10 s to the twin's walk,
    7.6 cm to softsim's (at 3 cm/s own speed); before the 6th train of a series every 5 s the twin's gain is
    0.35, softsim's 0.51."""
    from softsim.cockroach import CockroachConfig, CockroachPlant

    quiet = dict(walk_stop_bouts=False, heading_noise_std=0.0, latency_std=0.0, wrong_direction_probability=0.0)
    animal = dict(responder=1, response_probability=1.0, turn_gain=1.0, run_gain=1.0, base_speed=0.03)
    animal.update(habituation_rate=0.15, recovery_time=600.0)  # the laws' medians

    def both(u):
        sim = CockroachPlant(CockroachConfig(**quiet), world_count=1, device="cpu", control_dt=0.05, **animal)
        sim.reset()
        twin = CockroachTwin(**RELIABLE).plant()
        rows, gains = [], []
        for a in u:
            gains.append(float(sim.state_0.gain.numpy()[0]))
            rows.append((sim.step(a[None])[0], twin.step(a)[0]))
        return np.array(rows), gains, twin

    rows, _, _ = both(np.array([[1.0, 100.0], *[REST] * 199]))
    turn_sim, turn_twin = np.degrees(rows[-1, :, 2])
    assert turn_sim == pytest.approx(-114.5, rel=0.03) and turn_twin == pytest.approx(-84.0, rel=0.01)
    run, _, _ = both(np.array([[3.0, 100.0], *[REST] * 199]))
    walk, _, _ = both(np.tile(REST, (200, 1)))
    added = np.linalg.norm(run[-1, :, :2], axis=1) - np.linalg.norm(walk[-1, :, :2], axis=1)
    assert added[0] == pytest.approx(0.076, abs=0.005) and added[1] == pytest.approx(0.109, abs=0.002)
    series = np.tile(REST, (600, 1))
    series[::100] = (1.0, 100.0)
    _, gains, twin = both(series[:501])
    assert gains[500] == pytest.approx(0.51, abs=0.01) and twin.trains[5].gain == pytest.approx(0.35, abs=0.01)


def test_through_the_bytes_the_twin_gives_softsims_observations_the_labs_way():
    """With an exact camera: the pose is the twin's at the period's end (float32 on the wire, the heading
    unwrapped from the tracker's yaw); the data generator's excitation, made admissible, goes through as signed
    trains the device accepts, every delivered train passes the limits (checked independently from the chip's
    registers), and the animal takes each at its current; seeded, deterministic."""
    twin = CockroachTwin(camera_noise_std=0.0, camera_heading_noise_std=0.0, camera_latency=0.0, pose_loss_rate=0.0)
    plant = EmulatedBackpackPlant(world_count=2, twin=twin, seed=1, key=TEST_KEY)
    first = plant.reset()
    assert (
        first.shape == (2, OBS_SPEC.dim)
        and plant.obs_spec is OBS_SPEC
        and plant.act_spec is get_robot("cockroach").act_spec
    )
    excitation = np.stack([draw_episode(get_robot("cockroach"), 0, i, 41)[1] for i in (3, 8)])
    act, notes = plant.admissible_actions(excitation)
    assert all(n["current_step_ua"] == 1.0 for n in notes) and sum(n["trains_kept"] for n in notes) >= 4
    rows = np.array([plant.step(act[:, k]) for k in range(40)])
    OBS_SPEC.check(rows)
    truth = plant.truth()
    np.testing.assert_allclose(rows[-1, :, :2], truth[:, :2], atol=1e-6)
    np.testing.assert_allclose(rows[-1, :, 2], truth[:, 2], atol=1e-5)  # unwrapped as the animal turned
    np.testing.assert_allclose(plant.frame_times, 20.0)
    for w, (device, animal) in enumerate(zip(plant.devices, plant.animals, strict=True)):
        sent = [(round(c) - 1, a) for c, a in act[w, :40] if round(c)]
        assert len(sent) == len(device.delivered) == len(animal.trains) >= notes[w]["trains_kept"] - 1
        assert [(t.channel, t.first_amplitude_na / 1000) for t in device.delivered] == sent
        assert [(t.code, t.current_ua) for t in animal.trains] == [(c + 1, a) for c, a in sent]
        assert limit_violations(device.delivered, plant.host_config.limits, 3) == []
        trains = [c for c in device.commands if c.msg_type == 0x11]
        assert all(c.accepted and c.auth_seq is not None for c in trains) and not device.rejected
    stats = plant.link_statistics()
    assert stats["watchdog_cuts"] == 0 and stats["device_rejected"] == 0 and stats["poses_lost"] == 0
    with pytest.raises(LimitViolation, match="amplitude_step"):  # the bridge refuses; nothing is rounded
        plant.step(np.array([[0.0, 40.0], [1.0, 93.5]]))
    again = EmulatedBackpackPlant(world_count=2, twin=twin, seed=1, key=TEST_KEY)
    again.reset()
    np.testing.assert_array_equal(np.array([again.step(act[:, k]) for k in range(40)]), rows)
    plant.close(), again.close()


def test_softsims_cockroach_behind_the_bytes_turns_as_softsims_plant():
    """A reliable softsim animal behind the backpack: a left-antenna train turns it clockwise by its calibrated
    114.5 deg (within 10 %, as tests/bridges/test_backpack_plant.py); a train within the rest is refused."""
    from softsim.cockroach import CockroachConfig

    quiet = CockroachConfig(
        walk_stop_bouts=False, heading_noise_std=0.0, latency_std=0.0, wrong_direction_probability=0.0
    )
    reliable = dict(responder=1, response_probability=1.0, turn_gain=1.0, run_gain=1.0)
    plant = EmulatedBackpackPlant(quiet, parameters=reliable, key=TEST_KEY, camera=ArenaCamera(noise_std=1e-3))
    np.testing.assert_allclose(plant.reset()[0, :2], 0.0, atol=5e-3)
    u = np.array([[1.0, 100.0], *[REST] * 9])
    rows = np.array([plant.step(a[None])[0] for a in u])
    assert -rows[-1, 2] == pytest.approx(math.radians(114.5), rel=0.1)
    plant.step(np.array([[2.0, 90.0]]))
    with pytest.raises(LimitViolation, match="rest"):
        plant.step(np.array([[2.0, 90.0]]))
    plant.close()


def test_a_recording_through_the_twin_says_what_was_behind_the_bridge(tmp_path):
    from control.training import load_trajectories

    stats = record(
        "cockroach", episodes=2, seconds=5.0, out=tmp_path / "twin", world_count=2, twin=CockroachTwin(), progress=False
    )
    store = DatasetStore.open(tmp_path / "twin", mode="r")
    assert stats["stored"] == len(store) >= 2 and store.robot == "cockroach"
    for e in store.episodes():
        p = e.provenance
        assert p["behind"].startswith("lab twin CockroachTwin(") and p["bridge"] == "bridges.backpack.BackpackBridge"
        assert p["device_id"] == "0xB0C10001" and e.source == "real" and e.parameters == {} and e.seed is None
        np.testing.assert_allclose(np.diff(e.t), 0.5, atol=2e-6)
        drawn = draw_episode(get_robot("cockroach"), 0, p["episode"], 11)[1]
        act, notes = EmulatedBackpackPlant(twin=CockroachTwin()).admissible_actions(drawn[None])
        start = round(p["device_time_start_s"] / 0.5)
        np.testing.assert_array_equal(e.act, act[0, start : start + len(e)].astype(np.float32))  # what was sent
        assert {k: p[k] for k in notes[0]} == notes[0] and p["current_step_ua"] == 1.0
        assert set(act[0, act[0, :, 0] > 0.5, 1]) <= set(np.round(drawn[drawn[:, 0] > 0.5, 1]))  # whole uA
    record("cockroach", episodes=1, seconds=2.0, out=tmp_path / "sim", world_count=1, progress=False)
    sim = DatasetStore.open(tmp_path / "sim", mode="r")
    assert sim.episode(0).provenance["behind"] == "softsim cockroach" and len(sim.episode(0)) == 5
    trajs, dt, smap = load_trajectories(sim)
    assert dt == pytest.approx(0.5) and smap.name == "cockroach_pose_speed_yaw_rate" and len(trajs) == 1


def test_bad_input_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    from softsim.cli import main

    cases = [
        (ValueError, "mass", lambda: CockroachTwin(mass=0.0)),
        (ValueError, "arena_bounds", lambda: CockroachTwin(arena_bounds=(1.0, 0.0, -1.0, 1.0))),
        (ValueError, r"obstacles\[0\]", lambda: CockroachTwin(obstacles=((0.0, 0.0, -0.1),))),
        (ValueError, "body_width", lambda: CockroachTwin(body_width=0.1)),
        (ValueError, "walk_stop_bouts", lambda: CockroachTwin(walk_stop_bouts="yes")),
        (ValueError, "recovery_time", lambda: CockroachTwin(recovery_time=math.nan)),
        (ConfigError, "whole camera frames", lambda: CockroachTwin(camera_latency=0.03)),
        (ValueError, "whole number", lambda: CockroachTwinPlant(control_dt=0.051)),
        (ValueError, "amplitude", lambda: CockroachTwinPlant().step([1.0, 200.0])),
        (ValueError, "shape", lambda: CockroachTwinPlant().step(np.zeros((2, 2)))),
        (
            ValueError,
            "twin sets parameters",
            lambda: EmulatedBackpackPlant(twin=CockroachTwin(), parameters={"responder": 1}),
        ),
        (
            ValueError,
            "timing.pose_loss_rate",
            lambda: EmulatedBackpackPlant(twin=CockroachTwin(), timing=BackpackLinkTiming(pose_loss_rate=0.1)),
        ),
        (ValueError, "not a per-world parameter", lambda: EmulatedBackpackPlant(parameters={"fin_span": 0.1})),
        (ValueError, "control_dt", lambda: EmulatedBackpackPlant(control_dt=0.07)),
        (ValueError, "train_length_s", lambda: EmulatedBackpackPlant(train=TrainShape(train_length_s=0.5))),
        (ConfigError, "key", lambda: EmulatedBackpackPlant(key=b"")),
        (ConfigError, "pose_latency_s", lambda: BackpackLinkTiming(pose_latency_s=0.06)),
        (ValueError, "stimulus", lambda: EmulatedBackpackPlant().admissible_actions(np.full((1, 3, 2), [4.0, 80.0]))),
        (ValueError, "plant = 'udp'", lambda: record("cockroach", plant="udp", episodes=1, seconds=1, out=tmp_path)),
    ]
    for kind, message, call in cases:
        with pytest.raises(kind, match=message) as err:
            call()
        assert "\n" not in str(err.value)
    argv = ["record", "cockroach", "--twin", "--pose-loss", "0.1", "--episodes", "1", "--seconds", "1"]
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert "--pose-loss and --twin" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "pymunk", None)
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'softsim\[twin\]'"):
        CockroachTwinPlant()


def test_picked_up_the_animal_restarts_at_the_start_and_its_habituation_carries_on():
    """The twin's pick_up: the pose and velocity of the start, the trace (and time) as they were. Behind the
    backpack: the animal set down, then one period without a train, the link still up (the same boot)."""
    tw = CockroachTwin(**RELIABLE)
    plant = CockroachTwinPlant(tw, seed=3)
    plant.step([1.0, 100.0])
    _run(plant, REST, 40)
    trace, time_s = plant.trace, plant.time
    assert np.linalg.norm(plant.observe()[0, :2]) > 0.05
    obs = plant.pick_up()
    assert np.array_equal(obs, np.array([tw.initial_pose])) and plant.forward_speed == 0.0 and plant.yaw_rate == 0.0
    assert plant.trace == trace and plant.time == time_s and len(plant.trains) == 1

    bridged = EmulatedBackpackPlant(world_count=2, twin=CockroachTwin(), seed=1, key=TEST_KEY)
    with pytest.raises(RuntimeError, match="pick_up before reset"):
        bridged.pick_up()
    bridged.reset()
    for _ in range(20):
        bridged.step(np.array([[1.0, 100.0], [0.0, 80.0]]) if bridged.time == 0 else np.tile(REST, (2, 1)))
    boots = [d.boot_nonce for d in bridged.devices]
    traces = [a.trace for a in bridged.animals]
    sent = bridged.link_statistics()["frames_sent"]
    obs = bridged.pick_up()
    np.testing.assert_allclose(obs[:, :2], 0.0, atol=0.03)
    assert bridged.time == 10.5  # a period after the set-down
    expected = np.array(traces) * math.exp(-0.5 / tw.recovery_time)
    np.testing.assert_allclose([a.trace for a in bridged.animals], expected, rtol=1e-5, atol=1e-8)
    assert bridged.link_statistics()["frames_sent"] > sent and bridged.link_statistics()["trains_delivered"] == 1
    assert [d.boot_nonce for d in bridged.devices] == boots
