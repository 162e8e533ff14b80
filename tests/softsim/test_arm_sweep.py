"""The arm's excitation sweep replays exactly the episodes data generation draws."""

import json

import numpy as np
import pytest

from softsim.arm import datagen as arm_datagen
from softsim.arm.sweep import main, sweep_batch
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
    with pytest.raises(ValueError, match="--slew"):
        main(["--episodes", "1", "--slew", "0"])
