"""The arm as a plant a controller acts on: ``reset(*, seed) -> obs``, ``step(u) -> obs`` at a control period."""

from __future__ import annotations

import math

import numpy as np

from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.model import Model
from softsim.arm.observe import TipCamera, act_spec, obs_spec, observe
from softsim.arm.solver import Solver
from softsim.params import check_positive


class ArmPlant:
    """A batch of simulated arms stepped at a fixed control period (DESIGN.md "Plant").

    Args:
        config: the arm (``RodArmConfig()`` by default).
        world_count: number of arms stepped together.
        device: Warp device.
        seed: seed of the camera noise (``reset(seed=...)`` reseeds it).
        control_dt: control period [s]; each ``step`` holds the command for this long.
        dt: solver step [s]; by default the largest step not above the config's default that divides
            ``control_dt`` into whole substeps.
        camera: tip camera model (noise-free, no latency by default).
        parameters: per-world overrides passed to :meth:`Model.from_config` (e.g. ``youngs_modulus``).
    """

    def __init__(
        self,
        config: RodArmConfig | None = None,
        *,
        world_count: int = 1,
        device: str | None = None,
        seed: int = 0,
        control_dt: float = 0.02,
        dt: float | None = None,
        camera: CameraConfig | None = None,
        parameters: dict | None = None,
    ):
        self.config = config or RodArmConfig()
        self.control_dt = check_positive("control_dt", control_dt, "s")
        base = self.config.default_dt if dt is None else self.config.check_dt(dt)
        self.substeps = max(1, math.ceil(control_dt / base - 1e-9))
        self.sim_dt = self.config.check_dt(control_dt / self.substeps)
        self.model = Model.from_config(self.config, world_count=world_count, device=device, **(parameters or {}))
        self.solver = Solver(self.model)
        self.obs_spec = obs_spec(self.config)
        self.act_spec = act_spec(self.config)
        self.seed = seed
        self.camera = TipCamera(camera or CameraConfig(), control_dt=control_dt, world_count=world_count, seed=seed)
        self._control = self.model.control()
        self.state = self.model.state()
        self._next = self.model.state()
        self.time = 0.0

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self.control_dt

    @property
    def world_count(self) -> int:
        return self.model.world_count

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Put every arm at rest, straight, capstans at 0, and reseed the camera noise (with ``seed``, else the
        last seed given); returns the first observation (world_count, 11)."""
        self.state = self.model.state()
        self._next = self.model.state()
        self._control.capstan_angle_command.zero_()
        self.time = 0.0
        if seed is not None:
            self.seed = seed
        self.camera.reset(self.seed)
        return self.camera(observe(self.model, self.state))

    def step(self, u) -> np.ndarray:
        """Hold capstan commands ``u`` (world_count, 4) [rad] for one control period; return the observation.

        Raises:
            ValueError: ``u`` has the wrong shape, a NaN, or an angle outside the actuator range.
            FloatingPointError: the simulation produced a non-finite state.
        """
        self.model.set_commands(self._control, u)
        self.solver.step(self.model, self.state, self._next, self._control, self.sim_dt, self.substeps)
        self.state, self._next = self._next, self.state
        self.time += self.control_dt
        return self.camera(observe(self.model, self.state))

    def node_positions(self) -> np.ndarray:
        """Current node positions [m], shape (world_count, node_count, 3) (for visualisation)."""
        return self.state.node_position.numpy()
