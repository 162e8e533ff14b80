"""The arm-square model that ships in the package: it loads, it is the one its provenance names, its recipe is
the scene's, and its recorded held-out error holds on episodes generated now."""

from __future__ import annotations

import json

import numpy as np
import pytest

from control.node import NeuralODE
from scenes import arm_square as sq
from scenes import shipped
from scenes.arm_model import ArmModelRecipe, fresh_tip_rmse, portable_description
from scenes.model_cache import digest

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_the_shipped_checkpoint_loads_and_matches_its_provenance():
    path = shipped.verify("arm-square")
    record = shipped.provenance("arm-square")
    assert path.stat().st_size < 1_000_000  # ~100 KB: small enough to ship
    model = NeuralODE.load(path, robot="arm", state_dim=sq.STATE_DIM, action_dim=sq.ACTION_DIM)
    # the bound the scene's CBF needs is in it, over the controller's whole horizon
    eps = sq.tip_eps(model, sq.ControllerConfig().horizon)
    assert np.all(np.isfinite(eps)) and np.all(eps > 0) and eps[-1] > eps[0]
    assert record["model_key"] == digest(record["recipe"])  # the record's key is its recipe's hash
    for key in ("softsim", "warp", "torch", "numpy", "python", "device"):
        assert key in record["built_with"], key
    assert record["rebuild_command"].startswith("python benchmarks/rebuild_scene_models.py")


def test_the_shipped_recipe_is_the_scene_recipe():
    """A change to the scene's recipe or the arm's data (config, ranges, excitation) needs a rebuilt model."""
    current = json.loads(json.dumps(ArmModelRecipe(**sq.MODEL_RECIPE).description()))
    assert portable_description(shipped.provenance("arm-square")["recipe"]) == portable_description(current)


def test_a_changed_checkpoint_is_refused(tmp_path, monkeypatch):
    source = shipped.checkpoint("arm-square")
    copy = shipped.write("arm-square", source, shipped.provenance("arm-square"), directory=tmp_path)
    monkeypatch.setattr(shipped, "_directory", lambda: tmp_path)
    assert shipped.verify("arm-square") == copy
    data = bytearray(copy.read_bytes())
    data[-100] ^= 0xFF
    copy.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="does not match the SHA-256"):
        shipped.verify("arm-square")
    with pytest.raises(FileNotFoundError, match="no shipped model 'arm-fish'"):
        shipped.checkpoint("arm-fish")


def test_the_recorded_held_out_error_holds_on_fresh_episodes():
    """Episodes drawn now (another run seed, none seen in training) are predicted about as well as the
    training's held-out episodes: within 25 % at each recorded horizon, and as the record says."""
    record = shipped.provenance("arm-square")
    fresh = fresh_tip_rmse(shipped.checkpoint("arm-square"), device="cpu")
    recorded = {float(t): v for t, v in record["held_out_tip_rmse_m"].items()}
    assert set(fresh) == set(recorded) and fresh
    for t, value in fresh.items():
        assert value <= 1.25 * recorded[t], (t, value, recorded[t])
        # and the provenance's own fresh figure is reproduced (same seed, same simulator)
        assert value == pytest.approx(record["fresh_tip_rmse_m"][str(t)], rel=0.05), t


def test_a_rebuild_says_what_it_costs_before_it_starts(tmp_path, monkeypatch):
    import scenes.arm_model as arm_model

    lines = []

    def build(cache, **_kwargs):
        lines.append("built")
        return shipped.checkpoint("arm-square")

    monkeypatch.setattr(arm_model, "build_arm_model", build)
    monkeypatch.setattr(sq, "simulate_lanes", lambda *_a, **_k: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(KeyboardInterrupt):
        sq.run_arm_square(trials=1, out=tmp_path / "o", cache_dir=tmp_path, rebuild_model=True, log=lines.append)
    assert lines[0].startswith("building the arm-square model") and "6 to 7 minutes" in lines[0]
    assert lines[1] == "built"
