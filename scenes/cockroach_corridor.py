"""Scene ``cockroach-corridor``: a cyborg cockroach walks to a target 1 m ahead inside a +-0.05 m corridor
(paper Fig. 5), under the generic controller (stimulating when the predictions near the boundary, the cost
charging every train), continuous stimulation whenever the heading deviates (the paper's baseline), and
none.

The paper gives the corridor's half-width (0.05 m); the rest is ours: the start at the origin facing +x,
the target at x = 1.0 m, 120 s per trial, ten consecutive trials per animal with 30 s of rest between them
(habituation accumulates across trials), responders only. Metrics in the paper's names: safety ratio (the
share of a trial's tracked samples inside the corridor, up to reaching the target), success (reaching the
target without ever leaving the corridor), the |Y| distribution, stimulations per trial and cumulative per
animal, and the safety ratio against the cumulative stimulation count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from control.safe_sets import StateBox
from scenes import cockroach_plants, report
from scenes.cockroach_settings import CONTROLLERS, CockroachControllerConfig, CockroachTrialConfig
from scenes.cockroach_trials import simulate_lanes
from scenes.scene_run import ScenePieces, run_scene
from softsim.params import check_positive

__all__ = ["GOAL", "PAPER", "CorridorTask", "run_cockroach_corridor", "summarize"]

PAPER = {"half_width_m": 0.05, "stimulations_beyond": 120}
"""What the paper gives: the corridor's half-width, and that its controller keeps a high safety ratio past
120 cumulative stimulations."""

GOAL = {"safety_ratio": 0.95, "cumulative_stimulations": 120}
"""The issue's goal: over 100 trials, ours keeps a safety ratio >= 0.95 up to and beyond 120 cumulative
stimulations, with fewer stimulations than the continuous strategy."""


@dataclass(frozen=True, kw_only=True)
class CorridorTask:
    """The corridor, the target and the trial's length.

    Raises:
        ValueError: a half-width <= 0, a target at or behind the start, seconds <= 0.
    """

    half_width: float = 0.05
    """Half-width of the corridor around the line y = 0 [m]. [paper]"""
    target: float = 1.0
    """Distance of the target along +x from the start [m]. [choice, within the issue's 1-2 m]"""
    seconds: float = 120.0
    """Longest trial [s]; a trial ends when the animal reaches the target. [choice]"""
    control_dt: float = 0.5
    """Control period [s]: one 0.5 s train per period at most."""

    def __post_init__(self):
        if not (isinstance(self.half_width, int | float) and math.isfinite(self.half_width) and self.half_width > 0):
            raise ValueError(f"half_width = {self.half_width!r} m must be > 0")
        if not (isinstance(self.target, int | float) and math.isfinite(self.target) and self.target > 0):
            raise ValueError(f"target = {self.target!r} m must lie ahead of the start (> 0 along +x)")
        check_positive("seconds", self.seconds, "s")

    def step_count(self, seconds=None) -> int:
        return max(1, round((self.seconds if seconds is None else seconds) / self.control_dt))

    def safe_set(self):
        """The hard set of the CBF: |y| <= half_width on the model's state (y is its component 1)."""
        return StateBox([-self.half_width], [self.half_width], indices=(1,))


def _trial_mask(pose: np.ndarray, target: float) -> tuple[np.ndarray, int | None]:
    """The samples (T + 1,) of a trial up to and including the first at the target, and that index."""
    reached = np.flatnonzero(pose[:, 0] >= target)
    end = int(reached[0]) if reached.size else None
    mask = np.zeros(len(pose), dtype=bool)
    mask[: (end + 1 if end is not None else len(pose))] = True
    return mask, end


def summarize(result: dict, task: CorridorTask, trial_config: CockroachTrialConfig) -> dict:
    """Per controller, per trial and overall: safety ratio, success, reaching and its time, |Y| (max and
    quantiles), stimulations (per trial, per kind, cumulative before the trial), refused trains, the CBF's
    interventions and fallbacks, step time; overall also the safety ratio of the trials that start past
    :data:`GOAL`'s cumulative count."""
    dt = task.control_dt
    per = trial_config.trials_per_animal
    out = {}
    for name, g in result["groups"].items():
        trials, W = [], g["pose"].shape[0]
        for w in range(W):
            mask, end = _trial_mask(g["pose"][w], task.target)
            y = np.abs(g["pose"][w, mask, 1])
            inside = y <= task.half_width
            codes = g["commands"][w, : mask.sum() - 1, 0].astype(int) if mask.sum() > 1 else np.zeros(0, int)
            trials.append(
                {
                    "animal": w // per,
                    "round": w % per,
                    "safety_ratio": float(inside.mean()),
                    "success": bool(end is not None and inside.all()),
                    "reached": end is not None,
                    "time_to_target_s": None if end is None else end * dt,
                    "y_max_m": float(y.max()),
                    "stimulations": int((codes > 0).sum()),
                    "left": int((codes == 1).sum()),
                    "right": int((codes == 2).sum()),
                    "forward": int((codes == 3).sum()),
                    "stimulations_before": int(g["stimulations_before"][w]),
                    "refused": int(g["refused"][w].sum()),
                    "interventions": int(g["intervened"][w].sum()),
                    "fallbacks": int(g["fallback"][w].sum()),
                    "gain_end": float(g["gain"][w, mask][-1]),
                }
            )
        all_y = np.concatenate([np.abs(g["pose"][w, _trial_mask(g["pose"][w], task.target)[0], 1]) for w in range(W)])
        late = [t["safety_ratio"] for t in trials if t["stimulations_before"] >= GOAL["cumulative_stimulations"]]
        q50, q95 = np.quantile(all_y, [0.5, 0.95])
        out[name] = {
            "overall": {
                "safety_ratio": float(np.mean([t["safety_ratio"] for t in trials])),
                "worst_safety_ratio": min(t["safety_ratio"] for t in trials),
                "successes": sum(t["success"] for t in trials),
                "reached": sum(t["reached"] for t in trials),
                "trials": len(trials),
                "y_median_m": float(q50),
                "y_q95_m": float(q95),
                "y_max_m": float(all_y.max()),
                "stimulations_per_trial": float(np.mean([t["stimulations"] for t in trials])),
                "stimulations": sum(t["stimulations"] for t in trials),
                "cumulative_max": max(t["stimulations_before"] + t["stimulations"] for t in trials),
                "trials_past_goal_count": len(late),
                "safety_ratio_past_goal_count": float(np.mean(late)) if late else None,
                "refused": sum(t["refused"] for t in trials),
                "interventions": sum(t["interventions"] for t in trials),
                "fallbacks": sum(t["fallbacks"] for t in trials),
                "step_ms": 1e3 * float(np.nanmean(g["step_s"])),
            },
            "trials": trials,
        }
    return out


TABLE = [
    report.Column("safety ratio", "safety_ratio", ".3f"),
    report.Column("worst", "worst_safety_ratio", ".3f"),
    report.Column("success", "successes/trials", "d"),
    report.Column("reached", "reached/trials", "d"),
    report.Column("|Y| q95 [m]", "y_q95_m", ".3f"),
    report.Column("stim/trial", "stimulations_per_trial", ".1f"),
    report.Column("cum. max", "cumulative_max", "d"),
    report.Column("interventions", "interventions", "d"),
    report.Column("fallbacks", "fallbacks", "d"),
    report.Column("step [ms]", "step_ms"),
]


def figures(result: dict, metrics: dict, task: CorridorTask, trial_config, out: Path) -> list[str]:
    """Top views with the corridor and the stimulation events (Fig. 5b), |Y| box plots, and the safety ratio
    against the cumulative stimulation count (Fig. 5c)."""
    plt = report._pyplot()
    names = list(result["groups"])
    colours = {1: "tab:red", 2: "tab:blue", 3: "tab:green"}
    labels = {1: "left antenna (turns right)", 2: "right antenna (turns left)", 3: "cerci (forward)"}
    fig, axes = plt.subplots(len(names), 1, figsize=(9.0, 2.4 * len(names)), squeeze=False, sharex=True)
    for ax, name in zip(axes[:, 0], names, strict=True):
        g = result["groups"][name]
        ax.axhspan(-task.half_width, task.half_width, color="0.92")
        for w in range(min(10, g["pose"].shape[0])):
            mask, _ = _trial_mask(g["pose"][w], task.target)
            xy = g["pose"][w, mask, :2]
            ax.plot(xy[:, 0], xy[:, 1], lw=0.7, color="0.3")
            codes = g["commands"][w, : max(mask.sum() - 1, 0), 0].astype(int)
            for code, colour in colours.items():
                at = np.flatnonzero(codes == code)
                ax.scatter(xy[at, 0], xy[at, 1], s=9, color=colour, label=labels[code] if w == 0 else None, zorder=3)
        ax.axvline(task.target, color="k", ls="--", lw=0.8)
        ax.set_ylim(-4 * task.half_width, 4 * task.half_width)
        ax.set_ylabel("y [m]")
        ax.set_title(f"{name}: the first 10 trials, stimulation events at their onset", fontsize=9)
    axes[0, 0].legend(fontsize=7, loc="upper left", ncol=3)
    axes[-1, 0].set_xlabel("x [m]")
    fig.tight_layout()
    fig.savefig(out / "top_view.png", dpi=110, bbox_inches="tight")
    plt.close(fig)

    ys = {}
    for name, g in result["groups"].items():
        ys[name] = np.concatenate(
            [np.abs(g["pose"][w, _trial_mask(g["pose"][w], task.target)[0], 1]) for w in range(g["pose"].shape[0])]
        )
    report.boxplot(
        out / "y_boxplot.png",
        ys,
        ylabel="|Y| [m]",
        title="cockroach-corridor: |Y| over every tracked sample of every trial",
        lines=[(task.half_width, "corridor edge", {"color": "tab:red", "ls": "--"})],
    )

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for name in names:
        trials = metrics[name]["trials"]
        ax.scatter([t["stimulations_before"] for t in trials], [t["safety_ratio"] for t in trials], s=12, label=name)
    ax.axhline(GOAL["safety_ratio"], color="k", ls="--", lw=0.8)
    ax.axvline(GOAL["cumulative_stimulations"], color="0.5", ls=":", lw=0.8)
    ax.set_xlabel("cumulative stimulations of the animal before the trial")
    ax.set_ylabel("safety ratio")
    ax.set_title("cockroach-corridor: safety ratio against the stimulation count")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "safety_vs_stimulations.png", dpi=110)
    plt.close(fig)
    return ["top_view.png", "y_boxplot.png", "safety_vs_stimulations.png"]


