"""Tethered thrust of the fish against Lighthill's estimate, and its turn rate against the bias (docs/fish.md).

Holds the head in the rigid mount of ``FishConfig(tether=True)`` (models.md 2.4.4, U = 0) and prints, per
gait, the mean thrust on the mount over whole beats after the start-up, Lighthill's estimate
(m/2) mean(h_t^2) from the simulated trailing-edge velocity normal to the heading, their ratio, and the two
parts of the model's mean thrust: its trailing-edge term [1/2 m w^2 t - m u w n]_TE and the mean crossflow
and skin-friction force. Two tails: the default flexible one, and prescribed kinematics (joints stiffened to
100 N m/rad, a 1 ms servo whose 100 rad/s rate limit is never reached, dt = 80 us). Then the free fish's
yaw rate and speed against the bias for one gait (``--turn-amplitude``, ``--turn-frequency``, ``--biases``).
The tests are tests/softsim/test_fish_thrust.py. About 5 s on one core, plus the kernel build on a cold Warp
cache::

    python benchmarks/fish_thrust.py
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from softsim.fish import FishConfig, FishPlant, Model, Solver, body_kinematics  # noqa: E402
from softsim.fish.thrust import thrust_parts  # noqa: E402

RECORD_DT = 4.0e-3
PRESCRIBED = {
    "joint1_stiffness": 100.0,
    "joint2_stiffness": 100.0,
    "servo_time_constant": 1.0e-3,
    "servo_rate_limit": 100.0,
}


def tethered_thrust(amplitude, frequency, settle: float, window: float, dt: float, **overrides) -> dict:
    """Mean thrust of tethered fish over ``window`` seconds after ``settle``, and its parts (see module)."""
    amplitude, frequency = np.broadcast_arrays(np.atleast_1d(amplitude), np.atleast_1d(frequency))
    beats = frequency * window
    if not np.allclose(beats, np.round(beats)):
        raise ValueError(f"a window of {window} s holds no whole number of beats at {frequency} Hz")
    model = Model.from_config(FishConfig(tank_bounds=None, tether=True), world_count=frequency.size, **overrides)
    solver = Solver(model)
    s0, s1 = model.state(), model.state()
    control = model.control()
    control.set(amplitude, frequency, 0.0)
    solver.step(model, s0, s1, control, dt, round(settle / dt))
    s0, s1 = s1, s0
    records = []
    for _ in range(round(window / RECORD_DT)):
        solver.step(model, s0, s1, control, dt, round(RECORD_DT / dt))
        s0, s1 = s1, s0
        body = body_kinematics(model, s0)
        body["force"] = s0.tether_force.numpy().astype(np.float64)
        body["servo_rate"] = s0.servo_rate.numpy().astype(np.float64)
        records.append(body)
    body = {key: np.stack([r[key] for r in records], axis=1) for key in records[0]}

    heading = s0.joint_q.numpy().astype(np.float64)[:, 2]
    parts = thrust_parts(model, body, heading)
    rate_limit = np.broadcast_to(model.parameters["servo_rate_limit"], frequency.shape)
    return {
        "amplitude": amplitude,
        "frequency": frequency,
        "te_amplitude": parts["te_amplitude"],
        "fin_amplitude": 0.5 * np.ptp(parts["fin_angle"] - heading[:, None], axis=1),
        "thrust": parts["thrust"],
        "lighthill": parts["lighthill"],
        "te_term": parts["te_term"],
        "resistive": parts["resistive"],
        "saturated": np.abs(body["servo_rate"]).max(axis=1) >= rate_limit * (1.0 - 1e-6),
    }


def turn_rates(amplitude: float, frequency: float, biases) -> dict:
    """Yaw rate [rad/s] and speed [m/s] of the free fish over 3-8 s, one world per bias [rad]."""
    biases = np.asarray(biases, dtype=np.float64)
    plant = FishPlant(FishConfig(tank_bounds=None), world_count=biases.size)
    obs = [plant.reset()]
    action = np.stack([np.full(biases.size, amplitude), np.full(biases.size, frequency), biases], axis=1)
    obs += [plant.step(action) for _ in range(80)]
    obs = np.stack(obs, axis=1)
    return {
        "yaw_rate": (obs[:, 80, 2] - obs[:, 30, 2]) / 5.0,
        "speed": obs[:, 31:81, 3].mean(axis=1),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--turn-amplitude", type=float, default=20.0, help="servo amplitude of the turns [deg]")
    parser.add_argument("--turn-frequency", type=float, default=2.0, help="beat frequency of the turns [Hz]")
    parser.add_argument("--biases", default="0,5,10,15,20", help="servo biases of the turns [deg], comma-separated")
    args = parser.parse_args(argv)

    rows = []
    a, f = (g.ravel() for g in np.meshgrid(np.radians([10.0, 20.0, 30.0]), [1.0, 1.5, 2.0, 2.5, 3.0], indexing="ij"))
    rows.append(("flexible", tethered_thrust(a, f, settle=4.0, window=2.0, dt=1.0e-3)))
    a, f = (g.ravel() for g in np.meshgrid(np.radians([10.0, 20.0, 30.0]), [1.0, 2.0, 3.0], indexing="ij"))
    rows.append(("prescribed", tethered_thrust(a, f, settle=2.0, window=2.0, dt=8.0e-5, **PRESCRIBED)))
    print(
        "| tail | A [deg] | f [Hz] | TE amplitude [mm] | fin angle amplitude [deg] | thrust [N] | "
        "Lighthill (m/2) mean(h_t^2) [N] | ratio | TE term [N] | resistive [N] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for tail, r in rows:
        for i in range(r["frequency"].size):
            star = "*" if r["saturated"][i] else ""
            print(
                f"| {tail} | {math.degrees(r['amplitude'][i]):.0f} | {r['frequency'][i]:.1f}{star} | "
                f"{1e3 * r['te_amplitude'][i]:.1f} | {math.degrees(r['fin_amplitude'][i]):.0f} | "
                f"{r['thrust'][i]:.3f} | {r['lighthill'][i]:.3f} | {r['thrust'][i] / r['lighthill'][i]:.2f} | "
                f"{r['te_term'][i]:.3f} | {r['resistive'][i]:.3f} |"
            )

    biases = np.radians([float(b) for b in args.biases.split(",")])
    turns = turn_rates(math.radians(args.turn_amplitude), args.turn_frequency, biases)
    print()
    print(f"Turning, A = {args.turn_amplitude:g} deg, f = {args.turn_frequency:g} Hz, yaw rate and speed over 3-8 s:")
    print()
    print("| b [deg] | " + " | ".join(f"{math.degrees(b):.0f}" for b in biases) + " |")
    print("|---|" + "---|" * biases.size)
    print("| yaw rate [deg/s] | " + " | ".join(f"{math.degrees(x):.2f}" for x in turns["yaw_rate"]) + " |")
    print("| speed [m/s] | " + " | ".join(f"{x:.3f}" for x in turns["speed"]) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
