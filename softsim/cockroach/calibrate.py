"""Fit the cockroach's uncertain parameters to recorded episodes, gradient-free (Nelder-Mead on a proper score).

``softsim calibrate cockroach --data real.zarr --out params.json`` (the command line is :mod:`softsim.calibrate`'s;
this module's :data:`CALIBRATION` is what it runs). The simulator is the data generator's animal
(``softsim.cockroach.datagen``: the legged template of ``CockroachConfig()``, a responder) driven by the recorded
stimulus trains.

* The animal is stochastic: whether a train is answered, its latency, wrong-way turns, walk/stop bouts and the
  heading noise are random streams, and a lab's recording is one draw of them. No parameter makes one simulated
  path follow a recorded one, so the loss compares distributions: each window is simulated :data:`DRAWS` times
  (one world per draw, each with its own fixed random-stream seed, the same at every evaluation: common random
  numbers, so the loss is a deterministic function of the parameters), and the recorded window is scored against
  that ensemble.
* Statistics: from every recorded row ``k`` of a window and each horizon ``H`` of :data:`HORIZONS_S`, the
  forward displacement over ``H`` in the body frame at ``k`` [m] and the heading change over ``H`` [rad] times
  :data:`HEADING_LENGTH`. Between trains they measure the walking speed, the walk/stop share and the heading
  noise; after a train, its turn or run, and trains later in a window show the habituation. Both are
  relative to the row's own pose, so the start pose and the drift of an open-loop path do not enter.
* Score: the continuous ranked probability score (CRPS) of each statistic under the ensemble, in its fair
  (unbiased) ensemble form ``mean |X - y| - sum_{i != j} |X_i - X_j| / (2 M (M - 1))`` (Ferro, Richardson and
  Weigel 2008), averaged over rows, windows and horizons [m]. The CRPS is a proper score: its expectation is
  least when the simulated distribution is the recorded one, so it separates what a mean cannot (a
  response probability p and a turn magnitude A give the same mean turn at the same p A, not the same
  spread), and it does not reward a simulator for being less random, as a mean squared error over draws
  would.
* Windows from rest: the first ``window`` seconds of each episode whose first frame is the device's first
  (:func:`softsim.calibrate.starts_at_rest`): the animal is rested (gain 1), walking and at rest there, as the
  simulation starts; later in a recording its habituation and bout are unknown (and a part after a lost
  frame lacks that row's train). A window must also keep the recorded body :data:`WALL_MARGIN` from the lab
  arena's walls (:data:`LAB_ARENA`): softsim's arena is open, and a walled animal follows the wall.
* Parameters (:data:`SEARCHED`): of the data generator's per-animal ones, those a window can show
  (:data:`PARAMETERS`: own speed, turn and run gains, response probability, habituation rate), and two of the
  animal's config (:data:`CONFIG_PARAMETERS`: the mean stop bout, which with the fixed 5 s walking bout sets
  the share of time walking, and the heading noise). The recovery time (600 s) stays: a window of tens of
  seconds sees under a tenth of it. The response law's form (a smoothed boxcar turn with a run, falling with
  the current) and its latency are softsim's; the gains scale it. Each is searched within :data:`BOUNDS` by
  Nelder-Mead (scipy) in angles ``z`` with the share ``u = (1 - cos z) / 2`` of the box (log scale, linear for
  the probability), so every vertex is inside the box and the simplex needs no bounds.
* Held-out check (:func:`held_out_errors`): for every row of the held-out windows, the error of the ensemble's
  mean one-second displacement (body frame) against the recorded one, as an RMSE [m], before (the default
  animal) and after; with the heading change's RMSE and the one-second CRPS.

Measured (``softsim calibrate cockroach`` with its defaults; docs/sim-to-real.md): on 20 episodes of 20 s of
softsim's own animal with known values (16 qualify: 11 fitted, 5 held out) the own speed, run gain, response
probability and habituation rate come back within 4 %, the turn gain 13 % low; the stop bout and the heading
noise trade off (the noise acts only while walking: a longer stop with more noise spreads the heading alike),
+53 % and +35 %; the held-out 1 s displacement RMSE falls from 17.5 to 13.3 mm, the true values' is 13.1 mm
(the walk/stop and response draws leave that much unpredictable). The lab twin (bridges/twins/cockroach.py)
has its own response law (an exponential turn with no run, a habituation trace), so its "true" values are not
softsim's parameters; what compares is its own speed (3 cm/s: fitted 3.2), its walking share (8 s walking, 4
s stopped: 0.67; fitted 0.58), its meander (12 deg/s at 1.5 s, as softsim's 0.7 s noise 13-15 deg/s; fitted
22) and its rested turn (84 deg at 100 uA, probability 0.9; fitted 93 deg, 0.80).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from softsim.calibrate import AngleBox, Calibration, episodes_clear_of_walls
from softsim.cockroach.config import CockroachConfig

__all__ = [
    "BOUNDS",
    "CALIBRATION",
    "CONFIG_PARAMETERS",
    "DRAWS",
    "LAB_ARENA",
    "PARAMETERS",
    "SEARCHED",
    "Windows",
    "calibrate",
    "crps",
    "default_values",
    "episodes_from_rest",
    "held_out_errors",
    "load_windows",
    "prediction_error",
    "simulate_poses",
    "statistics",
    "window_loss",
]

PARAMETERS = ("base_speed", "turn_gain", "run_gain", "response_probability", "habituation_rate")
"""Per-animal parameters fitted (``softsim.cockroach.config.PER_WORLD_PARAMETERS``: m/s, 1, 1, 1, 1)."""
CONFIG_PARAMETERS = ("stop_bout_mean", "heading_noise_std")
"""Fields of :class:`~softsim.cockroach.config.CockroachConfig` fitted (s, rad/s)."""
SEARCHED = (*PARAMETERS, *CONFIG_PARAMETERS)
"""The search's vector, in this order."""

