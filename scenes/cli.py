"""``softsim run SCENE ...``: the paper's experiments from the command line.

Every scene takes the same core options (:func:`_scene_parser`: trials, output, device, seed, model,
recording, threads, processes) and adds its own; ``softsim run --help`` lists the scenes, one line each.
"""

from __future__ import annotations

import argparse

from softsim.scaleout import add_ray_option


def add_cli(sub) -> None:
    """Register ``softsim run SCENE --trials N --out DIR [--device D] [--seed S] ...`` for every scene."""
    run = sub.add_parser(
        "run",
        help="run one of the paper's scenes",
        description="The paper's experiments from the command line; 'softsim run SCENE --help' for a scene's options.",
    )
    run.print_usage = lambda file=None: None  # a bad scene name is one line (the error), not the usage too
    scenes = run.add_subparsers(dest="scene", required=True, metavar="SCENE")
    _add_arm_square(scenes)
    _add_arm_obstacle(scenes)
    _add_arm_fatigue(scenes)
    _add_fish_figure8(scenes)
    _add_fish_tight_turn(scenes)
    _add_fish_tracking(scenes)
    _add_cockroach_corridor(scenes)


def _scene_parser(scenes, name: str, *, help: str, description: str) -> argparse.ArgumentParser:
    """A scene's parser with the options every scene takes."""
    p = scenes.add_parser(name, help=help, description=description)
    p.add_argument("--trials", type=int, default=10, help="number of trials (default 10, as in the paper)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--device", default=None, help="Warp device: cpu, cuda, cuda:N (default $SOFTSIM_DEVICE or best)")
    p.add_argument(
        "--plant",
        default="sim",
        help="plant: sim (the simulated robot; default), twin (the lab twin behind the emulated firmware; "
        "arm-square, arm-obstacle, the fish scenes, cockroach-corridor; docs/sim-to-real.md) or emulator (each "
        "robot behind its emulated firmware, driven through the bridge's wire protocol on a simulated clock)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the trials' draws (default 0)")
    p.add_argument(
        "--cache-dir", default=None, help="model cache directory (default $SOFTSIM_CACHE, else ~/.cache/softsim)"
    )
    p.add_argument("--model", default=None, help="Neural ODE checkpoint to run (default: the shipped model)")
    p.add_argument(
        "--rebuild-model",
        action="store_true",
        help="build the model from simulated data instead of the shipped one (then cached)",
    )
    p.add_argument("--seconds", type=float, default=None, help="trial length [s] (default: the whole task)")
    p.add_argument("--no-recording", action="store_true", help="do not write the rerun recording")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: the plants step on a second core meanwhile, docs/scenes.md)",
    )
    add_ray_option(p, "run the trials (the same metrics as a local run)")
    p.add_argument("--ray-part", type=int, default=10, help="trials per Ray task (default 10; each controller's apart)")
    p.add_argument(
        "--processes",
        type=int,
        default=None,
        help="processes the controllers are spread over (default: 2 on a CPU device with 2 or more cores)",
    )
    return p


def _common(args) -> dict:
    """The core options as keyword arguments of a scene's ``run_*`` function (after setting the threads)."""
    import torch

    from scenes.trials import RayConfig

    if args.threads < 1:
        raise ValueError(f"--threads = {args.threads} must be an integer >= 1")
    torch.set_num_threads(args.threads)
    if args.rebuild_model:
        args.on_interrupt = lambda: "results not written; the model's simulated data so far is cached (rerun to resume)"
    else:
        args.on_interrupt = lambda: "results not written"
    return {
        "trials": args.trials,
        "out": args.out,
        "device": args.device,
        "plant": args.plant,
        "seed": args.seed,
        "cache_dir": args.cache_dir,
        "model": args.model,
        "rebuild_model": args.rebuild_model,
        "seconds": args.seconds,
        "record": not args.no_recording,
        "processes": args.processes,
        "ray": None if args.ray is None else RayConfig(address=args.ray or None, part_trials=args.ray_part),
    }


