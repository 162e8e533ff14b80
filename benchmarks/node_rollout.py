"""Latency of one Neural ODE rollout (K candidates, H steps, RK4, 3 x 128 tanh MLP): torch, CUDA graph, tile kernel.

The rollout is the controller's largest stage (docs/controller.md). This script times it alone, in the
forms the controller can use: ``NeuralODE.rollout`` (folded torch operations), the same replayed as one
CUDA graph (``CUDAGraphRollout``, CUDA only) and ``TileRollout`` (one Warp tile kernel) for each
``--tile`` setting ``ROWSxTHREADS[:scalar]`` (candidates per block x threads per block; ``:scalar`` turns
cuBLASDx off). Each variant is checked against the torch rollout before it is timed. One JSON line per
(device, K, variant): median and p90 ms over ``--repeats`` calls, each synchronised.

    python benchmarks/node_rollout.py --device cuda:0 --K 256 1024 4096
    python benchmarks/node_rollout.py --device cpu --K 64 --H 5 --tile 8x64     # the CPU tile path (slow)
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from control.controller import CUDAGraphRollout  # noqa: E402
from control.node import NeuralODE  # noqa: E402
from control.tile_rollout import TileRollout  # noqa: E402

STATE_DIM, ACTION_DIM, DT = 10, 4, 1.0 / 32.0  # as benchmarks/controller_latency.py


def _time(fn, sync, repeats: int) -> tuple[float, float]:
    ms = []
    for _ in range(repeats):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        ms.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ms), float(np.percentile(ms, 90))


def tile_setting(text: str) -> tuple[int, int, bool]:
    """``ROWSxTHREADS[:scalar]`` -> (samples_per_block, block_dim, mathdx), for argparse."""
    size, _, gemm = text.partition(":")
    rows, threads = (int(v) for v in size.split("x"))
    if gemm not in ("", "scalar"):
        raise argparse.ArgumentTypeError(f"--tile {text!r}: the suffix may only be ':scalar'")
    return rows, threads, gemm != "scalar"


def tile_label(tile: tuple[int, int, bool]) -> str:
    """(samples_per_block, block_dim, mathdx) -> ``ROWSxTHREADS[:scalar]``, as :func:`tile_setting` reads it."""
    rows, threads, mathdx = tile
    return f"{rows}x{threads}{'' if mathdx else ':scalar'}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--K", type=int, nargs="+", default=[256, 1024, 4096])
    parser.add_argument("--H", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--tile", type=tile_setting, nargs="+", default=[(8, 256, False)], metavar="ROWSxTHREADS")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    cuda = device.type == "cuda"

    def sync():
        if cuda:
            torch.cuda.synchronize(device)

    torch.manual_seed(0)
    model = NeuralODE(STATE_DIM, ACTION_DIM, dt=DT, hidden=(128, 128, 128)).to(device).eval()
    gen = torch.Generator(device).manual_seed(1)
    for K in args.K:
        with torch.inference_mode():
            x0 = torch.randn((K, STATE_DIM), device=device, generator=gen)
            U = torch.randn((K, args.H, ACTION_DIM), device=device, generator=gen).clamp_(-1.0, 1.0)
            reference = model.rollout(x0, U)
            variants = {"torch": model}
            if cuda:
                variants["cuda_graph"] = CUDAGraphRollout(model, samples=K, horizon=args.H, device=device)
            for rows, threads, mathdx in args.tile:
                name = "tile " + tile_label((rows, threads, mathdx)).replace(":", " ")
                variants[name] = TileRollout(model, samples_per_block=rows, block_dim=threads, mathdx=mathdx)
            for name, variant in variants.items():
                t = time.perf_counter()
                try:
                    X = variant.rollout(x0, U)  # the first call compiles (tile kernels) or captures
                    sync()
                except Exception as error:  # noqa: BLE001 (a kernel build can fail on a card; report it)
                    failure = {"benchmark": "node_rollout", "device": str(device), "variant": name, "K": K}
                    print(json.dumps({**failure, "error": f"{type(error).__name__}: {error}"[:500]}), flush=True)
                    continue
                first_s = time.perf_counter() - t
                error = float((X - reference).abs().max())
                med, p90 = _time(lambda v=variant, x=x0, u=U: v.rollout(x, u), sync, args.repeats)
                row = {
                    "benchmark": "node_rollout",
                    "device": str(device),
                    "device_name": torch.cuda.get_device_name(device) if cuda else "cpu",
                    "variant": name,
                    "K": K,
                    "H": args.H,
                    "hidden": [128, 128, 128],
                    "median_ms": round(med, 4),
                    "p90_ms": round(p90, 4),
                    "first_call_s": round(first_s, 2),
                    "max_abs_diff_vs_torch": error,
                    "torch": torch.__version__,
                }
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
