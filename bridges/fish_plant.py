"""The fish as a plant behind its radio: each world a fish behind the emulated STM32, commanded through the
host bridge over the APC220 as the link double models it, and filmed by an overhead camera, on a simulated
clock.

:class:`EmulatedFishPlant` has the ``reset(*, seed) -> obs`` / ``step(u) -> obs``, period (0.1 s) and specs
of :class:`softsim.fish.FishPlant` (DESIGN.md "Plant"; ``softsim.fish.observe``), so its observations are
what the fish's dataset store and models expect; but every gait goes the way it goes in the lab: through
:class:`bridges.fish.FishBridge` (limits checked, never clamped; paced at 10 Hz), over the radio (960 B/s,
half duplex, ``radio_latency_s`` each way), into the emulated firmware (:class:`bridges.emulators.fish.
FishEmulator`: the tail's oscillator, its own limits, the watchdog, the JY901B's bytes), with the fish behind
it: softsim's (:func:`bridges.emulators.fish.make_fish_plant`) or the lab twin
(:class:`bridges.twins.fish.FishTwinPlant`). The device steps the fish every 20 ms, holding the gait it runs.

What the host observes, and how a lab gets it:

* ``x``, ``y``: the overhead camera's tracker stream, one pose datagram per 20 ms frame over a datagram link
  (:class:`bridges.pose.PoseSource`; float32 on the wire; the camera's noise and latency from
  :class:`TankCamera`, lost datagrams from :class:`FishLinkTiming`), the newest pose at the period's end;
* ``heading``: the IMU's yaw from the newest TELEMETRY, unwrapped on the host (the JY901B reports +-180 deg);
  ``yaw_rate`` and ``imu_gyro_z``: its gyro z; ``imu_yaw``: its yaw as reported;
* ``forward_speed`` (no sensor gives it): the tracker's displacement since the last period over the
  frames' time difference, along the heading; 0 at reset (the fish starts at rest);
* ``imu_accel_x``, ``imu_accel_y``: the telemetry does not carry the accelerometer (the radio's budget,
  research/bridges.md 2), so the host differentiates the tracker's velocity estimate once more and turns it
  into the body frame by the heading; 0 at reset.

Timing of one period of one world: the host writes the gait at the period's start; its frame (14 bytes)
reaches the STM32 about 65 ms later and runs from the next 20 ms plant step, so a gait acts some 80 ms
after it is written. TELEMETRY answers each frame, and its 26 bytes reach the host about 140 ms after the
frame left: the heading and yaw rate of an observation are the IMU's of about 0.14 s earlier (two
periods' frames in flight over a 9600-baud radio). The position is the camera's of the period's end (less
the camera's latency).

Worlds are separate rigs, each with a clock of its own. The clocks are simulated, as in
:mod:`bridges.arm_plant`; ``realtime=True`` paces each period to the wall clock and counts the overruns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridges.emulated_plant import (
    FilmedPlant,
    PacedEmulatedPlant,
    check_frame_latency,
    check_number,
    check_twin_arguments,
    per_world_parameters,
    trial_time,
    world_parameters,
    wrap_angle,
)
from bridges.emulators.fish import FishDeviceConfig, FishEmulator
from bridges.errors import LinkLost
from bridges.fish import FishBridge, FishConfig
from bridges.linkdouble import LinkDouble, LinkFaults, SimClock
from bridges.pose import PoseSource
from softsim.fish.observe import ACCEL_RANGE, ACT_SPEC, OBS_SPEC

__all__ = ["FIRMWARE_TICK_S", "PLANT_DT", "EmulatedFishPlant", "FishLinkTiming", "TankCamera"]

FIRMWARE_TICK_S = 0.001
"""Period of the emulated STM32's main loop [s]."""
PLANT_DT = 0.02
"""The fish's step behind the device and the camera's frame period [s] (50 Hz) [choice]."""
CONTROL_DT = 0.1
"""The control period [s]: softsim's fish plant's, the bridge's 10 Hz gait stream (bridges.md 2)."""


