"""The link double and its simulated clock (bridges/linkdouble.py): deterministic for a seed, faults at
the configured rates and accounted for, latency and line rate on the clock, unplug windows, reboots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridges.errors import ConfigError, LinkLost
from bridges.linkdouble import LinkDouble, LinkFaults, SimClock


def _traffic(seed: int, faults: LinkFaults, count: int = 2000, size: int = 40):
    clock = SimClock()
    link = LinkDouble(clock, seed=seed, faults=faults)
    rng = np.random.default_rng(0)
    sent = [rng.bytes(size) for _ in range(count)]
    got = []
    for data in sent:
        link.host.send(data)
        clock.advance(0.001)
        while received := link.device.receive(0.0):
            got.append((clock.now, received))
    clock.advance(10.0)
    while received := link.device.receive(0.0):
        got.append((clock.now, received))
    return link, sent, got


def test_deterministic_for_a_seed():
    faults = LinkFaults(loss_rate=0.1, bit_error_rate=1e-3, latency_s=0.01)
    _, _, a = _traffic(5, faults)
    _, _, b = _traffic(5, faults)
    _, _, c = _traffic(6, faults)
    assert a == b and a != c


def test_loss_and_bit_errors_at_their_rates_and_accounted_for():
    """Loss and flipped bits within five standard deviations of the configured rates; every datagram
    is delivered, lost or unplugged; the flipped bits are exactly the Hamming distance to what was sent."""
    count, size = 4000, 40
    link, sent, got = _traffic(1, LinkFaults(loss_rate=0.1, bit_error_rate=1e-3), count, size)
    s = link.host_to_device
    assert s.sent == count and s.delivered + s.lost + s.unplugged == count and s.unplugged == 0
    assert abs(s.lost - 0.1 * count) < 5 * math.sqrt(count * 0.1 * 0.9)
    bits = 8 * size * (count - s.lost)
    assert abs(s.bits_flipped - 1e-3 * bits) < 5 * math.sqrt(bits * 1e-3)
    assert s.delivered_corrupted == s.corrupted  # nothing in flight at the end
    # match each received datagram with the sent one it came from (order is kept)
    it = iter(sent)
    distance = 0
    for _, data in got:
        for original in it:
            d = sum(bin(x ^ y).count("1") for x, y in zip(data, original, strict=True))
            if d <= 10:  # 40-byte random datagrams differ in about 160 bits
                distance += d
                break
    assert distance == s.bits_flipped
    assert link.device_to_host.sent == 0


def test_latency_and_line_rate_on_the_simulated_clock():
    """960 B/s (9600 baud 8N1): ten 96-byte writes take 1 s on the wire; each arrives 0.1 s per 96 bytes
    after the previous, plus 50 ms latency. A blocking receive waits on the simulated clock."""
    clock = SimClock()
    link = LinkDouble(clock, seed=0, faults=LinkFaults(latency_s=0.05, bytes_per_s=960.0))
    for _ in range(10):
        link.host.send(bytes(96))
    arrivals = []
    for _ in range(10):
        assert link.device.receive(5.0) == bytes(96)
        arrivals.append(clock.now)
    assert arrivals == pytest.approx([0.1 * (k + 1) + 0.05 for k in range(10)])
    assert link.device.receive(0.25) == b"" and clock.now == pytest.approx(1.3)


def test_unplug_window_and_in_flight_datagrams():
    clock = SimClock()
    link = LinkDouble(clock, seed=0, faults=LinkFaults(latency_s=0.1, unplug_at_s=1.0, replug_at_s=2.0))
    clock.advance_to(0.95)
    link.host.send(b"in flight at the unplug")  # due at 1.05 s: lost
    clock.advance_to(1.5)
    link.device.send(b"while unplugged")
    clock.advance_to(2.0)
    link.host.send(b"after the replug")
    assert link.device.receive(1.0) == b"after the replug"
    assert link.host.receive(1.0) == b""
    assert link.host_to_device.unplugged == 1 and link.device_to_host.unplugged == 1
    assert link.unplugged(1.99) and not link.unplugged(2.0)


def test_reboot_drops_what_is_in_flight_to_the_device():
    clock = SimClock()
    link = LinkDouble(clock, seed=0, faults=LinkFaults(latency_s=0.1))
    reboots = []
    link.reboot_device_at(0.5, lambda: reboots.append(clock.now))
    clock.advance_to(0.45)
    link.host.send(b"lost in the reboot")
    clock.advance_to(0.6)
    assert reboots == [0.5] and link.device.receive(0.0) == b""
    assert link.host_to_device.dropped_at_reboot == 1


def test_stream_mode_returns_every_byte_that_has_arrived():
    clock = SimClock()
    link = LinkDouble(clock, seed=0, datagram=False)
    link.host.send(b"abc")
    link.host.send(b"def")
    assert not link.device.datagram and link.device.receive(0.0) == b"abcdef"


def test_clock_runs_callbacks_in_order_without_drift():
    clock = SimClock()
    ticks, once = [], []
    clock.every(0.1, lambda: ticks.append(clock.now))
    clock.schedule(0.25, lambda: once.append(clock.now))
    clock.advance(1.0)
    assert len(ticks) == 11 and ticks[-1] == pytest.approx(1.0, abs=1e-12)
    assert once == [0.25]
    clock.every(0.5, lambda: clock.advance(1.0))
    with pytest.raises(RuntimeError, match="must not advance"):
        clock.advance(0.1)


def test_closed_end_and_bad_faults():
    link = LinkDouble(SimClock(), seed=0)
    link.host.close()
    with pytest.raises(LinkLost):
        link.host.send(b"x")
    with pytest.raises(ConfigError, match="loss_rate"):
        LinkFaults(loss_rate=1.5)
    with pytest.raises(ConfigError, match="latency_s"):
        LinkFaults(latency_s=-0.1)
