"""The arm scenes' trials and controller settings: what each trial draws, and the settings of the sampling
controllers and the PID (docs/scenes.md gives the measurements behind them)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from control.safety import FALLBACKS
from scenes.trials import trial_rng
from softsim.arm import datagen as arm_datagen
from softsim.arm.config import RodArmConfig
from softsim.arm.kernels import TENDON_COUNT
from softsim.params import check_nonnegative, check_positive, check_scalar

__all__ = ["CBF_FORMS", "ControllerConfig", "TrialConfig", "draw_trial_parameters"]

CBF_FORMS = ("robust", "paper")
"""The CBF conditions the arm scenes' filter can use (ControllerConfig.cbf_form)."""


@dataclass(frozen=True, kw_only=True)
class TrialConfig:
    """The trials' plants: what each trial randomises (the arm's parameters, the camera) and the solver step."""

    spread: float = 0.10
    """Half-width of the uniform draws around nominal, as a fraction (+-10 %). [issue 4]"""
    nominal_slack: float = 0.5e-3
    """Nominal tendon slack [m]: the middle of the arm model's training range, 0-1 mm
    (softsim.arm.datagen.PARAMETER_RANGES; wear adds 1-3 mm by 3000 cycles, models.md 1.6); each tendon
    draws its own within +-spread. [choice]"""
    camera_noise: float = 1.0e-3
    """Standard deviation of the camera's tip position noise per axis [m]. [issue 4]"""
    camera_latency: float = 0.0
    """Camera latency [s]; the trials of the task have none (LAB_CAMERA has 40 ms). [choice]"""
    link_latency: float = 0.001
    """One-way latency of the serial link to each emulated controller [s] (plant ``emulator`` only,
    bridges.arm_plant.LinkTiming; up to 0.2 s, below the 250 ms watchdog): one full-speed USB frame. [choice]"""
    realtime: bool = False
    """Pace each control period to the wall clock (plant ``emulator`` only; otherwise as fast as the host
    computes, on the emulator's simulated clock)."""
    solver_dt_fraction: float = 0.85
    """Solver step of the plants as a fraction of the rod's critical step (RodArmConfig.critical_dt;
    accepted up to 0.9): 144 substeps per control period instead of the default 0.5's 244. Over 6 s of
    random commands the tip moves within 0.07 mm of the default step's trajectory (docs/scenes.md).
    [choice: run time]"""

    def __post_init__(self):
        check_scalar("spread", self.spread, "1", low=0.0, high=0.5)
        check_nonnegative("nominal_slack", self.nominal_slack, "m")
        check_nonnegative("camera_noise", self.camera_noise, "m")
        check_nonnegative("camera_latency", self.camera_latency, "s")
        check_scalar("link_latency", self.link_latency, "s", low=0.0, high=0.2)
        if not isinstance(self.realtime, bool):
            raise ValueError(f"realtime = {self.realtime!r} must be True or False")
        check_scalar("solver_dt_fraction", self.solver_dt_fraction, "1", low=0.0, high=0.9, low_open=True)


def draw_trial_parameters(config: TrialConfig, arm: RodArmConfig, *, seed: int, trial: int) -> dict:
    """One trial's plant parameters, drawn from ``SeedSequence([seed, trial])`` alone.

    Returns:
        ``{"youngs_modulus": Pa, "damping_constant": 1/s, "tendon_slack": (4,) m}``, each uniform within
        ``+-spread`` of the nominal (``arm``'s values; slack: ``config.nominal_slack``).
    """
    rng = trial_rng(seed, trial)
    lo, hi = 1.0 - config.spread, 1.0 + config.spread
    return {
        "youngs_modulus": float(arm.youngs_modulus * rng.uniform(lo, hi)),
        "damping_constant": float(arm.damping_constant * rng.uniform(lo, hi)),
        "tendon_slack": (config.nominal_slack * rng.uniform(lo, hi, size=TENDON_COUNT)).tolist(),
    }


@dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    """Settings of the sampling controllers and the PID (docs/scenes.md gives the measurements behind them)."""

    samples: int = 32
    """K, candidate sequences per period and trial. [choice: the CPU budget, docs/scenes.md]"""
    horizon: int = 6
    """H, predicted periods (0.12 s). [choice: run time and tracking, docs/scenes.md]"""
    lambda_: float = 1.0
    """MPPI temperature [cost units]. [guess]"""
    noise_sigma: float = 0.1
    """Sampling noise per component of the bending command [rad]. [guess]"""
    slack_takeup: float = 0.05
    """Common capstan command added to every tendon [rad]: pulls in the nominal 0.5 mm of slack
    (TrialConfig.nominal_slack / RodArmConfig.capstan_radius), so that the antagonistic pairs have no
    dead band around a zero bending command. [choice]"""
    rate_limit: float = 1.0
    """Largest change of a bending command component per second [rad/s] (hence of each capstan command),
    below the training data's softsim.arm.datagen.COMMAND_RATE_LIMIT (2 rad/s); the path needs about
    0.25 rad/s (16 mm/s at 69 mm of tip per rad). Lower limits kept the sampled inputs from shaking the
    lightly damped first mode (3.4 Hz) but left too little room to follow the corners (docs/scenes.md).
    [choice]"""
    smoothing: float = 0.8
    """AR(1) coefficient of the sampling noise along the horizon. [guess]"""
    position_weight: float = 1.0e6
    """Weight of the squared (x, y) tracking error [1/m^2] (1 per mm^2). [choice]"""
    velocity_weight: float = 0.0
    """Weight of the squared (x, y) tip velocity error against the reference's velocity [s^2/m^2]. [guess]"""
    terminal_weight: float = 5.0e6
    """Terminal weight of the squared (x, y) error at the horizon's end [1/m^2]. [guess]"""
    action_weight: float = 1.0
    """Weight of the squared bending command [1/rad^2] (a slight preference for small bends). [guess]"""
    position_gain: float = 0.6
    """Observer gain alpha on the tip position (control.observer.AlphaBetaObserver; 1 = the camera as it is). [guess]"""
    velocity_gain: float = 0.2
    """Observer gain beta on the tip velocity (control.observer.AlphaBetaObserver). [guess]"""
    offset_gain: float = 0.02
    """Integration gain of the model's one-step tip bias per period (control.observer.OffsetEstimate; 0 = off).
    [guess]"""
    gamma: float = 0.5
    """CBF decay rate per period. [guess]"""
    mismatch_smoothing: float = 0.1
    """Weight per period of the exponential average of the camera's innovation that the CBF's mismatch
    estimate adapts to (AdaptiveCBF error_smoothing; 1 = the raw one-step error). [guess]"""
    adapt_rate: float = 0.05
    """Forgetting rate of the online mismatch estimate (control.safety.AdaptiveCBF default). [guess]"""
    error_growth: float = 1.0
    """Growth rho of a one-step mismatch over the horizon (1: linear, no contraction assumed). [guess]"""
    soft_weight: float = 1.0e6
    """Weight of the squared slack of a task's soft set in the cost [1/m^2] (control.soft_sets.SoftSetPenalty;
    arm-obstacle's tube, which gives way to the obstacle): the tracking weight's, 1 per mm^2 of slack.
    [choice]"""
    barrier_weight: float = 1.0e7
    """Weight of the squared slack of a task's hard set in the cost [1/m^2] (from barrier_margin inside its
    boundary; arm-obstacle's post): ten times the tracking weight. [guess]"""
    barrier_margin: float = 0.010
    """How far inside the hard set's boundary its cost penalty starts [m] (arm-obstacle: 5 mm gave ASF min
    2.8 mm, 10 mm 7.0 mm on one 9 s trial, docs/scenes.md). [measured]"""
    fallback_tolerance: float = 0.0
    """The CBF's fallback takes the candidate nearest the optimum among those within this much [m] of the
    largest smallest TSF (control.safety.AdaptiveCBF; 0: the largest smallest TSF itself). [choice]"""
    cbf_form: str = "robust"
    """The filter's condition: ``"robust"`` (control.safety.AdaptiveCBF) or ``"paper"``
    (control.paper_cbf.PaperCBF, the paper's Phi + Pi >= 0). [choice]"""
    check_horizon: int | None = 1
    """Predicted periods the CBF condition is checked on (AdaptiveCBF.check_horizon; None: the whole
    horizon). One: the one-step discrete-time CBF, whose margin (eps_1 + delta_hat, 1.3 mm) leaves room in
    narrow tubes where the six-step chain's 4.4 mm left none (docs/controller.md, "The filter on
    arm-square"). [measured]"""
    fallback: str = "nominal"
    """What the CBF applies when no candidate is admissible (AdaptiveCBF.fallback): the candidate nearest
    the optimum among those the model itself predicts safe, so a run of fallbacks keeps to the schedule
    (the least unsafe one lost it: 47.9 mm RMSE in a 5 mm tube). [measured]"""
    compensate_latency: bool = True
    """Plan with the camera's latency (TrialConfig.camera_latency, known as a lab measures it): the
    observer compares each frame with the prediction for its period and carries the correction forward
    (control.observer.AlphaBetaObserver ``delay``). [choice]"""
    pid_gains: tuple[float, float, float] = (1.5, 10.0, 0.0)
    """PID kp [rad/m], ki [rad/(m s)], kd [rad s/m] from the tip's (x, y) error to the bending command.
    The first mode's resonance (zeta = 0.05, a peak of 10) and 40 ms of stepper and sampling lag make the
    loop unstable above kp ~ 1.5 rad/m (docs/scenes.md). [choice]"""
    pid_feedforward: float = 14.5
    """Static feed-forward of the PID, bending command per metre of reference [rad/m]: the inverse of the
    nominal arm's 69 mm of tip per rad (measured with the slack taken up, docs/scenes.md). [measured]"""

    def __post_init__(self):
        for name in ("samples", "horizon"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} = {v!r} must be an integer >= 1")
        for name in ("lambda_", "noise_sigma", "error_growth"):
            check_positive(name, getattr(self, name), "")
        check_scalar(
            "rate_limit", self.rate_limit, "rad/s", low=0.0, high=arm_datagen.COMMAND_RATE_LIMIT, low_open=True
        )
        for name in ("position_weight", "velocity_weight", "terminal_weight", "action_weight"):
            check_nonnegative(name, getattr(self, name), "")
        check_scalar("smoothing", self.smoothing, "1", low=0.0, high=math.nextafter(1.0, 0.0))
        check_scalar("gamma", self.gamma, "1/period", low=0.0, high=1.0, low_open=True)
        check_scalar("adapt_rate", self.adapt_rate, "1", low=0.0, high=1.0)
        check_scalar("slack_takeup", self.slack_takeup, "rad", low=0.0, high=0.5 * arm_datagen.COMMAND_LIMIT)
        check_scalar("mismatch_smoothing", self.mismatch_smoothing, "1", low=0.0, high=1.0, low_open=True)
        check_scalar("offset_gain", self.offset_gain, "1", low=0.0, high=1.0)
        check_scalar("position_gain", self.position_gain, "1", low=0.0, high=1.0, low_open=True)
        check_scalar("velocity_gain", self.velocity_gain, "1", low=0.0, high=math.nextafter(2.0, 0.0))
        if len(self.pid_gains) != 3:
            raise ValueError(f"pid_gains must be (kp, ki, kd), got {self.pid_gains!r}")
        for name, g in zip(("kp", "ki", "kd"), self.pid_gains, strict=True):
            check_nonnegative(f"pid_gains {name}", g, "")
        check_nonnegative("pid_feedforward", self.pid_feedforward, "rad/m")
        check_nonnegative("fallback_tolerance", self.fallback_tolerance, "m")
        check_nonnegative("soft_weight", self.soft_weight, "1/m^2")
        check_nonnegative("barrier_weight", self.barrier_weight, "1/m^2")
        check_nonnegative("barrier_margin", self.barrier_margin, "m")
        if self.cbf_form not in CBF_FORMS:
            raise ValueError(f"cbf_form = {self.cbf_form!r} must be one of {CBF_FORMS}")
        if self.check_horizon is not None and not (
            isinstance(self.check_horizon, int) and 1 <= self.check_horizon <= self.horizon
        ):
            raise ValueError(f"check_horizon = {self.check_horizon!r} must be an integer in [1, horizon]")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"fallback = {self.fallback!r} must be one of {FALLBACKS}")
