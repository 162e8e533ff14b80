"""Scene ``arm-square``: the arm's tip tracks an 80 mm square inside a 10 mm safety tube (the paper's top view).

The arm hangs from its base; its tip's horizontal position (x, y) follows a square of side 80 mm centred
under the base, counter-clockwise, one lap per 20 s, two laps. The tip starts at rest under the base, so
the reference first runs from the centre to the middle of the square's right edge at the lap's speed
(the lead-in, 2.5 s), then around the square. The safety tube is the set of points within 10 mm of the
path; the tube safety function (TSF) is the distance to the tube's boundary, ``TSF = 10 mm - dist(tip,
path)``: safe within 0..10 mm, a violation is TSF < 0.

Each trial draws its own arm (Young's modulus, damping and tendon slack within +-10 % of nominal, seeded
per trial) and sees the tip through a camera with 1 mm noise, so the learned model is never exact. Three
controllers run the same trials, each on its own batch of plants (one world per trial, same draws, same
camera noise): the generic controller (SBMPC on the arm's Neural ODE, the adaptive CBF on the tube, the
reciprocal mapping), the same without the CBF, and a PID with feed-forward on the tip position.

The trials run on the arm scenes' shared pieces (:mod:`scenes.arm_trials`: batched plants, observer,
shared rollout; :mod:`scenes.trials`: the period loop and the process lanes) and write the report every
scene writes (:mod:`scenes.report`); this module holds the task, its metrics and its figures.
docs/scenes.md describes the scene, the pieces between plant and controller, and the measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from control.safety import SafeSet, Tube
from scenes import arm_run, arm_trials, report
from scenes.arm_settings import CBF_FORMS, ControllerConfig, TrialConfig, draw_trial_parameters
from scenes.arm_trials import ACTION_DIM, STATE_DIM, tendon_directions, tip_eps
from scenes.report import Column
from scenes.shipped import default_cache_dir
from scenes.trials import RayConfig
from softsim.arm import datagen as arm_datagen
from softsim.params import check_positive, check_scalar

__all__ = [
    "ACTION_DIM",
    "STATE_DIM",
    "CBF_FORMS",
    "CONTROLLERS",
    "PAPER",
    "PLANTS",
    "ControllerConfig",
    "PhasedTube",
    "SquareTask",
    "TrialConfig",
    "default_cache_dir",
    "draw_trial_parameters",
    "format_table",
    "plot_trajectories",
    "plot_tsf",
    "run_arm_square",
    "simulate",
    "simulate_lanes",
    "summarize",
    "tendon_directions",
    "tip_eps",
    "tube_outlines",
]

PLANTS = arm_run.PLANTS
"""Plants the scene runs on (:data:`scenes.arm_trials.PLANTS`: the Warp arm, or the arm behind its emulated
controller and the bridge)."""

CONTROLLERS = ("sbmpc-cbf", "no-cbf", "pid")
"""The controllers compared, in table order: ours, ours without the CBF, PID (scenes.arm_trials.CONTROLLERS)."""

MODEL_RECIPE = {"episodes": 400, "epochs": (10, 6, 2), "horizons": (1, 5, 20)}
"""The scene's model: :func:`scenes.arm_model.build_arm_model` with 400 episodes and the curriculum
1, 5, 20 (the controller looks 6 periods ahead). It trains in 140-165 s of CPU instead of the
default recipe's 8 minutes (docs/scenes.md, "First run"), so that the first run fits 10 minutes on two cores."""

PAPER = {"tsf_min_mm": 0.70, "violations": 0, "trials": 10}
"""The paper's figures for its controller on this task: TSF min 0.70 mm, no violation in 10 trials."""


