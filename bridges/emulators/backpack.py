"""Emulated firmware of the stimulator backpack, stepping a softsim cockroach behind its bytes.

The emulator is written as the firmware would be: a main loop (:meth:`BackpackEmulator.service`, every
millisecond or so) that ends trains at their length, reads frames, authenticates them, checks every
limit again in integer units (nA, us, mHz, ms, DAC codes) with its own code, independent of the host's
:func:`bridges.backpack.encode_train`, answers, and runs the link watchdog. Nothing latches on:

* a train ends by itself after its length (a hardware timer: the end time is exact);
* STOP, a fault and a reboot end it at once;
* the link watchdog ends it when no authentic host frame has arrived for ``link_timeout_s`` (checked
  every service call, so within one loop period of the deadline).

Every host message is logged (:attr:`BackpackEmulator.commands`) with its verdict and reason, and
every train delivered to the emulated chip is kept (:attr:`BackpackEmulator.delivered`), with how it
ended. A reboot draws a fresh boot nonce, so everything signed before it is refused.

Plant: trains on the channels of :attr:`BackpackDeviceConfig.channel_stimulus` go to a
:class:`softsim.cockroach.CockroachPlant` (world_count 1) as its stimulus input, at its next control
step. The model knows a train only as one event with a channel and a current (models.md 3.3,
docs/cockroach.md: 0.5 s of 50 Hz pulses), so the mapping is a choice: the first phase's amplitude is
the current; frequency, phase width and train length are not modelled (a train cut short still counts
as one stimulus); a current outside the model's valid 40-160 uA is delivered by the stimulator but not
applied to the animal, and the log says so.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from bridges.auth import seal, unseal
from bridges.backpack import (
    ACK_BODY,
    CHALLENGE_BYTES,
    IDENT_BODY,
    NO_CHANNEL,
    STATUS_BODY,
    STATUS_STIMULATING,
    Fault,
    MsgType,
    Result,
)
from bridges.emulators.base import EmulatedFirmware
from bridges.emulators.records import EventRecord  # noqa: F401 - importable here
from bridges.errors import AuthError, ConfigError
from bridges.framing import PROTOCOL_VERSION, Frame, FrameDecoder
from bridges.stim_limits import RHS2116_MAX_CODE, STIM_TRAIN_BODY, Polarity, StimLimits
from bridges.transport import Transport

logger = logging.getLogger(__name__)

PLANT_CURRENT_RANGE_UA = (40.0, 160.0)
"""Currents the cockroach model accepts [uA]: ``softsim.cockroach.VALID_AMPLITUDE_UA``, repeated here
so that importing the emulator does not import Warp; a test checks that the two agree."""


@dataclass(frozen=True, kw_only=True)
class BackpackDeviceConfig:
    """Settings of the emulated backpack (what its firmware would hold in flash).

    Raises:
        ConfigError: naming the field.
    """

    limits: StimLimits = field(default_factory=StimLimits)
    """Limits the device enforces itself, whatever the host checked."""
    link_timeout_s: float = 0.15
    """Watchdog: stimulation stops once no authentic host frame has come for this long [s]. 1.5 host
    heartbeat periods of 0.1 s [choice]: the stimulator is off within two heartbeat periods of the host
    going silent (issue 18), at the price that one lost heartbeat ends a running train."""
    device_id: int = 0xB0C1_0001
    """Device identifier reported in IDENT (u32)."""
    firmware_version: tuple[int, int] = (1, 0)
    """Firmware version (major, minor) reported in IDENT."""
    channel_stimulus: tuple[int, ...] = (1, 2, 3)
    """Stimulus code of the cockroach model (:class:`softsim.cockroach.Stimulus`: 1 left antenna, 2 right
    antenna, 3 cerci) on each electrode pair; its length is the channel count [choice: the three
    electrode pairs of the paper's backpack]."""
    boot_time_s: float = 0.0
    """Time after a reboot during which the device ignores every frame [s]."""

    def __post_init__(self):
        if not isinstance(self.limits, StimLimits):
            raise ConfigError(f"limits must be a StimLimits, got {type(self.limits).__name__}")
        for name in ("link_timeout_s", "boot_time_s"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0 or (name == "link_timeout_s" and v == 0):
                raise ConfigError(
                    f"{name} = {v!r} s must be a finite number {'> 0' if name == 'link_timeout_s' else '>= 0'}"
                )
        if not 0 <= self.device_id <= 0xFFFFFFFF:
            raise ConfigError(f"device_id = {self.device_id!r} must fit 32 bits")
        if len(self.firmware_version) != 2 or not all(0 <= v <= 255 for v in self.firmware_version):
            raise ConfigError(f"firmware_version = {self.firmware_version!r} must be (major, minor) in 0..255")
        if not 1 <= len(self.channel_stimulus) <= 16 or not all(c in (1, 2, 3) for c in self.channel_stimulus):
            raise ConfigError(f"channel_stimulus = {self.channel_stimulus!r} must hold 1 to 16 codes of 1, 2, 3")


@dataclass(slots=True)
class DeliveredTrain:
    """A train the emulated stimulator chip ran (what its registers were given)."""

    train_id: int
    auth_seq: int
    boot_nonce: int
    channel: int
    polarity: int
    step_na: int
    """Chip step size [nA]."""
    first_code: int
    """First-phase magnitude code (steps)."""
    first_width_us: int
    second_code: int
    second_width_us: int
    frequency_mhz: int
    length_us: int
    """Commanded length [us]."""
    start_us: int
    """Device time at the start [us]."""
    end_us: int | None = None
    """Device time at the end [us]; None while running."""
    end_reason: str | None = None
    """``"completed"``, ``"stop"``, ``"link_lost"``, ``"fault"`` or ``"reboot"``."""

    @property
    def first_amplitude_na(self) -> int:
        """First-phase current [nA]."""
        return self.first_code * self.step_na

    @property
    def second_amplitude_na(self) -> int:
        """Second-phase current [nA]."""
        return self.second_code * self.step_na


@dataclass(slots=True)
class CommandRecord:
    """One host message as the device judged it."""

    time_s: float
    """Device clock at processing [s]."""
    frame_seq: int
    msg_type: int
    auth_seq: int | None
    """Authentication sequence number; None if the message is not authenticated or failed its tag."""
    accepted: bool
    reason: str
    """``"accepted"`` or a :class:`~bridges.backpack.Result` reason."""
    train_id: int | None = None


class _DeviceLimits:
    """The firmware's copy of the limits, in integer wire units."""

    def __init__(self, limits: StimLimits, channel_count: int):
        self.channel_count = channel_count
        self.cap_na = round(limits.amplitude_cap_ua * 1000)
        self.steps_na = sorted(limits.step_sizes_na)
        self.width_min_us = limits.phase_width_min_us
        self.width_max_us = limits.phase_width_max_us
        self.charge_max_fc = round(limits.phase_charge_max_nc * 1_000_000)
        self.freq_min_mhz = round(limits.frequency_min_hz * 1000)
        self.freq_max_mhz = round(limits.frequency_max_hz * 1000)
        self.length_max_ms = round(limits.train_length_max_s * 1000)
        self.rest_us = round(limits.rest_min_s * 1_000_000)
        self.window_us = round(limits.duty_window_s * 1_000_000)
        self.budget_us = math.floor(limits.duty_max_fraction * limits.duty_window_s * 1_000_000 + 1e-6)


def make_cockroach_plant(*, seed: int = 0, control_dt: float = 0.05, config=None, **per_world_overrides):
    """A one-animal :class:`softsim.cockroach.CockroachPlant` on the CPU for the emulator (imports Warp).

    Args:
        seed: the animal's seed.
        control_dt: plant step [s]; trains reach the animal at the next step (50 ms [choice]).
        config: a :class:`softsim.cockroach.CockroachConfig`; the default legged animal if None.
        **per_world_overrides: per-animal parameters (e.g. ``responder=1``).
    """
    from softsim.cockroach import CockroachConfig, CockroachPlant

    plant = CockroachPlant(
        config if config is not None else CockroachConfig(),
        world_count=1,
        device="cpu",
        seed=seed,
        control_dt=control_dt,
        **per_world_overrides,
    )
    plant.reset()
    return plant


class BackpackEmulator(EmulatedFirmware):
    """The backpack's firmware behind a transport.

    Args:
        transport: the device end of the link (a :class:`~bridges.transport.UdpServerTransport`, a
            :class:`~bridges.linkdouble.LinkEnd`, ...).
        key: the HMAC key provisioned into the device.
        config: device settings and limits.
        clock: monotonic time source [s] (the :class:`~bridges.linkdouble.SimClock` in tests).
        plant: a cockroach plant to stimulate (:func:`make_cockroach_plant`), or None for the stimulator
            alone.
        seed: seed of the boot nonces (deterministic tests); None draws them from ``secrets``.
        on_record: called with each :class:`CommandRecord` and :class:`EventRecord` as it is logged.

    Attributes:
        boot_nonce: nonce of the current boot.
        last_host_seq: highest host authentication sequence number accepted in this boot.
        fault: the current :class:`~bridges.backpack.Fault` (NONE until a fault; cleared by a reboot).
    """

    _logger = logger

    def __init__(
        self,
        transport: Transport,
        key: bytes,
        *,
        config: BackpackDeviceConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        plant=None,
        seed: int | None = None,
        on_record: Callable[[object], None] | None = None,
    ):
        super().__init__(
            transport,
            config=config if config is not None else BackpackDeviceConfig(),
            clock=clock,
            plant=plant,
            seed=seed,
            on_record=on_record,
        )
        if not isinstance(key, bytes | bytearray) or not key:
            raise ConfigError("the device key must be non-empty bytes")
        self._key = bytes(key)
        self._limits = _DeviceLimits(self.config.limits, len(self.config.channel_stimulus))
        self._link_timeout_us = round(self.config.link_timeout_s * 1e6)
        self.delivered: list[DeliveredTrain] = []
        """Every train the emulated chip ran (kept across reboots)."""
        self.rejected: Counter[str] = Counter()
        """Rejected host messages by reason (since construction)."""
        self.boot_nonce = 0
        self._plant_pending: tuple[int, float, int] | None = None
        self._boot()

    # ---- public ----------------------------------------------------------------------------------------
    @property
    def active(self) -> DeliveredTrain | None:
        """The running train, or None."""
        return self._active

    @property
    def stimulating(self) -> bool:
        """Whether a train is running."""
        return self._active is not None

    def service(self, wait_s: float = 0.0) -> None:
        """One pass of the main loop: end finished trains, read and answer frames (waiting up to
        ``wait_s`` [s] for the first), run the watchdog, advance the plant."""
        self._end_completed(self._now_us())
        self._receive(wait_s, self._handle_all)
        now_us = self._now_us()
        self._end_completed(now_us)
        if self._active is not None and now_us - self._last_valid_us > self._link_timeout_us:
            self._end_train(now_us, "link_lost")
            self._event("watchdog", f"no authentic host frame for {(now_us - self._last_valid_us) / 1e6:.3f} s")
        if self.plant_running:
            self._step_plant(self.clock())

    def reboot(self) -> None:
        """Reboot: stimulation off, a fresh boot nonce, sequence numbers and the device's train history
        (RAM) reset, faults cleared; frames are ignored for ``boot_time_s``."""
        now_us = self._now_us()
        if self._active is not None:
            self._end_train(now_us, "reboot")
        self.boot_count += 1
        self._boot()
        self._event("reboot", f"boot {self.boot_count}, nonce 0x{self.boot_nonce:08X}")

    def inject_fault(self, fault: Fault = Fault.COMPLIANCE) -> None:
        """A hardware fault: stimulation off at once; trains refused until the next reboot."""
        fault = Fault(fault)
        if fault is Fault.NONE:
            raise ValueError("inject a fault other than NONE (faults clear only at reboot)")
        if self._active is not None:
            self._end_train(self._now_us(), "fault")
        self.fault = fault
        self._event("fault", fault.name.lower())

    def plant_observation(self):
        """The animal's (x [m], y [m], heading [rad]), or None without a plant."""
        return None if self.plant is None else self.plant.observe()[0]

    def close(self) -> None:
        """Stimulation off and the transport closed."""
        if self._active is not None:
            self._end_train(self._now_us(), "stop")
        self.transport.close()

    # ---- boot and time ---------------------------------------------------------------------------------
    def _boot(self) -> None:
        self.boot_nonce = self._draw_boot_id(self.boot_nonce, 32)
        self.fault = Fault.NONE
        self.last_host_seq = 0
        self._device_seq = 0
        self._frame_seq = 0
        self._decoder = FrameDecoder()
        self._active: DeliveredTrain | None = None
        self._history: list[tuple[int, int, int]] = []  # (start_us, end_us, channel) of this boot
        self._last_end_us: dict[int, int] = {}
        self._boot_us = self._now_us()
        self._boot_delivered = len(self.delivered)
        self._boot_rejected = sum(self.rejected.values())
        self._last_valid_us = self._boot_us
        self._booting_until_s = self.clock() + self.config.boot_time_s

    def _now_us(self) -> int:
        return round(self.clock() * 1e6)

    # ---- frames ----------------------------------------------------------------------------------------
    def _handle_all(self, frames: list[Frame]) -> None:
        now_s = self.clock()
        if now_s < self._booting_until_s:
            self.rejected["booting"] += len(frames)
        else:
            for frame in frames:
                self._handle(frame, now_s)

    def _handle(self, frame: Frame, now_s: float) -> None:
        now_us = round(now_s * 1e6)
        t = frame.msg_type
        if t == MsgType.HELLO:
            if len(frame.payload) != CHALLENGE_BYTES:
                self._reject(frame, now_s, Result.MALFORMED)
                return
            fw = self.config.firmware_version
            body = IDENT_BODY.pack(
                frame.payload,
                self.config.device_id,
                fw[0],
                fw[1],
                self._limits.channel_count,
                self.last_host_seq,
                frame.seq,
                int(self.fault),
            )
            self._send(MsgType.IDENT, body)
            self._log(CommandRecord(now_s, frame.seq, t, None, True, "hello"))
            return
        if t not in (MsgType.HEARTBEAT, MsgType.STIM_TRAIN, MsgType.STOP):
            self._reject(frame, now_s, Result.UNKNOWN_TYPE)
            return
        try:
            nonce, seq, body = unseal(self._key, frame.version, t, frame.payload)
        except AuthError as err:
            self._reject(frame, now_s, Result.UNSIGNED if err.reason == "unsigned" else Result.BAD_TAG)
            return
        if nonce != self.boot_nonce:
            self._reject(frame, now_s, Result.STALE_NONCE, seq)
            return
        if seq <= self.last_host_seq:
            self._reject(frame, now_s, Result.REPLAYED, seq)
            return
        # Authentic and fresh: it feeds the watchdog whatever it asks for.
        self.last_host_seq = seq
        self._last_valid_us = now_us
        if t == MsgType.HEARTBEAT:
            if body:
                self._reject(frame, now_s, Result.MALFORMED, seq)
                return
            self._send_status(frame.seq)
            self._log(CommandRecord(now_s, frame.seq, t, seq, True, "accepted"))
        elif t == MsgType.STOP:
            if body:
                self._reject(frame, now_s, Result.MALFORMED, seq)
                return
            if self._active is not None:
                self._end_train(now_us, "stop")
            self._ack(frame, seq, Result.ACCEPTED)
            self._log(CommandRecord(now_s, frame.seq, t, seq, True, "accepted"))
        else:
            self._stim_train(frame, seq, body, now_s, now_us)

    def _stim_train(self, frame: Frame, seq: int, body: bytes, now_s: float, now_us: int) -> None:
        if len(body) != STIM_TRAIN_BODY.size:
            self._reject(frame, now_s, Result.MALFORMED, seq)
            return
        train_id, channel, polarity, a1, w1, a2, w2, f_mhz, length_ms = STIM_TRAIN_BODY.unpack(body)
        if polarity not in (Polarity.CATHODIC_FIRST, Polarity.ANODIC_FIRST):
            self._reject(frame, now_s, Result.MALFORMED, seq, train_id)
            return
        result, step = self._check(channel, a1, w1, a2, w2, f_mhz, length_ms, now_us)
        if result is not Result.ACCEPTED:
            self._reject(frame, now_s, result, seq, train_id)
            return
        train = DeliveredTrain(
            train_id=train_id,
            auth_seq=seq,
            boot_nonce=self.boot_nonce,
            channel=channel,
            polarity=polarity,
            step_na=step,
            first_code=a1 // step,
            first_width_us=w1,
            second_code=a2 // step,
            second_width_us=w2,
            frequency_mhz=f_mhz,
            length_us=length_ms * 1000,
            start_us=now_us,
        )
        self._active = train
        self.delivered.append(train)
        self._ack(frame, seq, Result.ACCEPTED, train_id)
        self._log(CommandRecord(now_s, frame.seq, frame.msg_type, seq, True, "accepted", train_id))
        if self.plant is not None:
            self._queue_plant_stimulus(train, now_s)

    def _check(self, channel, a1, w1, a2, w2, f_mhz, length_ms, now_us) -> tuple[Result, int]:
        """The firmware's limit check, in the order of :data:`bridges.backpack.LIMIT_ORDER`."""
        lim = self._limits
        if self.fault != Fault.NONE:
            return Result.DEVICE_FAULT, 0
        if channel >= lim.channel_count:
            return Result.CHANNEL, 0
        if a1 == 0 or a2 == 0 or a1 > lim.cap_na or a2 > lim.cap_na:
            return Result.AMPLITUDE, 0
        step = 0
        for s in lim.steps_na:
            if a1 % s == 0 and a2 % s == 0 and a1 // s <= RHS2116_MAX_CODE and a2 // s <= RHS2116_MAX_CODE:
                step = s
                break
        if step == 0:
            return Result.AMPLITUDE_STEP, 0
        if not (lim.width_min_us <= w1 <= lim.width_max_us and lim.width_min_us <= w2 <= lim.width_max_us):
            return Result.PHASE_WIDTH, step
        c1, c2 = a1 // step, a2 // step
        if c1 * w1 != c2 * w2:
            return Result.CHARGE_BALANCE, step
        if c1 * w1 * step > lim.charge_max_fc:
            return Result.PHASE_CHARGE, step
        if not lim.freq_min_mhz <= f_mhz <= lim.freq_max_mhz:
            return Result.FREQUENCY, step
        if (w1 + w2) * f_mhz >= 1_000_000_000:
            return Result.PULSE_PERIOD, step
        if length_ms == 0 or length_ms > lim.length_max_ms:
            return Result.TRAIN_LENGTH, step
        if self._active is not None:
            return Result.TRAIN_ACTIVE, step
        last_end = self._last_end_us.get(channel)
        if last_end is not None and now_us - last_end < lim.rest_us:
            return Result.REST, step
        end_us = now_us + length_ms * 1000
        window_start = end_us - lim.window_us
        # forget trains no later window can reach: every window to come starts after now - window
        self._history = [h for h in self._history if h[1] > now_us - lim.window_us]
        used = sum(min(e, end_us) - max(s, window_start) for s, e, _ in self._history if e > window_start)
        if used + length_ms * 1000 > lim.budget_us:
            return Result.DUTY_BUDGET, step
        return Result.ACCEPTED, step

    # ---- trains ----------------------------------------------------------------------------------------
    def _end_completed(self, now_us: int) -> None:
        train = self._active
        if train is not None and now_us >= train.start_us + train.length_us:
            self._end_train(train.start_us + train.length_us, "completed")

    def _end_train(self, end_us: int, reason: str) -> None:
        train = self._active
        train.end_us = max(train.start_us, min(end_us, train.start_us + train.length_us))
        train.end_reason = reason
        self._active = None
        self._history.append((train.start_us, train.end_us, train.channel))
        self._last_end_us[train.channel] = train.end_us
        self._event("train_end", f"train {train.train_id} on channel {train.channel}: {reason}")

    # ---- replies ---------------------------------------------------------------------------------------
    def _send(self, msg_type: MsgType, body: bytes) -> None:
        self._device_seq += 1
        payload = seal(self._key, PROTOCOL_VERSION, msg_type, self.boot_nonce, self._device_seq, body)
        super()._send(msg_type, payload)

    def _ack(self, frame: Frame, auth_seq: int, result: Result, train_id: int = 0) -> None:
        self._send(MsgType.ACK, ACK_BODY.pack(frame.seq, frame.msg_type, auth_seq, int(result), train_id))

    def _send_status(self, echo_seq: int) -> None:
        train = self._active
        body = STATUS_BODY.pack(
            echo_seq,
            STATUS_STIMULATING if train is not None else 0,
            int(self.fault),
            train.channel if train is not None else NO_CHANNEL,
            train.train_id if train is not None else 0,
            len(self.delivered) - self._boot_delivered,
            sum(self.rejected.values()) - self._boot_rejected,
            (self._now_us() - self._boot_us) // 1000 & 0xFFFFFFFF,
        )
        self._send(MsgType.STATUS, body)

    def _reject(self, frame: Frame, now_s: float, result: Result, auth_seq=None, train_id=None) -> None:
        self.rejected[result.reason] += 1
        self._log(CommandRecord(now_s, frame.seq, frame.msg_type, auth_seq, False, result.reason, train_id))
        self._ack(frame, auth_seq or 0, result, train_id or 0)

    # ---- logs ------------------------------------------------------------------------------------------
    def _log(self, record: CommandRecord) -> None:
        self.commands.append(record)
        if logger.isEnabledFor(logging.DEBUG):
            logger.debug("%s", record)
        if self._on_record is not None:
            self._on_record(record)

    # ---- plant -----------------------------------------------------------------------------------------
    def _queue_plant_stimulus(self, train: DeliveredTrain, now_s: float) -> None:
        code = self.config.channel_stimulus[train.channel]
        current_ua = train.first_amplitude_na / 1000.0
        lo, hi = PLANT_CURRENT_RANGE_UA
        if not lo <= current_ua <= hi:
            self._event(
                "plant",
                f"train {train.train_id}: {current_ua:g} uA is outside the model's {lo:g}-{hi:g} uA; "
                "no response modelled",
            )
            return
        # The first plant step that starts at or after the train: the stimulus is never early.
        first_step = math.ceil((now_s - self._plant_t0_s) / self.plant.dt - 1e-9)
        self._plant_pending = (code, current_ua, first_step)

    def _step_plant(self, now_s: float) -> None:
        import numpy as np

        plant = self.plant
        while now_s >= self._plant_t0_s + (self._plant_steps + 1) * plant.dt - 1e-9:
            pending = self._plant_pending
            if pending is not None and self._plant_steps >= pending[2]:
                code, current, _ = pending
                self._plant_pending = None
                self._event("plant", f"stimulus {code} at {current:g} uA from t = {self._plant_steps * plant.dt:.3f} s")
            else:
                code, current = 0, PLANT_CURRENT_RANGE_UA[0]
            plant.step(np.array([[float(code), current]]))
            self._plant_steps += 1
