"""Robustness sweep of the arm's data-generation excitation.

Runs the episodes :func:`softsim.datagen.generate` would draw for the arm (same seeds, parameter draws and
inputs), at a chosen slew limit, hold range and randomisation, with the plant's tip-speed bound off, and
reports for every episode the largest one-period tip move and the largest element angular velocity: the
two figures that show a rod running away (docs/rod.md, item 6) before anything turns NaN.

    python -m softsim.arm.sweep --episodes 200 --slew 18.85 --hold-min 0.1 --youngs-spread 0.25 \\
        --slack-max 3e-3 --seed 0          # the excitation that once flipped a rod (docs/learning.md)

Prints one line per flagged episode (largest move above ``--flag``), a summary per batch, and a final JSON
line with the worst figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from softsim.arm import datagen as arm_datagen
from softsim.arm.plant import MAX_TIP_SPEED
from softsim.datagen import draw_episode
from softsim.params import check_nonnegative, check_positive


@dataclasses.dataclass(frozen=True)
class EpisodeExtremes:
    """The largest motions of one episode."""

    index: int
    largest_move: float
    """Largest tip displacement over one control period [m]."""
    period: int
    """Control period (0-based) of that move."""
    largest_angular_velocity: float
    """Largest |omega| component of any element over the episode [rad/s]."""
    largest_tension: float
    """Largest tendon tension over the episode [N]."""
    parameters: dict


def excitation_entry(
    *,
    slew: float = arm_datagen.COMMAND_RATE_LIMIT,
    hold_min: float = arm_datagen.EXCITATION_HOLD[0],
    youngs_spread: float | None = None,
    slack_max: float | None = None,
    max_tip_speed: float | None = MAX_TIP_SPEED,
):
    """The arm's registry entry with another excitation: slew limit, shortest hold and randomisation.

    Args:
        slew: command slew limit [rad/s], > 0.
        hold_min: shortest hold [s], > 0 (the longest stays ``EXCITATION_HOLD[1]``).
        youngs_spread: Young's modulus drawn within +- this fraction of the default, in [0, 1); ``None``
            keeps ``PARAMETER_RANGES``.
        slack_max: tendon slack drawn in [0, slack_max] [m]; ``None`` keeps ``PARAMETER_RANGES``.
        max_tip_speed: the plant's tip-speed bound [m/s] (``None``: off, to measure a runaway rod).
    """
    check_positive("slew", slew, "rad/s")
    check_positive("hold_min", hold_min, "s")
    ranges = dict(arm_datagen.PARAMETER_RANGES)
    if youngs_spread is not None:
        if not check_nonnegative("youngs_spread", youngs_spread, "1") < 1.0:
            raise ValueError(f"youngs_spread = {youngs_spread!r} is outside the allowed range [0, 1)")
        e = arm_datagen.CONFIG.youngs_modulus
        ranges["youngs_modulus"] = ((1.0 - youngs_spread) * e, (1.0 + youngs_spread) * e)
    if slack_max is not None:
        ranges["tendon_slack"] = (0.0, check_nonnegative("slack_max", slack_max, "m"))
    return dataclasses.replace(
        arm_datagen.make_entry(parameter_ranges=ranges, max_tip_speed=max_tip_speed),
        act_rate_limit=slew,
        excitation_hold=(hold_min, arm_datagen.EXCITATION_HOLD[1]),
    )


def sweep_batch(entry, *, seed: int, indices, seconds: float, device: str | None = None) -> list[EpisodeExtremes]:
    """Simulate episodes ``indices`` of ``entry``'s excitation in one batch and return their extremes.

    Args:
        entry: an arm :class:`softsim.datagen.RobotEntry`, e.g. ``make_entry(max_tip_speed=None)``
            (:func:`softsim.arm.datagen.make_entry`), so that a runaway rod is measured, not refused.
        seed: the store seed whose episodes are replayed.
        indices: episode indices.
        seconds: episode length [s], > 0.
        device: Warp device.
    """
    check_positive("seconds", seconds, "s")
    indices = list(indices)
    steps = round(seconds / entry.control_dt)
    draws = [draw_episode(entry, seed, i, steps + 1) for i in indices]
    params = {k: np.array([d[0][k] for d in draws]) for k in sorted(entry.parameter_ranges)}
    act = np.stack([d[1] for d in draws])
    plant = entry.make_plant(len(indices), params, seed, device)
    tip = plant.reset()[:, :3].copy()
    move = np.zeros((steps, len(indices)))
    omega = np.zeros(len(indices))
    tension = np.zeros(len(indices))
    for k in range(steps):
        nxt = plant.step(act[:, k])[:, :3].copy()
        move[k] = np.linalg.norm(nxt - tip, axis=1)
        tip = nxt
        omega = np.fmax(omega, np.abs(plant.state.element_angular_velocity.numpy()).max(axis=(1, 2)))
        tension = np.fmax(tension, plant.state.tendon_tension.numpy().max(axis=1))
    out = []
    for b, i in enumerate(indices):
        k = int(np.argmax(move[:, b]))
        out.append(
            EpisodeExtremes(
                index=i,
                largest_move=float(move[k, b]),
                period=k,
                largest_angular_velocity=float(omega[b]),
                largest_tension=float(tension[b]),
                parameters={n: float(v[b]) for n, v in params.items()},
            )
        )
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m softsim.arm.sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seconds", type=float, default=10.0, help="episode length [s]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--world-count", type=int, default=50, help="episodes per batch")
    parser.add_argument(
        "--slew",
        type=float,
        default=arm_datagen.COMMAND_RATE_LIMIT,
        help="command slew limit [rad/s] (default: the excitation's)",
    )
    parser.add_argument(
        "--hold-min",
        type=float,
        default=arm_datagen.EXCITATION_HOLD[0],
        help="shortest hold [s] (default: the excitation's)",
    )
    parser.add_argument(
        "--youngs-spread", type=float, default=None, help="E range +- this fraction (default: PARAMETER_RANGES)"
    )
    parser.add_argument("--slack-max", type=float, default=None, help="slack range 0..this [m] (default: ditto)")
    parser.add_argument("--flag", type=float, default=0.05, help="print episodes moving more than this [m]")
    parser.add_argument("--device", default=None)
    args = parser.parse_args(argv)
    check_nonnegative("--flag", args.flag, "m")
    entry = excitation_entry(
        slew=args.slew,
        hold_min=args.hold_min,
        youngs_spread=args.youngs_spread,
        slack_max=args.slack_max,
        max_tip_speed=None,
    )
    start = time.perf_counter()
    everything: list[EpisodeExtremes] = []
    for first in range(0, args.episodes, args.world_count):
        batch = range(first, min(first + args.world_count, args.episodes))
        found = sweep_batch(entry, seed=args.seed, indices=batch, seconds=args.seconds, device=args.device)
        everything += found
        for ep in found:
            if ep.largest_move > args.flag:
                print(
                    f"episode {ep.index}: {1e3 * ep.largest_move:.1f} mm in period {ep.period} "
                    f"(t = {(ep.period + 1) * entry.control_dt:.2f} s), |omega| up to "
                    f"{ep.largest_angular_velocity:.0f} rad/s, tension up to {ep.largest_tension:.1f} N, "
                    + " ".join(f"{n}={v:.4g}" for n, v in ep.parameters.items()),
                    flush=True,
                )
        print(
            f"episodes {batch.start}-{batch.stop - 1}: largest move "
            f"{1e3 * max(ep.largest_move for ep in found):.1f} mm, largest |omega| "
            f"{max(ep.largest_angular_velocity for ep in found):.0f} rad/s "
            f"({time.perf_counter() - start:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
    worst = max(everything, key=lambda ep: ep.largest_move)
    spin = max(everything, key=lambda ep: ep.largest_angular_velocity)
    print(
        json.dumps(
            {
                "episodes": len(everything),
                "seed": args.seed,
                "slew_rad_s": args.slew,
                "largest_move_m": worst.largest_move,
                "largest_move_episode": worst.index,
                "largest_angular_velocity_rad_s": spin.largest_angular_velocity,
                "largest_angular_velocity_episode": spin.index,
                "wall_s": time.perf_counter() - start,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
