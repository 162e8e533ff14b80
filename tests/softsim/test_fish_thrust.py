"""Tethered thrust of the fish against Lighthill's estimate (models.md 2.4.4) and bias steering (2.4.5).

The mount of ``FishConfig(tether=True)`` holds the head centre and the heading fixed (U = 0) and reports its
force on the head. Lighthill's elongated-body theory gives the mean thrust from the trailing-edge kinematics
alone, T = (m/2) [mean(h_t^2) - U^2 mean(h_x^2)]_TE, which at U = 0 is (m/2) mean(h_t^2), with h_t the
trailing edge's velocity normal to the swimming direction and m = (pi/4) rho s_f^2 beta the reactive mass
per length there. Both sides are averaged over the same whole beats after the start-up; h_t comes from the
simulated kinematics, m from the model's own parameters.
"""

from __future__ import annotations

import math

import numpy as np

from softsim.fish import FishConfig, FishPlant, Model, Solver, body_kinematics
from softsim.fish.config import STABILITY_FACTOR
from softsim.fish.thrust import thrust_parts

DT = 1.0e-3
RECORD_DT = 4.0e-3
TETHERED = FishConfig(tank_bounds=None, tether=True)
# Prescribed kinematics: joints 170 to 550 times stiffer than the default (the tethered tail then rings at
# about 19 Hz in water instead of beating near 1 Hz) and a servo with a 1 ms lag whose rate limit is never
# reached, so the servo's command sets the whole body's motion. The stiff joints need dt below
# Model.dt_max = 99 us.
PRESCRIBED = {
    "joint1_stiffness": 100.0,
    "joint2_stiffness": 100.0,
    "servo_time_constant": 1.0e-3,
    "servo_rate_limit": 100.0,
}
PRESCRIBED_DT = 8.0e-5


def tethered_run(amplitude, frequency, duration: float, window: tuple[float, float], *, dt=DT, **overrides):
    """Run tethered fish from rest; average over ``window`` [s], which must hold whole beats of every world.

    Returns a dict of per-world arrays: ``thrust`` (minus the mean mount force along the heading) [N],
    ``lighthill`` (m/2) mean(h_t^2) [N], ``te_term`` (the mean of the model's trailing-edge term
    [1/2 m w^2 t - m u w n] along the heading) [N], ``resistive`` (the mean crossflow and skin-friction
    force along the heading, recomputed at the solver's Gauss points) [N], ``te_amplitude`` (half the
    peak-to-peak lateral trailing-edge excursion) [m], ``head_drift`` (largest move of the head centre) [m]
    and ``mean_lateral`` (mean mount force across the heading) [N].
    """
    amplitude, frequency = np.broadcast_arrays(np.atleast_1d(amplitude), np.atleast_1d(frequency))
    beats = frequency * (window[1] - window[0])
    assert np.allclose(beats, np.round(beats)), "the window must hold whole beats"
    model = Model.from_config(TETHERED, world_count=frequency.size, device="cpu", **overrides)
    solver = Solver(model)
    s0, s1 = model.state(), model.state()
    control = model.control()
    control.set(amplitude, frequency, 0.0)
    start = body_kinematics(model, s0)["link_centroids"][:, 0]
    substeps = round(RECORD_DT / dt)
    records = []
    for i in range(round(duration / RECORD_DT)):
        solver.step(model, s0, s1, control, dt, substeps)
        s0, s1 = s1, s0
        if (i + 1) * RECORD_DT > window[0] + 1e-9:
            body = body_kinematics(model, s0)
            body["force"] = s0.tether_force.numpy().astype(np.float64)
            records.append(body)
    body = {key: np.stack([r[key] for r in records], axis=1) for key in records[0]}
    assert body["force"].shape[1] == round((window[1] - window[0]) / RECORD_DT)

    parts = thrust_parts(model, body, s0.joint_q.numpy().astype(np.float64)[:, 2])
    head = body["link_centroids"][:, :, 0]
    parts["head_drift"] = np.linalg.norm(head - start[:, None, :], axis=-1).max(axis=1)
    return parts


