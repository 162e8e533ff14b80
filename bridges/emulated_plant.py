"""What the emulated plants share: a batch of rigs, one a world, each a plant behind its emulated device on a
simulated clock of its own and driven through the host's bridge, and the overhead camera that films the plant
behind a device.

:class:`EmulatedPlant` is the base of :class:`bridges.backpack_plant.EmulatedBackpackPlant`, and
:class:`PacedEmulatedPlant` (one command a world at each period's start, the clocks run to the period's end,
paced to the wall clock on demand) that of :class:`bridges.arm_plant.EmulatedArmPlant` and
:class:`bridges.fish_plant.EmulatedFishPlant`. Each robot's module keeps its own parts: its rig (``_Rig``: at
least ``clock``, ``pose_link``, ``device``, ``bridge``, ``t0`` and ``frame_time``), its links, device and bridge
(``_connect(w)``), its observation (``_observe(rig)``), and its public methods with their documentation.
:class:`FilmedPlant` is the filming of the fish (:mod:`bridges.fish_plant`) and of the cockroach
(:class:`bridges.arena_camera.FilmedAnimal`).
"""

from __future__ import annotations

import contextlib
import math
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Mapping

import numpy as np

from bridges.errors import BridgeError, ConfigError
from bridges.linkdouble import LinkDouble, LinkFaults
from bridges.pose import encode_pose

__all__ = [
    "EmulatedPlant",
    "FilmedPlant",
    "PacedEmulatedPlant",
    "check_frame_latency",
    "check_number",
    "check_twin_arguments",
    "per_world_parameters",
    "trial_time",
    "world_parameters",
    "world_seed",
    "wrap_angle",
]


def world_seed(seed: int, world: int) -> int:
    """The seed of world ``world`` of a batch seeded ``seed``: ``SeedSequence(seed, spawn_key=(world,))``."""
    return int(np.random.SeedSequence(seed, spawn_key=(world,)).generate_state(1)[0])


def check_number(name: str, value, unit: str, low: float, high: float) -> float:
    """``value`` as a float if it is a finite number in [low, high), else a ConfigError naming it."""
    number = not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)
    if not number or not low <= value < high:
        raise ConfigError(f"{name} = {value!r}{' ' + unit if unit else ''} must be a finite number in [{low}, {high})")
    return float(value)


def check_frame_latency(latency, frame_s: float, high: float) -> None:
    """A camera's ``latency`` [s]: a finite number in [0, high) of whole frames of ``frame_s`` [s], else a
    ConfigError naming it."""
    frames = check_number("latency", latency, "s", 0.0, high) / frame_s
    if abs(frames - round(frames)) > 1e-9:
        raise ConfigError(f"latency = {latency!r} s must be whole camera frames of {frame_s} s")


def wrap_angle(angle: float) -> float:
    """``angle`` [rad] wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def trial_time(stamp_s: float, t0: float) -> float:
    """A tracker's stamp [s] as time from the start ``t0`` [s] of the trial: the tracker's clock runs in whole
    microseconds."""
    return stamp_s - round(t0 * 1e6) / 1e6


def check_twin_arguments(timing, **given) -> None:
    """A ValueError naming what a twin sets that was given with it: each of ``given`` that is set, and a
    ``timing`` with lost tracker frames."""
    named = [name for name, value in given.items() if value]
    if timing is not None and timing.pose_loss_rate:
        named.append("timing.pose_loss_rate")
    if named:
        raise ValueError(f"twin sets {', '.join(named)}: give either the twin or those")


def per_world_parameters(parameters: dict | None, known, world_count: int, robot: str) -> dict[str, np.ndarray]:
    """``parameters`` as float64 arrays, each a scalar or a vector of 1 or ``world_count`` rows, and each among
    ``known``, the per-world parameters of ``robot``; else a ValueError naming it."""
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in (parameters or {}).items()}
    for key, value in arrays.items():
        if key not in known:
            raise ValueError(f"parameters[{key!r}] is not a per-world parameter of {robot}")
        if value.ndim > 1 or (value.ndim and value.shape[0] not in (1, world_count)):
            raise ValueError(f"parameters[{key!r}] has shape {value.shape}; give 1 or world_count = {world_count}")
    return arrays


def world_parameters(parameters: dict[str, np.ndarray], w: int) -> dict:
    """World ``w``'s values of :func:`per_world_parameters` (a one-row entry serves every world)."""
    return {k: (v if v.ndim == 0 else v[w % v.shape[0]]) for k, v in parameters.items()}


