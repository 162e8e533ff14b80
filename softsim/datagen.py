"""Synthetic training data: a registry of robots, excitation inputs and batched, resumable rollouts.

A robot package registers a :class:`RobotEntry` on import (``softsim.arm.datagen`` and so on, listed in
``_ROBOT_MODULES`` and imported only when that robot is asked for). :func:`generate` then rolls out
``world_count`` randomised worlds at a time and appends the episodes to a :mod:`softsim.datasets` store.

Reproducibility contract: episode ``i`` draws its physical parameters and its excitation from
``np.random.SeedSequence([seed, i])`` alone, and the worlds are batched on fixed boundaries
(episodes ``[k B, (k + 1) B)`` share a plant, seeded from ``(seed, k B)``). A fresh run and a run resumed
after an interruption therefore write the same store, episode by episode, for the same arguments.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
import os
import time
from collections import deque
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from softsim.excitation import act_bounds, excitation, hold_range, rate_limit_array
from softsim.input_maps import InputMap
from softsim.params import check_positive
from softsim.paths import output_dir
from softsim.scaleout import add_ray_option
from softsim.spec import Spec

# Robot name -> module that registers it on import. Kept here so `softsim datagen fish` works without
# importing every robot package up front.
_ROBOT_MODULES = {
    "arm": "softsim.arm.datagen",
    "arm-markers": "softsim.arm.datagen",
    "fish": "softsim.fish.datagen",
    "cockroach": "softsim.cockroach.datagen",
}

_REGISTRY: dict[str, RobotEntry] = {}


class Plant(Protocol):
    """What a robot entry's ``make_plant`` returns: B worlds stepped together, numpy in and out."""

    def reset(self) -> np.ndarray:
        """Reset every world; return observations (B, obs_dim)."""
        ...

    def step(self, act: np.ndarray) -> np.ndarray:
        """Apply actions (B, act_dim) for one control period; return observations (B, obs_dim)."""
        ...


