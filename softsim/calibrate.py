"""``softsim calibrate ROBOT --data real.zarr --out params.json``: fit a robot's uncertain parameters to recorded
episodes, check the fit on held-out episodes, and write the report that ``softsim datagen ROBOT --params``
reads (docs/sim-to-real.md).

This module owns what every robot's calibration shares: the command line, the split into fitted and held-out
episodes, the report JSON and what is printed. The fit itself is the robot's: each module in
:data:`_ROBOT_MODULES` (imported only when its robot is asked for) holds a :class:`Calibration` named
``CALIBRATION`` (the arm: L-BFGS-B on ``wp.Tape`` gradients, :mod:`softsim.arm.calibrate`; the fish:
Nelder-Mead, :mod:`softsim.fish.calibrate`; the cockroach: Nelder-Mead on a proper score of simulated draws,
:mod:`softsim.cockroach.calibrate`).

The held-out split: of the episodes with a window from rest of both the fitted length and the check's
:data:`CHECK_S`, the last ``--held-out`` share (in store order) is kept for the check; the fit uses the other
episodes with a window of the fitted length.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CALIBRATABLE",
    "CHECK_S",
    "AngleBox",
    "Calibration",
    "add_cli",
    "episodes_clear_of_walls",
    "get_calibration",
    "starts_at_rest",
]

# Robot name -> module holding its CALIBRATION. Kept here so that `softsim calibrate fish` imports neither
# the arm nor Warp before it is needed.
_ROBOT_MODULES = {
    "arm": "softsim.arm.calibrate",
    "fish": "softsim.fish.calibrate",
    "cockroach": "softsim.cockroach.calibrate",
}

CALIBRATABLE = tuple(_ROBOT_MODULES)
"""The robots ``softsim calibrate`` fits."""

CHECK_S = 1.0
"""Horizon of the held-out check [s]: the report's ``prediction_error_1s_m``."""


@dataclass(frozen=True, kw_only=True)
class Calibration:
    """One robot's calibration, as the command line drives it.

    Attributes:
        robot: the robot's registry name (``"arm"``), the report's ``"robot"``.
        window: default length of the windows fitted per episode [s].
        iterations: default optimiser iterations.
        usable: ``(store, seconds) -> [indices]``: the episodes with a window of ``seconds`` from rest.
        fit: ``(store, *, window, fit_episodes, latency, max_iterations) -> result``; ``result`` holds at least
            ``"parameters"`` (name -> value, what ``datagen --params`` reads) and ``"evaluations"``.
        check: ``(store, episodes, result, seconds) -> report entries``, with ``"prediction_error_1s_m"``:
            ``{"before", "after"}`` of the held-out episodes over ``seconds`` from rest [m].
        error: what ``prediction_error_1s_m`` measures, for the printed line (``"tip RMSE"``).
        notes: ``result -> str``: a further line printed after the fitted parameters, or None.
    """

    robot: str
    window: float
    iterations: int
    usable: Callable
    fit: Callable
    check: Callable
    error: str
    notes: Callable | None = None


def starts_at_rest(episode) -> bool:
    """Whether a stored episode starts where its recording did (its first frame is the device's first:
    ``provenance["device_time_start_s"]`` 0, a simulated episode's too), i.e. from rest: a part after a
    dropped frame starts in a state nobody measured."""
    return episode.provenance.get("device_time_start_s", 0.0) == 0.0 and episode.t[0] == 0.0


def episodes_clear_of_walls(store, seconds: float, *, episodes=None, bounds=None, margin: float = 0.0) -> list[int]:
    """Indices of the episodes of ``store`` (or of those in ``episodes``) that start at rest
    (:func:`starts_at_rest`), last longer than ``seconds`` and keep the recorded position (the first two
    observation components) ``margin`` [m] inside ``bounds`` = (x0, x1, y0, y1) [m] meanwhile (None: open
    ground): the windows a gradient-free fit of a planar robot can use."""
    out = []
    for i in range(len(store)) if episodes is None else episodes:
        ep = store.episode(i)
        rows = round(seconds / ep.dt)
        if starts_at_rest(ep) and len(ep) > rows and _clear(ep.obs[: rows + 1, :2], bounds, margin):
            out.append(i)
    return out


def _clear(xy: np.ndarray, bounds, margin: float) -> bool:
    if bounds is None:
        return True
    x0, x1, y0, y1 = bounds
    x, y = xy[:, 0], xy[:, 1]
    return bool(((x > x0 + margin) & (x < x1 - margin) & (y > y0 + margin) & (y < y1 - margin)).all())


