"""One checkpoint format: what ``softsim train`` writes on arm data, ``softsim run arm-square --model`` runs
(the README's "your own model" commands, on a tiny scale)."""

from __future__ import annotations

import json

import pytest

from control.conformal import ConformalBound
from control.node import NeuralODE
from softsim.cli import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_a_trained_checkpoint_runs_the_scene(tmp_path, capsys):
    store, checkpoint, out = tmp_path / "arm.zarr", tmp_path / "arm.pt", tmp_path / "run"
    datagen = ["datagen", "arm", "--episodes", "6", "--seconds", "2", "--world-count", "6", "--device", "cpu"]
    assert main([*datagen, "--out", str(store)]) == 0
    train = ["train", "--data", str(store), "--epochs", "1", "--horizons", "1,6", "--hidden", "16"]
    assert main([*train, "--device", "cpu", "--out", str(checkpoint)]) == 0
    # training calibrated the tip-position bound the scene's CBF needs (the arm's state map names it)
    model = NeuralODE.load(checkpoint, robot="arm")
    tip = ConformalBound.from_dict(model.extra["conformal_groups"]["tip_position"])
    assert tip.components == (0, 1, 2) and tip.horizon == 6
    whole = ConformalBound.from_model(model)
    assert all(t <= w + 1e-12 for t, w in zip(tip.eps, whole.eps, strict=True))  # fewer components, same errors
    capsys.readouterr()
    run = ["run", "arm-square", "--trials", "1", "--seconds", "0.3", "--no-recording", "--device", "cpu"]
    assert main([*run, "--model", str(checkpoint), "--out", str(out), "--processes", "1"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["model"]["source"] == "given" and metrics["model"]["checkpoint"] == str(checkpoint)
    assert len(metrics["model"]["eps_mm"]) == 6
    assert metrics["model"]["eps_mm"][0] == pytest.approx(1e3 * tip.eps[0])
