"""Throughput of the fish simulator (used by benchmarks/fish_cockroach_throughput.py)."""

from __future__ import annotations

import numpy as np

from softsim.device import resolve_device
from softsim.fish.config import FishConfig
from softsim.fish.model import Model
from softsim.fish.observe import ACT_SPEC
from softsim.fish.plant import DEFAULT_CONTROL_DT
from softsim.fish.solver import DEFAULT_DT, Solver
from softsim.timing import throughput_row, time_solver


def throughput(
    world_count: int,
    device: str | None = None,
    seconds: float = 2.0,
    *,
    control_dt: float = DEFAULT_CONTROL_DT,
    dt: float = DEFAULT_DT,
    seed: int = 0,
) -> dict:
    """Measure how fast ``world_count`` swimming fish are simulated.

    Builds a model of the default fish in its tank, with the gait of each world drawn from ``seed``
    inside :data:`~softsim.fish.observe.ACT_SPEC`; warms up (kernel compilation and first launches
    excluded), then launches one control period (``control_dt / dt`` RK4 steps in one launch) at a time
    until ``seconds`` of wall time have passed, synchronising the device before the clock is read.

    Args:
        world_count: number of worlds.
        device: Warp device (see :func:`softsim.device.resolve_device`).
        seconds: wall time to measure for [s].
        control_dt: simulated time per launch [s].
        dt: solver step [s].
        seed: seed of the gait draw.

    Returns:
        ``{"robot", "device", "world_count", "dt", "solver_steps", "wall_s", "world_steps_per_s" (solver
        steps x worlds / wall s), "world_seconds_per_s" (simulated world-seconds per wall second)}``.
    """
    device = resolve_device(device)
    model = Model.from_config(FishConfig(), world_count=world_count, device=device, seed=seed)
    solver = Solver(model)
    substeps = max(1, round(control_dt / dt))
    rng = np.random.default_rng(seed)
    gait = rng.uniform(ACT_SPEC.low_array, ACT_SPEC.high_array, size=(world_count, ACT_SPEC.dim))
    control = model.control()
    control.set(gait[:, 0], gait[:, 1], gait[:, 2])
    s0, steps, wall = time_solver(model, solver, lambda k: control, dt, substeps, device, seconds)
    if not np.isfinite(s0.joint_q.numpy()).all():
        raise RuntimeError("the benchmark rollout produced non-finite coordinates")
    return {"robot": "fish", **throughput_row(device, world_count, dt, steps, wall)}
