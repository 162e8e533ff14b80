"""The cockroach scenes' trials: animals that walk consecutive trials, so that habituation accumulates across
them as on a real animal, under the generic controller (with or without its CBF), continuous stimulation or
none (the settings in :mod:`scenes.cockroach_settings`, the controllers as groups in
:mod:`scenes.cockroach_groups`).

A trial is one walk from the start. Animal ``a`` walks trials ``a n .. a n + n - 1`` (n =
``trials_per_animal``), set down at the start between them (:meth:`softsim.cockroach.CockroachPlant.pick_up`)
after a rest without stimulation; every controller meets the same animals (each animal's random effects
come from its own seed, :func:`scenes.cockroach_settings.animal_parameters`), each in its own batched plant
with a world per animal.
The controllers see what a lab's tracker gives (the pose with noise) and keep their own stimulation history;
every train they send passes the stimulator's limits first (:mod:`scenes.cockroach_limits`), and the
sampling controller's candidates never hold one the limits forbid.

A task (``scenes.cockroach_corridor.CorridorTask``) gives ``control_dt``, ``step_count(seconds)``,
``target`` [m] (the distance along +x at which a trial is done), ``safe_set()`` on the model's state and
``half_width`` [m].
"""

from __future__ import annotations

import math

import numpy as np
import torch

from control.baselines import PassThroughFilter
from control.controller import GenericController
from control.input_history import HistoryInputs
from control.safety import AdaptiveCBF
from control.sbmpc import SBMPC, CategoricalAction
from control.soft_sets import SoftSetPenalty
from scenes.cockroach_groups import (
    CockroachGroup,
    ContinuousStimulation,
    NoStimulation,
    SamplingStimulation,
)
from scenes.cockroach_plants import check_options, make_plant
from scenes.cockroach_settings import (
    CONTROLLERS,
    CockroachControllerConfig,
    CockroachTrialConfig,
    animal_parameters,
)
from scenes.trials import check_count, close_plants, run_checkpoint_lanes, run_periods, stream_seed

STATE_DIM, ACTION_DIM = 6, 2
"""The model's state (softsim.cockroach.history.STATE_NAMES) and the command (stimulus code, current)."""

__all__ = ["CorridorCost", "lateral_eps", "simulate", "simulate_checkpoint", "simulate_lanes"]


def lateral_eps(model, horizon: int) -> np.ndarray:
    """The CBF's bound eps_j [m] on the lateral position: the checkpoint's conformal bound on the group
    ``lateral`` (95 % of held-out one- to H-step errors)."""
    from control.conformal import ConformalBound

    stored = (getattr(model, "extra", {}) or {}).get("conformal_groups") or {}
    if not stored.get("lateral"):
        raise ValueError("the cockroach checkpoint carries no conformal bound on 'lateral'; train it on cockroach data")
    bound = ConformalBound.from_dict(stored["lateral"])
    if bound.horizon < horizon:
        raise ValueError(f"the checkpoint's bound covers {bound.horizon} steps, the horizon is {horizon}")
    return np.asarray(bound.eps[:horizon], dtype=np.float64)


