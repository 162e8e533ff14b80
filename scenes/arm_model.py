"""The arm's learned model: domain-randomised simulated data and a Neural ODE, built by one recipe and cached.

:func:`build_arm_model` runs data generation (:func:`softsim.datagen.generate` with the arm's registry
entry) and training (:func:`control.training.train`) with the recipe of :class:`ArmModelRecipe`, and
keeps both under a cache directory::

    CACHE/
      data-<data key>/sim.zarr     simulated episodes of the run (seed, episode length, excitation)
      model-<model key>.pt         the checkpoint (a control.node.NeuralODE)
      model-<model key>.json       the recipe, the measured CPU times and the horizon report

The data key hashes everything the episodes depend on (softsim version, arm configuration, excitation,
randomisation ranges, control period, seed, episode length, batch size of the plant), but not the number
of episodes: episode i depends on (seed, i) alone, so a recipe with more episodes extends the store and
one with fewer trains on its first episodes. The model key adds the episode count and the training
settings. A second call with the same recipe finds the checkpoint and returns at once; a call
interrupted during data generation resumes it (:func:`softsim.datagen.generate` continues a store of the
same run); an interrupted training starts over (it is not resumable).

Run it from the shell with ``python -m scenes.arm_model --cache-dir DIR`` (docs/learning.md, "The arm
model", has the measured figures of the default recipe).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from scenes import model_cache
from softsim.arm import datagen as arm_datagen

TIP = (0, 1, 2)
"""Indices of the tip position in the arm model's state (softsim.arm.datagen.STATE_NAMES)."""

REPORT_TIMES = (0.1, 0.2, 0.5, 1.0)
"""Prediction horizons [s] of the open-loop report; 1 s is the issue's goal (tip RMSE <= 5 mm)."""


ROBOTS = {"arm": arm_datagen.ENTRY, arm_datagen.MARKER_ROBOT: arm_datagen.MARKER_ENTRY}
"""The arm entries a recipe may generate its episodes with."""


@dataclass(frozen=True, kw_only=True)
class ArmModelRecipe:
    """How the arm model is made: data generation and training settings.

    The defaults are the measured recipe of docs/learning.md ("The arm model"): on a 2-core CPU, 6 minutes
    of CPU for the data generation and 8.3 minutes for the training (one torch thread), for an open-loop
    tip-position RMSE of 3.3 mm at 1 s on held-out simulated episodes (seed 0).

    Attributes:
        episodes: simulated episodes (domain-randomised arms, softsim.arm.datagen.PARAMETER_RANGES).
        seconds: simulated time per episode [s]; must exceed the last horizon by a control period.
        epochs: maximum epochs per curriculum stage, one per horizon (an int applies to every stage).
        horizons: rollout horizons of the curriculum stages [control periods]; the last one (50 = 1 s)
            is also the horizon of the report and of the conformal bounds.
        hidden: widths of the Neural ODE's hidden layers.
        lr: Adam learning rate.
        batch_size: windows per gradient step.
        world_count: arms simulated together in one batched plant.
        seed: seeds the episodes, the split, the initial weights and the batches.
        robot: the registry entry the episodes come from: ``"arm"`` (tip, velocity, capstans) or
            ``"arm-markers"`` (the same, plus markers along the arm, softsim.arm.datagen.MARKER_ENTRY).
    """

    episodes: int = 600
    seconds: float = 10.0
    epochs: int | tuple[int, ...] = (15, 8, 3, 2)
    horizons: tuple[int, ...] = (1, 5, 20, 50)
    hidden: tuple[int, ...] = (128, 128)
    lr: float = 1e-3
    batch_size: int = 256
    world_count: int = 50
    seed: int = 0
    robot: str = "arm"

    def __post_init__(self):
        if self.robot not in ROBOTS:
            raise ValueError(f"robot = {self.robot!r} must be one of {tuple(ROBOTS)}")
        model_cache.check_recipe(self, arm_datagen.CONTROL_DT)

    def data_description(self) -> dict:
        """What the simulated episodes depend on (the data key hashes it; :func:`scenes.model_cache.describe_data`)."""
        return model_cache.describe_data(self, arm_datagen.CONFIG)

    @property
    def entry(self):
        """The registry entry of :attr:`robot`."""
        return ROBOTS[self.robot]

    def description(self) -> dict:
        """The whole recipe (the model key hashes it; :func:`scenes.model_cache.describe`)."""
        return model_cache.describe(self)

    @property
    def data_key(self) -> str:
        """Hash of :meth:`data_description` (16 hex digits)."""
        return model_cache.digest(self.data_description())

    @property
    def model_key(self) -> str:
        """Hash of :meth:`description` (16 hex digits)."""
        return model_cache.digest(self.description())


