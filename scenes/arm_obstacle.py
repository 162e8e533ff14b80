"""Scene ``arm-obstacle``: the square task of arm-square with a vertical post in the arm's way (paper Fig. 3c).

A fixed vertical cylinder (radius 20 mm) stands outside the square's top edge, so close that the arm's
surface (the rod is 48 mm thick) would cut into it by 10 mm if the tip followed the path there: the arm
must go round it. The arm-surface safety function (ASF) is the smallest distance between the arm's surface
and the post's, over every rod node (the rod's radius included): a collision is ASF < 0. The tube safety
function (TSF) is arm-square's.

The controllers see the tip and two markers along the arm (at 1/3 and 2/3 of its length, as a camera tracking
several fiducials would) through the ``arm-markers`` Neural ODE, whose conformal bound covers each point.
The post is the hard set (the CBF on every measured point, with a 5 mm clearance); the tube gives way to it:
it enters the sampling controller's cost as a slack penalty (:class:`control.soft_sets.SoftSetPenalty`), so
the TSF dips while the arm goes round the post, then recovers. docs/scenes.md ("arm-obstacle") has the
measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from control.safety import Intersection, OutsideCircles
from scenes import arm_run, arm_square, arm_trials, report
from scenes.arm_layout import MARKER_LAYOUT
from scenes.arm_settings import ControllerConfig, TrialConfig
from scenes.arm_square import PhasedTube, SquareTask
from scenes.trials import RayConfig
from softsim.arm import datagen as arm_datagen
from softsim.params import check_nonnegative, check_positive

__all__ = ["CONTROLLERS", "MODEL_RECIPE", "PAPER", "ObstacleTask", "run_arm_obstacle", "summarize"]

CONTROLLERS = ("sbmpc-cbf", "no-cbf", "pid")
"""The controllers compared: ours (the CBF on the post, the tube as a soft set), ours without the CBF, PID."""

MODEL_RECIPE = {**arm_square.MODEL_RECIPE, "robot": arm_datagen.MARKER_ROBOT}
"""The scene's model: arm-square's recipe on the ``arm-markers`` entry (tip and two markers)."""

PAPER = {"asf_min_mm": 2.71, "collisions": 0}
"""The paper's figures on hardware: ASF min 2.71 mm, no collision."""


