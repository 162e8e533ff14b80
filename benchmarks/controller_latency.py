"""Latency of one GenericController step next to pytorch_mppi 0.9 on the same Neural ODE, in one run.

Our step = sample (SBMPC) + rollout + cost + adaptive-CBF filter + reciprocal mapping + mean update; the
peer is ``pytorch_mppi.MPPI.command`` with no safety filter. Both roll out the same ``control.node.NeuralODE``
(n = 10, m = 4 like the arm, MLP 3 x 128 tanh, built-in RK4, dt = 1/32 s) with K samples over H = 20 steps,
float32, inside ``torch.inference_mode`` (research/peers-control.md: pytorch_mppi builds autograd graphs
otherwise). Settings follow the peer figures: sigma = 0.5 per input, lambda = 1, |u| <= 1, quadratic
tracking cost.

Harness: for each (device, K) the variants run round-robin, one step each in turn, so load drift hits them
alike; the plant (the same Neural ODE) is advanced between steps, untimed. Before each block the script
waits (up to ``--max-wait``) until other processes use less than ``--idle-threshold`` of the CPU, and it
records the share they used during the block (research/peers-control.md: timings on a shared 2-core box
mean little without it).

Prints one JSON line per configuration (device, K, variant) with the median and p90 step time in ms, the
peer's, and the ratio ours / pytorch_mppi. Needs ``pip install pytorch_mppi==0.9.1``.

Usage::

    python benchmarks/controller_latency.py                       # CPU (2 threads), CUDA too if present
    python benchmarks/controller_latency.py --devices cpu --K 256 1024 --steps 20 --json out/latency.jsonl
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from node_rollout import tile_label, tile_setting  # noqa: E402 (beside this script)

from control.controller import CUDAGraphRollout, GenericController  # noqa: E402
from control.costs import QuadraticCost  # noqa: E402
from control.safety import AdaptiveCBF, OutsideSpheres, StateBox  # noqa: E402
from control.sbmpc import SBMPC  # noqa: E402
from control.tile_rollout import TileRollout  # noqa: E402

STATE_DIM, ACTION_DIM = 10, 4  # arm-like dimensions
DT = 1.0 / 32.0  # [s]; a power of two, as in the peer figures
SIGMA, LAMBDA, U_MAX = 0.5, 1.0, 1.0  # research/peers-control.md, "How it was measured"


def neural_ode(device: str):
    """The Neural ODE both controllers roll out: control.node when present, else an equivalent local one."""
    torch.manual_seed(0)
    try:
        from control.node import NeuralODE
    except ImportError:  # only while control/node.py does not exist yet
        model, source = _LocalRK4MLP(STATE_DIM, ACTION_DIM, dt=DT), "local RK4 MLP (control.node missing)"
    else:
        model = NeuralODE(STATE_DIM, ACTION_DIM, dt=DT, hidden=(128, 128, 128), solver="rk4")
        source = "control.node.NeuralODE"
    model = model.to(device).eval()
    for p in model.parameters():
        p.requires_grad_(False)  # a frozen model; inference_mode alone would do for our step
    return model, source


class _LocalRK4MLP(torch.nn.Module):
    """dx/dt = MLP(x, u) (3 x 128 tanh), classic RK4 with the input held over dt."""

    def __init__(self, state_dim, action_dim, *, dt):
        super().__init__()
        self.state_dim, self.action_dim, self.dt = state_dim, action_dim, dt
        w = (state_dim + action_dim, 128, 128, 128, state_dim)
        layers = []
        for i in range(4):
            layers += [torch.nn.Linear(w[i], w[i + 1])] + ([torch.nn.Tanh()] if i < 3 else [])
        self.mlp = torch.nn.Sequential(*layers)

    def _f(self, x, u):
        return self.mlp(torch.cat((x, u), -1))

    def step(self, x, u):
        h = self.dt
        k1 = self._f(x, u)
        k2 = self._f(x + 0.5 * h * k1, u)
        k3 = self._f(x + 0.5 * h * k2, u)
        k4 = self._f(x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)

    def rollout(self, x0, U):
        out, x = [], x0
        for k in range(U.shape[1]):
            x = self.step(x, U[:, k])
            out.append(x)
        return torch.stack(out, 1)


def ours(model, device, K, H, *, rollout: str = "torch", graph_period: bool = False, tile=(8, 256, False)):
    """GenericController = SBMPC + adaptive CBF (box on every state, a sphere on the tip) + mapping.

    ``rollout``: ``"torch"`` (the model's own rollout), ``"cuda_graph"`` (it, replayed as one CUDA graph)
    or ``"tile"`` (:class:`control.tile_rollout.TileRollout`, one fused kernel, ``tile`` = (samples per
    block, threads per block, cuBLASDx)); ``graph_period``: the whole period replayed as one CUDA graph
    (``GenericController(cuda_graph=True)``).
    """
    ref = torch.full((STATE_DIM,), 0.5)
    cost = QuadraticCost(state_weight=1.0, action_weight=0.01, reference=ref.numpy())
    sampler = SBMPC(
        model,
        cost,
        horizon=H,
        samples=K,
        lambda_=LAMBDA,
        noise_sigma=SIGMA,
        action_low=-U_MAX,
        action_high=U_MAX,
        generator=torch.Generator(device).manual_seed(0),
    )
    safe = StateBox(np.full(STATE_DIM, -5.0), np.full(STATE_DIM, 5.0)) & OutsideSpheres(
        [[0.3, 0.3, 0.3]], 0.1, indices=(0, 1, 2)
    )
    cbf = AdaptiveCBF(safe, gamma=0.2, eps=0.01 * np.arange(1, H + 1))
    if rollout == "cuda_graph":
        rollout_model = CUDAGraphRollout(model, samples=K, horizon=H, device=device)
    elif rollout == "tile":
        rows, threads, mathdx = tile
        rollout_model = TileRollout(model, samples_per_block=rows, block_dim=threads, mathdx=mathdx)
    else:
        rollout_model = model
    ctrl = GenericController(rollout_model, sampler, cbf, synchronize_timings=False, cuda_graph=graph_period)
    ctrl.reset(0)
    return ctrl


def peer(model, device, K, H):
    """pytorch_mppi.MPPI on the same model's one-period step and the same cost, no safety filter."""
    from pytorch_mppi import MPPI

    ref = torch.full((STATE_DIM,), 0.5, device=device)
    # The model's bare RK4 step: our rollout checks its inputs once per horizon, so the peer gets the step
    # without the per-call checks of the public NeuralODE.step.
    step = getattr(model, "_step", model.step)

    def running_cost(x, u):
        return ((x - ref) ** 2).sum(-1) + 0.01 * (u**2).sum(-1)

    return MPPI(
        step,
        running_cost,
        STATE_DIM,
        noise_sigma=SIGMA**2 * torch.eye(ACTION_DIM, device=device),
        num_samples=K,
        horizon=H,
        device=device,
        lambda_=LAMBDA,
        u_min=torch.full((ACTION_DIM,), -U_MAX, device=device),
        u_max=torch.full((ACTION_DIM,), U_MAX, device=device),
    )


class _CpuShare:
    """Share of the whole machine's CPU used by processes other than this one (Linux /proc; else None)."""

    def _read(self):
        try:
            with open("/proc/stat") as f:
                fields = [int(v) for v in f.readline().split()[1:]]
            with open("/proc/self/stat") as f:
                mine = f.read().rsplit(")", 1)[1].split()
            return sum(fields), sum(fields) - fields[3] - fields[4], int(mine[11]) + int(mine[12])
        except (OSError, ValueError, IndexError):
            return None

    def __enter__(self):
        self.start = self._read()
        return self

    def __exit__(self, *exc):
        end = self._read()
        if self.start is None or end is None or end[0] == self.start[0]:
            self.value = None
        else:
            total, busy, mine = (e - s for e, s in zip(end, self.start, strict=True))
            self.value = round(max(0.0, (busy - mine) / total), 3)


def wait_for_idle(threshold: float, max_wait_s: float) -> tuple[float, float | None]:
    """Wait until other processes use less than ``threshold`` of the CPU (1 s windows), at most ``max_wait_s``.

    Returns:
        ``(seconds waited, others' share in the last window)``.
    """
    start = time.perf_counter()
    share = None
    while True:
        with _CpuShare() as probe:
            time.sleep(1.0)
        share = probe.value
        waited = time.perf_counter() - start
        if share is None or share < threshold or waited >= max_wait_s:
            return round(waited, 1), share


def _percentiles(ms):
    return statistics.median(ms), float(np.percentile(ms, 90))


def bench(
    device: str, K: int, H: int, steps: int, warmup: int, idle: tuple[float, float], tiles=((8, 256, False),)
) -> list[dict]:
    model, source = neural_ode(device)
    variants = {"ours": ours(model, device, K, H)}
    tile_of = {}  # variant -> its TileRollout setting
    if device.startswith("cuda"):  # on the CPU the tile kernel runs on one thread: a test path there
        variants["ours+cuda_graph"] = ours(model, device, K, H, rollout="cuda_graph")
        variants["ours+graph"] = ours(model, device, K, H, graph_period=True)
        for tile in tiles:  # named ours+tile(ROWSxTHREADS[:scalar]) when there are several settings
            setting = tile_label(tile)
            label = "" if len(tiles) == 1 else f"({setting})"
            tile_of[f"ours+tile{label}"] = tile_of[f"ours+tile{label}+graph"] = setting
            variants[f"ours+tile{label}"] = ours(model, device, K, H, rollout="tile", tile=tile)
            variants[f"ours+tile{label}+graph"] = ours(
                model, device, K, H, rollout="tile", graph_period=True, tile=tile
            )
    mppi = peer(model, device, K, H)
    cuda = device.startswith("cuda")
    x0 = torch.zeros(STATE_DIM, device=device)
    states = {name: x0.clone() for name in [*variants, "pytorch_mppi"]}
    times = {name: [] for name in states}
    stages = {name: [] for name in variants}

    def plant(x, u):
        with torch.inference_mode():
            return model.step(x[None], torch.as_tensor(u, dtype=x.dtype, device=device)[None])[0]

    failed = []
    for name, ctrl in list(variants.items())[1:]:  # a variant that cannot run here is reported, not fatal
        try:
            ctrl.step(x0)
            ctrl.reset(0)
        except Exception as error:  # noqa: BLE001 (kernel builds and graph captures can fail per card)
            del variants[name], states[name], times[name], stages[name]
            failed.append(
                {
                    "benchmark": "controller_latency",
                    "device": device,
                    "variant": name,
                    "K": K,
                    "error": f"{type(error).__name__}: {error}"[:500],
                }
            )
    waited_s, others_before = wait_for_idle(*idle)
    with _CpuShare() as load:
        for i in range(warmup + steps):
            for name, ctrl in variants.items():
                t = time.perf_counter()
                u, rec = ctrl.step(states[name])
                dt_ms = (time.perf_counter() - t) * 1e3
                states[name] = plant(states[name], u)
                if i >= warmup:
                    times[name].append(dt_ms)
                    stages[name].append(rec.timings)
            t = time.perf_counter()
            with torch.inference_mode():
                u = mppi.command(states["pytorch_mppi"]).cpu()  # the action leaves the device, as ours does
            if cuda:
                torch.cuda.synchronize(device)
            dt_ms = (time.perf_counter() - t) * 1e3
            states["pytorch_mppi"] = plant(states["pytorch_mppi"], u)
            if i >= warmup:
                times["pytorch_mppi"].append(dt_ms)

    peer_med, peer_p90 = _percentiles(times["pytorch_mppi"])
    rows = failed
    for name in variants:
        med, p90 = _percentiles(times[name])
        stage_med = {  # None for the stages a replayed period does not time one by one
            f: _median_or_none([getattr(s, f) for s in stages[name]])
            for f in ("sample_ms", "rollout_ms", "cost_ms", "filter_ms", "mapping_ms", "update_ms")
        }
        rows.append(
            {
                "benchmark": "controller_latency",
                "device": device,
                "device_name": torch.cuda.get_device_name(device) if cuda else platform.processor() or "cpu",
                "variant": name,
                "tile": tile_of.get(name),
                "K": K,
                "H": H,
                "n": STATE_DIM,
                "m": ACTION_DIM,
                "integrator": "rk4",
                "model": source,
                "threads": torch.get_num_threads(),
                "steps": steps,
                "median_ms": round(med, 3),
                "p90_ms": round(p90, 3),
                "pytorch_mppi_median_ms": round(peer_med, 3),
                "pytorch_mppi_p90_ms": round(peer_p90, 3),
                "ratio_median": round(med / peer_med, 3),
                "ratio_p90": round(p90 / peer_p90, 3),
                # Without per-stage synchronisation CUDA stage times are launch times, not kernel times.
                "stage_median_ms": stage_med,
                "stage_timings_synchronized": not cuda,
                "others_cpu": load.value,
                "others_cpu_before": others_before,
                "idle_wait_s": waited_s,
                "torch": torch.__version__,
                "pytorch_mppi": _version("pytorch_mppi"),
            }
        )
    return rows


def _median_or_none(values) -> float | None:
    med = statistics.median(values)
    return None if med != med else round(med, 3)


def _version(dist: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--K", type=int, nargs="+", default=[256, 1024, 4096], help="sample counts")
    parser.add_argument("--H", type=int, default=20, help="horizon [periods]")
    parser.add_argument("--steps", type=int, default=40, help="timed steps per variant")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps per variant first")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--devices", nargs="+", default=None, help="default: cpu, plus cuda:0 when available")
    parser.add_argument("--idle-threshold", type=float, default=0.10, help="others' CPU share to wait for")
    parser.add_argument("--max-wait", type=float, default=120.0, help="longest wait for idle, per block [s]")
    parser.add_argument("--json", type=Path, default=None, help="also append the JSON lines to this file")
    parser.add_argument(
        "--tile",
        type=lambda text: None if text == "none" else tile_setting(text),
        nargs="+",
        default=[(8, 256, False)],
        metavar="ROWSxTHREADS",
        help="TileRollout settings for the CUDA tile variants (candidates x threads per block[:scalar]); "
        "'none': no tile variants",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    devices = args.devices or (["cpu", "cuda:0"] if torch.cuda.is_available() else ["cpu"])
    out = None
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        out = args.json.open("a")
    try:
        for device in devices:
            for K in args.K:
                for row in bench(
                    device,
                    K,
                    args.H,
                    args.steps,
                    args.warmup,
                    (args.idle_threshold, args.max_wait),
                    tuple(t for t in args.tile if t),
                ):
                    line = json.dumps(row)
                    print(line, flush=True)
                    if out is not None:
                        out.write(line + "\n")
    finally:
        if out is not None:
            out.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
