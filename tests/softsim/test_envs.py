"""softsim.envs: Gymnasium contracts (spaces, seeding, NEXT_STEP autoreset, refused actions, checker,
registration, rendering) and a short learning run on the arm's reaching task.

Everything runs on Warp's CPU backend. The vector envs are compared with gymnasium's own SyncVectorEnv
over one-world envs of the same task: the worlds of one batched plant are independent, so the two must
agree exactly, autoresets included.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import softsim.envs as envs
from softsim.arm.config import RodArmConfig
from softsim.arm.observe import act_spec as arm_act_spec
from softsim.arm.observe import obs_spec as arm_obs_spec
from softsim.cockroach.observe import ACT_SPEC as COCKROACH_ACT
from softsim.cockroach.observe import OBS_SPEC as COCKROACH_OBS
from softsim.envs.arm import arc_parameter
from softsim.fish.observe import ACT_SPEC as FISH_ACT
from softsim.fish.observe import OBS_SPEC as FISH_OBS

DEVICE = "cpu"

ROBOTS = {
    # id: vector class, single class, robot obs spec, act spec, task components, a short time limit [s]
    "softsim/Arm-v0": (
        envs.ArmReachVectorEnv,
        envs.ArmReachEnv,
        arm_obs_spec(RodArmConfig()),
        arm_act_spec(RodArmConfig()),
        ("target_x", "target_y", "target_z"),
        0.1,
    ),
    "softsim/Fish-v0": (
        envs.FishWaypointVectorEnv,
        envs.FishWaypointEnv,
        FISH_OBS,
        FISH_ACT,
        ("waypoint_x", "waypoint_y", "waypoints_left"),
        0.5,
    ),
    "softsim/Cockroach-v0": (
        envs.CockroachCorridorVectorEnv,
        envs.CockroachCorridorEnv,
        COCKROACH_OBS,
        COCKROACH_ACT,
        ("corridor_heading", "lateral_offset"),
        2.5,
    ),
}
IDS = list(ROBOTS)

# What check_env may warn about for these envs: the spaces are the robots' physical ones (unbounded
# positions, actions in physical units), on purpose.
EXPECTED_CHECKER_WARNINGS = (
    "we recommend using a symmetric and normalized space",
    "observation space minimum value is -infinity",
    "observation space maximum value is infinity",
)


def _actions(space, world_count: int, seed: int) -> np.ndarray:
    """Uniform actions over a (bounded) single action space, shape (world_count, dim)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, size=(world_count, space.shape[0]))


# --------------------------------------------------------------------------------------------- spaces


@pytest.mark.parametrize("env_id", IDS)
def test_spaces_are_the_robot_specs_plus_the_task(env_id):
    vector_cls, single_cls, robot_spec, act, task_names, _ = ROBOTS[env_id]
    env = vector_cls(3, device=DEVICE)
    obs_space, act_space = env.single_observation_space, env.single_action_space
    n = robot_spec.dim
    assert obs_space.dtype == act_space.dtype == np.float64
    assert env.obs_spec.names == robot_spec.names + task_names
    np.testing.assert_array_equal(obs_space.low[:n], robot_spec.low_array)
    np.testing.assert_array_equal(obs_space.high[:n], robot_spec.high_array)
    np.testing.assert_array_equal(obs_space.low, env.obs_spec.low_array)
    np.testing.assert_array_equal(obs_space.high, env.obs_spec.high_array)
    np.testing.assert_array_equal(act_space.low, act.low_array)
    np.testing.assert_array_equal(act_space.high, act.high_array)
    assert np.isinf(obs_space.low[:n]).tolist() == np.isinf(robot_spec.low_array).tolist()
    assert env.observation_space.shape == (3, env.obs_spec.dim)
    assert env.action_space.shape == (3, act.dim)
    single = single_cls(device=DEVICE)
    assert single.observation_space == obs_space and single.action_space == act_space
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float64 and obs.shape == (3, env.obs_spec.dim) and info == {}
    assert env.observation_space.contains(obs)


