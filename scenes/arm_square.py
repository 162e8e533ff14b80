"""Scene ``arm-square``: the arm's tip tracks an 80 mm square inside a 10 mm safety tube (the paper's top view).

The arm hangs from its base; its tip's horizontal position (x, y) follows a square of side 80 mm centred
under the base, counter-clockwise, one lap per 20 s, two laps. The tip starts at rest under the base, so
the reference first runs from the centre to the middle of the square's right edge at the lap's speed
(the lead-in, 2.5 s), then around the square. The safety tube is the set of points within 10 mm of the
path; the tube safety function (TSF) is the distance to the tube's boundary, ``TSF = 10 mm - dist(tip,
path)``: safe within 0..10 mm, a violation is TSF < 0.

Each trial draws its own arm (Young's modulus, damping and tendon slack within +-10 % of nominal, seeded
per trial) and sees the tip through a camera with 1 mm noise, so the learned model is never exact. Three
controllers run the same trials, each on its own batch of plants (one world per trial, same draws, same
camera noise): the generic controller (SBMPC on the arm's Neural ODE, the adaptive CBF on the tube, the
reciprocal mapping), the same without the CBF, and a PID with feed-forward on the tip position.

Everything runs batched over trials: a controller's plants step all trials in one Warp launch, and its
candidates of every trial go through the Neural ODE in one call per control period
(:class:`SharedRollout`), while each trial keeps its own :class:`control.controller.GenericController`.
docs/scenes.md describes the scene, the pieces between plant and controller, and the measurements.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from control.baselines import PID, PassThroughFilter
from control.conformal import ConformalBound
from control.controller import GenericController
from control.paper_cbf import PaperCBF
from control.safety import FALLBACKS, AdaptiveCBF, SafeSet, Tube
from control.sbmpc import SBMPC, QuadraticCost
from scenes import shipped
from softsim.arm import datagen as arm_datagen
from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.kernels import TENDON_COUNT
from softsim.params import check_nonnegative, check_positive, check_scalar
from softsim.paths import input_file, output_dir, output_file

__all__ = [
    "CONTROLLERS",
    "PAPER",
    "PLANTS",
    "ControllerConfig",
    "PhasedTube",
    "SharedRollout",
    "SquareTask",
    "TipObserver",
    "TrialConfig",
    "default_cache_dir",
    "draw_trial_parameters",
    "format_table",
    "plot_trajectories",
    "plot_tsf",
    "run_arm_square",
    "simulate",
    "summarize",
    "tendon_directions",
    "tip_eps",
    "tube_outlines",
]

PLANTS = ("sim",)
"""Plants the scene runs on: ``sim`` is the Warp arm (``softsim.arm.plant.ArmPlant``)."""

CBF_FORMS = ("robust", "paper")
"""The CBF conditions the scene's filter can use (ControllerConfig.cbf_form)."""

CONTROLLERS = ("sbmpc-cbf", "no-cbf", "pid")
"""The controllers compared, in table order: ours, ours without the CBF, PID."""

MODEL_RECIPE = {"episodes": 400, "epochs": (10, 6, 2), "horizons": (1, 5, 20)}
"""The scene's model: :func:`scenes.arm_model.build_arm_model` with 400 episodes and the curriculum
1, 5, 20 (the controller looks 6 periods ahead). It trains in 140-165 s of CPU instead of the
default recipe's 8 minutes (docs/scenes.md, "First run"), so that the first run fits 10 minutes on two cores."""

STATE_DIM = len(arm_datagen.STATE_NAMES)  # 10: tip position, tip velocity, capstan angles
ACTION_DIM = TENDON_COUNT  # the model's inputs: the four capstan commands
BEND_DIM = 2  # the controllers' inputs: the bending command (x, y), see tendon_directions


# ------------------------------------------------------------------------------------------------ task
@dataclass(frozen=True, kw_only=True)
class SquareTask:
    """The path, its timing and the safety tube."""

    side: float = 0.080
    """Side of the square [m]. [paper, issue 4]"""
    lap_time: float = 20.0
    """Time of one lap [s] (16 mm/s along the path). [paper, issue 4]"""
    laps: int = 2
    """Laps per trial. [issue 4]"""
    tube_radius: float = 0.010
    """Radius of the safety tube around the path [m]. [paper, issue 4]"""
    control_dt: float = arm_datagen.CONTROL_DT
    """Control period [s]; the arm model's period (softsim.arm.datagen.CONTROL_DT)."""

    def __post_init__(self):
        check_positive("side", self.side, "m")
        check_positive("lap_time", self.lap_time, "s")
        check_scalar("tube_radius", self.tube_radius, "m", low=0.0, high=0.5 * self.side, low_open=True)
        check_positive("control_dt", self.control_dt, "s")
        if isinstance(self.laps, bool) or not isinstance(self.laps, int) or self.laps < 1:
            raise ValueError(f"laps = {self.laps!r} must be an integer >= 1")

    @property
    def speed(self) -> float:
        """Reference speed along the path [m/s]."""
        return 4.0 * self.side / self.lap_time

    @property
    def lead_in_time(self) -> float:
        """Duration of the lead-in from the centre to the start point, at the lap's speed [s] (lap_time / 8)."""
        return 0.5 * self.side / self.speed

    @property
    def duration(self) -> float:
        """Lead-in plus all laps [s]."""
        return self.lead_in_time + self.laps * self.lap_time

    @property
    def lead_in_steps(self) -> int:
        """Control periods of the lead-in: step ``k`` (time ``k dt``) is in the lead-in iff ``k < lead_in_steps``."""
        return math.ceil(self.lead_in_time / self.control_dt - 1e-9)

    def step_count(self, seconds: float | None = None) -> int:
        """Control periods of a trial of ``seconds`` (default: the whole task)."""
        seconds = self.duration if seconds is None else check_positive("seconds", seconds, "s")
        return max(1, round(seconds / self.control_dt))

    def square(self) -> np.ndarray:
        """Vertices (6, 2) [m] of one lap, closed: start at the right edge's middle, counter-clockwise."""
        a = 0.5 * self.side
        return np.array([[a, 0.0], [a, a], [-a, a], [-a, -a], [a, -a], [a, 0.0]])

    def lead_in(self) -> np.ndarray:
        """Vertices (2, 2) [m] of the lead-in: the centre, then the start point."""
        return np.array([[0.0, 0.0], [0.5 * self.side, 0.0]])

    def reference(self, t) -> np.ndarray:
        """Reference tip position (x, y) [m] at times ``t`` [s], shape ``(*t.shape, 2)``.

        Lead-in for ``t < lead_in_time``, then ``laps`` laps at constant speed, then the start point held.
        """
        t = np.asarray(t, dtype=np.float64)
        out = np.empty((*t.shape, 2))
        lead = t < self.lead_in_time
        frac = np.clip(t / self.lead_in_time, 0.0, 1.0)
        out[..., 0] = np.where(lead, frac * 0.5 * self.side, 0.0)
        out[..., 1] = 0.0
        verts = self.square()
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(verts, axis=0), axis=1))])
        tau = np.clip(t - self.lead_in_time, 0.0, self.laps * self.lap_time)
        s = np.where(tau >= self.laps * self.lap_time, 0.0, np.mod(tau, self.lap_time)) * self.speed
        lap = np.stack([np.interp(s, arc, verts[:, 0]), np.interp(s, arc, verts[:, 1])], axis=-1)
        return np.where(lead[..., None], out, lap)


