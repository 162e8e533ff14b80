"""Cyclic degradation of the tendon arm: stiffness damage and tendon slack growth (models.md 1.6).

After ``N`` full load cycles the arm is the nominal arm with

- a softer equivalent rod, ``E(N) = E0 (1 - D(N))`` (hence ``EA``, ``EI``, ``GJ`` and ``alpha_c G A``, which
  the rod derives from ``E`` at a fixed Poisson ratio), with the damage
  ``D(N) = D_M (1 - exp(-N / N_M)) + beta_F N + D_F (s((N - N_f) / w) - s(-N_f / w))``,
  ``s(x) = 1 / (1 + exp(-x))``;
- longer tendons, ``delta(N) = delta_c ln(1 + N / N_c)`` added to each tendon's slack;
- by default the same damping ratio ``zeta_1`` (models.md gives no damping law for the softened TPU), so
  the damper rate ``nu = 2 zeta_1 omega_1`` follows the first mode, ``sqrt(1 - D)``; the ``[guess]`` knob
  ``FatigueConfig.damping_change_per_damage`` scales ``zeta_1`` by ``1 + c_zeta D``.

The three damage terms are the initial Mullins-type softening of AM TPU [Cassino], the slow long-term loss
measured on a TPU gyroid [Pavia], and a scenario term: the emulated failure (interlayer damage, anchor and
guide wear) that the 3000-cycle scenario asks for. models.md 1.6 writes the last term without the
``- s(-N_f / w)``; that form is ``D_F / (1 + e^10)``, about 4.5e-5 ``D_F``, above zero at ``N = 0``. Here its
value at ``N = 0`` is subtracted, so that ``D(0) = 0`` exactly and the arm at cycle 0 is the nominal arm bit
for bit; the term then rises to ``D_F (1 - s(-N_f / w))`` instead of ``D_F``, the same to 5e-5 ``D_F``.

Everything is in closed form in ``N``: nothing is simulated cycle by cycle. :func:`fatigued` applies the laws
to a :class:`~softsim.arm.config.RodArmConfig`, :func:`fatigued_parameters` to one trial's per-world
parameter draw (``{"youngs_modulus", "damping_constant", "tendon_slack"}``), and :func:`cycle_count` counts
the cycles of a recorded tension history with the Schmitt trigger of models.md 1.6.

Not modelled: the permanent set ``kappa0 <- kappa0 + eta_set <kappa>`` per cycle (models.md 1.6,
[Bartolomé 2013]), because :class:`~softsim.arm.config.RodArmConfig` has no rest-curvature field (the model
builds a straight rest shape); the amplitude weighting ``dN_eff = (d kappa / d kappa_ref)^m`` of the counted
cycles; per-tendon cycle counts (one ``N`` for the whole arm); and conditioning that stiffens the TPU
instead [Scetta] (a negative ``D``).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace

import numpy as np

from softsim.arm.config import RodArmConfig
from softsim.params import check_nonnegative, check_positive, check_scalar

CYCLE_RISE_FRACTION = 0.5
"""A cycle is counted when a tendon's tension rises above this fraction of ``t_max``. models.md 1.6."""
CYCLE_DROP_FRACTION = 0.1
"""A rise counts only after the tension has dropped below this fraction of ``t_max`` (the trigger's re-arm
level). models.md 1.6."""


