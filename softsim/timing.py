"""Wall-clock timing of repeated solver launches, shared by the robots' throughput functions."""

from __future__ import annotations

import time
from collections.abc import Callable

from softsim.device import warp


def time_launches(launch: Callable[[int], None], device: str, seconds: float, *, warmup: int = 2) -> tuple[int, float]:
    """Call ``launch(k)`` for k = 0, 1, ... until ``seconds`` of wall time have passed.

    The first ``warmup`` calls (kernel compilation, first touch of every buffer) are not timed; the device
    is synchronised every 4 launches and before the clock is read. Returns (timed launches, wall seconds).
    """
    wp = warp()
    for k in range(warmup):
        launch(k)
    wp.synchronize_device(device)
    launches = 0
    start = time.perf_counter()
    while True:
        launch(warmup + launches)
        launches += 1
        if launches % 4 == 0:
            wp.synchronize_device(device)
            wall = time.perf_counter() - start
            if wall >= seconds:
                return launches, wall


def time_solver(
    model, solver, control_at: Callable[[int], object], dt: float, substeps: int, device: str, seconds: float
):
    """Time ``solver.step`` launches of ``substeps`` steps of ``dt``, ping-ponging two fresh states.

    ``control_at(k)`` is the control of launch k (warm-up launches included). Returns (the last state,
    timed solver steps, wall seconds).
    """
    states = [model.state(), model.state()]

    def launch(k):
        solver.step(model, states[k % 2], states[(k + 1) % 2], control_at(k), dt, substeps)

    warmup = 2
    launches, wall = time_launches(launch, device, seconds, warmup=warmup)
    return states[(launches + warmup) % 2], launches * substeps, wall


def throughput_row(device: str, world_count: int, dt: float, steps: int, wall: float) -> dict:
    """The common fields of a throughput figure: world-steps and simulated world-seconds per wall second."""
    return {
        "device": device,
        "world_count": world_count,
        "dt": dt,
        "solver_steps": steps,
        "wall_s": wall,
        "world_steps_per_s": steps * world_count / wall,
        "world_seconds_per_s": steps * dt * world_count / wall,
    }