@dataclass(frozen=True, kw_only=True)
class ObstacleTask:
    """The square task with a vertical post: geometry, the safe sets and the metrics' definitions."""

    square: SquareTask = field(default_factory=SquareTask)
    """The path, its timing and the tube (arm-square's)."""
    post_xy: tuple[float, float] = (0.0, 0.074)
    """Axis of the post (x, y) [m]: 34 mm outside the top edge's middle, where the arm's surface following
    the path would cut 10 mm into it; the tip meets it 5 s into each lap, after the lead-in. [choice]"""
    post_radius: float = 0.020
    """Radius of the post [m]. [issue 15]"""
    rod_radius: float = arm_datagen.CONFIG.radius
    """The arm's outer radius [m] (softsim.arm.config.RodArmConfig.radius, 24 mm)."""
    clearance: float = 0.005
    """The surface distance the filter keeps at the measured points [m] (the ASF goal). [choice]"""
    window: float = 0.010
    """The avoidance window: the periods in which following the reference would bring the arm's surface
    within this much of the post's [m]; the TSF outside it is reported apart. [choice]"""

    def __post_init__(self):
        if len(self.post_xy) != 2 or not all(math.isfinite(v) for v in self.post_xy):
            raise ValueError(f"post_xy = {self.post_xy!r} must be two finite coordinates [m]")
        check_positive("post_radius", self.post_radius, "m")
        check_positive("rod_radius", self.rod_radius, "m")
        check_nonnegative("clearance", self.clearance, "m")
        check_nonnegative("window", self.window, "m")
        reach = self.post_radius + self.rod_radius
        if math.hypot(*self.post_xy) <= reach:
            raise ValueError(
                f"the post at {self.post_xy} m (radius {self.post_radius} m) overlaps the arm hanging at rest"
            )
        gap = float(np.min(self._path_distance(self.square.square()))) - reach
        if gap >= 0:
            raise ValueError(
                f"the post at {self.post_xy} m (radius {self.post_radius} m) does not intersect the workspace the "
                f"task sweeps: the arm following the path keeps {1e3 * gap:.1f} mm from it"
            )

    def _path_distance(self, vertices) -> np.ndarray:
        """Distance [m] of the post's axis to each segment of a polyline (V, 2)."""
        p = np.asarray(self.post_xy)
        a, b = vertices[:-1], vertices[1:]
        ab = b - a
        t = np.clip(((p - a) * ab).sum(-1) / (ab**2).sum(-1), 0.0, 1.0)
        return np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)

    # the task interface of scenes.arm_trials.simulate
    @property
    def control_dt(self) -> float:
        return self.square.control_dt

    def step_count(self, seconds=None) -> int:
        return self.square.step_count(seconds)

    def reference(self, t) -> np.ndarray:
        return self.square.reference(t)

    def safe_set(self, layout=MARKER_LAYOUT):
        """The hard set: every measured point (tip, markers) at least ``clearance`` from the post's surface,
        the rod's radius included (``h`` in metres, 1-Lipschitz)."""
        radius = self.post_radius + self.rod_radius + self.clearance
        return Intersection(
            *(OutsideCircles([self.post_xy], radius, indices=layout.xy(p)) for p in range(layout.points))
        )

    def tube(self) -> PhasedTube:
        """The tube whose ``h`` of the tip is the TSF."""
        return PhasedTube(self.square)

    def cost_sets(self, settings, *, filtered: bool) -> list:
        """The sets a sampling controller's cost penalises, ``(set, weight, margin)``: the tube (the soft set,
        its slack at ControllerConfig.soft_weight), and for a controller with the safety filter the post too
        (the hard set, from ControllerConfig.barrier_margin inside its boundary at barrier_weight), so that
        its sampler plans the detour before the filter has to veto the way in. A controller without the
        filter (no-cbf) knows nothing of the post: the safety layer is the filter with its barrier."""
        sets = [(PhasedTube(self.square), settings.soft_weight, 0.0)]
        if filtered:
            sets.append((self.safe_set(), settings.barrier_weight, settings.barrier_margin))
        return sets

    def node_metric(self, nodes) -> np.ndarray:
        """The ASF [m] of each world: the smallest surface distance over the rod's nodes (W, N + 1, 3)."""
        d = np.linalg.norm(np.asarray(nodes)[..., :2] - np.asarray(self.post_xy), axis=-1)
        return d.min(axis=-1) - self.post_radius - self.rod_radius

    def avoidance_window(self, steps: int) -> np.ndarray:
        """Periods 0..steps in which the reference tip, as a point of the arm's surface, comes within
        ``window`` of the post (bool, (steps + 1,))."""
        ref = self.reference(np.arange(steps + 1) * self.control_dt)
        d = np.linalg.norm(ref - np.asarray(self.post_xy), axis=-1) - self.post_radius - self.rod_radius
        return d < self.window


def summarize(result: dict, task: ObstacleTask) -> dict:
    """arm-square's metrics (:func:`scenes.arm_square.summarize`) plus, per trial and overall: ``asf_min_mm``,
    ``collisions`` (periods with ASF < 0), ``colliding_trials``, and ``tsf_min_outside_mm`` (the TSF's
    minimum outside the avoidance window), ``tsf_recovery_s`` (the longest time, over the window's ends, from
    the end of the avoidance window until the tip is back in the tube, TSF >= 0; the overall value is the
    largest over trials; infinity if it never comes back)."""
    out = arm_square.summarize(result, task.square)
    window = task.avoidance_window(result["steps"])
    for name, g in result["groups"].items():
        asf, tsf = g["asf"] * 1e3, g["tsf"] * 1e3
        for w, trial in enumerate(out[name]["trials"]):
            trial["asf_min_mm"] = float(asf[w].min())
            trial["asf_min_time_s"] = float(np.argmin(asf[w]) * task.control_dt)
            trial["collisions"] = int((asf[w] < 0).sum())
            trial["tsf_min_outside_mm"] = float(tsf[w, ~window].min())
        recovery = [_recovery_s(tsf[w], window, task.control_dt) for w in range(tsf.shape[0])]
        for trial, r in zip(out[name]["trials"], recovery, strict=True):
            trial["tsf_recovery_s"] = r
        overall = out[name]["overall"]
        overall["tsf_recovery_s"] = max(recovery)
        overall["asf_min_mm"] = float(asf.min())
        overall["collisions"] = int((asf < 0).sum())
        overall["colliding_trials"] = int((asf < 0).any(axis=1).sum())
        overall["tsf_min_outside_mm"] = float(tsf[:, ~window].min())
    return out


def _recovery_s(tsf_mm: np.ndarray, window: np.ndarray, dt: float) -> float:
    """Longest time [s] from an end of the avoidance window until the TSF is >= 0 again (0: already inside)."""
    ends = np.flatnonzero(window[:-1] & ~window[1:]) + 1
    longest = 0.0
    for e in ends:
        inside = np.flatnonzero(tsf_mm[e:] >= 0.0)
        longest = max(longest, math.inf if inside.size == 0 else float(inside[0] * dt))
    return longest