class AngleBox:
    """A box of parameter bounds searched without bounds: a value is the share ``u = (1 - cos z) / 2`` of its
    range for an angle ``z`` (on a log scale, except the ``linear`` names), so every ``z`` a simplex method
    tries maps inside the box.

    Args:
        names: the searched parameters, in the vector's order.
        bounds: name -> (low, high), low > 0 for the log-scaled.
        linear: names searched on a linear scale.
    """

    def __init__(self, names, bounds: dict, linear=()):
        self.log = np.array([n not in linear for n in names])
        low, high = (np.array([bounds[n][i] for n in names], dtype=np.float64) for i in (0, 1))
        self.low = np.where(self.log, np.log(np.where(self.log, low, 1.0)), low)
        self.high = np.where(self.log, np.log(np.where(self.log, high, 1.0)), high)

    def shares(self, x) -> np.ndarray:
        """Each value's share of its range, in [0, 1] (clipped: a value outside lies at its end)."""
        x = np.asarray(x, dtype=np.float64)
        u = (np.where(self.log, np.log(np.where(self.log, x, 1.0)), x) - self.low) / (self.high - self.low)
        return np.clip(u, 0.0, 1.0)

    def to_angles(self, x) -> np.ndarray:
        """The angles ``z`` of values ``x`` inside the box."""
        return np.arccos(1.0 - 2.0 * self.shares(x))

    def from_angles(self, z) -> np.ndarray:
        """The values of angles ``z``; every ``z`` lies inside the box."""
        v = self.low + 0.5 * (1.0 - np.cos(np.asarray(z, dtype=np.float64))) * (self.high - self.low)
        return np.where(self.log, np.exp(v), v)

    def at_bound(self, names, x, free, tolerance: float = 1e-4) -> list[str]:
        """The names of the ``free`` values of ``x`` within ``tolerance`` of their range's ends (as a share)."""
        u = self.shares(x)
        return [n for n, ui, f in zip(names, u, free, strict=True) if f and (ui <= tolerance or ui >= 1 - tolerance)]


def get_calibration(robot: str) -> Calibration:
    """The :class:`Calibration` of ``robot``.

    Raises:
        ValueError: the robot is unknown or has no calibration (one line, naming the calibratable ones).
    """
    if robot not in _ROBOT_MODULES:
        from softsim.datagen import _ROBOT_MODULES as KNOWN

        what = "has no calibration" if robot in KNOWN else "is not a known robot"
        raise ValueError(f"robot = {robot!r} {what}; softsim calibrate fits {', '.join(CALIBRATABLE)}")
    return importlib.import_module(_ROBOT_MODULES[robot]).CALIBRATION


def add_cli(sub) -> None:
    """Register ``softsim calibrate ROBOT --data STORE --out params.json``."""
    p = sub.add_parser(
        "calibrate",
        help="fit the simulator's uncertain parameters to recorded episodes (arm: wp.Tape gradients; "
        "fish, cockroach: Nelder-Mead)",
        description="Fit a robot's uncertain parameters to recorded episodes (windows from rest; the arm's "
        "Young's modulus, damping constant and tendon slacks by L-BFGS-B on wp.Tape gradients, the fish's drag, "
        "thrust and servo by Nelder-Mead, the cockroach's speed, walking share, heading noise, response and "
        "habituation by Nelder-Mead on the CRPS of simulated draws), check the fit on held-out episodes, and "
        "write the parameters as JSON for `softsim datagen ROBOT --params`.",
    )
    p.add_argument("robot", help="robot (calibratable: " + ", ".join(CALIBRATABLE) + ")")
    p.add_argument("--data", required=True, help="dataset store of recorded episodes")
    p.add_argument("--out", required=True, help="JSON file written with the fitted parameters")
    p.add_argument(
        "--window",
        type=float,
        default=None,
        help="window from rest fitted per episode [s] (arm 0.4, fish 4, cockroach 15)",
    )
    p.add_argument("--held-out", type=float, default=0.3, help="share of the episodes kept for the check (0.3)")
    p.add_argument(
        "--iterations",
        type=int,
        default=None,
        help="optimiser iterations (arm: L-BFGS-B, 30; fish: Nelder-Mead, 300; cockroach: Nelder-Mead, 400)",
    )
    p.add_argument(
        "--latency", type=int, default=None, help="arm: camera lag in periods (default: found; the fish's are fitted)"
    )
    p.set_defaults(func=_run_cli)


def _run_cli(args) -> int:
    import json
    from pathlib import Path

    from softsim.datasets import DatasetStore

    calibration = get_calibration(args.robot)
    if not 0.0 <= args.held_out < 1.0:
        raise ValueError(f"--held-out = {args.held_out} must be in [0, 1)")
    out = Path(args.out)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"--out {out}: the folder {out.parent} does not exist")
    window = calibration.window if args.window is None else args.window
    iterations = calibration.iterations if args.iterations is None else args.iterations
    store = DatasetStore.open(args.data, mode="r")
    usable = calibration.usable(store, max(window, CHECK_S))
    held = usable[len(usable) - round(args.held_out * len(usable)) :] if args.held_out else []
    fit = [i for i in calibration.usable(store, window) if i not in held]
    if not fit:
        raise ValueError(f"{args.data}: no episode left to fit that starts at rest and lasts {window} s")
    args.on_interrupt = lambda: f"nothing was written to {out}"
    result = calibration.fit(store, window=window, fit_episodes=fit, latency=args.latency, max_iterations=iterations)
    report = {
        "robot": calibration.robot,
        "data": str(args.data),
        **result,
        "fit_episodes": fit,
        "held_out_episodes": held,
    }
    if held:
        report.update(calibration.check(store, held, result, CHECK_S))
    out.write_text(json.dumps(report, indent=2) + "\n")
    fitted = ", ".join(f"{n} = {v:.4g}" for n, v in result["parameters"].items())
    print(f"fitted on {len(fit)} episodes ({result['evaluations']} evaluations): {fitted}")
    if calibration.notes is not None:
        print(calibration.notes(result))
    if held:
        e = report["prediction_error_1s_m"]
        before, after = 1e3 * e["before"], 1e3 * e["after"]
        print(f"held-out 1 s {calibration.error}: {before:.2f} mm before, {after:.2f} mm after ({len(held)} episodes)")
    print(f"wrote {out}")
    return 0
