"""Emulated firmware of the tendon arm's stepper controller, stepping a softsim arm behind its bytes.

Written as the firmware would be: :meth:`ArmEmulator.service` is one pass of the main loop (every
millisecond or so). It advances each motor's trapezoidal ramp, watches for step loss, reads and answers
frames (every valid host frame gets a STATE, HELLO gets IDENT), checks every command again with its own
code against the configured soft limits and its hard limits, and runs the watchdog: once no valid frame
has come for ``watchdog_s`` (250 ms, bridges.md 3.2) every motor decelerates to a stop and holds, and
the controller disarms.

The motor model (ramp, rotor, encoder, index homing) is :mod:`bridges.emulators.stepper`. An injected
stall (:meth:`ArmEmulator.inject_stall`) swallows steps; step loss is declared when the driver's stall
flag is up (``stall_detection``) or the step count and the encoder (``encoder_counts_per_rev``) disagree
by more than ``step_loss_tolerance_usteps``. It faults the controller (every motor stops and holds, the
motor loses its home) until the next HOME. Homing drives each motor to the edge of its index flag at
``homing_speed_usteps_s`` and zeroes step count and encoder there. A reboot forgets the position (step
count 0, not homed), the configuration and the arming; the rotors stay where they were.

Plant [choice]: with a :class:`softsim.arm.plant.ArmPlant` (one world), each plant step commands the
rotors' angles [rad] (microsteps converted) as the capstan angles, so the arm's own capstan model follows
the ramps, and the tip's pose goes out on ``pose_transport`` as a camera tracker would send it
(:mod:`bridges.pose`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from bridges.arm_protocol import (
    CONFIG_BODY,
    HOST_TYPES,
    IDENT_BODY,
    MOTOR_COUNT,
    MOTOR_HOMED,
    MOTOR_MOVING,
    MOTOR_STALL,
    MOTOR_STEP_LOSS,
    SET_TARGETS_BODY,
    STATE_ARMED,
    STATE_CONFIGURED,
    STATE_FAULT,
    STATE_HEAD,
    STATE_HOMED,
    STATE_HOMING,
    STATE_MOTOR,
    STATE_WATCHDOG,
    MotionLimits,
    MotorGeometry,
    MsgType,
    Result,
)
from bridges.emulators.base import EmulatedFirmware
from bridges.emulators.records import CommandRecord, EventRecord  # noqa: F401 - importable here
from bridges.emulators.stepper import StepperAxis
from bridges.errors import ConfigError
from bridges.framing import Frame, FrameDecoder
from bridges.pose import encode_pose
from bridges.transport import Transport

logger = logging.getLogger(__name__)

MAX_MOTION_STEP_S = 0.001
"""Longest integration step of the motor ramps [s]; a longer service interval is split."""


@dataclass(frozen=True, kw_only=True)
class ArmDeviceConfig:
    """Settings of the emulated controller (what its firmware would hold in flash).

    Raises:
        ConfigError: naming the field.
    """

    geometry: MotorGeometry = field(default_factory=MotorGeometry)
    """Steps, microsteps and capstan radius (reported in IDENT)."""
    hard_limits: MotionLimits | None = None
    """Hard travel (+-``soft_max_usteps[0]``), top speed and acceleration; CONFIG must stay within.
    None: :meth:`MotionLimits.from_rod_arm`, softsim's one turn, 3 rev/s, 200 rad/s^2."""
    watchdog_s: float = 0.25
    """No valid frame for this long [s]: decelerate, hold, disarm (bridges.md 3.2: 250 ms)."""
    encoder_counts_per_rev: int = 4096
    """Encoder resolution [counts/rev] (a 12-bit magnetic encoder on the motor shaft [choice]); 0: none."""
    stall_detection: bool = True
    """The drivers report stalls (a StallGuard-class DIAG output [choice])."""
    step_loss_tolerance_usteps: int = 32
    """Largest |step count - encoder| [usteps] before step loss is declared: two full steps [choice]."""
    homing_speed_usteps_s: int = 800
    """Homing speed [usteps/s] (a quarter turn per second) [choice]."""
    device_id: int = 0xA4E0_0001
    """Device identifier reported in IDENT (u32)."""
    firmware_version: tuple[int, int] = (1, 0)
    """Firmware version (major, minor) reported in IDENT."""

    def __post_init__(self):
        if self.hard_limits is None:
            object.__setattr__(self, "hard_limits", MotionLimits.from_rod_arm(self.geometry))
        travel = self.hard_limits.soft_max_usteps
        if len(set(travel)) != 1 or self.hard_limits.soft_min_usteps != tuple(-t for t in travel) or travel[0] < 1:
            raise ConfigError("hard_limits must give every motor the same symmetric travel +-T, T >= 1")
        if not isinstance(self.watchdog_s, int | float) or not 0 < self.watchdog_s < 10:
            raise ConfigError(f"watchdog_s = {self.watchdog_s!r} s must lie in (0, 10)")
        for name, low, high in (
            ("encoder_counts_per_rev", 0, 0xFFFF),
            ("step_loss_tolerance_usteps", 1, 1 << 20),
            ("homing_speed_usteps_s", 1, self.hard_limits.max_speed_usteps_s),
            ("device_id", 0, 0xFFFFFFFF),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise ConfigError(f"{name} = {v!r} must be an integer in {low}..{high}")

    @property
    def travel_usteps(self) -> int:
        """Hard travel each way [usteps]."""
        return self.hard_limits.soft_max_usteps[0]


@dataclass(slots=True)
class ExecutedTargets:
    """One SET_TARGETS the controller took on."""

    time_s: float
    frame_seq: int
    boot_id: int
    usteps: tuple[int, ...]
    speed_usteps_s: int
    accel_usteps_s2: int


def make_arm_plant(*, seed: int = 0, control_dt: float = 0.02, config=None, camera=None):
    """A one-arm :class:`softsim.arm.plant.ArmPlant` on the CPU for the emulator (imports Warp).

    Args:
        seed: the camera noise's seed.
        control_dt: plant step [s]: the rotor angles are sampled and the tip pose sent at this period
            (50 Hz [choice], softsim's default).
        config: a :class:`softsim.arm.config.RodArmConfig`; the default arm if None.
        camera: a :class:`softsim.arm.config.CameraConfig`; noise-free, no latency if None.
    """
    from softsim.arm.plant import ArmPlant

    plant = ArmPlant(config, world_count=1, device="cpu", seed=seed, control_dt=control_dt, camera=camera)
    plant.reset()
    return plant


class ArmEmulator(EmulatedFirmware):
    """The stepper controller's firmware behind a transport.

    Args:
        transport: the device end of the link (a pty, a TCP server, a :class:`~bridges.linkdouble.LinkEnd`).
        config: device settings.
        clock: monotonic time source [s] (the :class:`~bridges.linkdouble.SimClock` in tests).
        plant: an arm plant (:func:`make_arm_plant`) driven by the rotors, or None.
        pose_transport: where the tip's pose goes after each plant step (a datagram transport), or None.
        seed: seed of the boot ids; None draws them from ``secrets``.
        on_record: called with each :class:`CommandRecord` and :class:`EventRecord` as it is logged.
    """

    _logger = logger

    def __init__(
        self,
        transport: Transport,
        *,
        config: ArmDeviceConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        plant=None,
        pose_transport: Transport | None = None,
        seed: int | None = None,
        on_record: Callable[[object], None] | None = None,
    ):
        super().__init__(
            transport,
            config=config if config is not None else ArmDeviceConfig(),
            clock=clock,
            plant=plant,
            seed=seed,
            on_record=on_record,
        )
        self.geometry = self.config.geometry
        self.pose_transport = pose_transport
        if plant is not None:
            limit = plant.config.capstan_angle_limit
            if self.geometry.to_rad(self.config.travel_usteps) > limit:
                raise ConfigError(f"the device's travel exceeds the plant's capstan_angle_limit of {limit} rad")
        self.motors = [StepperAxis() for _ in range(MOTOR_COUNT)]
        """The four motors (rotors kept across reboots)."""
        self.executed: list[ExecutedTargets] = []
        """Every SET_TARGETS taken on (kept across reboots)."""
        self.boot_id = 0
        self._last_motion_s = self.clock()
        self._pose_seq = 0
        self._boot()

    # ---- public ----------------------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def homed(self) -> bool:
        return all(m.homed for m in self.motors)

    @property
    def fault(self) -> bool:
        return self._fault

    @property
    def watchdog_tripped(self) -> bool:
        """The watchdog stopped the motors since the last ARM."""
        return self._watchdog_flag

    def rotor_angles(self) -> list[float]:
        """The rotors' angles [rad] (what the capstans really turned to)."""
        return [self.geometry.to_rad(m.rotor) for m in self.motors]

    def service(self, wait_s: float = 0.0) -> None:
        """One pass of the main loop: move the motors, read and answer frames (waiting up to ``wait_s`` [s]
        for the first), run the watchdog, step the plant."""
        self._move(self.clock())
        self._receive(wait_s, self._handle_all)
        now = self.clock()
        self._move(now)
        busy = self._armed or any(m.moving for m in self.motors)
        if busy and not self._watchdog_active and now - self._last_valid_s > self.config.watchdog_s:
            self._watchdog_active = True
            self._watchdog_flag = True
            self._stop_all()
            self._armed = False
            self._event("watchdog", f"no valid frame for {now - self._last_valid_s:.3f} s: decelerate and hold")
        if self.plant_running:
            self._step_plant(now)

    def inject_stall(self, motor: int, usteps: float) -> None:
        """The next ``usteps`` microsteps issued to ``motor`` do not turn its rotor (a mechanical stall)."""
        self.motors[motor].slip += float(usteps)
        self._event("stall_injected", f"motor {motor}: {usteps} usteps will be lost")

    def reboot(self) -> None:
        """Reboot: motors stopped where they are, position, configuration and arming forgotten, a fresh boot
        id."""
        self.boot_count += 1
        self._boot()
        self._event("reboot", f"boot {self.boot_count}, boot id 0x{self.boot_id:04X}")

    def close(self) -> None:
        """Stop and hold, close the transport."""
        self._stop_all()
        self.transport.close()

    # ---- boot, motion ----------------------------------------------------------------------------------
    def _boot(self) -> None:
        self.boot_id = self._draw_boot_id(self.boot_id, 16)
        self._boot_s = self.clock()
        self._decoder = FrameDecoder()
        self._frame_seq = 0
        self._limits: MotionLimits | None = None
        self._armed = self._fault = self._watchdog_flag = self._watchdog_active = False
        self._last_valid_s = self.clock()
        for m in self.motors:
            m.boot()

    def _move(self, now_s: float) -> None:
        dt_total = now_s - self._last_motion_s
        if dt_total <= 0:
            return
        self._last_motion_s = now_s
        steps = max(1, math.ceil(dt_total / MAX_MOTION_STEP_S - 1e-9))
        dt = dt_total / steps
        c = self.config
        lim = self._limits or c.hard_limits
        for _ in range(steps):
            for k, m in enumerate(self.motors):
                before = m.position
                if m.homing_dir:
                    m.home_step(dt, float(c.homing_speed_usteps_s))
                else:
                    m.ramp(dt, lim.soft_min_usteps[k], lim.soft_max_usteps[k], float(lim.max_accel_usteps_s2))
                m.turn_rotor(m.position - before, c.stall_detection)
                if m.homing_dir:
                    if m.at_index_edge():
                        self._event("homed", f"motor {k} at the index edge (rotor {m.rotor:+.2f} usteps)")
                    elif m.homing_travel > 2 * c.travel_usteps + 2:
                        self._fault_now(k, "homing found no index edge within twice the travel")
                elif not self._fault:
                    self._check_step_loss(k, m)

    def _check_step_loss(self, k: int, m: StepperAxis) -> None:
        c = self.config
        deviation = 0
        if c.encoder_counts_per_rev:
            reading = m.encoder_usteps(c.encoder_counts_per_rev, self.geometry.usteps_per_rev)
            deviation = abs(round(m.position) - reading)
        if m.stall or deviation > c.step_loss_tolerance_usteps:
            m.step_loss = True
            m.homed = False
            self._fault_now(k, f"step loss ({'stall flag' if m.stall else f'encoder off by {deviation} usteps'})")

    def _fault_now(self, k: int, why: str) -> None:
        self._fault = True
        self._armed = False
        self._stop_all()
        self._event("fault", f"motor {k}: {why}; every motor decelerates and holds")

    def _stop_all(self) -> None:
        """Decelerate every motor to a stop at the configured (else the hard) acceleration and hold."""
        accel = float((self._limits or self.config.hard_limits).max_accel_usteps_s2)
        for m in self.motors:
            m.stop(accel)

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
        body = frame.payload
        sizes = {MsgType.CONFIG: CONFIG_BODY.size, MsgType.SET_TARGETS: SET_TARGETS_BODY.size}
        if len(body) != sizes.get(t, 0):
            self._answer(frame, now_s, Result.MALFORMED)
            return
        if t == MsgType.HELLO:
            self._send_ident(frame.seq)
            self._log(CommandRecord(now_s, frame.seq, t, "hello"))
            return
        self._answer(frame, now_s, self._command(t, body, frame.seq, now_s))

    def _command(self, t: int, body: bytes, seq: int, now_s: float) -> Result:
        homing = any(m.homing_dir for m in self.motors)
        if t == MsgType.HEARTBEAT:
            return Result.ACCEPTED
        if t == MsgType.DISARM:
            self._armed = False
            self._stop_all()
            return Result.ACCEPTED
        if t == MsgType.CONFIG:
            return self._configure(body, homing)
        if self._limits is None:
            return Result.NOT_CONFIGURED
        if t == MsgType.HOME:
            self._armed = self._fault = self._watchdog_flag = False
            for m in self.motors:
                m.start_homing()
            self._event("homing", "every motor seeks its index edge")
            return Result.ACCEPTED
        if self._fault:
            return Result.FAULT
        if homing:
            return Result.HOMING
        if not self.homed:
            return Result.NOT_HOMED
        if t == MsgType.ARM:
            self._armed, self._watchdog_flag = True, False
            for m in self.motors:
                m.target = round(m.position) if m.velocity == 0.0 else m.target
            return Result.ACCEPTED
        if not self._armed:
            return Result.NOT_ARMED
        *targets, speed, accel = SET_TARGETS_BODY.unpack(body)
        lim = self._limits
        for k, x in enumerate(targets):
            if x < lim.soft_min_usteps[k]:
                return Result.SOFT_LIMIT_MIN
            if x > lim.soft_max_usteps[k]:
                return Result.SOFT_LIMIT_MAX
        if not 0 < speed <= lim.max_speed_usteps_s:
            return Result.SPEED
        if not 0 < accel <= lim.max_accel_usteps_s2:
            return Result.ACCELERATION
        for m, x in zip(self.motors, targets, strict=True):
            m.target, m.speed, m.accel = x, float(speed), float(accel)
        self.executed.append(ExecutedTargets(now_s, seq, self.boot_id, tuple(targets), speed, accel))
        return Result.ACCEPTED

    def _configure(self, body: bytes, homing: bool) -> Result:
        if self._armed:
            return Result.ARMED
        if homing:
            return Result.HOMING
        values = CONFIG_BODY.unpack(body)
        lows, highs, speed, accel = values[:4], values[4:8], values[8], values[9]
        hard, travel = self.config.hard_limits, self.config.travel_usteps
        if any(lo > hi or lo < -travel or hi > travel for lo, hi in zip(lows, highs, strict=True)):
            return Result.TRAVEL
        if not 0 < speed <= hard.max_speed_usteps_s:
            return Result.SPEED
        if not 0 < accel <= hard.max_accel_usteps_s2:
            return Result.ACCELERATION
        self._limits = MotionLimits(
            soft_min_usteps=tuple(lows),
            soft_max_usteps=tuple(highs),
            max_speed_usteps_s=speed,
            max_accel_usteps_s2=accel,
        )
        return Result.ACCEPTED

    # ---- replies ---------------------------------------------------------------------------------------
    def _send_ident(self, echo_seq: int) -> None:
        c, g = self.config, self.geometry
        hard = c.hard_limits
        body = IDENT_BODY.pack(
            echo_seq,
            c.device_id,
            *c.firmware_version,
            MOTOR_COUNT,
            g.steps_per_rev,
            g.microsteps,
            g.radius_um,
            c.encoder_counts_per_rev,
            self.boot_id,
            c.travel_usteps,
            hard.max_speed_usteps_s,
            hard.max_accel_usteps_s2,
            int(c.stall_detection),
        )
        self._send(MsgType.IDENT, body)

    def _answer(self, frame: Frame, now_s: float, result: Result) -> None:
        flags = (
            (STATE_CONFIGURED if self._limits is not None else 0)
            | (STATE_HOMED if self.homed else 0)
            | (STATE_HOMING if any(m.homing_dir for m in self.motors) else 0)
            | (STATE_ARMED if self._armed else 0)
            | (STATE_WATCHDOG if self._watchdog_flag else 0)
            | (STATE_FAULT if self._fault else 0)
        )
        uptime_ms = round((now_s - self._boot_s) * 1000) & 0xFFFFFFFF
        body = STATE_HEAD.pack(frame.seq, frame.msg_type, int(result), flags, self.boot_id, uptime_ms)
        for m in self.motors:
            mflags = (
                (MOTOR_MOVING if m.moving else 0)
                | (MOTOR_HOMED if m.homed else 0)
                | (MOTOR_STALL if m.stall else 0)
                | (MOTOR_STEP_LOSS if m.step_loss else 0)
            )
            enc = m.encoder_usteps(self.config.encoder_counts_per_rev, self.geometry.usteps_per_rev)
            body += STATE_MOTOR.pack(round(m.position), enc, mflags)
        self._send(MsgType.STATE, body)
        self._log(CommandRecord(now_s, frame.seq, frame.msg_type, "accepted" if result == 0 else result.reason))

    # ---- plant -----------------------------------------------------------------------------------------
    def _step_plant(self, now_s: float) -> None:
        import numpy as np

        plant = self.plant
        while now_s >= self._plant_t0_s + (self._plant_steps + 1) * plant.dt - 1e-9:
            obs = plant.step(np.array([self.rotor_angles()]))
            self._plant_steps += 1
            self.last_observation = obs
            self._on_plant_observation(obs, self._plant_t0_s + self._plant_steps * plant.dt)

    def _on_plant_observation(self, obs, time_s: float) -> None:
        """The tracker's datagrams of one image: the tip (marker 0, with its orientation), then each of the
        plant's markers (ids 1, 2, ...: points, sent with the identity orientation)."""
        if self.pose_transport is None:
            return
        poses = [(0, obs[0, :3], obs[0, 3:7])]
        markers = range(len(self.plant.markers))
        poses += [(1 + i, obs[0, 11 + 3 * i : 14 + 3 * i], (0.0, 0.0, 0.0, 1.0)) for i in markers]
        for marker, position, orientation in poses:
            self.pose_transport.send(encode_pose(self._pose_seq, time_s, position, orientation, marker_id=marker))
            self._pose_seq += 1