BOUNDS = {
    "base_speed": (0.003, 0.1),
    "turn_gain": (0.1, 4.0),
    "run_gain": (0.1, 4.0),
    "response_probability": (0.02, 1.0),
    "habituation_rate": (0.005, 0.9),
    "stop_bout_mean": (0.5, 100.0),
    "heading_noise_std": (0.02, 1.5),
}
"""The box searched [choice]: several times the data generator's ranges (softsim.cockroach.datagen) each way,
in log scale; the response probability over (0.02, 1] in linear scale."""
_LINEAR = ("response_probability",)

DRAWS = 16
"""Simulated draws of each window per evaluation [choice: the ensemble's CRPS then errs by about 1/16 of the
statistic's spread per row, averaged over hundreds of rows]."""
DRAW_SEED = 19
"""Seeds the draws' random streams (the same at every evaluation) [choice]."""
HORIZONS_S = (1.0, 3.0)
"""Horizons of the statistics [s] [choice: one second, the check's; three, about a whole turn of either
animal with its latency]."""
HEADING_LENGTH = 0.1
"""Weight of the heading change in the score [m/rad]: 1 rad weighs as 0.1 m [choice: a turn of the 0.5-1.5 rad
the protocol gives against the 3-10 cm an animal walks in a few seconds]."""
FTOL = 1e-3
"""Nelder-Mead stops when the simplex's scores differ by less than this share of the starting score [choice:
the ensemble's sampling error]."""
ROUNDS = 3
"""Nelder-Mead runs at most, each from a fresh simplex around the last one's best, until one gains less than
:data:`FTOL` [choice: on softsim's own animal with seven parameters one run stopped short of the truth's score
(simulated draws change by whole events as a parameter moves, and a simplex shrinks on such steps)]."""
WALL_MARGIN = 0.05
"""Distance from the arena's walls the recorded centre keeps over a window [m]: half the 62 mm body and 2 cm
to turn in [choice]."""
LAB_ARENA = (-0.75, 0.75, -0.5, 0.5)
"""The lab's arena (x_min, x_max, y_min, y_max) [m]: 1.5 m x 1.0 m, the lab twin's (docs/sim-to-real.md)."""