# -------------------------------------------------------------------------------------------- seeding


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_resets_repeat_and_different_seeds_differ(env_id):
    vector_cls, single_cls, robot_spec, _, _, _ = ROBOTS[env_id]
    env = vector_cls(4, device=DEVICE)
    actions = _actions(env.single_action_space, 4, seed=5)

    def rollout(seed):
        obs = [env.reset(seed=seed)[0]]
        obs += [env.step(actions)[0] for _ in range(3)]
        return np.stack(obs)

    first, again, other = rollout(11), rollout(11), rollout(12)
    np.testing.assert_array_equal(first, again)
    task = slice(robot_spec.dim, None)
    assert not np.allclose(first[0, :, task], other[0, :, task])  # other seeds, other episodes
    assert len({tuple(row) for row in first[0, :, task]}) == 4  # every world its own episode
    # world i of a vector env reset with seed s runs the episode of a one-world env reset with s + i
    single = single_cls(device=DEVICE)
    for i in range(4):
        np.testing.assert_array_equal(single.reset(seed=11 + i)[0], first[0, i])
    # per-world seeds: a list seeds world by world
    np.testing.assert_array_equal(env.reset(seed=[12, 13, 14, 15])[0], other[0])


@pytest.mark.parametrize("env_id", IDS)
def test_vector_env_runs_the_episodes_of_sync_vector_env(env_id):
    """Same seeds, same actions: the batched plant and SyncVectorEnv over one-world envs agree exactly,
    through NEXT_STEP autoresets (the time limit ends episodes every few steps)."""
    vector_cls, single_cls, _, _, _, time_limit = ROBOTS[env_id]
    n = 3
    ours = vector_cls(n, device=DEVICE, time_limit=time_limit)
    peer = SyncVectorEnv(
        [lambda: single_cls(device=DEVICE, time_limit=time_limit) for _ in range(n)],
        autoreset_mode=AutoresetMode.NEXT_STEP,
    )
    np.testing.assert_array_equal(ours.reset(seed=7)[0], peer.reset(seed=7)[0])
    ends = 0
    for k in range(14):
        actions = _actions(ours.single_action_space, n, seed=k)
        a, b = ours.step(actions), peer.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        ends += int(a[2].sum() + a[3].sum())
    assert ends >= 2 * n  # several autoresets were exercised


# ------------------------------------------------------------------------------------------ autoreset


def test_metadata_declares_next_step_autoreset():
    for vector_cls, single_cls, *_ in ROBOTS.values():
        assert vector_cls.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        assert "autoreset_mode" not in single_cls.metadata
        assert vector_cls.metadata["render_modes"] == ["rgb_array", "rerun"]


def test_a_terminated_world_restarts_on_the_next_step():
    # A 60 mm tolerance holds every target (at most 50 mm from the rest tip) at the first step.
    n, seed = 3, 20
    env = envs.ArmReachVectorEnv(n, device=DEVICE, tolerance=0.06)
    start, _ = env.reset(seed=seed)
    obs, reward, terminated, truncated, info = env.step(np.full((n, 4), 0.5))
    assert terminated.all() and not truncated.any()
    np.testing.assert_allclose(reward, -(info["distance"] + 1e-4 * 4 * 0.25))
    assert info["_distance"].all()
    # the restart step ignores the (valid) actions and returns the first observation of the next episode
    obs, reward, terminated, truncated, info = env.step(np.full((n, 4), -3.0))
    assert not terminated.any() and not truncated.any()
    np.testing.assert_array_equal(reward, np.zeros(n))
    assert not info["_distance"].any()
    single = envs.ArmReachEnv(device=DEVICE, tolerance=0.06)
    for i in range(n):
        first, _ = single.reset(seed=seed + i)
        np.testing.assert_array_equal(first, start[i])
        second, _ = single.reset()  # the world's generator continues: its next target
        np.testing.assert_array_equal(second, obs[i])
    np.testing.assert_array_equal(obs[:, :11], start[:, :11])  # the arm is back at rest, straight
    assert not np.array_equal(obs[:, 11:], start[:, 11:])  # with new targets
    # and the new episode runs: the next step is an ordinary step from the start
    obs, reward, terminated, _, info = env.step(np.full((n, 4), 0.5))
    assert info["_distance"].all() and terminated.all()


def test_an_arm_restarted_from_a_large_deflection_passes_the_plant_plausibility_check():
    # Full antagonistic strokes for 1 s swing the tip about 270 mm from rest: were the plant's last tip
    # not restarted with the world, the restart would read as a 13 m/s jump (max_tip_speed is 10 m/s).
    env = envs.ArmReachVectorEnv(1, device=DEVICE, time_limit=1.0)
    start, _ = env.reset(seed=0)
    lim = RodArmConfig().capstan_angle_limit
    stroke = np.array([[lim, 0.0, -lim, 0.0]])
    for _ in range(env.task.step_limit):
        obs, *_, truncated, _ = env.step(stroke)
    assert truncated[0] and np.linalg.norm(obs[0, :3] - start[0, :3]) > 0.2
    obs, *_ = env.step(stroke)  # the restart
    np.testing.assert_array_equal(obs[0, :11], start[0, :11])
    env.step(stroke)