@dataclass(frozen=True, kw_only=True)
class TankCamera:
    """The overhead camera over the tank and its tracker (one marker on the head centre).

    Raises:
        ConfigError: naming the field.
    """

    noise_std: float = 0.0
    """Tracker noise per axis [m]."""
    latency: float = 0.0
    """Image to datagram [s]: the pose sent with a frame is the fish's this long before it; whole frames of
    :data:`PLANT_DT`."""

    def __post_init__(self):
        check_number("noise_std", self.noise_std, "m", 0.0, 0.1)
        check_frame_latency(self.latency, PLANT_DT, 0.25)

    @property
    def latency_frames(self) -> int:
        """The latency in camera frames."""
        return round(self.latency / PLANT_DT)


@dataclass(frozen=True, kw_only=True)
class FishLinkTiming:
    """What the links between the host and one emulated fish impose.

    Raises:
        ConfigError: naming the field.
    """

    radio_latency_s: float = 0.05
    """One-way latency of the APC220 radio [s] (bridges.md 2: about 50-80 ms)."""
    pose_latency_s: float = 0.0
    """One-way latency of the tracker's datagram link [s] (on top of the camera's own) [choice]."""
    pose_loss_rate: float = 0.0
    """Share of the tracker's datagrams lost (the host keeps the newest pose it has)."""

    def __post_init__(self):
        check_number("radio_latency_s", self.radio_latency_s, "s", 0.0, 0.5)
        check_number("pose_latency_s", self.pose_latency_s, "s", 0.0, 0.1)
        check_number("pose_loss_rate", self.pose_loss_rate, "", 0.0, 1.0)


class _Filmed(FilmedPlant):
    """The fish behind the device, filmed after each of its steps: the camera sends the head centre's pose
    (its noise and latency applied) on ``transport``, stamped with the frame's time. Every other attribute
    is the plant's."""

    def _pose(self, seen: np.ndarray) -> tuple[tuple, tuple]:
        x, y = seen[:2] + self._camera.noise_std * self._rng.normal(0.0, 1.0, 2)
        return (x, y, 0.0), (0.0, 0.0, 0.0, 1.0)


@dataclass
class _Rig:
    """One world: its clock, the two links, the emulated STM32 with its fish, the camera's reader, the
    host's bridge, and the host's estimates carried from period to period."""

    clock: SimClock
    link: LinkDouble
    pose_link: LinkDouble
    device: FishEmulator
    pose: PoseSource
    bridge: FishBridge
    t0: float = 0.0
    frame_time: float = 0.0
    heading: float = 0.0
    yaw: float = 0.0
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None