TABLE = [
    report.Column("ASF min [mm]", "asf_min_mm"),
    report.Column("collisions", "collisions", "d"),
    report.Column("coll. trials", "colliding_trials/trials", "d"),
    report.Column("TSF min [mm]", "tsf_min_mm"),
    report.Column("TSF min outside [mm]", "tsf_min_outside_mm"),
    report.Column("back in tube [s]", "tsf_recovery_s"),
    report.Column(" RMSE [mm]", "tracking_rmse_mm"),
    report.Column("interventions", "interventions", "d"),
    report.Column("step [ms]", "step_ms"),
]


def format_table(metrics: dict) -> str:
    return report.format_table(metrics, TABLE)


def plot_top_view(result: dict, task: ObstacleTask, path) -> None:
    """Top view per controller: the tube, the post (its surface grown by the rod's radius, dashed: where the
    arm's centreline must not go) and every trial's tip."""
    outlines = arm_square.tube_outlines(task.square)
    theta = np.linspace(0, 2 * np.pi, 100)
    cx, cy = (1e3 * v for v in task.post_xy)

    def draw(ax):
        for line in outlines["square"]:
            ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, color="tab:green", lw=0.8)
        r = 1e3 * task.post_radius
        ax.fill(cx + r * np.cos(theta), cy + r * np.sin(theta), color="0.4")
        r = 1e3 * (task.post_radius + task.rod_radius)
        ax.plot(cx + r * np.cos(theta), cy + r * np.sin(theta), color="0.4", lw=0.8, ls="--")

    report.top_view(
        path,
        {name: g["tip"] for name, g in result["groups"].items()},
        reference=result["reference"],
        lim=1e3 * (max(abs(v) for v in task.post_xy) + task.post_radius + 0.005),
        title="arm-obstacle, top view: tube (green), post (grey; dashed: post + arm radius), tip of every trial",
        draw_task=draw,
    )