@dataclass(frozen=True, kw_only=True)
class FatigueConfig:
    """Parameters of the damage and slack laws of models.md 1.6 (cycle counts are full load cycles).

    The defaults are the scenario's: 3000 cycles soften the arm by ``D(3000) = 0.126`` and add 1.72 mm of
    slack to each tendon. ``[guess]`` marks the engineering guesses of models.md, to calibrate against the
    real arm.
    """

    mullins_damage: float = 0.05
    """D_M, the damage of the initial Mullins-type softening [1]: 0.05. [guess] after [Cassino], models.md 1.6."""
    mullins_cycles: float = 20.0
    """N_M, the cycle count over which the initial softening settles [cycles]: 20. [guess], models.md 1.6."""
    damage_per_cycle: float = 4.0e-7
    """beta_F, the long-term damage rate [1/cycle]: 4e-7, from the 4 % load loss per 1e5 cycles of a TPU
    gyroid at 2 Hz. [Pavia], models.md 1.6."""
    failure_damage: float = 0.15
    """D_F, the damage of the emulated failure (interlayer damage, anchor and guide wear) [1]: 0.15, the
    lower end of the scenario's 0.15-0.30. [guess], models.md 1.6."""
    failure_cycles: float = 3000.0
    """N_f, the cycle count at the middle of the failure's rise [cycles]: 3000. [guess], models.md 1.6."""
    failure_width: float = 300.0
    """w, the logistic width of the failure's rise [cycles]: 300 (10 % to 90 % over 1318 cycles). [guess],
    models.md 1.6."""
    creep_slack: float = 5.0e-4
    """delta_c, the scale of the tendon slack growth [m]: 0.5 mm, so delta(3000) = 0.5 mm ln 31 = 1.72 mm,
    inside models.md's 1-3 mm. [guess], models.md 1.6."""
    creep_cycles: float = 100.0
    """N_c, the cycle count at which the slack growth turns logarithmic [cycles]: 100. [guess], models.md 1.6."""
    damping_change_per_damage: float = 0.0
    """c_zeta, the relative change of the damping ratio per unit damage [1]: zeta_1(N) = zeta_1 (1 + c_zeta
    D(N)). 0 keeps the TPU's damping ratio (its loss factor) as it is: models.md gives no law for the
    damping of a softened arm. [guess], a knob for scenarios."""

    def __post_init__(self):
        for name, unit in (("mullins_damage", "1"), ("failure_damage", "1")):
            check_scalar(name, getattr(self, name), unit, low=0.0, high=1.0)
        for name in ("mullins_cycles", "failure_width", "creep_cycles"):
            check_positive(name, getattr(self, name), "cycles")
        check_nonnegative("failure_cycles", self.failure_cycles, "cycles")
        check_nonnegative("damage_per_cycle", self.damage_per_cycle, "1/cycle")
        check_nonnegative("creep_slack", self.creep_slack, "m")
        # zeta_1 (1 + c D) must stay >= 0 for every D in [0, 1).
        check_scalar("damping_change_per_damage", self.damping_change_per_damage, "1", low=-1.0)
        if not self.mullins_damage + self.failure_damage < 1.0:
            raise ValueError(
                f"mullins_damage + failure_damage = {self.mullins_damage} + {self.failure_damage} must be < 1: "
                f"their damage alone would leave the arm no stiffness"
            )


_TENDON_COUNT = len(RodArmConfig().tendon_slack)  # softsim.arm.kernels.TENDON_COUNT, without importing Warp

DEFAULT_FATIGUE = FatigueConfig()
"""The default laws: the 3000-cycle scenario of models.md 1.6."""


def _check_cycles(cycles, name: str = "cycles"):
    """``cycles`` as a float (a real number) or a float64 array (array-like), finite and >= 0."""
    if isinstance(cycles, bool | np.bool_):
        raise ValueError(f"{name} = {cycles!r} must be a number of cycles >= 0, not a bool")
    if isinstance(cycles, numbers.Real):
        n = float(cycles)
        if not math.isfinite(n) or n < 0.0:
            raise ValueError(f"{name} = {cycles!r} must be >= 0 and finite (a count of full load cycles)")
        return n
    a = np.asarray(cycles)
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be a real number or an array of them, got {cycles!r}")
    a = a.astype(np.float64)
    bad = ~np.isfinite(a) | (a < 0.0)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name}[{', '.join(map(str, idx))}] = {float(a[idx])!r} must be >= 0 and finite "
            f"(a count of full load cycles)"
        )
    return a


def _logistic(x):
    """1 / (1 + exp(-x)) without overflow for large |x|."""
    e = np.exp(-np.abs(x))
    return np.where(x >= 0.0, 1.0 / (1.0 + e), e / (1.0 + e))


def _out(value, cycles):
    """A float for a scalar ``cycles``, else the array."""
    return float(value) if isinstance(cycles, float) else value


