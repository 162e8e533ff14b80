"""Host side of the cockroach's stimulator backpack: authenticated stimulus trains over UDP.

The backpack carries an Intan RHS2116-class stimulator behind a Wi-Fi board (research/bridges.md 4).
The host sends self-contained, bounded commands: ``STIM_TRAIN`` (one biphasic pulse train on one
electrode pair, which ends by itself) and ``STOP``. Every command is authenticated (HMAC-SHA256 over the
device's boot nonce, a monotonic sequence number and the command bytes, :mod:`bridges.auth`), and every
command is checked against the safety limits of :class:`StimLimits` twice: here before it is sent, and
again, independently, by the device (:mod:`bridges.emulators.backpack` emulates that firmware). A
command over a limit raises :class:`~bridges.errors.LimitViolation` naming the limit; nothing is
clamped.

Wire format (docs/bridges.md has it byte by byte): the frames of :mod:`bridges.framing`, one per UDP
datagram, with the message types of :class:`MsgType` and the bodies of the ``*_BODY`` structs below.

Example::

    key = load_backpack_key()                      # SOFTSIM_BACKPACK_KEY_FILE or SOFTSIM_BACKPACK_KEY
    with BackpackBridge("udp://192.168.4.1:5005", key) as backpack:
        backpack.stimulate(StimTrain(channel=0, amplitude_ua=100, phase_width_us=200,
                                     frequency_hz=50, train_length_s=0.5))
        while True:
            state = backpack.read()                # at least every heartbeat period (0.1 s)
            ...
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum

from bridges.auth import load_key, seal, unseal
from bridges.errors import AuthError, BridgeError, ConfigError, DeviceFault, LifecycleError, LimitViolation, LinkLost
from bridges.framing import PROTOCOL_VERSION, Frame
from bridges.lifecycle import Bridge, LinkConfig, TransportSource

KEY_FILE_VARIABLE = "SOFTSIM_BACKPACK_KEY_FILE"
"""Environment variable naming the file that holds the backpack's key (hex)."""

KEY_VARIABLE = "SOFTSIM_BACKPACK_KEY"
"""Environment variable holding the backpack's key as hex (used when no key file is named)."""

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


# ---- wire format ---------------------------------------------------------------------------------------
class MsgType(IntEnum):
    """Message types of the backpack link. Host to device below 0x80, device to host from 0x80."""

    HELLO = 0x01
    """Host asks for the device's identity. Not authenticated; body: ``challenge[8]``."""
    HEARTBEAT = 0x10
    """Host keeps the link alive (authenticated, empty body); answered by STATUS."""
    STIM_TRAIN = 0x11
    """Host starts one stimulus train (authenticated, :data:`STIM_TRAIN_BODY`); answered by ACK."""
    STOP = 0x12
    """Host stops stimulation at once (authenticated, empty body); answered by ACK."""
    IDENT = 0x81
    """Device identity and boot nonce, answering HELLO (authenticated, :data:`IDENT_BODY`)."""
    STATUS = 0x90
    """Device state, answering HEARTBEAT (authenticated, :data:`STATUS_BODY`)."""
    ACK = 0x91
    """Accept or reject one host message, with the reason (authenticated, :data:`ACK_BODY`)."""


HOST_AUTHENTICATED_TYPES = frozenset({MsgType.HEARTBEAT, MsgType.STIM_TRAIN, MsgType.STOP})
"""Host messages that carry a boot nonce, sequence number and tag."""

DEVICE_TYPES = frozenset({MsgType.IDENT, MsgType.STATUS, MsgType.ACK})
"""Device messages (all authenticated)."""