class EmulatedFishPlant(PacedEmulatedPlant):
    """A batch of fish, each behind its emulated STM32 and driven through the real bridge code, radio
    protocol and tracker stream (module docstring).

    Args:
        config: softsim's fish (:class:`softsim.fish.FishConfig`; its default if None) behind the devices.
        world_count: fish, one rig each.
        seed: seed of the worlds' faults, camera noise, IMU noise and boot ids (world w:
            ``SeedSequence(seed, spawn_key=(w,))``).
        control_dt: control period [s]: whole plant steps of :data:`PLANT_DT`, at least the bridge's gait
            period (0.1 s at 10 Hz).
        parameters: per-world parameters of softsim's fish (``softsim.fish.config.PER_WORLD_PARAMETERS``):
            one value, or one per world, per entry.
        camera: the overhead tracker (:class:`TankCamera`; exact by default).
        timing: the links' latencies and the tracker's lost frames.
        realtime: pace each period to the wall clock.
        host_config: the bridge's settings (:class:`bridges.fish.FishConfig`).
        device_config: the emulated STM32's (:class:`bridges.emulators.fish.FishDeviceConfig`).
        twin: the lab twin behind the devices (:class:`bridges.twins.fish.FishTwin`) instead of softsim's
            fish; it sets the fish, the camera and the lost frames, so ``config``, ``parameters``,
            ``camera`` and a ``timing`` with lost frames are refused with it.
        first_world: these fish are worlds ``first_world``... of a larger batch and take the seeds they have
            there.

    Raises:
        ValueError, ConfigError: on a bad argument (one line, naming it).
    """

    obs_spec = OBS_SPEC
    act_spec = ACT_SPEC
    _firmware_tick_s = FIRMWARE_TICK_S

    def __init__(
        self,
        config=None,
        *,
        world_count: int = 1,
        seed: int = 0,
        control_dt: float = CONTROL_DT,
        parameters: dict | None = None,
        camera: TankCamera | None = None,
        timing: FishLinkTiming | None = None,
        realtime: bool = False,
        host_config: FishConfig | None = None,
        device_config: FishDeviceConfig | None = None,
        twin=None,
        first_world: int = 0,
    ):
        super().__init__(world_count=world_count, seed=seed, realtime=realtime, first_world=first_world)
        self.host_config = host_config if host_config is not None else FishConfig()
        periods = control_dt / PLANT_DT if isinstance(control_dt, int | float) else math.nan
        gait_period = 1.0 / self.host_config.gait_rate_hz
        if not (abs(periods - round(periods)) < 1e-9 and control_dt >= gait_period - 1e-9):
            raise ValueError(
                f"control_dt = {control_dt!r} s must be whole plant steps of {PLANT_DT} s and at least the "
                f"bridge's gait period {gait_period:g} s"
            )
        self.twin = twin
        if twin is not None:
            check_twin_arguments(timing, config=config, parameters=parameters, camera=camera)
            camera = twin.camera()
            timing = FishLinkTiming(
                radio_latency_s=(timing or FishLinkTiming()).radio_latency_s,
                pose_latency_s=(timing or FishLinkTiming()).pose_latency_s,
                pose_loss_rate=twin.pose_loss_rate,
            )
        from softsim.fish.config import PER_WORLD_PARAMETERS
        from softsim.fish.config import FishConfig as SoftsimFish

        self.config = None if twin is not None else config if config is not None else SoftsimFish()
        """softsim's fish behind the devices (None with a twin)."""
        self._parameters = per_world_parameters(parameters, PER_WORLD_PARAMETERS, world_count, "softsim's fish")
        self.control_dt = float(control_dt)
        self.camera = camera if camera is not None else TankCamera()
        self.timing = timing if timing is not None else FishLinkTiming()
        self.device_config = device_config

    @property
    def devices(self) -> list[FishEmulator]:
        """The worlds' emulated STM32s (their command and event logs), after :meth:`reset`."""
        return [r.device for r in self._rigs]

    @property
    def bridges(self) -> list[FishBridge]:
        """The worlds' host bridges (their link statistics), after :meth:`reset`."""
        return [r.bridge for r in self._rigs]

    @property
    def fish(self) -> list:
        """The fish behind the devices (softsim's one-world plants or :class:`FishTwinPlant`)."""
        return [r.device.plant.plant for r in self._rigs]

    def truth(self) -> np.ndarray:
        """The fish's own observations (world_count, 9) at their last step (the truth behind the devices)."""
        return np.concatenate([r.device.last_observation for r in self._rigs])

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Connect every world afresh (handshake, ARM), start each fish at rest, straight, and return the first
        observation (world_count, 9).

        Raises:
            LinkLost, ConfigError: from a world's bridge; LinkLost if the tracker's first frame was lost.
        """
        return self._reconnect(seed)

    def step(self, u) -> np.ndarray:
        """Send the gait ``u`` (world_count, 3) (amplitude [rad], frequency [Hz], bias [rad]) through each
        world's bridge, run one control period, and return the observation (world_count, 9).

        Raises:
            ValueError: ``u`` has the wrong shape or a non-finite value.
            LimitViolation: a gait over the bridge's limits (named; nothing is clamped).
            LinkLost: from a world's bridge, or no fresh pose from the tracker.
        """
        return self._run_period(self._commands(u, 3, " (amplitude, frequency, bias)"))

    def link_statistics(self) -> dict:
        """Over every world: frames sent by the host, frames the devices refused, the mean and largest round
        trip [s], the devices' watchdog trips and the tracker's poses lost (after :meth:`close`: those of
        the last connection)."""
        return self._link_statistics(
            {"device_rejected": lambda r: r.device.decoder.rejected_count},
            then={
                "watchdog_trips": lambda r: int(r.device.watchdog_tripped),
                "poses_lost": lambda r: r.pose_link.device_to_host.lost,
            },
        )

    def close(self) -> None:
        """Disconnect every world (the bridges shut down; the devices put the tail neutral)."""
        self._disconnect()

    # ---- internals -------------------------------------------------------------------------------------
    def _fish(self, w: int, seed: int):
        if self.twin is not None:
            from bridges.twins.fish import FishTwinPlant

            return FishTwinPlant(self.twin, seed=seed, control_dt=PLANT_DT)
        from bridges.emulators.fish import make_fish_plant  # Warp: imported when a fish is made

        parameters = world_parameters(self._parameters, w)
        return make_fish_plant(seed=seed, control_dt=PLANT_DT, config=self.config, **parameters)

    def _connect(self, w: int) -> _Rig:
        clock = SimClock()
        seed = self._world_seed(w)
        radio = LinkFaults(
            latency_s=self.timing.radio_latency_s, bytes_per_s=self.host_config.baudrate / 10, half_duplex=True
        )
        link = LinkDouble(clock, seed=seed, faults=radio, datagram=False)
        pose_link = self._tracker_link(clock, seed)
        filmed = _Filmed(self._fish(w, seed), self.camera, pose_link.device, clock, np.random.default_rng([seed, 2]))
        device = FishEmulator(link.device, config=self.device_config, clock=clock, plant=filmed, seed=seed)
        pose = PoseSource(pose_link.host, clock=clock)
        bridge = FishBridge(link.host, config=self.host_config, clock=clock, name=f"emulated fish {w}")
        self._start(clock, device, bridge)  # the fish waits, straight, while the host connects
        return _Rig(clock, link, pose_link, device, pose, bridge, clock.now)

    def _send(self, rig: _Rig, gait: np.ndarray) -> None:
        rig.bridge.set_gait(*(float(v) for v in gait))

    def _observe(self, rig: _Rig) -> np.ndarray:
        """The host's observation: position from the tracker, heading and yaw rate from the telemetry, speed
        and acceleration from the tracker's positions (module docstring)."""
        state = rig.bridge.read()
        rig.pose.poll()
        sample = rig.pose.fresh()
        if sample is None:
            raise LinkLost(f"{rig.bridge.name}: no fresh pose from the tracker for {rig.pose.max_age_s} s")
        if state["imu/yaw"] is None:
            raise LinkLost(f"{rig.bridge.name}: no telemetry from the fish yet")
        yaw, rate = float(state["imu/yaw"]), float(state["imu/yaw_rate"])
        frame_time = trial_time(sample.time_s, rig.t0)
        position = np.array(sample.position[:2], dtype=np.float64)
        first = rig.position is None
        rig.heading = yaw if first else rig.heading + wrap_angle(yaw - rig.yaw)
        rig.yaw = yaw
        velocity, acceleration = np.zeros(2), np.zeros(2)  # at rest at reset
        elapsed = 0.0 if first else frame_time - rig.frame_time
        if not first:
            velocity = rig.velocity
            if elapsed > 0:  # a new frame (a dropped one leaves the last estimates)
                velocity = (position - rig.position) / elapsed
                acceleration = (velocity - rig.velocity) / elapsed
        if first or elapsed > 0:
            rig.position, rig.velocity, rig.frame_time = position, velocity, frame_time
        c, s = math.cos(rig.heading), math.sin(rig.heading)
        forward = c * velocity[0] + s * velocity[1]
        ax, ay = (
            min(ACCEL_RANGE, max(-ACCEL_RANGE, a))
            for a in (c * acceleration[0] + s * acceleration[1], -s * acceleration[0] + c * acceleration[1])
        )
        return np.array([*position, rig.heading, forward, rate, yaw, rate, ax, ay], dtype=np.float64)
