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