def test_tether_holds_the_head_and_reports_the_momentum_change():
    """In vacuum the mount's force is the only external force: it equals the change of the linear momentum
    M dv_c/dt over each record, and its moment the change of the angular momentum about the held head
    centre; the head centre and the heading do not move. World 1 beats asymmetrically (bias 15 deg).

    Tolerances: the mount's force and M dv_c/dt are the same RK4 sums (the translational rows of the mass
    matrix are M I in vacuum), so they agree to float32 round-off of the velocity, 2 ulp M / h. A record's
    moment is the time mean of dL/dt over it, so the mean of two records equals the central difference of L
    over them exactly in continuous time; the two differ by RK4's error, below (omega_max dt)^4 = 6e-4 of the
    scale (rk4_tol of tests/softsim/test_fish.py), measured 4e-6. The head moves by float32 round-off only,
    over 1000 steps a few 1e-8 m.
    """
    vacuum = FishConfig(tank_bounds=None, fluid=False, tether=True)
    model = Model.from_config(vacuum, world_count=2, device="cpu")
    solver = Solver(model)
    s0, s1 = model.state(), model.state()
    control = model.control()
    control.set(math.radians(30.0), [1.0, 2.0], [0.0, math.radians(15.0)])
    h = 2 * DT
    records = []
    for _ in range(500):
        solver.step(model, s0, s1, control, DT, 2)
        s0, s1 = s1, s0
        body = body_kinematics(model, s0)
        body["qd"] = s0.joint_qd.numpy().astype(np.float64)
        body["q"] = s0.joint_q.numpy().astype(np.float64)
        body["force"] = s0.tether_force.numpy().astype(np.float64)
        records.append(body)
    r = {key: np.stack([rec[key] for rec in records], axis=1) for key in records[0]}
    mass = model.link_mass.numpy().astype(np.float64)[0]
    inertia = model.link_inertia.numpy().astype(np.float64)[0]
    total = mass.sum()

    head = r["link_centroids"][:, :, 0]
    np.testing.assert_allclose(head, np.broadcast_to(head[:, :1], head.shape), rtol=0, atol=1e-6)
    np.testing.assert_allclose(r["q"][:, :, 2], 0.0, rtol=0, atol=1e-6)

    force = r["force"][:, 1:, :2]
    momentum_rate = total * np.diff(r["qd"][:, :, :2], axis=1) / h
    scale = np.abs(force).max()
    assert scale > 1.0  # the mount does hold the beating tail
    ulp = np.spacing(np.float32(np.abs(r["qd"][:, :, :2]).max()))
    np.testing.assert_allclose(force, momentum_rate, rtol=0, atol=2 * ulp * total / h + 1e-6 * scale)

    rel = r["link_centroids"] - head[:, :, None, :]
    vel = r["link_velocities"]
    angular = (mass * (rel[..., 0] * vel[..., 1] - rel[..., 1] * vel[..., 0])).sum(-1)
    angular += (inertia * r["link_rates"]).sum(-1)
    moment = 0.5 * (r["force"][:, 1:-1, 2] + r["force"][:, 2:, 2])
    angular_rate = (angular[:, 2:] - angular[:, :-2]) / (2 * h)
    moment_scale = np.abs(moment).max()
    assert moment_scale > 0.1
    rk4_tol = (STABILITY_FACTOR * DT / model.dt_max) ** 4
    np.testing.assert_allclose(moment, angular_rate, rtol=0, atol=rk4_tol * moment_scale)


def test_prescribed_kinematics_thrust_matches_lighthill_and_scales_with_frequency_squared():
    """Prescribed kinematics (stiffened joints, ideal servo; models.md 2.4.4): the tail pivots rigidly about
    the servo joint as phi = A sin(2 pi f t). Mean thrust over beats 2-4 s against (m/2) mean(h_t^2).

    For a rigid plate pivoting about a fixed point the trailing edge moves normal to the plate (u = 0,
    w = R phi_dot), so the model's trailing-edge term has the mean (m/2) R^2 mean(phi_dot^2 cos phi), while
    h_t = R phi_dot cos phi gives Lighthill's (m/2) R^2 mean(phi_dot^2 cos^2 phi): their ratio is
    mean(cos^2 psi cos(A sin psi)) / mean(cos^2 psi cos^2(A sin psi)) = 1 + A^2/8 + O(A^4), the
    large-amplitude correction (0.4 % at 10 deg, 3.4 % at 30 deg). Crossflow on a pivoting plate is odd
    in time and skin friction is zero (u = 0), so neither adds a mean. Tolerance 0.01 on the ratio: the
    stiffened joints still bend a little (trailing-edge amplitude within 2 % of A R, asserted), which gives
    the fin a small heave-pitch phase and a mean resistive force of 0.3 % of the thrust or less (measured);
    the ratios come out within 0.004 of the pivot's.

    Frequency: at a fixed amplitude Lighthill's thrust scales with f^2. The trailing-edge amplitude grows by
    about 1 % from 1 to 2 Hz as the stiff joints bend under loads that grow as f^2, i.e. 2 % in thrust
    (measured 1.6-2.0 %); tolerance 5 % on T(2 Hz) / (4 T(1 Hz)).
    """
    amplitude = np.radians([10.0, 10.0, 30.0, 30.0])
    frequency = np.array([1.0, 2.0, 1.0, 2.0])
    r = tethered_run(amplitude, frequency, 4.0, (2.0, 4.0), dt=PRESCRIBED_DT, **PRESCRIBED)
    c = TETHERED
    radius = c.link1_length + c.link2_length + c.fin_length  # servo joint to trailing edge
    np.testing.assert_allclose(r["te_amplitude"], radius * np.sin(amplitude), rtol=0.02)
    assert np.all(r["head_drift"] < 1e-5)
    psi = np.linspace(0.0, 2.0 * np.pi, 4096, endpoint=False)
    phi = amplitude[:, None] * np.sin(psi)
    weight = np.cos(psi) ** 2
    pivot_ratio = (weight * np.cos(phi)).mean(1) / (weight * np.cos(phi) ** 2).mean(1)
    ratio = r["thrust"] / r["lighthill"]
    np.testing.assert_allclose(ratio, pivot_ratio, rtol=0, atol=0.01)
    assert ratio[2] > ratio[0] + 0.02  # the large-amplitude correction is resolved, not within noise
    np.testing.assert_allclose(r["thrust"][1::2] / (4.0 * r["thrust"][0::2]), 1.0, rtol=0.05)
    np.testing.assert_allclose(r["mean_lateral"], 0.0, atol=0.005 * r["thrust"].max())


