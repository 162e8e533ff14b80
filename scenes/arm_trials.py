"""The arm scenes' trials: the arm's plants under the sampling controllers and the PID, batched over trials.

Every arm scene runs the same pieces, for its own task (a reference for the tip's (x, y) per period and a
safe set on it): one :class:`softsim.arm.plant.ArmPlant` batch per controller (a world per trial, the same
draws for every controller), the camera's tip through :class:`control.observer.AlphaBetaObserver`, each
sampling group's candidates of every trial through one Neural ODE call per period
(:class:`control.shared_rollout.SharedRollout`), and the controllers acting through the bending command
of :func:`tendon_directions`. docs/scenes.md describes the pieces and the measurements behind them.

A task is any object with ``control_dt`` [s], ``step_count(seconds)``, ``reference(t)`` ((..., 2) [m])
and ``safe_set()`` (a :class:`control.safety.SafeSet` on the state, called with the control-period
index ``step``, whose ``h`` of the tip is the task's safety function in metres).
"""

from __future__ import annotations

import math
import time
from functools import partial

import numpy as np
import torch

from control.baselines import PID, PassThroughFilter
from control.conformal import ConformalBound
from control.controller import GenericController
from control.observer import AlphaBetaObserver
from control.paper_cbf import PaperCBF
from control.safety import AdaptiveCBF
from control.sbmpc import SBMPC, QuadraticCost
from control.shared_rollout import DrawnSampler, SharedRollout
from scenes.arm_settings import ControllerConfig, TrialConfig, draw_trial_parameters
from scenes.trials import Group, check_count, run_lanes, run_periods, stream_seed
from softsim.arm import datagen as arm_datagen
from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.kernels import TENDON_COUNT

__all__ = [
    "ACTION_DIM",
    "BEND_DIM",
    "CONTROLLERS",
    "STATE_DIM",
    "TIP",
    "bend_limit",
    "resolve_model",
    "simulate",
    "simulate_checkpoint",
    "simulate_lanes",
    "tendon_directions",
    "tip_eps",
    "tip_observer",
]

STATE_DIM = len(arm_datagen.STATE_NAMES)  # 10: tip position, tip velocity, capstan angles
ACTION_DIM = TENDON_COUNT  # the model's inputs: the four capstan commands
BEND_DIM = 2  # the controllers' inputs: the bending command (x, y), see tendon_directions
TIP = (0, 1)
"""The state components of the tip's (x, y): what the safe sets read and the filter's error is measured on."""

CONTROLLERS = {"sbmpc-cbf": "cbf", "cbf-fixed": "cbf-fixed", "no-cbf": "none", "pid": "pid"}
"""The controllers the arm scenes compare, by name: the generic controller (SBMPC, adaptive CBF,
reciprocal mapping), the same filter with its adaptation off (the calibrated bound alone, ``delta_hat = 0``),
the same without the CBF, and the PID with feed-forward."""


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


def bend_limit(directions: np.ndarray, common: float) -> float:
    """Largest |v_x|, |v_y| [rad] for which every capstan command ``D v + common`` stays in the training box."""
    return (arm_datagen.COMMAND_LIMIT - common) / float(np.abs(directions).sum(axis=1).max())


def tip_observer(settings: ControllerConfig, dt: float, delay: int = 0) -> AlphaBetaObserver:
    """The arm's state estimate: the camera's tip position (state 0-2) with its velocity (3-5) blended with
    the model's prediction, the stepper angles (6-9) as they are, and the model's one-step tip bias."""
    return AlphaBetaObserver(
        state_dim=STATE_DIM,
        position=(0, 1, 2),
        velocity=(3, 4, 5),
        direct=range(6, 6 + TENDON_COUNT),
        position_gain=settings.position_gain,
        velocity_gain=settings.velocity_gain,
        offset_gain=settings.offset_gain,
        dt=dt,
        delay=delay,
    )


def _torch_device(device: str) -> torch.device:
    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.device(device)
    return torch.device("cpu")


def _safety_filter(kind: str, safe_set, eps, settings: ControllerConfig):
    """The filter of a sampling controller: the CBF (``"cbf"``; ``"cbf-fixed"`` without adaptation), or the
    pass-through that reports the same one-step error (``"none"``). Each measures its error on the tip's
    (x, y), averaged (ControllerConfig.mismatch_smoothing; docs/scenes.md)."""
    error = {"error_components": TIP, "error_smoothing": settings.mismatch_smoothing}
    if kind == "none":
        return PassThroughFilter(safe_set, **error)
    form = {"robust": (AdaptiveCBF, {"error_growth": settings.error_growth}), "paper": (PaperCBF, {})}
    cls, specific = form[settings.cbf_form]
    return cls(
        safe_set,
        gamma=settings.gamma,
        eps=eps,
        adapt_rate=settings.adapt_rate,
        adaptive=kind != "cbf-fixed",
        fallback_tolerance=settings.fallback_tolerance,
        check_horizon=settings.check_horizon,
        fallback=settings.fallback,
        **error,
        **specific,
    )


