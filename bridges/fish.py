"""Host side of the robotic fish: the gait over an APC220 radio at 9600 baud, and the fish's telemetry.

The fish's STM32 generates the tail's sinusoid itself from (amplitude, frequency, bias), so the radio
carries only the gait, as an absolute setpoint at up to 10 Hz, and one compact TELEMETRY frame in answer
to each host frame: IMU angles and yaw rate (the JY901B's, decimated), the servo command, flags
(research/bridges.md 2). This bridge checks every gait against the limits before it sends
(:func:`~bridges.fish_protocol.encode_gait`; over a limit: :class:`~bridges.errors.LimitViolation`,
nothing clamped) and paces the stream: however often ``write`` is called, at most ``gait_rate_hz``
frames go out, each carrying the newest gait. A configuration whose stream would take half the radio or
more is refused (``link_budget``). The wire format is :mod:`bridges.fish_protocol`; the emulated firmware
is :mod:`bridges.emulators.fish`.

Example::

    with FishBridge("/dev/ttyUSB0") as fish:       # HELLO -> IDENT, ARM
        fish.set_gait(math.radians(20), 1.5, 0.0)  # amplitude [rad], frequency [Hz], bias [rad]
        while True:
            state = fish.read()                    # IMU yaw, yaw rate, servo command, flags
            ...
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from bridges.device_bridge import ArmedDeviceBridge
from bridges.errors import ConfigError, LinkLost
from bridges.fish_protocol import (
    ANGLE_LSB_RAD,
    APC220_UART_RATES,
    DEFAULT_BAUDRATE,
    FLAG_ARMED,
    FLAG_IMU_STALE,
    FLAG_WATCHDOG,
    IDENT_BODY,
    RATE_LSB_RAD_S,
    TELEMETRY_BODY,
    Gait,
    GaitLimits,
    LinkBudget,
    MsgType,
    Result,
    encode_gait,
    link_budget,
    result_name,
)
from bridges.lifecycle import LinkConfig, TransportSource


def _default_link() -> LinkConfig:
    return LinkConfig(heartbeat_period_s=0.6, link_timeout_s=3.0, handshake_timeout_s=2.0)


@dataclass(frozen=True, kw_only=True)
class FishConfig:
    """Host-side settings of the fish bridge.

    Raises:
        ConfigError: naming the field.
        LimitViolation: ``link_budget``, if ``gait_rate_hz`` at ``baudrate`` would use ``budget_fraction``
            of the link or more.
    """

    limits: GaitLimits = field(default_factory=GaitLimits)
    """Gait limits the host checks (the STM32 checks its own again); IDENT's must not be tighter."""
    baudrate: int = DEFAULT_BAUDRATE
    """The APC220's UART rate [baud] (bridges.md 2: 9600); one of :data:`APC220_UART_RATES`."""
    gait_rate_hz: float = 10.0
    """Most SET_GAIT frames per second (bridges.md 2: 5-10 Hz; softsim's fish plant steps at 10 Hz)."""
    budget_fraction: float = 0.5
    """Largest share of the link the stream may take (bridges.md 2: plan for <= 40-50 %; issue 18: under
    half)."""
    link: LinkConfig = field(default_factory=_default_link)
    """Link timing. Heartbeats after 0.6 s without a frame [choice]: the STM32's 1 s watchdog (bridges.md
    2) then zeroes the gait within two heartbeat periods of the host going silent (issue 18). A control
    loop that writes the gait at 10 Hz sends 10 frames a second; heartbeats fill only longer gaps. Link
    lost after 3 s without a valid frame; handshakes wait 2 s (a request and its answer take about 0.15 s
    over the radio, bridges.md 2)."""
    disarm_attempts: int = 3
    """DISARM frames :meth:`FishBridge.on_error` sends without waiting [choice]."""

    def __post_init__(self):
        if not isinstance(self.limits, GaitLimits):
            raise ConfigError(f"limits must be a GaitLimits, got {type(self.limits).__name__}")
        if self.baudrate not in APC220_UART_RATES:
            raise ConfigError(f"baudrate = {self.baudrate!r} is not an APC220 UART rate {APC220_UART_RATES}")
        r = self.gait_rate_hz
        if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r) or r <= 0:
            raise ConfigError(f"gait_rate_hz = {r!r} must be a number > 0")
        if not 0 < self.budget_fraction <= 1:
            raise ConfigError(f"budget_fraction = {self.budget_fraction!r} must lie in (0, 1]")
        if isinstance(self.disarm_attempts, bool) or not isinstance(self.disarm_attempts, int):
            raise ConfigError(f"disarm_attempts = {self.disarm_attempts!r} must be an integer >= 1")
        self.budget.check(self.budget_fraction)

    @property
    def budget(self) -> LinkBudget:
        """The stream's share of the link at ``gait_rate_hz`` and ``baudrate``."""
        return link_budget(self.gait_rate_hz, self.baudrate)


