"""Stimulation limits and train encoding of the stimulator backpack, shared by host and device.

A :class:`StimTrain` (physical units, Intan's parameter names, research/bridges.md 4.1) becomes an
:class:`EncodedTrain` (integer wire units and DAC codes) through :func:`encode_train`, which checks every
limit of :class:`StimLimits` that does not depend on history; :class:`TrainHistory` checks the rest
(one train at a time, rest per channel, the duty budget). The host bridge (:mod:`bridges.backpack`)
runs both before it sends; the emulated firmware (:mod:`bridges.emulators.backpack`) checks the same
limits again with its own integer code. A value over a limit raises
:class:`~bridges.errors.LimitViolation` naming the limit; nothing is clamped. docs/bridges.md, "Limits",
has the table with the sources.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from bridges.errors import ConfigError, LimitViolation

# ---- the chip ------------------------------------------------------------------------------------------
RHS2116_STEP_SIZES_NA = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000)
"""Stimulation current step sizes of the RHS2116 [nA]: 10, 20, 50, 100, 200, 500 nA, 1, 2, 5, 10 uA,
one global setting for the chip (bridges.md 4.1, from Intan-RHX's ``StimStepSize`` table)."""

RHS2116_MAX_CODE = 255
"""Largest per-phase magnitude code: 8 bits, so 255 steps (2.55 mA at the 10 uA step; bridges.md 4.1)."""

HARD_AMPLITUDE_CEILING_UA = 500.0
"""No configuration may raise the amplitude cap above this [uA] (bridges.md 4.2: hard ceiling 500 uA,
far below the chip's 2550 uA)."""

HARD_TRAIN_LENGTH_CEILING_S = 2.0
"""No configuration may allow longer trains than this [s] (bridges.md 4.2: hard cap 2 s)."""

PHASE_WIDTH_CEILING_US = 5000
"""Longest phase Intan's software offers [us] (bridges.md 4.1: first and second phase 0-5000 us)."""


# ---- wire units ----------------------------------------------------------------------------------------
class Polarity(IntEnum):
    """Which phase of each biphasic pulse comes first."""

    CATHODIC_FIRST = 0
    """Negative phase first (Intan's default, bridges.md 4.1)."""
    ANODIC_FIRST = 1
    """Positive phase first."""


STIM_TRAIN_BODY = struct.Struct("<HBBIHIHII")
"""STIM_TRAIN: train_id u16, channel u8, polarity u8, first_amplitude_na u32, first_width_us u16,
second_amplitude_na u32, second_width_us u16, frequency_mhz u32, train_length_ms u32."""


# ---- limits --------------------------------------------------------------------------------------------
def _exact_int(name: str, value: float, scale: float, unit: str) -> int:
    scaled = value * scale
    n = round(scaled)
    if not math.isclose(scaled, n, rel_tol=1e-9, abs_tol=1e-9):
        raise ConfigError(f"{name} = {value!r} {unit} must be a whole number of 1/{scale:g} {unit}")
    return int(n)


@dataclass(frozen=True, kw_only=True)
class StimLimits:
    """Safety limits of the stimulator, enforced by the host before sending and by the device again.

    Sources: bridges.md section 4 (4.1 the chip, 4.2 the proposed limits: guesses, meant to be capped in
    code and re-checked in firmware), ``[brief]`` the paper the project implements, ``[choice]`` ours.
    The defaults suit the paper's protocol (40-160 uA, 50 Hz, 0.5 s trains, models.md 3.1).

    Raises:
        ConfigError: naming the field, on a value outside its hard bounds or not representable on the
            wire (whole nA, us, mHz, ms).
    """

    amplitude_cap_ua: float = 200.0
    """Experiment cap on each phase's amplitude [uA] (bridges.md 4.2: default 200 uA, above the paper's
    40-160 uA); at most :data:`HARD_AMPLITUDE_CEILING_UA`. Limit ``amplitude``: 0 < amplitude <= cap."""
    step_sizes_na: tuple[int, ...] = (1000, 10000)
    """Step sizes the firmware may select [nA]: 1 uA steps (to 255 uA) and 10 uA steps (to 2550 uA)
    [brief]; any subset of :data:`RHS2116_STEP_SIZES_NA` (the chip also offers 10-500 nA, 2 and 5 uA,
    bridges.md 4.1). Limit ``amplitude_step``: both phases' amplitudes are whole multiples of one allowed
    step with at most 255 steps (the step is global to the chip, so both phases share it); the smallest
    such step is used."""
    phase_width_min_us: int = 50
    """Shortest phase [us] (bridges.md 4.2: 50-1000 us). Limit ``phase_width``."""
    phase_width_max_us: int = 1000
    """Longest phase [us] (bridges.md 4.2); at most :data:`PHASE_WIDTH_CEILING_US`. Limit
    ``phase_width``."""
    phase_charge_max_nc: float = 32.0
    """Largest charge of one phase, amplitude x width [nC] (bridges.md 4.2: e.g. 160 uA x 200 us =
    32 nC; the safe value depends on electrode area and material, which are unknown). Limit
    ``phase_charge``, checked in integer DAC codes x step x us."""
    frequency_min_hz: float = 1.0
    """Lowest pulse rate [Hz] (bridges.md 4.2: 1-100 Hz). Limit ``frequency``."""
    frequency_max_hz: float = 100.0
    """Highest pulse rate [Hz] (bridges.md 4.2; the protocol uses 50 Hz). Limit ``frequency``. Limit
    ``pulse_period`` also asks that both phases end before the next pulse (width1 + width2 < 1 / f)
    [choice]."""
    train_length_max_s: float = 1.0
    """Longest train [s] (bridges.md 4.2: 1 s default, hard cap :data:`HARD_TRAIN_LENGTH_CEILING_S`;
    Erickson et al. used 0.5 s trains). Limit ``train_length``: 0 < length <= max."""
    rest_min_s: float = 1.0
    """Shortest rest between the end of one train and the start of the next on the same channel
    (electrode pair) [s] (bridges.md 4.2: 1 s). Limit ``rest``. One train runs at a time on the whole
    backpack (limit ``train_active``) [choice: the chip's step size is global]."""
    duty_window_s: float = 60.0
    """Length of the rolling window of the duty budget [s] (bridges.md 4.2: 60 s)."""
    duty_max_fraction: float = 0.3
    """Largest fraction of any ``duty_window_s`` window spent stimulating, on all channels together [1]
    (bridges.md 4.2: 30 %; RoboRoach reports adaptation within minutes). Limit ``duty_budget``: checked
    on the window ending where the new train would end, the window of largest use."""

    def __post_init__(self):
        def number(name, low, high, *, low_open=True):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"{name} = {v!r} must be a finite number")
            if (v <= low if low_open else v < low) or v > high:
                raise ConfigError(f"{name} = {v!r} is outside {'(' if low_open else '['}{low}, {high}]")

        number("amplitude_cap_ua", 0.0, HARD_AMPLITUDE_CEILING_UA)
        _exact_int("amplitude_cap_ua", self.amplitude_cap_ua, 1e3, "uA")
        steps = self.step_sizes_na
        if not isinstance(steps, tuple) or not steps or any(s not in RHS2116_STEP_SIZES_NA for s in steps):
            raise ConfigError(f"step_sizes_na = {steps!r} must be a non-empty tuple of {RHS2116_STEP_SIZES_NA} nA")
        for name in ("phase_width_min_us", "phase_width_max_us"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= PHASE_WIDTH_CEILING_US:
                raise ConfigError(f"{name} = {v!r} us must be an integer in 1..{PHASE_WIDTH_CEILING_US}")
        if self.phase_width_min_us > self.phase_width_max_us:
            raise ConfigError("phase_width_min_us must not exceed phase_width_max_us")
        number("phase_charge_max_nc", 0.0, 1e6)
        number("frequency_min_hz", 0.0, 1000.0)
        number("frequency_max_hz", 0.0, 1000.0)
        if self.frequency_min_hz > self.frequency_max_hz:
            raise ConfigError("frequency_min_hz must not exceed frequency_max_hz")
        for name in ("frequency_min_hz", "frequency_max_hz"):
            _exact_int(name, getattr(self, name), 1e3, "Hz")
        number("train_length_max_s", 0.0, HARD_TRAIN_LENGTH_CEILING_S)
        _exact_int("train_length_max_s", self.train_length_max_s, 1e3, "s")
        number("rest_min_s", 0.0, 3600.0, low_open=False)
        number("duty_window_s", 0.0, 86400.0)
        number("duty_max_fraction", 0.0, 1.0)
        for name in ("rest_min_s", "duty_window_s"):
            _exact_int(name, getattr(self, name), 1e3, "s")
        if self.duty_max_fraction * self.duty_window_s < self.train_length_max_s:
            raise ConfigError(
                f"duty_max_fraction x duty_window_s = {self.duty_max_fraction * self.duty_window_s:g} s must be "
                f"at least train_length_max_s = {self.train_length_max_s} s"
            )


@dataclass(frozen=True, kw_only=True)
class StimTrain:
    """One train of biphasic current pulses on one electrode pair (Intan's parameter names, bridges.md
    4.1). The second phase defaults to the first (symmetric, charge-balanced pulses)."""

    channel: int
    """Electrode pair, 0..channel_count - 1 (the emulator: 0 left antenna, 1 right antenna, 2 cerci)."""
    amplitude_ua: float
    """First-phase current [uA]."""
    phase_width_us: float
    """First-phase duration [us]."""
    frequency_hz: float
    """Pulse rate [Hz]."""
    train_length_s: float
    """Train duration [s]; the device ends the train by itself after it."""
    polarity: Polarity = Polarity.CATHODIC_FIRST
    """Which phase comes first."""
    second_amplitude_ua: float | None = None
    """Second-phase current [uA]; None: the first's."""
    second_phase_width_us: float | None = None
    """Second-phase duration [us]; None: the first's."""

    def __post_init__(self):
        if isinstance(self.channel, bool) or not isinstance(self.channel, int):
            raise ValueError(f"channel = {self.channel!r} must be an integer")
        try:
            object.__setattr__(self, "polarity", Polarity(self.polarity))
        except ValueError:
            raise ValueError(f"polarity = {self.polarity!r} must be one of {[p.name for p in Polarity]}") from None
        for name in ("amplitude_ua", "phase_width_us", "frequency_hz", "train_length_s"):
            if isinstance(getattr(self, name), bool) or not isinstance(getattr(self, name), int | float):
                raise ValueError(f"{name} = {getattr(self, name)!r} must be a number")
        for name in ("second_amplitude_ua", "second_phase_width_us"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
                raise ValueError(f"{name} = {v!r} must be a number or None")


@dataclass(frozen=True)
class EncodedTrain:
    """A train as the wire and the chip carry it: integer units and DAC codes."""

    channel: int
    polarity: int
    first_amplitude_na: int
    first_width_us: int
    second_amplitude_na: int
    second_width_us: int
    frequency_mhz: int
    train_length_ms: int
    step_na: int
    """Chip step size chosen [nA]."""
    first_code: int
    """First-phase magnitude in steps (0..255)."""
    second_code: int
    """Second-phase magnitude in steps (0..255)."""

    @property
    def train_length_s(self) -> float:
        """Train duration [s]."""
        return self.train_length_ms / 1000.0

    def body(self, train_id: int) -> bytes:
        """The STIM_TRAIN body (:data:`STIM_TRAIN_BODY`)."""
        return STIM_TRAIN_BODY.pack(
            train_id,
            self.channel,
            self.polarity,
            self.first_amplitude_na,
            self.first_width_us,
            self.second_amplitude_na,
            self.second_width_us,
            self.frequency_mhz,
            self.train_length_ms,
        )


def _wire_int(limit_name: str, value: float, scale: float, unit: str, what: str) -> int:
    scaled = value * scale
    if not math.isfinite(scaled):
        raise LimitViolation(limit_name, value, "a finite number", unit)
    n = round(scaled)
    if not math.isclose(scaled, n, rel_tol=1e-9, abs_tol=1e-9):
        raise LimitViolation(f"{limit_name}_resolution", value, f"whole {what}", unit, "the wire carries whole units")
    return int(n)


def encode_train(train: StimTrain, limits: StimLimits, *, channel_count: int) -> EncodedTrain:
    """Check a train against every limit that does not depend on history and encode it.

    The limits are checked in :data:`bridges.backpack.LIMIT_ORDER` (up to ``train_length``); the first
    one violated is raised. The history-dependent limits (``train_active``, ``rest``, ``duty_budget``)
    are :meth:`TrainHistory.check`'s.

    Raises:
        LimitViolation: naming the limit (a field of :class:`StimLimits`, or ``*_resolution`` for a value
            the wire cannot carry exactly: whole nA, us, mHz and ms).
    """
    if not 0 <= train.channel < channel_count:
        raise LimitViolation("channel", train.channel, f"0..{channel_count - 1}", "", "no such electrode pair")
    a1_ua = train.amplitude_ua
    a2_ua = a1_ua if train.second_amplitude_ua is None else train.second_amplitude_ua
    for a in (a1_ua, a2_ua):
        if not 0.0 < a <= limits.amplitude_cap_ua:
            raise LimitViolation("amplitude", a, limits.amplitude_cap_ua, "uA", "must lie in (0, cap]")
    a1 = _wire_int("amplitude_step", a1_ua, 1e3, "uA", "nA")
    a2 = _wire_int("amplitude_step", a2_ua, 1e3, "uA", "nA")
    step = next(
        (
            s
            for s in sorted(limits.step_sizes_na)
            if a1 % s == 0 and a2 % s == 0 and a1 <= RHS2116_MAX_CODE * s and a2 <= RHS2116_MAX_CODE * s
        ),
        None,
    )
    if step is None:
        steps = ", ".join(f"{s / 1e3:g} uA" for s in sorted(limits.step_sizes_na))
        raise LimitViolation(
            "amplitude_step",
            (a1_ua, a2_ua),
            f"n x step, n <= {RHS2116_MAX_CODE}, one step of {steps}",
            "uA",
            "not representable at one chip step size (bridges.md 4.1)",
        )
    w1_us = train.phase_width_us
    w2_us = w1_us if train.second_phase_width_us is None else train.second_phase_width_us
    widths = []
    for w in (w1_us, w2_us):
        if not limits.phase_width_min_us <= w <= limits.phase_width_max_us:
            raise LimitViolation(
                "phase_width", w, (limits.phase_width_min_us, limits.phase_width_max_us), "us", "outside [min, max]"
            )
        widths.append(_wire_int("phase_width", w, 1.0, "us", "us"))
    w1, w2 = widths
    c1, c2 = a1 // step, a2 // step
    if c1 * w1 != c2 * w2:
        raise LimitViolation(
            "charge_balance", c1 * w1, c2 * w2, "code us", f"phases unbalanced at the {step} nA step (codes {c1}, {c2})"
        )
    charge_fc = max(c1 * w1, c2 * w2) * step
    cap_fc = round(limits.phase_charge_max_nc * 1e6)
    if charge_fc > cap_fc:
        raise LimitViolation("phase_charge", charge_fc / 1e6, limits.phase_charge_max_nc, "nC")
    f = _wire_int("frequency", train.frequency_hz, 1e3, "Hz", "mHz")
    f_min, f_max = round(limits.frequency_min_hz * 1e3), round(limits.frequency_max_hz * 1e3)
    if not f_min <= f <= f_max:
        raise LimitViolation("frequency", train.frequency_hz, (limits.frequency_min_hz, limits.frequency_max_hz), "Hz")
    if (w1 + w2) * f >= 1_000_000_000:
        raise LimitViolation(
            "pulse_period", w1 + w2, 1e6 / train.frequency_hz, "us", "both phases must end before the next pulse"
        )
    length = _wire_int("train_length", train.train_length_s, 1e3, "s", "ms")
    if not 0 < length <= round(limits.train_length_max_s * 1e3):
        raise LimitViolation(
            "train_length", train.train_length_s, limits.train_length_max_s, "s", "must lie in (0, max]"
        )
    return EncodedTrain(
        channel=train.channel,
        polarity=int(train.polarity),
        first_amplitude_na=a1,
        first_width_us=w1,
        second_amplitude_na=a2,
        second_width_us=w2,
        frequency_mhz=f,
        train_length_ms=length,
        step_na=step,
        first_code=c1,
        second_code=c2,
    )


@dataclass
class _TrainSpan:
    train_id: int
    channel: int
    start_s: float
    end_s: float


class TrainHistory:
    """The host's record of the trains it has sent, for ``train_active``, ``rest`` and ``duty_budget``.

    A train counts from the moment it is sent for its whole length, unless a STOP or the device's
    rejection says otherwise: when in doubt (a lost ACK) the host assumes the train ran. The record
    survives device reboots and reconfiguration: the animal does not forget.
    """

    def __init__(self, limits: StimLimits):
        self.limits = limits
        self._spans: list[_TrainSpan] = []

    def check(self, encoded: EncodedTrain, now_s: float) -> None:
        """Raise :class:`~bridges.errors.LimitViolation` if ``encoded`` may not start at ``now_s``."""
        lim = self.limits
        self._prune(now_s)
        for span in self._spans:
            if span.end_s > now_s:
                raise LimitViolation("train_active", now_s, span.end_s, "s", f"train {span.train_id} runs until then")
        last = [s.end_s for s in self._spans if s.channel == encoded.channel]
        if last and now_s - max(last) < lim.rest_min_s:
            raise LimitViolation("rest", now_s - max(last), lim.rest_min_s, "s", f"on channel {encoded.channel}")
        end = now_s + encoded.train_length_s
        start = end - lim.duty_window_s
        used = sum(max(0.0, min(s.end_s, end) - max(s.start_s, start)) for s in self._spans)
        budget = lim.duty_max_fraction * lim.duty_window_s
        if used + encoded.train_length_s > budget + 1e-9:
            raise LimitViolation(
                "duty_budget", used + encoded.train_length_s, budget, "s", f"of stimulation in {lim.duty_window_s} s"
            )

    def add(self, train_id: int, channel: int, start_s: float, length_s: float) -> None:
        """Record a train sent at ``start_s``."""
        self._spans.append(_TrainSpan(train_id, channel, start_s, start_s + length_s))

    def stop(self, now_s: float) -> None:
        """Every train still running ends at ``now_s`` (a STOP was sent, or the device rebooted)."""
        for span in self._spans:
            if span.end_s > now_s:
                span.end_s = max(span.start_s, now_s)

    def discard(self, train_id: int) -> None:
        """Forget a train the device rejected."""
        self._spans = [s for s in self._spans if s.train_id != train_id]

    def _prune(self, now_s: float) -> None:
        keep_after = now_s - max(self.limits.duty_window_s, self.limits.rest_min_s) - HARD_TRAIN_LENGTH_CEILING_S
        self._spans = [s for s in self._spans if s.end_s >= keep_after]
