"""Data generation: registry, excitation inputs, batched resumable rollouts, CLI (on a toy robot)."""

from __future__ import annotations

import argparse
import dataclasses
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softsim import datagen
from softsim.datagen import (
    RobotEntry,
    StateMap,
    episode_seed,
    generate,
    get_robot,
    register_robot,
    robot_names,
)
from softsim.datasets import DatasetStore
from softsim.excitation import EXCITATION_KINDS, excitation
from softsim.spec import Spec

DT = 0.05  # control period of the toy [s]
OBS = Spec(
    names=("x", "y", "vx", "vy"),
    units=("m", "m", "m/s", "m/s"),
    low=(-5.0, -5.0, -10.0, -10.0),
    high=(5.0, 5.0, 10.0, 10.0),
)
ACT = Spec(names=("fx", "fy"), units=("N", "N"), low=(-1.0, -0.5), high=(1.0, 0.5))


class PointMass:
    """Damped 2-D point mass, m dv/dt = u - c v, integrated exactly over each period (u held)."""

    def __init__(self, world_count, parameters, seed, device):
        self.mass = parameters["mass"][:, None]
        self.damping = parameters["damping"][:, None]
        self.rng = np.random.default_rng(seed)
        self.world_count = world_count
        self.fail_at_step = None

    def reset(self):
        self.p = self.rng.uniform(-0.5, 0.5, (self.world_count, 2))  # seeded: batch mates share a stream
        self.v = np.zeros((self.world_count, 2))
        self.steps = 0
        return np.concatenate([self.p, self.v], axis=1)

    def step(self, act):
        if self.fail_at_step is not None and self.steps == self.fail_at_step:
            raise KeyboardInterrupt("simulated interruption")
        self.steps += 1
        tau = self.mass / self.damping
        decay = np.exp(-DT / tau)
        v_inf = act / self.damping
        self.p = self.p + v_inf * DT + (self.v - v_inf) * tau * (1.0 - decay)
        self.v = v_inf + (self.v - v_inf) * decay
        return np.concatenate([self.p, self.v], axis=1)


TOY = RobotEntry(
    name="toy_datagen",
    obs_spec=OBS,
    act_spec=ACT,
    control_dt=DT,
    parameter_ranges={"mass": (0.5, 1.5), "damping": (0.5, 1.0)},
    make_plant=PointMass,
    act_rate_limit=(4.0, 2.0),
)
register_robot(TOY, replace=True)


def _stores_equal(a: DatasetStore, b: DatasetStore) -> None:
    assert len(a) == len(b)
    for ea, eb in zip(a.episodes(), b.episodes(), strict=True):
        for name in ("obs", "act", "t"):
            np.testing.assert_array_equal(getattr(ea, name), getattr(eb, name))
        assert (ea.parameters, ea.seed, ea.source, ea.dt) == (eb.parameters, eb.seed, eb.source, eb.dt)


# ---------------------------------------------------------------------------------------------- registry


def test_registry_lists_gets_and_refuses_duplicates():
    assert get_robot("toy_datagen") is TOY
    assert "toy_datagen" in robot_names()
    register_robot(TOY)  # the same entry again is harmless (module re-import)
    other = RobotEntry(
        name="toy_datagen", obs_spec=OBS, act_spec=ACT, control_dt=0.1, parameter_ranges={}, make_plant=PointMass
    )
    with pytest.raises(ValueError, match="already registered"):
        register_robot(other)
    with pytest.raises(ValueError, match=r"unknown robot 'nope'; known robots: .*toy_datagen"):
        get_robot("nope")