DEFAULT_RECIPE = ArmModelRecipe()
"""The recipe :func:`build_arm_model` uses for every argument left out."""


def data_path(cache_dir, recipe: ArmModelRecipe = DEFAULT_RECIPE) -> Path:
    """Where the recipe's simulated store lives under ``cache_dir`` (:func:`scenes.model_cache.data_path`)."""
    return model_cache.data_path(cache_dir, recipe)


def checkpoint_path(cache_dir, recipe: ArmModelRecipe = DEFAULT_RECIPE) -> Path:
    """Where the recipe's checkpoint lives under ``cache_dir`` (:func:`scenes.model_cache.checkpoint_path`)."""
    return model_cache.checkpoint_path(cache_dir, recipe)


def tip_rmse(horizon_rmse, dt: float, times: Sequence[float] = REPORT_TIMES) -> dict[float, float]:
    """Open-loop tip-position RMSE [m] at prediction horizons ``times`` [s] (:data:`TIP`,
    :func:`scenes.model_cache.group_rmse`).

    Args:
        horizon_rmse: ``(H, n)`` RMSE per step and state component, as :func:`control.training.evaluate`
            returns and the checkpoint keeps in ``extra["horizon_rmse"]``.
        dt: control period [s].
        times: horizons [s]; those beyond ``H dt`` are left out.

    Returns:
        ``{time [s]: sqrt(sum over x, y, z of RMSE^2) [m]}``.
    """
    return model_cache.group_rmse(horizon_rmse, dt, TIP, times)


def build_arm_model(
    cache_dir,
    *,
    device: str | None = None,
    progress: bool = True,
    episodes: int = DEFAULT_RECIPE.episodes,
    seconds: float = DEFAULT_RECIPE.seconds,
    epochs: int | tuple[int, ...] = DEFAULT_RECIPE.epochs,
    horizons: tuple[int, ...] = DEFAULT_RECIPE.horizons,
    hidden: tuple[int, ...] = DEFAULT_RECIPE.hidden,
    seed: int = DEFAULT_RECIPE.seed,
    robot: str = DEFAULT_RECIPE.robot,
) -> Path:
    """Build (or find in the cache) the arm's Neural ODE and return its checkpoint path.

    Generates ``episodes`` domain-randomised simulated episodes of ``seconds`` each with the arm's
    registry entry (softsim.arm.datagen: command box, slew limit, hold times, parameter ranges), trains
    a Neural ODE on them over the horizon curriculum, and saves the checkpoint with its held-out
    open-loop report and conformal bounds: ``extra["conformal"]`` over the whole state (as
    :func:`control.training.train` calibrates it) and ``extra["conformal_groups"]["tip_position"]`` over
    the tip position only (components 0-2, [m]), the one a safe set on the tip needs.

    Args:
        cache_dir: cache directory (created if missing).
        device: Warp device of the simulation and torch device of the training (default as
            :func:`softsim.device.resolve_device`).
        progress: show the data-generation progress bar and print the training log and the report.
        episodes, seconds, epochs, horizons, hidden, seed, robot: the recipe (see :class:`ArmModelRecipe`).

    Returns:
        Path of the checkpoint; load it with ``control.node.NeuralODE.load(path, robot=robot)``.

    Raises:
        ValueError: on a bad recipe (see :class:`ArmModelRecipe`).
    """
    recipe = ArmModelRecipe(
        episodes=episodes, seconds=seconds, epochs=epochs, horizons=horizons, hidden=hidden, seed=seed, robot=robot
    )
    return model_cache.build(
        cache_dir,
        recipe,
        key="arm_model",
        rmse_name="tip_rmse_m",
        rmse=tip_rmse,
        format_report=format_report,
        device=device,
        progress=progress,
    )


