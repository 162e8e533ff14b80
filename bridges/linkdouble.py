"""A seeded link double between a host bridge and a device emulator, on a simulated clock.

research/bridges.md 3.5: ptys, ``loop://`` and socat pass bytes instantly and never lose one, so the
faults a lab meets (loss, bit errors, latency, a limited line rate, an unplugged cable, a rebooting
device) have to be injected by a double between the two ends. This one is deterministic for a seed and
runs on a :class:`SimClock`, so a test spends no real time: the emulator's service loop is a callback
scheduled on the clock, and a host that waits on :meth:`LinkEnd.receive` advances the clock, running
the device's callbacks in time order, until a datagram arrives or the timeout has passed.

Example::

    clock = SimClock()
    link = LinkDouble(clock, seed=1, faults=LinkFaults(loss_rate=0.1, bit_error_rate=1e-3))
    device = BackpackEmulator(link.device, key, clock=clock)
    clock.every(0.001, device.service)            # the firmware's 1 ms main loop
    bridge = BackpackBridge(link.host, key, clock=clock)
    bridge.configure()                            # the handshake advances the simulated clock
    ...
    clock.advance(0.05)                           # the host's loop period
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bridges.errors import ConfigError, LinkLost


class SimClock:
    """A simulated monotonic clock with scheduled callbacks; ``clock()`` returns the time [s].

    Callbacks run in time order (ties in the order they were scheduled), each with the clock set to its
    time. A callback may send and receive without waiting (``receive(0)``) but must not advance the clock.

    Args:
        start_s: initial time [s].
    """

    def __init__(self, start_s: float = 0.0):
        self._now = float(start_s)
        self._events: list = []
        self._order = itertools.count()
        self._in_callback = False

    def __call__(self) -> float:
        return self._now

    @property
    def now(self) -> float:
        """Current simulated time [s]."""
        return self._now

    def schedule(self, at_s: float, fn: Callable[[], None]) -> None:
        """Run ``fn()`` once at time ``at_s`` [s] (now, if that has passed)."""
        heapq.heappush(self._events, (max(float(at_s), self._now), next(self._order), fn, None, 0))

    def every(self, period_s: float, fn: Callable[[], None], *, first_s: float | None = None) -> None:
        """Run ``fn()`` at ``first_s`` (default: now) and every ``period_s`` [s] after, without drift."""
        if not period_s > 0:
            raise ValueError(f"period_s = {period_s!r} must be > 0")
        start = self._now if first_s is None else float(first_s)
        heapq.heappush(self._events, (start, next(self._order), fn, (start, float(period_s)), 0))

    def next_event_s(self) -> float:
        """Time of the next scheduled callback [s]; infinity if none."""
        return self._events[0][0] if self._events else math.inf

    def run_next(self, until_s: float) -> bool:
        """Run the next callback if it is due by ``until_s``; return whether one ran."""
        if not self._events or self._events[0][0] > until_s:
            return False
        at, _, fn, periodic, k = heapq.heappop(self._events)
        if periodic is not None:
            start, period = periodic
            heapq.heappush(self._events, (start + (k + 1) * period, next(self._order), fn, periodic, k + 1))
        self._now = max(self._now, at)
        if self._in_callback:
            raise RuntimeError("a SimClock callback must not advance the clock")
        self._in_callback = True
        try:
            fn()
        finally:
            self._in_callback = False
        return True

    def advance_to(self, t_s: float) -> None:
        """Run every callback due by ``t_s`` [s], then set the clock to ``t_s`` (if later)."""
        if self._in_callback:
            raise RuntimeError("a SimClock callback must not advance the clock")
        while self.run_next(t_s):
            pass
        self._now = max(self._now, float(t_s))

    def advance(self, dt_s: float) -> None:
        """:meth:`advance_to` ``now + dt_s``."""
        self.advance_to(self._now + float(dt_s))

    sleep = advance


@dataclass(frozen=True, kw_only=True)
class LinkFaults:
    """Faults the double injects, the same in both directions.

    Raises:
        ConfigError: on a rate outside [0, 1], a negative latency or a non-positive line rate.
    """

    loss_rate: float = 0.0
    """Probability that a datagram (datagram mode) or a write (stream mode) is lost [1]."""
    bit_error_rate: float = 0.0
    """Probability that each bit on the wire is flipped [1]."""
    latency_s: float = 0.0
    """Added one-way delay [s]."""
    bytes_per_s: float | None = None
    """Line rate [B/s], serialising each direction's bytes (8N1 serial: baud / 10); None: unlimited."""
    half_duplex: bool = False
    """Both directions share one medium at ``bytes_per_s``: a frame waits until the other direction's
    last frame has passed (a radio such as the APC220 transmits or receives, bridges.md 2). Frames
    queue; they do not collide."""
    unplug_at_s: float | None = None
    """Time the cable is pulled [s]: from then on nothing passes, in either direction; None: never."""
    replug_at_s: float | None = None
    """Time the cable is plugged back [s]; None: never."""

    def __post_init__(self):
        for name in ("loss_rate", "bit_error_rate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{name} = {v!r} must lie in [0, 1]")
        if not self.latency_s >= 0.0 or not math.isfinite(self.latency_s):
            raise ConfigError(f"latency_s = {self.latency_s!r} s must be a finite number >= 0")
        if self.bytes_per_s is not None and not self.bytes_per_s > 0:
            raise ConfigError(f"bytes_per_s = {self.bytes_per_s!r} B/s must be > 0")
        if not isinstance(self.half_duplex, bool):
            raise ConfigError(f"half_duplex = {self.half_duplex!r} must be True or False")