# ------------------------------------------------------------------------------------------------ task
@dataclass(frozen=True, kw_only=True)
class SquareTask:
    """The path, its timing and the safety tube."""

    side: float = 0.080
    """Side of the square [m]. [paper, issue 4]"""
    lap_time: float = 20.0
    """Time of one lap [s] (16 mm/s along the path). [paper, issue 4]"""
    laps: int = 2
    """Laps per trial. [issue 4]"""
    tube_radius: float = 0.010
    """Radius of the safety tube around the path [m]. [paper, issue 4]"""
    control_dt: float = arm_datagen.CONTROL_DT
    """Control period [s]; the arm model's period (softsim.arm.datagen.CONTROL_DT)."""

    def __post_init__(self):
        check_positive("side", self.side, "m")
        check_positive("lap_time", self.lap_time, "s")
        check_scalar("tube_radius", self.tube_radius, "m", low=0.0, high=0.5 * self.side, low_open=True)
        check_positive("control_dt", self.control_dt, "s")
        if isinstance(self.laps, bool) or not isinstance(self.laps, int) or self.laps < 1:
            raise ValueError(f"laps = {self.laps!r} must be an integer >= 1")

    @property
    def speed(self) -> float:
        """Reference speed along the path [m/s]."""
        return 4.0 * self.side / self.lap_time

    @property
    def lead_in_time(self) -> float:
        """Duration of the lead-in from the centre to the start point, at the lap's speed [s] (lap_time / 8)."""
        return 0.5 * self.side / self.speed

    @property
    def duration(self) -> float:
        """Lead-in plus all laps [s]."""
        return self.lead_in_time + self.laps * self.lap_time

    @property
    def lead_in_steps(self) -> int:
        """Control periods of the lead-in: step ``k`` (time ``k dt``) is in the lead-in iff ``k < lead_in_steps``."""
        return math.ceil(self.lead_in_time / self.control_dt - 1e-9)

    def step_count(self, seconds: float | None = None) -> int:
        """Control periods of a trial of ``seconds`` (default: the whole task)."""
        seconds = self.duration if seconds is None else check_positive("seconds", seconds, "s")
        return max(1, round(seconds / self.control_dt))

    def square(self) -> np.ndarray:
        """Vertices (6, 2) [m] of one lap, closed: start at the right edge's middle, counter-clockwise."""
        a = 0.5 * self.side
        return np.array([[a, 0.0], [a, a], [-a, a], [-a, -a], [a, -a], [a, 0.0]])

    def lead_in(self) -> np.ndarray:
        """Vertices (2, 2) [m] of the lead-in: the centre, then the start point."""
        return np.array([[0.0, 0.0], [0.5 * self.side, 0.0]])

    def safe_set(self) -> PhasedTube:
        """The tube as a safe set on the state (:class:`PhasedTube`; its ``h`` of the tip is the TSF [m])."""
        return PhasedTube(self)

    def reference(self, t) -> np.ndarray:
        """Reference tip position (x, y) [m] at times ``t`` [s], shape ``(*t.shape, 2)``.

        Lead-in for ``t < lead_in_time``, then ``laps`` laps at constant speed, then the start point held.
        """
        t = np.asarray(t, dtype=np.float64)
        out = np.empty((*t.shape, 2))
        lead = t < self.lead_in_time
        frac = np.clip(t / self.lead_in_time, 0.0, 1.0)
        out[..., 0] = np.where(lead, frac * 0.5 * self.side, 0.0)
        out[..., 1] = 0.0
        verts = self.square()
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(verts, axis=0), axis=1))])
        tau = np.clip(t - self.lead_in_time, 0.0, self.laps * self.lap_time)
        s = np.where(tau >= self.laps * self.lap_time, 0.0, np.mod(tau, self.lap_time)) * self.speed
        lap = np.stack([np.interp(s, arc, verts[:, 0]), np.interp(s, arc, verts[:, 1])], axis=-1)
        return np.where(lead[..., None], out, lap)