class PhasedTube(SafeSet):
    """The task's safety tube as a safe set on the tip (x, y): ``h = r - dist(p, path of the phase)``.

    During the lead-in (control period ``step < lead_in_steps``) the path is the lead-in segment, after it
    the square; ``h`` is then the TSF of docs/scenes.md in metres. 1-Lipschitz in (x, y), like
    :class:`control.safety.Tube`, of which it is two instances switched by the step index.

    Args:
        task: the square task.
        indices: the state components holding the tip's x and y.
    """

    def __init__(self, task: SquareTask, *, indices=(0, 1)):
        super().__init__()
        self.task = task
        self.lead_tube = Tube(task.lead_in(), task.tube_radius, indices=indices)
        self.square_tube = Tube(task.square(), task.tube_radius, indices=indices)
        self.indices = self.square_tube.indices
        self.min_dim = self.square_tube.min_dim
        self.lead_in_steps = task.lead_in_steps

    def _phase(self, x, step):
        """The tube in force for every vector (a :class:`Tube`), or ``None`` and the lead-in mask if the
        vectors span both phases."""
        if step is None:
            raise ValueError("PhasedTube needs step (the control-period index of each state)")
        if isinstance(step, int | np.integer):
            return (self.lead_tube if step < self.lead_in_steps else self.square_tube), None
        s = torch.as_tensor(step, device=x.device)
        first, last = (int(v) for v in torch.aminmax(s))  # one reduction: the filter calls this 4 times a period
        if first >= self.lead_in_steps:
            return self.square_tube, None
        if last < self.lead_in_steps:
            return self.lead_tube, None
        return None, s < self.lead_in_steps

    def h(self, x, *, step=None):
        tube, lead = self._phase(x, step)
        if tube is not None:
            return tube.h(x)
        return torch.where(lead, self.lead_tube.h(x), self.square_tube.h(x))

    def h_and_grad(self, x, *, step=None):
        tube, lead = self._phase(x, step)
        if tube is not None:
            return tube.h_and_grad(x)
        (h_lead, g_lead), (h_square, g_square) = self.lead_tube.h_and_grad(x), self.square_tube.h_and_grad(x)
        return torch.where(lead, h_lead, h_square), torch.where(lead[..., None], g_lead, g_square)

    def tsf(self, xy, steps) -> np.ndarray:
        """TSF [m] of tip positions ``xy`` (..., 2) at control periods ``steps`` (broadcastable)."""
        x = torch.as_tensor(np.asarray(xy, dtype=np.float64))
        return self.h(x, step=torch.as_tensor(np.asarray(steps))).numpy()


# ---------------------------------------------------------------------------------------------- trials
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
        check_scalar("solver_dt_fraction", self.solver_dt_fraction, "1", low=0.0, high=0.9, low_open=True)


def draw_trial_parameters(config: TrialConfig, arm: RodArmConfig, *, seed: int, trial: int) -> dict:
    """One trial's plant parameters, drawn from ``SeedSequence([seed, trial])`` alone.

    Returns:
        ``{"youngs_modulus": Pa, "damping_constant": 1/s, "tendon_slack": (4,) m}``, each uniform within
        ``+-spread`` of the nominal (``arm``'s values; slack: ``config.nominal_slack``).
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, trial]))
    lo, hi = 1.0 - config.spread, 1.0 + config.spread
    return {
        "youngs_modulus": float(arm.youngs_modulus * rng.uniform(lo, hi)),
        "damping_constant": float(arm.damping_constant * rng.uniform(lo, hi)),
        "tendon_slack": (config.nominal_slack * rng.uniform(lo, hi, size=TENDON_COUNT)).tolist(),
    }


# ----------------------------------------------------------------------------------------- controllers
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
    """Observer gain alpha on the tip position (:class:`TipObserver`; 1 = the camera as it is). [guess]"""
    velocity_gain: float = 0.2
    """Observer gain beta on the tip velocity (:class:`TipObserver`). [guess]"""
    offset_gain: float = 0.02
    """Integration gain of the model's one-step tip bias per period (:class:`TipObserver`; 0 = off). [guess]"""
    gamma: float = 0.5
    """CBF decay rate per period. [guess]"""
    mismatch_smoothing: float = 0.1
    """Weight per period of the exponential average of the camera's innovation that the CBF's mismatch
    estimate adapts to (:class:`_CameraMismatch`; 1 = the raw one-step error). [guess]"""
    adapt_rate: float = 0.05
    """Forgetting rate of the online mismatch estimate (control.safety.AdaptiveCBF default). [guess]"""
    error_growth: float = 1.0
    """Growth rho of a one-step mismatch over the horizon (1: linear, no contraction assumed). [guess]"""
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
    (:class:`TipObserver` ``delay``). [choice]"""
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
        if self.cbf_form not in CBF_FORMS:
            raise ValueError(f"cbf_form = {self.cbf_form!r} must be one of {CBF_FORMS}")
        if self.check_horizon is not None and not (
            isinstance(self.check_horizon, int) and 1 <= self.check_horizon <= self.horizon
        ):
            raise ValueError(f"check_horizon = {self.check_horizon!r} must be an integer in [1, horizon]")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"fallback = {self.fallback!r} must be one of {FALLBACKS}")


class _CameraMismatch:
    """Mixin for the scene's filters: the one-step error they adapt to is the camera's persistent tip error.

    Two departures from feeding ``||x_obs - x_pred||`` of the whole state, both because of what the scene
    measures. The tube's ``h`` reads only (x, y), so the robust margin needs a bound on the (x, y)
    prediction error, not on the whole state's (whose norm mixes metres, metres per second and radians).
    And the camera's 1 mm noise enters each one-step error twice (in the state the prediction starts from
    and in the frame it is compared with): about 1.8 mm on average, which would keep the running maximum
    ``delta_hat`` near the noise's upper tail although the noise is not a model mismatch. The error passed
    on is therefore the norm of an exponential average (weight :attr:`smoothing` per period) of the
    camera's (x, y) innovation ``z - p_pred``: a persistent mismatch passes, zero-mean noise averages out.
    The scene sets :attr:`measured_tip` (the camera frame) before each period.

    Args:
        smoothing: weight of the newest innovation in the average, in (0, 1] (1: the raw error).
        *args, **kwargs: those of the filter class it is mixed into.
    """

    def __init__(self, *args, smoothing: float = 1.0, **kwargs):
        self.smoothing = check_scalar("smoothing", smoothing, "1", low=0.0, high=1.0, low_open=True)
        self.measured_tip = None
        """The camera's tip position (3,) [m] of the current period."""
        self._innovation = None
        super().__init__(*args, **kwargs)

    def reset(self) -> None:
        super().reset()
        self._innovation = None

    def update(self, observed_state, predicted_state) -> float:
        xo = torch.as_tensor(observed_state, dtype=torch.float64).reshape(-1)[:2]
        if self.measured_tip is not None:
            xo = torch.as_tensor(self.measured_tip, dtype=torch.float64).reshape(-1)[:2]
        predicted = torch.as_tensor(predicted_state, dtype=torch.float64).reshape(-1)
        xp = predicted[:2]
        r = xo - xp
        if self._innovation is None:
            self._innovation = r
        else:
            self._innovation = self._innovation + self.smoothing * (r - self._innovation)
        # the whole state, with the averaged innovation on (x, y) alone: the same error norm, and the state a
        # filter that reads h at the observed state (PaperCBF) needs
        observed = predicted.clone()
        observed[:2] = xp + self._innovation
        return super().update(observed, predicted)


class _TipCBF(_CameraMismatch, AdaptiveCBF):
    """:class:`AdaptiveCBF` adapting its mismatch estimate to the camera's tip (x, y) error."""


class _TipPaperCBF(_CameraMismatch, PaperCBF):
    """:class:`control.paper_cbf.PaperCBF` adapting to the camera's tip (x, y) error, as :class:`_TipCBF`."""


class _TipPassThrough(_CameraMismatch, PassThroughFilter):
    """:class:`PassThroughFilter` reporting the camera's tip (x, y) one-step error, as :class:`_TipCBF` does."""