@dataclass(frozen=True)
class FishIdentity:
    """What IDENT tells about the fish's STM32."""

    device_id: int
    firmware_version: tuple[int, int]
    boot_id: int
    limits_wire: tuple[int, int, int, int]
    """(amplitude_max_cdeg, frequency_min_mhz, frequency_max_mhz, bias_max_cdeg) of the device."""
    watchdog_ms: int

    def describe(self) -> str:
        """One line for a person."""
        a, f0, f1, b = self.limits_wire
        return (
            f"device 0x{self.device_id:08X}, firmware {self.firmware_version[0]}.{self.firmware_version[1]}, "
            f"amplitude <= {a / 100:g} deg, {f0 / 1000:g}-{f1 / 1000:g} Hz, |bias| <= {b / 100:g} deg, watchdog "
            f"{self.watchdog_ms} ms, boot 0x{self.boot_id:04X}"
        )


class FishBridge(ArmedDeviceBridge):
    """Host bridge of the fish.

    Command interfaces (``write``): ``tail/amplitude`` [rad], ``tail/frequency`` [Hz], ``tail/bias``
    [rad]; one not given keeps its latest value (initially 0, the lowest frequency, 0).

    * ``configure``: HELLO -> IDENT (the device's limits must not be tighter than the host's).
    * ``activate``: ARM; the tail holds neutral until the first gait.
    * ``deactivate``: DISARM (amplitude 0, tail neutral), confirmed by TELEMETRY.
    * ``on_error``: :attr:`FishConfig.disarm_attempts` DISARMs without waiting; the STM32's watchdog zeroes
      the gait anyway once the host's frames stop.
    * Pacing: at most ``gait_rate_hz`` frames a second; a gait written sooner goes out with the next slot.
      Heartbeats resend the latest gait (idempotent, latest wins).
    * A device reboot (a new boot id) or a device that says it is not armed makes the next
      ``read``/``write`` re-handshake and re-arm; the latest gait then stands again.

    Args:
        transport: a serial URL, an open transport or a factory.
        config: limits, baud rate, stream rate and link timing.
        clock: monotonic time source [s].
        name: how messages name this link.
    """

    device_name = "fish"
    msg_types = MsgType
    answer_type = MsgType.TELEMETRY
    answer_size = TELEMETRY_BODY.size
    ident_size = IDENT_BODY.size

    def __init__(
        self,
        transport: TransportSource,
        *,
        config: FishConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        name: str | None = None,
    ):
        super().__init__(transport, config=config if config is not None else FishConfig(), clock=clock, name=name)
        self.identity: FishIdentity | None = None
        """The device's identity from the last handshake."""
        self.watchdog_trips = 0
        """Times the device reported that its watchdog zeroed the gait."""
        self._telemetry: tuple | None = None
        self._gait: Gait | None = None
        self._pending = False
        self._watchdog_seen = False

    # ---- interfaces ------------------------------------------------------------------------------------
    def state_interfaces(self) -> tuple[str, ...]:
        """``imu/roll``, ``imu/pitch``, ``imu/yaw`` [rad], ``imu/yaw_rate`` [rad/s], ``imu/stale`` (bool),
        ``tail/servo_command`` [rad], ``gait/amplitude`` [rad], ``gait/frequency`` [Hz], ``gait/bias``
        [rad] (the latest gait sent, None before one), ``gait/armed``, ``gait/last_rejection`` (reason or
        None), ``device/watchdog`` (the gait is zeroed by the watchdog), ``device/watchdog_trips``,
        ``device/time_s`` (device clock, wraps at 65.536 s), ``device/boot_id``, ``device/reboots``,
        ``link/rtt_s``, ``link/heartbeat_age_s``, ``link/budget`` (the stream's share of the link)."""
        return (
            "imu/roll",
            "imu/pitch",
            "imu/yaw",
            "imu/yaw_rate",
            "imu/stale",
            "tail/servo_command",
            "gait/amplitude",
            "gait/frequency",
            "gait/bias",
            "gait/armed",
            "gait/last_rejection",
            "device/watchdog",
            "device/watchdog_trips",
            "device/time_s",
            "device/boot_id",
            "device/reboots",
            "link/rtt_s",
            "link/heartbeat_age_s",
            "link/budget",
        )

    def command_interfaces(self) -> tuple[str, ...]:
        """``tail/amplitude`` [rad], ``tail/frequency`` [Hz], ``tail/bias`` [rad]."""
        return ("tail/amplitude", "tail/frequency", "tail/bias")

    def set_gait(self, amplitude_rad: float, frequency_hz: float, bias_rad: float = 0.0) -> None:
        """``write`` a whole gait."""
        self.write({"tail/amplitude": amplitude_rad, "tail/frequency": frequency_hz, "tail/bias": bias_rad})

    def check(self, amplitude_rad: float, frequency_hz: float, bias_rad: float) -> Gait:
        """Check a gait against the host's limits and encode it, without sending or changing state.

        Raises:
            LimitViolation: ``amplitude``, ``frequency`` or ``bias``.
        """
        return encode_gait(amplitude_rad, frequency_hz, bias_rad, self.config.limits)

    # ---- lifecycle hooks -------------------------------------------------------------------------------
    def on_configure(self) -> None:
        self._armed = False
        self._gait = None
        self._pending = False
        self._handshake()

    def on_activate(self) -> None:
        self._gait = None
        self._arm()

    def on_deactivate(self) -> None:
        self._armed = False
        result = self._request(MsgType.DISARM)
        if result != Result.ACCEPTED:
            raise LinkLost(f"{self.name}: DISARM refused: {result_name(result)}")

    # ---- the link --------------------------------------------------------------------------------------
    def heartbeat_frame(self) -> tuple[int, bytes]:
        if self._armed and self._gait is not None:
            self._pending = False
            return MsgType.SET_GAIT, self._gait.body()
        return MsgType.HEARTBEAT, b""

    def on_answer(self, payload: bytes) -> str | None:
        telemetry = TELEMETRY_BODY.unpack(payload)
        echo_seq, result, flags, boot_id = telemetry[:4]
        self._telemetry = telemetry
        if not self._note_answer(echo_seq, result, boot_id):
            return None
        echo_type = self._sent_types.get(echo_seq)
        if result != Result.ACCEPTED:
            self.last_rejection = (self._type_name(echo_type), result_name(result))
            if result == Result.NOT_ARMED and self._armed:
                self._armed = False
                self._resync = True
        watchdog = bool(flags & FLAG_WATCHDOG)
        if watchdog and not self._watchdog_seen:
            self.watchdog_trips += 1
        self._watchdog_seen = watchdog
        return None

    def unpack_ident(self, payload: bytes) -> tuple[FishIdentity, int, int]:
        echo_seq, dev, major, minor, boot, a, f0, f1, b, watchdog_ms = IDENT_BODY.unpack(payload)
        return FishIdentity(dev, (major, minor), boot, (a, f0, f1, b), watchdog_ms), echo_seq, boot

    def on_read(self) -> dict[str, object]:
        self._ensure_session()
        self._flush()
        return self._snapshot()

    def on_write(self, command: Mapping[str, object]) -> None:
        unknown = set(command) - set(self.command_interfaces())
        if unknown:
            names = self.command_interfaces()
            raise ValueError(f"unknown command interfaces {sorted(unknown)}; the fish's are {names}")
        self._ensure_session()
        if not self._armed:
            raise LinkLost(f"{self.name}: the device is not armed")
        base = self._gait.si if self._gait is not None else (0.0, self.config.limits.frequency_min_hz, 0.0)
        values = [command.get(name, b) for name, b in zip(self.command_interfaces(), base, strict=True)]
        gait = self.check(*values)
        self._gait = gait
        self._pending = True
        self._flush()

    # ---- internals -------------------------------------------------------------------------------------
    def _flush(self) -> None:
        """Send the pending gait if the stream's slot is free (at most ``gait_rate_hz`` frames a second)."""
        if not (self._pending and self._armed and self._gait is not None):
            return
        last = self.stats.last_sent_s
        if last is None or self.clock() - last >= 1.0 / self.config.gait_rate_hz - 1e-9:
            self.send_frame(MsgType.SET_GAIT, self._gait.body())
            self._pending = False

    def _snapshot(self) -> dict[str, object]:
        t = self._telemetry
        flags = t[2] if t else 0
        gait = self._gait.si if self._gait is not None else (None, None, None)
        return {
            "imu/roll": t[5] * ANGLE_LSB_RAD if t else None,
            "imu/pitch": t[6] * ANGLE_LSB_RAD if t else None,
            "imu/yaw": t[7] * ANGLE_LSB_RAD if t else None,
            "imu/yaw_rate": t[8] * RATE_LSB_RAD_S if t else None,
            "imu/stale": bool(flags & FLAG_IMU_STALE) if t else True,
            "tail/servo_command": math.radians(t[9] / 100.0) if t else None,
            "gait/amplitude": gait[0],
            "gait/frequency": gait[1],
            "gait/bias": gait[2],
            "gait/armed": bool(flags & FLAG_ARMED) and self._armed,
            "gait/last_rejection": self.last_rejection[1] if self.last_rejection else None,
            "device/watchdog": bool(flags & FLAG_WATCHDOG),
            "device/watchdog_trips": self.watchdog_trips,
            "device/time_s": t[4] / 1000.0 if t else None,
            "device/boot_id": self._boot_id,
            "device/reboots": self.stats.device_reboots,
            "link/rtt_s": self.stats.rtt_last_s,
            "link/heartbeat_age_s": self.stats.heartbeat_age_s(self.clock()),
            "link/budget": self.config.budget.utilisation,
        }

    def _ensure_session(self) -> None:
        if self._resync:
            self._resync = False
            gait = self._gait
            self._handshake()
            self._arm()
            self._gait, self._pending = gait, gait is not None  # the latest gait stands

    def _handshake(self) -> None:
        """HELLO -> IDENT, then the device's limits checked against the host's."""
        self._hello()
        a, f0, f1, b = self.config.limits.wire
        da, df0, df1, db = self.identity.limits_wire
        if a > da or f0 < df0 or f1 > df1 or b > db:
            raise ConfigError(
                f"{self.name}: the host's gait limits {self.config.limits.wire} are looser than the device's "
                f"{self.identity.limits_wire} (amplitude, frequency min/max, bias in 0.01 deg and mHz)"
            )

    def _arm(self) -> None:
        result = self._request(MsgType.ARM)
        if result != Result.ACCEPTED:
            raise LinkLost(f"{self.name}: ARM refused: {result_name(result)}")
        self._armed = True
