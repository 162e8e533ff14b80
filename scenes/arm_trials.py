"""The arm scenes' trials: the arm's plants under the sampling controllers and the PID, batched over trials.

Every arm scene runs the same pieces, for its own task (a reference for the tip's (x, y) per period and a
safe set on it): one batch of plants per controller (a world per trial, the same draws for every
controller; the Warp arm, or each arm behind its emulated controller and the bridge, :data:`PLANTS`), the
camera's tip through :class:`control.observer.AlphaBetaObserver`, each sampling group's candidates of every
trial through one Neural ODE call per period (:class:`control.shared_rollout.SharedRollout`), and the
controllers acting through the bending command of :func:`tendon_directions`. docs/scenes.md describes the
pieces and the measurements behind them.

A task is any object with ``control_dt`` [s], ``step_count(seconds)``, ``reference(t)`` ((..., 2) [m])
and ``safe_set()`` (a :class:`control.safety.SafeSet` on the state, called with the control-period
index ``step``, whose ``h`` of the tip is the task's safety function in metres).
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import torch

from control.baselines import PassThroughFilter
from control.controller import GenericController
from control.costs import QuadraticCost
from control.paper_cbf import PaperCBF
from control.safety import AdaptiveCBF
from control.sbmpc import SBMPC
from control.shared_rollout import DrawnSampler, SharedRollout
from control.soft_sets import SoftSetPenalty
from scenes.arm_groups import BEND_DIM, ArmGroup, PIDGroup, SamplingGroup
from scenes.arm_layout import TIP_LAYOUT, ArmLayout, tip_eps
from scenes.arm_settings import ControllerConfig, TrialConfig, draw_trial_parameters
from scenes.trials import RayConfig, check_count, refuse_options, run_lanes, run_on_ray, run_periods, stream_seed
from softsim.arm import datagen as arm_datagen
from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.kernels import TENDON_COUNT

__all__ = [
    "ACTION_DIM",
    "BEND_DIM",
    "CONTROLLERS",
    "PLANTS",
    "STATE_DIM",
    "bend_limit",
    "simulate",
    "simulate_checkpoint",
    "simulate_lanes",
    "tendon_directions",
    "tip_eps",
]

STATE_DIM = len(arm_datagen.STATE_NAMES)  # 10: tip position, tip velocity, capstan angles
ACTION_DIM = TENDON_COUNT  # the model's inputs: the four capstan commands

PLANTS = ("sim", "emulator", "twin")
"""What the trials run on: ``sim``, the Warp arm (:class:`softsim.arm.plant.ArmPlant`); ``emulator``, each arm
behind its emulated stepper controller, driven through the bridge's wire protocol
(:class:`bridges.arm_plant.EmulatedArmPlant`); ``twin``, the lab twin behind the same controllers
(:class:`bridges.twins.arm.ArmTwin`: its own parameters, backlash, camera and lost frames in place of the
trial's draws and the scene's camera; docs/sim-to-real.md)."""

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


def bend_limit(directions: np.ndarray, common: float) -> float:
    """Largest |v_x|, |v_y| [rad] for which every capstan command ``D v + common`` stays in the training box."""
    return (arm_datagen.COMMAND_LIMIT - common) / float(np.abs(directions).sum(axis=1).max())


_TWIN_REFUSED = {
    "twin": (
        ("spread", "nominal_slack", "camera_noise", "camera_latency"),
        "the twin has its own arm and camera (1.3 E0, 2.6 c0, 1.2-2.4 mm of slack, 1 mm / 40 ms, 1 % lost "
        "frames; bridges.twins.arm)",
    )
}
"""The trial settings the arm's twin replaces with its own (:func:`scenes.trials.refuse_options`)."""


def _make_plant(kind: str, trial_config: TrialConfig, arm: RodArmConfig, **options):
    """One controller's batch of plants, a world per trial (:data:`PLANTS`)."""
    if kind in ("emulator", "twin"):
        from bridges.arm_plant import EmulatedArmPlant, LinkTiming

        if kind == "twin":
            from bridges.twins.arm import ArmTwin

            twin = ArmTwin()
            options = {k: v for k, v in options.items() if k not in ("parameters", "camera")}
            options.update(twin=twin, dt=trial_config.solver_dt_fraction * twin.config(arm).critical_dt)
        timing = LinkTiming(serial_latency_s=trial_config.link_latency)
        return EmulatedArmPlant(arm, timing=timing, realtime=trial_config.realtime, **options)
    from softsim.arm.plant import ArmPlant

    return ArmPlant(arm, **options)


def _torch_device(device: str) -> torch.device:
    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.device(device)
    return torch.device("cpu")


