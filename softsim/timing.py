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