def _given(args, *names) -> dict:
    """The options among ``names`` given on the command line, as keyword arguments."""
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}


def _add_arm_options(p) -> None:
    """Options of every arm scene: the filter's settings and the lab's sensing."""
    p.add_argument(
        "--fallback-tolerance",
        type=float,
        default=None,
        help="CBF fallback: nearest the optimum within this much [m] of the least unsafe (default 0)",
    )
    p.add_argument("--cbf-form", choices=("robust", "paper"), default=None, help="the CBF's condition (default robust)")
    p.add_argument(
        "--check-horizon",
        type=int,
        default=None,
        help="predicted periods the CBF condition is checked on (default 1; 6 is the whole horizon)",
    )
    p.add_argument(
        "--fallback",
        choices=("least_unsafe", "nominal"),
        default=None,
        help="what the CBF applies when no candidate is admissible (default nominal)",
    )
    p.add_argument(
        "--slack-takeup",
        type=float,
        default=None,
        help="common capstan command pulling in the tendons' slack [rad] (default 0.05: the nominal 0.5 mm; for "
        "a calibrated arm about its slack / capstan radius, docs/sim-to-real.md)",
    )
    p.add_argument("--camera-latency", type=float, default=None, help="camera latency [s] (default 0; the lab's 0.04)")
    p.add_argument("--camera-noise", type=float, default=None, help="camera noise per axis [m] (default 0.001)")
    p.add_argument("--spread", type=float, default=None, help="arms drawn within +-spread of nominal (default 0.10)")
    p.add_argument(
        "--link-latency",
        type=float,
        default=None,
        help="one-way latency of each emulated controller's serial link [s] (--plant emulator; default 0.001)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        default=None,
        help="pace each control period to the wall clock (--plant emulator; default: as fast as it computes)",
    )


def _arm_configs(args) -> dict:
    from scenes.arm_settings import ControllerConfig, TrialConfig

    return {
        "settings": ControllerConfig(
            **_given(args, "fallback_tolerance", "cbf_form", "check_horizon", "fallback", "slack_takeup")
        ),
        "trial_config": TrialConfig(
            **_given(args, "camera_latency", "camera_noise", "spread", "link_latency", "realtime")
        ),
    }


def _add_arm_square(scenes) -> None:
    p = _scene_parser(
        scenes,
        "arm-square",
        help="arm: the tip tracks an 80 mm square inside a 10 mm safety tube",
        description="The arm's tip tracks an 80 mm square inside a 10 mm safety tube (docs/scenes.md): N trials "
        "of the generic controller, the same without the CBF, and PID; a table, metrics.json, plots, a recording.",
    )
    p.add_argument(
        "--tube-radius", type=float, default=None, help="radius of the safety tube [m] (default 0.010, the paper's)"
    )
    _add_arm_options(p)
    p.set_defaults(func=_run_arm_square)


def _run_arm_square(args) -> int:
    from scenes.arm_square import SquareTask, run_arm_square

    common = _common(args)
    task = None if args.tube_radius is None else SquareTask(tube_radius=args.tube_radius)
    run_arm_square(**common, task=task, **_arm_configs(args))
    return 0


def _add_arm_fatigue(scenes) -> None:
    p = _scene_parser(
        scenes,
        "arm-fatigue",
        help="arm: the square task at cycle 0 and after 3000 load cycles, adaptive CBF against fixed and none",
        description="The square task of arm-square on the fresh arm and on the arm after N load cycles (softer "
        "modulus, crept tendons; docs/scenes.md): N trials each of the adaptive CBF, the same filter without "
        "adaptation and no filter, with the model trained at cycle 0.",
    )
    p.add_argument("--cycles", type=float, default=3000, help="load cycles of the worn arm (default 3000)")
    p.add_argument(
        "--tube-radius", type=float, default=None, help="radius of the safety tube [m] (default 0.010, the paper's)"
    )
    _add_arm_options(p)
    p.set_defaults(func=_run_arm_fatigue)


