"""Fit the fish's uncertain parameters to recorded episodes, gradient-free (Nelder-Mead).

``softsim calibrate fish --data real.zarr --out params.json`` (the command line is :mod:`softsim.calibrate`'s;
this module's :data:`CALIBRATION` is what it runs). The loss of a parameter vector compares the fish of the
data generator (:data:`softsim.fish.datagen.DATAGEN_CONFIG`, open water) driven by the recorded gaits with
the recorded head position and heading over windows of recorded episodes.

* Windows from rest: the first ``window`` seconds of each episode whose first frame is the device's first
  (provenance ``device_time_start_s`` 0, as the arm's). Only there is the fish's whole state known: at rest,
  tail straight, servo at 0, oscillator idling (below), at the recorded pose. Later in a recording the tail's phase,
  bend and servo angle are not observed, and the forward speed is a difference of tracker positions (2 mm
  of noise over 0.1 s is 0.03 m/s on a 0.2-0.3 m/s fish), so a window started there would begin with an
  error no parameter explains. A window must also keep the recorded head :data:`WALL_MARGIN` from the lab's
  tank walls (``tank_bounds``): the simulated fish swims in open water.
* Parameters (:data:`PARAMETERS`): of the data generator's randomised ones, those the lab twin differs in and
  the model can express (bridges/twins/fish.py's table): the head's form drag, the reactive mass factor (the
  thrust's level), the servo's lag and rate limit. The others stay at the default fish's: the joint
  stiffnesses (the twin's tail is rigid), the skin friction (in surge, a few per cent of the head's form
  drag) and the crossflow drag (the twin's lateral drag has another form; fitted too, on the twin's
  recordings it ran to the bottom of its box for 4 s windows and to the top for 2 s ones, 0.3 and 5, and
  predicted the held-out episodes no better).
  Each, and the command delay, is searched within :data:`BOUNDS` by Nelder-Mead (scipy) in angles ``z``, with
  the share ``u = (1 - cos z) / 2`` of the box (log scale, linear for the delay): every ``z`` is inside the
  box, so the simplex needs no bounds.
* Lags: a lab's gaits reach the fish a command delay ``c`` after they are recorded (the radio's), and its
  observations lag the fish further (the position by the camera's latency, the heading by the telemetry's).
  Before the first gait the tail's oscillator idles (:data:`IDLE_FREQUENCY`), so the fish starts its first
  beat at the phase ``2 pi f_idle c``; the simulation does so, and its poses are then read ``c`` plus each
  sensor's lag after the recorded rows. The delay is searched with the parameters; the sensor lags are
  profiled out: for each vector, those on a grid of :data:`LAG_RESOLUTION` up to :data:`MAX_LAG` that fit
  best (they trade off against the servo's lag and the thrust, so they are not found first at the starting
  values, as the arm's camera lag is: on the lab twin's recordings the default fish's best position lag is
  the largest one tried). The simulation is sampled every :data:`TICK`, interpolated linearly in between.
* Loss: the mean over the windows' rows of the squared head-position error [m^2] plus the squared heading
  error times :data:`HEADING_LENGTH` squared. Every window is a world of one plant per evaluation.
* Held-out check: the one-second prediction error (head-position RMSE from rest) before and after, both
  observed with the fitted lags (:func:`held_out_errors`).

Measured (``softsim record fish``, 20 episodes of 10 s; ``softsim calibrate fish`` with its defaults): on
softsim's own fish behind the bridge the fit lands within 1 % of its parameters, with the delay at 0.056 s
(the emulated radio's is 0.06 s) and the pose RMSE at 0.3 mm. On the lab twin (another body, thrust and
servo) the parameters are effective values only: fits from other starts end at the same loss (within 2 %)
with the head's drag at 1.5-2.1, the servo's lag at 0.09-0.11 s and its rate limit at 3.5-7.8 rad/s, the
delay anywhere in 0-0.2 s; the 4 s pose RMSE falls from 152 to 68 mm, and the held-out 1 s head-position RMSE
from 46 to 15-16 mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softsim.calibrate import AngleBox, Calibration, episodes_clear_of_walls
from softsim.fish.config import FishConfig
from softsim.fish.datagen import DATAGEN_CONFIG
from softsim.fish.observe import ACT_SPEC

__all__ = [
    "BOUNDS",
    "CALIBRATION",
    "COMMAND_DELAY",
    "IDLE_FREQUENCY",
    "PARAMETERS",
    "SEARCHED",
    "Windows",
    "calibrate",
    "episodes_from_rest",
    "held_out_errors",
    "load_windows",
    "prediction_error",
    "simulate_poses",
    "window_loss",
]

PARAMETERS = ("head_drag_coefficient", "added_mass_coefficient", "servo_time_constant", "servo_rate_limit")
"""What the calibration fits, in this order (per-world parameters of the fish; units of
``softsim.fish.config.PARAMETER_UNITS``: 1, 1, s, rad/s)."""

COMMAND_DELAY = "command_delay"
"""The lab's gait delay [s], searched with :data:`PARAMETERS` (module docstring)."""
SEARCHED = (*PARAMETERS, COMMAND_DELAY)
"""The search's vector, in this order."""