class CorridorCost:
    """The sampling controller's task cost: per period the lateral offset, the heading's deviation and a cost
    per train; at the end, minus the progress along the corridor since the current state (:meth:`set_origin`)."""

    def __init__(self, settings: CockroachControllerConfig):
        self.s = settings
        self.origin = 0.0

    def set_origin(self, x: float) -> None:
        self.origin = float(x)

    def running(self, X: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        s = self.s
        trains = (U[..., 0] > 0.5).to(X.dtype)
        return s.lateral_weight * X[..., 1] ** 2 + s.heading_weight * (1.0 - X[..., 2]) + s.stimulus_cost * trains

    def terminal(self, x_last: torch.Tensor) -> torch.Tensor:
        return -self.s.progress_weight * (x_last[..., 0] - self.origin)


def _sampling_controller(model, settings: CockroachControllerConfig, safe_set, eps, *, filtered: bool, tdev):
    cost = CorridorCost(settings)
    penalised = SoftSetPenalty(cost, safe_set, weight=settings.barrier_weight, margin=settings.barrier_margin)
    a0, a1 = settings.amplitude
    sampler = SBMPC(
        model,
        penalised,
        horizon=settings.horizon,
        samples=settings.samples,
        lambda_=settings.lambda_,
        noise_sigma=[0.0, settings.amplitude_sigma],
        action_low=[0.0, a0],
        action_high=[3.0, a1],
        discrete=CategoricalAction(index=0, values=(0.0, 1.0, 2.0, 3.0)),
        generator=torch.Generator(tdev),
        initial_mean=[0.0, 0.5 * (a0 + a1)],
        information_cost=False,
    )
    if not filtered:  # the same sampler and cost, the optimum always applied
        return GenericController(model, sampler, PassThroughFilter(safe_set, error_components=(1,))), cost
    cbf = AdaptiveCBF(
        safe_set,
        gamma=settings.gamma,
        eps=eps,
        adapt_rate=settings.adapt_rate,
        check_horizon=settings.check_horizon,
        fallback=settings.fallback,
        least_unsafe="mean",
        distance_weight=[0.0, 1.0, 1.0, 1.0, 0.0, 0.0],  # nearest by the lateral position and the heading
        error_components=(1,),
    )
    return GenericController(model, sampler, cbf), cost


def simulate(
    model,
    task,
    *,
    trials: int,
    seed: int = 0,
    trial_config: CockroachTrialConfig | None = None,
    settings: CockroachControllerConfig | None = None,
    controllers=CONTROLLERS,
    seconds: float | None = None,
    device: str | None = None,
    keep_frames: bool = False,
    progress: bool = False,
    name: str = "cockroach",
    plant: str = "sim",
) -> dict:
    """Run ``trials`` trials of every controller on ``task``; return the per-period records.

    Args:
        model: the cockroach's Neural ODE over the stimulation history (n = 6 states, 7 inputs) with a conformal
            bound on ``lateral``.
        task: the task (module docstring).
        trials, seed: number of trials (>= 1) and the seed of every draw.
        trial_config, settings: the animals and the tracker; the controllers' settings.
        controllers: names among :data:`CONTROLLERS`.
        seconds: trial length [s] (default: the task's).
        device: Warp device of the plants.
        keep_frames: also return the first controller's animal 0 pose and stance foot (None for the averaged
            template) per period of its first trial.
        progress, name: a progress bar per round and its label.
        plant: one of :data:`scenes.cockroach_plants.PLANTS`: ``"sim"`` softsim's animals, ``"emulator"`` each
            behind its emulated backpack (the scene's tracker noise as the camera's), ``"twin"`` the lab twin in
            its arena behind the same (its own animal and tracker: the draws and the scene's tracker give way to
            it; ``parameters`` in the result are still the draws, unused).

    Returns:
        ``{"parameters": [per animal], "steps": T, "eps": the lateral bound or None, "groups": {controller:
        records}}``; records over (trial, period): ``pose`` and ``measured`` (W, T + 1, 3), ``gain``
        (W, T + 1) (the animal's true habituation gain), ``commands`` (W, T, 2) as sent, ``refused`` (a train
        the limits refused at sending), ``intervened``, ``fallback``, ``h``, ``mismatch``, ``prediction_error``,
        ``step_s`` (W, T), and ``stimulations_before`` (W,) (the animal's trains before the trial); through
        the bridge also ``"link"`` per controller (:meth:`bridges.backpack_plant.EmulatedBackpackPlant.
        link_statistics`). The pose and the gain are the animal's true ones on every plant.

    Raises:
        ValueError: on a bad argument, a setting the plant cannot honour or a model that does not fit the
            cockroach.
    """
    from softsim.cockroach.history import STIMULUS_HISTORY
    from softsim.device import resolve_device

    trial_config = trial_config or CockroachTrialConfig()
    settings = settings or CockroachControllerConfig()
    check_options(plant, trial_config, task)
    check_count("trials", trials)
    if not controllers or any(c not in CONTROLLERS for c in controllers):
        raise ValueError(f"controllers must be a non-empty subset of {CONTROLLERS}, got {tuple(controllers)}")
    per = trial_config.trials_per_animal
    animals, rounds = -(-trials // per), min(per, trials)
    if {"sbmpc-cbf", "no-cbf"} & set(controllers):
        if (model.state_dim, model.action_dim) != (STATE_DIM, STIMULUS_HISTORY.dim):
            raise ValueError(
                f"the cockroach model must have n = {STATE_DIM}, {STIMULUS_HISTORY.dim} inputs (its stimulation "
                f"history); got {model.state_dim}, {model.action_dim}"
            )
        if not math.isclose(model.dt, task.control_dt, rel_tol=1e-9):
            raise ValueError(f"the model's period {model.dt} s differs from the task's {task.control_dt} s")
    device = resolve_device(device)
    tdev = torch.device("cpu")
    steps = task.step_count(seconds)
    parameters = [
        animal_parameters(
            seed, a, responders_only=trial_config.responders_only, habituation_rate=trial_config.habituation_rate
        )
        for a in range(animals)
    ]
    stacked = {key: np.array([p[key] for p in parameters]) for key in parameters[0]}
    eps = None
    frames = [] if keep_frames else None
    groups: list[CockroachGroup] = []
    for controller in controllers:
        batch = make_plant(
            plant, task, trial_config, animals=animals, seed=stream_seed(seed, 3), device=device, parameters=stacked
        )
        common = dict(
            camera_seeds=[stream_seed(seed, 1, a) for a in range(animals)],
            trial_config=trial_config,
            frames=frames if not groups else None,
        )
        if controller == "none":
            group = NoStimulation(controller, batch, task, **common)
        elif controller == "continuous":
            group = ContinuousStimulation(controller, batch, task, settings=settings, **common)
        else:
            net = model.to(tdev).eval()
            eps = lateral_eps(net, settings.horizon)
            models = [HistoryInputs(net, STIMULUS_HISTORY, action_dim=ACTION_DIM) for _ in range(animals)]
            filtered = controller == "sbmpc-cbf"
            built = [
                _sampling_controller(m, settings, task.safe_set(), eps, filtered=filtered, tdev=tdev) for m in models
            ]
            group = SamplingStimulation(
                controller,
                batch,
                task,
                controllers=[c for c, _ in built],
                costs=[cost for _, cost in built],
                models=models,
                tdev=tdev,
                **common,
            )
            group.seeds = [stream_seed(seed, 2, a) for a in range(animals)]
        groups.append(group)

    try:
        for r in range(rounds):
            run_periods(groups, steps, device=device, name=f"{name} trial {r + 1}/{rounds}", progress=progress)
            for g in groups:
                g.finish_round(steps)
    finally:
        close_plants(groups)  # the emulated backpacks' links
    records = {g.name: g.records(trials) for g in groups}
    for g in groups:
        if hasattr(g.plant, "link_statistics"):
            records[g.name]["link"] = g.plant.link_statistics()
    return {
        "parameters": parameters,
        "steps": steps,
        "eps": None if eps is None else eps.tolist(),
        "groups": records,
        **({"frames": frames} if keep_frames else {}),
    }


def simulate_checkpoint(model_path, task, **kwargs) -> dict:
    """:func:`simulate` with the model loaded from its checkpoint (what each process of a scene runs)."""
    from control.node import NeuralODE

    net = NeuralODE.load(model_path, robot="cockroach", state_dim=STATE_DIM, action_dim=7)
    return simulate(net, task, **kwargs)


def simulate_lanes(model_path, task, **kwargs):
    """:func:`simulate_checkpoint` with the controllers split over processes (the same records for any count;
    :func:`scenes.trials.run_checkpoint_lanes`)."""
    return run_checkpoint_lanes(simulate_checkpoint, model_path, task, **kwargs)