def modulus_damage(cycles, config: FatigueConfig = DEFAULT_FATIGUE):
    """The stiffness damage D(N) after ``cycles`` full cycles [1]: E(N) = E0 (1 - D(N)) (models.md 1.6).

    Args:
        cycles: N, a real number or an array of them, finite and >= 0 [cycles].
        config: the law's parameters.

    Returns:
        D(N), a float for a scalar ``cycles``, else an array of its shape. ``D(0) = 0`` exactly; D does not
        decrease with N.

    Raises:
        ValueError: ``cycles`` is negative, not finite, a bool, or not a number.
    """
    n = _check_cycles(cycles)
    c = config
    softening = -c.mullins_damage * np.expm1(-n / c.mullins_cycles)
    wear = c.damage_per_cycle * n
    onset = _logistic(-c.failure_cycles / c.failure_width)  # the logistic's value at N = 0
    failure = c.failure_damage * (_logistic((n - c.failure_cycles) / c.failure_width) - onset)
    return _out(softening + wear + failure, n)


def slack_growth(cycles, config: FatigueConfig = DEFAULT_FATIGUE):
    """The slack delta(N) = delta_c ln(1 + N / N_c) each tendon gains over ``cycles`` full cycles [m] (models.md 1.6).

    Args:
        cycles: N, a real number or an array of them, finite and >= 0 [cycles].
        config: the law's parameters.

    Returns:
        delta(N) [m], a float for a scalar ``cycles``, else an array of its shape; 0 at N = 0.

    Raises:
        ValueError: ``cycles`` is negative, not finite, a bool, or not a number.
    """
    n = _check_cycles(cycles)
    return _out(config.creep_slack * np.log1p(n / config.creep_cycles), n)


def _factors(cycles, config: FatigueConfig) -> tuple[float, float, float]:
    """(modulus factor 1 - D, damping-ratio factor 1 + c_zeta D, added slack [m]) after ``cycles``."""
    n = _check_cycles(cycles)
    if not isinstance(n, float):
        raise ValueError(f"cycles = {cycles!r} must be a real number >= 0: one arm has one count of full load cycles")
    d = modulus_damage(n, config)
    if not d < 1.0:
        raise ValueError(
            f"cycles = {cycles!r} gives the damage D = {d:.4g} >= 1: the arm would have no stiffness left "
            f"(damage_per_cycle = {config.damage_per_cycle} 1/cycle)"
        )
    return 1.0 - d, 1.0 + config.damping_change_per_damage * d, slack_growth(n, config)


def fatigued(arm: RodArmConfig, cycles, config: FatigueConfig = DEFAULT_FATIGUE) -> RodArmConfig:
    """The arm after ``cycles`` full load cycles, in closed form (models.md 1.6).

    ``youngs_modulus`` becomes ``E (1 - D(N))``, ``damping_ratio`` becomes ``zeta_1 (1 + c_zeta D(N))``
    (unchanged at the default ``c_zeta = 0``; the damper rate ``damping_constant = 2 zeta_1 omega_1`` then
    follows the softened first mode, a factor ``sqrt(1 - D)``), and ``delta(N)`` is added to each entry of
    ``tendon_slack``. Every other field is kept. At ``cycles = 0`` the result equals ``arm``.

    A model built from the result (``Model.from_config``) sets its tendons' free lengths so that the
    straight rod carries the pretension under the *softened* ``EA`` (docs/rod.md, item 3): the worn rod
    with re-tensioned tendons, whose free lengths are ``4 T_pre L (1 / EA_N - 1 / EA_0)`` shorter than the
    nominal arm's (0.25 mm at 3000 cycles) on top of the slack growth. A nominal arm's model given
    :func:`fatigued_parameters` as per-world values keeps the nominal free lengths instead, as a worn arm
    keeps its tendons; that is the form a fatigue scene uses (docs/rod.md, "Fatigue", compares the two).

    Args:
        arm: the nominal arm.
        cycles: N, a real number (int or float, not bool), finite and >= 0 [cycles].
        config: the laws' parameters.

    Raises:
        ValueError: ``cycles`` is not such a number, or the damage it gives reaches 1.
    """
    modulus, damping, slack = _factors(cycles, config)
    return replace(
        arm,
        youngs_modulus=arm.youngs_modulus * modulus,
        damping_ratio=arm.damping_ratio * damping,
        tendon_slack=tuple(s + slack for s in arm.tendon_slack),
    )


