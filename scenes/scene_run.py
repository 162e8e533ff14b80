"""What a scene's ``run_*`` function does around its trials: check the arguments, the outputs and what the
plant can honour (:data:`scenes.trials.PLANTS`) before any work, find the model, run the trials over processes,
and write ``metrics.json``, the figures and the rerun recording of trial 0, then print the table.

A scene supplies its pieces (:class:`ScenePieces`); the fish scenes (``scenes.fish_run``) and
``cockroach-corridor`` run through :func:`run_scene`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from scenes import arm_run, report

__all__ = ["ScenePieces", "run_scene"]


@dataclass(frozen=True, kw_only=True)
class ScenePieces:
    """What one scene brings to :func:`run_scene`."""

    scene: str
    """The scene's name (the recording is ``out / f"{scene}.rrd"``)."""
    robot: str
    """The robot (its models are cached under ``cache_dir / robot``)."""
    known_controllers: tuple[str, ...]
    """The controllers the scene can run."""
    resolve_model: Callable
    """``(model, *, rebuild_model, cache, device, progress, say) -> (checkpoint path, source)``."""
    simulate_lanes: Callable
    """``(model_path, task, *, processes, controllers, progress, keep_frames, trials, seed, seconds, device, name,
    plant, **settings) -> result``."""
    write_recording: Callable
    """``(path, result, task)``: the rerun recording of trial 0."""
    summarize: Callable
    """``(result, task) -> {controller: {"overall", "trials"}}``."""
    figures: Callable
    """``(result, metrics, task, out) -> [file names]``."""
    table: list
    """The printed table's columns (scenes.report.Column)."""
    paper: dict
    """The paper's figures for the task (and a goal, if any), written to metrics.json."""
    plants: tuple[str, ...] = ("sim",)
    """The plants the scene runs on (among :data:`scenes.trials.PLANTS`)."""
    check_options: Callable | None = None
    """``(plant, settings) -> None``: a ValueError for a setting the plant cannot honour (e.g. a camera the
    twin replaces with its own; :func:`scenes.trials.refuse_options`), called before any work."""


def run_scene(
    pieces: ScenePieces,
    task,
    *,
    controllers,
    settings: dict,
    trials: int = 10,
    out,
    device: str | None = None,
    plant: str = "sim",
    seed: int = 0,
    cache_dir=None,
    model=None,
    rebuild_model: bool = False,
    seconds: float | None = None,
    record: bool = True,
    processes: int | None = None,
    ray=None,
    progress: bool = True,
    log=print,
) -> dict:
    """Run a scene: ``trials`` trials of each controller on ``task``; write to ``out``.

    Args:
        pieces: the scene's pieces.
        task: the scene's task.
        controllers: names among ``pieces.known_controllers``.
        settings: the scene's configurations by keyword (e.g. ``trial_config``, ``settings``), passed to
            ``simulate_lanes`` and written to metrics.json (``controller_config`` for ``settings``).
        trials, out, device, plant, seed, cache_dir, model, rebuild_model, seconds, record, processes, progress,
            log: as :func:`scenes.arm_square.run_arm_square`.
        ray: not supported by these scenes (a ValueError if given).

    Returns:
        The content of ``metrics.json``.

    Raises:
        ValueError: on a bad argument, an output that cannot be written or a missing model, before any work.
    """
    scene = pieces.scene
    if ray is not None:
        raise ValueError(f"{scene} does not run on Ray yet; run it without --ray")
    plan = arm_run.plan_run(
        scene,
        trials=trials,
        out=out,
        plant=plant,
        seed=seed,
        controllers=controllers,
        seconds=seconds,
        processes=processes,
        device=device,
        model=model,
        rebuild_model=rebuild_model,
        cache_dir=cache_dir,
        record=record,
        log=log,
        known_controllers=pieces.known_controllers,
        plants=pieces.plants,
        robot=pieces.robot,
    )
    if pieces.check_options is not None:
        pieces.check_options(plant, settings)
    model_path, source = pieces.resolve_model(
        model, rebuild_model=rebuild_model, cache=plan.cache, device=device, progress=progress, say=plan.say
    )
    plan = replace(plan, model_path=model_path, source=source, model_s=time.perf_counter() - plan.started)
    result = pieces.simulate_lanes(
        model_path,
        task,
        processes=plan.processes,
        controllers=controllers,
        progress=progress,
        keep_frames=record,
        trials=trials,
        seed=seed,
        seconds=seconds,
        device=device,
        name=scene,
        plant=plant,
        **settings,
    )
    if record:
        pieces.write_recording(plan.out / f"{scene}.rrd", result, task)
    metrics = pieces.summarize(result, task)
    configs = {"task": task, **{("controller_config" if k == "settings" else k): v for k, v in settings.items()}}
    written = arm_run.write_report(
        plan,
        seconds=result["steps"] * task.control_dt,
        configs=configs,
        eps=result["eps"],
        paper=pieces.paper,
        controllers=metrics,
    )
    files = pieces.figures(result, metrics, task, plan.out)
    say = plan.say
    say(f"wrote {plan.out / 'metrics.json'}, {', '.join(files)}" + (f", {scene}.rrd" if record else ""))
    say(f"wall time {written['wall_s']:.1f} s (model {plan.model_s:.1f} s)")
    say(f"{scene}: {trials} trial(s) of at most {written['seconds']:.1f} s, seed {seed}")
    say(report.format_table(metrics, pieces.table))
    return written
