"""Fit the arm's uncertain parameters to recorded episodes by gradient descent through ``wp.Tape``.

``softsim calibrate arm --data real.zarr --out params.json`` (docs/sim-to-real.md; the command line is
:mod:`softsim.calibrate`'s, this module's :data:`CALIBRATION` is what it runs). The loss of a parameter
vector is the mean squared distance between the simulated and the recorded tip over windows of recorded
episodes that start at rest (the first ``window`` seconds of each episode whose first frame is the device's
first, so that the simulation starts where the arm did: straight, at rest, capstans at 0). The simulated
capstans are driven by the encoder angles the controller reported at the end of each period, one control
period at a time (:data:`DRIVES`: what the rotors did, with the firmware's ramps and the link's delay in it;
driving them by the host's commands instead left 2.6 mm of tip error at the true parameters of a twin with a
perfect camera, the encoders 0.7 mm: docs/sim-to-real.md). Each candidate E is the arm's config's E, so
that the rest shape and the tendons' rest path follow it as on a real arm (:func:`_arm`).

* Parameters (:data:`PARAMETERS`): Young's modulus, the damping constant, the slack of each tendon; each
  within :data:`BOUNDS`, searched by L-BFGS-B (scipy) in the box scaled to [0, 1].
* Gradient: ``wp.Tape`` over the differentiable (staged) solver, every window a world of one batch; the
  gradient with respect to the stiffness and damping arrays is summed back onto E and the damping constant
  (both scale those arrays linearly). Checked against central differences in
  tests/softsim/test_arm_calibrate.py.
* Camera latency: a recorded tip lags the arm by the camera's latency, which the rod has no term for. The
  shift (whole control periods) that best aligns the simulated tip of the starting parameters with the
  recorded one is found first and kept fixed (``latency`` to set it instead).
* Held-out check: episodes not used for fitting give the one-second prediction error of the simulator
  (tip RMSE over the first second from rest) before and after.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from softsim.arm.config import RodArmConfig
from softsim.arm.observe import CAPSTAN_COLUMNS
from softsim.calibrate import Calibration, starts_at_rest
from softsim.device import warp

__all__ = [
    "BOUNDS",
    "CALIBRATION",
    "PARAMETERS",
    "Windows",
    "calibrate",
    "episodes_from_rest",
    "held_out_errors",
    "load_windows",
    "prediction_error",
    "window_loss",
]

_E0, _C0 = RodArmConfig().youngs_modulus, RodArmConfig().damping_constant
PARAMETERS = ("youngs_modulus", "damping_constant", *(f"tendon_slack_{k}" for k in range(4)))
"""What the calibration fits, in this order (SI units: Pa, 1/s, m)."""
BOUNDS = {
    "youngs_modulus": (0.3 * _E0, 3.0 * _E0),
    "damping_constant": (0.1 * _C0, 10.0 * _C0),
    **{f"tendon_slack_{k}": (0.0, 5.0e-3) for k in range(4)},
}
"""The box searched [choice]: E and the damping over a decade around the default arm's, slack up to 5 mm."""


FTOL = 1e-5
"""L-BFGS-B stops when an iteration lowers the loss by less than this share of the starting loss [choice: the
recorded tip's noise sets a floor that the last digits of float32 rods do not move]."""


@dataclass(frozen=True)
class Windows:
    """Recorded windows from rest: ``act`` (W, R, 4) commands, ``tip`` (W, R + 1, 3) recorded tip [m], and
    the control period ``dt`` [s]; ``episodes`` are the store indices they come from."""

    act: np.ndarray
    tip: np.ndarray
    dt: float
    episodes: tuple[int, ...]


DRIVES = ("encoders", "commands")
"""What drives the simulated capstans in a window: ``encoders``, the capstan angles the stepper controller
reported at the end of each period (what the rotors did: the firmware's ramps, the link's delay and the
period's sampling are in them), held over the period; ``commands``, the commands the host sent."""