@dataclass(frozen=True, kw_only=True)
class StateMap:
    """How stored observations become the states a learned model predicts.

    A state map must be causal: the state at row ``k`` may use observations ``k - lag .. k`` only, so a
    controller can compute the current state online from the latest ``lag + 1`` observations.

    Attributes:
        name: identifies the map in checkpoints, e.g. ``"identity"`` or ``"arm_tip_velocity_capstan"``.
        from_obs: ``(obs_seq (T, obs_dim), dt [s]) -> states (T - lag, n)``; row ``j`` of the result is
            the state at observation row ``j + lag``.
        names: one name per state component.
        lag: observations consumed before the first state (0 for the identity, 1 for a backward
            finite difference).
        groups: named sets of components in one unit that a safe set is defined on, e.g. the arm's
            ``{"tip_position": (0, 1, 2)}``; training calibrates a conformal bound on each group's
            Euclidean error (a norm over metres and radians together is no length), so that a
            checkpoint carries the bounds its scenes need. Given as a mapping, kept as a tuple of
            ``(name, components)`` pairs (the map stays hashable).
        invariant: components the dynamics do not depend on (a swimming robot's position in open water);
            a model trained on the map does not read them (``control.node.NeuralODE(invariant=)``), so that
            it predicts the same motion wherever the robot is. Empty by default.
        inputs: how the actions become the model's inputs (a :class:`softsim.input_maps.InputMap` of the
            action history); ``None``: the model reads the actions themselves.
    """

    name: str
    from_obs: Callable[[np.ndarray, float], np.ndarray]
    names: tuple[str, ...]
    lag: int = 0
    groups: Mapping[str, tuple[int, ...]] | tuple[tuple[str, tuple[int, ...]], ...] = ()
    invariant: tuple[int, ...] = ()
    inputs: InputMap | None = None

    def __post_init__(self):
        if not self.name:
            raise ValueError("StateMap.name must be a non-empty string")
        if self.inputs is not None and not isinstance(self.inputs, InputMap):
            raise ValueError("StateMap.inputs must be a softsim.input_maps.InputMap or None")
        if not callable(self.from_obs):
            raise ValueError("StateMap.from_obs must be callable (obs_seq, dt) -> states")
        if len(self.names) == 0:
            raise ValueError("StateMap.names must name at least one state component")
        if isinstance(self.lag, bool) or not isinstance(self.lag, int) or self.lag < 0:
            raise ValueError(f"StateMap.lag must be an integer >= 0, got {self.lag!r}")
        groups = []
        for group, components in dict(self.groups).items():
            components = tuple(components)
            if (
                not group
                or not components
                or any(
                    isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < len(self.names) for c in components
                )
            ):
                raise ValueError(
                    f"StateMap.groups[{group!r}] = {components!r} must be a non-empty tuple of component indices "
                    f"in [0, {len(self.names)})"
                )
            groups.append((str(group), components))
        object.__setattr__(self, "groups", tuple(groups))
        invariant = tuple(self.invariant)
        if any(isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < len(self.names) for c in invariant):
            raise ValueError(f"StateMap.invariant = {invariant!r} must name components in [0, {len(self.names)})")
        object.__setattr__(self, "invariant", invariant)

    @classmethod
    def identity(cls, obs_spec: Spec) -> StateMap:
        """The default map: the state is the observation."""
        return cls(name="identity", from_obs=_identity, names=tuple(obs_spec.names))

    @property
    def dim(self) -> int:
        """Number of state components n."""
        return len(self.names)

    def input_names(self, act_spec: Spec) -> tuple[str, ...]:
        """Names of the model's inputs: the input map's features, else the actions of ``act_spec``."""
        return self.inputs.names if self.inputs is not None else tuple(act_spec.names)

    def model_inputs(self, act_seq, dt: float) -> np.ndarray:
        """One episode's model inputs aligned to its states: the actions (T, m) through :attr:`inputs` (from
        the episode's start, so the memory holds every command), less the first ``lag`` rows."""
        act_seq = np.asarray(act_seq, dtype=np.float64)
        inputs = act_seq if self.inputs is None else self.inputs(act_seq, dt)
        return inputs[self.lag :]

    def __call__(self, obs_seq, dt: float) -> np.ndarray:
        """Map one episode's observations (T, obs_dim) to states (T - lag, n), checking the result.

        Raises:
            ValueError: if the result has the wrong shape or is not finite.
        """
        obs_seq = np.asarray(obs_seq, dtype=np.float64)
        states = np.asarray(self.from_obs(obs_seq, float(dt)), dtype=np.float64)
        want = (max(obs_seq.shape[0] - self.lag, 0), self.dim)
        if states.shape != want:
            raise ValueError(
                f"state map {self.name!r} returned shape {states.shape} for {obs_seq.shape[0]} "
                f"observations; expected {want}"
            )
        if not np.isfinite(states).all():
            raise ValueError(f"state map {self.name!r} returned non-finite states")
        return states


def _identity(obs_seq: np.ndarray, dt: float) -> np.ndarray:
    return obs_seq


