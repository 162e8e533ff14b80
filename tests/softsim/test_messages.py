"""What users read: one-line CLI errors, checkpoint errors, help texts and the training log's units."""

from __future__ import annotations

import argparse
import re

import numpy as np
import pytest
import torch

from control.node import NeuralODE
from control.training import train
from softsim.cli import build_parser, main
from softsim.datagen import StateMap
from softsim.datasets import DatasetStore
from softsim.spec import Spec

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ------------------------------------------------------------------------------------ softsim demo arm
@pytest.mark.parametrize(
    "option, value",
    [("--seconds", "-1"), ("--seconds", "0"), ("--seconds", "nan"), ("--seconds", "inf"), ("--pull", "nan")]
    + [("--pull", "inf"), ("--pull", "-inf")],
)
def test_demo_refuses_a_duration_or_pull_out_of_range_in_one_line(option, value, capsys):
    assert main(["demo", "arm", f"{option}={value}", "--out", "", "--device", "cpu"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # refused before anything ran or printed
    err = captured.err.strip()
    assert "\n" not in err and err.startswith(f"softsim demo: error: {option[2:]} = "), err
    assert "outside the allowed range" in err


def test_demo_refuses_bad_arguments_of_the_function():
    from softsim.demo import run_arm_demo

    with pytest.raises(ValueError, match=r"control_dt = 0\.0 s is outside"):
        run_arm_demo(seconds=1.0, control_dt=0.0, out=None)
    with pytest.raises(ValueError, match="print_every = 0 must be an integer >= 1"):
        run_arm_demo(seconds=1.0, print_every=0, out=None)


# ------------------------------------------------------------------------------------ NeuralODE.load
def _tiny_checkpoint(path):
    torch.manual_seed(0)
    model = NeuralODE(2, 1, dt=0.1, hidden=(4,))
    model.save(path, robot="toy", state_names=("x", "v"), action_names=("f",))
    return path


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_an_unreadable_checkpoint_is_one_plain_line_with_the_cause_chained(damage, tmp_path):
    path = tmp_path / "model.pt"
    if damage == "garbage":
        path.write_bytes(bytes(range(256)) * 4)
    else:
        data = _tiny_checkpoint(tmp_path / "good.pt").read_bytes()
        NeuralODE.load(tmp_path / "good.pt")  # the whole file loads
        path.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"")
    with pytest.raises(ValueError) as info:
        NeuralODE.load(path)
    message = str(info.value)
    assert message == (
        f"{path} is not a readable checkpoint: not a file written by softsim train or NeuralODE.save, "
        "or truncated or corrupt"
    )
    assert info.value.__cause__ is not None  # torch's own error, for debugging
    cause = str(info.value.__cause__)
    assert not cause or cause not in message


# ------------------------------------------------------------------------------------ --help texts
def _parsers(parser: argparse.ArgumentParser, name: str = "softsim"):
    """``(command line, parser)`` of the parser and of every sub-command below it, nested ones included."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def test_no_help_text_shows_rst_markup():
    parsers = dict(_parsers(build_parser()))
    assert {"softsim demo", "softsim datagen", "softsim train", "softsim run", "softsim run arm-square"} <= set(parsers)
    for name, parser in parsers.items():
        text = parser.format_help()
        assert "``" not in text, f"{name} --help:\n{text}"
        assert ":func:" not in text and ":class:" not in text, f"{name} --help:\n{text}"


# ------------------------------------------------------------------------------------ training log
OBS = Spec(names=("x", "y", "vx", "vy"), units=("m", "m", "m/s", "m/s"), low=(-5.0,) * 4, high=(5.0,) * 4)
ACT = Spec(names=("fx", "fy"), units=("N", "N"), low=(-1.0, -1.0), high=(1.0, 1.0))
DT = 0.05


def _with_speed(obs, dt):
    return np.concatenate([obs, np.hypot(obs[:, 2:3], obs[:, 3:4])], axis=1)


SPEED_MAP = StateMap(name="with_speed", from_obs=_with_speed, names=("x", "y", "vx", "vy", "speed"))


def test_training_log_says_which_losses_are_normalised_and_gives_each_rmse_its_unit(tmp_path):
    rng = np.random.default_rng(0)
    store = DatasetStore.create(tmp_path / "toy.zarr", robot="toy_messages", obs_spec=OBS, act_spec=ACT)
    rows = 30
    t = np.arange(rows) * DT
    episodes = []
    for seed in range(5):  # a damped point mass pushed by random forces: smooth, learnable, in range
        act = rng.uniform(-1.0, 1.0, (rows, 2))
        p, v, obs = np.zeros(2), np.zeros(2), []
        for k in range(rows):
            obs.append(np.concatenate([p, v]))
            v = v + DT * (act[k] - 0.5 * v)
            p = p + DT * v
        episodes.append(dict(obs=np.array(obs), act=act, t=t, source="sim", dt=DT, parameters={}, seed=seed))
    store.append_episodes(episodes)
    lines = []
    result = train(
        store.path,
        state_map=SPEED_MAP,
        out=tmp_path / "toy.pt",
        epochs=1,
        horizons=(1, 4),
        hidden=(8,),
        batch_size=64,
        device="cpu",
        log=lines.append,
    )
    text = "\n".join(lines)
    assert re.search(r"^initial validation loss at horizon 4: \S+ \(normalised MSE", text, re.M), text
    epochs = [line for line in lines if " epoch " in line]
    assert len(epochs) == 2 and all(line.endswith("(normalised MSE)") for line in epochs), epochs
    assert all("train loss " in line and "validation loss " in line for line in epochs), epochs
    # the open-loop RMSE: one line per unit, the norm over that unit's components, never over all of them
    rmse = result.horizon_rmse  # (4, 5) [each component's unit]
    head = next(i for i, line in enumerate(lines) if line.startswith("open-loop RMSE on held-out episodes"))
    assert "steps 1, 2, 3, 4" in lines[head], lines[head]

    def norms(components):
        return ", ".join(f"{np.sqrt((rmse[j, components] ** 2).sum()):.4g}" for j in range(4))

    assert lines[head + 1 : head + 4] == [
        f"  x, y [m]: {norms([0, 1])}",
        f"  vx, vy [m/s]: {norms([2, 3])}",
        f"  speed [unit not recorded]: {norms([4])}",
    ]
    bound = next(line for line in lines if line.startswith("conformal eps on the whole state"))
    assert "[mixed units: m, m/s, unrecorded]" in bound, bound
