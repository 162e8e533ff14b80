"""Sim plus real on the arm: a model pretrained on domain-randomised simulation and fine-tuned on 20
episodes of a deliberately different "real" arm predicts that arm better than the sim-only model.

The real arm is a simulated stand-in: Young's modulus 20 % above the default (the edge of the simulated
range), 2 mm of slack on every tendon (twice the simulated range's top: a worn arm, models.md 1.6) and
a camera with 1 mm of noise per axis (the simulated camera is perfect). The recipe is the one of
scenes.arm_model at a small size: short episodes, a 64 x 64 network, a few epochs.

Margin. The assertion asks the fine-tuned model for at least 15 % less open-loop tip-position error than
the sim-only model at every report horizon (0.1, 0.2, 0.4 s) on 10 held-out real episodes. Over seeds 0-3
of this very setup (seed = sim, training and real-data seed offset; softsim 0.1.1) the ratios were
0.62-0.69 at 0.1 s, 0.68-0.83 at 0.2 s and 0.69-0.83 at 0.4 s (sim-only 8.4-11.4 mm, fine-tuned
5.8-7.8 mm); seed 0 is the closest to the margin (0.834 and 0.829 at 0.2 and 0.4 s). The gain has
two robust causes that no seed removes: the sim-only model has never seen the 2 mm dead band nor camera
noise in its inputs, and the fine-tuned one has.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch

from control.node import NeuralODE
from scenes.arm_model import build_arm_model, evaluate_tip, fine_tune_arm_model
from softsim.arm import datagen as arm_datagen
from softsim.arm.config import CameraConfig
from softsim.datagen import generate

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SEED = 0
SECONDS = 5.0
HORIZONS = (1, 5, 20)
TIMES = (0.1, 0.2, 0.4)
MARGIN = 0.85
"""Largest accepted ratio fine-tuned / sim-only error (measured 0.62-0.83 over four seeds, see above)."""

REAL_ARM = dataclasses.replace(
    arm_datagen.CONFIG,
    youngs_modulus=1.2 * arm_datagen.CONFIG.youngs_modulus,
    tendon_slack=(2.0e-3,) * 4,
)
REAL_CAMERA = CameraConfig(noise_std=1.0e-3)


def test_fine_tuning_on_real_episodes_beats_the_sim_only_model(tmp_path):
    sim_only = build_arm_model(
        tmp_path / "cache",
        device="cpu",
        progress=False,
        episodes=60,
        seconds=SECONDS,
        epochs=(10, 6, 4),
        horizons=HORIZONS,
        hidden=(64, 64),
        seed=SEED,
    )
    real = arm_datagen.make_entry(config=REAL_ARM, camera=REAL_CAMERA, parameter_ranges={})
    for name, episodes, offset in (("real", 20, 1000), ("real_held_out", 10, 2000)):
        generate(
            real,
            episodes=episodes,
            seconds=SECONDS,
            out=tmp_path / name,
            device="cpu",
            seed=SEED + offset,
            world_count=episodes,
            progress=False,
        )
    fine_tuned = fine_tune_arm_model(
        sim_only, tmp_path / "real", out=tmp_path / "fine_tuned.pt", epochs=30, seed=SEED, device="cpu", progress=False
    )

    before = evaluate_tip(sim_only, tmp_path / "real_held_out", times=TIMES)
    after = evaluate_tip(fine_tuned, tmp_path / "real_held_out", times=TIMES)
    ratios = {t: after[t] / before[t] for t in TIMES}
    assert all(r <= MARGIN for r in ratios.values()), (
        f"fine-tuned / sim-only tip RMSE {ratios} (sim-only {before} m, fine-tuned {after} m)"
    )

    # fine-tuning keeps what the states mean and recalibrates the bounds on the real data
    a, b = (NeuralODE.load(p, robot="arm") for p in (sim_only, fine_tuned))
    for name in ("x_mean", "x_std", "u_mean", "u_std", "dxdt_mean", "dxdt_std"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), rtol=0, atol=0)
    assert b.extra["training"]["sources"] == [{"path": str(tmp_path / "real"), "weight": 1.0}]
    tip_a, tip_b = (m.extra["conformal_groups"]["tip_position"] for m in (a, b))
    assert tip_b["eps"] != tip_a["eps"]
