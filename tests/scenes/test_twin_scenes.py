"""fish-figure8 and cockroach-corridor on the lab twins (``plant="twin"``): each robot really is the twin behind
its emulated firmware (its trajectory is not softsim's for the same seed, every train went through the
backpack), the run is deterministic for a seed, the metrics are finite, and a setting the twin cannot honour is
refused in one line (docs/sim-to-real.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pymunk")

from scenes import cockroach_plants, fish_plants  # noqa: E402
from scenes.cockroach_corridor import CorridorTask  # noqa: E402
from scenes.cockroach_corridor import summarize as corridor_summary  # noqa: E402
from scenes.cockroach_settings import CockroachTrialConfig  # noqa: E402
from scenes.fish_figure8 import Figure8Task  # noqa: E402
from scenes.fish_figure8 import summarize as figure8_summary  # noqa: E402
from scenes.fish_settings import FishTrialConfig  # noqa: E402
from scenes.shipped import verify  # noqa: E402

FISH = {"trials": 2, "seconds": 1.5, "controllers": ("no-cbf", "pid"), "device": "cpu"}
"""Two fish for 1.5 s (15 periods), the sampling controller without the filter and the PID."""
ROACH_TRIALS = CockroachTrialConfig(trials_per_animal=2, rest=1.0)
ROACH = {"trials": 2, "seconds": 4.0, "controllers": ("sbmpc-cbf", "continuous"), "device": "cpu"}
"""One animal's two consecutive trials of 4 s (8 periods each), 1 s apart: ours and continuous stimulation."""


def _same(a: dict, b: dict) -> None:
    for name, records in a["groups"].items():
        for key, value in records.items():
            if key == "step_s":  # wall time
                continue
            other = b["groups"][name][key]
            if isinstance(value, dict):
                assert value == other, (name, key)
            else:
                assert np.array_equal(value, other, equal_nan=True), (name, key)


@pytest.fixture(scope="module")
def fish_runs():
    from scenes.fish_trials import simulate_checkpoint

    model = verify("fish")
    task = Figure8Task()
    twin = [simulate_checkpoint(model, task, plant="twin", **FISH) for _ in range(2)]
    return task, twin, simulate_checkpoint(model, task, plant="sim", **{**FISH, "controllers": ("pid",)})


def test_the_fish_on_the_twin_is_not_softsims_fish(fish_runs):
    """Same seed, same controller: the head centre ends elsewhere on the twin (it swims slower, with its fin
    2 deg off: centimetres apart after 1.5 s), and only the twin's records carry the bridge's link statistics."""
    _, (twin, _), sim = fish_runs
    for name in sim["groups"]:
        apart = np.linalg.norm(twin["groups"][name]["pose"][:, -1, :2] - sim["groups"][name]["pose"][:, -1, :2], axis=1)
        assert (apart > 0.01).all(), (name, apart)
        assert "link" not in sim["groups"][name]
    for name in FISH["controllers"]:
        link = twin["groups"][name]["link"]
        assert link["worlds"] == 2 and link["frames_sent"] >= 2 * 15 and link["device_rejected"] == 0


def test_the_fish_twin_run_is_deterministic_and_its_metrics_finite(fish_runs):
    task, (a, b), _ = fish_runs
    _same(a, b)
    for name, per in figure8_summary(a, task).items():
        overall = per["overall"]
        assert math.isfinite(overall["min_distance_m"]) and math.isfinite(overall["tracking_rmse_m"]), name
        assert overall["collisions"] == 0 and overall["trials"] == 2
    # the fish starts where the scene puts it, in the scene's tank: the twin's own tank is 4 x 2 m
    start = a["groups"]["pid"]["pose"][:, 0]
    assert np.allclose(start, task.fish_config().initial_pose, atol=1e-9)
    body = a["groups"]["pid"]["body"][:, 0]  # straight at rest: nose 0.125 m ahead of the head centre
    assert np.allclose(np.linalg.norm(body[:, 0] - start[:, :2], axis=1), 0.125)


@pytest.fixture(scope="module")
def roach_runs():
    from scenes.cockroach_trials import simulate_checkpoint

    model = verify("cockroach")
    task = CorridorTask()
    kwargs = {"trial_config": ROACH_TRIALS, **ROACH}
    twin = [simulate_checkpoint(model, task, plant="twin", **kwargs) for _ in range(2)]
    return task, twin, simulate_checkpoint(model, task, plant="sim", **kwargs)


def test_the_cockroach_on_the_twin_is_not_softsims_and_every_train_went_through_the_backpack(roach_runs):
    _, (twin, _), sim = roach_runs
    for name in ROACH["controllers"]:
        t, s = twin["groups"][name], sim["groups"][name]
        assert not np.allclose(t["pose"], s["pose"], atol=1e-3), name
        sent = int((t["commands"][..., 0] > 0).sum())
        assert t["link"]["trains_delivered"] == sent and t["link"]["device_rejected"] == 0, name
    assert int((twin["groups"]["continuous"]["commands"][..., 0] > 0).sum()) > 0  # it did stimulate