class Result(IntEnum):
    """The device's verdict on a host message (ACK ``result``); ``reason`` is the name in logs and in
    :class:`~bridges.errors.LimitViolation`. Codes from 16 are limits, in the order they are checked."""

    ACCEPTED = 0
    MALFORMED = 1
    """Wrong body length or an undefined field value (e.g. polarity 2)."""
    UNSIGNED = 2
    """Too short to carry boot nonce, sequence number and tag."""
    BAD_TAG = 3
    """The tag does not match (wrong key, altered bytes)."""
    STALE_NONCE = 4
    """Signed for another boot of the device (before a reboot)."""
    REPLAYED = 5
    """Sequence number not above the last accepted one of this boot."""
    UNKNOWN_TYPE = 6
    """Not a host message type."""
    DEVICE_FAULT = 7
    """The device has a fault; no stimulation until it reboots."""
    CHANNEL = 16
    AMPLITUDE = 17
    AMPLITUDE_STEP = 18
    PHASE_WIDTH = 19
    CHARGE_BALANCE = 20
    PHASE_CHARGE = 21
    FREQUENCY = 22
    PULSE_PERIOD = 23
    TRAIN_LENGTH = 24
    TRAIN_ACTIVE = 25
    REST = 26
    DUTY_BUDGET = 27

    @property
    def reason(self) -> str:
        """Lower-case name, e.g. ``"duty_budget"``."""
        return _REASONS[self]


_REASONS = {r: r.name.lower() for r in Result}

LIMIT_ORDER = tuple(r.reason for r in Result if r >= 16)
"""Limit names in the order both sides check them; the first one violated is reported."""


class Polarity(IntEnum):
    """Which phase of each biphasic pulse comes first."""

    CATHODIC_FIRST = 0
    """Negative phase first (Intan's default, bridges.md 4.1)."""
    ANODIC_FIRST = 1
    """Positive phase first."""


class Fault(IntEnum):
    """Fault a device reports; any but NONE stops stimulation until the device reboots."""

    NONE = 0
    COMPLIANCE = 1
    """The electrode voltage hit the compliance limit (about +-7 V, bridges.md 4.1)."""
    HARDWARE = 2
    """Another hardware fault (supply, stimulator chip)."""


STATUS_STIMULATING = 0x01
"""STATUS ``flags`` bit: a train is running."""

NO_CHANNEL = 0xFF
"""STATUS ``channel`` when no train runs."""

CHALLENGE_BYTES = 8
"""Length of the HELLO challenge that IDENT echoes (freshness of the identity)."""

HELLO_BODY = struct.Struct("<8s")
"""HELLO: challenge[8] (random per handshake)."""
IDENT_BODY = struct.Struct("<8sIBBBIHB")
"""IDENT: challenge[8], device_id u32, firmware major u8, minor u8, channel_count u8, last_host_seq u32
(highest host sequence number accepted in this boot), echo_seq u16 (frame seq of the HELLO), fault u8."""
STIM_TRAIN_BODY = struct.Struct("<HBBIHIHII")
"""STIM_TRAIN: train_id u16, channel u8, polarity u8, first_amplitude_na u32, first_width_us u16,
second_amplitude_na u32, second_width_us u16, frequency_mhz u32, train_length_ms u32."""
STATUS_BODY = struct.Struct("<HBBBHIII")
"""STATUS: echo_seq u16 (frame seq of the HEARTBEAT), flags u8 (:data:`STATUS_STIMULATING`), fault u8,
channel u8 (:data:`NO_CHANNEL` if none), train_id u16, trains_delivered u32, commands_rejected u32
(both since boot), uptime_ms u32 (since boot)."""
ACK_BODY = struct.Struct("<HBIBH")
"""ACK: echo_seq u16 (frame seq of the message), echo_type u8, echo_auth_seq u32 (0 if unreadable),
result u8 (:class:`Result`), train_id u16 (of a STIM_TRAIN, else 0)."""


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

    The limits are checked in :data:`LIMIT_ORDER` (up to ``train_length``); the first one violated is
    raised. The history-dependent limits (``train_active``, ``rest``, ``duty_budget``) are
    :meth:`TrainHistory.check`'s.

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