def write_recording(path, result: dict, task: CorridorTask) -> None:
    """The rerun recording of trial 0 of the first controller: the corridor and the target (static), the
    animal's body, stance leg and path per period, and each stimulation event at the animal's position."""
    from softsim.viz import PlanarRecorder

    frames = result["frames"]
    first = next(iter(result["groups"].values()))
    codes = first["commands"][0, :, 0].astype(int)
    w, L = task.half_width, task.target
    colours = {1: [220, 50, 50], 2: [40, 90, 220], 3: [40, 160, 60]}
    with PlanarRecorder(path, app_id="softsim_cockroach_corridor") as rec:
        edges = [np.array([[-0.1, y], [L + 0.1, y]]) for y in (-w, w)]
        rec.lines("corridor", edges, color=[90, 90, 90], radius=0.002, static=True)
        rec.lines("target", [np.array([[L, -2 * w], [L, 2 * w]])], color=[20, 20, 20], radius=0.003, static=True)
        path = []
        for k, (pose, foot) in enumerate(frames):
            rec.set_time(k, k * task.control_dt)
            if foot is not None:  # the stance tripod's effective leg, from the body centre
                rec.lines("animal/leg", [np.array([pose[:2], foot])], color=[200, 150, 60], radius=0.002)
            path.append(pose[:2])
            axis = 0.03 * np.array([math.cos(pose[2]), math.sin(pose[2])])  # a 6 cm body
            body = np.array([pose[:2] - axis, pose[:2] + axis])
            rec.lines("animal/body", [body], color=[120, 70, 30], radius=0.008)
            rec.lines("animal/path", [np.array(path)], color=[120, 70, 30], radius=0.0015)
            if k < len(codes) and codes[k] in colours:
                rec.points(f"stimulus/{k}", pose[:2], color=colours[codes[k]], radius=0.006)


