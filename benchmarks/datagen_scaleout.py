"""Data generation episodes per second: Ray tasks on a local cluster of 1 and 2 CPUs beside the local
thread path (``workers`` = 1, 2) in the same run, same robot, same batches, same store contents.

Each configuration writes a fresh store of ``--episodes`` episodes of ``--seconds`` in batches of
``--world-count`` worlds, after one warm-up run that compiles (or loads) the robot's kernels in this
process. The Ray rows include the cluster's start (timed apart) but not its workers' first imports, which
a warm-up batch per worker takes; all rows check that the store equals the first local one.

    python benchmarks/datagen_scaleout.py                          # arm, 32 episodes of 2 s, batches of 4
    python benchmarks/datagen_scaleout.py --robot cockroach --episodes 64
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from softsim.datagen import generate
from softsim.datasets import DatasetStore


def same(a: Path, b: Path) -> bool:
    sa, sb = DatasetStore.open(a, mode="r"), DatasetStore.open(b, mode="r")
    return len(sa) == len(sb) and all(
        np.array_equal(sa.episode(i).obs, sb.episode(i).obs) and np.array_equal(sa.episode(i).act, sb.episode(i).act)
        for i in range(len(sa))
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="arm")
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--world-count", type=int, default=4)
    parser.add_argument("--json", action="store_true", help="also print one JSON line per row")
    args = parser.parse_args()
    import ray

    run = dict(episodes=args.episodes, seconds=args.seconds, world_count=args.world_count, device="cpu", progress=False)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        generate(args.robot, out=tmp / "warm", **{**run, "episodes": args.world_count})
        reference = None
        for workers in (1, 2):
            out = tmp / f"local{workers}"
            t0 = time.perf_counter()
            generate(args.robot, out=out, workers=workers, **run)
            wall = time.perf_counter() - t0
            reference = reference or out
            rows.append(("local threads", workers, wall, 0.0, same(out, reference)))
        for cpus in (1, 2):
            t0 = time.perf_counter()
            ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)
            start = time.perf_counter() - t0
            try:  # one batch per worker first: the workers import softsim and load the kernels
                generate(args.robot, out=tmp / f"rwarm{cpus}", ray=True, **{**run, "episodes": cpus * args.world_count})
                out = tmp / f"ray{cpus}"
                t0 = time.perf_counter()
                generate(args.robot, out=out, ray=True, **run)
                wall = time.perf_counter() - t0
            finally:
                ray.shutdown()
            rows.append(("ray tasks", cpus, wall, start, same(out, reference)))
    print(f"{args.robot}: {args.episodes} episodes of {args.seconds:g} s in batches of {args.world_count}, CPU")
    print(
        f"machine: {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}, Ray {ray.__version__}"
    )
    print(
        f"{'path':<14} {'workers':>7} {'wall [s]':>9} {'episodes/s':>11} "
        f"{'cluster start [s]':>18} {'store = local':>14}"
    )
    for path, n, wall, start, equal in rows:
        print(f"{path:<14} {n:>7} {wall:>9.2f} {args.episodes / wall:>11.2f} {start:>18.2f} {str(equal):>14}")
        if args.json:
            print(
                json.dumps(
                    {
                        "path": path,
                        "workers": n,
                        "wall_s": wall,
                        "episodes_per_s": args.episodes / wall,
                        "cluster_start_s": start,
                        "store_equal": equal,
                    }
                )
            )


if __name__ == "__main__":
    main()