# ---- the bridge ----------------------------------------------------------------------------------------
def load_backpack_key(*, key_file=None, environ=None) -> bytes:
    """The backpack's key: ``key_file`` (``--key-file``), else :data:`KEY_FILE_VARIABLE`, else
    :data:`KEY_VARIABLE` (hex, 16-64 bytes; generate one with ``python -c "import secrets;
    print(secrets.token_hex(32))"``).

    Raises:
        ConfigError: one line naming the setting, if none is set, the file is missing, or the key is
            malformed.
    """
    return load_key(key_file=key_file, file_variable=KEY_FILE_VARIABLE, key_variable=KEY_VARIABLE, environ=environ)


def _default_link() -> LinkConfig:
    return LinkConfig(heartbeat_period_s=0.1, link_timeout_s=1.0, handshake_timeout_s=1.0)


@dataclass(frozen=True, kw_only=True)
class BackpackConfig:
    """Host-side settings of the backpack bridge."""

    limits: StimLimits = field(default_factory=StimLimits)
    """Limits the host checks before sending (the device checks its own again)."""
    link: LinkConfig = field(default_factory=_default_link)
    """Link timing: 10 Hz heartbeats (bridges.md 4.3 asks 2-5 Hz STATUS; 10 Hz keeps the device's
    0.15 s watchdog fed) [choice], link lost after 1 s without a valid frame [choice]."""
    stop_attempts: int = 3
    """STOP frames :meth:`BackpackBridge.on_error` sends without waiting (UDP may lose one) [choice]."""

    def __post_init__(self):
        if isinstance(self.stop_attempts, bool) or not isinstance(self.stop_attempts, int) or self.stop_attempts < 1:
            raise ConfigError(f"stop_attempts = {self.stop_attempts!r} must be an integer >= 1")


@dataclass(frozen=True)
class DeviceIdentity:
    """What IDENT tells about the backpack."""

    device_id: int
    firmware_version: tuple[int, int]
    channel_count: int
    boot_nonce: int
    fault: Fault

    def describe(self) -> str:
        """One line for a person."""
        return (
            f"device 0x{self.device_id:08X}, firmware {self.firmware_version[0]}.{self.firmware_version[1]}, "
            f"{self.channel_count} channels, boot nonce 0x{self.boot_nonce:08X}, fault {self.fault.name.lower()}"
        )