def load_windows(store, seconds: float, *, episodes=None, latency_periods: int = 0, drive: str = "encoders") -> Windows:
    """The first ``seconds`` of every episode of ``store`` (or of those in ``episodes``) that starts at rest
    and lasts that long; the recorded tip is taken ``latency_periods`` rows later (the camera's lag), the
    capstans are driven as ``drive`` says (:data:`DRIVES`).

    Raises:
        ValueError: the store is not the arm's, or no episode qualifies (one line saying why).
    """
    if store.robot != "arm":
        raise ValueError(f"the store holds robot {store.robot!r}; calibrate arm needs the arm's episodes")
    if drive not in DRIVES:
        raise ValueError(f"drive = {drive!r}; choose one of {DRIVES}")
    indices = range(len(store)) if episodes is None else episodes
    acts, tips, used, dt = [], [], [], None
    for i in indices:
        ep = store.episode(i)
        dt = ep.dt if dt is None else dt
        rows = round(seconds / ep.dt)
        if not starts_at_rest(ep) or len(ep) < rows + 1 + latency_periods:
            continue
        drives = ep.act[:rows] if drive == "commands" else ep.obs[1 : rows + 1, CAPSTAN_COLUMNS]
        acts.append(drives.astype(np.float64))
        tips.append(ep.obs[latency_periods : latency_periods + rows + 1, :3].astype(np.float64))
        used.append(ep.index)
    if not used:
        raise ValueError(
            f"no episode of the store starts at rest and lasts {seconds:g} s (+ {latency_periods} periods of latency)"
        )
    return Windows(np.stack(acts), np.stack(tips), float(dt), tuple(used))


REST_STEP = 1e-3
"""Relative step of the central difference that adds E's host-side terms to the tape's gradient."""


def _values(x: np.ndarray) -> dict:
    """Model overrides of a parameter vector in :data:`PARAMETERS` order."""
    return {"youngs_modulus": x[0], "damping_constant": x[1], "tendon_slack": np.asarray(x[2:6], float)[None]}


def _arm(config: RodArmConfig, youngs_modulus: float) -> RodArmConfig:
    """``config`` with Young's modulus ``youngs_modulus`` (its rest shape and tendon path follow from E: the
    rod compressed by 4 T_pre / EA, :meth:`softsim.arm.model.Model.straight_configuration`; a per-world
    override of E gives the same arm, the config keeps one model per candidate)."""
    return dataclasses.replace(config, youngs_modulus=float(youngs_modulus))


def _solver_dt(config: RodArmConfig, period: float) -> tuple[int, float]:
    """Substeps and step of a control period: the base arm's default step (one step for every E, so that the
    loss is smooth in E), checked against the stiffest arm searched (:data:`BOUNDS`)."""
    substeps = max(1, math.ceil(period / config.default_dt - 1e-9))
    dt = period / substeps
    _arm(config, BOUNDS["youngs_modulus"][1]).check_dt(dt)
    return substeps, dt


def simulate_tips(x, act: np.ndarray, dt: float, *, config: RodArmConfig | None = None) -> np.ndarray:
    """The true tip (W, R + 1, 3) [m] of arms with parameters ``x`` driven by ``act`` (W, R, 4) from rest
    (the arm plant, no camera)."""
    from softsim.arm.plant import ArmPlant

    config = config or RodArmConfig()
    x = np.asarray(x, float)
    plant = ArmPlant(
        _arm(config, x[0]),
        world_count=act.shape[0],
        control_dt=dt,
        dt=_solver_dt(config, dt)[1],
        parameters=_values(x),
        max_tip_speed=None,
        device="cpu",
    )
    tips = [plant.reset()[:, :3]]
    for k in range(act.shape[1]):
        tips.append(plant.step(act[:, k])[:, :3])
    return np.stack(tips, axis=1)


def prediction_error(x, windows: Windows, *, config: RodArmConfig | None = None) -> float:
    """Tip RMSE [m] of the simulation with parameters ``x`` against the recorded windows."""
    tips = simulate_tips(x, windows.act, windows.dt, config=config)
    return float(np.sqrt(np.mean(np.sum((tips - windows.tip) ** 2, axis=-1))))


def _kernels():
    wp = warp()

    @wp.kernel
    def tip_error(
        x: wp.array2d(dtype=wp.vec3d),
        recorded: wp.array(dtype=wp.vec3d),
        scale: wp.float64,
        loss: wp.array(dtype=wp.float64),
    ):
        w = wp.tid()
        d = x[w, x.shape[1] - 1] - recorded[w]
        wp.atomic_add(loss, 0, scale * wp.dot(d, d))

    return tip_error


_TIP_ERROR = None


