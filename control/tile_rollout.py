"""A Neural ODE rollout fused into one Warp tile kernel (docs/controller.md, "Fused rollout").

:meth:`control.node.NeuralODE.rollout` runs H x 4 RK4 stages of an MLP as separate torch operations: about
740 kernel launches for H = 20 and three hidden layers, each a few microseconds of launch cost on a GPU
while the work per launch (a 1024 x 128 x 128 product) is smaller still. :class:`TileRollout` runs the
same RK4 on the same folded layers (:meth:`~control.node.NeuralODE.folded_parameters`) in one kernel: each
thread block takes a group of candidates, loads every weight into shared memory once, and keeps the
candidates' states in a tile through all H steps; only the input's part of the first layer (one matrix
product for all steps) and the output's transpose run as torch operations. Three launches per rollout.

It is an inference path (no autograd): with gradients enabled and an input or a parameter that requires
them, :meth:`TileRollout.rollout` calls the model's own rollout, which records them.
"""

from __future__ import annotations

import functools

import torch

from control.dynamics import parameter_versions
from control.node import NeuralODE

__all__ = ["CPU_TILE_ARENA_BYTES", "TileRollout", "shared_memory_bytes"]


class TileRollout:
    """A :class:`control.dynamics.DynamicsModel` that rolls a :class:`~control.node.NeuralODE` out in one kernel.

    Args:
        model: a float32 NeuralODE with the built-in ``"rk4"`` solver, at least one hidden layer and all
            hidden layers of one width (the default ``(128, 128, 128)``).
        samples_per_block: candidates per thread block (tile rows), >= 1.
        block_dim: threads per block, a multiple of 32.
        mathdx: on CUDA, let Warp use cuBLASDx for the tile products (Warp's scalar tile GEMM otherwise;
            the CPU always uses the scalar one).

    The defaults (8 candidates and 256 threads a block, the scalar products) were the fastest of the
    settings measured on an H100 at K = 1024, H = 20 and the 3 x 128 MLP (docs/controller.md, "Fused
    rollout"); cuBLASDx was slower at every setting tried there.

    The model's parameters are folded when first needed and again whenever one of them or a normalisation
    buffer changed (torch's in-place version counters), so training the model in between stays visible.

    Raises:
        ValueError: for a model this kernel does not cover, or bad block settings.
    """

    def __init__(self, model: NeuralODE, *, samples_per_block: int = 8, block_dim: int = 256, mathdx: bool = False):
        if not isinstance(model, NeuralODE) or not model._foldable():
            raise ValueError(
                "TileRollout needs a NeuralODE with the built-in rk4 solver, its own MLP vector field and at "
                f"least one hidden layer, got {type(model).__name__}"
                + (f" with solver {model.solver!r} and hidden {model.hidden}" if isinstance(model, NeuralODE) else "")
            )
        if len(set(model.hidden)) != 1:
            raise ValueError(f"TileRollout needs hidden layers of one width, got hidden = {model.hidden}")
        if model.x_mean.dtype != torch.float32:
            raise ValueError(f"TileRollout runs float32 models, got {model.x_mean.dtype}")
        for name, v in (("samples_per_block", samples_per_block), ("block_dim", block_dim)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if block_dim % 32:
            raise ValueError(f"block_dim must be a multiple of 32, got {block_dim}")
        self.model = model
        self.state_dim, self.action_dim, self.dt = model.state_dim, model.action_dim, model.dt
        self.samples_per_block, self.block_dim, self.mathdx = samples_per_block, block_dim, bool(mathdx)
        self._folded_at: tuple | None = None
        self._weights: dict[str, torch.Tensor] = {}
        self._zero_offset: torch.Tensor | None = None
        self._fits: set[torch.device] = set()  # devices whose shared memory the block fits

    def _fold(self) -> dict[str, torch.Tensor]:
        versions = parameter_versions(self.model)
        if versions != self._folded_at:
            with torch.no_grad():
                f = self.model.folded_parameters()
                width = f.w_state.shape[1]
                self._weights = {
                    "w_state": f.w_state.contiguous(),
                    "w_action": f.w_action,
                    "b_first": f.b_first,
                    # stacked (layers * width, width) and (layers, width); one unused zero layer when
                    # there are none, so the kernel's tile shapes stay non-empty
                    "w_hidden": torch.cat([w for w, _ in f.hidden])
                    if f.hidden
                    else f.w_state.new_zeros((width, width)),
                    "b_hidden": torch.stack([b for _, b in f.hidden]) if f.hidden else f.w_state.new_zeros((1, width)),
                    "w_out": f.w_out.contiguous(),
                    "b_out": f.b_out.reshape(1, -1).contiguous(),
                }
            self._folded_at = versions
        return self._weights

    def rollout(self, x0, U, offset=None) -> torch.Tensor:
        """Predict ``X (K, H, n)`` from ``x0 (K, n)`` under ``U (K, H, m)``, as :meth:`NeuralODE.rollout` does.

        Args:
            x0: ``(K, n)`` initial states.
            U: ``(K, H, m)`` inputs, each held over one control period.
            offset: optional ``(K, n)`` constant added after every predicted step.

        Raises:
            ValueError: on shapes other than these.
        """
        model = self.model
        if torch.is_grad_enabled() and (
            any(p.requires_grad for p in model.parameters())
            or any(torch.is_tensor(v) and v.requires_grad for v in (x0, U, offset))
        ):
            return model.rollout(x0, U, offset)  # the differentiable path
        x, U, offset = model._rollout_inputs(x0, U, offset)
        K, H, m = U.shape
        n = self.state_dim
        if H == 0:
            return x.new_zeros((K, 0, n))
        self._check_shared_memory(x.device)
        with torch.no_grad():
            w = self._fold()
            tb = self.samples_per_block
            blocks = -(-K // tb)
            rows = blocks * tb  # padded to whole blocks; the padding rows are computed and dropped
            if rows != K:
                x, U = _pad_rows(x, rows), _pad_rows(U, rows)
                offset = None if offset is None else _pad_rows(offset, rows)
            if offset is None:
                offset = self._zeros(rows, x)
            # (rows, H * width): the input's part of the first layer, one product for all steps; the
            # kernel reads step k's columns [k * width, (k + 1) * width) and writes the states in place
            # of (rows, H, n) as (rows, H * n), so nothing is transposed.
            drive = torch.addmm(w["b_first"], U.reshape(rows * H, m), w["w_action"]).reshape(rows, -1)
            out = x.new_empty((rows, H, n))
            _launch(
                kernel=_kernel(n, model.hidden[0], len(model.hidden) - 1, tb, self.mathdx),
                blocks=blocks,
                block_dim=self.block_dim,
                tensors=(
                    x.contiguous(),
                    drive,
                    offset.contiguous(),
                    w["w_state"],
                    w["w_hidden"],
                    w["b_hidden"],
                    w["w_out"],
                    w["b_out"],
                ),
                out=out.reshape(rows, H * n),
                horizon=H,
                substeps=model.substeps,
                step=model.dt / model.substeps,
            )
            return out if rows == K else out[:K]

    def shared_memory_bytes(self) -> int:
        """Shared memory one thread block of the kernel asks for [bytes] (see :func:`shared_memory_bytes`)."""
        m = self.model
        return shared_memory_bytes(m.state_dim, m.hidden[0], len(m.hidden) - 1, self.samples_per_block)

    def _check_shared_memory(self, device: torch.device) -> None:
        if device in self._fits:
            return
        if device.type == "cuda":
            limit = torch.cuda.get_device_properties(device).shared_memory_per_block_optin
            where = f"a block on {torch.cuda.get_device_name(device)}"
        else:
            limit, where = CPU_TILE_ARENA_BYTES, "Warp's CPU tile arena"
        need = self.shared_memory_bytes()
        if need > limit:
            raise ValueError(
                f"samples_per_block = {self.samples_per_block} with hidden width {self.model.hidden[0]} needs "
                f"{need} bytes of shared memory, more than the {limit} of {where}; use fewer samples_per_block"
            )
        self._fits.add(device)

    def _zeros(self, rows: int, like: torch.Tensor) -> torch.Tensor:
        """A cached zero offset of ``rows`` rows (one allocation, not one memset per rollout)."""
        z = self._zero_offset
        if z is None or z.shape[0] != rows or z.device != like.device:
            z = self._zero_offset = like.new_zeros((rows, self.state_dim))
        return z


CPU_TILE_ARENA_BYTES = 256 * 1024
"""Warp 1.19's per-block shared-memory arena for tile kernels on the CPU [bytes]."""


def shared_memory_bytes(state_dim: int, width: int, hidden_count: int, rows: int) -> int:
    """Shared memory one block of the rollout kernel asks for [bytes], float32.

    The weights (``n w + max(L, 1) w^2 + max(L, 1) w + w n + n`` values, the hidden ones stacked), plus per
    candidate row six tiles of width ``w`` and three of width ``n`` (the temporaries of one RK4 stage),
    plus 8 bytes. It is the figure Warp 1.19's sm_90 build reports for n = 10, w = 128, L = 2 at 8 and 16
    rows (167920 and 193456 bytes; tests/softsim/test_cuda_codegen.py checks it).
    """
    layers = max(1, hidden_count)
    weights = state_dim * width + layers * width * width + layers * width + width * state_dim + state_dim
    return 4 * (weights + rows * (6 * width + 3 * state_dim)) + 8


def _pad_rows(t: torch.Tensor, rows: int) -> torch.Tensor:
    out = t.new_zeros((rows, *t.shape[1:]))
    out[: t.shape[0]] = t
    return out


def _launch(*, kernel, blocks, block_dim, tensors, out, horizon, substeps, step) -> None:
    import warp as wp

    device = tensors[0].device
    wp_device = wp.device_from_torch(device)
    stream = wp.stream_from_torch(device) if device.type == "cuda" else None
    arrays = [wp.from_torch(t) for t in (*tensors, out)]
    wp.launch_tiled(
        kernel,
        dim=[blocks],
        inputs=[*arrays[:-1], horizon, substeps, 4, float(step)],
        outputs=[arrays[-1]],
        block_dim=block_dim,
        device=wp_device,
        stream=stream,
    )
    if device.type == "cpu":
        wp.synchronize_device(wp_device)  # torch reads the result next; CPU launches are already ordered


@functools.cache
def _kernel(state_dim: int, width: int, hidden_count: int, rows: int, mathdx: bool):
    """The RK4 rollout kernel for one (n, width, hidden-to-hidden layer count, rows per block).

    Tile shapes are compile-time constants in Warp, so each shape gets its own kernel (and module); the
    horizon, substeps and step length are run-time arguments.
    """
    import warp as wp

    wp.init()
    n_ = wp.constant(state_dim)
    w_ = wp.constant(width)
    l_ = wp.constant(hidden_count)
    lw_ = wp.constant(max(1, hidden_count) * width)
    lb_ = wp.constant(max(1, hidden_count))
    tb_ = wp.constant(rows)
    f32 = wp.float32

    @wp.kernel(module="unique", enable_backward=False, module_options={"enable_mathdx_gemm": mathdx})
    def rk4_rollout(
        x0: wp.array2d(dtype=f32),
        drive: wp.array2d(dtype=f32),
        offset: wp.array2d(dtype=f32),
        w_state: wp.array2d(dtype=f32),
        w_hidden: wp.array2d(dtype=f32),
        b_hidden: wp.array2d(dtype=f32),
        w_out: wp.array2d(dtype=f32),
        b_out: wp.array2d(dtype=f32),
        horizon: int,
        substeps: int,
        stages: int,
        h: f32,
        states: wp.array2d(dtype=f32),
    ):
        # Classic RK4 on f(x, u) = tanh(...tanh(x Wx + c_k) W2 + b2 ...) W_out + b_out, u held over the
        # period so c_k = u_k Wu + b1 is shared by the four stages (control/node.py, _rollout_folded).
        row = wp.tid() * tb_
        x = wp.tile_load(x0, shape=(tb_, n_), offset=(row, 0))
        d = wp.tile_load(offset, shape=(tb_, n_), offset=(row, 0))
        wx = wp.tile_load(w_state, shape=(n_, w_), storage="shared")
        wh = wp.tile_load(w_hidden, shape=(lw_, w_), storage="shared")
        bh = wp.tile_load(b_hidden, shape=(lb_, w_), storage="shared")
        wo = wp.tile_load(w_out, shape=(w_, n_), storage="shared")
        bo = wp.tile_broadcast(wp.tile_load(b_out, shape=(1, n_), storage="shared"), shape=(tb_, n_))
        half = f32(0.5) * h
        sixth = h / f32(6.0)
        for k in range(horizon):
            c = wp.tile_load(drive, shape=(tb_, w_), offset=(row, k * w_))
            for _s in range(substeps):
                z = x
                acc = wp.tile_zeros(shape=(tb_, n_), dtype=f32)
                # k1..k4. A run-time trip count keeps the loop rolled: unrolled, each stage's temporaries
                # would take their own shared memory (4 x about 3 KiB per candidate row, beside 139 KiB of
                # weights for 3 x 128, against 227 KiB a block on an H100).
                for stage in range(stages):
                    a = wp.tile_map(wp.tanh, wp.tile_matmul(z, wx) + c)
                    for layer in range(l_):
                        b = wp.tile_broadcast(wp.tile_view(bh, offset=(layer, 0), shape=(1, w_)), shape=(tb_, w_))
                        a = wp.tile_map(
                            wp.tanh, wp.tile_matmul(a, wp.tile_view(wh, offset=(layer * w_, 0), shape=(w_, w_))) + b
                        )
                    slope = wp.tile_matmul(a, wo) + bo
                    acc = acc + wp.where(stage == 0 or stage == 3, f32(1.0), f32(2.0)) * slope
                    z = x + wp.where(stage == 2, h, half) * slope
                x = x + sixth * acc
            x = x + d
            wp.tile_store(states, x, offset=(row, k * n_))

    return rk4_rollout