class EmulatedPlant(ABC):
    """A batch of rigs, one a world, each with a clock of its own (module docstring): the world count, the seeds,
    connecting and disconnecting every world, the commands' checks and the link statistics over the rigs.

    Args:
        world_count: rigs, one a world.
        seed: seed of the worlds (world w: :func:`world_seed` ``(seed, first_world + w)``).
        first_world: these worlds are worlds ``first_world``... of a larger batch: each gets the seed it has
            there (a run split into parts).

    Raises:
        ValueError: ``world_count`` or ``first_world`` is not an integer (>= 1, >= 0).
    """

    _firmware_tick_s: float
    """Period of the emulated firmware's main loop [s] (the robot module's ``FIRMWARE_TICK_S``)."""
    control_dt: float

    def __init__(self, *, world_count: int, seed: int, first_world: int = 0):
        if isinstance(world_count, bool) or not isinstance(world_count, int) or world_count < 1:
            raise ValueError(f"world_count = {world_count!r} must be an integer >= 1")
        if isinstance(first_world, bool) or not isinstance(first_world, int) or first_world < 0:
            raise ValueError(f"first_world = {first_world!r} must be an integer >= 0")
        self._world_count = world_count
        self._first_world = first_world
        self.seed = seed
        self.time = 0.0
        self._steps = 0
        self._rigs: list = []
        self._closed_statistics: dict = {}

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self.control_dt

    @property
    def world_count(self) -> int:
        return self._world_count

    @property
    def frame_times(self) -> np.ndarray:
        """The tracker's time [s, from the start of the trial] of the pose in each world's last observation
        (world_count,): a multiple of the period where the frame came, older where it was dropped."""
        return np.array([r.frame_time for r in self._rigs])

    # ---- for the subclasses ----------------------------------------------------------------------------
    @abstractmethod
    def _connect(self, w: int):
        """World ``w``'s rig, connected, its plant started."""

    @abstractmethod
    def _observe(self, rig) -> np.ndarray:
        """The host's observation of one world."""

    def _world_seed(self, w: int) -> int:
        return world_seed(self.seed, self._first_world + w)

    def _reconnect(self, seed: int | None) -> np.ndarray:
        """What ``reset`` does: every world connected afresh (under ``seed``, if given), the trial's time at 0;
        the first observation."""
        if seed is not None:
            self.seed = seed
        self.close()
        self._rigs = [self._connect(w) for w in range(self._world_count)]
        self._restart_counters()
        return self._observe_all()

    def _restart_counters(self) -> None:
        self.time, self._steps = 0.0, 0

    def _observe_all(self) -> np.ndarray:
        return np.stack([self._observe(r) for r in self._rigs])

    def _commands(self, u, width: int, names: str = "", *, finite: bool = True) -> np.ndarray:
        """``u`` as a (world_count, width) float64 array (``names``: its columns, for the message), after
        :meth:`reset`; with ``finite``, without a NaN or an infinity."""
        if not self._rigs:
            raise RuntimeError("step before reset")
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self._world_count, width):
            raise ValueError(f"u has shape {u.shape}; expected ({self._world_count}, {width}){names}")
        if finite and not np.isfinite(u).all():
            raise ValueError("u holds a NaN or an infinity")
        return u

    def _tracker_link(self, clock, seed: int) -> LinkDouble:
        """A world's link from the tracker to the host: a datagram link with the timing's pose latency and lost
        frames, seeded ``seed + 1`` (the world's seed is its device link's)."""
        faults = LinkFaults(latency_s=self.timing.pose_latency_s, loss_rate=self.timing.pose_loss_rate)
        return LinkDouble(clock, seed=seed + 1, faults=faults)

    def _start(self, clock, device, bridge) -> None:
        """Bring a world up: the device served every firmware tick, its plant held while the host connects
        (configure, activate), then the plant started on a firmware tick."""
        tick = self._firmware_tick_s
        device.hold_plant()
        clock.every(tick, device.service)
        bridge.configure()
        bridge.activate()
        clock.advance_to(math.ceil(clock.now / tick - 1e-9) * tick)  # on a firmware tick
        device.start_plant()

    def _link_statistics(self, counts: Mapping[str, Callable], then: Mapping[str, Callable] | None = None) -> dict:
        """Over every world (after :meth:`close`: those of the last connection): ``worlds``, the frames the
        hosts sent (``frames_sent``), each of ``counts`` (a rig's count) summed over the worlds, the mean and
        largest round trip (``rtt_mean_s``, ``rtt_max_s`` [s]), then each of ``then`` summed likewise."""
        if not self._rigs:
            return dict(self._closed_statistics)
        rigs = self._rigs
        stats = [r.bridge.stats.as_dict(r.clock.now) for r in rigs]
        return {
            "worlds": len(rigs),
            "frames_sent": sum(int(s["frames_sent"]) for s in stats),
            **{name: sum(count(r) for r in rigs) for name, count in counts.items()},
            "rtt_mean_s": float(np.mean([r.bridge.stats.rtt_mean_s for r in rigs])),
            "rtt_max_s": max((float(s["rtt_max_s"]) for s in stats), default=math.nan),
            **{name: sum(count(r) for r in rigs) for name, count in (then or {}).items()},
        }

    def _disconnect(self) -> None:
        """What ``close`` does: the link statistics kept, every bridge shut down and every device closed."""
        if self._rigs:
            self._closed_statistics = self.link_statistics()
        for rig in self._rigs:
            with contextlib.suppress(BridgeError):  # a bridge that fails to disarm is FINALIZED anyway
                rig.bridge.shutdown()
            rig.device.close()
        self._rigs = []


