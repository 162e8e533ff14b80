"""The cockroach as a plant behind its backpack: each world an animal behind the emulated stimulator backpack,
stimulated through the authenticated host bridge over UDP as the link double models it, and filmed by an
overhead camera, on a simulated clock.

:class:`EmulatedBackpackPlant` has the ``reset(*, seed) -> obs`` / ``step(u) -> obs``, period (0.5 s) and specs
of :class:`softsim.cockroach.CockroachPlant` (obs x, y, unwrapped heading; action stimulus code, current), so
its observations are what the cockroach's dataset store and models expect; but every train goes the lab's way:
a :class:`~bridges.stim_limits.StimTrain` through :class:`bridges.backpack.BackpackBridge` (HMAC-signed under
the device's boot nonce; every limit checked, never clamped), over Wi-Fi (UDP, ``wifi_latency_s`` each way),
into the emulated firmware (:class:`bridges.emulators.backpack.BackpackEmulator`: its own limit checks, its
watchdog, the chip's registers), with the animal behind it, stepped every 50 ms: softsim's
(:func:`bridges.emulators.backpack.make_cockroach_plant`) or the lab twin
(:class:`bridges.twins.cockroach_plant.CockroachTwinPlant`).

A code 1, 2, 3 becomes a train on electrode pair 0, 1, 2 (left antenna, right antenna, cerci), the current the
first phase's amplitude of symmetric biphasic pulses (:class:`TrainShape`); code 0 sends nothing. The bridge
refuses a current the chip's step cannot carry (whole uA to 255 uA), a train within its channel's rest, or over
the duty budget; :meth:`EmulatedBackpackPlant.admissible_actions` makes an excitation what the limits accept,
as a lab's protocol script does before a session.

What the host observes, and how: ``x``, ``y`` and the heading come from the overhead camera's tracker stream,
one pose datagram per 50 ms frame over a datagram link (:class:`bridges.pose.PoseSource`; float32 on the wire;
the heading as the yaw of its quaternion; noise and latency from :class:`ArenaCamera`, lost datagrams from
:class:`BackpackLinkTiming`). The tracker's yaw is in (-pi, pi]; the host unwraps it frame by frame (20 Hz: a
turn would need 3600 deg/s to alias). softsim's observation is the tracked pose only, so nothing else is derived.

Timing of one period: the host writes the train at the period's start; it reaches the device
``wifi_latency_s`` later and the animal at the next plant step (50 ms). The host reads the bridge and the
tracker after every camera frame (``pose_latency_s`` after it), so its 0.1 s heartbeats keep the device's
0.15 s watchdog fed; the observation is the pose of the period's last frame. Worlds are separate rigs, each
with its own clock, links and device, as in :mod:`bridges.fish_plant`.
"""

from __future__ import annotations

import dataclasses
import math
import random
import secrets
from dataclasses import dataclass

import numpy as np

from bridges.arena_camera import FRAME_S, ArenaCamera, FilmedAnimal
from bridges.backpack import BackpackBridge, BackpackConfig, StimTrain
from bridges.emulated_plant import (
    EmulatedPlant,
    check_number,
    check_twin_arguments,
    per_world_parameters,
    trial_time,
    world_parameters,
    wrap_angle,
)
from bridges.emulators.backpack import BackpackDeviceConfig, BackpackEmulator
from bridges.errors import ConfigError, LinkLost
from bridges.linkdouble import LinkDouble, LinkFaults, SimClock
from bridges.pose import PoseSource
from bridges.stim_limits import HARD_TRAIN_LENGTH_CEILING_S, RHS2116_MAX_CODE, Polarity
from softsim.cockroach.observe import ACT_SPEC, OBS_SPEC

__all__ = ["CONTROL_DT", "PLANT_DT", "BackpackLinkTiming", "EmulatedBackpackPlant", "TrainShape"]

FIRMWARE_TICK_S = 0.001
"""Period of the emulated backpack's main loop [s]."""
PLANT_DT = FRAME_S
"""The animal's step behind the device [s]: one camera frame (:data:`bridges.arena_camera.FRAME_S`)."""
CONTROL_DT = 0.5
"""The control period [s]: softsim's cockroach plant's (one 0.5 s train per period at most)."""
POSE_MAX_AGE_S = 0.25
"""The host's observation needs a pose this fresh [s]: five 50 ms frames [choice]."""
GUARD_MS = 5
"""How much stricter than the rest and duty limits :meth:`EmulatedBackpackPlant.admissible_actions` is [ms]:
host and device time a train from its send and its arrival, whole microseconds apart [choice]."""


