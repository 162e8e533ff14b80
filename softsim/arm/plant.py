"""The arm as a plant a controller acts on: ``reset(*, seed) -> obs``, ``step(u) -> obs`` at a control period."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.model import Model
from softsim.arm.observe import TipCamera, act_spec, check_markers, obs_spec, observe, observe_torch
from softsim.arm.solver import Solver
from softsim.params import check_positive
from softsim.tensors import host, is_tensor, namespace, torch_like

MAX_TIP_SPEED = 10.0
"""Default plausibility bound on the tip's mean speed over one control period [m/s] (see :class:`ArmPlant`)."""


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
        max_tip_speed: plausibility bound [m/s] on the true tip's mean speed over one control period;
            a step that moves any tip faster raises (``None`` turns the check off). The default, 10 m/s,
            is ten times the fastest period of the arm's data-generation excitation (20 mm in 20 ms) and
            below the 23 m/s of the rod flip in docs/learning.md ("The flip"), a jump with finite
            numbers that no other check sees. It watches the tip only: the free end moves farthest in a flip.
        markers: fractions of the arm's length from the base, each in (0, 1], of markers the camera
            tracks besides the tip; their positions follow the 11 default entries of the observation,
            which becomes (world_count, 11 + 3 len(markers)) (:func:`softsim.arm.observe.marker_positions`
            places them; the camera's noise and latency apply to them as to the tip). None by default.
        camera_window: ``(first, total)``: these arms are arms ``first`` to ``first + world_count - 1`` of a
            batch of ``total`` and see those arms' camera noise (:class:`softsim.arm.observe.TipCamera`), so
            a batch split over processes gives the whole batch's observations. None: the batch is whole.
        backend: kernel backend of the solver, ``"warp"`` or ``"taichi"`` (default: see
            :func:`softsim.device.resolve_backend`).

    Raises:
        ValueError: on a bad argument, e.g. a marker fraction outside (0, 1] (the message names ``markers``).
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
        max_tip_speed: float | None = MAX_TIP_SPEED,
        markers: Sequence[float] = (),
        camera_window: tuple[int, int] | None = None,
        backend: str | None = None,
    ):
        self.config = config or RodArmConfig()
        self.markers = check_markers(markers)
        self.control_dt = check_positive("control_dt", control_dt, "s")
        self.max_tip_speed = None if max_tip_speed is None else check_positive("max_tip_speed", max_tip_speed, "m/s")
        base = self.config.default_dt if dt is None else self.config.check_dt(dt)
        self.substeps = max(1, math.ceil(control_dt / base - 1e-9))
        self.sim_dt = self.config.check_dt(control_dt / self.substeps)
        self.model = Model.from_config(self.config, world_count=world_count, device=device, **(parameters or {}))
        self.solver = Solver(self.model, backend=backend)
        self.obs_spec = obs_spec(self.config, self.markers)
        self.act_spec = act_spec(self.config)
        self.seed = seed
        self.camera = TipCamera(
            camera or CameraConfig(),
            control_dt=control_dt,
            world_count=world_count,
            seed=seed,
            marker_count=len(self.markers),
            window=camera_window,
        )
        self._control = self.model.control()
        self.state = self.model.state()
        self._next = self.model.state()
        self._tip = observe(self.model, self.state)[:, :3].copy()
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
        last seed given); returns the first observation (world_count, 11 + 3 len(markers))."""
        self.state = self.model.state()
        self._next = self.model.state()
        self._control.capstan_angle_command.zero_()
        self.time = 0.0
        if seed is not None:
            self.seed = seed
        self.camera.reset(self.seed)
        truth = observe(self.model, self.state, self.markers)
        self._tip = truth[:, :3].copy()
        return self.camera(truth)

    def step(self, u) -> np.ndarray:
        """Hold capstan commands ``u`` (world_count, 4) [rad] for one control period; return the observation.

        Raises:
            ValueError: ``u`` has the wrong shape, a NaN, or an angle outside the actuator range.
            FloatingPointError: the simulation produced a non-finite state, or a tip moved faster than
                ``max_tip_speed`` (the state stays as the step left it, for inspection).
        """
        self.model.set_commands(self._control, u)
        truth = self._advance(observe)
        return self.camera(truth)

    def step_torch(self, u):
        """:meth:`step` with torch tensors: ``u`` a tensor (world_count, 4) [rad] on the plant's device, the
        observation a float64 tensor (world_count, 11) there.

        Commands and observations stay on the device: on CUDA no per-world data passes through the host
        (the checks read back one flag each; the first step after a reset uploads the rest tips). The
        plant's checks are :meth:`step`'s. Needs a perfect camera (no noise, no latency) and no markers,
        which the camera model keeps on the host.

        Raises:
            ValueError: as :meth:`step`, or the plant has markers or a camera with noise or latency.
            FloatingPointError: as :meth:`step`.
        """
        if self.markers or self.camera.config.noise_std > 0.0 or self.camera.delay_steps > 0:
            raise ValueError(
                "step_torch needs a plant without markers and with a perfect camera (noise_std = 0, latency "
                "below half a period): the camera model runs on the host; use step"
            )
        self.model.set_commands(self._control, u)
        return self._advance(lambda model, state, markers: observe_torch(model, state))

    def _advance(self, observe_state):
        """Step the solver over one period, check the tips' speed, and return the true observation."""
        self.solver.step(self.model, self.state, self._next, self._control, self.sim_dt, self.substeps)
        self.state, self._next = self._next, self.state
        self.time += self.control_dt
        truth = observe_state(self.model, self.state, self.markers)
        tip = truth[:, :3]
        last = self._last_tip_like(tip)
        if self.max_tip_speed is not None:
            speed = namespace(tip).linalg.norm(tip - last, axis=1) / self.control_dt
            fast = speed > self.max_tip_speed
            if bool(fast.any()):
                w = int(speed.argmax())
                raise FloatingPointError(
                    f"arm world {w}: the tip moved {1e3 * float(speed[w]) * self.control_dt:.1f} mm in one "
                    f"{1e3 * self.control_dt:g} ms period ({float(speed[w]):.1f} m/s > max_tip_speed = "
                    f"{self.max_tip_speed:g} m/s) at t = {self.time:.3f} s ({int(fast.sum())} world(s) in all): "
                    f"not a plausible motion of the arm (e.g. the rod flipped over, docs/learning.md 'The "
                    f"flip'); use gentler commands or a smaller solver dt"
                )
        self._tip = tip.clone() if is_tensor(tip) else tip.copy()
        return truth

    def restart_tips(self, worlds, tips) -> None:
        """Set the last tip positions [m] of ``worlds`` (indices) to ``tips`` (len(worlds), 3), for worlds
        whose state was put back to a recorded one: the next step's speed check measures from there.
        Host arrays or torch tensors on the plant's device."""
        self._last_tip_like(tips)[worlds] = tips

    def _last_tip_like(self, values):
        """The last tips, moved to where ``values`` live (the device for a tensor, else the host) if needed."""
        if is_tensor(values) and not is_tensor(self._tip):
            self._tip = torch_like(self._tip, values)
        elif is_tensor(self._tip) and not is_tensor(values):
            self._tip = host(self._tip).copy()
        return self._tip

    def node_positions(self) -> np.ndarray:
        """Current node positions [m], shape (world_count, node_count, 3) (for visualisation)."""
        return self.state.node_position.numpy()

    def tendon_tensions(self) -> np.ndarray:
        """Current tendon tensions [N], shape (world_count, 4)."""
        return self.state.tendon_tension.numpy()
