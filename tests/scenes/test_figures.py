"""arm-square's figures and report, from a synthetic result of simulate's shapes (no plant, no model).

The figures are checked on what the saved PNG shows: the region savefig writes (the figure, or its tight
bounding box with ``bbox_inches="tight"``) must hold the x labels and the legend, and the legend must
not lie on the boxplot's lines at 0 and at the paper's TSF min.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib import rcParams
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import imread
from matplotlib.transforms import Bbox

from scenes import arm_square as sq

TRIALS, STEPS = 3, 60


def synthetic_result(task: sq.SquareTask, *, seed: int = 0) -> dict:
    """A result of :func:`scenes.arm_square.simulate`'s shapes: tips near the reference, TSF from -0.4 mm
    (a violation, as no-cbf and pid have) up to the tube's radius, as in a run of the scene."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, task.duration, STEPS + 1)
    reference = task.reference(t)
    groups = {}
    for name in sq.CONTROLLERS:
        tip = np.concatenate([reference, np.full((STEPS + 1, 1), -0.25)], axis=1)
        tip = tip[None] + rng.normal(0.0, 1e-3, (TRIALS, STEPS + 1, 3))
        tsf = rng.uniform(-0.4e-3, task.tube_radius, (TRIALS, STEPS + 1))
        groups[name] = {
            "tip": tip,
            "tsf": tsf,
            "intervened": np.zeros((TRIALS, STEPS), dtype=bool),
            "fallback": np.zeros((TRIALS, STEPS), dtype=bool),
            "degraded": np.zeros((TRIALS, STEPS), dtype=bool),
            "step_s": rng.uniform(1e-3, 2e-3, (TRIALS, STEPS)),
        }
    parameters = [{"youngs_modulus": 1e7, "damping_constant": 1.0, "tendon_slack": [5e-4] * 4}] * TRIALS
    return {
        "parameters": parameters,
        "steps": STEPS,
        "reference": reference,
        "eps": [1e-3] * 6,
        "rollout_misses": 0,
        "groups": groups,
    }


def synthetic_metrics(result: dict) -> dict:
    """What plot_tsf reads of summarize's metrics: each trial's smallest TSF [mm]."""
    return {
        name: {"trials": [{"tsf_min_mm": float(1e3 * tsf.min())} for tsf in g["tsf"]]}
        for name, g in result["groups"].items()
    }


