"""What the three tasks share: one batched plant behind a Gymnasium ``VectorEnv`` or a one-world ``Env``.

A :class:`Task` owns one plant of ``world_count`` worlds, built with the robot's own plant class, and the
episode variables of a task (a target, waypoints, a corridor). The plants reset every world at once; an
environment must restart only the worlds whose episode ended. A task therefore records the plant's state
right after the plant's first reset (the start state, the same for every episode: the episode's
randomness is in the task's variables) and restarts chosen worlds by copying their rows of every state
array back from that record. It reaches the plant through its public state arrays (and, for the arm, the
plant's last tip: see :mod:`softsim.envs.arm`) and launches no kernel of its own.

Seeds follow :class:`gymnasium.vector.SyncVectorEnv`: ``reset(seed=s)`` seeds world ``i`` with ``s + i``
(a list gives one seed per world), and every world draws its episodes from its own generator,
``gymnasium.utils.seeding.np_random(seed_i)``. A one-world :class:`SoftsimEnv` reset with ``seed=s``
therefore runs the episodes of world 0 of a :class:`SoftsimVectorEnv` reset with ``seed=s``, and the
vector env runs the same episodes as ``SyncVectorEnv`` over single envs reset with the same seed.

Autoreset: :class:`SoftsimVectorEnv` uses Gymnasium's ``AutoresetMode.NEXT_STEP``, declared in
``metadata["autoreset_mode"]``. A world whose step returned ``terminated`` or ``truncated`` is restarted
by the next ``step``: its action there is ignored (it must still lie in the action space), and that step
returns its first observation of the new episode, reward 0 and both flags false.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from softsim.device import resolve_device, warp
from softsim.params import check_positive
from softsim.spec import Spec
from softsim.tensors import host, is_tensor, namespace, torch_like, view

RENDER_MODES = ("rgb_array", "rerun")
"""Render modes of every env: a matplotlib top view of world 0 as an (H, W, 3) uint8 array, or a rerun
recording of world 0 written while the env runs (see :class:`SoftsimVectorEnv`)."""

ARRAY_BACKENDS = ("numpy", "torch")
"""Array types a :class:`SoftsimVectorEnv` returns (``array_backend``)."""

FRAME_SIZE = (320, 320)
"""Height and width [pixels] of an ``rgb_array`` frame."""


def join_specs(robot: Spec, task: Spec) -> Spec:
    """One spec of the robot's components followed by the task's."""
    return Spec(
        names=robot.names + task.names,
        units=robot.units + task.units,
        low=robot.low + task.low,
        high=robot.high + task.high,
    )


def box(spec: Spec) -> spaces.Box:
    """The float64 Box of a spec: its bounds, infinite where the spec's are."""
    return spaces.Box(low=spec.low_array, high=spec.high_array, dtype=np.float64)


def check_actions(spec: Spec, actions, world_count: int | None, *, keep_tensor: bool = False):
    """Check actions against the action space; nothing is clipped.

    Args:
        spec: the action spec (its bounds are the action space's).
        actions: one action per world, shape (world_count, dim); with ``world_count`` None, one action of
            shape (dim,). A torch tensor is copied to the host, unless ``keep_tensor``.
        world_count: number of worlds, or None for a single env.
        keep_tensor: check a torch tensor where it lives and return a float64 tensor there (on CUDA only
            the verdict is read back).

    Returns:
        The actions as a new float64 array (or tensor).

    Raises:
        ValueError: a wrong shape, a component that is NaN or infinite, or one outside the space's bounds;
            the message names the world, the component, its value and the bound.
    """
    tensor = is_tensor(actions)
    if tensor and not keep_tensor:
        actions, tensor = actions.detach().cpu().numpy(), False
    xp = namespace(actions)
    a = actions.detach().to(xp.float64, copy=True) if tensor else np.array(actions, dtype=np.float64, copy=True)
    want = (spec.dim,) if world_count is None else (world_count, spec.dim)
    if tuple(a.shape) != want:
        raise ValueError(f"actions must have shape {want} ({', '.join(spec.names)}), got {tuple(a.shape)}")
    rows = a.reshape(-1, spec.dim)
    low, high = spec.low_array, spec.high_array
    if tensor:
        bad = ~xp.isfinite(rows)
        for col in range(spec.dim):  # scalar bounds: nothing uploaded
            bad[:, col] |= (rows[:, col] < spec.low[col]) | (rows[:, col] > spec.high[col])
        if not bool(bad.any()):
            return a
        row, col = (int(i) for i in xp.nonzero(bad)[0])
    else:
        bad = ~np.isfinite(rows) | (rows < low) | (rows > high)
        if not bad.any():
            return a
        row, col = (int(i) for i in np.argwhere(bad)[0])
    value, unit = float(rows[row, col]), spec.units[col]
    where = "" if world_count is None else f"world {row}: "
    if not math.isfinite(value):
        why = "is not finite"
    elif value < low[col]:
        why = f"is below the action space's lower bound {spec.low[col]!r} {unit}"
    else:
        why = f"is above the action space's upper bound {spec.high[col]!r} {unit}"
    raise ValueError(f"{where}action {spec.names[col]} = {value!r} {unit} {why} (actions are never clipped)")