def _run_arm_fatigue(args) -> int:
    from scenes.arm_fatigue import run_arm_fatigue
    from scenes.arm_square import SquareTask

    common = _common(args)
    task = None if args.tube_radius is None else SquareTask(tube_radius=args.tube_radius)
    run_arm_fatigue(**common, cycles=args.cycles, task=task, **_arm_configs(args))
    return 0


def _add_arm_obstacle(scenes) -> None:
    p = _scene_parser(
        scenes,
        "arm-obstacle",
        help="arm: the square task around a vertical post; the arm's surface must not touch it",
        description="The square task of arm-square with a vertical post in the arm's way (docs/scenes.md): N trials "
        "of the generic controller (the CBF on the post, the tube as a soft set), the same without the CBF, and "
        "PID; the arm-surface and tube safety functions, a table, metrics.json, plots, a recording.",
    )
    p.add_argument("--post-x", type=float, default=None, help="x of the post's axis [m] (default 0)")
    p.add_argument("--post-y", type=float, default=None, help="y of the post's axis [m] (default 0.074)")
    p.add_argument("--post-radius", type=float, default=None, help="radius of the post [m] (default 0.020)")
    _add_arm_options(p)
    p.set_defaults(func=_run_arm_obstacle)


def _run_arm_obstacle(args) -> int:
    from scenes.arm_obstacle import ObstacleTask, run_arm_obstacle

    common = _common(args)
    default = ObstacleTask.__dataclass_fields__
    x = args.post_x if args.post_x is not None else default["post_xy"].default[0]
    y = args.post_y if args.post_y is not None else default["post_xy"].default[1]
    radius = args.post_radius if args.post_radius is not None else default["post_radius"].default
    task = ObstacleTask(post_xy=(x, y), post_radius=radius)
    run_arm_obstacle(**common, task=task, **_arm_configs(args))
    return 0


def _add_fish_options(p) -> None:
    """Options of every fish scene: the lab's sensing and the amplitude limit."""
    p.add_argument("--camera-latency", type=float, default=None, help="tank camera latency [s] (default 0.1)")
    p.add_argument("--camera-noise", type=float, default=None, help="tank camera noise per axis [m] (default 0.005)")
    p.add_argument(
        "--spread",
        type=float,
        default=None,
        help="fraction of the model's training ranges the trials' fish are drawn from (default 1)",
    )
    p.add_argument(
        "--amplitude-limit", type=float, default=None, help="the tail amplitude's safety limit [deg] (default 25)"
    )


def _fish_configs(args) -> dict:
    import math

    from scenes.fish_settings import FishControllerConfig, FishTrialConfig

    limit = {} if args.amplitude_limit is None else {"amplitude_limit": math.radians(args.amplitude_limit)}
    return {
        "trial_config": FishTrialConfig(**_given(args, "camera_latency", "camera_noise", "spread")),
        "settings": FishControllerConfig(**limit),
    }


def _add_fish_figure8(scenes) -> None:
    p = _scene_parser(
        scenes,
        "fish-figure8",
        help="fish: a figure-eight round two spherical obstacles, the outline 0.10 m clear of them",
        description="The fish swims a figure-eight round two spheres in a tank (docs/scenes.md): N trials of the "
        "generic controller, the same without the CBF, and a PID heading controller; distances, laps, the tail "
        "amplitude against its limit, a table, metrics.json, figures, a recording.",
    )
    p.add_argument("--laps", type=int, default=None, help="figure-eights swum (default 1)")
    p.add_argument("--obstacle-radius", type=float, default=None, help="radius of both spheres [m] (default 0.6)")
    _add_fish_options(p)
    p.set_defaults(func=_run_fish_figure8)


def _run_fish_figure8(args) -> int:
    from scenes.fish_figure8 import Figure8Task, run_fish_figure8

    common = _common(args)
    task = Figure8Task(**_given(args, "laps", "obstacle_radius"))
    run_fish_figure8(**common, task=task, **_fish_configs(args))
    return 0