def test_cockroach_episodes_draw_fresh_random_streams():
    env = envs.CockroachCorridorEnv(device=DEVICE)
    rest = np.array([0.0, 40.0])

    def walk(seed=None):
        env.reset(seed=seed)
        return np.array([env.step(rest)[0][:3] for _ in range(10)])

    first, second, again = walk(seed=0), walk(), walk(seed=0)
    np.testing.assert_array_equal(first, again)
    assert np.abs(first - second).max() > 1e-3  # the same animal, another walk


def test_a_truncated_world_restarts_on_the_next_step():
    env = envs.CockroachCorridorVectorEnv(2, device=DEVICE, time_limit=1.0, half_width=10.0)  # two steps
    start, _ = env.reset(seed=3)
    rest = np.array([[0.0, 40.0]] * 2)
    flags = [env.step(rest)[3].tolist() for _ in range(2)]
    assert flags == [[False, False], [True, True]]
    obs, reward, terminated, truncated, _ = env.step(rest)
    np.testing.assert_array_equal(reward, 0.0)
    assert not terminated.any() and not truncated.any()
    np.testing.assert_array_equal(obs[:, :3], start[:, :3])  # the animals are back at their start pose


# ----------------------------------------------------------------------------------------- rewards


def test_arm_targets_lie_on_the_arc_surface_inside_the_disc():
    length = 0.3
    theta = np.linspace(0.0, 1.5, 31)
    lateral = length * np.where(theta > 0, (1.0 - np.cos(theta)) / np.where(theta > 0, theta, 1.0), 0.0)
    np.testing.assert_allclose(arc_parameter(lateral, length), theta, atol=1e-12)
    env = envs.ArmReachVectorEnv(64, device=DEVICE, target_radius=0.04)
    env.reset(seed=1)
    task = env.task
    target = task.target - np.asarray(task.config.base_position)
    along = target @ task._axis
    sideways = np.linalg.norm(target - along[:, None] * task._axis, axis=1)
    assert sideways.max() <= 0.04 and sideways.max() > 0.03  # fills the disc
    expected = task.rest_length * np.sinc(arc_parameter(sideways, task.rest_length) / np.pi)
    np.testing.assert_allclose(along, expected, atol=1e-12)


def test_fish_rewards_progress_and_a_bonus_per_waypoint():
    # A reach radius wider than the tank: every step reaches the current waypoint.
    env = envs.FishWaypointEnv(device=DEVICE, waypoint_radius=5.0, waypoint_count=3, waypoint_bonus=2.0)
    obs, _ = env.reset(seed=4)
    x0, x1, y0, y1 = env.task.config.tank_bounds
    waypoints = env.task.waypoints[0]
    assert (waypoints[:, 0] >= x0 + 0.3).all() and (waypoints[:, 0] <= x1 - 0.3).all()
    assert (waypoints[:, 1] >= y0 + 0.3).all() and (waypoints[:, 1] <= y1 - 0.3).all()
    np.testing.assert_array_equal(obs[9:], [*waypoints[0], 3.0])
    gait = np.array([0.3, 1.0, 0.0])
    for k in range(3):
        before = np.linalg.norm(obs[:2] - waypoints[k])
        obs, reward, terminated, truncated, info = env.step(gait)
        after = np.linalg.norm(obs[:2] - waypoints[k])
        assert reward == pytest.approx(before - after + 2.0, abs=1e-12)
        assert info["waypoints_reached"] == k + 1 and obs[11] == 2 - k
        assert terminated == (k == 2) and not truncated


def test_cockroach_reward_is_progress_and_leaving_the_corridor_terminates():
    env = envs.CockroachCorridorVectorEnv(4, device=DEVICE, half_width=0.01)
    obs, _ = env.reset(seed=8)
    heading = obs[:, 3].copy()
    assert (np.abs(heading) <= math.pi / 6).all()
    total, alive = np.zeros(4), np.ones(4, dtype=bool)
    for _ in range(40):
        obs, reward, terminated, _, info = env.step(np.tile([3.0, 100.0], (4, 1)))  # cerci: run
        along = obs[:, 0] * np.cos(heading) + obs[:, 1] * np.sin(heading)
        lateral = -obs[:, 0] * np.sin(heading) + obs[:, 1] * np.cos(heading)
        np.testing.assert_allclose(info["progress"][alive], along[alive], atol=1e-12)
        np.testing.assert_allclose(obs[alive, 4], lateral[alive], atol=1e-12)
        assert (terminated[alive] == (np.abs(lateral[alive]) > 0.01)).all()
        total[alive] += reward[alive]
        np.testing.assert_allclose(total[alive], along[alive], atol=1e-12)  # rewards sum to the progress
        alive &= ~terminated
        if not alive.any():
            break
    assert not alive.any()  # a 2 cm corridor does not hold a wandering animal for 20 s