def default_values() -> dict:
    """The default animal: the data generator's medians (:data:`SEARCHED` names): own speed the middle of its
    range, gains 1, a responder's mean probability, the config's habituation rate, stop bout and heading noise."""
    c = CockroachConfig()
    return {
        "base_speed": 0.5 * sum(c.base_speed_range),
        "turn_gain": 1.0,
        "run_gain": 1.0,
        "response_probability": c.responder_probability_mean,
        "habituation_rate": c.habituation_rate,
        "stop_bout_mean": c.stop_bout_mean,
        "heading_noise_std": c.heading_noise_std,
    }


@dataclass(frozen=True)
class Windows:
    """Recorded windows from rest: ``act`` (W, R, 2) stimulus code and current, ``pose`` (W, R + 1, 3) recorded
    position [m] and heading [rad], the control period ``dt`` [s]; ``episodes`` are the store indices."""

    act: np.ndarray
    pose: np.ndarray
    dt: float
    episodes: tuple[int, ...]


def episodes_from_rest(store, seconds: float, *, episodes=None, arena_bounds=LAB_ARENA) -> list[int]:
    """Indices of the episodes of ``store`` (or of those in ``episodes``) that start at rest, last ``seconds``
    and keep the recorded centre :data:`WALL_MARGIN` inside ``arena_bounds`` (None: open) meanwhile."""
    return episodes_clear_of_walls(store, seconds, episodes=episodes, bounds=arena_bounds, margin=WALL_MARGIN)


def load_windows(store, seconds: float, *, episodes=None, arena_bounds=LAB_ARENA) -> Windows:
    """The first ``seconds`` of the episodes :func:`episodes_from_rest` selects.

    Raises:
        ValueError: the store is not the cockroach's, the window is shorter than the longest horizon, or no
            episode qualifies (one line saying why).
    """
    if store.robot != "cockroach":
        raise ValueError(f"the store holds robot {store.robot!r}; calibrate cockroach needs the cockroach's episodes")
    used = episodes_from_rest(store, seconds, episodes=episodes, arena_bounds=arena_bounds)
    if not used:
        walls = "" if arena_bounds is None else f" clear of the arena's walls {tuple(arena_bounds)}"
        raise ValueError(f"no episode of the store starts at rest and lasts {seconds:g} s{walls}")
    eps = [store.episode(i) for i in used]
    dt = float(eps[0].dt)
    rows = round(seconds / dt)
    if rows < round(max(HORIZONS_S) / dt) + 1:
        raise ValueError(f"window = {seconds:g} s must be longer than the longest horizon {max(HORIZONS_S):g} s")
    act = np.stack([ep.act[:rows] for ep in eps]).astype(np.float64)
    pose = np.stack([ep.obs[: rows + 1, :3] for ep in eps]).astype(np.float64)
    return Windows(act, pose, dt, tuple(used))


def _check_values(values: dict) -> dict:
    unknown = set(values) - set(SEARCHED)
    missing = set(SEARCHED) - set(values)
    if unknown or missing:
        raise ValueError(
            f"parameters: unknown {sorted(unknown)}, missing {sorted(missing)}; need {', '.join(SEARCHED)}"
        )
    return {n: float(values[n]) for n in SEARCHED}