def world_seeds(seed, world_count: int) -> list[int | None]:
    """Per-world seeds of ``reset(seed=...)``, as :class:`gymnasium.vector.SyncVectorEnv` forms them.

    Args:
        seed: None (fresh entropy for every world), an int ``s`` (world ``i`` gets ``s + i``) or a sequence
            of ``world_count`` ints or Nones.

    Raises:
        ValueError: a negative seed, a non-integer or a sequence of the wrong length.
    """
    if seed is None:
        return [None] * world_count
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        seeds = [int(seed) + i for i in range(world_count)]
    elif isinstance(seed, Sequence) and not isinstance(seed, str | bytes):
        if len(seed) != world_count:
            raise ValueError(f"seed must be an int or a sequence of {world_count} seeds, got {len(seed)}")
        seeds = list(seed)
    else:
        raise ValueError(f"seed must be None, an int or a sequence of {world_count} ints, got {seed!r}")
    for i, s in enumerate(seeds):
        if s is None:
            continue
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
            raise ValueError(f"seed of world {i} must be None or an integer >= 0, got {s!r}")
    return [None if s is None else int(s) for s in seeds]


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


class _Renderer:
    """Top-view frames (``rgb_array``) or a rerun recording (``rerun``) of world 0 of a task."""

    def __init__(self, task: Task, mode: str | None, rerun_path):
        if mode is not None and mode not in RENDER_MODES:
            raise ValueError(f"render_mode = {mode!r}; choose one of {RENDER_MODES} or None")
        if rerun_path is not None and mode != "rerun":
            raise ValueError("rerun_path is used only with render_mode='rerun'")
        self.task = task
        self.mode = mode
        self.path = Path(rerun_path) if rerun_path is not None else Path(f"{task.name}.rrd")
        self._figure = None
        self._recorder = None
        self._frame = 0

    def rgb(self) -> np.ndarray:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if self._figure is None:
            height, width = FRAME_SIZE
            dpi = 80
            self._figure = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
            FigureCanvasAgg(self._figure)
            self._axes = self._figure.add_axes((0.16, 0.12, 0.8, 0.76))
        self._axes.clear()
        self.task.draw_top(self._axes)
        self._figure.canvas.draw()
        return np.array(self._figure.canvas.buffer_rgba(), dtype=np.uint8)[..., :3]

    def log(self) -> None:
        """Log world 0's current frame (rerun mode only; the recording opens on the first frame)."""
        if self.mode != "rerun":
            return
        if self._recorder is None:
            self._recorder = self.task.make_recorder(self.path)
        self.task.log_frame(self._recorder, self._frame, self._frame * self.task.control_dt)
        self._frame += 1

    def close(self) -> None:
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None
        self._figure = None


def metadata(control_dt: float, *, vector: bool) -> dict[str, Any]:
    """Gymnasium metadata of an env stepping at ``control_dt`` [s]."""
    data: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 1.0 / control_dt}
    if vector:
        data["autoreset_mode"] = AutoresetMode.NEXT_STEP
    return data


def _check_options(options) -> None:
    if options is None:
        return
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
    if options:
        raise ValueError(
            f"unknown reset option(s) {sorted(options)}: softsim envs take none (they autoreset in NEXT_STEP "
            "mode, so there is no reset_mask)"
        )


