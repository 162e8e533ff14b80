"""The fish scenes' trials: every controller over the same seeded trials of a tank task, with the records every
fish scene keeps (the body's outline, the clearances the task measures, the gait, the filter's decisions).

A fish task (``scenes.fish_figure8.Figure8Task``, ...) gives:

- ``control_dt`` [s] and ``step_count(seconds)``; ``reference(t) -> (T, 2)`` the point [m] the fish follows
  (a carrot on the path, or the moving target) and ``reference_speed(t) -> (T,)`` its speed [m/s];
- ``fish_config() -> FishConfig``: the tank, its obstacles and the start pose;
- ``safe_set() -> SafeSet``: the hard set of the CBF on the fish's state (a :class:`control.body_sets.
  BodyClearance` of :func:`outline_discs`);
- ``clearances(body_points) -> {name: (W,)}``: what the scene measures of the true body (outline distances
  [m]), and optionally ``cost_sets() -> [(SafeSet, weight, margin)]`` for the sampling controller's cost.

Each trial draws its fish (:func:`scenes.fish_settings.draw_fish_parameters`), the camera's noise and the
IMU's from its own seeds (scenes.trials), so a trial's fish and sensing do not depend on how many trials
run. The controllers see what a lab has: the tank camera's position, late by ``camera_latency`` and noisy,
and the IMU's yaw and rate; the sampling controllers' observer carries the late frame forward with the model.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from control.baselines import PassThroughFilter
from control.controller import GenericController
from control.costs import QuadraticCost
from control.observer import AlphaBetaObserver
from control.safety import AdaptiveCBF
from control.sbmpc import SBMPC
from control.shared_rollout import DrawnSampler, SharedRollout
from control.soft_sets import SoftSetPenalty
from scenes.fish_groups import HEADING_LIMIT, FishGroup, PIDGroup, SamplingGroup, _Camera
from scenes.fish_plants import check_options, make_plant
from scenes.fish_settings import FishControllerConfig, FishTrialConfig, draw_fish_parameters
from scenes.trials import check_count, close_plants, run_checkpoint_lanes, run_periods, stream_seed

__all__ = [
    "ACTION_DIM",
    "CONTROLLERS",
    "STATE_DIM",
    "outline_discs",
    "outline_distance",
    "outline_eps",
    "outline_wall_distance",
    "path_progress",
    "simulate",
]

CONTROLLERS = {"sbmpc-cbf": "cbf", "no-cbf": "none", "pid": "pid", "pid-aw": "pid-aw"}
"""The fish scenes' controllers: ours, ours without the CBF, a PID heading controller with the integral
windup a plain PID has, and the same PID with conditional-integration anti-windup."""

STATE_DIM = 6
"""The fish model's state: softsim.fish.datagen.STATE_NAMES."""
ACTION_DIM = 3
"""Amplitude [rad], frequency [Hz], bias [rad]."""


def outline_discs(config) -> tuple[np.ndarray, np.ndarray]:
    """Discs (offsets (D, 2) in the head frame from the head centre [m], radii (D,) [m]) that cover the fish
    in any shape: five along the head's capsule axis (covering the capsule), and one at the servo joint
    whose radius is the whole tail's length plus the first link's half-width, whatever the tail's angles."""
    half = 0.5 * config.head_length
    r = 0.5 * config.head_width
    axis = np.linspace(-(half - r), half - r, 5)
    spacing = axis[1] - axis[0]
    head = np.column_stack([axis, np.zeros(5)])
    tail = config.link1_length + config.link2_length + config.fin_length + 0.5 * config.link1_width
    offsets = np.vstack([head, [[-half, 0.0]]])
    radii = np.concatenate([np.full(5, math.hypot(r, 0.5 * spacing)), [tail]])
    return offsets, radii


def _capsules(config, body_points: np.ndarray):
    """The contact model's capsules of each fish: axis end points (W, 4, 2) each and radii (4,) [m], the head's
    axis inset by its radius so that its rounded tip is the nose (softsim.fish.kernels)."""
    radii = 0.5 * np.array([config.head_width, config.link1_width, config.link2_width, config.fin_thickness])
    a, b = body_points[:, :-1].copy(), body_points[:, 1:].copy()
    e = a[:, 0] - b[:, 0]
    e /= np.linalg.norm(e, axis=-1, keepdims=True)
    inset = min(radii[0], 0.5 * config.head_length)
    a[:, 0] -= inset * e
    b[:, 0] += inset * e
    return a, b, radii


