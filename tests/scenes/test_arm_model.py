"""scenes.arm_model: the recipe's cache (same recipe -> cached, changed recipe -> rebuilt, interrupted data
generation resumed) and the checkpoint it leaves (a DynamicsModel of the arm with its conformal bounds).

Every build here uses a tiny recipe (a few 1.5 s episodes, a 16 x 16 network, one or two epochs), so the
model is poor; the tests check contracts, not accuracy (docs/learning.md, "The arm model", has those).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from control.conformal import ConformalBound
from control.dynamics import DynamicsModel
from control.node import NeuralODE
from scenes import arm_model
from scenes.arm_model import ArmModelRecipe, build_arm_model, checkpoint_path, data_path, tip_rmse
from softsim.arm import datagen as arm_datagen
from softsim.datasets import DatasetStore

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = dict(episodes=4, seconds=1.5, epochs=1, horizons=(1, 5), hidden=(16, 16), seed=3)


def build(cache, **changes):
    return build_arm_model(cache, device="cpu", progress=False, **{**TINY, **changes})


@pytest.fixture(scope="module")
def built(tmp_path_factory, one_torch_thread):
    """One tiny build shared by the read-only tests: (cache dir, checkpoint path)."""
    cache = tmp_path_factory.mktemp("arm_model")
    return cache, build(cache)


def forbid(monkeypatch, *targets):
    """Make data generation and/or training raise if they are called."""

    def fail(*_args, **_kwargs):
        raise AssertionError("the cache should have made this call unnecessary")

    for module, name in targets:
        monkeypatch.setattr(module, name, fail)


def test_checkpoint_is_an_arm_dynamics_model_with_its_bounds(built):
    _cache, path = built
    model = NeuralODE.load(path, robot="arm", state_dim=10, action_dim=4)
    assert isinstance(model, DynamicsModel)
    assert (model.state_dim, model.action_dim, model.dt) == (10, 4, arm_datagen.CONTROL_DT)
    assert model.state_names == arm_datagen.STATE_NAMES
    assert model.action_names == arm_datagen.ENTRY.act_spec.names
    bound = ConformalBound.from_model(model)  # the whole-state bound that control.training calibrates
    assert bound.horizon == TINY["horizons"][-1] and bound.components is None
    tip = ConformalBound.from_dict(model.extra["conformal_groups"]["tip_position"])
    assert tip.horizon == TINY["horizons"][-1] and tip.components == (0, 1, 2)
    assert tip.alpha == bound.alpha and tip.n == bound.n
    # the tip bound measures fewer components of the same errors, so it cannot exceed the whole-state one
    assert all(t <= b + 1e-12 for t, b in zip(tip.eps, bound.eps, strict=True))
    report = json.loads(path.with_suffix(".json").read_text())
    assert report["recipe"] == json.loads(json.dumps(ArmModelRecipe(**TINY).description()))
    assert set(report["tip_rmse_m"]) == {"0.1"}  # horizon 5 x 0.02 s reaches only the first report time
    assert report["datagen"]["generated"] == TINY["episodes"]


def test_rollout_of_1024_candidates_is_one_batched_call(built):
    model = NeuralODE.load(built[1], robot="arm")
    x0 = torch.as_tensor(np.tile(model.x_mean.numpy(), (1024, 1)))
    U = torch.zeros(1024, 20, 4, dtype=torch.float64)
    with torch.no_grad():
        X = model.rollout(x0, U)
    assert X.shape == (1024, 20, 10) and torch.isfinite(X).all()


def test_same_recipe_returns_the_cached_checkpoint(built, monkeypatch):
    import control.training
    import softsim.datagen

    cache, path = built
    stamp = path.stat().st_mtime_ns
    forbid(monkeypatch, (softsim.datagen, "generate"), (control.training, "train"))
    again = build(cache, epochs=(1, 1))  # one epoch per stage, written out: the same recipe
    assert again == path and path.stat().st_mtime_ns == stamp


def test_changed_training_recipe_retrains_on_the_cached_data(tmp_path, monkeypatch):
    import softsim.datagen

    first = build(tmp_path)
    index = data_path(tmp_path, ArmModelRecipe(**TINY)).joinpath("meta", "index.json")
    committed = index.read_bytes()
    forbid(monkeypatch, (softsim.datagen, "generate"))
    second = build(tmp_path, epochs=2)
    assert second != first and first.exists() and second.exists()
    assert index.read_bytes() == committed
    history = NeuralODE.load(second).extra["training"]["history"]
    assert [h["epoch"] for h in history if h["stage"] == 0] == [0, 1]


def test_changed_data_recipe_regenerates(tmp_path):
    first = build(tmp_path)
    second = build(tmp_path, seconds=1.6)
    assert second != first
    new, old = (data_path(tmp_path, ArmModelRecipe(**{**TINY, "seconds": s})) for s in (1.6, TINY["seconds"]))
    assert new != old
    assert {DatasetStore.open(p, mode="r").metadata(0)["length"] for p in (old, new)} == {76, 81}


def test_interrupted_data_generation_is_resumed(tmp_path, monkeypatch):
    import softsim.datagen

    recipe = ArmModelRecipe(**TINY)
    # what an interrupted run leaves: the first episodes of the same run, committed
    softsim.datagen.generate(
        arm_datagen.ENTRY,
        episodes=2,
        seconds=recipe.seconds,
        out=data_path(tmp_path, recipe),
        device="cpu",
        seed=recipe.seed,
        world_count=recipe.world_count,
        progress=False,
    )
    before = [e.obs for e in DatasetStore.open(data_path(tmp_path, recipe), mode="r").episodes()]
    calls = []
    real_generate = softsim.datagen.generate

    def spy(*args, **kwargs):
        calls.append(real_generate(*args, **kwargs))
        return calls[-1]

    monkeypatch.setattr(softsim.datagen, "generate", spy)
    path = build(tmp_path)
    assert [(c["episodes"], c["total"]) for c in calls] == [(2, 4)]  # two generated now, four in the store
    after = [e.obs for e in DatasetStore.open(data_path(tmp_path, recipe), mode="r").episodes()]
    for a, b in zip(before, after[:2], strict=True):
        np.testing.assert_array_equal(a, b)
    assert json.loads(path.with_suffix(".json").read_text())["datagen"]["generated"] == 2


def test_fewer_episodes_train_on_the_first_of_the_store(built, monkeypatch):
    import softsim.datagen

    cache, _path = built
    forbid(monkeypatch, (softsim.datagen, "generate"))
    path = build(cache, episodes=3)
    split = NeuralODE.load(path).extra["training"]["split"]
    assert sorted(e for part in split.values() for _s, e in part) == [0, 1, 2]


def test_two_seeded_builds_are_identical(built, tmp_path):
    other = build(tmp_path)
    a, b = (torch.load(p, weights_only=True)["state_dict"] for p in (built[1], other))
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)


def test_recipe_keys():
    base = ArmModelRecipe(**TINY)
    assert ArmModelRecipe(**{**TINY, "epochs": (1, 1)}).model_key == base.model_key
    lr = ArmModelRecipe(**TINY, lr=3e-4)
    assert lr.model_key != base.model_key and lr.data_key == base.data_key
    more = ArmModelRecipe(**{**TINY, "episodes": 8})
    assert more.model_key != base.model_key and more.data_key == base.data_key
    seed = ArmModelRecipe(**{**TINY, "seed": 4})
    assert seed.data_key != base.data_key
    assert checkpoint_path("c", base).name == f"model-{base.model_key}.pt"


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"seconds": 1.0, "horizons": (1, 50)}, "seconds"),
        ({"epochs": (1, 2, 3)}, "epochs"),
        ({"episodes": 0}, "episodes"),
        ({"horizons": (5, 1)}, "horizons"),
        ({"hidden": ()}, "hidden"),
        ({"seed": -1}, "seed"),
        ({"lr": float("nan")}, "lr"),
    ],
)
def test_bad_recipe_names_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        ArmModelRecipe(**{**TINY, **changes})


def test_tip_rmse_reads_the_tip_components_at_the_report_times():
    r = np.zeros((50, 10))
    r[4, :3] = (3e-3, 4e-3, 0.0)  # step 5 = 0.1 s
    r[49, :3] = (0.0, 0.0, 2e-3)  # step 50 = 1 s
    r[:, 3:] = 1.0  # velocities and capstans do not count
    out = tip_rmse(r, 0.02)
    assert list(out) == [0.1, 0.2, 0.5, 1.0]
    np.testing.assert_allclose([out[0.1], out[0.2], out[1.0]], [5e-3, 0.0, 2e-3], rtol=1e-12, atol=0)
    assert list(tip_rmse(r[:10], 0.02)) == [0.1, 0.2]  # horizons beyond the rollout are left out
    with pytest.raises(ValueError, match="horizon_rmse"):
        tip_rmse(np.zeros((5, 2)), 0.02)


def test_main_prints_the_checkpoint(built, capsys):
    cache, path = built
    argv = ["--cache-dir", str(cache), "--episodes", "4", "--seconds", "1.5", "--epochs", "1,1"]
    argv += ["--horizons", "1,5", "--hidden", "16,16", "--seed", "3", "--device", "cpu"]
    assert arm_model.main(argv) == 0
    out = capsys.readouterr().out
    assert str(path) in out and "cached" in out


def test_the_store_holds_the_arm_excitation(built):
    cache, _path = built
    store = DatasetStore.open(data_path(cache, ArmModelRecipe(**TINY)), mode="r")
    assert store.act_spec == arm_datagen.command_spec()
    step = arm_datagen.COMMAND_RATE_LIMIT * arm_datagen.CONTROL_DT
    for ep in store.episodes():
        assert np.abs(ep.act).max() <= arm_datagen.COMMAND_LIMIT
        # stored as float32: allow its rounding of a ~1 rad command
        assert np.abs(np.diff(ep.act, axis=0)).max() <= step + 1e-6
        assert ep.parameters["tendon_slack"] <= arm_datagen.PARAMETER_RANGES["tendon_slack"][1]


@pytest.mark.parametrize("limit", [0.0, -1.0, 7.0, float("nan")])
def test_command_box_outside_the_actuator_range_is_refused(limit):
    with pytest.raises(ValueError, match="command limit"):
        arm_datagen.command_spec(limit=limit)