class _DrawnSampler:
    """An :class:`control.sbmpc.SBMPC` whose next batch is drawn before ``GenericController.step`` asks.

    :meth:`draw` samples the batch (from the sampler's own generator, as ``sample`` would); ``sample``
    then hands that batch out. Everything else is the wrapped sampler's.
    """

    def __init__(self, sampler: SBMPC):
        self._sampler = sampler
        self._drawn = None

    def __getattr__(self, name):
        return getattr(self._sampler, name)

    def draw(self):
        self._drawn = self._sampler.sample()
        return self._drawn

    def sample(self):
        drawn, self._drawn = self._drawn, None
        return drawn if drawn is not None else self._sampler.sample()


class SharedRollout:
    """One model call for the candidates of many controllers (a :class:`control.dynamics.DynamicsModel` each).

    :meth:`view` gives each controller its own model. Per period, :meth:`run` takes every controller's
    state and drawn inputs, rolls them all out in one batched pass (``model.rollout``, with each view's
    offset when given), and stores each slice in its view; the controller's own ``rollout`` call
    then returns that slice. A call with other inputs than the stored ones (never, in the scene) is rolled
    out on its own and counted in :attr:`misses`.

    Args:
        model: the batched model (e.g. :class:`control.node.NeuralODE`), whose ``rollout(x0, U, offset=d)``
            takes an optional per-candidate offset added after every step.
        action_map: optional ``(m_model, m)`` matrix ``D``: the views take inputs ``v`` (m,) and the model
            gets ``u = D v + action_offset`` (the scene's bending command, see :func:`tendon_directions`).
        action_offset: ``(m_model,)`` constant part of the model's inputs (with ``action_map``).
    """

    def __init__(self, model, action_map=None, action_offset=None):
        self.model = model
        self.misses = 0
        self.action_map = None if action_map is None else np.asarray(action_map, dtype=np.float64)
        m_model = int(model.action_dim)
        self.action_offset = np.zeros(m_model) if action_offset is None else np.asarray(action_offset, float)
        self._map_t = None

    def to_model_inputs(self, V: torch.Tensor) -> torch.Tensor:
        """Model inputs ``(..., m_model)`` of view inputs ``V (..., m)``."""
        if self.action_map is None:
            return V
        if self._map_t is None or self._map_t[0].dtype != V.dtype or self._map_t[0].device != V.device:
            self._map_t = tuple(
                torch.as_tensor(a, dtype=V.dtype, device=V.device) for a in (self.action_map.T, self.action_offset)
            )
        return V @ self._map_t[0] + self._map_t[1]

    def view(self) -> _SharedView:
        """A new controller's model: ``state_dim``, ``action_dim``, ``dt`` and ``rollout`` of this batch."""
        return _SharedView(self)

    @torch.inference_mode()
    def run(self, views, states, inputs, offsets=None) -> float:
        """Roll out ``inputs[i]`` (K_i, H, m) from ``states[i]`` (n,) for each view; returns the wall time [s].

        With ``offsets`` (one (n,) tensor per view), each predicted step adds its view's offset:
        ``x_(k+1) = f(x_k, u_k) + d`` (the model's one-step bias on this trial, see :class:`TipObserver`).
        """
        start = time.perf_counter()
        counts = [U.shape[0] for U in inputs]
        x = torch.cat([x.expand(k, -1) for x, k in zip(states, counts, strict=True)])
        U = self.to_model_inputs(torch.cat(inputs))
        if offsets is None:
            X = self.model.rollout(x, U)
        else:
            d = torch.cat([o.to(x).expand(k, -1) for o, k in zip(offsets, counts, strict=True)])
            X = self.model.rollout(x, U, offset=d)
        for view, x0, Ui, part in zip(views, states, inputs, torch.split(X, counts), strict=True):
            view.prepared = (x0, Ui, part)
        return time.perf_counter() - start


class TipObserver:
    """State estimate of one arm from the camera, the steppers and the learned model's own prediction.

    The camera's 1 mm noise makes the state map's backward-difference velocity noisy by
    ``sqrt(2) x 1 mm / 20 ms = 71 mm/s``, four times the path speed; fed to the model, that noise swings
    the predicted tip by millimetres. The observer blends the controller's prediction of the current
    state (the chosen candidate's first predicted state) with the camera, as a steady-state Kalman
    (alpha-beta) filter whose process model is the Neural ODE: with the innovation ``r = z - p_pred``,
    ``p = p_pred + alpha r`` and ``v = v_pred + (beta / dt) r``; the capstan angles come from the steppers
    as they are. The same innovation integrates the model's one-step bias on this arm,
    ``d_p <- d_p + offset_gain r`` (and ``d_v = d_p / dt``), which the predictions add every step
    (``x_(k+1) = f(x_k, u_k) + d``, the standard offset-free MPC augmentation: the Neural ODE predicts the
    average arm of its training data, and a trial's arm, its slack above all, settles elsewhere for the
    same commands). docs/scenes.md has the measurements behind the gains.

    With a camera ``delay`` of d periods, the frame seen now shows the tip d periods ago: the innovation
    compares it with the prediction made for that period, ``r = z_k - p_pred(k - d)``, and corrects the
    current prediction, which the model made with the inputs already sent since (a delayed measurement
    update carried forward by the model). :attr:`compensated` is the frame carried forward to now,
    ``z_k + p_pred(k) - p_pred(k - d)``, what the filter's mismatch estimate compares with its prediction,
    so that the latency is not taken for a model error.

    Args:
        position_gain: alpha in (0, 1].
        velocity_gain: beta in [0, 2).
        offset_gain: integration gain of ``d`` per period, in [0, 1].
        dt: control period [s].
        delay: the camera's latency in whole control periods, >= 0 (0: the frame is of now).
    """

    def __init__(self, *, position_gain: float, velocity_gain: float, offset_gain: float, dt: float, delay: int = 0):
        self.position_gain = float(position_gain)
        self.velocity_gain = float(velocity_gain)
        self.offset_gain = float(offset_gain)
        self.dt = float(dt)
        if isinstance(delay, bool) or not isinstance(delay, int | np.integer) or delay < 0:
            raise ValueError(f"delay = {delay!r} must be an integer >= 0 (control periods)")
        self.delay = int(delay)
        self._predicted: deque = deque(maxlen=self.delay + 1)  # the predicted tip of the last d + 1 periods
        self.compensated = np.full(3, math.nan)
        """The camera's tip carried forward to now by the model [m] (the frame itself when ``delay = 0``)."""
        self.offset = torch.zeros(STATE_DIM, dtype=torch.float64)
        """``d`` [state units], shape (n,): added to every predicted step."""
        self.innovation = np.full(3, math.nan)
        """The last innovation ``z - p_pred`` [m] (NaN before the first prediction)."""

    def __call__(self, camera_tip, capstan_angle, predicted) -> np.ndarray:
        """The state estimate (n,) from the camera tip position (3,) [m], the stepper angles (4,) [rad] and
        the prediction of the current state made one period ago (``None`` at the start: the arm is at rest)."""
        z = np.asarray(camera_tip, dtype=np.float64)
        state = np.zeros(STATE_DIM)
        state[6:] = capstan_angle
        if predicted is None:
            state[:3] = z
            self.compensated = z
            return state
        pred = torch.as_tensor(predicted).detach().to("cpu", torch.float64).numpy()
        self._predicted.append(pred[:3].copy())
        if len(self._predicted) <= self.delay:  # no prediction of the frame's period yet: nothing to correct
            state[:6] = pred[:6]
            self.compensated = z
            self.innovation = np.zeros(3)
            return state
        then = self._predicted[0]  # the prediction for the frame's period, as believed now
        r = z - then
        self.innovation = r
        self.compensated = z if self.delay == 0 else z + (pred[:3] - then)
        state[:3] = pred[:3] + self.position_gain * r
        state[3:6] = pred[3:6] + (self.velocity_gain / self.dt) * r
        if self.delay:  # the kept predictions were made before this correction: shift them by it, so that a
            # later frame is compared with what is believed now and no correction is applied twice
            for kept in self._predicted:
                kept += self.position_gain * r
        self.offset[:3] += torch.as_tensor(self.offset_gain * r)
        self.offset[3:6] = self.offset[:3] / self.dt
        return state


