"""Scene arm-obstacle: the post's geometry and the safety functions in closed form, bad posts refused, and a
short run with the shipped model: ours keeps clear of the post where no-cbf and the PID hit it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from scenes import arm_obstacle as ob
from scenes import report
from scenes.arm_layout import MARKER_LAYOUT

TASK = ob.ObstacleTask()
MM = 1e-3


def test_following_the_path_would_cut_ten_millimetres_into_the_post():
    """At the top edge's middle the tip (on the path) is 34 mm from the post's axis: 34 - 20 - 24 = -10 mm."""
    nodes = np.array([[[0.0, 0.0, 0.0], [0.0, 0.02, -0.15], [0.0, 0.040, -0.3]]])
    assert TASK.node_metric(nodes)[0] == pytest.approx(-10 * MM, abs=1e-12)
    # at a corner (40, 40) mm: sqrt(40^2 + 34^2) - 44 mm
    corner = np.array([[[0.0, 0.0, 0.0], [0.04, 0.04, -0.3]]])
    assert TASK.node_metric(corner)[0] == pytest.approx(math.hypot(40, 34) * MM - 44 * MM, abs=1e-12)


def test_the_asf_is_the_nearest_node_not_the_tip():
    """A node above the tip, bent toward the post, sets the ASF."""
    nodes = np.array([[[0.0, 0.0, 0.0], [0.0, 0.030, -0.2], [0.0, 0.010, -0.3]]])
    assert TASK.node_metric(nodes)[0] == pytest.approx((74 - 30 - 44) * MM, abs=1e-12)


def test_the_hard_set_keeps_every_measured_point_clear_by_the_clearance():
    """h of the filter's set is the smallest (distance - post - rod - clearance) over the tip and markers."""
    x = torch.zeros(2, MARKER_LAYOUT.state_dim, dtype=torch.float64)
    x[0, 1] = 0.020  # tip 54 mm from the axis: 54 - 49 = 5 mm
    x[0, 11] = 0.030  # marker 1 at 44 mm: -5 mm, the smallest
    x[1, 17] = 0.074 - 0.049  # marker 2 on the boundary
    h = TASK.safe_set().h(x, step=0).numpy()
    np.testing.assert_allclose(h, [-5 * MM, 0.0], atol=1e-12)


def test_the_avoidance_window_is_where_the_reference_comes_near_the_post():
    steps = TASK.step_count()
    window = TASK.avoidance_window(steps)
    t = np.arange(steps + 1) * TASK.control_dt
    ref = TASK.reference(t)
    assert window[np.argmin(np.abs(t - (2.5 + 5.0)))]  # the top edge's middle, first lap
    assert not window[: TASK.square.lead_in_steps].any()  # the lead-in is far from it
    assert not window[np.abs(ref[:, 1]) < 0.02].any()  # nothing near the x axis
    # the window's edges: the reference 54 mm from the axis (post + rod + window)
    d = np.linalg.norm(ref - np.array(TASK.post_xy), axis=1)
    assert d[window].max() < 54 * MM <= d[~window].min() + 1e-9


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"post_xy": (0.0, 0.2)}, "does not intersect the workspace"),
        ({"post_xy": (0.0, 0.03)}, "overlaps the arm hanging at rest"),
        ({"post_xy": (0.0, math.nan)}, "post_xy"),
        ({"post_radius": 0.0}, "post_radius"),
        ({"clearance": -1e-3}, "clearance"),
    ],
)
def test_bad_posts_are_refused(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        ob.ObstacleTask(**kwargs)


def test_cli_reports_a_post_out_of_reach(tmp_path, capsys):
    from softsim.cli import main

    assert main(["run", "arm-obstacle", "--post-y", "0.3", "--out", str(tmp_path / "o")]) == 2
    assert "does not intersect the workspace" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    assert main(["run", "arm-obstacle", "--trials", "0", "--out", str(tmp_path / "o")]) == 2
    assert "trials = 0" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------- short run
@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("obstacle")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as `softsim run`
    try:
        metrics = ob.run_arm_obstacle(
            trials=2, out=out, seconds=9.0, processes=1, progress=False, log=None, device="cpu"
        )
    finally:
        torch.set_num_threads(threads)
    return out, metrics


def test_a_short_run_keeps_ours_clear_where_the_others_hit_the_post(short_run):
    """9 s: the lead-in, the first corner and the top edge's middle (7.5 s), where the post stands."""
    out, metrics = short_run
    written = json.loads((out / "metrics.json").read_text())
    assert written["schema_version"] == report.METRICS_SCHEMA and written["scene"] == "arm-obstacle"
    for name in ("top_view.png", "safety.png", "asf_boxplot.png", "arm-obstacle.rrd"):
        assert (out / name).stat().st_size > 0, name
    ours, unfiltered, pid = (metrics["controllers"][n]["overall"] for n in ob.CONTROLLERS)
    assert ours["collisions"] == 0 and ours["asf_min_mm"] > 0.0, ours
    assert unfiltered["collisions"] > 0 and pid["collisions"] > 0
    assert ours["tsf_min_mm"] < 0.0 < ours["tsf_min_outside_mm"]  # the tube gave way near the post only


def test_run_help_lists_every_scene_and_an_unknown_scene_is_one_line(capsys):
    from softsim.cli import main

    with pytest.raises(SystemExit) as done:
        main(["run", "--help"])
    assert done.value.code == 0
    listed = capsys.readouterr().out
    for scene in ("arm-square", "arm-obstacle", "arm-fatigue"):
        assert scene in listed
    with pytest.raises(SystemExit) as done:
        main(["run", "arm-circle", "--out", "x"])
    assert done.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "invalid choice: 'arm-circle'" in err[0], err


def test_the_recovery_time_counts_from_the_window_end_until_the_tip_is_back_in_the_tube():
    window = np.array([0, 1, 1, 0, 0, 0, 1, 0, 0], dtype=bool)
    tsf = np.array([5, -2, -3, -1, -0.5, 1, -4, 2, 3], dtype=float)
    assert ob._recovery_s(tsf, window, 0.02) == pytest.approx(2 * 0.02)  # ends at 3 (back at 5) and 7 (at once)
    assert ob._recovery_s(np.full(9, -1.0), window, 0.02) == math.inf
