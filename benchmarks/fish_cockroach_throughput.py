"""Fish and cockroach throughput: world-steps per second on CPU and CUDA, world_count 1 to 65536.

One JSON line per (robot, template, device, world_count): solver steps x worlds per wall second and
simulated world-seconds per wall second, kernel compilation excluded (softsim/fish/bench.py,
softsim/cockroach/bench.py). No peer simulates these robots, so there is no side-by-side figure.

    python benchmarks/fish_cockroach_throughput.py                  # CPU, 1..4096 worlds
    python benchmarks/fish_cockroach_throughput.py --device cuda:0  # 1..65536 worlds
"""

from __future__ import annotations

import argparse
import json

from softsim.cockroach.bench import throughput as cockroach_throughput
from softsim.device import resolve_device
from softsim.fish.bench import throughput as fish_throughput


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu, cuda:0 or 'all' (default cpu)")
    parser.add_argument("--worlds", default=None, help="comma-separated world counts")
    parser.add_argument("--seconds", type=float, default=1.0, help="wall time per configuration [s]")
    args = parser.parse_args(argv)
    devices = ["cpu", "cuda:0"] if args.device == "all" else [resolve_device(args.device)]
    for device in devices:
        cuda = device.startswith("cuda")
        worlds = (
            [int(w) for w in args.worlds.split(",")]
            if args.worlds
            else ([1, 64, 1024, 4096, 16384, 65536] if cuda else [1, 64, 1024, 4096])
        )
        for w in worlds:
            print(json.dumps(fish_throughput(w, device, args.seconds)), flush=True)
            for template in ("legged", "averaged"):
                row = cockroach_throughput(w, device, args.seconds, template=template)
                row.setdefault("template", template)
                print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