def fine_tune_arm_model(
    checkpoint,
    stores,
    *,
    out,
    epochs: int | tuple[int, ...] = 30,
    horizons: tuple[int, ...] | None = None,
    lr: float = 3e-4,
    seed: int = 0,
    device: str | None = None,
    progress: bool = True,
) -> Path:
    """Fine-tune an arm model on other data (real sessions, or a stand-in arm) and save it to ``out``.

    A thin layer over :func:`control.training.fine_tune`: the checkpoint's architecture and normalisation
    are kept, its curriculum horizons are reused unless ``horizons`` is given, and the tip-position bound
    ``extra["conformal_groups"]["tip_position"]`` is recalibrated on the new data's test episodes with
    ``extra["conformal"]``, as ``fine_tune`` does.

    Args:
        checkpoint: the arm model to start from (e.g. :func:`build_arm_model`'s result).
        stores: a store (or path), or a list of stores and ``(store, weight)`` pairs.
        out: checkpoint to write.
        epochs: maximum epochs per stage (an int or one per horizon); 30 is the setting measured in
            tests/control/test_arm_sim_to_real.py (20 real episodes of 5 s).
        horizons: curriculum horizons; ``None`` reuses the checkpoint's.
        lr: Adam learning rate (lower than for training from scratch).
        seed: seeds the split of the new data and the batches.
        device: torch device.
        progress: print the training log and the report.

    Returns:
        ``out`` as a :class:`pathlib.Path`.
    """
    from control.node import NeuralODE
    from control.training import fine_tune

    if horizons is None:
        horizons = tuple(NeuralODE.load(checkpoint, robot="arm").extra["training"]["horizons"])
    say = print if progress else (lambda _line: None)
    out = Path(out)
    partial = out.with_name(out.stem + ".training.pt")
    cpu, wall = time.process_time(), time.perf_counter()
    result = fine_tune(
        checkpoint,
        stores,
        out=partial,
        epochs=epochs,
        horizons=tuple(horizons),
        lr=lr,
        batch_size=DEFAULT_RECIPE.batch_size,
        seed=seed,
        device=device,
        log=say,
    )
    report = {
        "fine_tuned_from": str(checkpoint),
        "train_cpu_s": time.process_time() - cpu,
        "train_wall_s": time.perf_counter() - wall,
        "tip_rmse_m": {str(t): v for t, v in tip_rmse(result.horizon_rmse, arm_datagen.CONTROL_DT).items()},
    }
    model_cache.save_with_report(result, out, report, key="arm_model")
    partial.unlink(missing_ok=True)
    say(
        "open-loop tip-position RMSE on held-out episodes: "
        + ", ".join(f"{t:g} s: {1000 * v:.2f} mm" for t, v in tip_rmse(result.horizon_rmse, result.model.dt).items())
    )
    return out


def evaluate_tip(model, store, *, times: Sequence[float] = REPORT_TIMES) -> dict[float, float]:
    """Open-loop tip-position RMSE [m] of ``model`` on every episode of ``store``, at horizons ``times`` [s].

    Every window of every episode counts (the episodes are taken as held out). Arguments as
    :func:`tip_rmse`; ``model`` is a :class:`control.node.NeuralODE` or a checkpoint path.

    Raises:
        ValueError: if no episode is longer than the longest horizon.
    """
    from control.node import NeuralODE
    from control.training import evaluate, load_trajectories

    if not isinstance(model, NeuralODE):
        model = NeuralODE.load(model)
    if model.robot not in ROBOTS:
        raise ValueError(f"the checkpoint is for {model.robot!r}, not one of the arm entries {tuple(ROBOTS)}")
    trajs, dt, _smap = load_trajectories(store)
    horizon = max(round(float(t) / dt) for t in times)
    return tip_rmse(evaluate(model, trajs, horizon=horizon), dt, times)


FRESH_SEED = 1
"""Run seed of the fresh episodes a shipped model is checked on (the recipe's data use seed 0)."""

FRESH_EPISODES = 32
"""How many fresh episodes (of the recipe's length) a shipped model is checked on. With 8 the figure was a
small sample: the arm-square model's 0.1 s RMSE on the 8 episodes of seed 1 was 2.87 mm, on 32 episodes of
seeds 1 and 2 2.33 and 2.17 mm, against 2.27 mm on its held-out episodes."""


def fresh_tip_rmse(
    model,
    *,
    episodes: int = FRESH_EPISODES,
    seconds: float = DEFAULT_RECIPE.seconds,
    seed: int = FRESH_SEED,
    device=None,
) -> dict[float, float]:
    """Open-loop tip-position RMSE [m] of ``model`` on episodes generated now, none of which it saw.

    The episodes are the recipe's kind (the model's arm registry entry: randomised arms, its excitation), drawn
    with run seed ``seed`` into a temporary store; horizons as :data:`REPORT_TIMES` up to the model's
    recorded report horizon.
    """
    import tempfile

    from control.node import NeuralODE
    from softsim.datagen import generate

    if not isinstance(model, NeuralODE):
        model = NeuralODE.load(model)
    if model.robot not in ROBOTS:
        raise ValueError(f"the checkpoint is for {model.robot!r}, not one of the arm entries {tuple(ROBOTS)}")
    horizon = int(model.extra.get("arm_model", {}).get("report_horizon") or len(model.extra["horizon_rmse"]))
    times = [t for t in REPORT_TIMES if round(t / arm_datagen.CONTROL_DT) <= horizon]
    with tempfile.TemporaryDirectory(prefix="softsim-fresh-") as tmp:
        store = Path(tmp) / "fresh.zarr"
        generate(
            ROBOTS[model.robot],
            episodes=episodes,
            seconds=seconds,
            out=store,
            device=device,
            seed=seed,
            world_count=episodes,
            progress=False,
        )
        return evaluate_tip(model, store, times=times)


