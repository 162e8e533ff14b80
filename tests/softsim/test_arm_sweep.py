"""The arm's excitation sweep replays exactly the episodes data generation draws."""

import json

import numpy as np
import pytest

from softsim.arm import datagen as arm_datagen
from softsim.arm.sweep import excitation_entry, main, sweep_batch
from softsim.datagen import generate
from softsim.datasets import DatasetStore

SECONDS = 0.4


def test_sweep_replays_the_generated_episodes(tmp_path):
    generate(
        arm_datagen.ENTRY,
        episodes=3,
        seconds=SECONDS,
        out=tmp_path / "arm.zarr",
        device="cpu",
        seed=7,
        world_count=3,
        workers=1,
        progress=False,
    )
    store = DatasetStore.open(tmp_path / "arm.zarr", mode="r")
    found = sweep_batch(arm_datagen.ENTRY, seed=7, indices=range(3), seconds=SECONDS, device="cpu")
    for ep, stored in zip(found, store.episodes(), strict=True):
        tip = np.asarray(stored.obs[:, :3], dtype=np.float64)
        moves = np.linalg.norm(np.diff(tip, axis=0), axis=1)
        assert ep.largest_move == pytest.approx(moves.max(), abs=1e-6)
        assert ep.period == int(np.argmax(moves))
        assert ep.parameters == pytest.approx(
            {k: v for k, v in stored.parameters.items() if k in arm_datagen.PARAMETER_RANGES}
        )
        assert 0.0 < ep.largest_angular_velocity < 100.0 and ep.largest_tension > 0.0


def test_sweep_cli_prints_the_worst_episode(capsys):
    assert main(["--episodes", "2", "--seconds", "0.2", "--world-count", "2", "--device", "cpu"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 2 and summary["largest_move_m"] > 0.0
    with pytest.raises(ValueError, match="slew"):
        main(["--episodes", "1", "--slew", "0"])


def test_excitation_entry_replaces_the_excitation_and_refuses_bad_settings():
    entry = excitation_entry(slew=3.0, hold_min=0.1, youngs_spread=0.25, slack_max=3e-3, max_tip_speed=None)
    e = arm_datagen.CONFIG.youngs_modulus
    assert entry.act_rate_limit == 3.0
    assert entry.excitation_hold == (0.1, arm_datagen.EXCITATION_HOLD[1])
    assert entry.parameter_ranges["youngs_modulus"] == pytest.approx((0.75 * e, 1.25 * e))
    assert entry.parameter_ranges["tendon_slack"] == (0.0, 3e-3)
    assert excitation_entry().parameter_ranges == arm_datagen.PARAMETER_RANGES
    for bad, match in (
        ({"slew": 0.0}, "slew"),
        ({"hold_min": float("nan")}, "hold_min"),
        ({"youngs_spread": 1.0}, "youngs_spread"),
        ({"youngs_spread": -0.1}, "youngs_spread"),
        ({"slack_max": -1e-3}, "slack_max"),
    ):
        with pytest.raises(ValueError, match=match):
            excitation_entry(**bad)