def outline_distance(config, body_points: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Distance [m] from each fish's outline to a point (2,): its capsules (:func:`_capsules`), from
    ``body_points`` (W, 5, 2) nose, servo joint, joint 1, joint 2, trailing edge."""
    a, b, radii = _capsules(config, body_points)
    p = np.broadcast_to(np.asarray(point, dtype=np.float64), (body_points.shape[0], 2))
    ab = b - a
    t = np.clip(((p[:, None] - a) * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(p[:, None] - (a + t[..., None] * ab), axis=-1) - radii
    return d.min(-1)


def outline_wall_distance(config, body_points: np.ndarray, low, high) -> np.ndarray:
    """Smallest distance [m] from each fish's outline to the walls of the box ``low``-``high`` (negative:
    through a wall): a capsule's nearest point to a wall lies on an end of its axis, less its radius."""
    a, b, radii = _capsules(config, body_points)
    ends = np.stack([a, b], axis=2)  # (W, 4, 2 ends, 2)
    margin = np.minimum(ends - np.asarray(low), np.asarray(high) - ends).min(-1)  # (W, 4, 2)
    return (margin.min(-1) - radii).min(-1)


def path_progress(s_grid: np.ndarray, points: np.ndarray, positions: np.ndarray, *, reach: float = 0.5) -> np.ndarray:
    """Arc length [m] a fish has covered along a path per period: at each position (T, 2) the nearest of the
    path's ``points`` (G, 2) at arc lengths ``s_grid`` (G,) within ``reach`` ahead of the last (and 5 cm
    behind), so a path that crosses itself is no shortcut; it moves on only while the fish is within
    ``reach`` of the path."""
    out, s = np.zeros(len(positions)), float(s_grid[0])
    for k, p in enumerate(positions):
        window = (s_grid >= s - 0.05) & (s_grid <= s + reach)
        d = np.linalg.norm(points[window] - p, axis=-1)
        if d.min() < reach:
            s = max(s, float(s_grid[window][np.argmin(d)]))
        out[k] = s
    return out


def outline_eps(model, horizon: int, reach: float) -> np.ndarray:
    """The CBF's bound eps_j [m] on the outline's error: ``eps_p + reach * eps_h``, the checkpoint's conformal
    bounds on the position [m] and on the heading's (cos, sin) error (:class:`control.body_sets.
    BodyClearance`; each bound covers 95 % of held-out errors, so the sum covers at least 90 %)."""
    from control.conformal import ConformalBound

    stored = (getattr(model, "extra", {}) or {}).get("conformal_groups") or {}
    missing = [g for g in ("position", "heading") if not stored.get(g)]
    if missing:
        raise ValueError(
            f"the fish checkpoint carries no conformal bound on {', '.join(missing)}; train it on fish data "
            "(softsim train calibrates one per group of the fish's state map)"
        )
    bounds = [ConformalBound.from_dict(stored[g]) for g in ("position", "heading")]
    short = min(b.horizon for b in bounds)
    if short < horizon:
        raise ValueError(f"the checkpoint's bounds cover {short} steps, the horizon is {horizon}")
    position, heading = (np.asarray(b.eps[:horizon], dtype=np.float64) for b in bounds)
    return position + reach * heading


def _inside32(x: float) -> float:
    """The float32 value nearest ``x`` on 0's side of it: a sampler's float32 bound that never exceeds ``x``."""
    y = np.float32(x)
    return float(np.nextafter(y, np.float32(0.0)) if abs(float(y)) > abs(x) else y)