def test_cockroach_seeded_resets_draw_animals_and_unseeded_resets_keep_them():
    env = envs.CockroachCorridorVectorEnv(3, device=DEVICE)
    env.reset(seed=1)
    speeds = env.task.plant.model.per_world_parameters()["base_speed"].copy()
    assert (env.task.plant.model.per_world_parameters()["responder"] == 1.0).all()
    env.reset()
    np.testing.assert_array_equal(env.task.plant.model.per_world_parameters()["base_speed"], speeds)
    env.reset(seed=2)
    assert not np.allclose(env.task.plant.model.per_world_parameters()["base_speed"], speeds)
    env.reset(seed=1)
    np.testing.assert_array_equal(env.task.plant.model.per_world_parameters()["base_speed"], speeds)


# ------------------------------------------------------------------------------------ refused actions


def test_out_of_bounds_and_nan_actions_raise_and_change_nothing():
    env = envs.ArmReachVectorEnv(2, device=DEVICE)
    lim = RodArmConfig().capstan_angle_limit
    env.reset(seed=0)
    good = np.full((2, 4), 0.5)
    reference = env.step(good)[0]
    env.reset(seed=0)
    high = good.copy()
    high[1, 2] = lim + 0.1
    with pytest.raises(
        ValueError, match=r"world 1: action capstan_angle_command_2 = 6\.38\d* rad is above the action "
    ):
        env.step(high)
    low = good.copy()
    low[0, 0] = -lim - 0.1
    with pytest.raises(
        ValueError, match=r"world 0: action capstan_angle_command_0 = .* is below the action space's lower"
    ):
        env.step(low)
    nan = good.copy()
    nan[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"world 1: action capstan_angle_command_3 = nan rad is not finite"):
        env.step(nan)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 4\)"):
        env.step(good[0])
    np.testing.assert_array_equal(env.step(good)[0], reference)  # the refused calls stepped nothing
    single = envs.FishWaypointEnv(device=DEVICE)
    single.reset(seed=0)
    with pytest.raises(
        ValueError, match=r"^action frequency = 3\.5 Hz is above the action space's upper bound 3\.0 Hz"
    ):
        single.step(np.array([0.2, 3.5, 0.0]))
    with pytest.raises(ValueError, match=r"action amplitude = inf rad is not finite"):
        single.step(np.array([np.inf, 1.0, 0.0]))
    with pytest.raises(ValueError, match="no reset_mask"):
        env.reset(options={"reset_mask": np.ones(2, dtype=bool)})


# ------------------------------------------------------------------------------- checker, registration


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes_for_the_single_envs(env_id, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # check_env also makes the env in "rerun" mode, which writes a recording
    env = gym.make(env_id, device=DEVICE)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_CHECKER_WARNINGS)]
    assert unexpected == []
    env.close()


def test_make_and_make_vec_build_the_registered_envs():
    for env_id, (vector_cls, single_cls, *_) in ROBOTS.items():
        single = gym.make(env_id, device=DEVICE)
        assert type(single.unwrapped) is single_cls
        vector = gym.make_vec(
            env_id, num_envs=5, vectorization_mode="vector_entry_point", device=DEVICE, time_limit=1.0
        )
        assert type(vector) is vector_cls and vector.num_envs == 5
        assert vector.task.step_limit == round(1.0 / vector.task.control_dt)
        obs, _ = vector.reset(seed=0)
        assert obs.shape == (5, vector.obs_spec.dim)
        assert vector.spec.id == env_id