def test_lazy_import_registers_on_first_use_and_missing_module_is_explained(tmp_path, monkeypatch):
    (tmp_path / "lazy_robot_pkg.py").write_text(
        textwrap.dedent(
            """
        from softsim.datagen import RobotEntry, register_robot
        from softsim.spec import Spec
        spec = Spec(names=("q",), units=("m",), low=(-1.0,), high=(1.0,))
        register_robot(RobotEntry(name="lazy_toy", obs_spec=spec, act_spec=spec, control_dt=0.05,
                                  parameter_ranges={}, make_plant=lambda *args: None), replace=True)
        """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(datagen._ROBOT_MODULES, "lazy_toy", "lazy_robot_pkg")
    monkeypatch.setitem(datagen._ROBOT_MODULES, "ghost", "softsim.ghost_robot.datagen")
    assert "lazy_toy" in robot_names() and "ghost" not in robot_names()
    monkeypatch.delitem(datagen._REGISTRY, "lazy_toy", raising=False)
    assert get_robot("lazy_toy").name == "lazy_toy"
    with pytest.raises(ValueError, match=r"robot 'ghost' is not installed .*known robots: .*lazy_toy"):
        get_robot("ghost")
    monkeypatch.delitem(datagen._REGISTRY, "lazy_toy")


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"control_dt": 0.0}, "control_dt"),
        ({"parameter_ranges": {"mass": (2.0, 1.0)}}, r"parameter_ranges\['mass'\]"),
        ({"act_spec": Spec(names=("f",), units=("N",), low=(-np.inf,), high=(1.0,))}, "action f needs finite"),
        ({"act_rate_limit": (1.0, -1.0)}, "act_rate_limit"),
        ({"act_rate_limit": (1.0, 1.0, 1.0)}, "act_rate_limit"),
        ({"excitation_hold": (0.01, 1.0)}, "excitation_hold"),
    ],
)
def test_robot_entry_rejects_bad_fields(change, match):
    fields = dict(name="bad", obs_spec=OBS, act_spec=ACT, control_dt=DT, parameter_ranges={}, make_plant=PointMass)
    with pytest.raises(ValueError, match=match):
        RobotEntry(**{**fields, **change})


# -------------------------------------------------------------------------------------------- excitation


@pytest.mark.parametrize("kind", EXCITATION_KINDS)
def test_each_excitation_family_stays_inside_bounds_and_moves(kind):
    u = excitation(ACT, step_count=2000, dt=DT, rng=np.random.default_rng(3), kinds=(kind,))
    assert u.shape == (2000, 2)
    assert (u >= ACT.low_array).all() and (u <= ACT.high_array).all()
    # each component explores a good part of its range (not a constant, not a corner)
    span = (u.max(axis=0) - u.min(axis=0)) / (ACT.high_array - ACT.low_array)
    assert (span > 0.3).all()


def test_steps_hold_for_the_hold_range_and_chirps_are_smooth():
    u = excitation(ACT, step_count=4000, dt=DT, rng=np.random.default_rng(0), kinds=("steps",), hold=(0.5, 1.0))
    changes = np.flatnonzero(np.diff(u[:, 0]) != 0)
    holds = np.diff(changes)
    assert holds.min() >= round(0.5 / DT) and holds.max() <= round(1.0 / DT)
    c = excitation(ACT, step_count=4000, dt=DT, rng=np.random.default_rng(0), kinds=("chirp",), hold=(0.5, 1.0))
    # fastest half period 0.5 s: amplitude A <= half range, so |du/dt| <= A * 2 pi f_max = A * 2 pi
    half_range = 0.5 * (ACT.high_array - ACT.low_array)
    assert (np.abs(np.diff(c, axis=0)) / DT <= half_range * 2 * np.pi * 1.0 + 1e-9).all()


@settings(max_examples=40, deadline=None)
@given(
    low=st.floats(-10, 10),
    width=st.floats(1e-3, 20),
    rate=st.floats(1e-2, 100),
    seed=st.integers(0, 2**32 - 1),
    kinds=st.lists(st.sampled_from(EXCITATION_KINDS), min_size=1, max_size=3, unique=True),
    steps=st.integers(1, 300),
)
def test_excitation_respects_bounds_and_rate_limit(low, width, rate, seed, kinds, steps):
    spec = Spec(names=("a", "b"), units=("N", "rad"), low=(low, -1.0), high=(low + width, 1.0))
    u = excitation(
        spec, step_count=steps, dt=0.02, rng=np.random.default_rng(seed), kinds=kinds, act_rate_limit=(rate, 5.0)
    )
    spec.check(u, "excitation")  # finite and inside the bounds, or it raises
    du = np.abs(np.diff(u, axis=0))
    tol = 1e-9 * (1 + np.abs(u[1:]))
    assert (du <= np.array([rate, 5.0]) * 0.02 + tol).all()
    again = excitation(
        spec, step_count=steps, dt=0.02, rng=np.random.default_rng(seed), kinds=kinds, act_rate_limit=(rate, 5.0)
    )
    np.testing.assert_array_equal(u, again)


def test_excitation_rejects_bad_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="kinds"):
        excitation(ACT, step_count=10, dt=DT, rng=rng, kinds=("noise",))
    with pytest.raises(ValueError, match="step_count"):
        excitation(ACT, step_count=0, dt=DT, rng=rng)
    with pytest.raises(ValueError, match="dt"):
        excitation(ACT, step_count=10, dt=-1.0, rng=rng)


# -------------------------------------------------------------------------------------------- generation


