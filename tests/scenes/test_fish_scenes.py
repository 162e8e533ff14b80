"""The fish scenes end to end on short runs: each writes its report, figures and recording; the generic
controller tracks; the amplitude limit holds; two seeded runs are identical; bad input is one line, exit 2."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from scenes import fish_figure8, fish_tight_turn, fish_tracking, report
from scenes.fish_settings import FishControllerConfig
from scenes.fish_trials import simulate_checkpoint


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Each scene, two trials of 6 s (the tight turn 12 s), every controller, one process."""
    out = {}
    for name, run, seconds in (
        ("fish-figure8", fish_figure8.run_fish_figure8, 6.0),
        ("fish-tracking", fish_tracking.run_fish_tracking, 6.0),
        ("fish-tight-turn", fish_tight_turn.run_fish_tight_turn, 12.0),
    ):
        path = tmp_path_factory.mktemp(name)
        lines = []
        metrics = run(trials=2, out=path, seconds=seconds, processes=1, progress=False, log=lines.append, device="cpu")
        out[name] = (path, metrics, lines)
    return out


@pytest.mark.parametrize("scene", ["fish-figure8", "fish-tracking", "fish-tight-turn"])
def test_a_short_run_writes_its_report(runs, scene):
    path, metrics, lines = runs[scene]
    written = json.loads((path / "metrics.json").read_text())
    assert written == json.loads(json.dumps(metrics))
    assert written["schema_version"] == report.METRICS_SCHEMA and written["scene"] == scene
    assert written["model"]["source"] == "shipped" and len(written["model"]["eps_mm"]) == 30
    assert (path / f"{scene}.rrd").stat().st_size > 1000
    pngs = sorted(p.name for p in path.glob("*.png"))
    assert "density.png" in pngs and "amplitude.png" in pngs
    for png in pngs:
        assert (path / png).read_bytes()[:4] == b"\x89PNG"
    table = lines[-1].splitlines()
    assert [row.split()[0] for row in table[2:]] == list(written["controllers"])


@pytest.mark.parametrize("scene", ["fish-figure8", "fish-tracking", "fish-tight-turn"])
def test_no_controller_exceeds_the_amplitude_limit(runs, scene):
    limit = math.degrees(FishControllerConfig().amplitude_limit)
    for per in runs[scene][1]["controllers"].values():
        assert per["overall"]["amplitude_max_deg"] <= limit + 1e-9


def test_the_generic_controller_follows_the_target(runs):
    """Six seconds of fish-tracking: the fish, started 0.3 m behind the target at rest, is within 0.25 m of it
    on average after the first 5 s and swims at its speed within 0.06 m/s (the whole run's bound: 0.20 m and
    0.05 m/s after 5 s, docs/scenes.md)."""
    ours = runs["fish-tracking"][1]["controllers"]["sbmpc-cbf"]["trials"]
    assert all(t["mean_distance_m"] < 0.25 for t in ours)
    assert all(t["speed_rmse_m_s"] < 0.06 for t in ours)


def test_two_seeded_runs_are_identical():
    """The same seed gives the same records (step times apart), for a sampling controller and a PID."""
    from scenes import shipped

    task = fish_figure8.Figure8Task()
    kw = {"trials": 2, "seconds": 2.0, "controllers": ("sbmpc-cbf", "pid"), "device": "cpu", "seed": 3}
    a, b = (simulate_checkpoint(shipped.verify("fish"), task, **kw) for _ in range(2))
    for name in kw["controllers"]:
        for key, value in a["groups"][name].items():
            if key != "step_s":
                assert np.array_equal(value, b["groups"][name][key], equal_nan=True), (name, key)
    assert a["parameters"] == b["parameters"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["fish-figure8", "--trials", "0"], "trials = 0"),
        (["fish-figure8", "--obstacle-radius", "1.25"], "overlaps the fish's start"),
        (["fish-tracking", "--radius", "2.4"], "inside the tank"),
        (["fish-tight-turn", "--width", "1.6"], "exceed half the width"),
        (["fish-tracking", "--plant", "hardware"], "not one of the plants"),
        (["fish-figure8", "--plant", "twin", "--camera-noise", "0.01"], "cannot honour FishTrialConfig.camera_noise"),
        (["fish-tracking", "--plant", "twin", "--spread", "0.5"], "cannot honour FishTrialConfig.spread"),
        (["fish-figure8", "--amplitude-limit", "40"], "amplitude_limit"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, message, tmp_path, capsys):
    from softsim.cli import main

    assert main(["run", *args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
