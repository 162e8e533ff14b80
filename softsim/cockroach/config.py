"""Configuration of the cyborg cockroach (Gromphadorhina portentosa, research/models.md section 3).

Every field is in SI units, except stimulus currents, which are in microamps [uA] as on the stimulator.
Each docstring gives the unit and the source of the default: ``[brief]`` (numbers of the paper the project
implements), ``[calc]`` (worked out from other rows), ``[guess]`` (an engineering guess, to be calibrated
against animals) or a literature tag of models.md section 5 ([E15] Erickson et al. 2015, [Burden] the
sburden/sim LLS code, [SH00] Schmitt & Holmes 2000).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from softsim.params import check_nonnegative, check_positive, check_scalar


class Stimulus(IntEnum):
    """Stimulation channel, the first action component (models.md 3.1).

    Antennal (optic-lobe) stimulation turns the animal *contraversively* [E15]: the left antenna gives a
    right turn (clockwise, heading decreases), the right antenna a left turn (counter-clockwise, heading
    increases). Cercal (abdominal) stimulation gives a forward run.
    """

    NONE = 0
    LEFT = 1
    """Left antenna: right turn."""
    RIGHT = 2
    """Right antenna: left turn."""
    FORWARD = 3
    """Cerci: forward run."""


VALID_AMPLITUDE_UA = (40.0, 160.0)
"""Currents [uA] on which the response model may be used: the calibration span 50-150 uA of [E15]
(1-4 V) plus a 10 uA margin for the linear law. [guess] Any stimulus outside it is refused."""

PROTOCOL_AMPLITUDE_UA = {
    Stimulus.LEFT: (80.0, 110.0),
    Stimulus.RIGHT: (80.0, 110.0),
    Stimulus.FORWARD: (40.0, 160.0),
}
"""The paper's protocol ranges [uA] per channel, the default limits a controller samples within: turns
80-110 uA, forward 40-160 uA [brief, models.md 3.1]."""

PULSE_FREQUENCY = 50.0
"""Pulse rate of a stimulus train [Hz] [E15, brief]. The train is modelled as one event; the pulses
themselves are not resolved."""

LLS_STEP_PHASE = 0.023
"""Largest omega * dt of the legged template [rad]: models.md 3.5 asks dt <= 1 ms at sqrt(k/m) = 23
rad/s; the rule is applied to the fastest rate of the legged model (spring, yaw regulator, speed loop)."""

AVERAGED_STEP_FRACTION = 0.1
"""Largest dt of the averaged template as a fraction of its shortest time scale (speed lag, heading-noise
correlation time, kernel edge) [guess]: the updates are exact exponentials, so this bounds accuracy (a
response kernel edge spans at least 10 steps), not stability."""

TEMPLATES = ("legged", "averaged")
"""Locomotion templates (models.md 3.2): the lateral-leg-spring tripod, or the averaged template."""

PER_WORLD_PARAMETERS = {
    # name: (unit, low, high, low_open)
    "mass": ("kg", 0.0, math.inf, True),
    "inertia": ("kg m^2", 0.0, math.inf, True),
    "leg_length": ("m", 0.0, math.inf, True),
    "leg_stiffness": ("N/m", 0.0, math.inf, False),
    "cop_offset": ("m", -math.inf, math.inf, False),
    "touchdown_angle": ("rad", 0.0, 0.5 * math.pi, True),
    "base_speed": ("m/s", 0.0, 0.2, False),
    "responder": ("1", 0.0, 1.0, False),
    "response_probability": ("1", 0.0, 1.0, False),
    "turn_gain": ("1", 0.0, math.inf, True),
    "run_gain": ("1", 0.0, math.inf, True),
    "habituation_rate": ("1", 0.0, 1.0, False),
    "recovery_time": ("s", 0.0, math.inf, True),
    "rng_seed": ("1", 0.0, 2.0**31 - 1.0, False),
}
"""Parameters that may take one value per world (``Model.from_config(..., name=value)``): unit and
allowed range. The first six are the LLS mechanics (shared by default); the others are the per-animal
random effects of models.md 3.3, drawn per world from the model seed unless overridden. ``responder`` is 0
or 1 and ``rng_seed`` an integer."""

RANDOM_EFFECTS = (
    "responder",
    "response_probability",
    "turn_gain",
    "run_gain",
    "habituation_rate",
    "recovery_time",
    "base_speed",
    "rng_seed",
)
"""Per-world parameters sampled from the seed, in the order they are drawn (see
:func:`softsim.cockroach.model.sample_random_effects`)."""


@dataclass(frozen=True, kw_only=True)
class CockroachConfig:
    """A Madagascar hissing cockroach with a stimulation backpack (models.md 3.1-3.3).

    Two locomotion templates share one stimulus-response / habituation / wandering layer:

    * ``"legged"``: the lateral leg spring (LLS) [SH00; Burden] with alternating tripod stance, foot
      placement at touchdown and liftoff events located inside the step, plus a tracking law (speed
      loop, lateral no-slip, heading loop) that makes it walk at the commanded 2-6 cm/s.
    * ``"averaged"``: speed lag and heading integration (models.md 3.2 "averaged template"), for fast
      rollouts. The legged template carries the averaged one as its reference, so both agree on average.

    :meth:`burden_lls` gives the conservative LLS of the validation (no regulation, Blaberus values).
    """

    template: str = "legged"
    """Locomotion template, one of :data:`TEMPLATES`."""

    # ---- LLS mechanics (models.md 3.2) --------------------------------------------------------------
    mass: float = 6.0e-3
    """Body mass m [kg]. G. portentosa, models.md 3.2 [guess: weigh your animals]."""
    inertia: float = 1.7e-6
    """Yaw moment of inertia I [kg m^2], m (a^2 + b^2) / 4 for a 6 cm body, models.md 3.2 [guess]."""
    leg_length: float = 0.020
    """Leg-spring rest length eta_0 [m], models.md 3.2 (2.0-2.5 cm) [guess]."""
    leg_stiffness: float = 1.0
    """Leg-spring stiffness k [N/m], models.md 3.2 [guess]."""
    cop_offset: float = -0.002
    """Centre-of-pressure (hip) offset d along the body axis [m]; d < 0 is behind the centre of mass.
    Burden's Blaberus value, models.md 3.2 [Burden; guess for G. portentosa]."""
    touchdown_angle: float = 1.1
    """Touchdown leg angle beta from the body axis [rad]. [guess] The Blaberus runner uses pi/4; at
    walking speed with the 1 N/m spring that leg swings the body 4-9 mm sideways. The sprawled 1.1 rad
    (63 deg) gives 2.0-2.8 mm sway and 1.8-2.3 Hz strides at 2-6 cm/s, the models.md ranges (2-3 mm,
    1-3 Hz); measured, see tests/softsim/test_cockroach.py::test_walking_speed_regulation."""
    initial_speed: float = 0.0
    """Body speed at reset [m/s] (the animal starts at rest) [guess]."""
    initial_slip_angle: float = 0.0
    """Angle of the reset velocity from the body axis [rad], counter-clockwise positive."""
    initial_yaw_rate: float = 0.0
    """Yaw rate at reset [rad/s], counter-clockwise positive."""
    initial_stance: str = "left"
    """Stance tripod at reset, ``"left"`` or ``"right"``; its foot touches down at reset."""
    regulation: bool = True
    """Apply the tracking law of the legged template. ``False`` leaves the bare, conservative LLS, whose
    speed is set by its initial energy (models.md 3.5)."""
    speed_loop_time_constant: float = 0.1
    """Proportional time constant tau_p of the forward-speed loop [s] [guess]: faster than the averaged
    template's speed lag so that the legged body follows the reference speed."""
    speed_loop_integral_time: float = 0.4
    """Integral time tau_i of the forward-speed loop [s]; 4 tau_p makes the loop critically damped
    [calc], and the integral removes the mean drag of the leg spring."""
    lateral_time_constant: float = 0.2
    """Time constant of the lateral no-slip force [s] [guess]: short enough that the path follows the
    heading in turns, long enough to keep the stride-frequency sway of the LLS."""
    heading_bandwidth: float = 10.0
    """Natural frequency omega_h of the heading loop (differential tripod thrust) [rad/s] [guess]."""
    heading_damping_ratio: float = 1.0
    """Damping ratio of the heading loop [1] [guess: critical]."""
    leg_load_threshold: float = 1.0e-3
    """Compression (fraction of eta_0) a stance leg must reach before its return to eta_0 counts as
    liftoff [guess]; it keeps a standing animal from switching legs on rounding noise."""
    leg_stretch_threshold: float = 0.05
    """Extension (fraction of eta_0) at which an unloaded stance leg lifts off [guess]: a body moving
    away from a fresh foot (backward or sideways) takes a new step instead of being pulled back."""
    legged_dt: float = 1.0e-3
    """Solver step of the legged template [s]: models.md 3.5 (dt <= 1 ms); the bound is checked, see
    :data:`LLS_STEP_PHASE`."""

    # ---- averaged template (models.md 3.2) ------------------------------------------------------------
    speed_time_constant: float = 0.3
    """Speed lag tau_v of the averaged template, dv/dt = (v_cmd - v) / tau_v [s], models.md 3.2
    [guess]. The legged template's reference speed uses the same lag."""
    averaged_dt: float = 0.01
    """Solver step of the averaged template [s] [guess]; bound: :data:`AVERAGED_STEP_FRACTION`."""

    # ---- stimulus response (models.md 3.3) --------------------------------------------------------------
    train_duration: float = 0.5
    """Duration of one stimulus train [s] [E15, brief]; one train is one stimulus for habituation. A
    stimulus command while a train runs does not start another."""
    calibration_current: tuple[float, float] = (50.0, 150.0)
    """The two currents [uA] of the amplitude law (1 V and 4 V of [E15]); the law is linear in the
    current between and slightly beyond them (models.md 3.3: our modelling choice)."""
    turn_angle: tuple[float, float] = (math.radians(149.0), math.radians(80.0))
    """Total turn [rad] at the calibration currents: 149 and 80 deg [E15]."""
    turn_rate: tuple[float, float] = (math.radians(62.8), math.radians(41.2))
    """Peak turn rate Omega [rad/s] at the calibration currents: 62.8 and 41.2 deg/s [E15]. The turn
    lasts turn_angle / turn_rate (2.4 s and 1.9 s) [calc]."""
    run_speed: tuple[float, float] = (0.039, 0.056)
    """Forward-run speed V [m/s] at the calibration currents: 3.9 and 5.6 cm/s [E15]."""
    run_distance: tuple[float, float] = (0.156, 0.256)
    """Forward-run distance [m] at the calibration currents: 15.6 and 25.6 cm [E15]; the run lasts
    run_distance / run_speed (4.0 s and 4.6 s) [calc]."""
    kernel_edge: float = 0.2
    """Rise and fall time of the smoothed-boxcar response kernels [s] [guess]; the kernel's integral is
    its duration whatever the edge, so total turn and run distance stay as calibrated."""
    latency_mean: float = 0.2
    """Mean response latency after the train onset [s], models.md 3.3 [guess]."""
    latency_std: float = 0.05
    """Standard deviation of the latency [s], models.md 3.3 [guess]; draws below zero become zero."""
    wrong_direction_probability: float = 0.15
    """Probability that a turn goes the wrong way, models.md 3.3 (0.1-0.2) [guess]."""

    # ---- habituation (models.md 3.3, Rankin et al. 2009) -------------------------------------------------
    habituation_rate: float = 0.15
    """Decrement alpha_h per stimulus, g <- (1 - alpha_h) g + alpha_h g_min [guess]; per-world median."""
    minimum_gain: float = 0.1
    """Floor g_min of the response gain [1] [guess]."""
    recovery_time: float = 600.0
    """Spontaneous-recovery time tau_rec, dg/dt = (1 - g) / tau_rec [s] [guess]; per-world median."""

    # ---- population variability (models.md 3.3), drawn per world ----------------------------------------
    responder_fraction: float = 0.5
    """Fraction of animals that are responders under the optimal waveform [E15]."""
    responder_probability_mean: float = 0.7
    """Mean response probability p_0 of a responder (Beta distributed), models.md 3.3 [guess]."""
    responder_probability_concentration: float = 10.0
    """Concentration a + b of the Beta law of p_0 (Beta(7, 3) at the defaults) [guess]."""
    nonresponder_probability: float = 0.1
    """Response probability of a non-responder, models.md 3.3 [guess]."""
    gain_log_std: float = 0.3
    """sigma_ln of the log-normal turn and run gains (multipliers of Omega and V), models.md 3.3
    [guess]."""
    habituation_rate_log_std: float = 0.3
    """sigma_ln of the per-animal habituation-rate factor, models.md 3.3 [guess]."""
    recovery_time_log_std: float = 0.5
    """sigma_ln of the per-animal recovery-time factor, models.md 3.3 [guess]."""
    base_speed_range: tuple[float, float] = (0.01, 0.04)
    """Range of the uniform own walking speed v_0 [m/s]: 1-4 cm/s, models.md 3.3 [guess]."""

    # ---- wandering (models.md 3.3) ---------------------------------------------------------------------
    walk_stop_bouts: bool = True
    """Alternate walking and stopping by a two-state Markov chain; ``False`` keeps the animal walking."""
    walk_bout_mean: float = 5.0
    """Mean walking-bout duration [s], models.md 3.3 [guess]."""
    stop_bout_mean: float = 10.0
    """Mean stop duration [s], models.md 3.3 (5-20 s) [guess]."""
    heading_noise_std: float = math.radians(20.0)
    """Stationary standard deviation sigma_omega of the OU heading-rate noise [rad/s] (20 deg/s),
    models.md 3.3 [guess]; applied while walking."""
    heading_noise_time: float = 0.7
    """Correlation time tau_omega of the heading noise [s], models.md 3.3 [guess]."""

    def __post_init__(self):
        if self.template not in TEMPLATES:
            raise ValueError(f"template = {self.template!r} must be one of {TEMPLATES}")
        if self.initial_stance not in ("left", "right"):
            raise ValueError(f"initial_stance = {self.initial_stance!r} must be 'left' or 'right'")
        for name in ("regulation", "walk_stop_bouts"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        for name in PER_WORLD_PARAMETERS:
            if hasattr(self, name):
                unit, low, high, low_open = PER_WORLD_PARAMETERS[name]
                check_scalar(name, getattr(self, name), unit, low=low, high=high, low_open=low_open)
        for name, unit in (
            ("speed_loop_time_constant", "s"),
            ("speed_loop_integral_time", "s"),
            ("lateral_time_constant", "s"),
            ("heading_bandwidth", "rad/s"),
            ("heading_damping_ratio", "1"),
            ("legged_dt", "s"),
            ("speed_time_constant", "s"),
            ("averaged_dt", "s"),
            ("train_duration", "s"),
            ("kernel_edge", "s"),
            ("responder_probability_concentration", "1"),
            ("walk_bout_mean", "s"),
            ("stop_bout_mean", "s"),
            ("heading_noise_time", "s"),
        ):
            check_positive(name, getattr(self, name), unit)
        for name, unit in (
            ("initial_speed", "m/s"),
            ("latency_mean", "s"),
            ("latency_std", "s"),
            ("gain_log_std", "1"),
            ("habituation_rate_log_std", "1"),
            ("recovery_time_log_std", "1"),
            ("heading_noise_std", "rad/s"),
            ("leg_load_threshold", "1"),
        ):
            check_nonnegative(name, getattr(self, name), unit)
        check_scalar("initial_slip_angle", self.initial_slip_angle, "rad", low=-math.pi, high=math.pi)
        check_scalar("initial_yaw_rate", self.initial_yaw_rate, "rad/s")
        check_scalar("leg_stretch_threshold", self.leg_stretch_threshold, "1", low=0.0, low_open=True, high=1.0)
        for name in (
            "wrong_direction_probability",
            "minimum_gain",
            "responder_fraction",
            "nonresponder_probability",
        ):
            check_scalar(name, getattr(self, name), "1", low=0.0, high=1.0)
        check_scalar(
            "responder_probability_mean", self.responder_probability_mean, "1", low=0.0, high=1.0, low_open=True
        )
        if self.responder_probability_mean >= 1.0:
            raise ValueError(
                f"responder_probability_mean = {self.responder_probability_mean!r} must be < 1 "
                "(the mean of a Beta law lies in (0, 1))"
            )
        pairs = {
            "calibration_current": "uA",
            "turn_angle": "rad",
            "turn_rate": "rad/s",
            "run_speed": "m/s",
            "run_distance": "m",
            "base_speed_range": "m/s",
        }
        for name, unit in pairs.items():
            value = getattr(self, name)
            if not isinstance(value, tuple) or len(value) != 2:
                raise ValueError(f"{name} must be a pair (low-current value, high-current value), got {value!r}")
            for i, v in enumerate(value):
                check_scalar(f"{name}[{i}]", v, unit, low=0.0, low_open=name != "base_speed_range")
        i0, i1 = self.calibration_current
        if not i1 > i0:
            raise ValueError(f"calibration_current = {self.calibration_current!r} uA must be increasing")
        lo, hi = self.base_speed_range
        if not hi >= lo or hi > PER_WORLD_PARAMETERS["base_speed"][2]:
            raise ValueError(
                f"base_speed_range = {self.base_speed_range!r} m/s must satisfy low <= high <= "
                f"{PER_WORLD_PARAMETERS['base_speed'][2]} m/s"
            )
        # The linear laws are used on the whole valid current range: they must stay positive there.
        for name in ("turn_angle", "turn_rate", "run_speed", "run_distance"):
            for current in VALID_AMPLITUDE_UA:
                if self.response_law(name, current) <= 0.0:
                    raise ValueError(
                        f"{name} = {getattr(self, name)!r} extrapolates to a value <= 0 at {current} uA; "
                        f"the law must stay positive on {VALID_AMPLITUDE_UA} uA"
                    )
        for name, dt in (("legged_dt", self.legged_dt), ("averaged_dt", self.averaged_dt)):
            steps = self.train_duration / dt
            if abs(steps - round(steps)) > 1e-6 * steps:
                raise ValueError(
                    f"train_duration = {self.train_duration} s must be a whole number of {name} = {dt} s steps"
                )

    # ---- derived -------------------------------------------------------------------------------------------
    @classmethod
    def burden_lls(cls, **changes) -> CockroachConfig:
        """The conservative LLS of the validation (models.md 3.4 item 1).

        Blaberus discoidalis running at 0.51 m/s [Burden ``lls.cfg``]: m = 2.9 g, I = 2.5e-7 kg m^2,
        eta_0 = 1.7 cm, k = 1.53 N/m, d = -0.2 cm, beta = pi/4, no regulation. The touchdown state is
        Burden's (v, delta, omega) = (0.51 m/s, -0.03 rad, 0.1 rad/s), whose angles are clockwise there
        and counter-clockwise here. ``changes`` override any field.
        """
        values = dict(
            template="legged",
            mass=2.9e-3,
            inertia=2.5e-7,
            leg_length=0.017,
            leg_stiffness=1.53,
            cop_offset=-0.002,
            touchdown_angle=0.25 * math.pi,
            initial_speed=0.51,
            initial_slip_angle=0.03,
            initial_yaw_rate=-0.1,
            regulation=False,
            walk_stop_bouts=False,
            heading_noise_std=0.0,
        )
        values.update(changes)
        return cls(**values)

    @property
    def dt(self) -> float:
        """Default solver step of the chosen template [s]."""
        return self.legged_dt if self.template == "legged" else self.averaged_dt

    def response_law(self, name: str, current_ua) -> float:
        """Linear interpolation in current of one calibrated quantity (models.md 3.3).

        Args:
            name: ``"turn_angle"``, ``"turn_rate"``, ``"run_speed"`` or ``"run_distance"``.
            current_ua: stimulus current [uA].
        """
        lo, hi = getattr(self, name)
        i0, i1 = self.calibration_current
        return lo + (hi - lo) * (float(current_ua) - i0) / (i1 - i0)
