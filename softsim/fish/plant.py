"""The batched fish plant: what a controller acts on (``reset`` / ``step`` with numpy in and out)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from softsim.fish.config import FishConfig
from softsim.fish.model import Model
from softsim.fish.observe import ACT_SPEC, OBS_SPEC, observe, observe_torch, sample_imu_noise
from softsim.fish.solver import DEFAULT_DT, Solver
from softsim.params import check_positive

DEFAULT_CONTROL_DT = 0.1
"""Control period [s]: the host sends the gait (A, f, b) at 10 Hz over the radio (bridges.md section 2)."""


class FishPlant:
    """``world_count`` simulated fish advanced together, one gait input per world per control period.

    Each :meth:`step` checks the action against :data:`ACT_SPEC`, holds it for ``control_dt`` and advances
    the solver by ``substeps`` fixed steps of ``solver_dt = control_dt / substeps`` in one kernel launch.

    Seeds: world ``i`` draws its IMU noise from ``numpy.random.default_rng(world_seeds[i])``. An integer
    ``seed`` gives ``world_seeds[i] = (seed, i)``; a sequence of ``world_count`` seeds is used as given, so
    world ``i`` of a batch equals a single-world plant built with ``seed=[world_seeds[i]]`` and the same
    parameters. The physics itself is deterministic.

    Example:
        >>> plant = FishPlant(FishConfig(), world_count=16, device="cpu", seed=0,
        ...                   head_drag_coefficient=np.linspace(1.2, 1.5, 16))
        >>> obs = plant.reset()
        >>> obs = plant.step(np.tile([0.5, 2.0, 0.0], (16, 1)))
    """

    obs_spec = OBS_SPEC
    act_spec = ACT_SPEC

    def __init__(
        self,
        config: FishConfig | None = None,
        *,
        world_count: int = 1,
        device: str | None = None,
        seed: int | Sequence = 0,
        control_dt: float = DEFAULT_CONTROL_DT,
        substeps: int | None = None,
        backend: str | None = None,
        **per_world_overrides,
    ):
        """Build the model and solver.

        Args:
            config: fish parameters (``FishConfig()`` if None).
            world_count: number of worlds.
            device: Warp device name (None: :func:`softsim.device.resolve_device`).
            seed: int, or one seed per world (see the class docstring).
            control_dt: control period [s].
            substeps: solver steps per control period; default ``ceil(control_dt / DEFAULT_DT)``.
            backend: kernel backend of the solver, ``"warp"`` or ``"taichi"`` (default: see
                :func:`softsim.device.resolve_backend`); the observation is the same function of the state
                on both.
            **per_world_overrides: per-world parameters for :meth:`Model.from_config` (name -> scalar or
                array of shape (world_count,)).

        Raises:
            ValueError: bad control_dt, substeps, seeds or parameters; a solver step above the stability
                bound (the message gives the bound); a backend the solver refuses (:class:`Solver`).
            ImportError: ``backend="taichi"`` without Taichi installed.
        """
        self.config = FishConfig() if config is None else config
        self.control_dt = check_positive("control_dt", control_dt, "s")
        if substeps is None:
            substeps = max(1, math.ceil(self.control_dt / DEFAULT_DT - 1e-9))
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = int(substeps)
        self.model = Model.from_config(
            self.config,
            world_count=world_count,
            device=device,
            seed=seed if isinstance(seed, int) else 0,
            **per_world_overrides,
        )
        self.world_count = self.model.world_count
        self.device = self.model.device
        self.solver_dt = self.model.check_dt(self.control_dt / self.substeps)
        self.solver = Solver(self.model, backend=backend)
        self._state = self.model.state()
        self._next = self.model.state()
        self._control = self.model.control()
        self.world_seeds = self._world_seeds(seed)
        self._rngs = [np.random.default_rng(s) for s in self.world_seeds]
        self.time = 0.0
        """Simulated time since the last reset [s]."""

    @property
    def dt(self) -> float:
        """Control period [s] (the Plant interface's ``dt``)."""
        return self.control_dt

    @property
    def state(self):
        """The current :class:`~softsim.fish.model.State` (device arrays; do not keep across steps)."""
        return self._state

    def _world_seeds(self, seed) -> list:
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            if seed < 0:
                raise ValueError(f"seed must be >= 0, got {seed}")
            return [(int(seed), i) for i in range(self.world_count)]
        seeds = list(seed)
        if len(seeds) != self.world_count:
            raise ValueError(f"seed must be an int or {self.world_count} per-world seeds, got {len(seeds)}")
        return seeds

    def reset(self, *, seed: int | Sequence | None = None, pose=None) -> np.ndarray:
        """Put every fish at rest, body straight, servo at 0, oscillator phase 0.

        Args:
            seed: if given, restart the IMU noise streams from this seed (as in the constructor).
            pose: head-centre pose (x [m], y [m], heading [rad]), shape (3,) or (world_count, 3);
                default ``config.initial_pose``.

        Returns:
            The observation, shape (world_count, OBS_SPEC.dim).
        """
        if seed is not None:
            self.world_seeds = self._world_seeds(seed)
        self._rngs = [np.random.default_rng(s) for s in self.world_seeds]
        pose = self.config.initial_pose if pose is None else pose
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape == (3,):
            pose = np.broadcast_to(pose, (self.world_count, 3))
        if pose.shape != (self.world_count, 3) or not np.isfinite(pose).all():
            raise ValueError(
                f"pose must be finite (x [m], y [m], heading [rad]) of shape (3,) or "
                f"({self.world_count}, 3), got {np.shape(pose)}"
            )
        # Straight body: the centre of mass lies on the head axis, com_offset_straight (< 0) along the heading.
        offset = np.broadcast_to(self.model.com_offset_straight(), (self.world_count,))
        q = np.zeros((self.world_count, 5), dtype=np.float32)
        q[:, 0] = pose[:, 0] + offset * np.cos(pose[:, 2])
        q[:, 1] = pose[:, 1] + offset * np.sin(pose[:, 2])
        q[:, 2] = pose[:, 2]
        fresh = self.model.state()
        fresh.joint_q.assign(q)
        self._state.assign(fresh)
        self._control.set(0.0, 0.0, 0.0)
        self.time = 0.0
        return self._observe()

    def step(self, u) -> np.ndarray:
        """Hold the gait ``u`` for one control period and return the new observation.

        Args:
            u: (amplitude [rad], frequency [Hz], bias [rad]) per world, shape (world_count, 3); a shape (3,)
                action is applied to every world.

        Raises:
            ValueError: wrong shape, NaN, or a component outside ACT_SPEC (the message names it and its range).
        """
        a = np.asarray(u, dtype=np.float64)
        if a.shape == (ACT_SPEC.dim,):
            a = np.broadcast_to(a, (self.world_count, ACT_SPEC.dim))
        if a.shape != (self.world_count, ACT_SPEC.dim):
            raise ValueError(
                f"action must have shape ({self.world_count}, {ACT_SPEC.dim}) or "
                f"({ACT_SPEC.dim},) ({', '.join(ACT_SPEC.names)}), got {np.shape(u)}"
            )
        a = ACT_SPEC.check(a, "action")
        self._control.set(a[:, 0], a[:, 1], a[:, 2])
        self._advance()
        return self._observe()

    def step_torch(self, u):
        """:meth:`step` with torch tensors: ``u`` a tensor (world_count, 3) on the plant's device, the
        observation a float64 tensor (world_count, OBS_SPEC.dim) there.

        Actions and observations stay on the device: on CUDA no per-world data passes through the host (the
        action check reads back one flag). Needs ``config.imu_noise`` off (the noise streams are the
        host's).

        Raises:
            ValueError: as :meth:`step`, or the plant's IMU is noisy.
        """
        if self.config.imu_noise:
            raise ValueError(
                "step_torch needs FishConfig.imu_noise = False (the IMU noise is drawn on the host); use step"
            )
        if tuple(u.shape) != (self.world_count, ACT_SPEC.dim):
            raise ValueError(
                f"action must have shape ({self.world_count}, {ACT_SPEC.dim}) ({', '.join(ACT_SPEC.names)}), "
                f"got {tuple(u.shape)}"
            )
        a = ACT_SPEC.check(u, "action")
        self._control.set(a[:, 0], a[:, 1], a[:, 2])
        self._advance()
        return observe_torch(self.model, self._state)

    def _advance(self) -> None:
        self.solver.step(self.model, self._state, self._next, self._control, self.solver_dt, self.substeps)
        self._state, self._next = self._next, self._state
        self.time += self.control_dt

    def _observe(self) -> np.ndarray:
        noise = sample_imu_noise(self.config, self._rngs) if self.config.imu_noise else None
        return observe(self.model, self._state, imu_noise=noise)