class BackpackBridge(Bridge):
    """Host bridge of the stimulator backpack.

    Command interfaces (``write``): ``"stim/train"`` (a :class:`StimTrain`) and ``"stim/stop"`` (true).
    State interfaces (``read``): see :meth:`state_interfaces`.

    * ``configure``: HELLO -> IDENT handshake (device identity, boot nonce, last accepted sequence).
    * ``activate``: a fresh handshake (the device may have rebooted while inactive).
    * ``deactivate``: STOP, confirmed by ACK (resent every heartbeat period, :class:`LinkLost` if no
      ACK within the handshake timeout).
    * ``on_error``: :attr:`BackpackConfig.stop_attempts` STOPs without waiting; the device's own
      watchdog ends stimulation anyway once the host's frames stop.
    * A device reboot (an authentic frame under a new boot nonce, or a rejection as stale) makes the
      bridge re-handshake at the next read or write and count the reboot; a train cut by the reboot is
      not resent.
    * A lost STIM_TRAIN is not resent either: a stimulus delivered late is worse than none. ``read()``
      reports which trains the device acknowledged.
    * A device fault (STATUS or IDENT) raises :class:`~bridges.errors.DeviceFault`.

    Args:
        transport: URL (``udp://host:port``), open transport or factory (see
            :data:`~bridges.lifecycle.TransportSource`).
        key: the device's HMAC key (:func:`load_backpack_key`); never from code.
        config: limits and link timing.
        clock: monotonic time source [s].
        challenge: source of random HELLO challenges, ``n -> bytes`` (``os.urandom``; seeded in tests).
        name: how messages name this link.
    """

    device_name = "backpack"

    def __init__(
        self,
        transport: TransportSource,
        key: bytes,
        *,
        config: BackpackConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        challenge: Callable[[int], bytes] = os.urandom,
        name: str | None = None,
    ):
        self.config = config if config is not None else BackpackConfig()
        super().__init__(transport, link=self.config.link, clock=clock, name=name)
        if not isinstance(key, bytes | bytearray) or not key:
            raise ConfigError("the backpack key must be non-empty bytes (see load_backpack_key)")
        self._key = bytes(key)
        self._challenge_source = challenge
        self.history = TrainHistory(self.config.limits)
        """Trains sent, for the host-side rest and duty checks."""
        self.identity: DeviceIdentity | None = None
        """The device's identity from the last handshake."""
        self._nonce: int | None = None
        self._auth_seq = 0
        self._device_seq = 0
        self._challenge: bytes | None = None
        self._rehandshake = False
        self._stop_acked_seq: int | None = None
        self._next_train_id = 1
        self.last_train_id: int | None = None
        """Id of the last train sent."""
        self._status: tuple | None = None
        self.trains_acked = 0
        """Trains the device accepted."""
        self.trains_rejected = 0
        """Trains the device rejected."""
        self.last_rejection: tuple[int, str] | None = None
        """(train_id, reason) of the device's last rejection of a train."""

    # ---- interfaces ------------------------------------------------------------------------------------
    def state_interfaces(self) -> tuple[str, ...]:
        """``stim/active`` (bool), ``stim/channel`` (int, -1 if none), ``stim/train_id``,
        ``stim/trains_acked``, ``stim/trains_rejected``, ``stim/last_rejection`` (reason or None),
        ``device/boot_nonce``, ``device/fault`` (name), ``device/reboots``, ``link/rtt_s`` (latest
        round trip [s]), ``link/heartbeat_age_s`` (since the last valid device frame [s])."""
        return (
            "stim/active",
            "stim/channel",
            "stim/train_id",
            "stim/trains_acked",
            "stim/trains_rejected",
            "stim/last_rejection",
            "device/boot_nonce",
            "device/fault",
            "device/reboots",
            "link/rtt_s",
            "link/heartbeat_age_s",
        )

    def command_interfaces(self) -> tuple[str, ...]:
        """``stim/train`` (a :class:`StimTrain`) and ``stim/stop`` (true)."""
        return ("stim/train", "stim/stop")

    def stimulate(self, train: StimTrain) -> int:
        """``write({"stim/train": train})``; return the train id the device will report."""
        self.write({"stim/train": train})
        return self.last_train_id

    def stop(self) -> None:
        """``write({"stim/stop": True})``: stop stimulation now (not waiting for the ACK)."""
        self.write({"stim/stop": True})

    def check(self, train: StimTrain) -> EncodedTrain:
        """Check ``train`` against every host-side limit now, without sending it or changing state.

        Raises:
            LimitViolation: naming the first limit violated.
            LifecycleError: before the first handshake (the channel count comes from the device).
        """
        if self.identity is None:
            raise LifecycleError(f"{self.name}: configure the bridge first (the device gives its channel count)")
        encoded = encode_train(train, self.config.limits, channel_count=self.identity.channel_count)
        self.history.check(encoded, self.clock())
        return encoded

    # ---- lifecycle hooks -------------------------------------------------------------------------------
    def on_configure(self) -> None:
        self._nonce = None
        self._auth_seq = 0
        self._device_seq = 0
        self._status = None
        self._handshake()

    def on_activate(self) -> None:
        self._handshake()

    def on_deactivate(self) -> None:
        link = self.link_config
        deadline = self.clock() + link.handshake_timeout_s
        self._stop_acked_seq = None
        while True:
            seq = self._send_stop()
            self.wait_until(
                lambda: self._stop_acked_seq is not None, min(link.heartbeat_period_s, deadline - self.clock())
            )
            if self._stop_acked_seq is not None:
                return
            if self.clock() >= deadline:
                raise LinkLost(f"{self.name}: STOP (frame {seq}) not acknowledged within {link.handshake_timeout_s} s")

    def on_cleanup(self) -> None:
        self._nonce = None

    def on_error(self, error: BaseException) -> None:
        if self._nonce is None:
            return
        for _ in range(self.config.stop_attempts):
            self._send_stop()

    # ---- the link --------------------------------------------------------------------------------------
    def heartbeat_frame(self) -> tuple[int, bytes]:
        return MsgType.HEARTBEAT, self._seal(MsgType.HEARTBEAT)

    def on_frame(self, frame: Frame) -> str | None:
        try:
            msg_type = MsgType(frame.msg_type)
        except ValueError:
            return "unknown_type"
        if msg_type not in DEVICE_TYPES:
            return "unknown_type"
        try:
            nonce, seq, body = unseal(self._key, frame.version, frame.msg_type, frame.payload)
        except AuthError as err:
            return err.reason
        if msg_type is MsgType.IDENT:
            return self._on_ident(nonce, seq, body)
        if self._nonce is None:
            return "no_session"
        if nonce != self._nonce:
            self._rehandshake = True  # authentic, but from another boot: the device has rebooted
            return "other_boot"
        if seq <= self._device_seq:
            return "replayed"
        now = self.clock()
        if msg_type is MsgType.STATUS:
            if len(body) != STATUS_BODY.size:
                return "malformed"
            self._device_seq = seq
            status = STATUS_BODY.unpack(body)
            self._status = status
            self.stats.note_echo(status[0], now)
            if status[2] != Fault.NONE:
                raise DeviceFault(f"{self.name}: the device reports a {_fault_name(status[2])} fault")
            return None
        if len(body) != ACK_BODY.size:
            return "malformed"
        self._device_seq = seq
        echo_seq, echo_type, echo_auth_seq, result, train_id = ACK_BODY.unpack(body)
        self.stats.note_echo(echo_seq, now)
        self._on_ack(echo_type, echo_auth_seq, result, train_id)
        return None

    def on_read(self) -> dict[str, object]:
        self._ensure_session()
        status = self._status
        active = bool(status and status[1] & STATUS_STIMULATING)
        return {
            "stim/active": active,
            "stim/channel": status[3] if active else -1,
            "stim/train_id": status[4] if active else 0,
            "stim/trains_acked": self.trains_acked,
            "stim/trains_rejected": self.trains_rejected,
            "stim/last_rejection": self.last_rejection[1] if self.last_rejection else None,
            "device/boot_nonce": self._nonce,
            "device/fault": _fault_name(status[2]) if status else "none",
            "device/reboots": self.stats.device_reboots,
            "link/rtt_s": self.stats.rtt_last_s,
            "link/heartbeat_age_s": self.stats.heartbeat_age_s(self.clock()),
        }

    def on_write(self, command: Mapping[str, object]) -> None:
        unknown = set(command) - set(self.command_interfaces())
        if unknown:
            raise ValueError(
                f"unknown command interfaces {sorted(unknown)}; the backpack's are {self.command_interfaces()}"
            )
        self._ensure_session()
        if command.get("stim/stop"):
            self._send_stop()
        train = command.get("stim/train")
        if train is not None:
            if not isinstance(train, StimTrain):
                raise ValueError(f"stim/train must be a StimTrain, got {type(train).__name__}")
            encoded = self.check(train)
            train_id = self._next_train_id
            self._next_train_id = train_id % 0xFFFF + 1
            self.send_frame(MsgType.STIM_TRAIN, self._seal(MsgType.STIM_TRAIN, encoded.body(train_id)))
            self.history.add(train_id, encoded.channel, self.clock(), encoded.train_length_s)
            self.last_train_id = train_id

    # ---- internals -------------------------------------------------------------------------------------
    def _seal(self, msg_type: MsgType, body: bytes = b"") -> bytes:
        if self._nonce is None:
            raise LinkLost(f"{self.name}: no session with the device (no boot nonce)")
        if self._auth_seq >= 0xFFFFFFFF:
            raise BridgeError(f"{self.name}: authentication sequence exhausted; reboot the device")
        self._auth_seq += 1
        return seal(self._key, PROTOCOL_VERSION, msg_type, self._nonce, self._auth_seq, body)

    def _send_stop(self) -> int:
        self.history.stop(self.clock())
        return self.send_frame(MsgType.STOP, self._seal(MsgType.STOP))

    def _ensure_session(self) -> None:
        if self._rehandshake:
            self._handshake()

    def _handshake(self) -> None:
        link = self.link_config
        challenge = bytes(self._challenge_source(CHALLENGE_BYTES))
        if len(challenge) != CHALLENGE_BYTES:
            raise ConfigError(f"challenge source gave {len(challenge)} bytes, {CHALLENGE_BYTES} needed")
        self._challenge = challenge
        deadline = self.clock() + link.handshake_timeout_s
        while self._challenge is not None:
            self.send_frame(MsgType.HELLO, HELLO_BODY.pack(challenge))
            wait = min(link.heartbeat_period_s, deadline - self.clock())
            if not self.wait_until(lambda: self._challenge is None, wait) and self.clock() >= deadline:
                self._challenge = None
                refused = getattr(self.transport, "refused_count", 0)
                hint = " (nothing listens there: connection refused)" if refused else ""
                raise LinkLost(f"{self.name}: no IDENT answer within {link.handshake_timeout_s} s{hint}")
        self._rehandshake = False
        if self.identity.fault != Fault.NONE:
            raise DeviceFault(f"{self.name}: the device reports a {self.identity.fault.name.lower()} fault")

    def _on_ident(self, nonce: int, seq: int, body: bytes) -> str | None:
        if len(body) != IDENT_BODY.size:
            return "malformed"
        challenge, device_id, major, minor, channels, last_host_seq, echo_seq, fault = IDENT_BODY.unpack(body)
        if self._challenge is None or challenge != self._challenge:
            return "unexpected_ident"
        if self._nonce is not None and nonce != self._nonce:
            self.stats.device_reboots += 1
            self.history.stop(self.clock())  # the reboot ended whatever ran
        if nonce != self._nonce:
            self._auth_seq = last_host_seq
        else:
            self._auth_seq = max(self._auth_seq, last_host_seq)
        self._nonce = nonce
        self._device_seq = seq
        self._challenge = None
        self._status = None
        try:
            fault_code = Fault(fault)
        except ValueError:
            fault_code = Fault.HARDWARE
        self.identity = DeviceIdentity(device_id, (major, minor), channels, nonce, fault_code)
        self.stats.note_echo(echo_seq, self.clock())
        return None

    def _on_ack(self, echo_type: int, echo_auth_seq: int, result: int, train_id: int) -> None:
        if result in (Result.STALE_NONCE, Result.REPLAYED):
            self._rehandshake = True
        if echo_type == MsgType.STOP and result == Result.ACCEPTED:
            self._stop_acked_seq = echo_auth_seq
        if echo_type == MsgType.STIM_TRAIN:
            if result == Result.ACCEPTED:
                self.trains_acked += 1
            else:
                self.trains_rejected += 1
                self.last_rejection = (train_id, _result_name(result))
                self.history.discard(train_id)


def _fault_name(code: int) -> str:
    try:
        return Fault(code).name.lower()
    except ValueError:
        return f"unknown ({code})"


def _result_name(code: int) -> str:
    try:
        return Result(code).reason
    except ValueError:
        return f"unknown ({code})"