@dataclass(frozen=True, kw_only=True)
class BackpackLinkTiming:
    """What the links between the host and one emulated backpack impose.

    Raises:
        ConfigError: naming the field.
    """

    wifi_latency_s: float = 0.005
    """One-way latency of the backpack's Wi-Fi (UDP) [s] [choice: a local access point]."""
    wifi_loss_rate: float = 0.0
    """Share of the Wi-Fi's datagrams lost (a lost train is not resent, bridges.backpack)."""
    pose_latency_s: float = 0.0
    """One-way latency of the tracker's datagram link [s] (on top of the camera's own), under a frame."""
    pose_loss_rate: float = 0.0
    """Share of the tracker's datagrams lost (the host keeps the newest pose it has)."""

    def __post_init__(self):
        check_number("wifi_latency_s", self.wifi_latency_s, "s", 0.0, 0.1)
        check_number("wifi_loss_rate", self.wifi_loss_rate, "", 0.0, 1.0)
        check_number("pose_latency_s", self.pose_latency_s, "s", 0.0, PLANT_DT - FIRMWARE_TICK_S)
        check_number("pose_loss_rate", self.pose_loss_rate, "", 0.0, 1.0)


@dataclass(frozen=True, kw_only=True)
class TrainShape:
    """The pulses of every train the plant sends (the current comes from the action).

    Raises:
        ConfigError: naming the field.
    """

    phase_width_us: int = 200
    """Each phase [us] [choice: 160 uA x 200 us = 32 nC, the default phase-charge cap, bridges.md 4.2]."""
    frequency_hz: float = 50.0
    """Pulse rate [Hz] [E15: 50 Hz]."""
    train_length_s: float = 0.49
    """Train length [s]: the 25 pulses of E15's 0.5 s train at 50 Hz (the last starts at 0.48 s), ending
    10 ms before the next period so that trains in consecutive periods never meet at a float tie of the
    one-train-at-a-time limit [choice]."""
    polarity: Polarity = Polarity.CATHODIC_FIRST
    """Which phase comes first (Intan's default)."""

    def __post_init__(self):
        check_number("phase_width_us", self.phase_width_us, "us", 1.0, 5001.0)
        check_number("frequency_hz", self.frequency_hz, "Hz", 0.1, 1000.0)
        check_number("train_length_s", self.train_length_s, "s", 0.001, HARD_TRAIN_LENGTH_CEILING_S + 1e-9)


@dataclass
class _Rig:
    """One world: its clock, the two links, the emulated backpack with its animal, the camera's reader, the
    host's bridge, and the host's track carried from frame to frame."""

    clock: SimClock
    link: LinkDouble
    pose_link: LinkDouble
    device: BackpackEmulator
    pose: PoseSource
    bridge: BackpackBridge
    t0: float = 0.0
    frame_time: float = math.nan
    heading: float = 0.0
    yaw: float = 0.0
    position: tuple[float, float] = (math.nan, math.nan)