class _SharedView:
    """One controller's :class:`control.dynamics.DynamicsModel` face of a :class:`SharedRollout`."""

    def __init__(self, owner: SharedRollout):
        self.owner = owner
        self.state_dim = int(owner.model.state_dim)
        self.action_dim = int(owner.model.action_dim if owner.action_map is None else owner.action_map.shape[1])
        self.dt = float(owner.model.dt)
        self.prepared = None

    def rollout(self, x0, U):
        prepared, self.prepared = self.prepared, None
        if prepared is not None:
            x, U_prepared, X = prepared
            if U is U_prepared and torch.equal(x0[0], x):
                return X
        self.owner.misses += 1
        return self.owner.model.rollout(x0, self.owner.to_model_inputs(U))


def tendon_directions(arm: RodArmConfig) -> np.ndarray:
    """Lab (x, y) direction ``D`` (4, 2) toward which pulling each tendon bends the arm.

    Tendon k's material offset direction rotated by the clamp frame (models.md 1.3: the rod bends toward
    the pulled tendon); for the default arm, tendons 0-3 bend it toward +x, -y, -x, +y. The controllers
    act through a bending command ``v = (v_x, v_y)`` [rad] and the capstans get ``u = D v + c``: each
    tendon is pulled by the component of ``v`` along its direction and its antagonist paid out by as
    much, on top of a common take-up ``c`` of the nominal slack (ControllerConfig.slack_takeup). With four
    free capstans the sampling controller also tried co-contraction, which moves nothing but the tension,
    and pay-outs, which with slack move nothing either; the learned model, trained on arms of every slack
    in its range, cannot tell which of them a trial's arm answers to (docs/scenes.md).
    """
    x, y, z, w = arm.base_quaternion
    u = np.array([x, y, z])
    out = np.empty((TENDON_COUNT, 2))
    for k, phi in enumerate(np.radians(arm.tendon_angles)):
        v = np.array([math.cos(phi), math.sin(phi), 0.0])
        r = 2.0 * u.dot(v) * u + (w * w - u.dot(u)) * v + 2.0 * w * np.cross(u, v)
        out[k] = r[:2]
    return out


def tip_eps(model, horizon: int) -> np.ndarray:
    """The checkpoint's conformal bound eps_j (j = 1..horizon) on the tip's (x, y) prediction error [m].

    Reads the tip-position bound training calibrates (``extra["conformal_groups"]["tip_position"]``, from
    the arm's state map), else ``extra["conformal_tip"]`` (checkpoints of softsim 0.1.2 and earlier), else
    ``extra["conformal"]``. A bound on a superset of (x, y), such as the tip position (x, y, z), bounds
    the (x, y) error too; one over the whole state (metres, metres per second and radians together) is
    refused: its norm is not a length.

    Raises:
        ValueError: if the checkpoint has no bound on components including 0 and 1, or one shorter than
            the horizon.
    """
    extra = getattr(model, "extra", {}) or {}
    candidates = [(extra.get("conformal_groups") or {}).get("tip_position"), extra.get("conformal_tip")]
    for stored in [*candidates, extra.get("conformal")]:
        if stored:
            bound = ConformalBound.from_dict(stored)
            if bound.components is not None and {0, 1} <= set(bound.components):
                break
    else:
        raise ValueError(
            "the checkpoint carries no conformal bound on the tip position; train it with `softsim train` on "
            "arm data (softsim 0.1.3 or later calibrates one), with too few held-out windows it has none"
        )
    if bound.horizon < horizon:
        raise ValueError(f"the checkpoint's tip bound covers {bound.horizon} steps, the horizon is {horizon}")
    return np.asarray(bound.eps[:horizon], dtype=np.float64)


# ------------------------------------------------------------------------------------------------ runs
@dataclass
class _Group:
    """One controller over all trials: its plant batch, its per-trial controllers and what they did."""

    name: str
    plant: object
    controllers: list
    views: list = field(default_factory=list)
    observers: list = field(default_factory=list)  # TipObserver per trial (sampling controllers)
    tip: list = field(default_factory=list)  # true tip positions (W, 3) per period [m]
    observed: list = field(default_factory=list)  # camera tip positions (W, 3) per period [m]
    commands: list = field(default_factory=list)  # (W, 4) per period [rad]
    tsf: list = field(default_factory=list)  # (W,) per period [m]
    intervened: list = field(default_factory=list)  # (W,) bool per period
    fallback: list = field(default_factory=list)  # (W,) bool per period
    step_s: list = field(default_factory=list)  # (W,) controller time per trial per period [s]
    prediction_error: list = field(default_factory=list)  # (W,) one-step tip error [m]
    mismatch: list = field(default_factory=list)  # (W,) the CBF's delta_hat [m]
    predicted: list = field(default_factory=list)  # (W, H, 2) the chosen candidate's tip (x, y) [m]
    degraded: list = field(default_factory=list)  # (W,) bool: the CBF's monitor flagged the period

    def append_period(self, spent, intervened, fallback, err, mismatch, predicted, degraded=None) -> None:
        """Keep one period's per-trial controller records."""
        self.degraded.append(np.zeros(len(spent), dtype=bool) if degraded is None else np.asarray(degraded, bool))
        self.step_s.append(np.asarray(spent, dtype=np.float64))
        self.intervened.append(np.asarray(intervened, dtype=bool))
        self.fallback.append(np.asarray(fallback, dtype=bool))
        self.prediction_error.append(np.asarray(err, dtype=np.float64))
        self.mismatch.append(np.asarray(mismatch, dtype=np.float64))
        self.predicted.append(np.asarray(predicted, dtype=np.float64))


class _Inline:
    """An executor that runs each call at once (for CUDA plants, which are asynchronous already)."""

    def submit(self, fn, *args):
        future = Future()
        future.set_result(fn(*args))
        return future

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _plant_executor(device: str):
    """Where plants step: a second thread on CPU (a Warp launch releases the GIL), inline elsewhere."""
    if device == "cpu":
        return ThreadPoolExecutor(max_workers=1, thread_name_prefix="arm-square-plant")
    return _Inline()


def _torch_device(device: str) -> torch.device:
    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.device(device)
    return torch.device("cpu")


def _bend_limit(directions: np.ndarray, common: float) -> float:
    """Largest |v_x|, |v_y| [rad] for which every capstan command ``D v + common`` stays in the training box."""
    return (arm_datagen.COMMAND_LIMIT - common) / float(np.abs(directions).sum(axis=1).max())


def _mpc_controller(view, cost, tube, eps, settings: ControllerConfig, *, safety: bool, seed: int, device, limit):
    sampler = SBMPC(
        view,
        cost,
        horizon=settings.horizon,
        samples=settings.samples,
        lambda_=settings.lambda_,
        noise_sigma=settings.noise_sigma,
        action_low=-limit,
        action_high=limit,
        rate_limit=settings.rate_limit,
        smoothing=settings.smoothing,
        generator=torch.Generator(device).manual_seed(seed),
    )
    if safety:
        form = {"robust": (_TipCBF, {"error_growth": settings.error_growth}), "paper": (_TipPaperCBF, {})}
        cls, specific = form[settings.cbf_form]
        safety_filter = cls(
            tube,
            gamma=settings.gamma,
            eps=eps,
            adapt_rate=settings.adapt_rate,
            fallback_tolerance=settings.fallback_tolerance,
            check_horizon=settings.check_horizon,
            fallback=settings.fallback,
            smoothing=settings.mismatch_smoothing,
            **specific,
        )
    else:
        safety_filter = _TipPassThrough(tube, smoothing=settings.mismatch_smoothing)
    controller = GenericController(view, _DrawnSampler(sampler), safety_filter)
    controller.reset(seed, initial_action=np.zeros(BEND_DIM))
    return controller