def _safety_filter(kind: str, safe_set, eps, settings: FishControllerConfig):
    """The CBF (``"cbf"``) or the pass-through that reports the same one-step position error (``"none"``)."""
    error = {"error_components": (0, 1), "error_smoothing": settings.mismatch_smoothing}
    if kind == "none":
        return PassThroughFilter(safe_set, **error)
    return AdaptiveCBF(
        safe_set,
        gamma=settings.gamma,
        eps=eps,
        lipschitz=safe_set.point_set.lipschitz,  # in |e_p| + reach |e_h|, outline_eps's terms
        adapt_rate=settings.adapt_rate,
        check_horizon=settings.check_horizon,
        fallback=settings.fallback,
        least_unsafe=settings.least_unsafe,
        # "nearest" by the predicted positions: the yaw rate (rad/s, swinging with every tail beat) would
        # otherwise decide it
        distance_weight=[1.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        **error,
    )


def _sampling_controller(view, cost, safety_filter, settings: FishControllerConfig, *, seed, device):
    low = [settings.amplitude_min, settings.frequency_min, _inside32(-HEADING_LIMIT)]
    high = [_inside32(settings.amplitude_limit), 3.0, _inside32(HEADING_LIMIT)]
    sampler = SBMPC(
        view,
        cost,
        horizon=settings.horizon,
        samples=settings.samples,
        lambda_=settings.lambda_,
        noise_sigma=settings.noise_sigma,
        action_low=low,
        action_high=high,
        rate_limit=settings.rate_limit,
        smoothing=settings.smoothing,
        generator=torch.Generator(device).manual_seed(seed),
        initial_mean=[high[0], 2.0, 0.0],
        # MPPI's information term lambda u' Sigma^-1 e favours noise against the mean; for a gait far from zero
        # (A = 0.44 rad with sigma 0.05) it outweighs the task and drags the mean to a standstill.
        information_cost=False,
    )
    controller = GenericController(view, DrawnSampler(sampler), safety_filter)
    controller.reset(seed, initial_action=np.array(low))  # the fish at rest starts from the least gait
    return controller


def simulate(
    model,
    task,
    *,
    trials: int,
    seed: int = 0,
    trial_config: FishTrialConfig | None = None,
    settings: FishControllerConfig | None = None,
    controllers=("sbmpc-cbf", "no-cbf", "pid"),
    seconds: float | None = None,
    device: str | None = None,
    keep_frames: bool = False,
    progress: bool = False,
    name: str = "fish",
    trial_window: tuple[int, int] | None = None,
    plant: str = "sim",
) -> dict:
    """Run ``trials`` trials of every controller in ``controllers`` on ``task``; return the per-period records.

    Args:
        model: the fish's Neural ODE (n = 6, m = 3) with conformal bounds on ``position`` and ``heading``.
        task: the task (module docstring).
        trials, seed: number of trials (>= 1) and the seed of every draw.
        trial_config, settings: the trials' fish and sensing; the controllers' settings.
        controllers: names among :data:`CONTROLLERS`.
        seconds: trial length [s] (default: the whole task).
        device: Warp device of the plants (and the controllers' torch device when it is CUDA).
        keep_frames: also return trial 0's body points (5, 2) of the first controller per period.
        progress, name: a progress bar and its label.
        trial_window: ``(first, total)``: trials ``first`` .. ``first + trials - 1`` of a run of ``total``.
        plant: one of :data:`scenes.fish_plants.PLANTS`: ``"sim"`` softsim's fish, ``"emulator"`` each behind
            its emulated STM32 and radio (the scene's camera as the tracker's), ``"twin"`` the lab twin in the
            task's tank behind the same (its own fish and camera: the trials' draws and the scene's camera
            give way to it; ``parameters`` in the result are still the draws, unused).

    Returns:
        ``{"parameters": [per trial], "steps": T, "eps": the outline bound (outline_eps) or None,
        "amplitude_limit": [rad], "groups": {controller: records}}``; records over (trial, period): ``pose``
        (W, T + 1, 3) (true head centre and heading), ``body`` (W, T + 1, 5, 2), ``observed`` (W, T + 1, 2)
        (the late camera), ``commands`` (W, T, 3), ``reference`` (W, T, 2) (the point each controller
        followed, for period k + 1), ``clearance_<name>`` (W, T + 1) per task clearance [m], ``intervened``,
        ``fallback``, ``step_s``, ``prediction_error``, ``mismatch`` (the CBF's delta_hat [m]) and ``h``
        (W, T) (the hard set's h of the controller's state estimate [m]; NaN for the PIDs); through the bridge
        also ``"link"`` per controller (:meth:`bridges.fish_plant.EmulatedFishPlant.link_statistics`). The pose
        and the body are the fish's true ones on every plant.

    Raises:
        ValueError: on a bad argument, a setting the plant cannot honour or a model that does not fit the fish.
    """
    from softsim.device import resolve_device

    trial_config = trial_config or FishTrialConfig()
    settings = settings or FishControllerConfig()
    check_options(plant, trial_config)
    check_count("trials", trials)
    first, total = (0, trials) if trial_window is None else trial_window
    if not 0 <= first <= total - trials:
        raise ValueError(f"trial_window = {trial_window!r} must be (first, total) with 0 <= first <= total - {trials}")
    keep_frames = keep_frames and first == 0
    indices = range(first, first + trials)
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        raise ValueError(f"controllers must be a non-empty subset of {tuple(CONTROLLERS)}, got {tuple(controllers)}")
    if (model.state_dim, model.action_dim) != (STATE_DIM, ACTION_DIM):
        raise ValueError(f"the fish model must have n = 6, m = 3; got {model.state_dim}, {model.action_dim}")
    if not math.isclose(model.dt, task.control_dt, rel_tol=1e-9):
        raise ValueError(f"the model's period {model.dt} s differs from the task's {task.control_dt} s")
    device = resolve_device(device)
    tdev = torch.device(device) if device.startswith("cuda") and torch.cuda.is_available() else torch.device("cpu")
    model = model.to(tdev).eval()
    steps = task.step_count(seconds)
    H, dt = settings.horizon, task.control_dt
    reach = task.safe_set().reach
    eps = outline_eps(model, H, reach) if "sbmpc-cbf" in controllers else None

    weights = np.array([settings.position_weight] * 2 + [settings.heading_weight] * 2 + [settings.speed_weight, 0.0])
    terminal = np.array([settings.terminal_weight] * 2 + [0.0] * 4)

    def make_cost(filtered: bool):
        made = QuadraticCost(
            state_weight=weights,
            action_weight=settings.action_weight,
            reference=np.zeros((H, STATE_DIM)),  # each period's from the guidance (scenes.fish_groups)
            terminal_weight=terminal,
        )
        if filtered:  # the sampler plans around the hard set before the filter has to veto
            made = SoftSetPenalty(made, task.safe_set(), weight=settings.barrier_weight, margin=settings.barrier_margin)
        for penalised, weight, margin in getattr(task, "cost_sets", list)():
            made = SoftSetPenalty(made, penalised, weight=weight, margin=margin)
        return made

    parameters = [draw_fish_parameters(trial_config, seed=seed, trial=i) for i in indices]
    stacked = {key: np.array([p[key] for p in parameters]) for key in parameters[0]}
    config = task.fish_config()
    shared = SharedRollout(model)
    frames = [] if keep_frames else None
    groups: list[FishGroup] = []
    for controller in controllers:
        kind = CONTROLLERS[controller]
        fish, latency = make_plant(
            plant,
            config,
            trial_config,
            trials=trials,
            first=first,
            seed=seed,
            control_dt=dt,
            device=device,
            parameters=stacked,
        )
        delay = round(latency / dt)  # what the observer carries forward with the model
        # the scene's camera on softsim's fish; through the bridge the observation is the lab's already
        noise = (trial_config.camera_noise, trial_config.speed_noise, delay) if fish.scene_camera else (0.0, 0.0, 0)
        camera = _Camera([stream_seed(seed, 1, i) for i in indices], *noise)
        kept = frames if not groups else None
        guide = task.guidance(trials=trials, steps=steps, horizon=H)
        if kind.startswith("pid"):
            group = PIDGroup(
                controller,
                fish,
                task,
                camera,
                guide,
                frames=kept,
                trials=trials,
                settings=settings,
                anti_windup=kind == "pid-aw",
            )
        else:
            safe_set = task.safe_set()
            costs = [make_cost(kind == "cbf") for _ in indices]
            group = SamplingGroup(
                controller,
                fish,
                task,
                camera,
                guide,
                frames=kept,
                shared=shared,
                costs=costs,
                controllers=[
                    _sampling_controller(
                        shared.view(),
                        cost,
                        _safety_filter(kind, safe_set, eps, settings),
                        settings,
                        seed=stream_seed(seed, 2, i),
                        device=tdev,
                    )
                    for cost, i in zip(costs, indices, strict=True)
                ],
                observers=[
                    AlphaBetaObserver(
                        state_dim=STATE_DIM,
                        position=(0, 1),
                        direct=(2, 3, 4, 5),
                        position_gain=settings.position_gain,
                        velocity_gain=0.0,
                        dt=dt,
                        delay=delay,
                        offset_gain=settings.offset_gain,
                    )
                    for _ in indices
                ],
                tdev=tdev,
                heading_average=settings.heading_average,
            )
        groups.append(group)

    try:
        run_periods(groups, steps, device=device, name=name, progress=progress)
    finally:
        close_plants(groups)  # the emulated fish's links
    result = {
        "parameters": parameters,
        "steps": steps,
        "eps": None if eps is None else eps.tolist(),
        "amplitude_limit": settings.amplitude_limit,
        "groups": {g.name: g.records() for g in groups},
    }
    for g in groups:
        if hasattr(g.plant, "link_statistics"):
            result["groups"][g.name]["link"] = g.plant.link_statistics()
    if keep_frames:
        result["frames"] = frames
    return result


def simulate_checkpoint(model_path, task, **kwargs) -> dict:
    """:func:`simulate` with the model loaded from its checkpoint (what each process of a scene runs)."""
    from control.node import NeuralODE

    net = NeuralODE.load(model_path, robot="fish", state_dim=STATE_DIM, action_dim=ACTION_DIM)
    return simulate(net, task, **kwargs)


def simulate_lanes(model_path, task, **kwargs):
    """:func:`simulate_checkpoint` with the controllers split over processes (the same records for any count;
    :func:`scenes.trials.run_checkpoint_lanes`)."""
    return run_checkpoint_lanes(simulate_checkpoint, model_path, task, **kwargs)