def simulate_poses(values: dict, act: np.ndarray, dt: float, *, draws: int = DRAWS, seed: int = DRAW_SEED):
    """Poses (W, draws, R + 1, 3) of ``draws`` animals with ``values`` (every name of :data:`SEARCHED`) per window
    of ``act`` (W, R, 2), from rest at the origin, every ``dt``. Draw ``m`` of window ``w`` has the random stream
    of world ``w draws + m`` of ``seed``, whatever the values (common random numbers)."""
    from softsim.cockroach.plant import CockroachPlant

    values = _check_values(values)
    windows, rows = act.shape[:2]
    config = dataclasses.replace(CockroachConfig(), **{n: values[n] for n in CONFIG_PARAMETERS})
    streams = np.random.SeedSequence(seed).generate_state(windows * draws) % (2**31 - 1)
    plant = CockroachPlant(
        config,
        world_count=windows * draws,
        device="cpu",
        control_dt=dt,
        responder=1.0,
        rng_seed=streams.astype(np.float64),
        **{n: values[n] for n in PARAMETERS},
    )
    inputs = np.repeat(act, draws, axis=0)
    poses = [plant.reset()]
    for k in range(rows):
        poses.append(plant.step(inputs[:, k]))
    return np.stack(poses, axis=1).reshape(windows, draws, rows + 1, 3)


