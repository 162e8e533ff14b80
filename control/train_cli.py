"""``softsim train``: fit (or fine-tune) a Neural ODE on one or more dataset stores.

Example: ``softsim train --data sim.zarr --data real.zarr --weight 0.3 --out arm.pt``; each ``--weight``
applies to the ``--data`` just before it (default 1).
"""

from __future__ import annotations

import argparse


class _DataAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        items = list(getattr(namespace, "data", None) or [])
        items.append([values, 1.0])
        namespace.data = items


class _WeightAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        items = getattr(namespace, "data", None) or []
        if not items:
            parser.error("--weight must follow the --data it applies to")
        items[-1][1] = values


def _epochs(text: str) -> int | tuple[int, ...]:
    values = _ints(text)
    return values[0] if len(values) == 1 else values


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def add_cli(sub) -> None:
    """Register ``softsim train --data STORE [--weight W] ... --out CKPT``."""
    p = sub.add_parser(
        "train",
        help="train a Neural ODE on dataset stores",
        description="Fit (or fine-tune) a Neural ODE on one or more dataset stores; each --weight applies to the "
        "--data just before it (default 1).",
    )
    p.add_argument("--data", action=_DataAction, required=True, metavar="STORE", help="dataset store (repeatable)")
    p.add_argument(
        "--weight",
        action=_WeightAction,
        type=float,
        metavar="W",
        help="share of the training draws for the preceding --data (default 1)",
    )
    p.add_argument("--out", required=True, help="checkpoint file to write")
    p.add_argument(
        "--epochs",
        type=_epochs,
        default=100,
        help="maximum epochs per curriculum stage: one for all, or one per stage, comma-separated (default 100)",
    )
    p.add_argument("--horizons", type=_ints, default=(1, 5, 20), help="curriculum horizons (default 1,5,20)")
    p.add_argument("--hidden", type=_ints, default=(128, 128, 128), help="MLP widths (default 128,128,128)")
    p.add_argument(
        "--device",
        default=None,
        help="cpu, cuda or cuda:N (default: $SOFTSIM_DEVICE, else cuda:0 if present, else cpu)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of split, weights and batches (default 0)")
    p.add_argument("--alpha", type=float, default=0.05, help="conformal miscoverage level (default 0.05)")
    p.add_argument(
        "--init", default=None, metavar="CKPT", help="fine-tune this checkpoint instead of training from scratch"
    )
    p.set_defaults(func=_run)


def _run(args) -> int:
    from control.training import fine_tune, train

    sources = [(path, weight) for path, weight in args.data]
    common = dict(
        out=args.out,
        epochs=args.epochs,
        horizons=args.horizons,
        seed=args.seed,
        alpha=args.alpha,
        device=args.device,
        log=print,
    )
    if args.init is not None:
        result = fine_tune(args.init, sources, **common)
    else:
        result = train(sources, hidden=args.hidden, **common)
    print(
        f"wrote {result.checkpoint}: validation loss (normalised MSE) {result.initial_val_loss:.4g} -> "
        f"{result.best_val_loss:.4g}"
    )
    return 0
