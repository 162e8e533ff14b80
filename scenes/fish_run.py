"""What every fish scene's ``run_*`` function does around its trials: check the arguments and outputs before any
work, find the fish model (shipped, given or rebuilt), run the trials, and write ``metrics.json``, the
figures and the rerun recording of trial 0 (the tank, the obstacles, the fish's body and path); plus the
figures the fish scenes share."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scenes import fish_plants, report
from scenes.fish_settings import FishControllerConfig, FishTrialConfig
from scenes.fish_trials import CONTROLLERS, simulate_lanes
from scenes.scene_run import ScenePieces
from scenes.scene_run import run_scene as run_scene_with

__all__ = [
    "INPUT_COLUMNS",
    "PLANTS",
    "overall_inputs",
    "plot_amplitude",
    "plot_density",
    "plot_traces",
    "resolve_model",
    "run_scene",
    "trial_inputs",
]

PLANTS = fish_plants.PLANTS
"""The plants the fish scenes run on: softsim's fish, each behind its emulated STM32, or the lab twin
(:mod:`scenes.fish_plants`)."""

SHIPPED = "fish"
"""The shipped fish model (scenes/models/fish.pt), built with scenes.fish_model's default recipe."""


def trial_inputs(records: dict, w: int) -> dict:
    """What every fish scene reports of trial ``w``'s inputs and filter: the largest amplitude applied
    [deg] and the filter's interventions."""
    return {
        "amplitude_max_deg": float(np.degrees(records["commands"][w, :, 0].max())),
        "interventions": int(records["intervened"][w].sum()),
    }


def overall_inputs(records: dict, trials: list[dict]) -> dict:
    """:func:`trial_inputs` over all trials (the largest amplitude, the interventions' sum) and the mean step
    time [ms]."""
    return {
        "amplitude_max_deg": max(t["amplitude_max_deg"] for t in trials),
        "interventions": sum(t["interventions"] for t in trials),
        "step_ms": 1e3 * float(np.mean(records["step_s"])),
    }


INPUT_COLUMNS = [
    report.Column("A max [deg]", "amplitude_max_deg", ".1f"),
    report.Column("interventions", "interventions", "d"),
    report.Column("step [ms]", "step_ms"),
]
"""The table columns of :func:`overall_inputs`."""


def resolve_model(model, *, rebuild_model: bool, cache, device, progress: bool, say):
    """The checkpoint a fish scene runs and where it came from: ``(path, "given" | "shipped" | "rebuilt")``:
    ``model`` if given; with ``rebuild_model``, :func:`scenes.fish_model.build_fish_model` in ``cache``;
    else the shipped model."""
    from scenes import shipped

    if rebuild_model:
        from scenes import model_cache
        from scenes.fish_model import FishModelRecipe, build_fish_model

        recipe = FishModelRecipe()
        if not model_cache.checkpoint_path(cache, recipe).exists():
            say(
                "building the fish model (simulated data, then training): about 10 minutes on a 2-core CPU; "
                f"cached in {cache}"
            )
        return Path(build_fish_model(cache, recipe=recipe, device=device, progress=progress)), "rebuilt"
    if model is None:
        return Path(shipped.verify(SHIPPED)), "shipped"
    return Path(model), "given"


def run_scene(
    scene: str,
    task,
    *,
    controllers,
    summarize,
    table,
    figures,
    paper: dict,
    trial_config: FishTrialConfig | None = None,
    settings: FishControllerConfig | None = None,
    **kwargs,
) -> dict:
    """Run a fish scene: ``trials`` trials of each controller on ``task``; write to ``out``
    (:func:`scenes.scene_run.run_scene` with the fish's pieces).

    Args:
        scene: the scene's name (the recording is ``out / f"{scene}.rrd"``).
        task: the scene's task (scenes.fish_trials).
        controllers: names among :data:`scenes.fish_trials.CONTROLLERS`.
        summarize: ``summarize(result, task) -> {controller: {"overall", "trials"}}``.
        table: the printed table's columns (scenes.report.Column).
        figures: ``figures(result, metrics, task, out) -> [file names]``.
        paper: the paper's figures for the task, written to metrics.json.
        trial_config, settings: the trials' fish and sensing, the controllers' settings.
        **kwargs: trials, out, device, plant (:data:`PLANTS`), seed, cache_dir, model, rebuild_model, seconds,
            record, processes, ray (refused), progress, log: as :func:`scenes.scene_run.run_scene`.

    Returns:
        The content of ``metrics.json``.

    Raises:
        ValueError: on a bad argument, an output that cannot be written or a missing model, before any work.
    """
    pieces = ScenePieces(
        scene=scene,
        robot="fish",
        known_controllers=tuple(CONTROLLERS),
        resolve_model=resolve_model,
        simulate_lanes=simulate_lanes,
        write_recording=lambda path, result, task: write_recording(path, scene, result, task),
        summarize=summarize,
        figures=figures,
        table=table,
        paper=paper,
        plants=PLANTS,
        check_options=lambda plant, configs: fish_plants.check_options(plant, configs["trial_config"]),
    )
    configs = {"trial_config": trial_config or FishTrialConfig(), "settings": settings or FishControllerConfig()}
    return run_scene_with(pieces, task, controllers=controllers, settings=configs, **kwargs)