@dataclass
class DirectionStats:
    """What happened to the traffic of one direction."""

    sent: int = 0
    """Datagrams (or writes) handed to the double."""
    bytes_sent: int = 0
    """Bytes handed to the double."""
    lost: int = 0
    """Lost at random (``loss_rate``)."""
    unplugged: int = 0
    """Dropped because the cable was out when sent or when due."""
    dropped_at_reboot: int = 0
    """Dropped because the receiving device rebooted while they were in flight."""
    corrupted: int = 0
    """Sent with at least one flipped bit."""
    bits_flipped: int = 0
    """Bits flipped in total."""
    delivered: int = 0
    """Handed to the receiver."""
    delivered_corrupted: int = 0
    """Handed to the receiver with flipped bits."""


class _Direction:
    def __init__(self, link: LinkDouble, rng: np.random.Generator):
        self._link = link
        self._rng = rng
        self.queue: deque = deque()
        self.free_at_s = -math.inf
        self.stats = DirectionStats()

    def send(self, data: bytes) -> None:
        link, faults, stats = self._link, self._link.faults, self.stats
        now = link.clock.now
        stats.sent += 1
        stats.bytes_sent += len(data)
        if link.unplugged(now):
            stats.unplugged += 1
            return
        if faults.loss_rate > 0.0 and self._rng.random() < faults.loss_rate:
            stats.lost += 1
            return
        corrupted = False
        if faults.bit_error_rate > 0.0 and data:
            bits = 8 * len(data)
            flips = int(self._rng.binomial(bits, faults.bit_error_rate))
            if flips:
                buf = bytearray(data)
                for pos in self._rng.choice(bits, size=flips, replace=False):
                    buf[pos >> 3] ^= 1 << (pos & 7)
                data = bytes(buf)
                stats.corrupted += 1
                stats.bits_flipped += flips
                corrupted = True
        duration = len(data) / faults.bytes_per_s if faults.bytes_per_s else 0.0
        if faults.half_duplex:
            start = max(now, link._medium_free_at_s)
            link._medium_free_at_s = start + duration
        else:
            start = max(now, self.free_at_s)
        self.free_at_s = start + duration
        self.queue.append((start + duration + faults.latency_s, data, corrupted))

    def next_arrival_s(self) -> float:
        return self.queue[0][0] if self.queue else math.inf

    def pop_ready(self, now_s: float):
        while self.queue and self.queue[0][0] <= now_s:
            arrival, data, corrupted = self.queue.popleft()
            if self._link.unplugged(arrival):
                self.stats.unplugged += 1
                continue
            self.stats.delivered += 1
            self.stats.delivered_corrupted += corrupted
            return data
        return None


