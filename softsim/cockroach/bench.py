"""Throughput of the cockroach simulator (used by benchmarks/fish_cockroach_throughput.py)."""

from __future__ import annotations

import numpy as np

from softsim.cockroach.config import CockroachConfig, Stimulus
from softsim.cockroach.model import Model
from softsim.cockroach.plant import DEFAULT_CONTROL_DT
from softsim.cockroach.solver import Solver
from softsim.device import resolve_device
from softsim.timing import throughput_row, time_solver


def throughput(
    world_count: int,
    device: str | None = None,
    seconds: float = 2.0,
    *,
    template: str = "legged",
    control_dt: float = DEFAULT_CONTROL_DT,
    seed: int = 0,
) -> dict:
    """Measure how fast ``world_count`` sampled animals are simulated.

    Builds a model of the default animal (random effects from ``seed``), warms up (kernel compilation
    and first launches excluded), then launches one control period (``control_dt / dt`` solver steps in
    one launch) at a time, alternating a cercal stimulus at 100 uA with no stimulus, until ``seconds``
    of wall time have passed; the device is synchronised before the clock is read.

    Args:
        world_count: number of worlds.
        device: Warp device (see :func:`softsim.device.resolve_device`).
        seconds: wall time to measure for [s].
        template: ``"legged"`` or ``"averaged"``.
        control_dt: simulated time per launch [s].
        seed: seed of the random effects.

    Returns:
        ``{"robot", "template", "device", "world_count", "dt", "solver_steps", "wall_s",
        "world_steps_per_s" (solver steps x worlds / wall s), "world_seconds_per_s" (simulated
        world-seconds per wall second)}``.
    """
    device = resolve_device(device)
    config = CockroachConfig(template=template)
    model = Model.from_config(config, world_count=world_count, device=device, seed=seed)
    solver = Solver(model)
    dt = config.dt
    substeps = round(control_dt / dt)
    controls = [model.control(), model.control()]
    controls[0].set(int(Stimulus.FORWARD), 100.0)
    s0, steps, wall = time_solver(
        model, solver, lambda k: controls[0 if k < 2 else k % 2], dt, substeps, device, seconds
    )
    if not np.isfinite(s0.body_position.numpy()).all():
        raise RuntimeError("the benchmark rollout produced non-finite positions")
    return {"robot": "cockroach", "template": template, **throughput_row(device, world_count, dt, steps, wall)}