def test_flexible_tail_thrust_is_the_trailing_edge_term_and_near_lighthill():
    """The default fish, tethered at f = 2 Hz (the calibration note's frequency, models.md 2.3) and
    A = 10, 20, 30 deg, mean over beats 3-5 s.

    1. Momentum balance of the model: over whole periodic beats the body's reactive integral
       -d/dt int m w n ds and the structural momentum average to zero, so the mean thrust on the mount is
       the mean of the trailing-edge term [1/2 m w^2 t - m u w n]_TE plus the mean resistive force (the
       held head feels no form drag). Both are recomputed here from the kinematics at the solver's Gauss
       points; they sum to the mount's thrust within 1e-3 (measured 5e-5, the residue of the start-up).
    2. Lighthill's small-amplitude estimate (m/2) mean(h_t^2): ratio within 25 %. The passive tail swings
       the fin to 0.6-1.3 rad at these gaits, far from small amplitude, and the model departs from the
       estimate in two ways, both measured here: the crossflow drag on the pitching fin pushes water
       backwards (the resistive part, 5-14 % of the thrust here, at most 16 % over the grid of docs/fish.md
       below servo saturation), and the trailing-edge term differs from (m/2) h_t^2 by the fin angle,
       cos(theta) (1 + sin^2 theta) for lateral motion, 0.92-1.09 for |theta| <= 1 rad (-12 % to +5 %
       here). models.md gives no tolerance (2.5: EBT is poor at large fin angles); 25 % bounds the two as
       measured, and the tight check is the momentum balance of item 1. docs/fish.md lists the gaits outside
       25 % (1-1.5 Hz at A >= 20 deg, and the rate-saturated servo).
    """
    amplitude = np.radians([10.0, 20.0, 30.0])
    r = tethered_run(amplitude, 2.0, 5.0, (3.0, 5.0))
    assert np.all(r["head_drift"] < 1e-5)
    np.testing.assert_allclose(r["te_term"] + r["resistive"], r["thrust"], rtol=1e-3)
    assert np.all(r["resistive"] > 0.02 * r["thrust"])  # the resistive part is real, and it is thrust
    ratio = r["thrust"] / r["lighthill"]
    assert np.all((ratio > 0.75) & (ratio < 1.25)), ratio
    assert np.all(np.diff(r["thrust"]) > 0)  # more amplitude, more thrust
    np.testing.assert_allclose(r["mean_lateral"], 0.0, atol=1e-3 * r["thrust"].max())


def test_bias_turn_rate_rises_monotonically():
    """Free fish at A = 20 deg, f = 2 Hz, biases 0, 5, 10, 15, 20 deg: the yaw rate over 3-8 s (ten whole
    beats) is zero at b = 0 (below 0.1 deg/s) and its magnitude rises strictly with b, clockwise for
    positive b (models.md 2.4.5). The numbers are in docs/fish.md ("Turning")."""
    bias = np.radians([0.0, 5.0, 10.0, 15.0, 20.0])
    plant = FishPlant(FishConfig(tank_bounds=None), world_count=bias.size, device="cpu")
    heading = [plant.reset()[:, 2]]
    action = np.stack([np.full(bias.size, math.radians(20.0)), np.full(bias.size, 2.0), bias], axis=1)
    heading += [plant.step(action)[:, 2] for _ in range(80)]
    rate = (heading[80] - heading[30]) / 5.0
    assert abs(rate[0]) < math.radians(0.1), np.degrees(rate)
    turn = -rate  # positive bias turns clockwise
    assert np.all(np.diff(turn) > math.radians(1.0)), np.degrees(rate)