def _tank_outline(task) -> np.ndarray:
    x0, x1, y0, y1 = task.tank
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])


def _circle(x, y, r, n=64) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n)
    return np.column_stack([x + r * np.cos(a), y + r * np.sin(a)])


def write_recording(path, scene: str, result: dict, task) -> None:
    """The rerun recording of trial 0: the tank, the obstacles and any walls of the task (static), the
    reference path, and per period the first controller's fish body, its path so far and the reference point."""
    from softsim.viz import PlanarRecorder

    frames = result["frames"]
    first = next(iter(result["groups"].values()))
    reference = first["reference"][0]  # trial 0's, period by period
    with PlanarRecorder(path, app_id=f"softsim_{scene.replace('-', '_')}") as rec:
        rec.lines("tank", [_tank_outline(task)], color=[90, 90, 90], radius=0.01, static=True)
        circles = [_circle(x, y, r) for x, y, r in getattr(task, "obstacles", ())]
        if circles:
            rec.lines("obstacles", circles, color=[200, 60, 60], radius=0.012, static=True)
        if hasattr(task, "walls"):
            rec.lines("walls", task.walls(), color=[90, 90, 90], radius=0.01, static=True)
        rec.lines("reference", [task.path_points()], color=[40, 40, 40], radius=0.004, static=True)
        path = []
        for k, body in enumerate(frames):
            rec.set_time(k, k * task.control_dt)
            rec.lines("fish/body", [body], color=[30, 110, 200], radius=0.02)
            path.append(body[1])
            rec.lines("fish/path", [np.array(path)], color=[30, 110, 200], radius=0.005)
            rec.points("reference_point", reference[min(k, len(reference) - 1)], color=[240, 160, 0], radius=0.03)


def _draw_tank(ax, task) -> None:
    tank = _tank_outline(task)
    ax.plot(tank[:, 0], tank[:, 1], color="0.3", lw=1.0)
    for x, y, r in getattr(task, "obstacles", ()):
        c = _circle(x, y, r)
        ax.fill(c[:, 0], c[:, 1], color="0.5")
    if hasattr(task, "walls"):
        for wall in task.walls():
            ax.plot(wall[:, 0], wall[:, 1], color="0.3", lw=1.0)


def plot_density(result: dict, task, path, *, title: str) -> None:
    """Per controller, the density of the head centre over every period of every trial (log scale), with the
    tank, the obstacles and the reference."""
    plt = report._pyplot()
    from matplotlib.colors import LogNorm

    names = list(result["groups"])
    x0, x1, y0, y1 = task.tank
    fig, axes = plt.subplots(
        1, len(names), figsize=(4.8 * len(names), 4.8 * (y1 - y0) / (x1 - x0) + 0.8), squeeze=False
    )
    for ax, name in zip(axes[0], names, strict=True):
        xy = result["groups"][name]["pose"][..., :2].reshape(-1, 2)
        ax.hist2d(xy[:, 0], xy[:, 1], bins=(110, 70), range=[[x0, x1], [y0, y1]], cmap="Blues", norm=LogNorm())
        _draw_tank(ax, task)
        ref = task.path_points()
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.6)
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_xlabel("x [m]")
    axes[0, 0].set_ylabel("y [m]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def plot_traces(result: dict, task, path, *, keys, threshold: float, ylabel: str, title: str) -> None:
    """Per controller, every trial's series ``keys`` over time (one row per key), with the threshold dashed."""
    plt = report._pyplot()
    names = list(result["groups"])
    t = np.arange(result["steps"] + 1) * task.control_dt
    fig, axes = plt.subplots(
        len(keys), len(names), figsize=(4.2 * len(names), 2.6 * len(keys)), squeeze=False, sharex=True
    )
    for col, name in enumerate(names):
        for row, key in enumerate(keys):
            ax = axes[row, col]
            values = result["groups"][name][key]
            for w in range(values.shape[0]):
                ax.plot(t, values[w], lw=0.5, alpha=0.8)
            ax.axhline(threshold, color="k", ls="--", lw=0.8)
            ax.axhline(0.0, color="tab:red", lw=0.8)
            if col == 0:
                ax.set_ylabel(f"{key.removeprefix('clearance_')}\n{ylabel}", fontsize=8)
        axes[0, col].set_title(name)
        axes[-1, col].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def plot_amplitude(result: dict, task, path, scene: str) -> None:
    """Histogram of the tail amplitude every controller applied, over every period of every trial, against
    the amplitude limit of the controllers' settings."""
    plt = report._pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    for name, g in result["groups"].items():
        ax.hist(np.degrees(g["commands"][..., 0]).ravel(), bins=60, range=(0, 31), histtype="step", label=name)
    limit = np.degrees(result["amplitude_limit"])
    ax.axvline(limit, color="tab:red", ls="--", lw=1.0, label=f"limit ({limit:.0f} deg)")
    ax.set_xlabel("tail amplitude [deg]")
    ax.set_ylabel("periods")
    ax.set_title(f"{scene}: tail amplitude applied (all trials)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