BOUNDS = {
    "head_drag_coefficient": (0.3, 5.0),
    "added_mass_coefficient": (0.2, 2.0),
    "servo_time_constant": (0.005, 0.2),
    "servo_rate_limit": (1.5, 20.0),
    COMMAND_DELAY: (0.0, 0.2),
}
"""The box searched [choice]: a decade or more around the data generator's ranges (softsim.fish.datagen), which
a real fish's effective values may well leave (the twin's servo is slower than any drawn), in log scale; the
command delay up to 0.2 s (the radio's is 0.06 s behind the bridge), in linear scale."""

IDLE_FREQUENCY = ACT_SPEC.low[1]
"""The tail oscillator's frequency before the first gait arrives [Hz]: the lowest (amplitude 0; the emulated
firmware boots so, bridges/emulators/fish.py), so its phase has advanced 2 pi f_idle c when a gait delayed by
c starts the tail."""

TICK = 0.02
"""Sampling of the simulation for the lagged observations [s] [choice: a camera frame; linear interpolation
over it errs by under 1e-3 rad on a 3 Hz head yaw]."""
LAG_RESOLUTION = 0.005
"""Grid step of the profiled sensor lags [s] [choice: a quarter of a camera frame]."""
MAX_LAG = 0.3
"""Largest sensor lag tried after the command delay [s] [choice: twice the heading's 0.14 s behind the bridge]."""
HEADING_LENGTH = 0.1
"""Weight of the heading error in the loss [m/rad]: 1 rad weighs as 0.1 m [choice: about the ratio of the
tracker's 2 mm noise to the IMU's 1 deg]."""
FTOL = 1e-4
"""Nelder-Mead stops when the simplex's losses differ by less than this share of the starting loss [choice]."""

WALL_MARGIN = DATAGEN_CONFIG.total_length - 0.5 * DATAGEN_CONFIG.head_length + 0.5 * DATAGEN_CONFIG.head_width
"""Distance from the tank's walls the recorded head centre keeps over a window [m]: the head centre to the
trailing edge of the straight fish (0.325 m) and half the body's width [calc], so no pose of the fish
touches a wall."""
LAB_TANK = FishConfig().tank_bounds
"""The tank the recorded fish swims in (x_min, x_max, y_min, y_max) [m]: softsim's default tank, the lab
twin's."""


@dataclass(frozen=True)
class Windows:
    """Recorded windows from rest: ``act`` (W, R, 3) gaits, ``pose`` (W, R + 1, 3) recorded head position [m]
    and heading [rad], the control period ``dt`` [s]; ``episodes`` are the store indices they come from."""

    act: np.ndarray
    pose: np.ndarray
    dt: float
    episodes: tuple[int, ...]


def _start_values() -> dict:
    """The search's starting values: the data generator's fish, no command delay."""
    return {**{n: float(getattr(DATAGEN_CONFIG, n)) for n in PARAMETERS}, COMMAND_DELAY: 0.0}


def episodes_from_rest(store, seconds: float, *, episodes=None, tank_bounds=LAB_TANK) -> list[int]:
    """Indices of the episodes of ``store`` (or of those in ``episodes``) that start at rest, last ``seconds``
    and keep the recorded head :data:`WALL_MARGIN` from the walls of ``tank_bounds`` (None: open water) meanwhile."""
    return episodes_clear_of_walls(store, seconds, episodes=episodes, bounds=tank_bounds, margin=WALL_MARGIN)