def test_missing_gymnasium_is_one_line_naming_the_extra():
    code = (
        "import sys\n"
        "sys.modules['gymnasium'] = None  # an import of gymnasium now fails\n"
        "try:\n    import softsim.envs\nexcept ImportError as e:\n    print(e)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out == "softsim.envs needs gymnasium: pip install 'softsim[envs]'\n"


# ------------------------------------------------------------------------------------------- rendering


@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_render_is_an_image_of_world_0(env_id):
    vector_cls, single_cls, *_ = ROBOTS[env_id]
    env = vector_cls(2, device=DEVICE, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(_actions(env.single_action_space, 2, seed=0))
    frame = env.render()
    assert frame.shape == (320, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 10  # something is drawn
    single = single_cls(device=DEVICE, render_mode="rgb_array")
    single.reset(seed=0)
    assert single.render().shape == (320, 320, 3)
    assert vector_cls(1, device=DEVICE).render() is None


def test_rerun_mode_records_world_0(tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    for env_id, entities in (
        ("softsim/Arm-v0", {"/world/arm/rod", "/world/target", "/plots/distance"}),
        ("softsim/Fish-v0", {"/world/tank", "/world/fish/body", "/world/waypoint", "/plots/distance"}),
        ("softsim/Cockroach-v0", {"/world/corridor", "/world/cockroach/body", "/plots/progress"}),
    ):
        path = tmp_path / f"{env_id.split('/')[1]}.rrd"
        env = ROBOTS[env_id][0](2, device=DEVICE, render_mode="rerun", rerun_path=path)
        env.reset(seed=0)
        for k in range(3):
            env.step(_actions(env.single_action_space, 2, seed=k))
        assert env.render() is None
        env.close()
        chunks = RrdReader(path).stream().to_chunks()
        assert entities <= {c.entity_path for c in chunks}
        steps = {
            v for c in chunks if "step" in c.timeline_names for v in c.to_record_batch().column("step").to_pylist()
        }
        assert steps == {0, 1, 2, 3}  # the reset and three steps


def test_render_mode_and_array_backend_are_checked():
    with pytest.raises(ValueError, match="render_mode = 'human'"):
        envs.ArmReachVectorEnv(1, device=DEVICE, render_mode="human")
    with pytest.raises(ValueError, match="array_backend = 'jax'"):
        envs.ArmReachVectorEnv(1, device=DEVICE, array_backend="jax")


def test_torch_backend_returns_tensors_with_the_numpy_values():
    torch = pytest.importorskip("torch")
    plain = envs.FishWaypointVectorEnv(3, device=DEVICE)
    tensors = envs.FishWaypointVectorEnv(3, device=DEVICE, array_backend="torch")
    actions = _actions(plain.single_action_space, 3, seed=2)
    a, _ = plain.reset(seed=5)
    b, _ = tensors.reset(seed=5)
    assert isinstance(b, torch.Tensor) and b.dtype == torch.float64 and b.device.type == "cpu"
    np.testing.assert_array_equal(b.numpy(), a)
    x = plain.step(actions)
    y = tensors.step(torch.as_tensor(actions))
    for numpy_value, tensor in zip(x[:4], y[:4], strict=True):
        assert isinstance(tensor, torch.Tensor)
        np.testing.assert_array_equal(tensor.numpy(), numpy_value)
    assert y[2].dtype == torch.bool


LANE_DEVICES = [DEVICE, pytest.param("cuda:0", marks=pytest.mark.gpu)]
"""Devices of the torch-lane tests: Warp's CPU here, CUDA on the GPU machine (``pytest -m gpu``)."""


@pytest.mark.parametrize("device", LANE_DEVICES)
@pytest.mark.parametrize("env_id", IDS)
def test_torch_backend_runs_the_numpy_episodes_autoresets_included(env_id, device):
    """The torch lane (the plants' step_torch, the tasks on tensors) gives the numpy lane's values, over
    episodes short enough that every world restarts several times: the flags and the robot's observation
    exactly, the task's components, rewards and infos to rounding (numpy's and torch's norms and
    trigonometry round in their own ways)."""
    torch = pytest.importorskip("torch")
    vector_class, _, _, _, _, time_limit = ROBOTS[env_id]
    plain = vector_class(4, device=device, time_limit=time_limit)
    tensors = vector_class(4, device=device, time_limit=time_limit, array_backend="torch")
    a, _ = plain.reset(seed=11)
    b, _ = tensors.reset(seed=11)
    assert b.device == torch.device(device)
    np.testing.assert_array_equal(b.cpu().numpy(), a)
    restarts = 0
    steps = 2 * round(time_limit / plain.task.control_dt) + 3
    for k in range(steps):
        actions = _actions(plain.single_action_space, 4, seed=100 + k)
        x = plain.step(actions)
        y = tensors.step(torch.as_tensor(actions, device=device))
        assert all(isinstance(value, torch.Tensor) and value.device == b.device for value in y[:4])
        robot = plain.task.robot_spec.dim
        np.testing.assert_array_equal(y[0].cpu().numpy()[:, :robot], x[0][:, :robot])
        np.testing.assert_allclose(y[0].cpu().numpy()[:, robot:], x[0][:, robot:], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(y[1].cpu().numpy(), x[1], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(y[2].cpu().numpy(), x[2])
        np.testing.assert_array_equal(y[3].cpu().numpy(), x[3])
        assert sorted(x[4]) == sorted(y[4])
        for name, values in x[4].items():
            np.testing.assert_allclose(y[4][name].cpu().numpy(), values, rtol=1e-12, atol=1e-12)
        restarts += int(np.sum(x[2] | x[3]))
    assert restarts >= 4


@pytest.mark.parametrize("device", LANE_DEVICES)
@pytest.mark.parametrize("env_id", IDS)
def test_torch_backend_steps_without_host_reads_of_the_simulation(env_id, device, monkeypatch):
    """In a step of the torch lane no Warp array is read to or written from the host (``numpy``, ``assign``)
    and no tensor is copied to the host, unless a world restarts (its index is read back then)."""
    torch = pytest.importorskip("torch")
    import warp as wp

    vector_class = ROBOTS[env_id][0]
    env = vector_class(3, device=device, array_backend="torch", time_limit=100.0)
    env.reset(seed=3)
    actions = torch.as_tensor(_actions(env.single_action_space, 3, seed=4), device=device)
    env.step(actions)  # the first step after a reset uploads the arm's rest tips
    calls = []

    def refuse(name):
        def call(*args, **kwargs):
            calls.append(name)
            raise AssertionError(f"{name} called in a torch-lane step")

        return call

    monkeypatch.setattr(wp.array, "numpy", refuse("wp.array.numpy"))
    monkeypatch.setattr(wp.array, "assign", refuse("wp.array.assign"))
    monkeypatch.setattr(torch.Tensor, "cpu", refuse("Tensor.cpu"))
    monkeypatch.setattr(torch.Tensor, "numpy", refuse("Tensor.numpy"))
    for _ in range(3):
        out = env.step(actions)
    monkeypatch.undo()
    assert calls == []
    assert not bool((out[2] | out[3]).any())  # no world ended: the steps above were all plain ones


# -------------------------------------------------------------------------------------------- learning


def test_cem_on_a_linear_policy_improves_the_arm_reaching_return():
    """Cross-entropy method over u = tanh(W e), e = (target - tip)_xy / 50 mm, W of shape (4, 2).

    16 candidates x the same 3 targets per iteration, 5 iterations of 0.5 s episodes, the 4 best kept.
    Return = sum of rewards over an episode [m x steps]. Measured (this seed): population mean -1.074 at
    the first iteration, the final mean W -0.445, zero commands -0.957; over CEM seeds 0-6 the final mean
    W beat the first iteration by 0.34-0.78 and zero commands by 0.22-0.56.
    """
    candidates, elite_count, target_count, iterations = 16, 4, 3, 5
    env = envs.ArmReachVectorEnv(candidates * target_count, device=DEVICE, time_limit=0.5)
    seeds = [100 + t for _ in range(candidates) for t in range(target_count)]  # common targets

    def returns(weights):
        obs, _ = env.reset(seed=seeds)
        w = np.repeat(weights, target_count, axis=0)
        total, done = np.zeros(env.num_envs), np.zeros(env.num_envs, dtype=bool)
        for _ in range(env.task.step_limit):
            error = (obs[:, 11:13] - obs[:, 0:2]) / 0.05
            obs, reward, terminated, truncated, _ = env.step(np.tanh(np.einsum("wij,wj->wi", w, error)))
            total += np.where(done, 0.0, reward)
            done |= terminated | truncated
        return total.reshape(candidates, target_count).mean(axis=1)

    rng = np.random.default_rng(0)
    mean, std = np.zeros((4, 2)), np.ones((4, 2))
    history = []
    for _ in range(iterations):
        weights = mean + std * rng.standard_normal((candidates, 4, 2))
        score = returns(weights)
        history.append(score.mean())
        elite = weights[np.argsort(score)[-elite_count:]]
        mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.1
    final = returns(np.repeat(mean[None], candidates, axis=0)).mean()
    idle = returns(np.zeros((candidates, 4, 2))).mean()
    assert final > history[0] + 0.2
    assert final > idle + 0.1