def test_generate_writes_episodes_that_obey_the_plant(tmp_path):
    stats = generate(
        "toy_datagen",
        episodes=6,
        seconds=2.0,
        out=tmp_path / "a.zarr",
        device="cpu",
        seed=5,
        world_count=4,
        progress=False,
    )
    assert stats["episodes"] == 6 and stats["total"] == 6
    assert stats["episodes_per_s"] > 0 and stats["sim_seconds_per_wall_s"] > 0
    store = DatasetStore.open(tmp_path / "a.zarr", mode="r")
    rows = round(2.0 / DT) + 1
    for i, ep in enumerate(store.episodes()):
        assert len(ep) == rows and ep.source == "sim" and ep.robot == "toy_datagen" and ep.dt == DT
        np.testing.assert_allclose(ep.t, np.arange(rows) * DT, rtol=0, atol=1e-12)
        assert ep.seed == episode_seed(5, i)
        assert 0.5 <= ep.parameters["mass"] <= 1.5 and 0.5 <= ep.parameters["damping"] <= 1.0
        ACT.check(ep.act)
        # replay the stored actions through one world with the stored parameters from the stored start:
        # the stored observations follow (float32 storage: relative error ~ 1e-7 per row, 40 rows)
        plant = PointMass(1, {k: np.array([v]) for k, v in ep.parameters.items()}, 0, "cpu")
        plant.reset()
        plant.p, plant.v = ep.obs[:1, :2].astype(np.float64), ep.obs[:1, 2:].astype(np.float64)
        replay = np.concatenate([ep.obs[:1]] + [plant.step(ep.act[k : k + 1]) for k in range(rows - 1)])
        np.testing.assert_allclose(ep.obs, replay, rtol=1e-5, atol=1e-6)
    # different episodes really differ (parameters and inputs drawn per episode)
    e0, e1 = store.episode(0), store.episode(1)
    assert e0.parameters != e1.parameters and not np.array_equal(e0.act, e1.act)


def test_same_seed_same_store_other_seed_other_store(tmp_path):
    kw = dict(episodes=5, seconds=1.0, device="cpu", world_count=2, progress=False)
    generate("toy_datagen", out=tmp_path / "a.zarr", seed=1, **kw)
    generate("toy_datagen", out=tmp_path / "b.zarr", seed=1, **kw)
    generate("toy_datagen", out=tmp_path / "c.zarr", seed=2, **kw)
    a, b, c = (DatasetStore.open(tmp_path / f"{n}.zarr", mode="r") for n in "abc")
    _stores_equal(a, b)
    assert not np.array_equal(a.episode(0).act, c.episode(0).act)


@pytest.mark.parametrize("robot", ["toy_datagen", "arm"])
def test_any_number_of_workers_writes_the_same_store(tmp_path, robot):
    seconds = 1.0 if robot == "toy_datagen" else 0.1
    kw = dict(episodes=7, seconds=seconds, device="cpu", seed=5, world_count=2, progress=False)
    generate(robot, out=tmp_path / "one.zarr", workers=1, **kw)
    generate(robot, out=tmp_path / "three.zarr", workers=3, **kw)
    _stores_equal(*(DatasetStore.open(tmp_path / f"{n}.zarr", mode="r") for n in ("one", "three")))
    with pytest.raises(ValueError, match="workers"):
        generate(robot, out=tmp_path / "z.zarr", workers=0, **kw)
    assert not (tmp_path / "z.zarr").exists()  # refused before anything was written


def test_a_failing_worker_stops_the_run_with_the_earlier_batches_stored(tmp_path):
    made = []

    def flaky_plant(world_count, parameters, seed, device):
        plant = PointMass(world_count, parameters, seed, device)
        made.append(plant)
        if len(made) == 3:
            plant.fail_at_step = 3
        return plant

    flaky = dataclasses.replace(TOY, make_plant=flaky_plant)
    kw = dict(episodes=12, seconds=1.0, device="cpu", seed=3, world_count=2, progress=False)
    with pytest.raises(KeyboardInterrupt):
        generate(flaky, out=tmp_path / "w.zarr", workers=2, **kw)
    stored = len(DatasetStore.open(tmp_path / "w.zarr", mode="r"))
    assert stored % 2 == 0 and 2 <= stored < 12 and len(made) < 6  # batches after the failure never started
    generate("toy_datagen", out=tmp_path / "w.zarr", workers=2, **kw)  # and the run resumes
    generate("toy_datagen", out=tmp_path / "one.zarr", workers=1, **kw)
    _stores_equal(*(DatasetStore.open(tmp_path / f"{n}.zarr", mode="r") for n in ("one", "w")))


