"""Where one GenericController step's time goes on CUDA: device kernels, gaps between them, and the host.

For each (K, variant) of ``controller_latency.py`` asked for, the script steps the controller (same model,
cost and filter) a few times untimed, then ``--steps`` times under ``torch.profiler`` (CPU and CUDA
activity), and prints one JSON line with, per step (medians):

- ``step_ms``: the wall time of ``GenericController.step``;
- ``kernel_ms`` and ``kernels``: the summed duration and the count of the device kernels and copies it ran
  (graph-replayed ones included);
- ``device_span_ms``: first kernel start to last kernel end (``span - kernel`` is the device idle in
  between: launch latency and dependencies);
- ``top``: the kernels with the largest share of ``kernel_ms`` (name shortened, ms per step, count per
  step);
- ``host_us``: then, without the profiler, the median host time per step of the controller's own calls
  (state check, mismatch update, graph key, the replay with its graph launch and its wait for the device,
  decoding the read-back), in microseconds.

It is a diagnosis tool for the latency goal (docs/controller.md, "Latency on a GPU"); the figures to compare
with pytorch_mppi come from ``controller_latency.py``.

Usage::

    python benchmarks/controller_profile.py --K 1024 --tile 8x256:scalar 8x128 --steps 20
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from controller_latency import STATE_DIM, neural_ode, ours  # noqa: E402 (beside this script)
from node_rollout import tile_label, tile_setting  # noqa: E402


def _variants(model, device, K, H, tiles):
    out = {"ours+graph": ours(model, device, K, H, graph_period=True)}
    for tile in tiles:
        label = f"ours+tile({tile_label(tile)})+graph"
        out[label] = ours(model, device, K, H, rollout="tile", graph_period=True, tile=tile)
    return out


class _HostClock:
    """Wall time of named host calls of one controller, summed per step (microseconds)."""

    def __init__(self, ctrl):
        self.totals = collections.defaultdict(list)
        self._now = collections.defaultdict(float)
        self._restore = []  # (class, name, original) of the class methods wrapped
        self._wrap(ctrl, "_state", "state")
        if ctrl.safety_filter is not None:
            self._wrap(ctrl.safety_filter, "update", "mismatch_update")
        self._wrap(ctrl, "_replayable", "graph_key")
        self._wrap(ctrl, "_replay", "replay_total")
        self._wrap(ctrl, "_finish", "finish")
        self._wrap(torch.cuda.Stream, "synchronize", "wait_for_device", on_class=True)
        self._wrap(torch.cuda.CUDAGraph, "replay", "graph_launch", on_class=True)

    def _wrap(self, owner, name, label, on_class=False):
        inner = getattr(owner, name)
        clock = self

        def timed(*args, **kwargs):
            t = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                clock._now[label] += (time.perf_counter() - t) * 1e6

        if on_class:
            self._restore.append((owner, name, inner))
            setattr(owner, name, lambda self_, *a, **k: timed(self_, *a, **k))
        else:
            setattr(owner, name, timed)

    def close_step(self):
        for label, us in self._now.items():
            self.totals[label].append(us)
        self._now.clear()

    def restore(self):
        for owner, name, inner in self._restore:
            setattr(owner, name, inner)

    def medians(self) -> dict:
        return {label: round(statistics.median(v), 1) for label, v in self.totals.items()}


def host_breakdown(ctrl, steps: int) -> dict:
    """Median host time [us] per step of the controller's host-side calls (no profiler running)."""
    x = np.zeros(STATE_DIM)
    clock = _HostClock(ctrl)
    walls = []
    try:
        for _ in range(steps):
            t = time.perf_counter()
            ctrl.step(x)
            walls.append((time.perf_counter() - t) * 1e6)
            clock.close_step()
    finally:
        clock.restore()
    return {"step_us": round(statistics.median(walls), 1), **clock.medians()}


def profile_variant(ctrl, device: str, steps: int, warmup: int) -> dict:
    """Profile ``steps`` controller steps after ``warmup`` untimed ones (module docstring)."""
    from torch.profiler import ProfilerActivity, profile

    x = np.zeros(STATE_DIM)
    for _ in range(warmup):
        ctrl.step(x)
    torch.cuda.synchronize(device)
    walls = []
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        for _ in range(steps):
            t0 = time.perf_counter()
            ctrl.step(x)
            walls.append((time.perf_counter() - t0) * 1e3)
    device_events = [
        e
        for e in prof.events()
        if e.device_type == torch.autograd.DeviceType.CUDA and getattr(e, "time_range", None) is not None
    ]
    device_events.sort(key=lambda e: e.time_range.start)
    # every step runs the same device work, so the sorted events fall into ``steps`` equal runs
    per = len(device_events) // steps
    groups = [device_events[i * per : (i + 1) * per] for i in range(steps)] if per else []
    kernel_ms = [sum(e.time_range.elapsed_us() for e in g) / 1e3 for g in groups]
    span_ms = [(max(e.time_range.end for e in g) - g[0].time_range.start) / 1e3 for g in groups if g]
    by_name = collections.defaultdict(lambda: [0.0, 0])
    for e in device_events:
        by_name[e.name][0] += e.time_range.elapsed_us() / 1e3 / steps
        by_name[e.name][1] += 1 / steps
    top = sorted(by_name.items(), key=lambda kv: -kv[1][0])[:12]
    return {
        "step_ms": round(statistics.median(walls), 4),
        "kernel_ms": round(statistics.median(kernel_ms), 4),
        "device_span_ms": round(statistics.median(span_ms), 4),
        "kernels": round(len(device_events) / steps, 1),
        "top": [[name[:80], round(ms, 4), round(count, 1)] for name, (ms, count) in top],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--K", type=int, nargs="+", default=[1024], help="sample counts")
    parser.add_argument("--H", type=int, default=20, help="horizon [periods]")
    parser.add_argument("--steps", type=int, default=20, help="profiled steps per variant")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps per variant first")
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--tile", type=tile_setting, nargs="*", default=[(8, 256, False)], metavar="ROWSxTHREADS")
    args = parser.parse_args(argv)
    if not torch.device(args.device).type == "cuda":
        parser.error("controller_profile.py profiles CUDA steps; pass a CUDA --device")
    model, source = neural_ode(args.device)
    for K in args.K:
        for name, ctrl in _variants(model, args.device, K, args.H, args.tile).items():
            row = {"benchmark": "controller_profile", "device_name": torch.cuda.get_device_name(args.device)}
            row |= {"variant": name, "K": K, "H": args.H, "model": source}
            try:
                row |= profile_variant(ctrl, args.device, args.steps, args.warmup)
                row["host_us"] = host_breakdown(ctrl, args.steps)
            except Exception as error:  # noqa: BLE001 (a variant that cannot run on this card is reported)
                row["error"] = f"{type(error).__name__}: {error}"[:500]
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