def _safety_filter(kind: str, safe_set, eps, settings: ControllerConfig, layout: ArmLayout):
    """The filter of a sampling controller: the CBF (``"cbf"``; ``"cbf-fixed"`` without adaptation), or the
    pass-through that reports the same one-step error (``"none"``). Each measures its error on the tip's
    (x, y) (and the markers', with them), averaged (ControllerConfig.mismatch_smoothing; docs/scenes.md)."""
    error = {"error_components": layout.error_components, "error_smoothing": settings.mismatch_smoothing}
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
    layout: ArmLayout = TIP_LAYOUT,
    plant: str = "sim",
    trial_window: tuple[int, int] | None = None,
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
        layout: what the camera tracks (the tip, or the tip and markers) and the model's state map.
        plant: one of :data:`PLANTS`: ``"sim"`` steps the arms directly, ``"emulator"`` drives each
            through its emulated stepper controller and the bridge's wire protocol, ``"twin"`` the lab
            twin through the same (the trials' parameter draws and the scene's camera give way to the
            twin's; ``parameters`` in the result are still the draws, unused).
        trial_window: ``(first, total)``: run trials ``first`` to ``first + trials - 1`` of a run of ``total``
            trials, with exactly the draws, noise and records they have in the whole run (a run split into
            parts, :func:`simulate_ray`); frames only if the part holds trial 0. None: the whole run.

    Returns:
        ``{"parameters": [per trial], "steps": T, "reference": (T + 1, 2), "eps": tip bound or None,
        "rollout_misses": int, "groups": {controller: records}}``; each controller's records are arrays
        over (trial, period): ``tip`` and ``observed`` (W, T + 1, 3) (true and camera tip [m]),
        ``commands`` (W, T, 4) [rad], ``tsf`` (W, T + 1) (the safe set's ``h`` of the true tip [m]),
        ``intervened``, ``fallback`` and ``degraded`` (W, T), ``step_s`` (W, T) [s], ``prediction_error``
        and ``mismatch`` (W, T) [m], ``predicted`` (W, T, H, 2) (the chosen candidate's tip (x, y) [m]);
        on the emulator also ``link`` (:meth:`bridges.arm_plant.EmulatedArmPlant.link_statistics`).

    Raises:
        ValueError: on a bad argument or a model that does not fit the arm or the task.
    """
    from softsim.device import resolve_device

    if plant not in PLANTS:
        raise ValueError(f"plant = {plant!r} is not one of {PLANTS}")
    trial_config = trial_config or TrialConfig()
    refuse_options(plant, trial_config, _TWIN_REFUSED)
    if trial_config.realtime and plant == "sim":
        raise ValueError("realtime pacing needs the emulated controllers (plant = 'emulator' or 'twin')")
    settings = settings or ControllerConfig()
    arm = arm or arm_datagen.CONFIG
    check_count("trials", trials)
    first, total = (0, trials) if trial_window is None else trial_window
    if not 0 <= first <= total - trials:
        raise ValueError(f"trial_window = {trial_window!r} must be (first, total) with 0 <= first <= total - {trials}")
    keep_frames = keep_frames and first == 0
    indices = range(first, first + trials)
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        raise ValueError(f"controllers must be a non-empty subset of {tuple(CONTROLLERS)}, got {tuple(controllers)}")
    n = layout.state_dim
    if (model.state_dim, model.action_dim) != (n, ACTION_DIM):
        raise ValueError(
            f"the {layout.robot} model must have n = {n}, m = {ACTION_DIM}; got {model.state_dim}, {model.action_dim}"
        )
    if not math.isclose(model.dt, task.control_dt, rel_tol=1e-9):
        raise ValueError(f"the model's period {model.dt} s differs from the task's {task.control_dt} s")
    device = resolve_device(device)
    tdev = _torch_device(device)
    model = model.to(tdev).eval()
    steps = task.step_count(seconds)
    H = settings.horizon
    dt = task.control_dt
    safe_set = task.safe_set()  # what the filter enforces
    tube = task.tube() if hasattr(task, "tube") else safe_set  # whose h of the tip is the TSF
    node_metric = getattr(task, "node_metric", None)
    eps = layout.bound(model, H) if any(CONTROLLERS[c].startswith("cbf") for c in controllers) else None
    # Reference positions per period, a horizon past the end (the cost of the last periods looks ahead).
    reference_xy = task.reference(np.arange(steps + H + 1) * dt)
    ref_full = np.zeros((steps + H + 1, n))
    ref_full[:, :2] = reference_xy
    ref_full[1:, 3:5] = np.diff(reference_xy, axis=0) / dt  # backward differences, as the state map's velocity
    weights = np.zeros(n)
    weights[:2] = settings.position_weight
    weights[3:5] = settings.velocity_weight
    terminal = np.zeros(n)
    terminal[:2] = settings.terminal_weight

    def make_cost(filtered: bool):
        """The sampling controllers' cost; a task may have it penalise sets (control.soft_sets), e.g. a tube
        that gives way to an obstacle, and the obstacle itself for the controllers with the safety filter."""
        made = QuadraticCost(
            state_weight=weights,
            action_weight=settings.action_weight,
            reference=ref_full[1 : H + 1],
            terminal_weight=terminal,
        )
        for penalised_set, weight, margin in task.cost_sets(settings, filtered=filtered):
            made = SoftSetPenalty(made, penalised_set, weight=weight, margin=margin)
        return made

    costs = {}
    if hasattr(task, "cost_sets"):
        costs = {filtered: make_cost(filtered) for filtered in (True, False)}
    else:
        costs[True] = costs[False] = QuadraticCost(
            state_weight=weights,
            action_weight=settings.action_weight,
            reference=ref_full[1 : H + 1],
            terminal_weight=terminal,
        )

    parameters = [draw_trial_parameters(trial_config, arm, seed=seed, trial=i) for i in indices]
    if parameters_of is not None:
        parameters = [parameters_of(p) for p in parameters]
    stacked = {key: np.array([p[key] for p in parameters]) for key in parameters[0]}
    camera = CameraConfig(noise_std=trial_config.camera_noise, latency=trial_config.camera_latency)
    camera_seed = stream_seed(seed, 1)
    sampler_seeds = [stream_seed(seed, 2, i) for i in indices]
    directions = tendon_directions(arm)
    common = np.full(TENDON_COUNT, settings.slack_takeup)
    limit = bend_limit(directions, settings.slack_takeup)
    shared = SharedRollout(model, action_map=directions, action_offset=common)
    delay = round(trial_config.camera_latency / dt) if settings.compensate_latency else 0

    frames = [] if keep_frames else None
    groups: list[ArmGroup] = []
    for name_ in controllers:
        batch = _make_plant(
            plant,
            trial_config,
            arm,
            world_count=trials,
            device=device,
            seed=camera_seed,
            control_dt=dt,
            dt=trial_config.solver_dt_fraction * arm.critical_dt,
            camera=camera,
            parameters=stacked,
            markers=layout.markers,
            camera_window=(first, total),
        )
        kept = frames if not groups else None
        if CONTROLLERS[name_] == "pid":
            group = PIDGroup(
                name_,
                batch,
                tube,
                frames=kept,
                node_metric=node_metric,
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
                    costs[kind != "none"],
                    _safety_filter(kind, safe_set, eps, settings, layout),
                    settings,
                    seed=s,
                    device=tdev,
                    limit=limit,
                )
                for s in sampler_seeds
            ]
            group = SamplingGroup(
                name_,
                batch,
                tube,
                frames=kept,
                node_metric=node_metric,
                shared=shared,
                controllers=controllers_,
                observers=[layout.observer(settings, dt, delay) for _ in range(trials)],
                offsets=settings.offset_gain > 0,
                tdev=tdev,
                mapping=(directions, common),
                layout=layout,
            )
        groups.append(group)

    def before(k):
        for cost in {id(c): c for c in costs.values()}.values():
            cost.set_reference(ref_full[k + 1 : k + H + 1])
            if hasattr(cost, "set_step"):
                cost.set_step(k)

    try:
        run_periods(groups, steps, device=device, name=name, progress=progress, before=before)
    finally:
        for g in groups:
            if hasattr(g.plant, "close"):
                g.plant.close()  # the emulator's links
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


def simulate_checkpoint(model_path, task, **kwargs) -> dict:
    """:func:`simulate` with the model loaded from its checkpoint (what each process of a scene runs)."""
    from control.node import NeuralODE

    layout = kwargs.get("layout", TIP_LAYOUT)
    net = NeuralODE.load(model_path, robot=layout.robot, state_dim=layout.state_dim, action_dim=ACTION_DIM)
    return simulate(net, task, **kwargs)


def _first(values):
    return next((v for v in values if v is not None), None)


def _simulate_blob(blob: bytes, task, **kwargs) -> dict:
    """:func:`simulate_checkpoint` of a checkpoint sent as its bytes (a Ray worker on another node has no copy
    of the file)."""
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.pt"
        path.write_bytes(blob)
        return simulate_checkpoint(path, task, **kwargs)


def _link_statistics(parts: list[dict]) -> dict:
    from bridges.arm_plant import join_link_statistics

    return join_link_statistics(parts)


def simulate_lanes(
    model_path,
    task,
    *,
    processes: int,
    controllers,
    progress: bool = False,
    keep_frames: bool = False,
    ray: RayConfig | None = None,
    **kwargs,
) -> dict:
    """:func:`simulate_checkpoint` with the controllers split over ``processes`` processes
    (:func:`scenes.trials.run_lanes`; the same records for any count): the first controller here, with the
    bar and the frames, the others in worker processes.

    With ``ray``, every controller's trials in parts of ``ray.part_trials`` as tasks on the Ray cluster
    instead (:func:`scenes.trials.run_on_ray`; the checkpoint travels as bytes): the same records, except
    the controllers' wall times (``step_s``)."""
    if ray is not None:
        from pathlib import Path

        return run_on_ray(
            partial(_simulate_blob, Path(model_path).read_bytes(), task),
            controllers=tuple(controllers),
            part_trials=ray.part_trials,
            address=ray.address,
            progress=progress,
            name=kwargs.pop("name", "arm"),
            keep_frames=keep_frames,
            combine={"eps": _first, "rollout_misses": sum},
            join={"link": _link_statistics},
            **kwargs,
        )
    return run_lanes(
        partial(simulate_checkpoint, str(model_path), task),
        controllers=tuple(controllers),
        processes=processes,
        lead={"progress": progress, "keep_frames": keep_frames},
        combine={"eps": _first, "rollout_misses": sum},
        **kwargs,
    )
