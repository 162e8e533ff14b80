"""How the arm's data-generation excitation sets the learned model's accuracy (docs/learning.md, "Excitation").

Generates a store with the arm entry's slew limit, shortest hold and randomisation replaced
(:func:`softsim.arm.sweep.excitation_entry`), trains a small Neural ODE on it with a short curriculum and
prints one JSON line: the largest one-period tip move in the data and the held-out open-loop tip RMSE at
0.02 s and 1 s. The defaults are the settings of the table in docs/learning.md (200 episodes of 10 s,
a 128 x 128 network, one epoch per stage of the 1/5/20/50 curriculum, about 2.5 minutes on a 2-core CPU)::

    python benchmarks/arm_excitation.py --slew 2 --hold-min 0.2 --youngs-spread 0.25 --slack-max 3e-3 \\
        --out /tmp/excitation

A rerun with the same arguments and ``--out`` reuses the store (generation resumes where it stopped).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from softsim.arm import datagen as arm_datagen  # noqa: E402
from softsim.arm.sweep import excitation_entry  # noqa: E402


def main(argv=None) -> int:
    import torch

    from control.training import load_trajectories, train
    from scenes.arm_model import tip_rmse
    from softsim.datagen import generate

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="directory of the store and the checkpoint")
    parser.add_argument("--slew", type=float, default=arm_datagen.COMMAND_RATE_LIMIT, help="slew limit [rad/s]")
    parser.add_argument("--hold-min", type=float, default=arm_datagen.EXCITATION_HOLD[0], help="shortest hold [s]")
    parser.add_argument("--youngs-spread", type=float, default=None, help="E within +- this fraction")
    parser.add_argument("--slack-max", type=float, default=None, help="slack range 0..this [m]")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seconds", type=float, default=10.0, help="episode length [s]")
    parser.add_argument("--epochs", type=int, default=1, help="epochs per curriculum stage")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    entry = excitation_entry(
        slew=args.slew, hold_min=args.hold_min, youngs_spread=args.youngs_spread, slack_max=args.slack_max
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = out / "sim.zarr"
    start = time.perf_counter()
    generate(
        entry,
        episodes=args.episodes,
        seconds=args.seconds,
        out=store,
        seed=args.seed,
        world_count=50,
        device=args.device,
    )
    generated = time.perf_counter()
    trajectories, _, _ = load_trajectories(store)
    move = max(float(np.linalg.norm(np.diff(tr.states[:, :3], axis=0), axis=1).max()) for tr in trajectories)
    result = train(
        store,
        out=out / "model.pt",
        epochs=args.epochs,
        horizons=(1, 5, 20, 50),
        hidden=(128, 128),
        seed=args.seed,
        device=args.device,
        log=lambda line: print(line, file=sys.stderr, flush=True),
    )
    rmse = tip_rmse(result.horizon_rmse, entry.control_dt, times=(0.02, 1.0))
    print(
        json.dumps(
            {
                "slew_rad_s": args.slew,
                "hold_min_s": args.hold_min,
                "youngs_spread": args.youngs_spread,
                "slack_max_m": args.slack_max,
                "episodes": args.episodes,
                "largest_period_move_mm": 1e3 * move,
                "tip_rmse_mm": {f"{t:g} s": 1e3 * v for t, v in rmse.items()},
                "datagen_wall_s": generated - start,
                "train_wall_s": time.perf_counter() - generated,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
