"""The fish model's recipe: built once from simulated episodes and then found in the cache, with the
fish's state map (position invariant), a calibrated position bound and the held-out report."""

from __future__ import annotations

import json

import pytest

from control.node import NeuralODE
from scenes import model_cache
from scenes.fish_model import FishModelRecipe, build_fish_model

TINY = FishModelRecipe(episodes=6, seconds=6.0, epochs=1, horizons=(1, 10), hidden=(16,), world_count=6)
"""Six episodes of 6 s, one epoch per stage: the machinery, not the accuracy (docs/learning.md has that)."""


def test_the_recipe_builds_once_and_is_then_found_in_the_cache(tmp_path):
    path = build_fish_model(tmp_path, recipe=TINY, device="cpu", progress=False)
    assert path == model_cache.checkpoint_path(tmp_path, TINY)
    model = NeuralODE.load(path, robot="fish")
    assert model.state_names == ("x", "y", "cos_heading", "sin_heading", "forward_speed", "yaw_rate")
    assert model.invariant == (0, 1) and model.dt == pytest.approx(0.1)
    assert len(model.extra["conformal_groups"]["position"]["eps"]) == 10
    report = json.loads(path.with_suffix(".json").read_text())
    assert set(report["position_rmse_m"]) == {"1.0"} and report["position_rmse_m"]["1.0"] > 0
    assert report["datagen"]["generated"] == 6 and model.extra["fish_model"]["report_horizon"] == 10
    stamp = path.stat().st_mtime_ns
    assert build_fish_model(tmp_path, recipe=TINY, device="cpu", progress=False) == path
    assert path.stat().st_mtime_ns == stamp  # found, not rebuilt


def test_the_data_key_leaves_out_the_episode_count_and_the_model_key_does_not():
    more = FishModelRecipe(episodes=12, seconds=6.0, epochs=1, horizons=(1, 10), hidden=(16,), world_count=6)
    assert model_cache.data_path("c", more) == model_cache.data_path("c", TINY)
    assert model_cache.checkpoint_path("c", more) != model_cache.checkpoint_path("c", TINY)
    assert FishModelRecipe(epochs=(8, 5, 3)).description() == FishModelRecipe(epochs=[8, 5, 3]).description()


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [({"seconds": 5.0}, "seconds = 5.0 s must exceed"), ({"episodes": 0}, "episodes"), ({"epochs": (1, 2)}, "epochs")],
)
def test_bad_recipes_are_refused(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        FishModelRecipe(**kwargs)