class PhasedTube(SafeSet):
    """The task's safety tube as a safe set on the tip (x, y): ``h = r - dist(p, path of the phase)``.

    During the lead-in (control period ``step < lead_in_steps``) the path is the lead-in segment, after it
    the square; ``h`` is then the TSF of docs/scenes.md in metres. 1-Lipschitz in (x, y), like
    :class:`control.safety.Tube`, of which it is two instances switched by the step index.

    Args:
        task: the square task.
        indices: the state components holding the tip's x and y.
    """

    def __init__(self, task: SquareTask, *, indices=(0, 1)):
        super().__init__()
        self.task = task
        self.lead_tube = Tube(task.lead_in(), task.tube_radius, indices=indices)
        self.square_tube = Tube(task.square(), task.tube_radius, indices=indices)
        self.indices = self.square_tube.indices
        self.min_dim = self.square_tube.min_dim
        self.lead_in_steps = task.lead_in_steps

    def _phase(self, x, step):
        """The tube in force for every vector (a :class:`Tube`), or ``None`` and the lead-in mask if the
        vectors span both phases."""
        if step is None:
            raise ValueError("PhasedTube needs step (the control-period index of each state)")
        if isinstance(step, int | np.integer):
            return (self.lead_tube if step < self.lead_in_steps else self.square_tube), None
        s = torch.as_tensor(step, device=x.device)
        first, last = (int(v) for v in torch.aminmax(s))  # one reduction: the filter calls this 4 times a period
        if first >= self.lead_in_steps:
            return self.square_tube, None
        if last < self.lead_in_steps:
            return self.lead_tube, None
        return None, s < self.lead_in_steps

    def h(self, x, *, step=None):
        tube, lead = self._phase(x, step)
        if tube is not None:
            return tube.h(x)
        return torch.where(lead, self.lead_tube.h(x), self.square_tube.h(x))

    def h_and_grad(self, x, *, step=None):
        tube, lead = self._phase(x, step)
        if tube is not None:
            return tube.h_and_grad(x)
        (h_lead, g_lead), (h_square, g_square) = self.lead_tube.h_and_grad(x), self.square_tube.h_and_grad(x)
        return torch.where(lead, h_lead, h_square), torch.where(lead[..., None], g_lead, g_square)

    def tsf(self, xy, steps) -> np.ndarray:
        """TSF [m] of tip positions ``xy`` (..., 2) at control periods ``steps`` (broadcastable)."""
        x = torch.as_tensor(np.asarray(xy, dtype=np.float64))
        return self.h(x, step=torch.as_tensor(np.asarray(steps))).numpy()


# ------------------------------------------------------------------------------------------------ runs
def simulate(model, *, trials: int, task: SquareTask | None = None, recorder=None, **kwargs) -> dict:
    """Run ``trials`` trials of the controllers on the square task; return the raw per-period records.

    :func:`scenes.arm_trials.simulate` on ``task`` (default: the paper's), with the same keyword arguments
    (``seed``, ``trial_config``, ``settings``, ``arm``, ``controllers``, ``seconds``, ``device``,
    ``keep_frames``, ``progress``) and records; ``recorder``: an optional :class:`softsim.viz.ArmRecorder`
    that trial 0 is logged to (:func:`record_result`).
    """
    task = task or SquareTask()
    kwargs.setdefault("controllers", CONTROLLERS)
    keep = recorder is not None or kwargs.pop("keep_frames", False)
    result = arm_trials.simulate(model, task, trials=trials, keep_frames=keep, name="arm-square", **kwargs)
    if recorder is not None:
        record_result(recorder, result, task)
    return result


def simulate_lanes(model_path, *, processes: int, progress: bool = False, keep_frames: bool = False, **kwargs) -> dict:
    """:func:`simulate` with the controllers split over ``processes`` processes
    (:func:`scenes.arm_trials.simulate_lanes`; the same records for any count)."""
    task = kwargs.pop("task", None) or SquareTask()
    return arm_trials.simulate_lanes(
        model_path,
        task,
        processes=processes,
        controllers=tuple(kwargs.pop("controllers", CONTROLLERS)),
        progress=progress,
        keep_frames=keep_frames,
        name="arm-square",
        **kwargs,
    )