def resolve_model(model, *, rebuild_model: bool, cache, device, progress: bool, say):
    """The checkpoint the scene runs and where it came from: ``model`` if given (``"given"``); with
    ``rebuild_model``, the default recipe's built in ``cache`` (``"rebuilt"``, cached by its recipe); else the
    shipped model (``"shipped"``)."""
    from scenes import shipped
    from scenes.cockroach_model import SHIPPED

    if model is not None:
        return Path(model), "given"
    if not rebuild_model:
        return Path(shipped.verify(SHIPPED)), "shipped"
    from scenes import model_cache
    from scenes.cockroach_model import CockroachModelRecipe, build_cockroach_model

    recipe = CockroachModelRecipe()
    if not model_cache.checkpoint_path(cache, recipe).exists():
        say(
            "building the cockroach model (simulated animals, then training): about 15 minutes on a 2-core CPU; "
            f"cached in {cache}"
        )
    return Path(build_cockroach_model(cache, recipe=recipe, device=device, progress=progress)), "rebuilt"


def run_cockroach_corridor(
    *,
    task: CorridorTask | None = None,
    controllers=CONTROLLERS,
    trial_config: CockroachTrialConfig | None = None,
    settings: CockroachControllerConfig | None = None,
    **kwargs,
) -> dict:
    """Run the scene: ``trials`` trials of each controller; write metrics.json, the figures and the recording
    (keyword arguments as :func:`scenes.scene_run.run_scene`, ``plant`` among
    :data:`scenes.cockroach_plants.PLANTS`; the model: ``model``, else with ``rebuild_model`` the default
    recipe's, built and cached, else the shipped one).

    Raises:
        ValueError: on a bad argument or an output that cannot be written, before any work.
    """
    task = task or CorridorTask()
    trial_config = trial_config or CockroachTrialConfig()
    pieces = ScenePieces(
        scene="cockroach-corridor",
        robot="cockroach",
        known_controllers=CONTROLLERS,
        resolve_model=resolve_model,
        simulate_lanes=simulate_lanes,
        write_recording=write_recording,
        summarize=lambda result, task: summarize(result, task, trial_config),
        figures=lambda result, metrics, task, out: figures(result, metrics, task, trial_config, out),
        table=TABLE,
        paper={**PAPER, "goal": GOAL},
        plants=cockroach_plants.PLANTS,
        check_options=lambda plant, configs: cockroach_plants.check_options(plant, configs["trial_config"], task),
    )
    configs = {"trial_config": trial_config, "settings": settings or CockroachControllerConfig()}
    return run_scene(pieces, task, controllers=controllers, settings=configs, **kwargs)