def test_an_interrupted_run_resumes_to_the_same_store(tmp_path, monkeypatch):
    kw = dict(episodes=10, seconds=1.0, device="cpu", seed=3, world_count=4, workers=1, progress=False)
    generate("toy_datagen", out=tmp_path / "fresh.zarr", **kw)

    made = []

    def flaky_plant(world_count, parameters, seed, device):
        plant = PointMass(world_count, parameters, seed, device)
        made.append(plant)
        if len(made) == 2:
            plant.fail_at_step = 7  # second batch dies mid-rollout
        return plant

    flaky = dataclasses.replace(TOY, make_plant=flaky_plant)
    with pytest.raises(KeyboardInterrupt):
        generate(flaky, out=tmp_path / "resumed.zarr", **kw)
    assert len(DatasetStore.open(tmp_path / "resumed.zarr", mode="r")) == 4  # the first batch was committed
    stats = generate("toy_datagen", out=tmp_path / "resumed.zarr", **kw)
    assert stats["episodes"] == 6
    _stores_equal(
        DatasetStore.open(tmp_path / "fresh.zarr", mode="r"), DatasetStore.open(tmp_path / "resumed.zarr", mode="r")
    )
    # a finished run has nothing left to do
    assert generate("toy_datagen", out=tmp_path / "resumed.zarr", **kw)["episodes"] == 0


def test_resume_refuses_a_store_of_another_run(tmp_path):
    kw = dict(episodes=2, device="cpu", world_count=2, progress=False)
    generate("toy_datagen", out=tmp_path / "a.zarr", seconds=1.0, seed=0, **kw)
    with pytest.raises(ValueError, match="not written by this run"):
        generate("toy_datagen", out=tmp_path / "a.zarr", seconds=1.0, seed=1, **{**kw, "episodes": 4})
    with pytest.raises(ValueError, match="not written by this run"):
        generate("toy_datagen", out=tmp_path / "a.zarr", seconds=2.0, seed=0, **{**kw, "episodes": 4})
    other = dataclasses.replace(TOY, name="toy_other")
    with pytest.raises(ValueError, match="holds robot 'toy_datagen'"):
        generate(other, out=tmp_path / "a.zarr", seconds=1.0, seed=0, **kw)


def test_generate_rejects_observations_outside_the_spec(tmp_path):
    class Runaway(PointMass):
        def step(self, act):
            return super().step(act) * 1e3

    bad = dataclasses.replace(TOY, name="toy_runaway", make_plant=Runaway)
    with pytest.raises(ValueError, match=r"robot 'toy_runaway' plant.step\(\) observation .* outside"):
        generate(bad, episodes=1, seconds=1.0, out=tmp_path / "r.zarr", device="cpu", progress=False)
    with pytest.raises(ValueError, match="episodes"):
        generate(TOY, episodes=0, seconds=1.0, out=tmp_path / "z.zarr", device="cpu", progress=False)
    with pytest.raises(ValueError, match="shorter than one control period"):
        generate(TOY, episodes=1, seconds=0.01, out=tmp_path / "z.zarr", device="cpu", progress=False)


def test_state_map_checks_its_output():
    def velocity(obs, dt):
        return np.diff(obs[:, :2], axis=0) / dt

    smap = StateMap(name="fd_velocity", from_obs=velocity, names=("vx", "vy"), lag=1)
    obs = np.cumsum(np.ones((5, 4)), axis=0)
    np.testing.assert_allclose(smap(obs, 0.5), np.full((4, 2), 2.0))
    wrong = StateMap(name="wrong", from_obs=velocity, names=("vx", "vy"), lag=0)
    with pytest.raises(ValueError, match="expected \\(5, 2\\)"):
        wrong(obs, 0.5)
    assert StateMap.identity(OBS).names == OBS.names and TOY.states.name == "identity"


def test_cli_generates_and_reports_throughput(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    datagen.add_cli(parser.add_subparsers())
    args = parser.parse_args(
        [
            "datagen",
            "toy_datagen",
            "--episodes",
            "3",
            "--seconds",
            "1",
            "--out",
            str(tmp_path / "cli.zarr"),
            "--world-count",
            "2",
            "--device",
            "cpu",
            "--seed",
            "4",
        ]
    )
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "3 episodes generated" in out and "episodes/s" in out and "simulated s per wall s" in out
    assert len(DatasetStore.open(tmp_path / "cli.zarr", mode="r")) == 3