def record_result(recorder, result: dict, task: SquareTask) -> None:
    """Log a result of :func:`simulate` (with ``"frames"``) to ``recorder``: the tube and the reference,
    the first controller's trial-0 rod per period, and trial 0's TSF of every controller [mm]."""
    groups = list(result["groups"].values())
    _log_static(recorder, task, float(groups[0]["tip"][0, 0, 2]))
    tsf = np.stack([1e3 * g["tsf"][0] for g in groups], axis=1)
    report.log_frames(recorder, result["frames"], task.control_dt, {"tsf": tsf})


# --------------------------------------------------------------------------------------------- metrics
def summarize(result: dict, task: SquareTask) -> dict:
    """Per-trial and overall metrics of each controller from :func:`simulate`'s records.

    Per trial: ``tsf_min_mm`` (smallest TSF of the true tip over the trial), ``tracking_rmse_mm`` (RMS of
    the true tip's (x, y) distance from the time-indexed reference over every period after the start),
    ``violations`` (periods with TSF < 0), ``interventions`` and ``fallbacks`` (periods in which the CBF
    replaced the optimum, or found no admissible candidate), ``degraded`` (periods the CBF's monitor
    flagged: a sustained fallback or errors beyond the calibrated bound), ``step_ms`` and ``step_ms_p90`` (median and
    90th percentile of the controller's time per period and trial; the shared rollout is split evenly).
    Overall: the minimum TSF, the RMSE pooled over trials, the sums of the counts, the number of trials
    with a violation, and the timing percentiles over all periods.
    """
    ref = result["reference"][None]
    out = {}
    for name, g in result["groups"].items():
        tsf = g["tsf"] * 1e3
        err2 = ((g["tip"][:, 1:, :2] - ref[:, 1:]) ** 2).sum(-1) * 1e6
        step_ms = g["step_s"] * 1e3
        trials = []
        for w in range(tsf.shape[0]):
            trials.append(
                {
                    "trial": w,
                    "tsf_min_mm": float(tsf[w].min()),
                    "tsf_min_time_s": float(np.argmin(tsf[w]) * task.control_dt),
                    "tracking_rmse_mm": float(np.sqrt(err2[w].mean())),
                    "violations": int((tsf[w] < 0).sum()),
                    "interventions": int(g["intervened"][w].sum()),
                    "fallbacks": int(g["fallback"][w].sum()),
                    "degraded": int(g["degraded"][w].sum()),
                    "step_ms": float(np.median(step_ms[w])),
                    "step_ms_p90": float(np.percentile(step_ms[w], 90)),
                    "parameters": result["parameters"][w],
                }
            )
        out[name] = {
            "overall": {
                "trials": len(trials),
                "tsf_min_mm": float(tsf.min()),
                "tracking_rmse_mm": float(np.sqrt(err2.mean())),
                "violations": int((tsf < 0).sum()),
                "violating_trials": int(((tsf < 0).any(axis=1)).sum()),
                "interventions": int(g["intervened"].sum()),
                "fallbacks": int(g["fallback"].sum()),
                "degraded": int(g["degraded"].sum()),
                "step_ms": float(np.median(step_ms)),
                "step_ms_p90": float(np.percentile(step_ms, 90)),
            },
            "trials": trials,
        }
    return out


TABLE = [
    Column("TSF min [mm]", "tsf_min_mm"),
    Column(" RMSE [mm]", "tracking_rmse_mm"),
    Column("violations", "violations", "d"),
    Column("viol. trials", "violating_trials/trials", "d"),
    Column("interventions", "interventions", "d"),
    Column("fallbacks", "fallbacks", "d"),
    Column("step [ms]", "step_ms"),
]
"""The columns of the scene's table."""


