"""What the three tasks share: one batched plant behind a Gymnasium ``VectorEnv`` or a one-world ``Env``.

The task, its plant and its restarts: :mod:`softsim.envs.task`.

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
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from softsim.envs.task import Task
from softsim.spec import Spec
from softsim.tensors import host, is_tensor, namespace

RENDER_MODES = ("rgb_array", "rerun")
"""Render modes of every env: a matplotlib top view of world 0 as an (H, W, 3) uint8 array, or a rerun
recording of world 0 written while the env runs (see :class:`SoftsimVectorEnv`)."""

FRAME_SIZE = (320, 320)
"""Height and width [pixels] of an ``rgb_array`` frame."""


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
