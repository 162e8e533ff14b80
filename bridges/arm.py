"""Host side of the tendon arm: four steppers on capstans over USB serial, and the tip's pose stream.

The stepper controller (research/bridges.md 3) takes absolute microstep targets with a speed and an
acceleration limit and ramps each motor trapezoidally; it checks soft limits itself, detects step loss
(an encoder or the driver's stall flag) and runs a watchdog: no valid frame for 250 ms and every motor
decelerates and holds. This bridge checks every command against the same limits before it sends
(:func:`~bridges.arm_protocol.encode_targets`; a value over a limit raises
:class:`~bridges.errors.LimitViolation` naming it, nothing is clamped), converts capstan angles [rad] to
microsteps, and reads the tip's pose from a camera tracker's UDP stream (:class:`~bridges.pose.PoseSource`).
The wire format is :mod:`bridges.arm_protocol`; the emulated firmware is :mod:`bridges.emulators.arm`.

Example::

    with ArmBridge("/dev/ttyACM0", pose=PoseSource("udp://0.0.0.0:5006")) as arm:  # home, then arm
        arm.move_to([0.5, 0.0, 0.0, 0.0])          # capstan angles [rad]
        while True:
            state = arm.read()                     # at least every heartbeat period (0.15 s)
            ...
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from bridges.arm_protocol import (
    IDENT_BODY,
    MOTOR_COUNT,
    MOTOR_MOVING,
    MOTOR_STALL,
    MOTOR_STEP_LOSS,
    STATE_BYTES,
    STATE_FAULT,
    STATE_HEAD,
    STATE_HOMED,
    STATE_HOMING,
    STATE_MOTOR,
    STATE_WATCHDOG,
    ArmIdentity,
    MotionLimits,
    MotorGeometry,
    MsgType,
    Result,
    Targets,
    encode_targets,
    result_name,
)
from bridges.device_bridge import ArmedDeviceBridge
from bridges.errors import ConfigError, DeviceFault, LinkLost
from bridges.lifecycle import LinkConfig, TransportSource
from bridges.pose import PoseSource

DEFAULT_BAUDRATE = 115200
"""Line rate of the USB serial link [bit/s] (bridges.md 3.2: 23-byte frames take 2.4 ms at 115200)."""


def _default_link() -> LinkConfig:
    return LinkConfig(heartbeat_period_s=0.15, link_timeout_s=0.6, handshake_timeout_s=1.0)


@dataclass(frozen=True, kw_only=True)
class ArmConfig:
    """Host-side settings of the arm bridge.

    Raises:
        ConfigError: naming the field.
    """

    geometry: MotorGeometry = field(default_factory=MotorGeometry)
    """Steps, microsteps and capstan radius; IDENT must report the same."""
    limits: MotionLimits | None = None
    """Soft limits and motion limits; None: :meth:`MotionLimits.from_rod_arm` (softsim's arm)."""
    link: LinkConfig = field(default_factory=_default_link)
    """Link timing. Heartbeats every 0.15 s [choice]: the device's 250 ms watchdog (bridges.md 3.2) then
    stops the arm within two heartbeat periods of the host going silent (issue 18). bridges.md 3.2 asks
    for frames at >= 20 Hz: a control loop that writes targets at its rate (50 Hz for softsim's arm)
    gives that, and heartbeats fill only the gaps. Link lost after 0.6 s without a valid frame."""
    baudrate: int = DEFAULT_BAUDRATE
    """Line rate of a native port [bit/s]."""
    home_on_activate: bool = True
    """``activate`` homes the arm if the device is not homed (after power-up, a reboot or a step loss);
    with False it raises :class:`~bridges.errors.DeviceFault` instead."""
    homing_timeout_s: float = 30.0
    """Longest homing [s] (a full turn at the emulator's 800 usteps/s takes 4 s) [choice]."""
    step_loss_tolerance_usteps: int = 32
    """The host's own step-loss check, besides the device's: largest |step count - encoder| [usteps]
    before it raises. Two full steps at 1/16 [choice]: a loaded hybrid stepper's rotor lags its field by
    up to about one full step, and a lost step slips a whole pole pitch (four full steps, 64 usteps)."""
    disarm_attempts: int = 3
    """DISARM frames :meth:`ArmBridge.on_error` sends without waiting [choice]."""

    def __post_init__(self):
        if self.limits is None:
            object.__setattr__(self, "limits", MotionLimits.from_rod_arm(self.geometry))
        if not isinstance(self.limits, MotionLimits):
            raise ConfigError(f"limits must be a MotionLimits, got {type(self.limits).__name__}")
        if not math.isfinite(self.homing_timeout_s) or self.homing_timeout_s <= 0:
            raise ConfigError(f"homing_timeout_s = {self.homing_timeout_s!r} s must be a finite number > 0")
        for name in ("baudrate", "step_loss_tolerance_usteps", "disarm_attempts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name} = {v!r} must be an integer >= 1")


class ArmBridge(ArmedDeviceBridge):
    """Host bridge of the stepper arm.

    Command interfaces (``write``): ``capstan_<k>/position`` [rad] for k = 0..3 (absolute; a capstan not
    named keeps its target), ``arm/speed`` [rad/s] and ``arm/acceleration`` [rad/s^2] (this move's
    limits; the configured maxima if not given).

    * ``configure``: HELLO -> IDENT (geometry and hard limits checked against the config), DISARM,
      CONFIG (soft limits, top speed and acceleration).
    * ``activate``: HOME if the device is not homed, then ARM; the arm holds where it is.
    * ``deactivate``: DISARM, confirmed once every motor has stopped.
    * ``on_error``: :attr:`ArmConfig.disarm_attempts` DISARMs without waiting; the device's watchdog
      stops the arm anyway once the host's frames stop.
    * Heartbeats resend the latest targets (idempotent, latest wins).
    * A device reboot (a new boot id in STATE) makes the next ``read``/``write`` re-configure: HELLO,
      CONFIG, HOME, ARM; the latest targets then stand again.
    * Step loss or a stall flag raises :class:`~bridges.errors.DeviceFault`; the device's watchdog
      having stopped the arm raises :class:`~bridges.errors.LinkLost`.

    Args:
        transport: a serial URL, an open transport or a factory (:data:`~bridges.lifecycle.TransportSource`).
        config: geometry, limits and link timing.
        pose: the tip's pose stream, read on every ``read`` (its transport is the caller's).
        clock: monotonic time source [s].
        name: how messages name this link.
    """

    device_name = "arm"
    msg_types = MsgType
    answer_type = MsgType.STATE
    answer_size = STATE_BYTES
    ident_size = IDENT_BODY.size

    def __init__(
        self,
        transport: TransportSource,
        *,
        config: ArmConfig | None = None,
        pose: PoseSource | None = None,
        clock: Callable[[], float] = time.monotonic,
        name: str | None = None,
    ):
        super().__init__(transport, config=config if config is not None else ArmConfig(), clock=clock, name=name)
        self.geometry = self.config.geometry
        self.pose = pose
        self.identity: ArmIdentity | None = None
        """The device's identity from the last handshake."""
        self._flags = 0
        self._motors: tuple = ()
        self._targets: Targets | None = None

    # ---- interfaces ------------------------------------------------------------------------------------
    def state_interfaces(self) -> tuple[str, ...]:
        """Per motor k: ``capstan_k/position`` and ``capstan_k/encoder`` [rad], ``capstan_k/target``
        [rad] (None before the first command), ``tendon_k/displacement`` [m] (tendon wound in, r x
        angle); ``arm/armed``, ``arm/homed``, ``arm/moving`` (bool), ``arm/last_rejection`` (reason or
        None); ``tip/position`` [m] and ``tip/orientation`` (x, y, z, w) of the newest fresh pose (None
        without one), ``tip/age_s`` [s]; ``device/boot_id``, ``device/reboots``, ``link/rtt_s``,
        ``link/heartbeat_age_s``."""
        per_motor = [
            f"{part}_{k}/{q}"
            for k in range(MOTOR_COUNT)
            for part, q in (("capstan", "position"), ("capstan", "encoder"), ("capstan", "target"))
        ] + [f"tendon_{k}/displacement" for k in range(MOTOR_COUNT)]
        return (
            *per_motor,
            "arm/armed",
            "arm/homed",
            "arm/moving",
            "arm/last_rejection",
            "tip/position",
            "tip/orientation",
            "tip/age_s",
            "device/boot_id",
            "device/reboots",
            "link/rtt_s",
            "link/heartbeat_age_s",
        )

    def command_interfaces(self) -> tuple[str, ...]:
        """``capstan_k/position`` [rad] for k = 0..3, ``arm/speed`` [rad/s], ``arm/acceleration``
        [rad/s^2]."""
        return (*(f"capstan_{k}/position" for k in range(MOTOR_COUNT)), "arm/speed", "arm/acceleration")

    def move_to(self, angles_rad, *, speed_rad_s: float | None = None, accel_rad_s2: float | None = None) -> None:
        """``write`` all four capstan angles [rad] (and optionally this move's speed and acceleration)."""
        command = {f"capstan_{k}/position": a for k, a in enumerate(angles_rad)}
        if speed_rad_s is not None:
            command["arm/speed"] = speed_rad_s
        if accel_rad_s2 is not None:
            command["arm/acceleration"] = accel_rad_s2
        self.write(command)

    def check(self, angles_rad, speed_rad_s: float | None = None, accel_rad_s2: float | None = None) -> Targets:
        """Check a move against every host-side limit and encode it, without sending or changing state.

        Raises:
            LimitViolation: naming the first limit violated (``detail`` names the motor).
        """
        lim, g = self.config.limits, self.geometry
        speed = lim.max_speed_usteps_s / g.usteps_per_rad if speed_rad_s is None else speed_rad_s
        accel = lim.max_accel_usteps_s2 / g.usteps_per_rad if accel_rad_s2 is None else accel_rad_s2
        return encode_targets(angles_rad, speed, accel, lim, g)

    # ---- lifecycle hooks -------------------------------------------------------------------------------
    def on_configure(self) -> None:
        self._boot_id = None
        self._armed = False
        self._targets = None
        self._resync = False
        self._session()

    def on_activate(self) -> None:
        self._targets = None  # hold where the arm is; the next write moves it
        self._home_and_arm()

    def on_deactivate(self) -> None:
        self._armed = False
        self._request(MsgType.DISARM)
        timeout = self.link_config.handshake_timeout_s
        if not self._wait(lambda: not self._moving(), timeout):
            raise LinkLost(f"{self.name}: the motors did not report a stop within {timeout} s")

    # ---- the link --------------------------------------------------------------------------------------
    def heartbeat_frame(self) -> tuple[int, bytes]:
        if self._armed and self._targets is not None:
            return MsgType.SET_TARGETS, self._targets.body()
        return MsgType.HEARTBEAT, b""

    def on_answer(self, payload: bytes) -> str | None:
        echo_seq, echo_type, result, flags, boot_id, _uptime = STATE_HEAD.unpack_from(payload)
        motors = tuple(
            STATE_MOTOR.unpack_from(payload, STATE_HEAD.size + k * STATE_MOTOR.size) for k in range(MOTOR_COUNT)
        )
        self._flags, self._motors = flags, motors
        if not self._note_answer(echo_seq, result, boot_id):
            return None
        if result != Result.ACCEPTED:
            self.last_rejection = (self._type_name(echo_type), result_name(result))
        if self._armed:
            self._check_motion(flags, motors)
        return None

    def unpack_ident(self, payload: bytes) -> tuple[ArmIdentity, int, int]:
        ident = ArmIdentity.unpack(payload)
        return ident, ident.echo_seq, ident.boot_id

    def on_read(self) -> dict[str, object]:
        self._ensure_session()
        return self._snapshot()

    def on_write(self, command: Mapping[str, object]) -> None:
        unknown = set(command) - set(self.command_interfaces())
        if unknown:
            raise ValueError(f"unknown command interfaces {sorted(unknown)}; the arm's are {self.command_interfaces()}")
        self._ensure_session()
        if not self._armed:
            raise LinkLost(f"{self.name}: the device is not armed")
        g = self.geometry
        base = self._targets.usteps if self._targets is not None else tuple(m[0] for m in self._motors)
        angles = [command.get(f"capstan_{k}/position", g.to_rad(base[k])) for k in range(MOTOR_COUNT)]
        targets = self.check(angles, command.get("arm/speed"), command.get("arm/acceleration"))
        self.send_frame(MsgType.SET_TARGETS, targets.body())
        self._targets = targets

    # ---- internals -------------------------------------------------------------------------------------
    def _snapshot(self) -> dict[str, object]:
        g, now = self.geometry, self.clock()
        out: dict[str, object] = {}
        for k in range(MOTOR_COUNT):
            pos, enc, _ = self._motors[k] if self._motors else (0, 0, 0)
            out[f"capstan_{k}/position"] = g.to_rad(pos)
            out[f"capstan_{k}/encoder"] = g.to_rad(enc)
            out[f"capstan_{k}/target"] = None if self._targets is None else g.to_rad(self._targets.usteps[k])
            out[f"tendon_{k}/displacement"] = g.tendon_m(pos)
        sample = None
        if self.pose is not None:
            self.pose.poll()
            sample = self.pose.fresh()
        out.update(
            {
                "arm/armed": self._armed,
                "arm/homed": bool(self._flags & STATE_HOMED),
                "arm/moving": self._moving(),
                "arm/last_rejection": self.last_rejection[1] if self.last_rejection else None,
                "tip/position": None if sample is None else sample.position,
                "tip/orientation": None if sample is None else sample.orientation,
                "tip/age_s": math.inf if sample is None else now - sample.received_s,
                "device/boot_id": self._boot_id,
                "device/reboots": self.stats.device_reboots,
                "link/rtt_s": self.stats.rtt_last_s,
                "link/heartbeat_age_s": self.stats.heartbeat_age_s(now),
            }
        )
        return out

    def _moving(self) -> bool:
        return any(m[2] & MOTOR_MOVING for m in self._motors) or bool(self._flags & STATE_HOMING)

    def _check_motion(self, flags: int, motors) -> None:
        if flags & STATE_WATCHDOG:
            self._armed = False
            raise LinkLost(
                f"{self.name}: the device's watchdog stopped the arm (no valid frame from the host in time); it holds"
            )
        has_encoder = self.identity is not None and self.identity.encoder_counts_per_rev > 0
        tolerance = self.config.step_loss_tolerance_usteps
        for k, (pos, enc, mflags) in enumerate(motors):
            if mflags & (MOTOR_STEP_LOSS | MOTOR_STALL) or (has_encoder and abs(pos - enc) > tolerance):
                self._armed = False
                why = "stall flag" if mflags & MOTOR_STALL else "encoder"
                raise DeviceFault(
                    f"{self.name}: step loss on motor {k} ({why}): step count {pos}, encoder {enc} usteps; "
                    "the arm holds, activate again to re-home"
                )
        if flags & STATE_FAULT:
            self._armed = False
            raise DeviceFault(f"{self.name}: the device reports a fault; activate again to re-home")

    def _ensure_session(self) -> None:
        if self._resync:
            self._resync = False
            targets = self._targets
            self._session()
            self._home_and_arm()
            self._targets = targets  # the latest setpoint stands; the next heartbeat resends it

    def _session(self) -> None:
        """HELLO -> IDENT, then DISARM and CONFIG."""
        self._hello()
        self.identity.check(self.geometry, self.config.limits, self.name)
        self._request(MsgType.DISARM)
        result = self._request(MsgType.CONFIG, self.config.limits.body())
        if result != Result.ACCEPTED:
            raise ConfigError(f"{self.name}: the device refused CONFIG: {result_name(result)}")

    def _home_and_arm(self) -> None:
        if not self._flags & STATE_HOMED:
            if not self.config.home_on_activate:
                raise DeviceFault(f"{self.name}: the device is not homed (home_on_activate is False)")
            result = self._request(MsgType.HOME)
            if result != Result.ACCEPTED:
                raise DeviceFault(f"{self.name}: the device refused HOME: {result_name(result)}")
            homed = self._wait(
                lambda: self._flags & STATE_HOMED and not self._flags & STATE_HOMING, self.config.homing_timeout_s
            )
            if not homed:
                raise DeviceFault(f"{self.name}: homing did not finish within {self.config.homing_timeout_s} s")
        result = self._request(MsgType.ARM)
        if result != Result.ACCEPTED:
            raise DeviceFault(f"{self.name}: the device refused ARM: {result_name(result)}")
        self._armed = True

    def _wait(self, predicate: Callable[[], object], timeout_s: float) -> bool:
        """Poll with heartbeats until ``predicate()`` holds or ``timeout_s`` has passed."""
        deadline = self.clock() + timeout_s
        while not predicate():
            remaining = deadline - self.clock()
            if remaining <= 0:
                return False
            self._heartbeat_if_due()
            self.poll(min(remaining, self.link_config.heartbeat_period_s))
        return True
