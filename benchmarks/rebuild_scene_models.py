"""Rebuild the scene models that ship in ``scenes/models/`` from scratch and compare them with the shipped ones.

For each scene (``arm-square``, ``arm-obstacle``; ``--scene`` picks one): builds its Neural ODE with the
scene's recipe (``scenes.arm_square.MODEL_RECIPE``, ``scenes.arm_obstacle.MODEL_RECIPE``: simulated data,
then training) in an empty cache, times the build,
and prints one JSON line with the build's CPU and wall time, the held-out tip RMSE of the rebuilt and the
shipped model on the same fresh episodes, whether their weights are equal bit for bit and the largest
weight difference, and whether the shipped recipe is the current one. ``--write`` replaces the shipped
model and its provenance with the rebuilt one::

    python benchmarks/rebuild_scene_models.py [--scene arm-square] [--cache-dir DIR] [--device cpu] [--write]

The arm-square build takes 6 to 7 minutes on a 2-core CPU (one torch thread, as ``softsim run`` trains);
arm-obstacle's (the arm-markers entry: tip and two markers) about as long.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

COMMAND = "python benchmarks/rebuild_scene_models.py --write"


def _recipes() -> dict:
    from scenes.arm_obstacle import MODEL_RECIPE as OBSTACLE
    from scenes.arm_square import MODEL_RECIPE as SQUARE

    return {"arm-square": SQUARE, "arm-obstacle": OBSTACLE}


def rebuild(scene: str, cache_dir: Path, *, device: str | None, write: bool) -> dict:
    """Build ``scene``'s model in ``cache_dir``, compare it with the shipped one; return the JSON line."""
    import torch

    from control.node import NeuralODE
    from scenes import shipped
    from scenes.arm_model import (
        ArmModelRecipe,
        build_arm_model,
        checkpoint_path,
        fresh_tip_rmse,
        portable_description,
        ship_record,
    )
    from softsim.device import resolve_device

    device = resolve_device(device)
    MODEL_RECIPE = _recipes()[scene]
    recipe = ArmModelRecipe(**MODEL_RECIPE)
    cached = checkpoint_path(cache_dir / "arm", recipe).exists()
    cpu, wall = time.process_time(), time.perf_counter()
    built = build_arm_model(cache_dir / "arm", device=device, progress=True, **MODEL_RECIPE)
    line = {
        "scene": scene,
        "device": device,
        "cached": cached,  # found in --cache-dir: the build times below are then the look-up's
        "build_cpu_s": time.process_time() - cpu,
        "build_wall_s": time.perf_counter() - wall,
        "rebuilt": str(built),
        "rebuilt_fresh_tip_rmse_m": {str(t): v for t, v in fresh_tip_rmse(built, device=device).items()},
    }
    try:
        ours = shipped.verify(scene)
    except FileNotFoundError:
        ours = None
    if ours is not None:
        record = shipped.provenance(scene)
        a, b = (NeuralODE.load(p, robot=recipe.robot) for p in (ours, built))
        pairs = list(zip(a.state_dict().values(), b.state_dict().values(), strict=True))
        diffs = [float((x - y).abs().max()) for x, y in pairs]
        line |= {
            "shipped_fresh_tip_rmse_m": {str(t): v for t, v in fresh_tip_rmse(a, device=device).items()},
            "shipped_recipe_is_current": portable_description(record["recipe"])
            == portable_description(json.loads(json.dumps(recipe.description()))),
            "weights_equal": all(torch.equal(x, y) for x, y in pairs),
            "max_weight_difference": max(diffs),
            "shipped_built_with": record["built_with"],
        }
    if write:
        record = ship_record(built, recipe, scene=scene, command=f"{COMMAND} --scene {scene}", device=device)
        line["wrote"] = str(shipped.write(scene, built, record))
    return line


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--scene",
        choices=("arm-square", "arm-obstacle"),
        action="append",
        default=None,
        help="the scene whose model to rebuild (repeatable; default: every scene)",
    )
    parser.add_argument("--cache-dir", default=None, help="where to build (default: a new temporary directory)")
    parser.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default as softsim run)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1, as softsim run)")
    parser.add_argument("--write", action="store_true", help="replace the shipped model with the rebuilt one")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    for scene in args.scene or list(_recipes()):
        if args.cache_dir is None:
            with tempfile.TemporaryDirectory(prefix="softsim-rebuild-") as tmp:
                print(json.dumps(rebuild(scene, Path(tmp), device=args.device, write=args.write)))
        else:
            print(json.dumps(rebuild(scene, Path(args.cache_dir), device=args.device, write=args.write)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
