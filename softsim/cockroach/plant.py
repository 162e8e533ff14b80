"""The batched cockroach plant a controller acts on (DESIGN.md "Plant")."""

from __future__ import annotations

import numpy as np

from softsim.cockroach.config import CockroachConfig
from softsim.cockroach.model import BEHAVIOUR_FIELDS, Model
from softsim.cockroach.observe import ACT_SPEC, OBS_SPEC, decode_action, observe, observe_torch
from softsim.cockroach.solver import Solver
from softsim.params import check_positive

DEFAULT_CONTROL_DT = 0.5
"""Default control period [s]: one stimulus train (0.5 s [E15]) per period at most. [guess]"""


class CockroachPlant:
    """``world_count`` animals stepped together: ``reset() -> obs``, ``step(u) -> obs`` (numpy, batched).

    Each :meth:`step` holds the action for ``control_dt`` and advances ``substeps`` fixed solver steps
    of ``dt = control_dt / substeps``. A stimulus code while no train runs starts a 0.5 s train (one
    stimulus); with ``control_dt`` = 0.5 s every period can carry one.

    Args:
        config: the animal; ``CockroachConfig()`` (legged template) by default.
        world_count: number of animals.
        device: Warp device (see :func:`softsim.device.resolve_device`).
        seed: seed of the per-animal random effects and random streams.
        control_dt: control period [s].
        substeps: solver steps per control period; ``None`` uses the template's default ``config.dt``,
            which must then divide ``control_dt``.
        backend: kernel backend of the solver, ``"warp"`` or ``"taichi"`` (default: see
            :func:`softsim.device.resolve_backend`).
        **per_world_overrides: per-world parameters passed to :meth:`Model.from_config`.

    Raises:
        ValueError: on a bad period, a solver step above the bound, or bad parameters.
    """

    obs_spec = OBS_SPEC
    """Observation spec (x, y, heading)."""
    act_spec = ACT_SPEC
    """Action spec (stimulus code, current)."""

    def __init__(
        self,
        config: CockroachConfig | None = None,
        *,
        world_count: int = 1,
        device: str | None = None,
        seed: int = 0,
        control_dt: float = DEFAULT_CONTROL_DT,
        substeps: int | None = None,
        backend: str | None = None,
        **per_world_overrides,
    ):
        self.config = config if config is not None else CockroachConfig()
        self.control_dt = check_positive("control_dt", control_dt, "s")
        if substeps is None:
            ratio = self.control_dt / self.config.dt
            substeps = round(ratio)
            if substeps < 1 or abs(ratio - substeps) > 1e-6 * ratio:
                raise ValueError(
                    f"control_dt = {self.control_dt} s is not a whole number of solver steps of "
                    f"{self.config.dt} s; pass substeps"
                )
        if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 1:
            raise ValueError(f"substeps = {substeps!r} must be an integer >= 1")
        self.substeps = int(substeps)
        """Solver steps per control period."""
        self.solver_dt = self.control_dt / self.substeps
        """Fixed solver step [s]."""
        self._overrides = dict(per_world_overrides)
        self._device = device
        self._world_count = world_count
        self._backend = backend
        self._build(seed)

    def _build(self, seed: int) -> None:
        self.model = Model.from_config(
            self.config, world_count=self._world_count, device=self._device, seed=seed, **self._overrides
        )
        self.model.check_dt(self.solver_dt)
        self.seed = seed
        self.solver = Solver(self.model, backend=self._backend)
        self.state_0 = self.model.state()
        self.state_1 = self.model.state()
        self.control = self.model.control()
        self.time = 0.0

    @property
    def world_count(self) -> int:
        """Number of animals."""
        return self.model.world_count

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self.control_dt

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Put every animal back at its initial state; return observations (world_count, 3).

        Args:
            seed: ``None`` keeps the animals (random effects and random streams restart from their seeds,
                so an episode repeats exactly); an integer draws new animals from it (overrides kept).
        """
        if seed is not None and seed != self.seed:
            self._build(seed)
        else:
            self.model.reset(self.state_0)
            self.control.set(0, 0.0)
            self.time = 0.0
        return observe(self.model, self.state_0)

    def pick_up(self) -> np.ndarray:
        """Set every animal down at the start pose again, as a lab picks the animal up between trials; return
        observations (world_count, 3).

        The mechanics restart as at :meth:`reset` (origin, heading 0, the initial speed and stance); the
        behaviour carries on: habituation gain, a response or train in progress, the walk/stop bout, the
        heading noise and the random stream. The clock :attr:`time` goes on too.
        """
        from softsim.device import warp

        wp = warp()
        self.model.reset(self.state_1)
        for name in BEHAVIOUR_FIELDS:
            wp.copy(getattr(self.state_1, name), getattr(self.state_0, name))
        self.state_0, self.state_1 = self.state_1, self.state_0
        return observe(self.model, self.state_0)

    def step(self, u) -> np.ndarray:
        """Apply actions ``u`` (world_count, 2) for one control period; return observations (world_count, 3).

        Raises:
            ValueError: if ``u`` has the wrong shape or a component lies outside :data:`ACT_SPEC` (the
                message names it and the range; currents must lie in 40-160 uA).
        """
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.world_count, ACT_SPEC.dim):
            raise ValueError(f"action must have shape ({self.world_count}, {ACT_SPEC.dim}), got {u.shape}")
        codes, amplitude = decode_action(u)
        self.control.set(codes, amplitude)
        self._advance()
        return observe(self.model, self.state_0)

    def step_torch(self, u):
        """:meth:`step` with torch tensors: ``u`` a tensor (world_count, 2) on the plant's device, the
        observations a float64 tensor (world_count, 3) there (on CUDA no per-world data passes through the
        host; the checks read back one flag each).

        Raises:
            ValueError: as :meth:`step`.
        """
        if tuple(u.shape) != (self.world_count, ACT_SPEC.dim):
            raise ValueError(f"action must have shape ({self.world_count}, {ACT_SPEC.dim}), got {tuple(u.shape)}")
        codes, amplitude = decode_action(u)
        self.control.set(codes, amplitude)
        self._advance()
        return observe_torch(self.model, self.state_0)

    def _advance(self) -> None:
        self.solver.step(self.model, self.state_0, self.state_1, self.control, self.solver_dt, self.substeps)
        self.state_0, self.state_1 = self.state_1, self.state_0
        self.time += self.control_dt

    def observe(self) -> np.ndarray:
        """Current observations (world_count, 3)."""
        return observe(self.model, self.state_0)

    def __repr__(self) -> str:
        return (
            f"CockroachPlant(template={self.config.template!r}, world_count={self.world_count}, "
            f"control_dt={self.control_dt}, substeps={self.substeps}, seed={self.seed})"
        )
