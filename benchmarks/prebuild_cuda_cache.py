"""Build softsim's CUDA kernels for one GPU architecture into a Warp kernel cache, on a machine without a GPU.

NVRTC builds the rod module in about a minute and each cuBLASDx tile-rollout kernel in one to four minutes
of single-threaded link-time optimisation. This script builds them ahead (as PTX and as CUBIN, since
Warp picks one by the driver it finds) into ``OUTDIR/<warp version>/<module>/``, the layout of Warp's
kernel cache, so that a GPU machine started with ``WARP_CACHE_PATH=OUTDIR`` loads them instead of
building them. A module whose source or options differ there is simply built again.

    python benchmarks/prebuild_cuda_cache.py OUTDIR --arch 90 --tile 8x256:scalar 8x128
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

from node_rollout import tile_label, tile_setting


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="cache root (what WARP_CACHE_PATH will name)")
    parser.add_argument("--arch", type=int, default=90, help="compute capability, e.g. 90 for H100/H200")
    parser.add_argument("--modules", nargs="*", default=["softsim.arm.kernels"], help="kernel modules")
    parser.add_argument(
        "--tile",
        type=tile_setting,
        nargs="*",
        default=[(8, 256, False)],
        metavar="ROWSxTHREADS",
        help="TileRollout settings",
    )
    parser.add_argument("--state-dim", type=int, default=10, help="tile kernels: n")
    parser.add_argument("--width", type=int, default=128, help="tile kernels: hidden width")
    parser.add_argument("--hidden-layers", type=int, default=3, help="tile kernels: hidden layer count")
    args = parser.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    wp.init()
    from control.tile_rollout import _kernel

    root = args.out / wp.config.version
    targets = [(name, importlib.import_module(name), None) for name in args.modules]
    for rows, threads, mathdx in args.tile:
        kernel = _kernel(args.state_dim, args.width, args.hidden_layers - 1, rows, mathdx)
        targets.append((f"tile {tile_label((rows, threads, mathdx))}", kernel.module, threads))
    for label, module, block_dim in targets:
        module = module if isinstance(module, wp.Module) else wp.get_module(module.__name__)
        if block_dim is not None:
            module.options["block_dim"] = block_dim  # as wp.launch_tiled(..., block_dim=...) builds it
        ident = module.get_module_identifier(block_dim=module.options["block_dim"])
        for use_ptx in (True, False):
            started = time.perf_counter()
            (path,) = wp.compile_aot_module(module, arch=args.arch, module_dir=root / ident, use_ptx=use_ptx)
            print(f"{label}: {path.relative_to(args.out)} ({time.perf_counter() - started:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
