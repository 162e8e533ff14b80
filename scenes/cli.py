"""``softsim run SCENE ...``: the paper's experiments from the command line."""

from __future__ import annotations


def add_cli(sub) -> None:
    """Register ``softsim run arm-square --trials N --out DIR [--device D] [--plant sim] [--seed S]``."""
    run = sub.add_parser(
        "run", help="run one of the paper's scenes", description="The paper's experiments from the command line."
    )
    scenes = run.add_subparsers(dest="scene", required=True)
    p = scenes.add_parser(
        "arm-square",
        help="the arm's tip tracks an 80 mm square inside a 10 mm safety tube",
        description="The arm's tip tracks an 80 mm square inside a 10 mm safety tube (docs/scenes.md): N trials "
        "of the generic controller, the same without the CBF, and PID; a table, metrics.json, plots, a recording.",
    )
    p.add_argument("--trials", type=int, default=10, help="number of trials (default 10, as in the paper)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--device", default=None, help="Warp device: cpu, cuda, cuda:N (default $SOFTSIM_DEVICE or best)")
    p.add_argument("--plant", default="sim", help="plant: sim (the Warp arm; default)")
    p.add_argument("--seed", type=int, default=0, help="seed of the trials' draws (default 0)")
    p.add_argument(
        "--cache-dir", default=None, help="model cache directory (default $SOFTSIM_CACHE, else ~/.cache/softsim)"
    )
    p.add_argument(
        "--model",
        default=None,
        help="Neural ODE checkpoint to run (one 'softsim train' wrote on arm data; default: the shipped model)",
    )
    p.add_argument(
        "--rebuild-model",
        action="store_true",
        help="build the model from simulated data instead of the shipped one (6-7 min on 2 cores, then cached)",
    )
    p.add_argument("--seconds", type=float, default=None, help="trial length [s] (default: lead-in + 2 laps, 42.5 s)")
    p.add_argument(
        "--tube-radius",
        type=float,
        default=None,
        help="radius of the safety tube [m] (default 0.010, the paper's)",
    )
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
    p.add_argument("--camera-latency", type=float, default=None, help="camera latency [s] (default 0; the lab's 0.04)")
    p.add_argument("--camera-noise", type=float, default=None, help="camera noise per axis [m] (default 0.001)")
    p.add_argument("--spread", type=float, default=None, help="arms drawn within +-spread of nominal (default 0.10)")
    p.add_argument("--no-recording", action="store_true", help="do not write arm-square.rrd")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: the plants step on a second core meanwhile, docs/scenes.md)",
    )
    p.add_argument(
        "--processes",
        type=int,
        default=None,
        help="processes the controllers are spread over (default: 2 on a CPU device with 2 or more cores)",
    )
    p.set_defaults(func=_run_arm_square)


def _run_arm_square(args) -> int:
    import torch

    from scenes.arm_square import ControllerConfig, SquareTask, TrialConfig, run_arm_square

    if args.threads < 1:
        raise ValueError(f"--threads = {args.threads} must be an integer >= 1")
    torch.set_num_threads(args.threads)
    if args.rebuild_model:
        args.on_interrupt = lambda: "results not written; the model's simulated data so far is cached (rerun to resume)"
    else:
        args.on_interrupt = lambda: "results not written"
    run_arm_square(
        trials=args.trials,
        out=args.out,
        device=args.device,
        plant=args.plant,
        seed=args.seed,
        cache_dir=args.cache_dir,
        model=args.model,
        rebuild_model=args.rebuild_model,
        seconds=args.seconds,
        task=None if args.tube_radius is None else SquareTask(tube_radius=args.tube_radius),
        settings=ControllerConfig(**_given(args, "fallback_tolerance", "cbf_form", "check_horizon", "fallback")),
        trial_config=TrialConfig(**_given(args, "camera_latency", "camera_noise", "spread")),
        record=not args.no_recording,
        processes=args.processes,
    )
    return 0


def _given(args, *names) -> dict:
    """The options among ``names`` given on the command line, as keyword arguments."""
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}