def ship_record(checkpoint, recipe: ArmModelRecipe, *, scene: str, command: str, device: str) -> dict:
    """The provenance of a checkpoint built with ``recipe`` for shipping (:func:`scenes.shipped.write`).

    Holds the recipe and its key, the versions and device that built it, the command that rebuilds it,
    the build's measured times, the held-out tip RMSE of training and that on fresh episodes
    (:func:`fresh_tip_rmse`).
    """
    from control.node import NeuralODE
    from softsim.provenance import provenance

    model = NeuralODE.load(checkpoint, robot=recipe.robot)
    report = model.extra.get("arm_model") or {}
    return {
        "scene": scene,
        "recipe": recipe.description(),
        "model_key": recipe.model_key,
        "built_with": provenance(device),
        "rebuild_command": command,
        "datagen": report.get("datagen"),
        "train_cpu_s": report.get("train_cpu_s"),
        "train_wall_s": report.get("train_wall_s"),
        "held_out_tip_rmse_m": report.get("tip_rmse_m"),
        "fresh_tip_rmse_m": {str(t): v for t, v in fresh_tip_rmse(model, device=device).items()},
        "fresh_episodes": {"episodes": FRESH_EPISODES, "seconds": DEFAULT_RECIPE.seconds, "seed": FRESH_SEED},
    }


def portable_description(description: dict) -> dict:
    """A recipe description without the softsim version: what a shipped model is compared on.

    The version is part of the cache key (a new release regenerates the cache), but a shipped model stays
    valid across releases that leave its recipe alone; the check on fresh episodes guards the simulator.
    """
    data = {k: v for k, v in description["data"].items() if k != "softsim"}
    return {**description, "data": data}


def format_report(report: dict) -> str:
    """One line per measured quantity of a build report (the ``.json`` beside a checkpoint)."""
    data = report["datagen"]
    lines = [
        f"data generation: {data['generated']} episodes generated now ({data['total']} in the store), "
        f"{data['cpu_s']:.1f} s CPU, {data['wall_s']:.1f} s wall",
        f"training: {report['train_cpu_s']:.1f} s CPU, {report['train_wall_s']:.1f} s wall",
        "open-loop tip-position RMSE on held-out episodes: "
        + ", ".join(f"{float(t):g} s: {1000 * v:.2f} mm" for t, v in report["tip_rmse_m"].items()),
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m scenes.arm_model --cache-dir DIR``: build the arm model and print the report."""
    p = argparse.ArgumentParser(prog="python -m scenes.arm_model", description=__doc__.splitlines()[0])
    p.add_argument("--cache-dir", required=True, help="cache directory of stores and checkpoints")
    p.add_argument("--episodes", type=int, default=DEFAULT_RECIPE.episodes)
    p.add_argument("--seconds", type=float, default=DEFAULT_RECIPE.seconds)
    p.add_argument("--epochs", type=_ints, default=DEFAULT_RECIPE.epochs, help="one per stage, comma-separated")
    p.add_argument("--horizons", type=_ints, default=DEFAULT_RECIPE.horizons)
    p.add_argument("--hidden", type=_ints, default=DEFAULT_RECIPE.hidden)
    p.add_argument("--seed", type=int, default=DEFAULT_RECIPE.seed)
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default as softsim datagen)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1, docs/learning.md)")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    recipe = dict(
        episodes=args.episodes,
        seconds=args.seconds,
        epochs=args.epochs,
        horizons=args.horizons,
        hidden=args.hidden,
        seed=args.seed,
    )
    cached = checkpoint_path(args.cache_dir, ArmModelRecipe(**recipe)).exists()
    path = build_arm_model(args.cache_dir, device=args.device, **recipe)
    report = path.with_suffix(".json")
    if cached and report.exists():  # a fresh build has printed its report already
        print("cached: " + format_report(json.loads(report.read_text())))
    print(path)
    return 0


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


if __name__ == "__main__":
    raise SystemExit(main())