def load_windows(store, seconds: float, *, episodes=None, tank_bounds=LAB_TANK) -> Windows:
    """The first ``seconds`` of the episodes :func:`episodes_from_rest` selects.

    Raises:
        ValueError: the store is not the fish's, or no episode qualifies (one line saying why).
    """
    if store.robot != "fish":
        raise ValueError(f"the store holds robot {store.robot!r}; calibrate fish needs the fish's episodes")
    used = episodes_from_rest(store, seconds, episodes=episodes, tank_bounds=tank_bounds)
    if not used:
        walls = "" if tank_bounds is None else f" clear of the tank's walls {tuple(tank_bounds)}"
        raise ValueError(f"no episode of the store starts at rest and lasts {seconds:g} s{walls}")
    eps = [store.episode(i) for i in used]
    rows = round(seconds / eps[0].dt)
    if rows < 1:
        raise ValueError(f"window = {seconds:g} s is shorter than the recorded control period {eps[0].dt:g} s")
    act = np.stack([ep.act[:rows] for ep in eps]).astype(np.float64)
    pose = np.stack([ep.obs[: rows + 1, :3] for ep in eps]).astype(np.float64)
    return Windows(act, pose, float(eps[0].dt), tuple(used))


def simulate_poses(x, act: np.ndarray, dt: float, start: np.ndarray, *, command_delay: float = 0.0) -> np.ndarray:
    """Head position and heading (W, ticks + 1, 3) every ``dt / ticks`` (about :data:`TICK`) of fish with
    parameters ``x`` (:data:`PARAMETERS` order) driven from rest at the poses ``start`` (W, 3) by ``act``
    (W, R, 3), one world per window, from the moment the first gait reaches the fish: its oscillator has
    idled ``command_delay`` [s] at :data:`IDLE_FREQUENCY` before."""
    from softsim.fish.plant import FishPlant

    ticks = max(1, round(dt / TICK))
    plant = FishPlant(
        DATAGEN_CONFIG,
        world_count=act.shape[0],
        device="cpu",
        control_dt=dt / ticks,
        **{n: float(v) for n, v in zip(PARAMETERS, x, strict=True)},
    )
    poses = [plant.reset(pose=start)[:, :3]]
    phase = (2.0 * math.pi * IDLE_FREQUENCY * command_delay) % (2.0 * math.pi)
    plant.state.oscillator_phase.fill_(phase)  # at rest: amplitude and bias 0 hold the servo at 0
    for k in range(act.shape[1]):
        for _ in range(ticks):
            poses.append(plant.step(act[:, k])[:, :3])
    return np.stack(poses, axis=1)


def _lagged(poses: np.ndarray, rows: int, ticks: int, lags: np.ndarray) -> np.ndarray:
    """``poses`` (W, T, 3) at the rows' times less each lag [in ticks]: (L, W, rows, 3), linear between ticks,
    the start pose before the start."""
    at = np.clip(ticks * np.arange(rows)[None, :] - lags[:, None], 0.0, None)  # (L, rows) in ticks
    low = np.minimum(np.floor(at).astype(int), poses.shape[1] - 1)
    high = np.minimum(low + 1, poses.shape[1] - 1)
    w = (at - low)[None, :, :, None]
    return np.moveaxis((1 - w) * poses[:, low] + w * poses[:, high], 1, 0)


def _errors(poses: np.ndarray, windows: Windows, command_delay: float) -> tuple[np.ndarray, ...]:
    """Mean squared position [m^2] and heading [rad^2] errors of rows 1..R for every sensor lag of the grid
    after ``command_delay``: ``(lags [s], position (L,), heading (L,))``."""
    rows = windows.pose.shape[1]
    ticks = (poses.shape[1] - 1) // (rows - 1)
    lags = command_delay + np.arange(0.0, MAX_LAG + 1e-9, LAG_RESOLUTION)
    sim = _lagged(poses, rows, ticks, lags * ticks / windows.dt)[:, :, 1:]
    d = sim - windows.pose[None, :, 1:]
    return lags, np.mean(np.sum(d[..., :2] ** 2, axis=-1), axis=(1, 2)), np.mean(d[..., 2] ** 2, axis=(1, 2))


