"""One task on a batch of worlds of one robot: the plant, the episode draws, the score of each step.

A :class:`Task` owns one plant of ``world_count`` worlds, built with the robot's own plant class, and the
episode variables of a task (a target, waypoints, a corridor). The plants reset every world at once; an
environment must restart only the worlds whose episode ended. A task therefore records the plant's state
right after the plant's first reset (the start state, the same for every episode: the episode's
randomness is in the task's variables) and restarts chosen worlds by copying their rows of every state
array back from that record. It reaches the plant through its public state arrays (and, for the arm, the
plant's last tip: see :mod:`softsim.envs.arm`) and launches no kernel of its own.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from softsim.device import resolve_device, warp
from softsim.params import check_positive
from softsim.spec import Spec
from softsim.tensors import host, is_tensor, torch_like, view

ARRAY_BACKENDS = ("numpy", "torch")
"""Array types a :class:`SoftsimVectorEnv` returns (``array_backend``)."""


def join_specs(robot: Spec, task: Spec) -> Spec:
    """One spec of the robot's components followed by the task's."""
    return Spec(
        names=robot.names + task.names,
        units=robot.units + task.units,
        low=robot.low + task.low,
        high=robot.high + task.high,
    )


def write_rows(arr, rows, values) -> None:
    """Write ``values`` into rows ``rows`` of the leading (world) axis of a Warp array.

    Host ``rows`` and ``values`` go through the host view Warp shares on the CPU and make a round trip
    through the host on CUDA. With torch ``rows`` (on the array's device) the rows are written there in
    place: torch ``values`` as they are, host ``values`` uploaded first (uint32 ones as the int32 of the
    same bits, as :func:`softsim.tensors.view` shows such an array).
    """
    if is_tensor(rows) or is_tensor(values):
        target = view(arr)
        if not is_tensor(values):
            values = np.asarray(values)
            values = torch_like(values.view(np.int32) if values.dtype == np.uint32 else values, target)
        target[rows] = values
        return
    host_view = arr.numpy()
    host_view[rows] = values
    if not arr.device.is_cpu:
        arr.assign(host_view)


def _state_arrays(state) -> dict[str, Any]:
    """The Warp arrays of a plant state (fields that a template does not use are None and skipped)."""
    wp = warp()
    return {name: value for name, value in vars(state).items() if isinstance(value, wp.array)}


class Task(ABC):
    """One task on a batch of worlds of one robot: the plant, the episode draws, the score of each step.

    Subclasses build the plant (:meth:`_build_plant`), define the task's observation components
    (``task_spec``, set before ``Task.__init__`` runs) and implement the hooks below. The environments
    call :meth:`start`, :meth:`rewind`, :meth:`advance` and :meth:`observation` only.

    The task's per-world arrays live in :attr:`xp`'s arrays: numpy on the host, or, with ``array_backend =
    "torch"``, torch tensors on the plant's device, where the plant's ``step_torch`` takes the actions and
    gives the observations. Subclasses allocate them with :meth:`zeros` and :meth:`asarray` and compute
    with ``self.xp``, so one implementation serves both; world indices reach the hooks as an index of the
    same kind.

    Args:
        world_count: number of worlds.
        device: Warp device (see :func:`softsim.device.resolve_device`).
        time_limit: episode length [s]; an episode is truncated after ``round(time_limit / control_dt)``
            steps (at least one).
        array_backend: ``"numpy"`` or ``"torch"`` (see above).

    Raises:
        ValueError: on a bad world count, time limit or array backend.
    """

    name: ClassVar[str]
    """Short task name, used for the default rerun file and app id (e.g. ``"arm-reach"``)."""
    task_spec: Spec
    """The task's components appended to the robot's observation."""

    def __init__(self, world_count: int, *, device: str | None, time_limit: float, array_backend: str = "numpy"):
        if isinstance(world_count, bool) or not isinstance(world_count, int | np.integer) or world_count < 1:
            raise ValueError(f"num_envs = {world_count!r} must be an integer >= 1")
        if array_backend not in ARRAY_BACKENDS:
            raise ValueError(f"array_backend = {array_backend!r}; choose one of {ARRAY_BACKENDS}")
        self.world_count = int(world_count)
        self.device = resolve_device(device)
        self.time_limit = check_positive("time_limit", time_limit, "s")
        self.array_backend = array_backend
        if array_backend == "torch":
            import torch

            self.xp = torch
            """The namespace of the task's arrays: ``numpy`` or ``torch``."""
            self._torch_device = torch.device(self.device)
        else:
            self.xp = np
        self.keep_trail = True
        """Record world 0's path for rendering (one host read of world 0 per step)."""
        self.plant = self._build_plant()
        self.control_dt = float(self.plant.dt)
        """Control period [s]: one env step."""
        self.step_limit = max(1, round(self.time_limit / self.control_dt))
        """Steps after which an episode is truncated."""
        self.robot_spec: Spec = self.plant.obs_spec
        self.act_spec: Spec = self.plant.act_spec
        self.obs_spec = join_specs(self.robot_spec, self.task_spec)
        """Spec of the env's observation: the robot's components, then the task's."""
        self.rest_action = self.asarray(np.clip(0.0, self.act_spec.low_array, self.act_spec.high_array))
        """The action a world gets in the step that restarts it (its result is discarded): 0 clipped into
        the action space."""
        self.elapsed = self.zeros(self.world_count, dtype="int64")
        """Steps since each world's episode started."""
        self.trail: list[np.ndarray] = []
        """Horizontal positions (x, y) [m] of world 0 since its episode started (for rendering)."""
        self._record_start()

    # ------------------------------------------------------------------------------------------ arrays

    def asarray(self, values, dtype: str = "float64"):
        """Host ``values`` as an array of the task's kind (a tensor on the plant's device for torch)."""
        if self.xp is np:
            return np.array(values, dtype=dtype, copy=True)
        return self.xp.as_tensor(np.asarray(values), dtype=getattr(self.xp, dtype), device=self._torch_device)

    def zeros(self, *shape: int, dtype: str = "float64"):
        """Zeros of the task's kind, shape ``shape``."""
        if self.xp is np:
            return np.zeros(shape, dtype=dtype)
        return self.xp.zeros(shape, dtype=getattr(self.xp, dtype), device=self._torch_device)

    def index(self, worlds):
        """World indices of the task's kind."""
        return self.asarray(host(worlds), dtype="int64")

    def as_float(self, values):
        """``values`` (e.g. flags) as float64 values of the task's kind."""
        return values.to(self.xp.float64) if is_tensor(values) else values.astype(np.float64)

    def _copy(self, values):
        return values.clone() if is_tensor(values) else values.copy()

    # ------------------------------------------------------------------------------------------ hooks

    @abstractmethod
    def _build_plant(self):
        """Return the robot's plant of ``world_count`` worlds on ``device``."""

    @abstractmethod
    def _plant_state(self):
        """Return the plant's current state object (whose Warp arrays hold every world's state)."""

    @abstractmethod
    def _draw(self, worlds: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Draw the episode variables of ``worlds`` (indices), world ``worlds[j]`` from ``rngs[j]``."""

    @abstractmethod
    def _begin(self, worlds: np.ndarray) -> None:
        """Set the per-episode bookkeeping of ``worlds`` from their first observation and variables."""

    @abstractmethod
    def _task_obs(self) -> np.ndarray:
        """The task's observation components of every world, shape (world_count, task_spec.dim)."""

    @abstractmethod
    def _score(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Score the step just taken: (reward (world_count,), terminated (world_count,), info arrays)."""

    def _reseed(self, worlds: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """On a seeded reset, draw what a seed fixes beyond the episode (the cockroach's animals).

        The default draws nothing. An override that rebuilds the plant must call :meth:`_record_start`.
        """
        return None

    def _after_restore(self, worlds: np.ndarray) -> None:
        """Bring what the plant keeps outside its state in line with the restored ``worlds`` (default: nothing)."""
        return None

    @abstractmethod
    def draw_top(self, ax) -> None:
        """Draw a top view of world 0 on a matplotlib axes."""

    @abstractmethod
    def make_recorder(self, path: Path):
        """Open a rerun recording at ``path`` for :meth:`log_frame`."""

    @abstractmethod
    def log_frame(self, recorder, frame: int, time: float) -> None:
        """Log world 0 at sequence index ``frame`` and time ``time`` [s] (since the env's first reset)."""

    # ---------------------------------------------------------------------------------------- engine

    def _record_start(self) -> None:
        """Reset the plant and record its state and observation as every world's start."""
        obs = self.asarray(self.plant.reset())
        self._start_obs = obs
        if self.xp is np:
            self._start = {
                name: np.array(a.numpy(), copy=True) for name, a in _state_arrays(self._plant_state()).items()
            }
        else:
            self._start = {name: view(a).clone() for name, a in _state_arrays(self._plant_state()).items()}
        self.robot_obs = self._copy(obs)
        """The robot's latest observation of every world, shape (world_count, robot_spec.dim)."""
        self.trail = [host(obs[0, :2]).copy()]

    def start(self, worlds, rngs: Sequence[np.random.Generator], *, reseed: bool = False) -> None:
        """Start new episodes in ``worlds``: draw their variables from ``rngs`` and restore their start state.

        Args:
            worlds: world indices (host integers).
            rngs: one generator per entry of ``worlds``.
            reseed: also draw what a seed fixes beyond the episode (:meth:`_reseed`); only on seeded resets.
        """
        worlds = self.index(worlds)
        if reseed:
            self._reseed(worlds, rngs)
        self._draw(worlds, rngs)
        self.rewind(worlds)

    def rewind(self, worlds) -> None:
        """Put ``worlds`` back at the start of their current episode (same variables, start state)."""
        worlds = self.index(worlds)
        for name, arr in _state_arrays(self._plant_state()).items():
            write_rows(arr, worlds, self._start[name][worlds])
        self._after_restore(worlds)
        self.robot_obs[worlds] = self._start_obs[worlds]
        self.elapsed[worlds] = 0
        self._begin(worlds)
        if self.keep_trail and bool((worlds == 0).any()):
            self.trail = [host(self.robot_obs[0, :2]).copy()]

    def advance(self, actions):
        """Step every world with checked ``actions`` (world_count, act_dim) for one control period.

        Returns:
            (reward, terminated, truncated, info), each reward and flag of shape (world_count,); info maps
            names to arrays of shape (world_count,); all of the task's kind.
        """
        if self.xp is np:
            self.robot_obs = np.array(self.plant.step(actions), dtype=np.float64)
        else:
            self.robot_obs = self.plant.step_torch(actions)
        self.elapsed += 1
        reward, terminated, info = self._score(actions)
        truncated = self.elapsed >= self.step_limit
        if self.keep_trail:
            self.trail.append(host(self.robot_obs[0, :2]).copy())
        return reward, terminated, truncated, info

    def observation(self):
        """The env's observation of every world, shape (world_count, obs_spec.dim), a new float64 array."""
        return self.xp.concatenate([self.robot_obs, self._task_obs()], axis=1)