def statistics(pose: np.ndarray, ahead: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(forward, lateral, turn)`` of every row of ``pose`` (..., T, 3) over ``ahead`` rows, shape (..., T -
    ahead): the displacement [m] in the body frame of the row (along and across its heading) and the heading
    change [rad]."""
    start, end = pose[..., :-ahead, :], pose[..., ahead:, :]
    dx, dy = end[..., 0] - start[..., 0], end[..., 1] - start[..., 1]
    c, s = np.cos(start[..., 2]), np.sin(start[..., 2])
    return c * dx + s * dy, c * dy - s * dx, end[..., 2] - start[..., 2]


def crps(ensemble: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """The fair CRPS of ``observed`` (...) under ``ensemble`` (..., M), M >= 2 (module docstring), in the unit
    of the statistic."""
    m = ensemble.shape[-1]
    spread_to_truth = np.mean(np.abs(ensemble - observed[..., None]), axis=-1)
    ranked = np.sort(ensemble, axis=-1)
    weights = 2.0 * np.arange(1, m + 1) - m - 1  # sum_{i<j} (x_j - x_i) = sum_i (2 i - m - 1) x_(i)
    return spread_to_truth - np.sum(weights * ranked, axis=-1) / (m * (m - 1))


def _score(sim: np.ndarray, windows: Windows) -> float:
    """Mean CRPS [m] over rows, windows and :data:`HORIZONS_S` of the recorded windows under ``sim``."""
    total = 0.0
    for horizon in HORIZONS_S:
        ahead = round(horizon / windows.dt)
        forward_s, _, turn_s = statistics(sim, ahead)  # (W, M, T)
        forward_r, _, turn_r = statistics(windows.pose, ahead)  # (W, T)
        per_row = crps(np.moveaxis(forward_s, 1, -1), forward_r) + HEADING_LENGTH * crps(
            np.moveaxis(turn_s, 1, -1), turn_r
        )
        total += float(np.mean(per_row))
    return total / len(HORIZONS_S)


def window_loss(values: dict, windows: Windows, *, draws: int = DRAWS, seed: int = DRAW_SEED) -> float:
    """The score [m] of the module docstring of the recorded ``windows`` under the animal with ``values``."""
    sim = simulate_poses(values, windows.act, windows.dt, draws=draws, seed=seed)
    value = _score(sim, windows)
    if not math.isfinite(value):
        raise FloatingPointError(f"the score is {value} at {values}")
    return value


def prediction_error(
    values: dict, windows: Windows, *, horizon: float = 1.0, draws: int = DRAWS, seed: int = DRAW_SEED
) -> dict:
    """Over every row of ``windows`` with ``horizon`` [s] after it: ``{"displacement_m", "heading_rad",
    "crps_m"}``, the RMSE of the ensemble's mean displacement (body frame, both axes) and of its mean heading
    change against the recorded ones, and the score of :func:`window_loss` at that horizon alone."""
    sim = simulate_poses(values, windows.act, windows.dt, draws=draws, seed=seed)
    ahead = round(horizon / windows.dt)
    forward_s, lateral_s, turn_s = statistics(sim, ahead)  # (W, M, T)
    forward_r, lateral_r, turn_r = statistics(windows.pose, ahead)  # (W, T)
    d2 = (forward_s.mean(axis=1) - forward_r) ** 2 + (lateral_s.mean(axis=1) - lateral_r) ** 2
    score = crps(np.moveaxis(forward_s, 1, -1), forward_r) + HEADING_LENGTH * crps(np.moveaxis(turn_s, 1, -1), turn_r)
    return {
        "displacement_m": float(np.sqrt(np.mean(d2))),
        "heading_rad": float(np.sqrt(np.mean((turn_s.mean(axis=1) - turn_r) ** 2))),
        "crps_m": float(np.mean(score)),
    }


_BOX = AngleBox(SEARCHED, BOUNDS, linear=_LINEAR)
"""The search's box over :data:`BOUNDS`, in angles (module docstring)."""


def calibrate(
    store,
    *,
    window: float = 15.0,
    start: dict | None = None,
    fit_episodes=None,
    fit=SEARCHED,
    max_iterations: int = 400,
    draws: int = DRAWS,
    step: float = 0.4,
    arena_bounds=LAB_ARENA,
    progress: bool = True,
) -> dict:
    """Fit :data:`SEARCHED` (or those named in ``fit``) to the recorded windows of ``store`` (module docstring).

    Args:
        store: a dataset store of the cockroach (recorded episodes).
        window: length of each window from rest [s].
        start: starting values by name (default: :func:`default_values`).
        fit_episodes: store indices to fit on (default: all that qualify).
        fit: the names of :data:`SEARCHED` to fit; the others stay at their starting values.
        max_iterations: Nelder-Mead iterations, over every round (:data:`ROUNDS`).
        draws: simulated draws per window.
        step: the initial simplex's edge in the search's angles [rad].
        arena_bounds: the arena the recorded animal walks in (windows keep clear of its walls); None: open.
        progress: a bar of loss evaluations.

    Returns:
        ``{"parameters": {name: value} (every name of :data:`SEARCHED`: what ``datagen --params`` reads),
        "fitted": [names], "at_bound": [names], "loss_start", "loss" (the score [m]), "evaluations", "trace"
        (``[loss, *values]`` of every evaluation, :data:`SEARCHED` order), "windows", "window_s", "draws"}``.

    Raises:
        ValueError: an unknown parameter, a starting value outside :data:`BOUNDS`, too few draws, or no window
            (one line).
    """
    from scipy.optimize import minimize
    from tqdm import tqdm

    start = {**default_values(), **(start or {})}
    unknown = (set(start) | set(fit)) - set(SEARCHED)
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)}; calibrated: {', '.join(SEARCHED)}")
    if not fit:
        raise ValueError("fit names no parameter")
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 2:
        raise ValueError(f"draws = {draws!r} must be an integer >= 2 (the score needs an ensemble)")
    x0 = np.array([start[n] for n in SEARCHED], dtype=np.float64)
    outside = [n for n, v in zip(SEARCHED, x0, strict=True) if not BOUNDS[n][0] <= v <= BOUNDS[n][1]]
    if outside:
        raise ValueError(f"starting value(s) outside BOUNDS: {', '.join(f'{n} = {start[n]}' for n in outside)}")
    windows = load_windows(store, window, episodes=fit_episodes, arena_bounds=arena_bounds)
    free = np.array([n in fit for n in SEARCHED])
    z0 = _BOX.to_angles(x0)
    history, trace = [], []
    with tqdm(desc="calibrate cockroach", unit="eval", disable=not progress) as bar:

        def objective(zf):
            z = z0.copy()
            z[free] = zf
            x = np.where(free, _BOX.from_angles(z), x0)  # the others exactly as given
            value = window_loss(dict(zip(SEARCHED, x, strict=True)), windows, draws=draws)
            history.append(value)
            trace.append([value, *x.tolist()])
            bar.set_postfix(score_mm=f"{1e3 * value:.3f}", v0=f"{x[0]:.3g}", turn=f"{x[1]:.3g}")
            bar.update(1)
            return value / history[0]

        n, best, left = int(free.sum()), z0[free], max_iterations
        for _ in range(ROUNDS):
            simplex = best + np.vstack([np.zeros(n), step * np.eye(n)])
            # near the top of the box (z = pi) the angles turn back: step inwards from there
            simplex[1:] = np.where(simplex[1:] > np.pi, simplex[1:] - 2 * step, simplex[1:])
            before = min(history, default=math.inf)
            options = {"maxiter": left, "initial_simplex": simplex, "fatol": FTOL, "xatol": 1e-3, "adaptive": True}
            result = minimize(objective, best, method="Nelder-Mead", options=options)
            best, left = result.x, left - result.nit
            if left < 1 or before - min(history) < FTOL * history[0]:
                break
    best = int(np.argmin(history))
    x = np.array(trace[best][1:])
    at_bound = _BOX.at_bound(SEARCHED, x, free)
    return {
        "parameters": {n: float(v) for n, v in zip(SEARCHED, x, strict=True)},
        "fitted": [n for n in SEARCHED if n in fit],
        "at_bound": at_bound,
        "loss_start": history[0],
        "loss": history[best],
        "evaluations": len(history),
        "trace": trace,
        "windows": len(windows.episodes),
        "window_s": float(window),
        "draws": draws,
    }