def window_loss(x, windows: Windows) -> tuple[float, dict]:
    """``(loss, lags)``: the loss [m^2] of the module docstring at ``x`` (:data:`SEARCHED` order) with the
    best sensor lags on the grid, and the lags ``{"command", "position", "heading"}`` [s] (the position's
    and the heading's from the recorded row, the command delay's included)."""
    x = np.asarray(x, dtype=np.float64)
    delay = float(x[-1])
    poses = simulate_poses(x[:-1], windows.act, windows.dt, windows.pose[:, 0], command_delay=delay)
    lags, position, heading = _errors(poses, windows, delay)
    p, h = int(np.argmin(position)), int(np.argmin(heading))
    value = float(position[p] + HEADING_LENGTH**2 * heading[h])
    if not math.isfinite(value):
        raise FloatingPointError(f"the pose error is {value} at {dict(zip(SEARCHED, x, strict=True))}")
    return value, {"command": delay, "position": float(lags[p]), "heading": float(lags[h])}


def prediction_error(x, windows: Windows, lags: dict) -> tuple[float, float]:
    """Head-position RMSE [m] and heading RMSE [rad] over rows 1..R of the windows, simulated with parameters
    ``x`` (:data:`PARAMETERS` order) and ``lags`` [s] (of :func:`window_loss`)."""
    rows = windows.pose.shape[1]
    poses = simulate_poses(x, windows.act, windows.dt, windows.pose[:, 0], command_delay=lags["command"])
    ticks = (poses.shape[1] - 1) // (rows - 1)
    both = np.array([lags["position"], lags["heading"]]) * ticks / windows.dt
    sim = _lagged(poses, rows, ticks, both)[:, :, 1:]
    d_position = sim[0, ..., :2] - windows.pose[:, 1:, :2]
    d_heading = sim[1, ..., 2] - windows.pose[:, 1:, 2]
    return float(np.sqrt(np.mean(np.sum(d_position**2, axis=-1)))), float(np.sqrt(np.mean(d_heading**2)))


_BOX = AngleBox(SEARCHED, BOUNDS, linear=(COMMAND_DELAY,))
"""The search's box over :data:`BOUNDS`, in angles (module docstring)."""


def calibrate(
    store,
    *,
    window: float = 4.0,
    start: dict | None = None,
    fit_episodes=None,
    fit=SEARCHED,
    max_iterations: int = 300,
    step: float = 0.3,
    tank_bounds=LAB_TANK,
    progress: bool = True,
) -> dict:
    """Fit :data:`PARAMETERS` and the command delay to the recorded windows of ``store`` (module docstring).

    Args:
        store: a dataset store of the fish (recorded episodes).
        window: length of each window from rest [s].
        start: starting values by name (default: the data generator's fish and no command delay).
        fit_episodes: store indices to fit on (default: all that qualify).
        fit: the names of :data:`SEARCHED` to fit; the others stay at their starting values.
        max_iterations: Nelder-Mead iterations.
        step: the initial simplex's edge in the search's angles [rad] (0.3: a factor of about 1.4 on a
            decade's box from its middle).
        tank_bounds: the tank the recorded fish swims in (windows keep clear of its walls); None: open water.
        progress: a bar of loss evaluations.

    Returns:
        ``{"parameters": {name: value} (of :data:`PARAMETERS`), "at_bound": [names], "latency_s":
        {"command", "position", "heading"} (the lags of the fit), "latency_s_start" (those of the starting
        values), "loss_start", "loss", "evaluations", "trace", "windows"}``; ``trace`` holds ``[loss,
        *searched]`` (:data:`SEARCHED` order) of every evaluation.

    Raises:
        ValueError: an unknown parameter, a starting value outside :data:`BOUNDS`, or no window (one line).
    """
    from scipy.optimize import minimize
    from tqdm import tqdm

    start = {**_start_values(), **(start or {})}
    unknown = (set(start) | set(fit)) - set(SEARCHED)
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)}; calibrated: {', '.join(SEARCHED)}")
    x0 = np.array([start[n] for n in SEARCHED], dtype=np.float64)
    outside = [n for n, v in zip(SEARCHED, x0, strict=True) if not BOUNDS[n][0] <= v <= BOUNDS[n][1]]
    if outside:
        raise ValueError(f"starting value(s) outside BOUNDS: {', '.join(f'{n} = {start[n]}' for n in outside)}")
    windows = load_windows(store, window, episodes=fit_episodes, tank_bounds=tank_bounds)
    free = np.array([n in fit for n in SEARCHED])
    z0 = _BOX.to_angles(x0)
    history, trace, lags = [], [], []
    with tqdm(desc="calibrate fish", unit="eval", disable=not progress) as bar:

        def objective(zf):
            z = z0.copy()
            z[free] = zf
            x = np.where(free, _BOX.from_angles(z), x0)  # the others exactly as given
            value, lag = window_loss(x, windows)
            history.append(value)
            trace.append([value, *x.tolist()])
            lags.append(lag)
            bar.set_postfix(pose_rmse_mm=f"{1e3 * math.sqrt(value):.2f}", C_D=f"{x[0]:.3g}", tau=f"{x[2]:.3g}")
            bar.update(1)
            return value / history[0]

        simplex = z0[free] + np.vstack([np.zeros(int(free.sum())), step * np.eye(int(free.sum()))])
        # a corner of the box (z = 0 or pi) is where the angles turn back: step inwards from there
        simplex[1:] = np.where(np.pi - simplex[1:] < 0.0, simplex[1:] - 2 * step, simplex[1:])
        minimize(
            objective,
            z0[free],
            method="Nelder-Mead",
            options={"maxiter": max_iterations, "initial_simplex": simplex, "fatol": FTOL, "xatol": 1e-3},
        )
    best = int(np.argmin(history))  # Nelder-Mead's result.x: its best vertex
    x = np.array(trace[best][1:])
    at_bound = _BOX.at_bound(SEARCHED, x, free)
    return {
        "parameters": {n: float(v) for n, v in zip(PARAMETERS, x[: len(PARAMETERS)], strict=True)},
        "at_bound": at_bound,
        "latency_s": lags[best],
        "latency_s_start": lags[0],
        "loss_start": history[0],
        "loss": history[best],
        "evaluations": len(history),
        "trace": trace,
        "windows": len(windows.episodes),
    }