def simulate(
    model,
    *,
    trials: int,
    seed: int = 0,
    task: SquareTask | None = None,
    trial_config: TrialConfig | None = None,
    settings: ControllerConfig | None = None,
    arm: RodArmConfig | None = None,
    controllers=CONTROLLERS,
    seconds: float | None = None,
    device: str | None = None,
    recorder=None,
    keep_frames: bool = False,
    progress: bool = False,
) -> dict:
    """Run ``trials`` trials of every controller in ``controllers``; return the raw per-period records.

    Args:
        model: the arm's Neural ODE (``control.node.NeuralODE``, state n = 10, m = 4) with a conformal
            bound on the tip position in its checkpoint metadata.
        trials: number of trials, >= 1.
        seed: seeds every draw (parameters, camera noise, samplers).
        task, trial_config, settings, arm: scene configuration (defaults: the paper's task).
        controllers: a subset of :data:`CONTROLLERS`.
        seconds: trial length [s] (default: the whole task, lead-in plus laps).
        device: Warp device of the plants (and the torch device of the controllers when it is CUDA).
        recorder: an optional :class:`softsim.viz.ArmRecorder`: trial 0 of the first controller's rod, the
            reference and the tube, and trial 0's TSF of every controller are logged to it.
        keep_frames: also return trial 0's rod of the first controller per period (``"frames"``: a list of
            (node positions (N + 1, 3), tendon tensions (4,))), for :func:`record_result` later.
        progress: show a progress bar.

    Returns:
        ``{"parameters": [per trial], "steps": T, "reference": (T + 1, 2), "eps": tip bound or None,
        "rollout_misses": int, "groups": {controller: records}}``; each controller's records are arrays
        over (trial, period): ``tip`` and ``observed`` (W, T + 1, 3) (true and camera tip [m]),
        ``commands`` (W, T, 4) [rad], ``tsf`` (W, T + 1) [m], ``intervened`` and ``fallback`` (W, T),
        ``step_s`` (W, T) [s], ``prediction_error`` and ``mismatch`` (W, T) [m], ``predicted``
        (W, T, H, 2) (the chosen candidate's tip (x, y) [m]).

    Raises:
        ValueError: on a bad argument or a model that does not fit the arm or the task.
    """
    from tqdm import tqdm

    from softsim.arm.plant import ArmPlant
    from softsim.device import resolve_device

    task = task or SquareTask()
    trial_config = trial_config or TrialConfig()
    settings = settings or ControllerConfig()
    arm = arm or arm_datagen.CONFIG
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise ValueError(f"trials = {trials!r} must be an integer >= 1")
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        raise ValueError(f"controllers must be a non-empty subset of {CONTROLLERS}, got {tuple(controllers)}")
    if (model.state_dim, model.action_dim) != (STATE_DIM, ACTION_DIM):
        raise ValueError(
            f"the arm model must have n = {STATE_DIM}, m = {ACTION_DIM}; got {model.state_dim}, {model.action_dim}"
        )
    if not math.isclose(model.dt, task.control_dt, rel_tol=1e-9):
        raise ValueError(f"the model's period {model.dt} s differs from the task's {task.control_dt} s")
    device = resolve_device(device)
    tdev = _torch_device(device)
    model = model.to(tdev).eval()
    steps = task.step_count(seconds)
    H = settings.horizon
    dt = task.control_dt
    tube = PhasedTube(task)
    eps = tip_eps(model, H) if "sbmpc-cbf" in controllers else None
    # Reference positions per period, a horizon past the end (the cost of the last periods looks ahead).
    reference_xy = task.reference(np.arange(steps + H + 1) * dt)
    ref_full = np.zeros((steps + H + 1, STATE_DIM))
    ref_full[:, :2] = reference_xy
    ref_full[1:, 3:5] = np.diff(reference_xy, axis=0) / dt  # backward differences, as the state map's velocity
    weights = np.zeros(STATE_DIM)
    weights[:2] = settings.position_weight
    weights[3:5] = settings.velocity_weight
    terminal = np.zeros(STATE_DIM)
    terminal[:2] = settings.terminal_weight
    cost = QuadraticCost(
        state_weight=weights,
        action_weight=settings.action_weight,
        reference=ref_full[1 : H + 1],
        terminal_weight=terminal,
    )

    parameters = [draw_trial_parameters(trial_config, arm, seed=seed, trial=i) for i in range(trials)]
    stacked = {name: np.array([p[name] for p in parameters]) for name in parameters[0]}
    camera = CameraConfig(noise_std=trial_config.camera_noise, latency=trial_config.camera_latency)
    camera_seed = int(np.random.SeedSequence(seed, spawn_key=(1,)).generate_state(1)[0])
    sampler_seeds = [int(np.random.SeedSequence(seed, spawn_key=(2, i)).generate_state(1)[0]) for i in range(trials)]
    directions = tendon_directions(arm)
    common = np.full(TENDON_COUNT, settings.slack_takeup)
    limit = _bend_limit(directions, settings.slack_takeup)
    shared = SharedRollout(model, action_map=directions, action_offset=common)
    kp, ki, kd = settings.pid_gains

    groups: list[_Group] = []
    for name in controllers:
        plant = ArmPlant(
            arm,
            world_count=trials,
            device=device,
            seed=camera_seed,
            control_dt=dt,
            dt=trial_config.solver_dt_fraction * arm.critical_dt,
            camera=camera,
            parameters=stacked,
        )
        group = _Group(name=name, plant=plant, controllers=[])
        if name == "pid":
            group.controllers = [
                PID(
                    kp=kp,
                    ki=ki,
                    kd=kd,
                    dt=dt,
                    action_low=-limit,
                    action_high=limit,
                    measured_indices=np.arange(BEND_DIM),
                    reference=reference_xy[1],
                )
                for _ in range(trials)
            ]
        else:
            group.views = [shared.view() for _ in range(trials)]
            group.observers = [
                TipObserver(
                    position_gain=settings.position_gain,
                    velocity_gain=settings.velocity_gain,
                    offset_gain=settings.offset_gain,
                    dt=dt,
                    delay=round(trial_config.camera_latency / dt) if settings.compensate_latency else 0,
                )
                for _ in range(trials)
            ]
            group.controllers = [
                _mpc_controller(
                    v, cost, tube, eps, settings, safety=name == "sbmpc-cbf", seed=s, device=tdev, limit=limit
                )
                for v, s in zip(group.views, sampler_seeds, strict=True)
            ]
        groups.append(group)

    def true_tip(plant):
        return plant.node_positions()[:, -1].astype(np.float64)

    obs = {}
    for g in groups:
        obs[g.name] = g.plant.reset()
        tip = true_tip(g.plant)
        g.tip.append(tip)
        g.observed.append(obs[g.name][:, :3].copy())
        g.tsf.append(tube.tsf(tip[:, :2], 0))

    def pid_period(g: _Group, k: int) -> np.ndarray:
        """Actions (W, 4) of the PID group for period k (feed-forward plus PID on the camera's tip)."""
        feedforward = settings.pid_feedforward * reference_xy[k + 1]
        actions, spent = [], []
        for c, z in zip(g.controllers, obs[g.name], strict=True):
            t0 = time.perf_counter()
            # The PID's limits leave room for the feed-forward, so that its anti-windup sees the real ones.
            c.action_low, c.action_high = -limit - feedforward, limit - feedforward
            c.set_reference(reference_xy[k + 1])
            u, _ = c.step(z[:2])  # the camera's tip (x, y)
            actions.append(directions @ (u + feedforward) + common)
            spent.append(time.perf_counter() - t0)
        nan = np.full(trials, math.nan)
        no = np.zeros(trials, dtype=bool)
        g.append_period(spent, no, no, nan, nan, np.full((trials, H, 2), math.nan))
        return np.array(actions)

    def mpc_period(g: _Group) -> np.ndarray:
        """Actions (W, 4) of a sampling group: observe, draw, one rollout call for all trials, step each."""
        xs, Us, draw_s = [], [], []
        for w, (c, est) in enumerate(zip(g.controllers, g.observers, strict=True)):
            t0 = time.perf_counter()
            z = obs[g.name][w]
            x = est(z[:3], z[7 : 7 + TENDON_COUNT], c.predicted_next)
            c.safety_filter.measured_tip = est.compensated
            Us.append(c.sampler.draw().actions)
            xs.append(torch.as_tensor(x, dtype=torch.float32, device=tdev))
            draw_s.append(time.perf_counter() - t0)
        offsets = [est.offset for est in g.observers] if settings.offset_gain > 0 else None
        share = shared.run(g.views, xs, Us, offsets) / trials
        actions, spent, intervened, fallback, err, mismatch, predicted, degraded = [], [], [], [], [], [], [], []
        for c, x, drawn in zip(g.controllers, xs, draw_s, strict=True):
            t0 = time.perf_counter()
            u, record = c.step(x)
            actions.append(directions @ u + common)
            spent.append(time.perf_counter() - t0 + drawn + share)
            intervened.append(record.intervened)
            fallback.append(record.fallback)
            err.append(record.prediction_error)
            mismatch.append(getattr(c.safety_filter, "mismatch", math.nan))
            degraded.append(bool(getattr(c.safety_filter, "degraded", False)))
            predicted.append(c.mapping.predictions[record.chosen_index, :, :2].double().cpu().numpy())
        g.append_period(spent, intervened, fallback, err, mismatch, predicted, degraded)
        return np.array(actions)

    def observe_step(g: _Group, k: int) -> None:
        """Collect group g's plant step into period k's records."""
        obs[g.name] = stepping.pop(g.name).result()
        tip = true_tip(g.plant)
        g.tip.append(tip)
        g.observed.append(obs[g.name][:, :3].copy())
        g.tsf.append(tube.tsf(tip[:, :2], k))
        if g is groups[0] and collect:
            frames.append((g.plant.node_positions()[0], g.plant.state.tendon_tension.numpy()[0]))

    # The groups are independent, so they run staggered: while one group's plant steps on the second core
    # (a Warp launch releases the GIL), the next group's controllers plan here; by the time a group comes
    # round again its step is done. Each sampling group rolls all its trials out in one Neural ODE call.
    stepping: dict = {}
    frames: list = []
    collect = recorder is not None or keep_frames
    if collect:
        frames.append((groups[0].plant.node_positions()[0], groups[0].plant.state.tendon_tension.numpy()[0]))
    bar = tqdm(total=steps, unit="period", disable=not progress, desc="arm-square")
    with bar, _plant_executor(device) as pool:  # the bar ends its line on an interruption too
        for k in range(steps):
            cost.set_reference(ref_full[k + 1 : k + H + 1])
            for g in groups:
                if g.name in stepping:
                    observe_step(g, k)
                U_g = pid_period(g, k) if g.name == "pid" else mpc_period(g)
                g.commands.append(U_g)
                stepping[g.name] = pool.submit(g.plant.step, U_g)
            bar.update(1)
        for g in groups:
            observe_step(g, steps)
    result = {
        "parameters": parameters,
        "steps": steps,
        "reference": reference_xy[: steps + 1],
        "eps": None if eps is None else eps.tolist(),
        "rollout_misses": shared.misses,
        "groups": {
            g.name: {
                "tip": np.stack(g.tip, axis=1),  # (W, T + 1, 3)
                "observed": np.stack(g.observed, axis=1),
                "commands": np.stack(g.commands, axis=1),  # (W, T, 4)
                "tsf": np.stack(g.tsf, axis=1),  # (W, T + 1)
                "intervened": np.stack(g.intervened, axis=1),
                "fallback": np.stack(g.fallback, axis=1),
                "step_s": np.stack(g.step_s, axis=1),
                "prediction_error": np.stack(g.prediction_error, axis=1),
                "mismatch": np.stack(g.mismatch, axis=1),
                "predicted": np.stack(g.predicted, axis=1),  # (W, T, H, 2)
                "degraded": np.stack(g.degraded, axis=1),  # (W, T)
            }
            for g in groups
        },
    }
    if collect:
        result["frames"] = frames
    if recorder is not None:
        record_result(recorder, result, task)
    return result