@pytest.fixture
def saved(monkeypatch):
    """Every ``(figure, savefig keywords, file)`` saved while the test runs (and saved as usual)."""
    calls = []
    original = Figure.savefig

    def spy(self, fname, **kwargs):
        calls.append((self, kwargs, fname))
        return original(self, fname, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    return calls


def render(fig):
    """Draw ``fig`` again (pyplot has closed it) and return the renderer its extents are measured with."""
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    return renderer


def saved_region(fig, kwargs, renderer) -> Bbox:
    """The part of the figure [inches] that savefig wrote with these keywords."""
    bbox = kwargs.get("bbox_inches", rcParams["savefig.bbox"])
    if bbox == "tight":
        pad = kwargs.get("pad_inches", rcParams["savefig.pad_inches"])
        return fig.get_tightbbox(renderer).padded(0.0 if pad == "layout" else pad)
    assert bbox in (None, "standard"), bbox
    return fig.bbox_inches


def inches(fig, extent) -> Bbox:
    return Bbox(extent.get_points() / fig.dpi)


def contains(outer: Bbox, inner: Bbox, tol: float = 1e-6) -> bool:
    return (
        outer.x0 - tol <= inner.x0
        and inner.x1 <= outer.x1 + tol
        and outer.y0 - tol <= inner.y0
        and inner.y1 <= outer.y1 + tol
    )


def check_png_size(fig, kwargs, region: Bbox, path) -> None:
    """The PNG has the size of the region (so the region is what the file shows), within 2 pixels."""
    dpi = kwargs.get("dpi", fig.dpi)
    height, width = imread(path).shape[:2]
    assert abs(width - region.width * dpi) <= 2 and abs(height - region.height * dpi) <= 2


@pytest.mark.parametrize("radius, label", [(0.006, "6 mm"), (0.0125, "12.5 mm"), (0.010, "10 mm")])
def test_tsf_label_gives_the_tube_radius(radius, label, saved, tmp_path):
    task = sq.SquareTask(tube_radius=radius)
    result = synthetic_result(task)
    sq.plot_tsf(synthetic_metrics(result), result, task, tmp_path / "tsf.png")
    (fig, _kwargs, _path) = saved[-1]
    ylabel = fig.axes[0].get_ylabel()
    assert ylabel == f"TSF [mm] ({label} - distance from the path)", ylabel


def test_tsf_legend_is_saved_and_clear_of_the_zero_and_paper_lines(saved, tmp_path):
    task = sq.SquareTask()
    result = synthetic_result(task)
    sq.plot_tsf(synthetic_metrics(result), result, task, tmp_path / "tsf.png")
    (fig, kwargs, path) = saved[-1]
    renderer = render(fig)
    ax = fig.axes[0]
    legends = [*fig.legends, *(a.get_legend() for a in fig.axes if a.get_legend() is not None)]
    assert len(legends) == 1
    legend = legends[0].get_window_extent(renderer)
    assert {t.get_text() for t in legends[0].get_texts()} == {"trial minimum", "paper's TSF min (0.70 mm)"}
    low, high = ax.get_ylim()
    box = ax.bbox
    for y in (0.0, sq.PAPER["tsf_min_mm"]):
        assert low < y < high  # the line is drawn inside the axes, across their width
        pixel = ax.transData.transform((1.0, y))[1]
        on_line = legend.y0 - 1 <= pixel <= legend.y1 + 1 and legend.x0 < box.x1 and legend.x1 > box.x0
        assert not on_line, (y, legend.bounds, box.bounds)
    region = saved_region(fig, kwargs, renderer)
    assert contains(region, inches(fig, legend)), (region.bounds, inches(fig, legend).bounds)
    check_png_size(fig, kwargs, region, path)


def test_trajectory_plot_keeps_every_x_label_inside_the_saved_image(saved, tmp_path):
    task = sq.SquareTask()
    sq.plot_trajectories(synthetic_result(task), task, tmp_path / "trajectories.png")
    (fig, kwargs, path) = saved[-1]
    renderer = render(fig)
    region = saved_region(fig, kwargs, renderer)
    labels = [ax.xaxis.label for ax in fig.axes]
    assert len(labels) == len(sq.CONTROLLERS) and all(label.get_text() == "x [mm]" for label in labels)
    for label in [*labels, fig.axes[0].yaxis.label]:
        extent = inches(fig, label.get_window_extent(renderer))
        assert contains(region, extent), (label.get_text(), extent.bounds, region.bounds)
    check_png_size(fig, kwargs, region, path)


def test_run_records_provenance_and_draws_both_figures(monkeypatch, tmp_path):
    """run_arm_square on a synthetic result: metrics.json names the versions and the device; the box plot
    is drawn for the run's tube."""
    from softsim.provenance import provenance

    task = sq.SquareTask(tube_radius=0.008)
    result = synthetic_result(task)
    monkeypatch.setattr(sq, "simulate_lanes", lambda *args, **kwargs: result)
    model = tmp_path / "model.pt"
    model.write_bytes(b"a checkpoint the patched simulation does not read")
    labels = []
    original = sq.plot_tsf

    def plot_tsf(metrics, result, task, path):
        labels.append(1e3 * task.tube_radius)
        return original(metrics, result, task, path)

    monkeypatch.setattr(sq, "plot_tsf", plot_tsf)
    out = tmp_path / "out"
    report = sq.run_arm_square(
        trials=TRIALS, out=out, model=model, task=task, device="cpu", record=False, processes=1, log=None
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["provenance"] == report["provenance"] == provenance("cpu")
    assert metrics["provenance"]["device"] == "cpu"
    assert labels == [pytest.approx(8.0)]
    for name in ("tsf_boxplot.png", "trajectories.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
