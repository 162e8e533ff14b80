"""A scene's trials on a local Ray cluster started here: every record and metric of the local run of the
same seed (the step times aside), the parts joined in trial order; a missing Ray is one line before any
work."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch

from scenes import arm_square as sq
from scenes import shipped
from scenes.trials import RayConfig

ray = pytest.importorskip("ray")

RUN = dict(trials=5, seed=3, seconds=1.0, device="cpu")
"""Five trials in parts of two: parts of 2, 2 and 1 trials per controller."""


@pytest.fixture(scope="module")
def local_cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as `softsim run` and every Ray task
    yield
    torch.set_num_threads(threads)


def test_the_parts_on_ray_give_every_record_of_the_local_run(local_cluster, one_thread):
    path = shipped.verify("arm-square")
    kw = dict(task=sq.SquareTask(), controllers=sq.CONTROLLERS, keep_frames=True, **RUN)
    local = sq.simulate_lanes(path, processes=1, **kw)
    spread = sq.simulate_lanes(path, processes=1, ray=RayConfig(part_trials=2), **kw)
    assert spread["parameters"] == local["parameters"] and spread["eps"] == local["eps"]
    assert spread["rollout_misses"] == local["rollout_misses"] and spread["steps"] == local["steps"]
    for name in sq.CONTROLLERS:
        assert set(spread["groups"][name]) == set(local["groups"][name])
        for key, value in local["groups"][name].items():
            assert spread["groups"][name][key].shape[0] == RUN["trials"], (name, key)
            if key != "step_s":  # wall times
                np.testing.assert_array_equal(spread["groups"][name][key], value, err_msg=f"{name} {key}")
    assert len(spread["frames"]) == len(local["frames"])
    for (na, ta), (nb, tb) in zip(spread["frames"], local["frames"], strict=True):
        np.testing.assert_array_equal(na, nb)
        np.testing.assert_array_equal(ta, tb)


def _without_times(controllers: dict) -> dict:
    def strip(d):
        return {k: strip(v) if isinstance(v, dict) else v for k, v in d.items() if not k.startswith("step_")}

    return {
        name: {"overall": strip(m["overall"]), "trials": [strip(t) for t in m["trials"]]}
        for name, m in controllers.items()
    }


def test_the_scenes_metrics_on_ray_are_the_local_runs(local_cluster, one_thread, tmp_path):
    common = dict(processes=1, progress=False, log=None, record=False, **RUN)
    local = sq.run_arm_square(out=tmp_path / "local", **common)
    spread = sq.run_arm_square(out=tmp_path / "ray", ray=RayConfig(part_trials=2), **common)
    assert _without_times(spread["controllers"]) == _without_times(local["controllers"])
    written = json.loads((tmp_path / "ray" / "metrics.json").read_text())
    assert written["ray"] == {"address": None, "part_trials": 2} and "ray" not in local


def test_without_ray_a_scene_says_so_in_one_line_before_any_work(tmp_path, capsys, monkeypatch):
    from softsim.cli import main
    from softsim.scaleout import RAY_MISSING

    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    assert main(["run", "arm-square", "--trials", "2", "--out", str(tmp_path / "never"), "--ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(RAY_MISSING) and "\n" not in err
    assert not (tmp_path / "never").exists()


def test_a_bad_part_size_is_refused():
    with pytest.raises(ValueError, match="part_trials = 0"):
        RayConfig(part_trials=0)