def record_result(recorder, result: dict, task: SquareTask) -> None:
    """Log a result of :func:`simulate` (with ``"frames"``) to ``recorder``: the tube and the reference,
    the first controller's trial-0 rod per period, and trial 0's TSF of every controller [mm]."""
    groups = list(result["groups"].values())
    _log_static(recorder, task, float(groups[0]["tip"][0, 0, 2]))
    for k, (nodes, tension) in enumerate(result["frames"]):
        recorder.log_arm(k, k * task.control_dt, nodes, tension)
        recorder.log_scalars("tsf", [1e3 * float(g["tsf"][0, k]) for g in groups])


@contextlib.contextmanager
def _interrupts_ignored():
    """SIGINT ignored while worker processes are spawned, so that they inherit that.

    Ctrl-C reaches the whole process group; a Python started with SIGINT ignored never raises
    KeyboardInterrupt, so the workers print nothing and the parent stops them. Outside the main thread
    (where signal handlers cannot be set) this does nothing.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _simulate_lane(model_path: str, threads: int, kwargs: dict) -> dict:
    """:func:`simulate` in a worker process: one torch thread, the model loaded from its checkpoint."""
    import threading

    from tqdm import tqdm

    from control.node import NeuralODE

    # tqdm's default lock is a multiprocessing semaphore, even for a disabled bar; a worker stopped on
    # Ctrl-C would leave it behind (and the resource tracker warn). A worker draws no bar: a thread lock.
    tqdm.set_lock(threading.RLock())
    torch.set_num_threads(threads)
    net = NeuralODE.load(model_path, robot="arm", state_dim=STATE_DIM, action_dim=ACTION_DIM)
    return simulate(net, **kwargs)


def simulate_lanes(model_path, *, processes: int, progress: bool = False, keep_frames: bool = False, **kwargs) -> dict:
    """:func:`simulate` with the controllers split over ``processes`` processes; the same records.

    The controller groups share nothing but their seeds (each trial's arm, the camera noise and the
    samplers are drawn from the run seed alone), so each process runs a subset: the first controller in
    this process (with the progress bar and the frames; it keeps its torch thread setting, which
    ``softsim run`` sets to one), the others spread over worker processes (spawned, one torch thread
    each). On the 2-core CPU this puts the two sampling controllers on separate cores.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from control.node import NeuralODE

    controllers = tuple(kwargs.pop("controllers", CONTROLLERS))
    lanes = [list(controllers[i::processes]) for i in range(min(processes, len(controllers)))]
    net = NeuralODE.load(model_path, robot="arm", state_dim=STATE_DIM, action_dim=ACTION_DIM)
    if len(lanes) == 1:
        return simulate(net, controllers=controllers, progress=progress, keep_frames=keep_frames, **kwargs)
    context = multiprocessing.get_context("spawn")
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=len(lanes) - 1, mp_context=context)
    workers: set = set()
    try:
        with _interrupts_ignored():  # workers start with Ctrl-C ignored: the parent alone handles it
            futures = [
                pool.submit(_simulate_lane, str(model_path), 1, {**kwargs, "controllers": lane}) for lane in lanes[1:]
            ]
            workers = set(multiprocessing.active_children()) - before
        first = simulate(net, controllers=lanes[0], progress=progress, keep_frames=keep_frames, **kwargs)
        others = [f.result() for f in futures]
    except BaseException:  # Ctrl-C or an error here: the other lanes' work is lost, stop it now
        for process in workers:
            process.terminate()
        pool.shutdown(wait=True, cancel_futures=True)  # joins the pool's threads, closes its queues
        raise
    pool.shutdown()
    results = [first, *others]
    merged = {k: v for k, v in first.items() if k not in ("groups", "eps", "rollout_misses")}
    merged["eps"] = next((r["eps"] for r in results if r["eps"] is not None), None)
    merged["rollout_misses"] = sum(r["rollout_misses"] for r in results)
    merged["groups"] = {c: next(r["groups"][c] for r in results if c in r["groups"]) for c in controllers}
    return merged


