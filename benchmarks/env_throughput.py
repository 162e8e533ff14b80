"""Env steps per second of softsim's Gymnasium vector envs beside gymnasium's SyncVectorEnv, same run.

For each world count N: ``ROBOT``'s VectorEnv (one plant of N worlds) and gymnasium's own
``SyncVectorEnv`` over N one-world envs of the same task (the peer: N plants stepped one after the other,
both autoresetting in NEXT_STEP mode), each reset with seed 0 and stepped with the same fixed actions
(uniform over the middle half of the action space, drawn once from seed 1) for at least ``--seconds``
of wall time and ``--min-steps`` vector steps, after one warm-up step. Env steps = vector steps x N.
Building the envs is timed apart. With ``--torch`` the VectorEnv is measured a second time with
``array_backend="torch"`` (actions a tensor on the device, observations tensors there: the torch lane,
docs/envs.md). Prints a table (and one JSON line per row with ``--json``).

    python benchmarks/env_throughput.py                      # arm, 1, 64, 1024 worlds, CPU
    python benchmarks/env_throughput.py --robot fish --worlds 1,64
    python benchmarks/env_throughput.py --device cuda:0 --no-peer --torch
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from softsim.device import resolve_device, warp
from softsim.envs import (
    ArmReachEnv,
    ArmReachVectorEnv,
    CockroachCorridorEnv,
    CockroachCorridorVectorEnv,
    FishWaypointEnv,
    FishWaypointVectorEnv,
)

ENVS = {
    "arm": (ArmReachVectorEnv, ArmReachEnv),
    "fish": (FishWaypointVectorEnv, FishWaypointEnv),
    "cockroach": (CockroachCorridorVectorEnv, CockroachCorridorEnv),
}


def _actions(env, world_count: int) -> np.ndarray:
    """Fixed actions (world_count, act_dim) in the middle half of the action space, from seed 1."""
    low, high = env.single_action_space.low, env.single_action_space.high
    mid, half = 0.5 * (low + high), 0.25 * (high - low)
    rng = np.random.default_rng(1)
    return mid + half * rng.uniform(-1.0, 1.0, size=(world_count, low.size))


def measure(make, world_count: int, seconds: float, min_steps: int, *, tensor_device: str | None = None) -> dict:
    """Build with ``make()``, reset, warm up one step, then time vector steps (actions as a torch tensor on
    ``tensor_device`` when given; the clock stops after the device has finished).

    Returns:
        ``{"build_s", "steps", "wall_s", "env_steps_per_s"}``.
    """
    start = time.perf_counter()
    env = make()
    build = time.perf_counter() - start
    env.reset(seed=0)
    actions = _actions(env, world_count)
    sync = None
    if tensor_device is not None:
        import torch

        actions = torch.as_tensor(actions, device=tensor_device)
        sync = torch.cuda.synchronize if actions.is_cuda else None
    env.step(actions)
    steps = 0
    start = time.perf_counter()
    while steps < min_steps or time.perf_counter() - start < seconds:
        env.step(actions)
        steps += 1
    if sync is not None:
        sync()
    wall = time.perf_counter() - start
    env.close()
    return {"build_s": build, "steps": steps, "wall_s": wall, "env_steps_per_s": steps * world_count / wall}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", choices=sorted(ENVS), default="arm", help="task to measure (default arm)")
    parser.add_argument("--worlds", default="1,64,1024", help="comma-separated world counts (default 1,64,1024)")
    parser.add_argument("--device", default="cpu", help="Warp device (default cpu)")
    parser.add_argument("--seconds", type=float, default=3.0, help="least wall time per measurement [s]")
    parser.add_argument("--min-steps", type=int, default=2, help="least vector steps per measurement")
    parser.add_argument("--no-peer", action="store_true", help="skip SyncVectorEnv")
    parser.add_argument("--torch", action="store_true", help="also measure the VectorEnv's torch lane")
    parser.add_argument("--json", action="store_true", help="also print one JSON line per row")
    args = parser.parse_args(argv)
    device = resolve_device(args.device)
    vector_cls, single_cls = ENVS[args.robot]
    worlds = [int(w) for w in args.worlds.split(",")]
    wp = warp()
    print(
        f"{args.robot}: env steps/s, {device}, Warp {wp.config.version}, Python {platform.python_version()}, "
        f"{platform.processor() or platform.machine()}"
    )
    lane = " torch lane |" if args.torch else ""
    print(
        f"| worlds | softsim VectorEnv |{lane} SyncVectorEnv ({single_cls.__name__} x N) | ratio | "
        "build s (ours / peer) |"
    )
    print("| ---: | ---: |" + (" ---: |" if args.torch else "") + " ---: | ---: | ---: |")
    for n in worlds:
        ours = measure(lambda n=n: vector_cls(n, device=device), n, args.seconds, args.min_steps)
        tensors = None
        if args.torch:
            tensors = measure(
                lambda n=n: vector_cls(n, device=device, array_backend="torch"),
                n,
                args.seconds,
                args.min_steps,
                tensor_device=device,
            )
        peer = None
        if not args.no_peer:
            peer = measure(
                lambda n=n: SyncVectorEnv(
                    [lambda: single_cls(device=device) for _ in range(n)], autoreset_mode=AutoresetMode.NEXT_STEP
                ),
                n,
                args.seconds,
                args.min_steps,
            )
        ratio = f"{ours['env_steps_per_s'] / peer['env_steps_per_s']:.2f}x" if peer else ""
        peer_rate = f"{peer['env_steps_per_s']:.3g}" if peer else ""
        peer_build = f"{peer['build_s']:.2f}" if peer else "-"
        torch_rate = f" {tensors['env_steps_per_s']:.3g} |" if tensors else ""
        print(
            f"| {n} | {ours['env_steps_per_s']:.3g} |{torch_rate} {peer_rate} | {ratio} | "
            f"{ours['build_s']:.2f} / {peer_build} |",
            flush=True,
        )
        if args.json:
            row = {"robot": args.robot, "device": device, "worlds": n, "ours": ours, "torch": tensors, "peer": peer}
            print(json.dumps(row))


if __name__ == "__main__":
    main()
