"""Data generation on a local Ray cluster started here: the store is the local run's to the bit, a worker
killed mid-run has its batch re-run, a failing task raises its own error, and a missing Ray is one line."""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from softsim.datagen import generate, get_robot
from softsim.datasets import DatasetStore

ray = pytest.importorskip("ray")

RUN = dict(episodes=8, seconds=2.0, world_count=2, device="cpu", progress=False)
"""Four batches of two cockroach episodes (the lightest robot)."""


@pytest.fixture(scope="module")
def local_cluster():
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this module
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def same_store(a: Path, b: Path) -> None:
    sa, sb = DatasetStore.open(a, mode="r"), DatasetStore.open(b, mode="r")
    assert len(sa) == len(sb) == RUN["episodes"]
    for i in range(len(sa)):
        ea, eb = sa.episode(i), sb.episode(i)  # reading checks every episode's checksums
        np.testing.assert_array_equal(ea.obs, eb.obs)
        np.testing.assert_array_equal(ea.act, eb.act)
        assert (ea.parameters, ea.seed, ea.source) == (eb.parameters, eb.seed, eb.source)


@pytest.fixture(scope="module")
def local_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "store"
    generate("cockroach", out=out, **RUN)
    return out


def test_the_store_written_from_ray_tasks_is_the_local_runs(local_cluster, local_store, tmp_path):
    stats = generate("cockroach", out=tmp_path / "store", ray=True, **RUN)
    assert stats["episodes"] == stats["total"] == RUN["episodes"]
    same_store(tmp_path / "store", local_store)


def _dies_once(world_count, parameters, seed, device, *, marker: str, make):
    """The robot's plant, except that the first worker to build one dies on the spot (SIGKILL-like)."""
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return make(world_count, parameters, seed, device)
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    os._exit(1)


def test_a_worker_killed_mid_run_has_its_batch_rerun_and_no_episode_is_lost_or_partial(
    local_cluster, local_store, tmp_path
):
    marker = tmp_path / "died"
    entry = get_robot("cockroach")
    dying = dataclasses.replace(
        entry, make_plant=functools.partial(_dies_once, marker=str(marker), make=entry.make_plant)
    )
    generate(dying, out=tmp_path / "store", ray=True, **RUN)
    assert marker.exists() and int(marker.read_text()) != os.getpid()  # a worker died, not this process
    same_store(tmp_path / "store", local_store)


def _refuses(world_count, parameters, seed, device):
    raise ValueError("this plant refuses to start")


def test_a_task_that_raises_stops_the_run_with_its_own_error_and_the_committed_episodes_stay(local_cluster, tmp_path):
    entry = dataclasses.replace(get_robot("cockroach"), make_plant=_refuses)
    with pytest.raises(ValueError, match="this plant refuses to start"):
        generate(entry, out=tmp_path / "store", ray=True, **RUN)
    assert len(DatasetStore.open(tmp_path / "store", mode="r")) == 0


def test_without_ray_the_command_says_so_in_one_line(tmp_path, capsys, monkeypatch):
    from softsim.cli import main
    from softsim.scaleout import RAY_MISSING

    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    argv = ["datagen", "cockroach", "--episodes", "2", "--seconds", "1", "--out", str(tmp_path / "s"), "--ray"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(RAY_MISSING) and "\n" not in err
    assert not (tmp_path / "s").exists()  # refused before anything was written


def test_bad_task_resources_are_refused(local_cluster, tmp_path):
    with pytest.raises(ValueError, match="num_gpus = -1"):
        generate("cockroach", out=tmp_path / "store", ray=True, task_gpus=-1, **RUN)