class SoftsimVectorEnv(VectorEnv):
    """A Gymnasium vector env over the world axis of one batched plant (``num_envs`` = world count).

    Observations have shape (num_envs, obs_dim), actions (num_envs, act_dim), both float64; rewards,
    terminations and truncations shape (num_envs,). ``infos`` holds the task's per-world arrays, each with
    its ``_name`` mask (false for worlds restarted in that step). Autoreset is ``NEXT_STEP`` (see the
    module docstring); seeding follows ``SyncVectorEnv``.

    Subclasses name their task (``task_class``) and ``metadata``.

    Args:
        num_envs: number of worlds.
        device: Warp device of the plant (see :func:`softsim.device.resolve_device`).
        render_mode: None, ``"rgb_array"`` (``render()`` returns a top view of world 0 as an (H, W, 3)
            uint8 array) or ``"rerun"`` (every reset and step logs world 0 to a rerun recording;
            ``render()`` returns None; needs ``softsim[viz]``).
        array_backend: ``"numpy"`` (default) or ``"torch"``: observations, rewards, flags and infos as
            torch tensors on the plant's device (``cpu`` or ``cuda:N``), and actions taken as tensors there
            (numpy actions are uploaded). The plant steps from and observes into its device arrays in
            place (its ``step_torch``), so on CUDA no per-world data passes through the host in a step; the
            host reads back the action check's verdict, whether any world ended, and then the indices of
            the worlds that restart, whose episode draws it uploads. Rendering reads world 0.
        rerun_path: the recording's file (``"<task name>.rrd"`` in the working directory by default).
        **task_options: the task's keyword options (see the task class).

    Raises:
        ValueError: on a bad option, render mode or array backend.
    """

    task_class: ClassVar[type[Task]]

    def __init__(
        self,
        num_envs: int = 1,
        *,
        device: str | None = None,
        render_mode: str | None = None,
        array_backend: str = "numpy",
        rerun_path: str | Path | None = None,
        **task_options,
    ):
        self.task = self.task_class(num_envs, device=device, array_backend=array_backend, **task_options)
        self.task.keep_trail = render_mode is not None
        self.num_envs = self.task.world_count
        self.single_observation_space = box(self.task.obs_spec)
        self.single_action_space = box(self.task.act_spec)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self._renderer = _Renderer(self.task, render_mode, rerun_path)
        self._rngs: list[np.random.Generator] | None = None
        self._autoreset = self.task.zeros(self.num_envs, dtype="bool")

    @property
    def obs_spec(self) -> Spec:
        """Names, units and bounds of one world's observation (the layout of the observation space)."""
        return self.task.obs_spec

    @property
    def act_spec(self) -> Spec:
        """Names, units and bounds of one world's action."""
        return self.task.act_spec

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        """Start a new episode in every world.

        Args:
            seed: None, an int (world ``i`` is seeded ``seed + i``) or one seed (int or None) per world.
                Without a seed, every world continues its own generator (fresh entropy on the first reset).
            options: must be None or empty.

        Returns:
            (observations (num_envs, obs_dim), {}).

        Raises:
            ValueError: on a bad seed or an option.
        """
        _check_options(options)
        seeds = world_seeds(seed, self.num_envs)
        if isinstance(seed, int | np.integer):
            super().reset(seed=int(seed))
        reseed = seed is not None or self._rngs is None
        if reseed:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self.task.start(np.arange(self.num_envs), self._rngs, reseed=reseed)
        self._autoreset[:] = False
        self._renderer.log()
        return self.task.observation(), {}

    def step(self, actions):
        """Step every world for one control period; restart the worlds that ended in the previous step.

        Args:
            actions: shape (num_envs, act_dim), inside the action space (a restarted world's action is
                checked too, then ignored).

        Returns:
            (observations, rewards, terminations, truncations, infos).

        Raises:
            ValueError: an action of the wrong shape, not finite or outside the action space.
            RuntimeError: ``step`` before the first ``reset``.
        """
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        task = self.task
        torch_mode = task.xp is not np
        if torch_mode and not is_tensor(actions):
            actions = task.asarray(actions)
        acts = check_actions(task.act_spec, actions, self.num_envs, keep_tensor=torch_mode)
        ended = bool(self._autoreset.any())
        restart = np.flatnonzero(host(self._autoreset)) if ended else np.zeros(0, dtype=np.int64)
        if restart.size:
            # NEXT_STEP: these worlds start their next episode in this step. The batch steps every world,
            # so they step from their start state with the rest action, and are then put back at the start.
            task.start(restart, [self._rngs[i] for i in restart])
            acts[task.index(restart)] = task.rest_action
        reward, terminated, truncated, info = task.advance(acts)
        infos: dict[str, Any] = {}
        if restart.size:
            rows = task.index(restart)
            task.rewind(rows)
            reward[rows] = 0.0
            terminated[rows] = False
            truncated[rows] = False
        kept = ~self._autoreset
        for name, values in info.items():
            values = task._copy(values)
            if restart.size:
                values[rows] = 0  # the discarded step's values; masked out below
            infos[name] = values
            infos[f"_{name}"] = task._copy(kept)
        self._autoreset = terminated | truncated
        self._renderer.log()
        return task.observation(), reward, terminated, truncated, infos

    def render(self) -> np.ndarray | None:
        """A top view of world 0, (H, W, 3) uint8, in ``rgb_array`` mode; None otherwise.

        One frame of world 0, not one per world: Gymnasium's vector wrappers that expect a frame per
        world (``HumanRendering``, ``RecordVideo``) do not apply.
        """
        if self.render_mode == "rgb_array":
            return self._renderer.rgb()
        return None

    def close_extras(self, **kwargs) -> None:
        """Close the rerun recording and drop the figure."""
        self._renderer.close()