# --------------------------------------------------------------------------------------------- metrics
def summarize(result: dict, task: SquareTask) -> dict:
    """Per-trial and overall metrics of each controller from :func:`simulate`'s records.

    Per trial: ``tsf_min_mm`` (smallest TSF of the true tip over the trial), ``tracking_rmse_mm`` (RMS of
    the true tip's (x, y) distance from the time-indexed reference over every period after the start),
    ``violations`` (periods with TSF < 0), ``interventions`` and ``fallbacks`` (periods in which the CBF
    replaced the optimum, or found no admissible candidate), ``degraded`` (periods the CBF's monitor
    flagged: a sustained fallback or errors beyond the calibrated bound), ``step_ms`` and ``step_ms_p90`` (median and
    90th percentile of the controller's time per period and trial; the shared rollout is split evenly).
    Overall: the minimum TSF, the RMSE pooled over trials, the sums of the counts, the number of trials
    with a violation, and the timing percentiles over all periods.
    """
    ref = result["reference"][None]
    out = {}
    for name, g in result["groups"].items():
        tsf = g["tsf"] * 1e3
        err2 = ((g["tip"][:, 1:, :2] - ref[:, 1:]) ** 2).sum(-1) * 1e6
        step_ms = g["step_s"] * 1e3
        trials = []
        for w in range(tsf.shape[0]):
            trials.append(
                {
                    "trial": w,
                    "tsf_min_mm": float(tsf[w].min()),
                    "tsf_min_time_s": float(np.argmin(tsf[w]) * task.control_dt),
                    "tracking_rmse_mm": float(np.sqrt(err2[w].mean())),
                    "violations": int((tsf[w] < 0).sum()),
                    "interventions": int(g["intervened"][w].sum()),
                    "fallbacks": int(g["fallback"][w].sum()),
                    "degraded": int(g["degraded"][w].sum()),
                    "step_ms": float(np.median(step_ms[w])),
                    "step_ms_p90": float(np.percentile(step_ms[w], 90)),
                    "parameters": result["parameters"][w],
                }
            )
        out[name] = {
            "overall": {
                "trials": len(trials),
                "tsf_min_mm": float(tsf.min()),
                "tracking_rmse_mm": float(np.sqrt(err2.mean())),
                "violations": int((tsf < 0).sum()),
                "violating_trials": int(((tsf < 0).any(axis=1)).sum()),
                "interventions": int(g["intervened"].sum()),
                "fallbacks": int(g["fallback"].sum()),
                "degraded": int(g["degraded"].sum()),
                "step_ms": float(np.median(step_ms)),
                "step_ms_p90": float(np.percentile(step_ms, 90)),
            },
            "trials": trials,
        }
    return out


def format_table(metrics: dict) -> str:
    """The overall metrics as a fixed-width table, one row per controller."""
    head = (
        f"{'controller':<11} {'TSF min [mm]':>12} {'RMSE [mm]':>10} {'violations':>10} {'viol. trials':>12} "
        f"{'interventions':>13} {'fallbacks':>9} {'step [ms]':>9}"
    )
    rows = [head, "-" * len(head)]
    for name, m in metrics.items():
        o = m["overall"]
        rows.append(
            f"{name:<11} {o['tsf_min_mm']:>12.2f} {o['tracking_rmse_mm']:>10.2f} {o['violations']:>10d} "
            f"{o['violating_trials']:>9d}/{o['trials']:<2d} {o['interventions']:>13d} {o['fallbacks']:>9d} "
            f"{o['step_ms']:>9.2f}"
        )
    return "\n".join(rows)


# ------------------------------------------------------------------------------------------------ plots
def tube_outlines(task: SquareTask, *, resolution: float = 2.5e-4) -> dict[str, list[np.ndarray]]:
    """Boundaries of the safety tube as polylines (N, 2) [m]: the level set TSF = 0 of each phase.

    Returns ``{"square": [...], "lead_in": [...]}`` (the square's tube has an outer and an inner boundary).
    """
    import contourpy

    tube = PhasedTube(task)
    half = 0.5 * task.side + 2.0 * task.tube_radius
    grid = np.arange(-half, half + resolution, resolution)
    X, Y = np.meshgrid(grid, grid)
    xy = np.stack([X, Y], axis=-1)
    out = {}
    for name, step in (("lead_in", 0), ("square", task.lead_in_steps)):
        h = tube.tsf(xy, step)
        out[name] = [np.asarray(line) for line in contourpy.contour_generator(X, Y, h).lines(0.0)]
    return out


def plot_tsf(metrics: dict, result: dict, task: SquareTask, path) -> None:
    """Box plot of the TSF over every period of every trial, per controller, with each trial's minimum.

    The TSF is ``task.tube_radius - dist(tip, path)``, as the y label says; the legend lies below the axes,
    clear of the lines at 0 and at the paper's TSF min.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["groups"])
    data = [result["groups"][n]["tsf"].ravel() * 1e3 for n in names]
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(names), 4.6), layout="constrained")
    ax.boxplot(data, whis=(0, 100), widths=0.5, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names)
    for i, n in enumerate(names):
        mins = [t["tsf_min_mm"] for t in metrics[n]["trials"]]
        ax.plot(
            np.full(len(mins), i + 1.3), mins, "v", color="tab:red", ms=4, label="trial minimum" if i == 0 else None
        )
    ax.axhline(0.0, color="k", lw=0.8)
    paper = PAPER["tsf_min_mm"]
    ax.axhline(paper, color="tab:green", lw=0.8, ls="--", label=f"paper's TSF min ({paper:.2f} mm)")
    ax.set_ylabel(f"TSF [mm] ({1e3 * task.tube_radius:g} mm - distance from the path)")
    ax.set_title(f"arm-square: TSF over {len(metrics[names[0]]['trials'])} trials (whiskers: min, max)")
    fig.legend(loc="outside lower center", ncols=2, fontsize=8)
    fig.savefig(path, dpi=120, bbox_inches="tight")  # "tight": a legend wider than a narrow figure stays in
    plt.close(fig)


def plot_trajectories(result: dict, task: SquareTask, path) -> None:
    """Top view per controller: the tube, the reference and every trial's true tip trace."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["groups"])
    outlines = tube_outlines(task)
    ref = result["reference"] * 1e3
    fig, axes = plt.subplots(1, len(names), figsize=(4.4 * len(names), 4.6), squeeze=False)
    lim = 0.5e3 * task.side + 3e3 * task.tube_radius
    for ax, name in zip(axes[0], names, strict=True):
        for line in outlines["square"]:
            ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, color="tab:green", lw=0.8)
        for line in outlines["lead_in"]:
            ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, color="tab:green", lw=0.5, ls=":")
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8, label="reference", zorder=3)
        tips = result["groups"][name]["tip"] * 1e3
        for w in range(tips.shape[0]):
            ax.plot(tips[w, :, 0], tips[w, :, 1], lw=0.6, alpha=0.8)
        ax.set_title(name)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
    axes[0, 0].set_ylabel("y [mm]")
    fig.suptitle("arm-square, top view: tube (green), reference (dashed), tip of every trial")
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")  # tight_layout alone left the x labels below the edge
    plt.close(fig)