def test_the_cockroach_twin_run_is_deterministic_and_the_animal_is_set_down_between_trials(roach_runs):
    task, (a, b), _ = roach_runs
    _same(a, b)
    for name, per in corridor_summary(a, task, ROACH_TRIALS).items():
        for trial in per["trials"]:
            assert 0.0 <= trial["safety_ratio"] <= 1.0 and math.isfinite(trial["y_max_m"]), name
        g = a["groups"][name]
        # trial 1 starts a period after the set-down: within the 3 cm the twin walks in 0.5 s of the start
        assert np.linalg.norm(g["pose"][1, 0, :2]) < 0.03, name
        assert np.linalg.norm(g["pose"][0, -1, :2] - g["pose"][1, 0, :2]) > 0.0, name
        # habituation carries over: the second trial starts with the gain the first left (after 1.5 s of rest)
        assert g["gain"][1, 0] <= g["gain"][0, -1] + 1e-2 and g["stimulations_before"][1] >= 0, name
    stimulated = a["groups"]["continuous"]
    assert stimulated["gain"][1, 0] < 1.0 and stimulated["stimulations_before"][1] > 0


def test_settings_the_twin_cannot_honour_are_refused():
    with pytest.raises(ValueError, match=r"cannot honour FishTrialConfig.camera_latency = 0.2 \(default 0.1\)"):
        fish_plants.check_options("twin", FishTrialConfig(camera_latency=0.2))
    with pytest.raises(ValueError, match="cannot honour FishTrialConfig.speed_noise"):
        fish_plants.check_options("emulator", FishTrialConfig(speed_noise=0.05))
    fish_plants.check_options("emulator", FishTrialConfig(camera_noise=0.01))  # the tracker takes it
    with pytest.raises(ValueError, match="cannot honour CockroachTrialConfig.habituation_rate"):
        cockroach_plants.check_options("twin", CockroachTrialConfig(habituation_rate=0.02))
    with pytest.raises(ValueError, match="arena cannot hold a corridor of 1.2 m"):
        cockroach_plants.check_options("twin", CockroachTrialConfig(), CorridorTask(target=1.2))
    with pytest.raises(ValueError, match="plant = 'hardware' is not one of the plants"):
        cockroach_plants.check_options("hardware", CockroachTrialConfig())


@pytest.mark.parametrize(
    "argv, message",
    [
        (["cockroach-corridor", "--plant", "twin", "--target", "1.5"], "arena cannot hold a corridor"),
        (["cockroach-corridor", "--plant", "hardware"], "plant = 'hardware' is not one of the plants"),
        (["arm-square", "--plant", "twin", "--camera-noise", "0.002"], "cannot honour TrialConfig.camera_noise"),
        (["arm-obstacle", "--plant", "twin", "--spread", "0.2"], "cannot honour TrialConfig.spread"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(argv, message, tmp_path, capsys):
    from softsim.cli import main

    assert main(["run", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def _tail_bend(body: np.ndarray) -> np.ndarray:
    """How far from one straight line the tail's points (servo joint, joints 1 and 2, trailing edge) lie:
    the largest |cross product| [m^2] of a joint's and the edge's offsets from the servo joint, per period."""
    edge = body[..., 4, :] - body[..., 1, :]
    out = np.zeros(body.shape[:-2])
    for j in (2, 3):
        d = body[..., j, :] - body[..., 1, :]
        out = np.maximum(out, np.abs(d[..., 0] * edge[..., 1] - d[..., 1] * edge[..., 0]))
    return out


def test_on_the_emulator_the_robot_is_softsims_behind_the_bridge(fish_runs):
    """``plant="emulator"``: softsim's fish behind the emulated firmware (its jointed tail bends; the twin's
    rigid one never does), started where softsim's starts; softsim's animals, every train through the
    backpack."""
    from scenes.cockroach_trials import simulate_checkpoint as roach
    from scenes.fish_trials import simulate_checkpoint as fish

    task, (twin, _), sim = fish_runs
    kwargs = {"trials": 1, "seconds": 1.0, "controllers": ("pid",), "device": "cpu"}
    emulated = fish(verify("fish"), task, plant="emulator", **kwargs)["groups"]["pid"]
    assert np.array_equal(emulated["pose"][:, 0], sim["groups"]["pid"]["pose"][:1, 0])
    assert _tail_bend(emulated["body"]).max() > 1e-5 and _tail_bend(twin["groups"]["pid"]["body"]).max() < 1e-12
    assert np.linalg.norm(emulated["pose"][0, -1, :2] - emulated["pose"][0, 0, :2]) > 0.05  # it swims
    assert emulated["link"]["device_rejected"] == 0
    g = roach(verify("cockroach"), CorridorTask(), plant="emulator", trial_config=ROACH_TRIALS,
              **{**ROACH, "controllers": ("continuous",)})["groups"]["continuous"]  # fmt: skip
    assert g["link"]["trains_delivered"] == int((g["commands"][..., 0] > 0).sum()) > 0
    assert np.isfinite(g["pose"]).all() and np.isfinite(g["gain"]).all()