def _mpc_controller(view, cost, safety_filter, settings: ControllerConfig, *, seed: int, device, limit):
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
    controller = GenericController(view, DrawnSampler(sampler), safety_filter)
    controller.reset(seed, initial_action=np.zeros(BEND_DIM))
    return controller


class _ArmGroup(Group):
    """One controller's plants over all trials and the records every arm scene keeps."""

    def __init__(self, name, plant, safe_set, *, frames: list | None):
        super().__init__(name, plant)
        self.safe_set = safe_set
        self.frames = frames  # trial 0's rod per period (the first group only, when recording)
        self.obs = None
        self.tip, self.observed, self.commands, self.tsf = [], [], [], []
        self.intervened, self.fallback, self.step_s, self.prediction_error = [], [], [], []
        self.mismatch, self.predicted, self.degraded = [], [], []

    def observe(self, k, obs) -> None:
        self.obs = obs
        tip = self.plant.node_positions()[:, -1].astype(np.float64)
        self.tip.append(tip)
        self.observed.append(obs[:, :3].copy())
        x = torch.as_tensor(np.asarray(tip[:, :2], dtype=np.float64))
        self.tsf.append(self.safe_set.h(x, step=torch.as_tensor(np.asarray(k))).numpy())
        if self.frames is not None:
            self.frames.append((self.plant.node_positions()[0], self.plant.state.tendon_tension.numpy()[0]))

    def keep(self, spent, intervened, fallback, err, mismatch, predicted, degraded) -> None:
        """Keep one period's per-trial controller records."""
        self.degraded.append(np.asarray(degraded, dtype=bool))
        self.step_s.append(np.asarray(spent, dtype=np.float64))
        self.intervened.append(np.asarray(intervened, dtype=bool))
        self.fallback.append(np.asarray(fallback, dtype=bool))
        self.prediction_error.append(np.asarray(err, dtype=np.float64))
        self.mismatch.append(np.asarray(mismatch, dtype=np.float64))
        self.predicted.append(np.asarray(predicted, dtype=np.float64))

    def records(self) -> dict:
        """The records as arrays over (trial, period); docs in :func:`simulate`."""
        names = ("tip", "observed", "commands", "tsf", "intervened", "fallback", "step_s")
        names += ("prediction_error", "mismatch", "predicted", "degraded")
        return {name: np.stack(getattr(self, name), axis=1) for name in names}