def window_loss(x, windows: Windows, *, config: RodArmConfig | None = None, gradient: bool = True, rest_youngs=None):
    """``(loss, d loss / d x)``: the mean squared tip error [m^2] over the windows' periods, and its gradient
    with respect to :data:`PARAMETERS` (None when ``gradient`` is False).

    The gradient comes from ``wp.Tape`` through the rod's stiffness, damping and slack arrays; E also sets
    the rest shape and the tendons' rest path on the host (:meth:`softsim.arm.model.Model.from_config`),
    which the tape does not see: that term is added by a central difference of two forward runs in which
    only it moves (``rest_youngs``: the E whose rest shape and path those two take, the stiffness staying at
    ``x``'s).
    """
    global _TIP_ERROR
    from softsim.arm.model import Model
    from softsim.arm.solver import Solver

    wp = warp()
    if _TIP_ERROR is None:
        _TIP_ERROR = _kernels()
    config = config or RodArmConfig()
    x = np.asarray(x, dtype=np.float64)
    w, periods = windows.act.shape[:2]
    substeps, dt = _solver_dt(config, windows.dt)
    arm = _arm(config, x[0])
    model = Model.from_config(arm, world_count=w, device="cpu", **_values(x))
    if rest_youngs is not None:  # the rest shape and path of another E, the rest of the arm at x's
        rest = Model.from_config(_arm(config, rest_youngs), device="cpu")
        model.params.rest_path_offset = rest.params.rest_path_offset
        model.rest_path_length = rest.rest_path_length
    tracked = ("shear_matrix", "bend_matrix", "translational_damping", "rotational_damping", "tendon_slack")
    if gradient:
        for name in tracked:  # a struct holds its arrays' gradient pointers as they were when assigned
            getattr(model.params, name).requires_grad = True
            setattr(model.params, name, getattr(model.params, name))
    solver = Solver(model, differentiable=gradient, mode="staged" if gradient else None)
    loss = wp.zeros(1, dtype=wp.float64, requires_grad=gradient)
    scale = 1.0 / (w * periods)
    recorded = [wp.array(windows.tip[:, k + 1], dtype=wp.vec3d, device="cpu") for k in range(periods)]
    controls = []  # every period's command array, alive until the backward pass reads it
    state = model.state(requires_grad=gradient)
    tape = wp.Tape() if gradient else None
    with tape if gradient else contextlib.nullcontext():
        for k in range(periods):
            control = model.control()
            model.set_commands(control, windows.act[:, k])
            controls.append(control)
            for _ in range(substeps if gradient else 1):
                nxt = model.state(requires_grad=gradient)
                solver.step(model, state, nxt, control, dt, 1 if gradient else substeps)
                state = nxt
            wp.launch(_TIP_ERROR, dim=w, inputs=[state.node_position, recorded[k], scale], outputs=[loss], device="cpu")
    value = float(loss.numpy()[0])
    if not math.isfinite(value):
        raise FloatingPointError(f"the tip error is {value} at parameters {dict(zip(PARAMETERS, x, strict=True))}")
    if not gradient:
        return value, None
    tape.backward(loss)
    p = model.params
    s_unit = np.asarray(arm.shear_matrix) / arm.youngs_modulus
    b_unit = np.asarray(arm.bend_matrix) / arm.youngs_modulus
    d_e = float((p.shear_matrix.grad.numpy() * s_unit).sum() + (p.bend_matrix.grad.numpy() * b_unit).sum())
    d_c = float(p.translational_damping.grad.numpy().sum() + p.rotational_damping.grad.numpy().sum())
    d_slack = p.tendon_slack.grad.numpy().astype(np.float64).sum(axis=0)
    tape.zero()
    h = REST_STEP * x[0]
    up, down = (window_loss(x, windows, config=config, gradient=False, rest_youngs=x[0] + s)[0] for s in (h, -h))
    d_e += (up - down) / (2 * h)
    return value, np.array([d_e, d_c, *d_slack])


def best_latency(
    x, store, seconds: float, *, episodes=None, most: int = 5, config=None, drive: str = "encoders"
) -> int:
    """The camera lag in whole periods (0 to ``most``) that best aligns the simulation at ``x`` with the
    recorded tip of the store's windows (lags for which no episode is long enough are not tried).

    Caveat: the windows differ from lag to lag where episodes are barely longer than the window."""
    errors = []
    for lag in range(most + 1):
        try:
            windows = load_windows(store, seconds, episodes=episodes, latency_periods=lag, drive=drive)
        except ValueError:  # no episode is that much longer than the window
            if lag == 0:
                raise
            break
        errors.append(prediction_error(x, windows, config=config))
    return int(np.argmin(errors))