class PacedEmulatedPlant(EmulatedPlant):
    """An :class:`EmulatedPlant` whose step sends one command a world (:meth:`_send`) at the period's start and
    runs each world's clock past the firmware tick at the period's end; ``realtime`` paces each period to the
    wall clock and counts the periods that overran.

    Args:
        world_count, seed, first_world: as for :class:`EmulatedPlant`.
        realtime: pace each period to the wall clock.
    """

    def __init__(self, *, world_count: int, seed: int, realtime: bool, first_world: int = 0):
        super().__init__(world_count=world_count, seed=seed, first_world=first_world)
        self.realtime = bool(realtime)
        self.overruns = 0
        """Periods that took longer than ``control_dt`` of wall time (``realtime`` only)."""
        self._wall_t0 = 0.0

    @abstractmethod
    def _send(self, rig, command: np.ndarray) -> None:
        """Send one world's row of ``u`` through its bridge."""

    def _reconnect(self, seed: int | None) -> np.ndarray:
        obs = super()._reconnect(seed)
        self._wall_t0 = time.perf_counter()
        return obs

    def _restart_counters(self) -> None:
        super()._restart_counters()
        self.overruns = 0

    def _run_period(self, u: np.ndarray) -> np.ndarray:
        """What ``step`` does with checked commands ``u``: one control period of every world; the observation."""
        self._steps += 1
        for rig, command in zip(self._rigs, u, strict=True):
            self._send(rig, command)
            # past the firmware tick at the period's end, where the plant behind the device steps
            rig.clock.advance_to(rig.t0 + self._steps * self.control_dt + self._firmware_tick_s / 2)
        obs = self._observe_all()
        self.time = self._steps * self.control_dt
        if self.realtime:
            late = time.perf_counter() - (self._wall_t0 + self.time)
            if late > 0:
                self.overruns += 1
            else:
                time.sleep(-late)
        return obs


class FilmedPlant(ABC):
    """A plant behind a device, filmed after each of its steps: the camera sends the pose of what it saw (its
    noise and latency applied, :meth:`_pose`) on ``transport``, stamped with the frame's time. Every other
    attribute is the plant's.

    Args:
        plant: the one-world plant (``reset() -> obs``, ``step(u) -> obs``, ``dt``: the frame period).
        camera: the camera's settings (``latency_frames`` and what :meth:`_pose` reads).
        transport: the device end of the tracker's link.
        clock: the rig's clock [s].
        rng: the camera's noise.
    """

    def __init__(self, plant, camera, transport, clock, rng: np.random.Generator):
        self._plant, self._camera, self._transport, self._clock, self._rng = plant, camera, transport, clock, rng
        self._seq = self._frame = 0
        self._t0 = 0.0
        self._history: deque = deque(maxlen=camera.latency_frames + 1)

    def __getattr__(self, name):
        if name.startswith("_"):  # not set yet (a copy being built): not the plant's
            raise AttributeError(name)
        return getattr(self._plant, name)

    @property
    def plant(self):
        """The plant being filmed (the fish, the animal)."""
        return self._plant

    def reset(self):
        obs = self._plant.reset()
        self._t0, self._frame = self._clock(), 0
        self._history.clear()
        self._history.extend([obs[0].copy()] * self._history.maxlen)  # at rest before the trial
        self._film(obs)
        return obs

    def step(self, u):
        obs = self._plant.step(u)
        self._frame += 1
        self._film(obs)
        return obs

    @abstractmethod
    def _pose(self, seen: np.ndarray) -> tuple[tuple, tuple]:
        """The position (x, y, z) [m] and orientation (x, y, z, w) the camera sends for ``seen``, the plant's
        observation the latency before (its noise drawn from ``self._rng``)."""

    def _film(self, obs) -> None:
        self._history.append(obs[0].copy())
        position, orientation = self._pose(self._history[0])
        stamp = self._t0 + self._frame * self._plant.dt
        self._transport.send(encode_pose(self._seq, stamp, position, orientation))
        self._seq += 1