def format_table(metrics: dict) -> str:
    """The overall metrics as a fixed-width table, one row per controller."""
    return report.format_table(metrics, TABLE)


# ------------------------------------------------------------------------------------------------ plots
def tube_outlines(task: SquareTask, *, resolution: float = 2.5e-4) -> dict[str, list[np.ndarray]]:
    """Boundaries of the safety tube as polylines (N, 2) [m]: the level set TSF = 0 of each phase.

    Returns ``{"square": [...], "lead_in": [...]}`` (the square's tube has an outer and an inner boundary).
    """
    import contourpy

    tube = PhasedTube(task)
    half = 0.5 * task.side + 2.0 * task.tube_radius
    grid = np.arange(-half, half + resolution, resolution)
    X, Y = np.meshgrid(grid, grid)
    xy = np.stack([X, Y], axis=-1)
    out = {}
    for name, step in (("lead_in", 0), ("square", task.lead_in_steps)):
        h = tube.tsf(xy, step)
        out[name] = [np.asarray(line) for line in contourpy.contour_generator(X, Y, h).lines(0.0)]
    return out


def plot_tsf(metrics: dict, result: dict, task: SquareTask, path) -> None:
    """Box plot of the TSF over every period of every trial, per controller, with each trial's minimum.

    The TSF is ``task.tube_radius - dist(tip, path)``, as the y label says; the legend lies below the axes,
    clear of the lines at 0 and at the paper's TSF min.
    """
    names = list(result["groups"])
    paper = PAPER["tsf_min_mm"]
    report.boxplot(
        path,
        {n: result["groups"][n]["tsf"] * 1e3 for n in names},
        ylabel=f"TSF [mm] ({1e3 * task.tube_radius:g} mm - distance from the path)",
        title=f"arm-square: TSF over {len(metrics[names[0]]['trials'])} trials (whiskers: min, max)",
        minima={n: [t["tsf_min_mm"] for t in metrics[n]["trials"]] for n in names},
        lines=[
            (0.0, None, {"color": "k", "lw": 0.8}),
            (paper, f"paper's TSF min ({paper:.2f} mm)", {"color": "tab:green", "lw": 0.8, "ls": "--"}),
        ],
    )


def plot_trajectories(result: dict, task: SquareTask, path, *, title: str | None = None) -> None:
    """Top view per controller: the tube, the reference and every trial's true tip trace."""
    outlines = tube_outlines(task)

    def draw_tube(ax):
        for line in outlines["square"]:
            ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, color="tab:green", lw=0.8)
        for line in outlines["lead_in"]:
            ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, color="tab:green", lw=0.5, ls=":")

    report.top_view(
        path,
        {name: g["tip"] for name, g in result["groups"].items()},
        reference=result["reference"],
        lim=0.5e3 * task.side + 3e3 * task.tube_radius,
        title=title or "arm-square, top view: tube (green), reference (dashed), tip of every trial",
        draw_task=draw_tube,
    )


def _log_static(recorder, task: SquareTask, z: float) -> None:
    import rerun as rr

    def lift(line):
        return np.column_stack([line, np.full(len(line), z)]).astype(np.float32)

    path = np.concatenate([task.lead_in(), task.square()[1:]])
    recorder.log_static("world/task/reference", rr.LineStrips3D([lift(path)], radii=0.0008, colors=[[40, 40, 40]]))
    outlines = tube_outlines(task)
    recorder.log_static(
        "world/task/tube",
        rr.LineStrips3D([lift(line) for line in outlines["square"]], radii=0.0006, colors=[[60, 170, 60]]),
    )
    recorder.log_static(
        "world/task/lead_in_tube",
        rr.LineStrips3D([lift(line) for line in outlines["lead_in"]], radii=0.0004, colors=[[150, 200, 150]]),
    )


