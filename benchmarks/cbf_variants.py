"""The arm-square scene under filter variants and lab conditions: one JSON line per (variant, controller).

Each variant is a set of ``name=value`` overrides of the scene's ``SquareTask`` (``tube_radius``, ``side``,
``lap_time``), ``TrialConfig`` (``camera_latency``, ``camera_noise``, ``spread``) and ``ControllerConfig``
(``cbf_form``, ``check_horizon``, ``fallback``, ``fallback_tolerance``, ...), separated by commas, plus
``controllers=a+b``. Lines already in ``--out`` for the same variant, trials and seed are skipped, so an
interrupted sweep resumes::

    python benchmarks/cbf_variants.py --trials 10 --seed 0 --out runs/cbf.jsonl \\
        "tube_radius=0.005" "tube_radius=0.005,cbf_form=paper,controllers=sbmpc-cbf"

Each line: the variant, the controller, its overall metrics (TSF min [mm], tracking RMSE [mm], violating
periods and trials, interventions, fallbacks, degraded periods), the wall time and the versions.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenes import arm_square as sq  # noqa: E402

_TARGETS = {
    "task": {f.name for f in dataclasses.fields(sq.SquareTask)},
    "trial": {f.name for f in dataclasses.fields(sq.TrialConfig)},
    "settings": {f.name for f in dataclasses.fields(sq.ControllerConfig)},
}


def _value(text: str):
    if text in ("true", "false"):
        return text == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return None if text == "none" else text


def parse_variant(text: str) -> dict:
    """``"tube_radius=0.005,cbf_form=paper"`` -> ``{"task": {...}, "trial": {...}, "settings": {...}, ...}``."""
    out: dict = {"task": {}, "trial": {}, "settings": {}, "controllers": list(sq.CONTROLLERS)}
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        if name == "controllers":
            out["controllers"] = value.split("+")
            continue
        where = [k for k, names in _TARGETS.items() if name in names]
        if not where:
            raise SystemExit(f"unknown setting {name!r} in variant {text!r}")
        out[where[0]][name] = _value(value)
    return out


def run_variant(text: str, *, trials: int, seed: int, device: str | None) -> list[dict]:
    """Run one variant; return its JSON lines."""
    from softsim.provenance import provenance

    v = parse_variant(text)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="softsim-cbf-") as tmp:
        report = sq.run_arm_square(
            trials=trials,
            out=tmp,
            seed=seed,
            device=device,
            task=sq.SquareTask(**v["task"]),
            trial_config=sq.TrialConfig(**v["trial"]),
            settings=sq.ControllerConfig(**v["settings"]),
            controllers=tuple(v["controllers"]),
            record=False,
            progress=False,
            log=None,
        )
    wall = time.perf_counter() - started
    lines = []
    for name, metrics in report["controllers"].items():
        lines.append(
            {
                "variant": text,
                "controller": name,
                "trials": trials,
                "seed": seed,
                "overall": metrics["overall"],
                "wall_s": wall,
                "provenance": provenance(report["provenance"]["device"]),
            }
        )
    return lines


def markdown_table(rows: list[dict]) -> str:
    """One row per (variant, controller): the overall metrics as docs/controller.md shows them."""
    head = (
        "| variant | controller | TSF min [mm] | tracking RMSE [mm] | violations | trials with a violation "
        "| interventions | fallbacks | degraded |\n|---|---|---:|---:|---:|---:|---:|---:|---:|"
    )
    lines = [head]
    for r in rows:
        o = r["overall"]
        lines.append(
            f"| `{r['variant']}` | {r['controller']} | {o['tsf_min_mm']:.2f} | {o['tracking_rmse_mm']:.2f} | "
            f"{o['violations']} | {o['violating_trials']}/{r['trials']} | {o['interventions']} | {o['fallbacks']} | "
            f"{o.get('degraded', 0)} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("variants", nargs="*", help="comma-separated overrides (module docstring)")
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default=None)
    parser.add_argument("--out", required=True, help="JSON-lines file to append to")
    parser.add_argument("--table", action="store_true", help="print the lines of --out as a markdown table")
    args = parser.parse_args(argv)
    if args.table:
        print(markdown_table([json.loads(line) for line in Path(args.out).read_text().splitlines()]))
        return 0
    import torch

    torch.set_num_threads(1)
    out = Path(args.out)
    done = set()
    if out.exists():
        for line in out.read_text().splitlines():
            row = json.loads(line)
            done.add((row["variant"], row["trials"], row["seed"]))
    for text in args.variants:
        parse_variant(text)  # refuse a typo before hours of runs
    for text in args.variants:
        if (text, args.trials, args.seed) in done:
            continue
        lines = run_variant(text, trials=args.trials, seed=args.seed, device=args.device)
        with out.open("a") as f:
            for line in lines:
                f.write(json.dumps(line) + "\n")
        for line in lines:
            o = line["overall"]
            print(
                f"{text:60s} {line['controller']:10s} TSF min {o['tsf_min_mm']:7.2f} mm  RMSE "
                f"{o['tracking_rmse_mm']:6.2f} mm  violations {o['violations']:5d} ({o['violating_trials']}/"
                f"{args.trials})  fallbacks {o.get('fallbacks', 0)}  {line['wall_s']:.0f} s",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