@dataclass(frozen=True, kw_only=True)
class RobotEntry:
    """Everything :func:`generate` needs to know about one robot.

    Attributes:
        name: registry key, e.g. ``"arm"``.
        obs_spec: observation spec of the plant (what a lab measures).
        act_spec: action spec; its bounds must be finite, excitation stays inside them.
        control_dt: control period [s] between two stored rows.
        parameter_ranges: name -> (low, high) for domain randomisation; each episode draws every
            parameter uniformly from its range and ``make_plant`` receives the draws.
        make_plant: ``(world_count, parameters: dict[str, np.ndarray (world_count,)], seed, device) ->``
            :class:`Plant`.
        act_rate_limit: largest rate of change of each action component [action unit/s], a scalar or
            one value per component; ``None`` for no limit.
        excitation_hold: range (shortest, longest) [s] of the hold times of steps and knots and of the
            half periods of chirps; ``None`` means (5, 50) control periods (a guess: wide enough to
            excite both the fast and the slow modes of a plant whose control period resolves them).
        make_excitation: ``(rng, step_count) -> (step_count, act_dim)`` input sequences for robots whose
            inputs the generic smooth/step/chirp excitation does not suit (e.g. sparse discrete stimuli);
            ``None`` uses :func:`softsim.excitation.excitation`. Its sequences are checked against ``act_spec``.
        state_map: how observations become model states (see :class:`StateMap`); ``None`` means the
            identity.
        calibrated: ``(parameters: dict) -> RobotEntry``: the robot around parameters fitted to recorded
            data (``softsim calibrate``'s JSON, ``softsim datagen ROBOT --params``); ``None`` where the
            robot has no calibration.
    """

    name: str
    obs_spec: Spec
    act_spec: Spec
    control_dt: float
    parameter_ranges: Mapping[str, tuple[float, float]]
    make_plant: Callable[..., Plant]
    act_rate_limit: float | tuple[float, ...] | None = None
    excitation_hold: tuple[float, float] | None = None
    make_excitation: Callable[[np.random.Generator, int], np.ndarray] | None = None
    state_map: StateMap | None = field(default=None)
    calibrated: Callable[[dict], RobotEntry] | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"RobotEntry.name must be a non-empty string, got {self.name!r}")
        for f in ("obs_spec", "act_spec"):
            if not isinstance(getattr(self, f), Spec):
                raise ValueError(f"RobotEntry.{f} must be a softsim.spec.Spec")
        check_positive("RobotEntry.control_dt", self.control_dt, "s")
        for key, bounds in self.parameter_ranges.items():
            lo, hi = (float(b) for b in bounds)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"RobotEntry.parameter_ranges[{key!r}] = {bounds!r} must be finite with low <= high")
        if not callable(self.make_plant):
            raise ValueError("RobotEntry.make_plant must be callable")
        act_bounds(self.act_spec)
        if self.act_rate_limit is not None:
            rate_limit_array(self.act_rate_limit, self.act_spec)
        if self.excitation_hold is not None:
            hold_range(self.excitation_hold, self.control_dt)
        if self.make_excitation is not None and not callable(self.make_excitation):
            raise ValueError("RobotEntry.make_excitation must be callable (rng, step_count) -> inputs")
        if self.state_map is not None and not isinstance(self.state_map, StateMap):
            raise ValueError("RobotEntry.state_map must be a StateMap or None")

    @property
    def states(self) -> StateMap:
        """The entry's state map, or the identity over the observations."""
        return self.state_map if self.state_map is not None else StateMap.identity(self.obs_spec)


# ---------------------------------------------------------------------------------------------- registry


def register_robot(entry: RobotEntry, *, replace: bool = False) -> None:
    """Add a robot to the registry (robot packages call this on import).

    Raises:
        ValueError: if a different entry of that name is registered and ``replace`` is false.
    """
    if not isinstance(entry, RobotEntry):
        raise ValueError(f"register_robot expects a RobotEntry, got {type(entry).__name__}")
    old = _REGISTRY.get(entry.name)
    if old is not None and old is not entry and not replace:
        raise ValueError(f"robot {entry.name!r} is already registered; pass replace=True to replace it")
    _REGISTRY[entry.name] = entry


def _module_available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # a parent package is missing
        return False


def robot_names() -> list[str]:
    """Names of the registered robots and of those whose registering module is installed."""
    lazy = {name for name, module in _ROBOT_MODULES.items() if _module_available(module)}
    return sorted(set(_REGISTRY) | lazy)