# ------------------------------------------------------------------------------------------------- run
def run_arm_square(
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
    task: SquareTask | None = None,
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

    Args:
        trials: number of trials, >= 1 (the paper's comparison uses 10).
        out: output directory (created): ``metrics.json``, ``tsf_boxplot.png``, ``trajectories.png`` and
            ``arm-square.rrd`` (trial 0, rod, reference, tube, tip trace, TSF of each controller).
        device: Warp device (see :func:`softsim.device.resolve_device`).
        plant: one of :data:`PLANTS`.
        seed: seeds the trials' parameters, the camera noise and the samplers.
        cache_dir: where :func:`scenes.arm_model.build_arm_model` keeps a model it builds (default
            :func:`default_cache_dir`).
        model: a checkpoint to use (``softsim train`` writes one); ``None``: the model shipped with the
            package (:mod:`scenes.shipped`), or one built with the recipe if ``rebuild_model``.
        rebuild_model: build the model from simulated data and training instead of loading the shipped
            one (6 to 7 minutes on a 2-core CPU the first time, then found in the cache).
        model_recipe: keyword arguments of :func:`scenes.arm_model.build_arm_model` (episodes, seconds,
            epochs, horizons, hidden, seed) for ``rebuild_model``; ``None`` is :data:`MODEL_RECIPE`.
        seconds: trial length [s] (default: the whole task, 42.5 s).
        task, trial_config, settings: scene configuration (defaults: the paper's task, docs/scenes.md).
        controllers: a subset of :data:`CONTROLLERS`.
        record: write the rerun recording (needs rerun-sdk).
        processes: processes the controllers are spread over (:func:`simulate_lanes`; the records are
            the same for any count); ``None``: 2 on a CPU device with at least 2 cores, else 1.
        ray: run every controller's trials in parts as tasks on a Ray cluster
            (:class:`scenes.trials.RayConfig`; the same records and metrics as a local run of the same seed,
            except the step times); None: on this machine.
        progress: progress bars and the model build's log.
        log: called with each line of the report (the table); ``None`` is silent.

    Returns:
        The content of ``metrics.json``.

    Raises:
        ValueError: on a bad argument (trials < 1, an unknown plant or controller, a negative seed), an
            output that cannot be written or a missing model (all checked before any work), or a model
            that does not fit the arm.
    """
    task = task or SquareTask()
    trial_config = trial_config or TrialConfig()
    settings = settings or ControllerConfig()
    plan = arm_run.start(
        "arm-square",
        recipe=MODEL_RECIPE,
        what="the arm-square model",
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
    result = simulate_lanes(  # loads the model first, refusing a misfit checkpoint
        model_path,
        processes=plan.processes,
        keep_frames=record,
        ray=ray,
        progress=progress,
        trials=trials,
        seed=seed,
        task=task,
        trial_config=trial_config,
        settings=settings,
        controllers=controllers,
        seconds=seconds,
        device=device,
        plant=plant,
    )
    if record:
        from softsim.viz import ArmRecorder

        recorder = ArmRecorder(
            out / "arm-square.rrd", app_id="softsim_arm_square", series={"tsf": [f"{c} [mm]" for c in controllers]}
        )
        try:
            record_result(recorder, result, task)
        finally:
            recorder.close()
    metrics = summarize(result, task)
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
    plot_tsf(metrics, result, task, out / "tsf_boxplot.png")
    plot_trajectories(result, task, out / "trajectories.png")
    say(f"wrote {out / 'metrics.json'}, tsf_boxplot.png, trajectories.png" + (", arm-square.rrd" if record else ""))
    say(f"wall time {written['wall_s']:.1f} s (model {model_s:.1f} s)")
    say(f"arm-square: {trials} trial(s) of {written['seconds']:.1f} s, seed {seed}, plant {plant}")
    say(format_table(metrics))
    say(f"paper (its controller, {PAPER['trials']} trials): TSF min {PAPER['tsf_min_mm']:.2f} mm, 0 violations")
    return written