class EmulatedBackpackPlant(EmulatedPlant):
    """A batch of cockroaches, each behind its emulated backpack and stimulated through the real bridge code,
    wire protocol and authentication, and tracked by the camera's stream (module docstring).

    Args:
        config: softsim's cockroach (:class:`softsim.cockroach.CockroachConfig`; its default if None).
        world_count: animals, one rig each.
        seed: seed of the animals, the links' faults, the camera's noise, the challenges and boot nonces (world
            w: ``SeedSequence(seed, spawn_key=(w,))``).
        control_dt: control period [s]: whole plant steps of :data:`PLANT_DT`.
        parameters: per-world parameters of softsim's cockroach (``softsim.cockroach.PER_WORLD_PARAMETERS``):
            one value, or one per world, per entry.
        camera: the overhead tracker (:class:`ArenaCamera`; exact by default).
        timing: the links' latencies and losses (:class:`BackpackLinkTiming`).
        host_config: the bridge's limits and link (:class:`bridges.backpack.BackpackConfig`).
        device_config: the emulated backpack's (:class:`bridges.emulators.backpack.BackpackDeviceConfig`).
        train: the pulses of every train (:class:`TrainShape`).
        key: the HMAC key provisioned into every emulated device and given to its host bridge, as the tests'
            ``TEST_KEY`` is (bytes; a real backpack's comes from ``load_backpack_key``); None draws one
            for this plant from ``secrets``.
        twin: the lab twin behind the devices (:class:`bridges.twins.cockroach.CockroachTwin`) instead of
            softsim's cockroach; it sets the animal, the camera and the lost frames, so ``config``,
            ``parameters``, ``camera`` and a ``timing`` with lost frames are refused with it.
        first_world: these animals are worlds ``first_world``... of a larger batch and take the seeds they have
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
        camera: ArenaCamera | None = None,
        timing: BackpackLinkTiming | None = None,
        host_config: BackpackConfig | None = None,
        device_config: BackpackDeviceConfig | None = None,
        train: TrainShape | None = None,
        key: bytes | None = None,
        twin=None,
        first_world: int = 0,
    ):
        super().__init__(world_count=world_count, seed=seed, first_world=first_world)
        periods = control_dt / PLANT_DT if isinstance(control_dt, int | float) else math.nan
        if not (abs(periods - round(periods)) < 1e-9 and round(periods) >= 1):
            raise ValueError(f"control_dt = {control_dt!r} s must be whole plant steps of {PLANT_DT} s")
        self.train = train if train is not None else TrainShape()
        if self.train.train_length_s * 1000 > control_dt * 1000 - GUARD_MS + 1e-6:
            raise ValueError(
                f"train.train_length_s = {self.train.train_length_s} s must end {GUARD_MS} ms before the period"
            )
        if key is not None and (not isinstance(key, bytes | bytearray) or not key):
            raise ConfigError("key must be non-empty bytes (the device's HMAC key)")
        self._key = bytes(key) if key is not None else secrets.token_bytes(32)
        self.twin = twin
        if twin is not None:
            check_twin_arguments(timing, config=config, parameters=parameters, camera=camera)
            camera = twin.camera()
            timing = dataclasses.replace(timing or BackpackLinkTiming(), pose_loss_rate=twin.pose_loss_rate)
        from softsim.cockroach.config import PER_WORLD_PARAMETERS, CockroachConfig

        self.config = None if twin is not None else config if config is not None else CockroachConfig()
        """softsim's cockroach behind the devices (None with a twin)."""
        self._parameters = per_world_parameters(parameters, PER_WORLD_PARAMETERS, world_count, "softsim's cockroach")
        self.control_dt = float(control_dt)
        self._frames = round(periods)
        self.camera = camera if camera is not None else ArenaCamera()
        self.timing = timing if timing is not None else BackpackLinkTiming()
        self.host_config = host_config if host_config is not None else BackpackConfig()
        self.device_config = device_config if device_config is not None else BackpackDeviceConfig()

    @property
    def devices(self) -> list[BackpackEmulator]:
        """The worlds' emulated backpacks (their command logs and delivered trains), after :meth:`reset`."""
        return [r.device for r in self._rigs]

    @property
    def bridges(self) -> list[BackpackBridge]:
        """The worlds' host bridges (their link statistics), after :meth:`reset`."""
        return [r.bridge for r in self._rigs]

    @property
    def animals(self) -> list:
        """The animals behind the devices (softsim's one-world plants or :class:`CockroachTwinPlant`)."""
        return [r.device.plant.plant for r in self._rigs]

    @property
    def frame_times(self) -> np.ndarray:
        """The tracker's time [s, from the start of the trial] of the pose in each world's last observation
        (world_count,): a multiple of the period where the frame came, older where it was lost."""
        return super().frame_times

    def truth(self) -> np.ndarray:
        """The animals' own observations (world_count, 3) now (the truth behind the devices)."""
        return np.concatenate([r.device.plant.observe() for r in self._rigs])

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Connect every world afresh (handshake, boot nonce), start each animal at rest and return the first
        observation (world_count, 3).

        Raises:
            LinkLost, ConfigError: from a world's bridge; LinkLost if the tracker's first frame was lost.
        """
        return self._reconnect(seed)

    def step(self, u) -> np.ndarray:
        """Send each world's train of ``u`` (world_count, 2) (stimulus code, current [uA]; code 0 sends none)
        through its bridge, run one control period, and return the observation (world_count, 3).

        Raises:
            ValueError: ``u`` has the wrong shape or a component outside ACT_SPEC (named).
            LimitViolation: a train over the bridge's limits (named; nothing is clamped or skipped).
            LinkLost: from a world's bridge, or no fresh pose from the tracker.
        """
        u = self._commands(u, 2, " (stimulus, amplitude)", finite=False)
        ACT_SPEC.check(u, "u")  # finite and in range, or the component named
        codes = [math.floor(c + 0.5) for c in u[:, 0]]
        trains = [self._stim_train(c, float(a)) if c else None for c, a in zip(codes, u[:, 1], strict=True)]
        for rig, train in zip(self._rigs, trains, strict=True):  # every world's train checked before any runs
            if train is not None:
                rig.bridge.check(train)
        first = self._steps * self._frames
        self._steps += 1
        for rig, train in zip(self._rigs, trains, strict=True):
            if train is not None:
                rig.bridge.stimulate(train)
            for frame in range(first + 1, first + self._frames + 1):
                rig.clock.advance_to(rig.t0 + frame * PLANT_DT + self.timing.pose_latency_s + FIRMWARE_TICK_S / 2)
                rig.bridge.read()
                self._track(rig)
        self.time = self._steps * self.control_dt
        return self._observe_all()

    def pick_up(self) -> np.ndarray:
        """Set every animal down at its start pose again, as a lab does between trials, the backpack still
        connected; then run one control period without a train, so that the tracker has each animal at the
        start; return that period's observation (world_count, 3).

        Each animal's mechanics restart; its behaviour carries on, its habituation included (softsim's
        ``CockroachPlant.pick_up``, :meth:`bridges.twins.cockroach_plant.CockroachTwinPlant.pick_up`). The
        trial after it starts a period after the set-down, wherever the animal has walked by then.

        Raises:
            RuntimeError: before :meth:`reset`.
            LinkLost: as :meth:`step`.
        """
        if not self._rigs:
            raise RuntimeError("pick_up before reset")
        for rig in self._rigs:
            rig.device.plant.plant.pick_up()
        idle = np.tile([0.0, ACT_SPEC.low[1]], (self._world_count, 1))
        return self.step(idle)

    @property
    def current_step_ua(self) -> float:
        """The finest current step [uA] of the chip that carries the action's largest current (160 uA) in its
        255 codes: whole uA by default; every train's current must be a whole number of it.

        Raises:
            ValueError: no step of the limits carries it.
        """
        lim = self.host_config.limits
        steps_na = [s for s in sorted(lim.step_sizes_na) if s * RHS2116_MAX_CODE >= ACT_SPEC.high[1] * 1000]
        if not steps_na:
            raise ValueError(f"no step of {lim.step_sizes_na} nA carries {ACT_SPEC.high[1]} uA in 255 codes")
        return steps_na[0] / 1000.0

    def admissible_actions(self, act) -> tuple[np.ndarray, list[dict]]:
        """An excitation ``act`` (world_count or batch, T, 2), one row a period from the first, as the bridge
        will take it: currents rounded to the chip's finest step that carries 160 uA (whole uA by default),
        and each train the limits would refuse (one at a time, the rest on its channel, the duty budget; each
        :data:`GUARD_MS` stricter) made a period without stimulus (code 0 at the protocol's lowest current).

        Returns:
            The actions, and per row of the batch ``{"trains_kept", "trains_dropped_by_limits",
            "current_step_ua"}`` (over every row given; a recording never sends its last row's).
        """
        act = ACT_SPEC.check(act, "act").copy()
        if act.ndim != 3:
            raise ValueError(f"act must have shape (batch, T, 2), got {act.shape}")
        lim = self.host_config.limits
        step_ua = self.current_step_ua
        period_ms, length_ms = round(self.control_dt * 1000), round(self.train.train_length_s * 1000)
        rest_ms, window_ms = round(lim.rest_min_s * 1000), round(lim.duty_window_s * 1000)
        budget_ms = math.floor(lim.duty_max_fraction * lim.duty_window_s * 1000 + 1e-9)
        notes = []
        for row in act:
            spans: list[tuple[int, int, int]] = []  # (start, end, channel) [ms] of the trains kept
            kept = dropped = 0
            for k, (code_value, current) in enumerate(row):
                code = math.floor(code_value + 0.5)
                if not code:
                    continue
                channel = self._channel(code)
                start, end = k * period_ms, k * period_ms + length_ms
                last = max((e for _, e, c in spans if c == channel), default=-math.inf)
                used = sum(min(e, end) - max(s, end - window_ms) for s, e, _ in spans if e > end - window_ms)
                if (
                    (spans and spans[-1][1] + GUARD_MS > start)
                    or start - last < rest_ms + GUARD_MS
                    or used + length_ms > budget_ms - GUARD_MS
                ):
                    row[k] = (0.0, ACT_SPEC.low[1])
                    dropped += 1
                    continue
                row[k, 1] = step_ua * math.floor(current / step_ua + 0.5)  # 40-160 uA are whole steps
                spans.append((start, end, channel))
                kept += 1
            notes.append({"trains_kept": kept, "trains_dropped_by_limits": dropped, "current_step_ua": step_ua})
        return act, notes

    def link_statistics(self) -> dict:
        """Over every world: frames sent by the host, messages the devices refused, trains the devices ran and
        how many the watchdog cut, the mean and largest round trip [s] and the tracker's poses lost (after
        :meth:`close`: those of the last connection)."""
        return self._link_statistics(
            {
                "device_rejected": lambda r: sum(r.device.rejected.values()),
                "trains_delivered": lambda r: len(r.device.delivered),
                "watchdog_cuts": lambda r: sum(t.end_reason == "link_lost" for t in r.device.delivered),
            },
            then={"poses_lost": lambda r: r.pose_link.device_to_host.lost},
        )

    def close(self) -> None:
        """Disconnect every world (the bridges STOP and shut down; the devices end any train)."""
        self._disconnect()

    # ---- internals -------------------------------------------------------------------------------------
    def _channel(self, code: int) -> int:
        stimuli = self.device_config.channel_stimulus
        if code not in stimuli:
            raise ValueError(f"stimulus {code} has no electrode pair on the device (channel_stimulus {stimuli})")
        return stimuli.index(code)

    def _stim_train(self, code: int, current: float) -> StimTrain:
        return StimTrain(channel=self._channel(code), amplitude_ua=current, **dataclasses.asdict(self.train))

    def _animal(self, w: int, seed: int):
        if self.twin is not None:
            from bridges.twins.cockroach_plant import CockroachTwinPlant

            return CockroachTwinPlant(self.twin, seed=seed, control_dt=PLANT_DT)
        from bridges.emulators.backpack import make_cockroach_plant  # Warp: imported when an animal is made

        parameters = world_parameters(self._parameters, w)
        return make_cockroach_plant(seed=seed, control_dt=PLANT_DT, config=self.config, **parameters)

    def _connect(self, w: int) -> _Rig:
        clock = SimClock()
        seed = self._world_seed(w)
        wifi = LinkFaults(latency_s=self.timing.wifi_latency_s, loss_rate=self.timing.wifi_loss_rate)
        link = LinkDouble(clock, seed=seed, faults=wifi)
        pose_link = self._tracker_link(clock, seed)
        filmed = FilmedAnimal(
            self._animal(w, seed), self.camera, pose_link.device, clock, np.random.default_rng([seed, 2])
        )
        device = BackpackEmulator(
            link.device, self._key, config=self.device_config, clock=clock, plant=filmed, seed=seed
        )
        pose = PoseSource(pose_link.host, clock=clock, max_age_s=POSE_MAX_AGE_S)
        challenge = random.Random(seed).randbytes  # seeded HELLO challenges: deterministic bytes
        name = f"emulated backpack {w}"
        bridge = BackpackBridge(
            link.host, self._key, config=self.host_config, clock=clock, challenge=challenge, name=name
        )
        self._start(clock, device, bridge)  # the animal waits while the host connects
        rig = _Rig(clock, link, pose_link, device, pose, bridge, clock.now)
        clock.advance_to(rig.t0 + self.timing.pose_latency_s + FIRMWARE_TICK_S / 2)
        bridge.read()
        self._track(rig)
        return rig

    def _track(self, rig: _Rig) -> None:
        """Take the tracker's newest pose, if new: the position, and the heading unwrapped from its yaw."""
        rig.pose.poll()
        sample = rig.pose.latest
        if sample is None:
            return
        frame_time = trial_time(sample.time_s, rig.t0)
        if frame_time == rig.frame_time:
            return
        qx, qy, qz, qw = sample.orientation
        yaw = 2.0 * math.atan2(qz, qw)
        rig.heading = wrap_angle(yaw) if math.isnan(rig.frame_time) else rig.heading + wrap_angle(yaw - rig.yaw)
        rig.yaw, rig.frame_time = yaw, frame_time
        rig.position = (float(sample.position[0]), float(sample.position[1]))

    def _observe(self, rig: _Rig) -> np.ndarray:
        if rig.pose.fresh() is None:
            raise LinkLost(f"{rig.bridge.name}: no fresh pose from the tracker for {rig.pose.max_age_s} s")
        return np.array([*rig.position, rig.heading], dtype=np.float64)