def held_out_errors(store, episodes, result: dict, seconds: float, *, tank_bounds=LAB_TANK) -> dict:
    """The held-out check of the fit ``result`` (of :func:`calibrate`) over the first ``seconds`` of
    ``episodes``: ``prediction_error_1s_m`` (head-position RMSE [m]) and ``prediction_error_1s_heading_rad``,
    each ``{"before", "after"}``, of the data generator's fish and of the fitted one.

    Both are observed with the fitted lags (``latency_s``): the lags are the lab's sensors and radio, not the
    fish's, so the check compares the parameters alone. The default fish's own best lags (``latency_s_start``)
    run to :data:`MAX_LAG` on the lab twin: a late start flatters a fish that swims too fast over the first
    second; its error with them is ``prediction_error_1s_m_start_lags`` [m].
    """
    windows = load_windows(store, seconds, episodes=episodes, tank_bounds=tank_bounds)
    start = [_start_values()[n] for n in PARAMETERS]
    after = [result["parameters"][n] for n in PARAMETERS]
    before_p, before_h = prediction_error(start, windows, result["latency_s"])
    after_p, after_h = prediction_error(after, windows, result["latency_s"])
    return {
        "prediction_error_1s_m": {"before": before_p, "after": after_p},
        "prediction_error_1s_heading_rad": {"before": before_h, "after": after_h},
        "prediction_error_1s_m_start_lags": prediction_error(start, windows, result["latency_s_start"])[0],
    }


def _fit(store, *, window: float, fit_episodes, latency, max_iterations: int) -> dict:
    if latency is not None:
        raise ValueError("--latency is the arm's camera lag; the fish's lags are fitted with its parameters")
    return calibrate(store, window=window, fit_episodes=fit_episodes, max_iterations=max_iterations)


def _notes(result: dict) -> str:
    lag = result["latency_s"]
    return (
        f"lags fitted with them: command {lag['command']:.3f} s, position {lag['position']:.3f} s, "
        f"heading {lag['heading']:.3f} s"
    )


CALIBRATION = Calibration(
    robot="fish",
    window=4.0,
    iterations=300,
    usable=episodes_from_rest,
    fit=_fit,
    check=held_out_errors,
    error="head position RMSE",
    notes=_notes,
)
"""The fish's calibration for ``softsim calibrate fish`` (:mod:`softsim.calibrate`)."""