def get_robot(name: str) -> RobotEntry:
    """Return the entry of robot ``name``, importing its package's datagen module on first use.

    Raises:
        ValueError: if no such robot is registered or installed, listing the known robots.
    """
    if name in _REGISTRY:
        return _REGISTRY[name]
    module = _ROBOT_MODULES.get(name)
    if module is None:
        raise ValueError(f"unknown robot {name!r}; known robots: {', '.join(robot_names()) or 'none'}")
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name is not None and module.startswith(err.name):
            raise ValueError(
                f"robot {name!r} is not installed (no module {module}); known robots: "
                f"{', '.join(robot_names()) or 'none'}"
            ) from None
        raise
    if name not in _REGISTRY:
        raise ValueError(f"module {module} did not register robot {name!r}")
    return _REGISTRY[name]


# -------------------------------------------------------------------------------------------- excitation


def episode_seed(seed: int, index: int) -> int:
    """The seed stored with episode ``index`` of a run seeded ``seed`` (a 32-bit draw of their sequence)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def draw_episode(entry: RobotEntry, seed: int, index: int, step_count: int) -> tuple[dict[str, float], np.ndarray]:
    """The parameter draws and inputs ``(step_count, act_dim)`` of episode ``index`` of a store of ``seed``.

    :func:`generate` draws every episode with this function, so a store's episode can be replayed (or
    studied with other plant settings) from its seed and index alone.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    params = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in sorted(entry.parameter_ranges.items())}
    if entry.make_excitation is not None:
        act = np.asarray(entry.make_excitation(rng, step_count), dtype=np.float64)
        if act.shape != (step_count, entry.act_spec.dim):
            raise ValueError(
                f"{entry.name}: make_excitation returned shape {act.shape}, "
                f"expected ({step_count}, {entry.act_spec.dim})"
            )
        return params, entry.act_spec.check(act, f"{entry.name} excitation")
    act = excitation(
        entry.act_spec,
        step_count=step_count,
        dt=entry.control_dt,
        rng=rng,
        hold=entry.excitation_hold,
        act_rate_limit=entry.act_rate_limit,
    )
    return params, act