class _PIDGroup(_ArmGroup):
    """The PID with feed-forward on the camera's tip (x, y), one per trial."""

    def __init__(
        self, name, plant, safe_set, *, frames, trials, reference_xy, settings, limit, directions, common, horizon
    ):
        super().__init__(name, plant, safe_set, frames=frames)
        kp, ki, kd = settings.pid_gains
        dt = plant.control_dt
        self.controllers = [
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
        self.reference_xy, self.feedforward_gain, self.limit = reference_xy, settings.pid_feedforward, limit
        self.directions, self.common, self.horizon = directions, common, horizon

    def plan(self, k, obs):
        feedforward = self.feedforward_gain * self.reference_xy[k + 1]
        actions, spent = [], []
        for c, z in zip(self.controllers, obs, strict=True):
            t0 = time.perf_counter()
            # The PID's limits leave room for the feed-forward, so that its anti-windup sees the real ones.
            c.action_low, c.action_high = -self.limit - feedforward, self.limit - feedforward
            c.set_reference(self.reference_xy[k + 1])
            u, _ = c.step(z[:2])  # the camera's tip (x, y)
            actions.append(self.directions @ (u + feedforward) + self.common)
            spent.append(time.perf_counter() - t0)
        trials = len(self.controllers)
        nan, no = np.full(trials, math.nan), np.zeros(trials, dtype=bool)
        self.keep(spent, no, no, nan, nan, np.full((trials, self.horizon, 2), math.nan), no)
        actions = np.array(actions)
        self.commands.append(actions)
        return actions


class _SamplingGroup(_ArmGroup):
    """The generic controller (with or without its CBF), one per trial, rolled out together."""

    def __init__(self, name, plant, safe_set, *, frames, shared, controllers, observers, offsets, tdev, mapping):
        super().__init__(name, plant, safe_set, frames=frames)
        self.shared, self.controllers, self.observers = shared, controllers, observers
        self.views = [c.model for c in controllers]
        self.offsets, self.tdev = offsets, tdev
        self.directions, self.common = mapping

    def plan(self, k, obs):
        xs, Us, draw_s = [], [], []
        for w, (c, est) in enumerate(zip(self.controllers, self.observers, strict=True)):
            t0 = time.perf_counter()
            z = obs[w]
            x = est(z[:3], z[7 : 7 + TENDON_COUNT], c.predicted_next)
            c.safety_filter.innovation.measurement = est.compensated[:2]
            Us.append(c.sampler.draw().actions)
            xs.append(torch.as_tensor(x, dtype=torch.float32, device=self.tdev))
            draw_s.append(time.perf_counter() - t0)
        offsets = [est.offset for est in self.observers] if self.offsets else None
        share = self.shared.run(self.views, xs, Us, offsets) / len(self.controllers)
        actions, spent, intervened, fallback, err, mismatch, predicted, degraded = ([] for _ in range(8))
        for c, x, drawn in zip(self.controllers, xs, draw_s, strict=True):
            t0 = time.perf_counter()
            u, record = c.step(x)
            actions.append(self.directions @ u + self.common)
            spent.append(time.perf_counter() - t0 + drawn + share)
            intervened.append(record.intervened)
            fallback.append(record.fallback)
            err.append(record.prediction_error)
            mismatch.append(getattr(c.safety_filter, "mismatch", math.nan))
            degraded.append(bool(getattr(c.safety_filter, "degraded", False)))
            predicted.append(c.mapping.predictions[record.chosen_index, :, :2].double().cpu().numpy())
        self.keep(spent, intervened, fallback, err, mismatch, predicted, degraded)
        actions = np.array(actions)
        self.commands.append(actions)
        return actions


def simulate(
    model,
    task,
    *,
    trials: int,
    seed: int = 0,
    trial_config: TrialConfig | None = None,
    settings: ControllerConfig | None = None,
    arm: RodArmConfig | None = None,
    controllers=("sbmpc-cbf", "no-cbf", "pid"),
    seconds: float | None = None,
    device: str | None = None,
    keep_frames: bool = False,
    progress: bool = False,
    name: str = "arm",
    parameters_of=None,
) -> dict:
    """Run ``trials`` trials of every controller in ``controllers`` on ``task``; return the per-period records.

    Args:
        model: the arm's Neural ODE (``control.node.NeuralODE``, state n = 10, m = 4) with a conformal
            bound on the tip position in its checkpoint metadata.
        task: the task (module docstring).
        trials: number of trials, >= 1.
        seed: seeds every draw (parameters, camera noise, samplers).
        trial_config, settings, arm: the trials' plants, the controllers' settings and the nominal arm.
        controllers: names among :data:`CONTROLLERS`.
        seconds: trial length [s] (default: the whole task).
        device: Warp device of the plants (and the torch device of the controllers when it is CUDA).
        keep_frames: also return trial 0's rod of the first controller per period (``"frames"``: a list of
            (node positions (N + 1, 3), tendon tensions (4,))).
        progress: show a progress bar (labelled ``name``).
        parameters_of: optional ``parameters_of(drawn) -> parameters``, applied to each trial's drawn arm
            parameters (e.g. the arm after N fatigue cycles); a module-level function, for the lanes.

    Returns:
        ``{"parameters": [per trial], "steps": T, "reference": (T + 1, 2), "eps": tip bound or None,
        "rollout_misses": int, "groups": {controller: records}}``; each controller's records are arrays
        over (trial, period): ``tip`` and ``observed`` (W, T + 1, 3) (true and camera tip [m]),
        ``commands`` (W, T, 4) [rad], ``tsf`` (W, T + 1) (the safe set's ``h`` of the true tip [m]),
        ``intervened``, ``fallback`` and ``degraded`` (W, T), ``step_s`` (W, T) [s], ``prediction_error``
        and ``mismatch`` (W, T) [m], ``predicted`` (W, T, H, 2) (the chosen candidate's tip (x, y) [m]).

    Raises:
        ValueError: on a bad argument or a model that does not fit the arm or the task.
    """
    from softsim.arm.plant import ArmPlant
    from softsim.device import resolve_device

    trial_config = trial_config or TrialConfig()
    settings = settings or ControllerConfig()
    arm = arm or arm_datagen.CONFIG
    check_count("trials", trials)
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        raise ValueError(f"controllers must be a non-empty subset of {tuple(CONTROLLERS)}, got {tuple(controllers)}")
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
    safe_set = task.safe_set()
    eps = tip_eps(model, H) if any(CONTROLLERS[c].startswith("cbf") for c in controllers) else None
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
    if parameters_of is not None:
        parameters = [parameters_of(p) for p in parameters]
    stacked = {key: np.array([p[key] for p in parameters]) for key in parameters[0]}
    camera = CameraConfig(noise_std=trial_config.camera_noise, latency=trial_config.camera_latency)
    camera_seed = stream_seed(seed, 1)
    sampler_seeds = [stream_seed(seed, 2, i) for i in range(trials)]
    directions = tendon_directions(arm)
    common = np.full(TENDON_COUNT, settings.slack_takeup)
    limit = bend_limit(directions, settings.slack_takeup)
    shared = SharedRollout(model, action_map=directions, action_offset=common)
    delay = round(trial_config.camera_latency / dt) if settings.compensate_latency else 0

    frames = [] if keep_frames else None
    groups: list[_ArmGroup] = []
    for name_ in controllers:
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
        kept = frames if not groups else None
        if CONTROLLERS[name_] == "pid":
            group = _PIDGroup(
                name_,
                plant,
                safe_set,
                frames=kept,
                trials=trials,
                reference_xy=reference_xy,
                settings=settings,
                limit=limit,
                directions=directions,
                common=common,
                horizon=H,
            )
        else:
            kind = CONTROLLERS[name_]
            controllers_ = [
                _mpc_controller(
                    shared.view(),
                    cost,
                    _safety_filter(kind, safe_set, eps, settings),
                    settings,
                    seed=s,
                    device=tdev,
                    limit=limit,
                )
                for s in sampler_seeds
            ]
            group = _SamplingGroup(
                name_,
                plant,
                safe_set,
                frames=kept,
                shared=shared,
                controllers=controllers_,
                observers=[tip_observer(settings, dt, delay) for _ in range(trials)],
                offsets=settings.offset_gain > 0,
                tdev=tdev,
                mapping=(directions, common),
            )
        groups.append(group)

    def before(k):
        cost.set_reference(ref_full[k + 1 : k + H + 1])

    run_periods(groups, steps, device=device, name=name, progress=progress, before=before)
    result = {
        "parameters": parameters,
        "steps": steps,
        "reference": reference_xy[: steps + 1],
        "eps": None if eps is None else eps.tolist(),
        "rollout_misses": shared.misses,
        "groups": {g.name: g.records() for g in groups},
    }
    if keep_frames:
        result["frames"] = frames
    return result


def resolve_model(model, *, rebuild_model: bool, recipe: dict, cache, device, progress: bool, say, what: str):
    """The checkpoint an arm scene runs and where it came from: ``(path, "given" | "shipped" | "rebuilt")``.

    ``model`` if given; else, with ``rebuild_model``, :func:`scenes.arm_model.build_arm_model` with
    ``recipe`` in ``cache`` (``say`` announces the build's cost first when it is not cached); else the
    shipped arm-square model (:func:`scenes.shipped.verify`).
    """
    from pathlib import Path

    from scenes import shipped

    if rebuild_model:
        from scenes.arm_model import ArmModelRecipe, build_arm_model, checkpoint_path

        if not checkpoint_path(cache, ArmModelRecipe(**recipe)).exists():
            say(
                f"building {what} (simulated data, then training): 6 to 7 minutes on a 2-core CPU; "
                f"cached in {cache} for later runs"
            )
        return Path(build_arm_model(cache, device=device, progress=progress, **recipe)), "rebuilt"
    if model is None:
        return Path(shipped.verify("arm-square")), "shipped"
    return Path(model), "given"


def simulate_checkpoint(model_path, task, **kwargs) -> dict:
    """:func:`simulate` with the model loaded from its checkpoint (what each process of a scene runs)."""
    from control.node import NeuralODE

    net = NeuralODE.load(model_path, robot="arm", state_dim=STATE_DIM, action_dim=ACTION_DIM)
    return simulate(net, task, **kwargs)


def _first(values):
    return next((v for v in values if v is not None), None)


def simulate_lanes(
    model_path, task, *, processes: int, controllers, progress: bool = False, keep_frames: bool = False, **kwargs
) -> dict:
    """:func:`simulate_checkpoint` with the controllers split over ``processes`` processes
    (:func:`scenes.trials.run_lanes`; the same records for any count): the first controller here, with the
    bar and the frames, the others in worker processes."""
    return run_lanes(
        partial(simulate_checkpoint, str(model_path), task),
        controllers=tuple(controllers),
        processes=processes,
        lead={"progress": progress, "keep_frames": keep_frames},
        combine={"eps": _first, "rollout_misses": sum},
        **kwargs,
    )