def plot_safety_over_time(result: dict, task: ObstacleTask, path) -> None:
    """ASF and TSF of every trial over time, per controller, with the avoidance window shaded."""
    plt = report._pyplot()
    names = list(result["groups"])
    t = np.arange(result["steps"] + 1) * task.control_dt
    window = task.avoidance_window(result["steps"])
    fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 5.6), squeeze=False, sharex=True)
    for col, name in enumerate(names):
        g = result["groups"][name]
        for row, (key, label) in enumerate((("asf", "ASF [mm]"), ("tsf", "TSF [mm]"))):
            ax = axes[row, col]
            ax.fill_between(t, 0, 1, where=window, transform=ax.get_xaxis_transform(), color="0.9")
            for w in range(g[key].shape[0]):
                ax.plot(t, 1e3 * g[key][w], lw=0.5, alpha=0.8)
            ax.axhline(0.0, color="k", lw=0.8)
            if col == 0:
                ax.set_ylabel(label)
        axes[0, col].set_title(name)
        axes[1, col].set_xlabel("t [s]")
    fig.suptitle("arm-obstacle: ASF and TSF of every trial (grey: the avoidance window)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def plot_boxplots(metrics: dict, result: dict, path) -> None:
    """Box plot of the ASF over every period of every trial, per controller, with each trial's minimum."""
    names = list(result["groups"])
    report.boxplot(
        path,
        {n: result["groups"][n]["asf"] * 1e3 for n in names},
        ylabel="ASF [mm] (distance between the arm's and the post's surfaces)",
        title="arm-obstacle: ASF over all periods (whiskers: min, max)",
        minima={n: [t["asf_min_mm"] for t in metrics[n]["trials"]] for n in names},
        lines=[
            (0.0, None, {"color": "k", "lw": 0.8}),
            (
                PAPER["asf_min_mm"],
                f"paper's ASF min ({PAPER['asf_min_mm']:.2f} mm)",
                {"color": "tab:green", "ls": "--"},
            ),
        ],
    )


def run_arm_obstacle(
    *,
    trials: int = 10,
    out,
    device: str | None = None,
    plant: str = "sim",
    seed: int = 0,
    cache_dir=None,
    model=None,
    rebuild_model: bool = False,
    model_recipe: dict | None = None,
    seconds: float | None = None,
    task: ObstacleTask | None = None,
    trial_config: TrialConfig | None = None,
    settings: ControllerConfig | None = None,
    controllers=CONTROLLERS,
    record: bool = True,
    processes: int | None = None,
    ray: RayConfig | None = None,
    progress: bool = True,
    log=print,
) -> dict:
    """Run the scene: ``trials`` trials of each controller; write metrics, plots and a recording to ``out``.

    Arguments as :func:`scenes.arm_square.run_arm_square`, with ``task`` an :class:`ObstacleTask` and the
    model an ``arm-markers`` Neural ODE (default: the shipped ``arm-obstacle`` model; ``rebuild_model``
    builds it with :data:`MODEL_RECIPE`). Writes ``metrics.json``, ``top_view.png``, ``safety.png`` (ASF and
    TSF over time), ``asf_boxplot.png`` and ``arm-obstacle.rrd``.

    Raises:
        ValueError: on a bad argument (trials < 1, an unknown plant or controller, a post that overlaps the
            arm at rest or does not intersect the task's workspace), an output that cannot be written or a
            missing model, all before any work.
    """
    task = task or ObstacleTask()
    trial_config = trial_config or TrialConfig()
    settings = settings or ControllerConfig()
    plan = arm_run.start(
        "arm-obstacle",
        recipe=MODEL_RECIPE,
        what="the arm-obstacle model (tip and markers)",
        shipped_name="arm-obstacle",
        model_recipe=model_recipe,
        progress=progress,
        trials=trials,
        out=out,
        plant=plant,
        seed=seed,
        controllers=controllers,
        seconds=seconds,
        processes=processes,
        ray=ray,
        device=device,
        model=model,
        rebuild_model=rebuild_model,
        cache_dir=cache_dir,
        record=record,
        log=log,
    )
    say, out, model_path, model_s = plan.say, plan.out, plan.model_path, plan.model_s
    result = arm_trials.simulate_lanes(
        model_path,
        task,
        processes=plan.processes,
        controllers=tuple(controllers),
        ray=ray,
        progress=progress,
        keep_frames=record,
        name="arm-obstacle",
        trials=trials,
        seed=seed,
        trial_config=trial_config,
        settings=settings,
        seconds=seconds,
        device=device,
        plant=plant,
        layout=MARKER_LAYOUT,
    )
    metrics = summarize(result, task)
    if record:
        from softsim.viz import ArmRecorder

        series = {"tsf": [f"{c} TSF [mm]" for c in controllers], "asf": [f"{c} ASF [mm]" for c in controllers]}
        recorder = ArmRecorder(out / "arm-obstacle.rrd", app_id="softsim_arm_obstacle", series=series)
        try:
            _record(recorder, result, task)
        finally:
            recorder.close()
    written = arm_run.write_report(
        plan,
        seconds=result["steps"] * task.control_dt,
        configs={"task": task, "trial_config": trial_config, "controller_config": settings},
        eps=result["eps"],
        paper=PAPER,
        controllers=metrics,
        rollout_misses=result["rollout_misses"],
        links=arm_run.links(result),
    )
    plot_top_view(result, task, out / "top_view.png")
    plot_safety_over_time(result, task, out / "safety.png")
    plot_boxplots(metrics, result, out / "asf_boxplot.png")
    files = "top_view.png, safety.png, asf_boxplot.png" + (", arm-obstacle.rrd" if record else "")
    say(f"wrote {out / 'metrics.json'}, {files}")
    say(f"wall time {written['wall_s']:.1f} s (model {model_s:.1f} s)")
    say(f"arm-obstacle: {trials} trial(s) of {written['seconds']:.1f} s, seed {seed}, post at {task.post_xy} m")
    say(format_table(metrics))
    say(f"paper (its controller, on hardware): ASF min {PAPER['asf_min_mm']:.2f} mm, 0 collisions")
    return written


def _record(recorder, result: dict, task: ObstacleTask) -> None:
    import rerun as rr

    groups = list(result["groups"].values())
    arm_square._log_static(recorder, task.square, float(groups[0]["tip"][0, 0, 2]))
    theta = np.linspace(0, 2 * np.pi, 64)
    z0, z1 = -arm_datagen.CONFIG.length - 0.05, 0.0
    ring = [
        [task.post_xy[0] + task.post_radius * np.cos(a), task.post_xy[1] + task.post_radius * np.sin(a)] for a in theta
    ]
    strips = [np.array([[x, y, z] for x, y in ring], dtype=np.float32) for z in (z0, z1)]
    strips += [np.array([[x, y, z0], [x, y, z1]], dtype=np.float32) for x, y in ring[::8]]
    recorder.log_static("world/task/post", rr.LineStrips3D(strips, radii=0.0008, colors=[[110, 110, 110]]))
    series = {
        "tsf": np.stack([1e3 * g["tsf"][0] for g in groups], axis=1),
        "asf": np.stack([1e3 * g["asf"][0] for g in groups], axis=1),
    }
    report.log_frames(recorder, result["frames"], task.control_dt, series)