def _check_count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def generate(
    robot: str | RobotEntry,
    *,
    episodes: int,
    seconds: float,
    out,
    device: str | None = None,
    seed: int = 0,
    world_count: int = 64,
    workers: int | None = None,
    progress: bool = True,
    ray: bool = False,
    ray_address: str | None = None,
    task_cpus: float = 1.0,
    task_gpus: float = 0.0,
) -> dict:
    """Roll out randomised episodes of ``robot`` and append them to the store at ``out``.

    Every episode has ``round(seconds / control_dt) + 1`` rows at ``t = 0, dt, ...``; row ``k`` is the
    observation then and the action applied next (see :mod:`softsim.datasets`). If the store exists it
    must hold the first episodes of this very run (same robot, seed and length); generation continues
    after them, so an interrupted run is resumed by running it again.

    Args:
        robot: registered robot name or an entry.
        episodes: total number of episodes the store should hold.
        seconds: simulated time per episode [s].
        out: store directory (created if missing).
        device: Warp device (see :func:`softsim.device.resolve_device`).
        seed: run seed; episode ``i`` is drawn from ``(seed, i)``.
        world_count: episodes simulated together in one batched plant.
        workers: batches simulated at the same time, each by its own plant on its own thread (Warp's CPU
            backend runs a kernel on one thread and releases the GIL while it runs). ``None``: the number
            of CPU cores on ``cpu``, 1 on CUDA. The store is the same for any number of workers.
        progress: show a tqdm progress bar on stderr and print the throughput at the end.
        ray: simulate the batches as Ray tasks (:mod:`softsim.scaleout`; ``workers`` is then unused): this
            process appends their episodes in order, so the store is the same as a local run's; a task whose
            worker dies is re-run, and the store never holds part of an episode.
        ray_address: the Ray cluster (``"auto"``, ``"HOST:6379"``, ``"ray://HOST:10001"``); None:
            ``$RAY_ADDRESS``, else a local cluster for the run.
        task_cpus, task_gpus: resources of each Ray task (fractional GPUs allowed). On Ray, ``device`` is
            passed to the tasks as given (None: each worker's best device; ``"cuda"``: the task's GPU).

    Returns:
        ``{"episodes": generated now, "total": in the store, "wall_s", "episodes_per_s",
        "sim_seconds_per_wall_s"}``.

    Raises:
        ValueError: on bad arguments, a store of another robot or run, or observations outside the spec.
    """
    from tqdm import tqdm

    from softsim.datasets import DatasetStore
    from softsim.device import resolve_backend, resolve_device

    entry = robot if isinstance(robot, RobotEntry) else get_robot(robot)
    episodes = _check_count("episodes", episodes)
    world_count = _check_count("world_count", world_count)
    if workers is not None:
        workers = _check_count("workers", workers)
    # Taichi's kernels use every core from one thread and are not launched from several threads at once
    taichi = resolve_backend() == "taichi"
    if taichi and workers is not None and workers > 1:
        raise ValueError(f"workers = {workers}: the taichi backend runs one batch at a time on every core")
    seconds = check_positive("seconds", seconds, "s")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    dt = entry.control_dt
    step_count = round(seconds / dt)
    if step_count < 1:
        raise ValueError(f"seconds = {seconds} s is shorter than one control period ({dt} s)")
    row_count = step_count + 1
    if ray:
        from softsim.scaleout import ray_module

        ray_module()  # a missing Ray is one line before anything is written
    requested_device = device
    device = resolve_device(device) if not ray else device

    out = Path(out)
    if not out.exists():
        output_dir(out.parent, what=f"store {out}: directory")
    elif not out.is_dir():
        raise ValueError(f"store {out} is an existing file, not a dataset store directory")
    if out.exists():
        store = DatasetStore.open(out)
        _check_resumable(store, entry, seed, row_count)
    else:
        store = DatasetStore.create(out, robot=entry.name, obs_spec=entry.obs_spec, act_spec=entry.act_spec)
    done = len(store)
    t = np.arange(row_count) * dt
    start_time = time.perf_counter()
    bar = tqdm(
        total=episodes,
        initial=min(done, episodes),
        unit="episode",
        disable=not progress,
        desc=f"datagen {entry.name}",
    )
    # Batches start at multiples of world_count, whatever is already stored, so that a world's batch
    # mates (and the plant seed they share) are the same in a fresh and in a resumed run.
    firsts = range((done // world_count) * world_count, episodes, world_count)
    if workers is None:
        workers = (os.cpu_count() or 1) if device == "cpu" and not taichi else 1
    workers = min(workers, max(len(firsts), 1))

    task_device = requested_device if ray else device
    job = _Batches(
        robot if isinstance(robot, RobotEntry) else entry.name, seed, episodes, world_count, row_count, task_device
    )

    def simulate(first: int):
        return _simulate_batch((job, first))

    def store_batch(batch, draws, act, obs) -> None:
        store.append_episodes(
            [
                dict(
                    obs=obs[b],
                    act=act[b],
                    t=t,
                    source="sim",
                    dt=dt,
                    parameters=draws[b][0],
                    seed=episode_seed(seed, i),
                )
                for b, i in enumerate(batch)
                if i >= done
            ]
        )
        bar.update(sum(i >= done for i in batch))

    def first_batch(first: int) -> None:
        # the first batch alone compiles (or loads from Warp's cache) the robot's kernels: say so, since
        # the bar shows nothing until a whole batch is stored
        bar.set_postfix_str(f"first batch of {world_count}: building the kernels", refresh=True)
        store_batch(*simulate(first))
        bar.set_postfix_str("", refresh=False)

    def run_local() -> None:
        if firsts:
            first_batch(firsts[0])
        if workers == 1 or len(firsts) < 2:
            for first in firsts[1:]:
                store_batch(*simulate(first))
            return
        # then `workers` batches run at a time and are stored in order, so that the store is the one a
        # single worker writes
        pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="datagen")
        pending: deque = deque()
        try:
            for first in firsts[1:]:
                pending.append(pool.submit(simulate, first))
                if len(pending) >= workers:
                    store_batch(*pending.popleft().result())
            while pending:
                store_batch(*pending.popleft().result())
        finally:  # on an error or an interruption, drop the batches not yet started
            pool.shutdown(wait=True, cancel_futures=True)

    def run_on_ray() -> None:
        from softsim import scaleout

        with scaleout.cluster(ray_address):  # the tasks simulate, this process appends, in order
            jobs = [(job, first) for first in firsts]
            for result in scaleout.ordered_map(_simulate_batch, jobs, num_cpus=task_cpus, num_gpus=task_gpus):
                store_batch(*result)

    with bar:  # the bar ends its line on an error or an interruption too
        run_on_ray() if ray else run_local()
    wall = time.perf_counter() - start_time
    made = max(episodes - done, 0)
    stats = {
        "episodes": made,
        "total": len(store),
        "wall_s": wall,
        "episodes_per_s": made / wall if wall > 0 else math.inf,
        "sim_seconds_per_wall_s": made * step_count * dt / wall if wall > 0 else math.inf,
    }
    if progress:
        print(
            f"{made} episodes generated ({stats['total']} in {out}) in {wall:.2f} s: "
            f"{stats['episodes_per_s']:.2f} episodes/s, {stats['sim_seconds_per_wall_s']:.1f} simulated s per wall s"
        )
    return stats


@dataclass(frozen=True)
class _Batches:
    """What every batch of one :func:`generate` run shares (sent to each Ray task)."""

    robot: str | RobotEntry  # a registered name (a worker looks it up) or the entry itself
    seed: int
    episodes: int
    world_count: int
    row_count: int
    device: str


def _simulate_batch(job_first: tuple[_Batches, int]):
    """One batch of episodes from episode ``first`` on: ``(indices, draws, act, obs)``; a module-level
    function, so that a Ray worker can run it."""
    job, first = job_first
    entry = job.robot if isinstance(job.robot, RobotEntry) else get_robot(job.robot)
    batch = list(range(first, min(first + job.world_count, job.episodes)))
    draws = [draw_episode(entry, job.seed, i, job.row_count) for i in batch]
    params = {name: np.array([d[0][name] for d in draws]) for name in sorted(entry.parameter_ranges)}
    act = np.stack([d[1] for d in draws])  # (B, T, act_dim)
    plant_seed = int(np.random.SeedSequence([job.seed, first, 1]).generate_state(1)[0])
    plant = entry.make_plant(len(batch), params, plant_seed, job.device)
    obs = np.empty((len(batch), job.row_count, entry.obs_spec.dim))
    obs[:, 0] = _plant_obs(plant.reset(), len(batch), entry, "reset")
    for k in range(job.row_count - 1):
        obs[:, k + 1] = _plant_obs(plant.step(act[:, k]), len(batch), entry, "step")
    plant.step(act[:, job.row_count - 1])  # the last stored action is applied too; its outcome is not stored
    return batch, draws, act, obs


def _plant_obs(obs, batch: int, entry: RobotEntry, what: str) -> np.ndarray:
    obs = np.asarray(obs, dtype=np.float64)
    if obs.shape != (batch, entry.obs_spec.dim):
        raise ValueError(
            f"robot {entry.name!r}: plant.{what}() returned shape {obs.shape}, expected ({batch}, {entry.obs_spec.dim})"
        )
    return entry.obs_spec.check(obs, f"robot {entry.name!r} plant.{what}() observation")


def _check_resumable(store, entry: RobotEntry, seed: int, row_count: int) -> None:
    if (store.robot, store.obs_spec, store.act_spec) != (entry.name, entry.obs_spec, entry.act_spec):
        raise ValueError(
            f"{store.path} holds robot {store.robot!r} with other specs; cannot continue it with robot {entry.name!r}"
        )
    for i in range(len(store)):
        m = store.metadata(i)
        if m["seed"] != episode_seed(seed, i) or m["length"] != row_count or m["source"] != "sim":
            raise ValueError(
                f"{store.path} episode {i} was not written by this run (seed {seed}, "
                f"{row_count} rows); use another --out or the original arguments"
            )


def add_cli(sub) -> None:
    """Register ``softsim datagen ROBOT --episodes N --seconds T --out PATH``."""
    p = sub.add_parser(
        "datagen",
        help="generate randomised simulated episodes into a dataset store",
        description="Roll out randomised episodes of ROBOT and append them to the dataset store at --out; an "
        "existing store of the same run is resumed.",
    )
    p.add_argument("robot", help="robot name (known: " + ", ".join(sorted(set(_ROBOT_MODULES) | set(_REGISTRY))) + ")")
    p.add_argument("--episodes", type=int, required=True, help="total episodes the store should hold")
    p.add_argument("--seconds", type=float, required=True, help="simulated seconds per episode")
    p.add_argument("--out", required=True, help="dataset store directory (resumed if it exists)")
    p.add_argument(
        "--device",
        default=None,
        help="Warp device: cpu, cuda, cuda:N (default: $SOFTSIM_DEVICE, else cuda:0 if present, else cpu)",
    )
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    p.add_argument("--world-count", type=int, default=64, help="episodes simulated together (default 64)")
    p.add_argument(
        "--workers", type=int, default=None, help="batches simulated at once (default: CPU cores on cpu, 1 on CUDA)"
    )
    p.add_argument(
        "--backend",
        choices=["warp", "taichi"],
        default=None,
        help="kernel backend (default: $SOFTSIM_BACKEND, else warp)",
    )
    p.add_argument(
        "--params",
        default=None,
        help="simulate around parameters fitted to recorded data (the JSON of softsim calibrate; arm, fish, cockroach)",
    )
    add_ray_option(p, "simulate the batches")
    p.add_argument("--task-cpus", type=float, default=1.0, help="CPUs per Ray task (default 1)")
    p.add_argument("--task-gpus", type=float, default=0.0, help="GPUs per Ray task, fractions allowed (default 0)")
    p.set_defaults(func=_run_cli)


def _run_cli(args) -> int:
    args.on_interrupt = lambda: _kept(Path(args.out))
    if args.backend is not None:  # through the environment, so that Ray's worker processes see it too
        from softsim.device import BACKEND_ENV_VAR

        os.environ[BACKEND_ENV_VAR] = args.backend
    robot = args.robot
    if args.params is not None:
        robot = _calibrated_entry(args.robot, Path(args.params))
    generate(
        robot,
        episodes=args.episodes,
        seconds=args.seconds,
        out=args.out,
        device=args.device,
        seed=args.seed,
        world_count=args.world_count,
        workers=args.workers,
        ray=args.ray is not None,
        ray_address=args.ray or None,
        task_cpus=args.task_cpus,
        task_gpus=args.task_gpus,
    )
    return 0


def _calibrated_entry(name: str, path: Path) -> RobotEntry:
    """The robot's entry around the parameters in ``path`` (a ``softsim calibrate`` report)."""
    entry = get_robot(name)
    if entry.calibrated is None:
        from softsim.calibrate import CALIBRATABLE

        raise ValueError(f"--params: the {name} has no calibration (softsim calibrate fits {', '.join(CALIBRATABLE)})")
    if not path.is_file():
        raise FileNotFoundError(f"--params {path}: no such file")
    try:
        report = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"--params {path}: not JSON ({err})") from None
    if report.get("robot", name) != name:
        raise ValueError(f"--params {path} holds parameters of the {report['robot']!r}, not the {name!r}")
    return entry.calibrated(report.get("parameters", report))


def _kept(out: Path) -> str:
    """What an interrupted ``softsim datagen`` leaves: the episodes committed so far (appends are atomic)."""
    from softsim.datasets import DatasetError, DatasetStore

    if not out.exists():
        return "nothing written"
    try:
        count = len(DatasetStore.open(out, mode="r"))
    except DatasetError:
        return f"{out} is not a readable store"
    return f"{count} episodes kept in {out} (rerun to resume)"