def fatigued_parameters(parameters: dict, cycles, config: FatigueConfig = DEFAULT_FATIGUE) -> dict:
    """One trial's per-world parameters after ``cycles`` full load cycles (the transformation of :func:`fatigued`).

    ``parameters`` is a draw like the arm scenes' ``draw_trial_parameters``: ``{"youngs_modulus": Pa,
    "damping_constant": 1/s, "tendon_slack": 4 values in m}``. The result has the same keys, with
    ``youngs_modulus x (1 - D)``, ``damping_constant x sqrt(1 - D) (1 + c_zeta D)`` (the damping ratio's change
    times the first mode's, ``omega_1 ~ sqrt(E)``, as in :func:`fatigued`) and ``delta(N)`` added to each
    slack (a list). Other keys are copied unchanged. ``parameters`` is not modified.

    Passed as per-world values to a model of the nominal arm, the result keeps that arm's tendon free
    lengths: only the slack growth lengthens them (see :func:`fatigued` for the difference).

    Args:
        parameters: the trial's draw.
        cycles: N, a real number (int or float, not bool), finite and >= 0 [cycles].
        config: the laws' parameters.

    Raises:
        ValueError: a key is missing, a value is out of range (``youngs_modulus`` > 0, ``damping_constant``
            >= 0, four ``tendon_slack`` values >= 0), or ``cycles`` is refused as by :func:`fatigued`.
    """
    missing = [k for k in ("youngs_modulus", "damping_constant", "tendon_slack") if k not in parameters]
    if missing:
        raise ValueError(f"parameters lacks {missing}; expected youngs_modulus, damping_constant and tendon_slack")
    youngs = check_positive("parameters['youngs_modulus']", parameters["youngs_modulus"], "Pa")
    damping_constant = check_nonnegative("parameters['damping_constant']", parameters["damping_constant"], "1/s")
    try:
        slack_in = list(parameters["tendon_slack"])
    except TypeError:
        raise ValueError(
            f"parameters['tendon_slack'] must be 4 values [m], got {parameters['tendon_slack']!r}"
        ) from None
    if len(slack_in) != _TENDON_COUNT:
        raise ValueError(f"parameters['tendon_slack'] must have {_TENDON_COUNT} components, got {len(slack_in)}")
    slack_in = [check_nonnegative(f"parameters['tendon_slack'][{i}]", s, "m") for i, s in enumerate(slack_in)]
    modulus, damping, slack = _factors(cycles, config)
    out = dict(parameters)
    out["youngs_modulus"] = youngs * modulus
    out["damping_constant"] = damping_constant * math.sqrt(modulus) * damping
    out["tendon_slack"] = [s + slack for s in slack_in]
    return out


def cycle_count(tension_history, t_max: float) -> np.ndarray:
    """Full load cycles per tendon in a tension history, by the Schmitt trigger of models.md 1.6.

    A cycle is counted each time a tendon's tension rises above ``CYCLE_RISE_FRACTION x t_max`` after having
    dropped below ``CYCLE_DROP_FRACTION x t_max``; a history that starts below the drop level counts its
    first rise. Excursions between the two levels count nothing (the trigger's hysteresis), and cycles are
    not weighted by amplitude.

    Args:
        tension_history: tensions [N], shape (T, K): T samples of K tendons (K = 4 on the arm).
        t_max: the tendon's largest working tension T_max [N] (models.md 1.4: 20 N nominal).

    Returns:
        Counts, shape (K,), integers.

    Raises:
        ValueError: ``tension_history`` is not 2-D or has a non-finite value, or ``t_max`` is not positive.
    """
    t_max = check_positive("t_max", t_max, "N")
    t = np.asarray(tension_history, dtype=np.float64)
    if t.ndim != 2:
        raise ValueError(f"tension_history must have shape (T, K), got {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError("tension_history has a non-finite value")
    counts = np.zeros(t.shape[1], dtype=np.int64)
    for k in range(t.shape[1]):
        high = t[:, k] > CYCLE_RISE_FRACTION * t_max
        low = t[:, k] < CYCLE_DROP_FRACTION * t_max
        events = high[high | low]  # True: above the rise level, False: below the drop level
        counts[k] = int(np.count_nonzero(events[1:] & ~events[:-1]))
    return counts


__all__ = [
    "CYCLE_DROP_FRACTION",
    "CYCLE_RISE_FRACTION",
    "DEFAULT_FATIGUE",
    "FatigueConfig",
    "cycle_count",
    "fatigued",
    "fatigued_parameters",
    "modulus_damage",
    "slack_growth",
]