class SoftsimEnv(gymnasium.Env):
    """A one-world Gymnasium env of a task (no autoreset; observations and actions are numpy float64).

    World 0 of a :class:`SoftsimVectorEnv` of the same task reset with the same seed runs the same
    episodes. Stepping after an episode ended continues it (the API leaves that undefined; call
    ``reset``).

    Subclasses name their task (``task_class``) and ``metadata``.

    Args:
        device: Warp device of the plant.
        render_mode: None, ``"rgb_array"`` or ``"rerun"`` (see :class:`SoftsimVectorEnv`).
        rerun_path: the recording's file (``"<task name>.rrd"`` in the working directory by default).
        **task_options: the task's keyword options (see the task class).

    Raises:
        ValueError: on a bad option or render mode.
    """

    task_class: ClassVar[type[Task]]

    def __init__(
        self,
        *,
        device: str | None = None,
        render_mode: str | None = None,
        rerun_path: str | Path | None = None,
        **task_options,
    ):
        self.task = self.task_class(1, device=device, **task_options)
        self.observation_space = box(self.task.obs_spec)
        self.action_space = box(self.task.act_spec)
        self.render_mode = render_mode
        self._renderer = _Renderer(self.task, render_mode, rerun_path)
        self._started = False

    @property
    def obs_spec(self) -> Spec:
        """Names, units and bounds of the observation (the layout of the observation space)."""
        return self.task.obs_spec

    @property
    def act_spec(self) -> Spec:
        """Names, units and bounds of the action."""
        return self.task.act_spec

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a new episode.

        Args:
            seed: seeds the env's generator ``np_random``, from which the episodes are drawn; without it
                the generator continues (fresh entropy on the first reset).
            options: must be None or empty.

        Returns:
            (observation (obs_dim,), {}).

        Raises:
            ValueError: on a bad seed or an option.
        """
        _check_options(options)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0):
            raise ValueError(f"seed must be None or an integer >= 0, got {seed!r}")
        super().reset(seed=None if seed is None else int(seed))
        reseed = seed is not None or not self._started
        self.task.start(np.zeros(1, dtype=np.int64), [self.np_random], reseed=reseed)
        self._started = True
        self._renderer.log()
        return self.task.observation()[0], {}

    def step(self, action):
        """Step for one control period.

        Args:
            action: shape (act_dim,), inside the action space.

        Returns:
            (observation, reward, terminated, truncated, info), reward a float, the flags bools and info
            the task's values as floats.

        Raises:
            ValueError: an action of the wrong shape, not finite or outside the action space.
            RuntimeError: ``step`` before the first ``reset``.
        """
        if not self._started:
            raise RuntimeError("call reset() before step()")
        act = check_actions(self.task.act_spec, action, None)
        reward, terminated, truncated, info = self.task.advance(act[None, :])
        self._renderer.log()
        return (
            self.task.observation()[0],
            float(reward[0]),
            bool(terminated[0]),
            bool(truncated[0]),
            {name: float(values[0]) for name, values in info.items()},
        )

    def render(self) -> np.ndarray | None:
        """A top view, (H, W, 3) uint8, in ``rgb_array`` mode; None otherwise."""
        if self.render_mode == "rgb_array":
            return self._renderer.rgb()
        return None

    def close(self) -> None:
        """Close the rerun recording and drop the figure (safe to call twice)."""
        self._renderer.close()