def held_out_errors(store, episodes, result: dict, seconds: float, *, arena_bounds=LAB_ARENA) -> dict:
    """The held-out check of the fit ``result`` (of :func:`calibrate`): over every row of the windows from rest
    of ``episodes`` (the fit's ``window_s``) with ``seconds`` after it, :func:`prediction_error` of the default
    animal (before) and of the fitted one (after): ``prediction_error_1s_m`` (the mean displacement's RMSE
    [m]), ``prediction_error_1s_heading_rad`` and ``prediction_error_1s_crps_m``, each ``{"before", "after"}``."""
    windows = load_windows(store, result["window_s"], episodes=episodes, arena_bounds=arena_bounds)
    draws = result.get("draws", DRAWS)
    before = prediction_error(default_values(), windows, horizon=seconds, draws=draws)
    after = prediction_error(result["parameters"], windows, horizon=seconds, draws=draws)
    return {
        "prediction_error_1s_m": {"before": before["displacement_m"], "after": after["displacement_m"]},
        "prediction_error_1s_heading_rad": {"before": before["heading_rad"], "after": after["heading_rad"]},
        "prediction_error_1s_crps_m": {"before": before["crps_m"], "after": after["crps_m"]},
    }


def _fit(store, *, window: float, fit_episodes, latency, max_iterations: int) -> dict:
    if latency is not None:
        raise ValueError("--latency is the arm's camera lag; the cockroach's latency is its response law's")
    return calibrate(store, window=window, fit_episodes=fit_episodes, max_iterations=max_iterations)


def _notes(result: dict) -> str:
    return (
        f"score (mean CRPS of the 1 s and 3 s statistics, {result['draws']} draws): "
        f"{1e3 * result['loss_start']:.3f} mm at the default animal, {1e3 * result['loss']:.3f} mm fitted"
        + (f"; at a bound: {', '.join(result['at_bound'])}" if result["at_bound"] else "")
    )


CALIBRATION = Calibration(
    robot="cockroach",
    window=15.0,
    iterations=400,
    usable=episodes_from_rest,
    fit=_fit,
    check=held_out_errors,
    error="displacement RMSE (mean of the draws)",
    notes=_notes,
)
"""The cockroach's calibration for ``softsim calibrate cockroach`` (:mod:`softsim.calibrate`)."""