def calibrate(
    store,
    *,
    window: float = 0.4,
    start: dict | None = None,
    fit_episodes=None,
    latency_periods: int | None = None,
    fit=PARAMETERS,
    max_iterations: int = 30,
    config: RodArmConfig | None = None,
    drive: str = "encoders",
    progress: bool = True,
) -> dict:
    """Fit :data:`PARAMETERS` to the recorded windows of ``store`` (module docstring).

    Args:
        store: a dataset store of the arm (recorded episodes).
        window: length of each window from rest [s].
        start: starting values by name (default: the default arm, no slack).
        fit_episodes: store indices to fit on (default: all).
        latency_periods: the camera's lag in control periods; None: found by :func:`best_latency`.
        fit: the names of :data:`PARAMETERS` to fit; the others stay at their starting values.
        max_iterations: L-BFGS-B iterations.
        config: the arm's geometry and everything not fitted.
        drive: what drives the simulated capstans (:data:`DRIVES`).
        progress: a bar of loss evaluations.

    Returns:
        ``{"parameters": {name: value}, "at_bound": [names], "latency_periods", "loss_start", "loss",
        "evaluations", "trace", "windows"}``; ``trace`` holds ``[loss, *parameters]`` of every evaluation.
    """
    from scipy.optimize import minimize
    from tqdm import tqdm

    config = config or RodArmConfig()
    start = {
        "youngs_modulus": config.youngs_modulus,
        "damping_constant": config.damping_constant,
        **{f"tendon_slack_{k}": float(s) for k, s in enumerate(config.tendon_slack)},
        **(start or {}),
    }
    unknown = (set(start) | set(fit)) - set(PARAMETERS)
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)}; calibrated: {', '.join(PARAMETERS)}")
    low = np.array([BOUNDS[n][0] for n in PARAMETERS])
    high = np.array([BOUNDS[n][1] for n in PARAMETERS])
    x0 = np.array([start[n] for n in PARAMETERS], dtype=np.float64)
    if ((x0 < low) | (x0 > high)).any():
        raise ValueError(f"a starting value is outside BOUNDS: {dict(zip(PARAMETERS, x0, strict=True))}")
    if latency_periods is None:
        latency_periods = best_latency(x0, store, window, episodes=fit_episodes, config=config, drive=drive)
    windows = load_windows(store, window, episodes=fit_episodes, latency_periods=latency_periods, drive=drive)
    span = high - low
    free = np.array([n in fit for n in PARAMETERS])
    z0 = (x0 - low) / span
    history, trace = [], []
    with tqdm(desc="calibrate arm", unit="eval", disable=not progress) as bar:

        def objective(zf):
            z = z0.copy()
            z[free] = zf
            x = low + z * span
            value, grad = window_loss(x, windows, config=config)
            history.append(value)
            trace.append([value, *x.tolist()])
            bar.set_postfix(tip_rmse_mm=f"{1e3 * math.sqrt(value):.3f}", E=f"{x[0]:.4g}", c=f"{x[1]:.3g}")
            bar.update(1)
            return value / history[0], (grad * span)[free] / history[0]

        result = minimize(
            objective,
            z0[free],
            jac=True,
            method="L-BFGS-B",
            bounds=[(0.0, 1.0)] * int(free.sum()),
            options={"maxiter": max_iterations, "ftol": FTOL},
        )
    z = z0.copy()
    z[free] = np.clip(result.x, 0.0, 1.0)
    x = low + z * span
    at_bound = [n for n, zi, f in zip(PARAMETERS, z, free, strict=True) if f and (zi <= 1e-6 or zi >= 1 - 1e-6)]
    return {
        "parameters": {n: float(v) for n, v in zip(PARAMETERS, x, strict=True)},
        "at_bound": at_bound,
        "latency_periods": int(latency_periods),
        "loss_start": history[0],
        "loss": float(result.fun * history[0]),
        "evaluations": len(history),
        "trace": trace,
        "windows": len(windows.episodes),
    }


def episodes_from_rest(store, seconds: float) -> list[int]:
    """Indices of the episodes that start at rest and last ``seconds``."""
    out = []
    for i in range(len(store)):
        ep = store.episode(i)
        if starts_at_rest(ep) and len(ep) > round(seconds / ep.dt):
            out.append(i)
    return out


def held_out_errors(store, episodes, result: dict, seconds: float) -> dict:
    """``{"prediction_error_1s_m": {"before", "after"}}``: the tip RMSE [m] over the first ``seconds`` of the
    held-out ``episodes`` of the default arm and of the fitted one (``result`` of :func:`calibrate`)."""
    windows = load_windows(store, seconds, episodes=episodes, latency_periods=result["latency_periods"])
    start = [RodArmConfig().youngs_modulus, RodArmConfig().damping_constant, *RodArmConfig().tendon_slack]
    after = [result["parameters"][n] for n in PARAMETERS]
    return {
        "prediction_error_1s_m": {"before": prediction_error(start, windows), "after": prediction_error(after, windows)}
    }


def _fit(store, *, window: float, fit_episodes, latency, max_iterations: int) -> dict:
    return calibrate(
        store, window=window, fit_episodes=fit_episodes, latency_periods=latency, max_iterations=max_iterations
    )


CALIBRATION = Calibration(
    robot="arm",
    window=0.4,
    iterations=30,
    usable=episodes_from_rest,
    fit=_fit,
    check=held_out_errors,
    error="tip RMSE",
)
"""The arm's calibration for ``softsim calibrate arm`` (:mod:`softsim.calibrate`)."""
