"""Emulated firmware of the fish's STM32, stepping a softsim fish behind its bytes.

Written as the firmware would be: :meth:`FishEmulator.service` is one pass of the main loop (every
millisecond or so). It advances the tail oscillator ``servo = bias + A sin(psi)``, ``dpsi/dt = 2 pi f``
(research/bridges.md 2: the sinusoid is generated on the fish, never sent over the radio), reads and
answers radio frames (every valid host frame gets one TELEMETRY, HELLO gets IDENT; it never transmits
unasked, so the half-duplex radio is never contended), checks each gait against its own limits, runs
the watchdog (no valid frame for ``watchdog_s``, about 1 s: amplitude 0 and bias 0, the tail neutral),
and reads its JY901B IMU: the sensor's bytes go through :class:`~bridges.jy901b.Jy901bParser`, which
resynchronises after garbage (:meth:`FishEmulator.inject_imu_bytes` puts some on the IMU's UART).

Plant [choice]: with a :class:`softsim.fish.FishPlant` (one world), each plant step holds the current
gait; the plant's own oscillator runs the same sinusoid (it takes (A, f, b) and integrates the phase
itself), so the emulator's servo command and the plant's agree up to the plant step at which a new
gait starts. After each plant step the emulated IMU sends an acceleration (0x51), a rate (0x52) and an
angle (0x53) frame from the plant's IMU channels (level: roll = pitch = 0, 1 g on z); without a plant
it reports a fish at rest.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from bridges.emulators.base import EmulatedFirmware
from bridges.emulators.records import CommandRecord, EventRecord  # noqa: F401 - importable here
from bridges.errors import ConfigError
from bridges.fish_protocol import (
    FLAG_ARMED,
    FLAG_IMU_STALE,
    FLAG_WATCHDOG,
    HOST_TYPES,
    IDENT_BODY,
    SET_GAIT_BODY,
    TELEMETRY_BODY,
    GaitLimits,
    MsgType,
    Result,
)
from bridges.framing import Frame, FrameDecoder
from bridges.jy901b import STANDARD_GRAVITY, FrameType, Jy901bParser, accel_frame, angle_frame, gyro_frame
from bridges.transport import Transport

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class FishDeviceConfig:
    """Settings of the emulated STM32 (what its firmware would hold in flash).

    Raises:
        ConfigError: naming the field.
    """

    limits: GaitLimits = field(default_factory=GaitLimits)
    """Gait limits the device enforces itself (reported in IDENT)."""
    watchdog_s: float = 1.0
    """No valid frame for this long [s]: amplitude 0, tail neutral (bridges.md 2: 1 s, about 10 missed
    frames at 10 Hz)."""
    imu_period_s: float = 0.02
    """Period of the emulated JY901B's output [s] without a plant (50 Hz, register 0x03 code 0x08); with
    a plant, one burst per plant step."""
    imu_stale_s: float = 0.2
    """No valid IMU frame for this long [s] sets ``FLAG_IMU_STALE`` [choice]."""
    device_id: int = 0xF15E_0001
    """Device identifier reported in IDENT (u32)."""
    firmware_version: tuple[int, int] = (1, 0)
    """Firmware version (major, minor) reported in IDENT."""

    def __post_init__(self):
        if not isinstance(self.limits, GaitLimits):
            raise ConfigError(f"limits must be a GaitLimits, got {type(self.limits).__name__}")
        for name, high in (("watchdog_s", 65.0), ("imu_period_s", 1.0), ("imu_stale_s", 60.0)):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not 0 < v <= high:
                raise ConfigError(f"{name} = {v!r} s must lie in (0, {high}]")
        if not 0 <= self.device_id <= 0xFFFFFFFF:
            raise ConfigError(f"device_id = {self.device_id!r} must fit 32 bits")


@dataclass(slots=True)
class ExecutedGait:
    """One SET_GAIT the STM32 applied."""

    time_s: float
    frame_seq: int
    boot_id: int
    amplitude_cdeg: int
    frequency_mhz: int
    bias_cdeg: int


def make_fish_plant(*, seed: int = 0, control_dt: float = 0.02, config=None, **per_world_overrides):
    """A one-fish :class:`softsim.fish.FishPlant` on the CPU for the emulator (imports Warp).

    Args:
        seed: the IMU noise's seed.
        control_dt: plant step [s]; a new gait reaches the fish at the next step (20 ms [choice]).
        config: a :class:`softsim.fish.FishConfig`; the default fish if None.
        **per_world_overrides: per-fish parameters.
    """
    from softsim.fish import FishPlant

    plant = FishPlant(config, world_count=1, device="cpu", seed=seed, control_dt=control_dt, **per_world_overrides)
    plant.reset()
    return plant


class FishEmulator(EmulatedFirmware):
    """The fish's STM32 firmware behind a transport.

    Args:
        transport: the device end of the radio link.
        config: device settings and limits.
        clock: monotonic time source [s] (the :class:`~bridges.linkdouble.SimClock` in tests).
        plant: a fish plant (:func:`make_fish_plant`), or None.
        seed: seed of the boot ids; None draws them from ``secrets``.
        on_record: called with each :class:`CommandRecord` and :class:`EventRecord` as it is logged.
    """

    _logger = logger

    def __init__(
        self,
        transport: Transport,
        *,
        config: FishDeviceConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        plant=None,
        seed: int | None = None,
        on_record: Callable[[object], None] | None = None,
    ):
        super().__init__(
            transport,
            config=config if config is not None else FishDeviceConfig(),
            clock=clock,
            plant=plant,
            seed=seed,
            on_record=on_record,
        )
        self._wire_limits = self.config.limits.wire
        self.executed: list[ExecutedGait] = []
        """Every gait applied (kept across reboots)."""
        self.imu = Jy901bParser()
        """The parser on the IMU's UART (its counters survive reboots: they describe the sensor's line)."""
        self._imu_line = b""
        self.boot_id = 0
        self._next_imu_s = self.clock()
        self._boot()

    # ---- public ----------------------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def gait_wire(self) -> tuple[int, int, int]:
        """The gait being run: (amplitude_cdeg, frequency_mhz, bias_cdeg)."""
        return self._gait

    @property
    def gait(self) -> tuple[float, float, float]:
        """The gait being run: (amplitude [rad], frequency [Hz], bias [rad])."""
        a, f, b = self._gait
        return math.radians(a / 100), f / 1000, math.radians(b / 100)

    @property
    def servo_command(self) -> float:
        """The oscillator's output bias + A sin(psi) [rad]."""
        a, _, b = self.gait
        return b + a * math.sin(self._phase)

    @property
    def watchdog_tripped(self) -> bool:
        return self._watchdog_flag

    def service(self, wait_s: float = 0.0) -> None:
        """One pass of the main loop: oscillator, radio frames (waiting up to ``wait_s`` [s] for the first),
        watchdog, plant and IMU."""
        self._advance(self.clock())
        self._receive(wait_s, self._handle_all)
        now = self.clock()
        self._advance(now)
        if self._armed and not self._watchdog_active and now - self._last_valid_s > self.config.watchdog_s:
            self._watchdog_active = self._watchdog_flag = True
            self._gait = (0, self._gait[1], 0)
            self._event("watchdog", f"no valid frame for {now - self._last_valid_s:.3f} s: amplitude 0, tail neutral")
        self._read_imu(now)

    def inject_imu_bytes(self, data: bytes) -> None:
        """Put bytes on the IMU's UART ahead of the sensor's next frames (garbage, a truncated frame)."""
        self._imu_line += bytes(data)

    def reboot(self) -> None:
        """Reboot: disarmed, gait zeroed, a fresh boot id; the fish keeps moving in the water."""
        self.boot_count += 1
        self._boot()
        self._event("reboot", f"boot {self.boot_count}, boot id 0x{self.boot_id:04X}")

    def close(self) -> None:
        """Tail neutral, transport closed."""
        self._armed = False
        self._gait = (0, self._gait[1], 0)
        self.transport.close()

    # ---- boot and time ---------------------------------------------------------------------------------
    def _boot(self) -> None:
        self.boot_id = self._draw_boot_id(self.boot_id, 16)
        self._boot_s = self.clock()
        self._decoder = FrameDecoder()
        self._frame_seq = 0
        self._armed = self._watchdog_flag = self._watchdog_active = False
        self._gait = (0, self._wire_limits[1], 0)  # amplitude 0 at the lowest frequency, bias 0
        self._phase = 0.0
        self._last_tick_s = self.clock()
        self._last_valid_s = self.clock()
        self._imu_values = (0, 0, 0, 0)  # roll, pitch, yaw, yaw rate (JY901B units)
        self._last_imu_s = -math.inf

    def _advance(self, now_s: float) -> None:
        dt = now_s - self._last_tick_s
        if dt > 0:
            self._phase = (self._phase + 2 * math.pi * self._gait[1] / 1000 * dt) % (2 * math.pi)
            self._last_tick_s = now_s

    # ---- frames ----------------------------------------------------------------------------------------
    def _handle_all(self, frames: list[Frame]) -> None:
        for frame in frames:
            self._handle(frame, self.clock())

    def _handle(self, frame: Frame, now_s: float) -> None:
        t = frame.msg_type
        if t not in HOST_TYPES:
            self._answer(frame, now_s, Result.UNKNOWN_TYPE)
            return
        self._last_valid_s = now_s
        self._watchdog_active = False
        size = SET_GAIT_BODY.size if t == MsgType.SET_GAIT else 0
        if len(frame.payload) != size:
            self._answer(frame, now_s, Result.MALFORMED)
            return
        if t == MsgType.HELLO:
            a, f0, f1, b = self._wire_limits
            fw = self.config.firmware_version
            watchdog_ms = round(self.config.watchdog_s * 1000)
            body = IDENT_BODY.pack(frame.seq, self.config.device_id, *fw, self.boot_id, a, f0, f1, b, watchdog_ms)
            self._send(MsgType.IDENT, body)
            self._log(CommandRecord(now_s, frame.seq, t, "hello"))
            return
        self._answer(frame, now_s, self._command(t, frame.payload, frame.seq, now_s))

    def _command(self, t: int, body: bytes, seq: int, now_s: float) -> Result:
        if t == MsgType.HEARTBEAT:
            return Result.ACCEPTED
        if t == MsgType.DISARM:
            self._armed = False
            self._gait = (0, self._gait[1], 0)
            return Result.ACCEPTED
        if t == MsgType.ARM:
            self._armed, self._watchdog_flag = True, False
            return Result.ACCEPTED
        if not self._armed:
            return Result.NOT_ARMED
        a, f, b = SET_GAIT_BODY.unpack(body)
        a_max, f_min, f_max, b_max = self._wire_limits
        if a > a_max:
            return Result.AMPLITUDE
        if not f_min <= f <= f_max:
            return Result.FREQUENCY
        if abs(b) > b_max:
            return Result.BIAS
        self._gait = (a, f, b)
        self._watchdog_flag = False
        self.executed.append(ExecutedGait(now_s, seq, self.boot_id, a, f, b))
        return Result.ACCEPTED

    def _answer(self, frame: Frame, now_s: float, result: Result) -> None:
        flags = (
            (FLAG_ARMED if self._armed else 0)
            | (FLAG_WATCHDOG if self._watchdog_flag else 0)
            | (FLAG_IMU_STALE if now_s - self._last_imu_s > self.config.imu_stale_s else 0)
        )
        time_ms = round((now_s - self._boot_s) * 1000) & 0xFFFF
        servo = max(-32768, min(32767, round(math.degrees(self.servo_command) * 100)))
        body = TELEMETRY_BODY.pack(frame.seq, int(result), flags, self.boot_id, time_ms, *self._imu_values, servo)
        self._send(MsgType.TELEMETRY, body)
        self._log(CommandRecord(now_s, frame.seq, frame.msg_type, "accepted" if result == 0 else result.reason))

    # ---- IMU and plant ---------------------------------------------------------------------------------
    def _read_imu(self, now_s: float) -> None:
        if self.plant_running:
            self._step_plant(now_s)
        else:
            while now_s >= self._next_imu_s - 1e-12:
                self._imu_line += self._imu_burst(0.0, 0.0, 0.0, 0.0)
                self._next_imu_s += self.config.imu_period_s
        if not self._imu_line:
            return
        for f in self.imu.feed(self._imu_line):
            d0, d1, d2, _ = f.values
            roll, pitch, yaw, rate = self._imu_values
            if f.frame_type == FrameType.ANGLE:
                roll, pitch, yaw = d0, d1, d2
                self._last_imu_s = now_s
            elif f.frame_type == FrameType.GYRO:
                rate = d2
            self._imu_values = (roll, pitch, yaw, rate)
        self._imu_line = b""

    @staticmethod
    def _imu_burst(yaw: float, yaw_rate: float, ax: float, ay: float) -> bytes:
        """The sensor's three frames for a level head (roll = pitch = 0, 1 g on z)."""
        return accel_frame(ax, ay, STANDARD_GRAVITY) + gyro_frame(0.0, 0.0, yaw_rate) + angle_frame(0.0, 0.0, yaw)

    def _step_plant(self, now_s: float) -> None:
        import numpy as np

        plant = self.plant
        while now_s >= self._plant_t0_s + (self._plant_steps + 1) * plant.dt - 1e-9:
            obs = plant.step(np.array(self.gait))
            self._plant_steps += 1
            self.last_observation = obs
            _, _, _, _, _, yaw, rate, ax, ay = obs[0]
            self._imu_line += self._imu_burst(yaw, rate, ax, ay)
