"""Every Warp kernel module compiles for CUDA on a machine without a GPU.

Warp generates CUDA C++ for a module and compiles it with the NVRTC built into warp-lang, which needs no
driver or device. Compiling each kernel module for sm_90 (H100 / H200) to PTX here catches CUDA-only
code-generation errors (a CPU-only native function, a type that only the CPU path accepts) in CI, where
the `gpu` tests never run. The fish module takes about two minutes of NVRTC time on the 2-core machine.
"""

import importlib
import re

import pytest
import warp as wp

MODULES = ["softsim.arm.kernels", "softsim.fish.kernels", "softsim.cockroach.kernels"]


@pytest.mark.parametrize("name", MODULES)
def test_kernel_module_compiles_to_ptx_for_sm90(name, tmp_path):
    wp.init()
    module = importlib.import_module(name)
    paths = wp.compile_aot_module(module, arch=90, module_dir=tmp_path, use_ptx=True)
    assert len(paths) == 1 and paths[0].suffix == ".ptx"
    ptx = paths[0].read_bytes().decode("ascii", errors="replace")
    assert ".target sm_90" in ptx
    # every kernel of the module has its forward entry point in it
    kernels = [k for k in vars(module).values() if isinstance(k, wp.Kernel)]
    assert kernels
    for kernel in kernels:
        assert re.search(rf"\.entry {re.escape(kernel.key)}_[0-9a-f]+_cuda_kernel_forward\(", ptx), kernel.key


# An H100's or H200's largest shared-memory allocation per block (the opt-in maximum, 227 KiB).
SM90_MAX_SHARED_BYTES = 227 * 1024


@pytest.mark.parametrize(
    ("rows", "block_dim", "mathdx"),
    # TileRollout's default (8 x 256, scalar products), and cuBLASDx (40-90 s of LTO builds at 256 threads
    # here, about 4 minutes at 64: built by hand for 64, 167920 bytes as here)
    [(8, 256, False), (16, 128, False), pytest.param(8, 256, True, id="8-256-cublasdx")],
)
def test_tile_rollout_kernel_compiles_for_sm90_within_shared_memory(rows, block_dim, mathdx, tmp_path):
    """The fused Neural ODE rollout (control.tile_rollout) at the benchmark's 3 x 128 MLP, n = 10: its
    CUDA build for a block of ``block_dim`` threads succeeds (with cuBLASDx too) and asks for less shared
    memory than a block may have."""
    import json

    from control.tile_rollout import _kernel, shared_memory_bytes

    wp.init()
    kernel = _kernel(10, 128, 2, rows, mathdx)
    default = kernel.module.options["block_dim"]
    kernel.module.options["block_dim"] = block_dim  # as wp.launch_tiled(..., block_dim=...) builds it
    try:
        paths = wp.compile_aot_module(kernel.module, arch=90, module_dir=tmp_path, use_ptx=True)
    finally:
        kernel.module.options["block_dim"] = default
    assert len(paths) == 1 and ".target sm_90" in paths[0].read_text(errors="replace")
    (meta,) = tmp_path.glob("*.meta")
    (smem,) = json.loads(meta.read_text()).values()
    # the weights alone are 139 KiB: (10 x 128 + 2 x 128 x 128 + 128 x 10 + 2 x 128 + 10) float32
    assert 139 * 1024 < smem <= SM90_MAX_SHARED_BYTES, smem
    assert smem == shared_memory_bytes(10, 128, 2, rows)  # the figure TileRollout checks before a launch