class LinkEnd:
    """One end of a :class:`LinkDouble`: a :class:`~bridges.transport.Transport` on the simulated clock."""

    def __init__(self, link: LinkDouble, outgoing: _Direction, incoming: _Direction, name: str):
        self._link = link
        self._out = outgoing
        self._in = incoming
        self.name = name
        self.datagram = link.datagram
        self.closed = False

    def send(self, data: bytes) -> None:
        if self.closed:
            raise LinkLost(f"link double {self.name} end: closed")
        self._out.send(bytes(data))

    def receive(self, timeout_s: float) -> bytes:
        """Next datagram (datagram mode) or every byte that has arrived (stream mode); waits on the
        simulated clock for at most ``timeout_s`` [s], running the clock's callbacks meanwhile."""
        if self.closed:
            raise LinkLost(f"link double {self.name} end: closed")
        clock = self._link.clock
        deadline = clock.now + max(0.0, float(timeout_s))
        while True:
            data = self._in.pop_ready(clock.now)
            if data is not None:
                if not self.datagram:
                    more = self._in.pop_ready(clock.now)
                    while more is not None:
                        data += more
                        more = self._in.pop_ready(clock.now)
                return data
            if clock.now >= deadline:
                return b""
            until = min(self._in.next_arrival_s(), deadline)
            if not clock.run_next(until):
                clock.advance_to(until)

    def close(self) -> None:
        self.closed = True

    def __repr__(self) -> str:
        return f"LinkEnd({self.name!r})"


class LinkDouble:
    """A faulty link between :attr:`host` and :attr:`device`, deterministic for ``seed``.

    Each direction has its own random stream (``numpy.random.default_rng([seed, direction])``), so the
    faults one direction draws do not depend on the other's traffic.

    Args:
        clock: the simulated clock both ends run on.
        seed: seed of the fault draws.
        faults: the faults to inject; none by default.
        datagram: True for a datagram link (UDP: each send arrives whole or not at all), False for a
            byte stream (serial: a receive returns every byte that has arrived).
    """

    def __init__(self, clock: SimClock, *, seed: int, faults: LinkFaults | None = None, datagram: bool = True):
        self.clock = clock
        self.seed = seed
        self.faults = faults if faults is not None else LinkFaults()
        self.datagram = datagram
        self._unplugged: list[tuple[float, float]] = []
        self._medium_free_at_s = -math.inf
        if self.faults.unplug_at_s is not None:
            end = math.inf if self.faults.replug_at_s is None else self.faults.replug_at_s
            self._unplugged.append((self.faults.unplug_at_s, end))
        self._to_device = _Direction(self, np.random.default_rng([seed, 0]))
        self._to_host = _Direction(self, np.random.default_rng([seed, 1]))
        self.host = LinkEnd(self, self._to_device, self._to_host, "host")
        """The host's transport."""
        self.device = LinkEnd(self, self._to_host, self._to_device, "device")
        """The device's transport."""

    @property
    def host_to_device(self) -> DirectionStats:
        """Traffic statistics from host to device."""
        return self._to_device.stats

    @property
    def device_to_host(self) -> DirectionStats:
        """Traffic statistics from device to host."""
        return self._to_host.stats

    def unplug(self, at_s: float, until_s: float | None = None) -> None:
        """Pull the cable at ``at_s`` [s], until ``until_s`` (None: for good)."""
        self._unplugged.append((float(at_s), math.inf if until_s is None else float(until_s)))

    def unplugged(self, t_s: float) -> bool:
        """Whether the cable is out at time ``t_s`` [s]."""
        return any(start <= t_s < end for start, end in self._unplugged)

    def reboot_device_at(self, at_s: float, reboot: Callable[[], None]) -> None:
        """At ``at_s`` [s], drop what is in flight to the device and call ``reboot()`` (the emulator's
        reboot: a fresh boot nonce, outputs off)."""

        def fire():
            self._to_device.stats.dropped_at_reboot += len(self._to_device.queue)
            self._to_device.queue.clear()
            reboot()

        self.clock.schedule(at_s, fire)