def _log_static(recorder, task: SquareTask, z: float) -> None:
    import rerun as rr

    def lift(line):
        return np.column_stack([line, np.full(len(line), z)]).astype(np.float32)

    path = np.concatenate([task.lead_in(), task.square()[1:]])
    recorder.log_static("world/task/reference", rr.LineStrips3D([lift(path)], radii=0.0008, colors=[[40, 40, 40]]))
    outlines = tube_outlines(task)
    recorder.log_static(
        "world/task/tube",
        rr.LineStrips3D([lift(line) for line in outlines["square"]], radii=0.0006, colors=[[60, 170, 60]]),
    )
    recorder.log_static(
        "world/task/lead_in_tube",
        rr.LineStrips3D([lift(line) for line in outlines["lead_in"]], radii=0.0004, colors=[[150, 200, 150]]),
    )


# ------------------------------------------------------------------------------------------------- run
PAPER = {"tsf_min_mm": 0.70, "violations": 0, "trials": 10}
"""The paper's figures for its controller on this task: TSF min 0.70 mm, no violation in 10 trials."""


def default_cache_dir() -> Path:
    """``$SOFTSIM_CACHE`` if set, else ``~/.cache/softsim``."""
    return Path(os.environ.get("SOFTSIM_CACHE") or Path.home() / ".cache" / "softsim")


def run_arm_square(
    *,
    trials: int = 10,
    out,
    device: str | None = None,
    plant: str = "sim",
    seed: int = 0,
    cache_dir=None,
    model=None,
    rebuild_model: bool = False,
    model_recipe: dict | None = None,
    seconds: float | None = None,
    task: SquareTask | None = None,
    trial_config: TrialConfig | None = None,
    settings: ControllerConfig | None = None,
    controllers=CONTROLLERS,
    record: bool = True,
    processes: int | None = None,
    progress: bool = True,
    log=print,
) -> dict:
    """Run the scene: ``trials`` trials of each controller; write metrics, plots and a recording to ``out``.

    Args:
        trials: number of trials, >= 1 (the paper's comparison uses 10).
        out: output directory (created): ``metrics.json``, ``tsf_boxplot.png``, ``trajectories.png`` and
            ``arm-square.rrd`` (trial 0, rod, reference, tube, tip trace, TSF of each controller).
        device: Warp device (see :func:`softsim.device.resolve_device`).
        plant: one of :data:`PLANTS`.
        seed: seeds the trials' parameters, the camera noise and the samplers.
        cache_dir: where :func:`scenes.arm_model.build_arm_model` keeps a model it builds (default
            :func:`default_cache_dir`).
        model: a checkpoint to use (``softsim train`` writes one); ``None``: the model shipped with the
            package (:mod:`scenes.shipped`), or one built with the recipe if ``rebuild_model``.
        rebuild_model: build the model from simulated data and training instead of loading the shipped
            one (6 to 7 minutes on a 2-core CPU the first time, then found in the cache).
        model_recipe: keyword arguments of :func:`scenes.arm_model.build_arm_model` (episodes, seconds,
            epochs, horizons, hidden, seed) for ``rebuild_model``; ``None`` is :data:`MODEL_RECIPE`.
        seconds: trial length [s] (default: the whole task, 42.5 s).
        task, trial_config, settings: scene configuration (defaults: the paper's task, docs/scenes.md).
        controllers: a subset of :data:`CONTROLLERS`.
        record: write the rerun recording (needs rerun-sdk).
        processes: processes the controllers are spread over (:func:`simulate_lanes`; the records are
            the same for any count); ``None``: 2 on a CPU device with at least 2 cores, else 1.
        progress: progress bars and the model build's log.
        log: called with each line of the report (the table); ``None`` is silent.

    Returns:
        The content of ``metrics.json``.

    Raises:
        ValueError: on a bad argument (trials < 1, an unknown plant or controller, a negative seed), an
            output that cannot be written or a missing model (all checked before any work), or a model
            that does not fit the arm.
    """
    say = log or (lambda _line: None)
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise ValueError(f"trials = {trials!r} must be an integer >= 1")
    if plant not in PLANTS:
        raise ValueError(f"plant = {plant!r} is not one of the plants this scene runs on: {', '.join(PLANTS)}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed = {seed!r} must be an integer >= 0")
    task = task or SquareTask()
    trial_config = trial_config or TrialConfig()
    settings = settings or ControllerConfig()
    if seconds is not None:
        check_positive("seconds", seconds, "s")
    if processes is None:
        from softsim.device import resolve_device

        processes = 2 if resolve_device(device) == "cpu" and (os.cpu_count() or 1) >= 2 else 1
    if isinstance(processes, bool) or not isinstance(processes, int | np.integer) or processes < 1:
        raise ValueError(f"processes = {processes!r} must be an integer >= 1")
    if model is not None and rebuild_model:
        raise ValueError("give either a model checkpoint or rebuild_model, not both")
    if model is not None:
        input_file(model, what="model")
    cache = Path(cache_dir or default_cache_dir()) / "arm"
    if rebuild_model:
        output_dir(cache, what="model cache")
    out = output_dir(out, what="output directory")
    if record:
        output_file(out / "arm-square.rrd", what="recording")
    started = time.perf_counter()
    if rebuild_model:
        from scenes.arm_model import ArmModelRecipe, build_arm_model, checkpoint_path

        recipe = MODEL_RECIPE if model_recipe is None else model_recipe
        if not checkpoint_path(cache, ArmModelRecipe(**recipe)).exists():
            say(
                f"building the arm-square model (simulated data, then training): 6 to 7 minutes on a 2-core CPU; "
                f"cached in {cache} for later runs"
            )
        model = build_arm_model(cache, device=device, progress=progress, **recipe)
        source = "rebuilt"
    elif model is None:
        model, source = shipped.verify("arm-square"), "shipped"
    else:
        source = "given"
    model_path = Path(model)
    model_s = time.perf_counter() - started
    result = simulate_lanes(  # loads the model first, refusing a misfit checkpoint
        model_path,
        processes=int(processes),
        keep_frames=record,
        progress=progress,
        trials=trials,
        seed=seed,
        task=task,
        trial_config=trial_config,
        settings=settings,
        controllers=controllers,
        seconds=seconds,
        device=device,
    )
    if record:
        from softsim.viz import ArmRecorder

        recorder = ArmRecorder(
            out / "arm-square.rrd", app_id="softsim_arm_square", series={"tsf": [f"{c} [mm]" for c in controllers]}
        )
        try:
            record_result(recorder, result, task)
        finally:
            recorder.close()
    metrics = summarize(result, task)
    from softsim.device import resolve_device
    from softsim.provenance import provenance

    report = {
        "scene": "arm-square",
        "plant": plant,
        "trials": trials,
        "seed": seed,
        "seconds": result["steps"] * task.control_dt,
        "task": asdict(task),
        "trial_config": asdict(trial_config),
        "controller_config": asdict(settings),
        "model": {
            "checkpoint": str(model_path),
            "source": source,
            "sha256": shipped.sha256(model_path),
            "tip_eps_mm": [1e3 * e for e in result["eps"] or []],
        },
        "provenance": provenance(resolve_device(device)),
        "paper": PAPER,
        "controllers": metrics,
        "rollout_misses": result["rollout_misses"],
        "model_s": model_s,
        "wall_s": time.perf_counter() - started,
    }
    (out / "metrics.json").write_text(json.dumps(report, indent=1))
    plot_tsf(metrics, result, task, out / "tsf_boxplot.png")
    plot_trajectories(result, task, out / "trajectories.png")
    say(f"arm-square: {trials} trial(s) of {report['seconds']:.1f} s, seed {seed}, plant {plant}")
    say(format_table(metrics))
    say(f"paper (its controller, {PAPER['trials']} trials): TSF min {PAPER['tsf_min_mm']:.2f} mm, 0 violations")
    say(f"wrote {out / 'metrics.json'}, tsf_boxplot.png, trajectories.png" + (", arm-square.rrd" if record else ""))
    say(f"wall time {report['wall_s']:.1f} s (model {model_s:.1f} s)")
    return report