def _add_fish_tight_turn(scenes) -> None:
    p = _scene_parser(
        scenes,
        "fish-tight-turn",
        help="fish: a hairpin turn in a channel that needs the bias at its limit; ours against two PIDs",
        description="The fish turns through 180 deg in a confined channel (docs/scenes.md): N trials of the generic "
        "controller, a PID heading controller with integral windup and the same PID with anti-windup, under the "
        "same input limits; success, the worst wall distance, the time, a table, metrics.json, figures, a recording.",
    )
    p.add_argument("--width", type=float, default=None, help="channel width [m] (default 1.2)")
    p.add_argument("--turn-radius", type=float, default=None, help="radius of the centreline's turn [m] (default 0.75)")
    _add_fish_options(p)
    p.set_defaults(func=_run_fish_tight_turn)


def _run_fish_tight_turn(args) -> int:
    from scenes.fish_tight_turn import ChannelTask, run_fish_tight_turn

    common = _common(args)
    task = ChannelTask(**_given(args, "width", "turn_radius"))
    run_fish_tight_turn(**common, task=task, **_fish_configs(args))
    return 0


def _add_fish_tracking(scenes) -> None:
    p = _scene_parser(
        scenes,
        "fish-tracking",
        help="fish: follow a target moving round the tank at up to 0.32 m/s for 60 s",
        description="The fish follows a target on a 2 m circle with a speed profile up to 0.32 m/s (docs/scenes.md): "
        "N trials of the generic controller, the same without the CBF, and a PID heading controller; distance "
        "and speed against a bound stated beforehand, a table, metrics.json, figures, a recording.",
    )
    p.add_argument("--radius", type=float, default=None, help="radius of the target's circle [m] (default 2.0)")
    _add_fish_options(p)
    p.set_defaults(func=_run_fish_tracking)


def _run_fish_tracking(args) -> int:
    from scenes.fish_tracking import TrackingTask, run_fish_tracking

    common = _common(args)
    task = TrackingTask(**_given(args, "radius"))
    run_fish_tracking(**common, task=task, **_fish_configs(args))
    return 0


def _add_cockroach_corridor(scenes) -> None:
    p = _scene_parser(
        scenes,
        "cockroach-corridor",
        help="cockroach: walk 1 m inside a +-0.05 m corridor; event-triggered against continuous stimulation",
        description="A cyborg cockroach walks to a target inside a corridor (docs/scenes.md): N trials (ten per "
        "animal, habituation carried across them) of the generic controller, the same without the CBF, continuous "
        "stimulation whenever the heading deviates, and none; safety ratio, success, |Y|, stimulations, a table, "
        "metrics.json, figures, a recording.",
    )
    p.add_argument("--half-width", type=float, default=None, help="corridor half-width [m] (default 0.05)")
    p.add_argument(
        "--target", type=float, default=None, help="distance of the target ahead of the start [m] (default 1)"
    )
    p.add_argument("--trials-per-animal", type=int, default=None, help="consecutive trials per animal (default 10)")
    p.add_argument("--amplitude", type=float, nargs=2, default=None, metavar=("LOW", "HIGH"),
                   help="current range of ours [uA] (default 80 110; the model is valid on 40-160)")  # fmt: skip
    p.set_defaults(func=_run_cockroach_corridor)


def _run_cockroach_corridor(args) -> int:
    from scenes.cockroach_corridor import CorridorTask, run_cockroach_corridor
    from scenes.cockroach_settings import CockroachControllerConfig, CockroachTrialConfig

    common = _common(args)
    task = CorridorTask(**_given(args, "half_width", "target"))
    trial_config = CockroachTrialConfig(**_given(args, "trials_per_animal"))
    settings = CockroachControllerConfig(**({} if args.amplitude is None else {"amplitude": tuple(args.amplitude)}))
    run_cockroach_corridor(**common, task=task, trial_config=trial_config, settings=settings)
    return 0
