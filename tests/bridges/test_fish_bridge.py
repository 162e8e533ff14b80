"""The fish's bridge (bridges/fish.py) against its emulated STM32 (bridges/emulators/fish.py) over the
APC220 as the link double models it (960 B/s, half duplex, 50 ms each way): the byte budget from the
frames' sizes and as measured, a stream over budget refused by name, pacing, gait limits refused by
name on both sides, the ~1 s watchdog (amplitude 0 within two heartbeat periods of a silent host), an
unplugged radio, 10 % loss with a 1e-3 bit error rate (no corrupted gait executes), a device reboot
(the host re-handshakes and re-arms), the IMU's JY901B frames through the STM32's parser with garbage on
its UART, the softsim fish behind the bytes, and the baud-rate pacing layer for real-time emulation."""

from __future__ import annotations

import math
import random

import pytest
from bridge_rig import BridgeRig, documented_vector

from bridges.device_end import PacedTransport
from bridges.emulators.fish import FishEmulator, make_fish_plant
from bridges.errors import ConfigError, LimitViolation, LinkLost
from bridges.fish import FishBridge, FishConfig
from bridges.fish_protocol import (
    SET_GAIT_BODY,
    TELEMETRY_BODY,
    GaitLimits,
    MsgType,
    cdeg,
    frame_bytes,
    link_budget,
)
from bridges.framing import FrameDecoder, encode_frame
from bridges.lifecycle import LifecycleState, LinkConfig
from bridges.linkdouble import LinkDouble, LinkFaults, SimClock

TICK_S = 0.001
"""The emulated STM32's main-loop period [s]."""

HEARTBEAT_S = FishConfig().link.heartbeat_period_s

RADIO = dict(bytes_per_s=960.0, half_duplex=True, latency_s=0.05)
"""The APC220 at 9600 baud 8N1, one medium for both directions, 50 ms one way (bridges.md 2)."""

GAIT = (math.radians(20.0), 1.5, math.radians(-5.0))
"""A gait inside the limits: 20 deg at 1.5 Hz, biased 5 deg to starboard."""


class Rig(BridgeRig):
    """Host bridge and emulated STM32 on one simulated clock and a stream-mode link double."""

    def __init__(self, *, seed=0, faults=None, radio=True, host_config=None, device_config=None, plant=None):
        self.clock = SimClock()
        faults = faults if faults is not None else LinkFaults(**RADIO) if radio else LinkFaults()
        self.link = LinkDouble(self.clock, seed=seed, faults=faults, datagram=False)
        self.device = FishEmulator(self.link.device, config=device_config, clock=self.clock, plant=plant, seed=seed)
        self.clock.every(TICK_S, self.device.service)
        self.bridge = FishBridge(self.link.host, config=host_config, clock=self.clock)
        self.tap_host()

    def start(self) -> FishBridge:
        return super().start()

    def sent_frames(self, since: int = 0):
        decoder = FrameDecoder()
        return [(t, f) for t, wire in self.sent[since:] for f in decoder.feed(wire)]

    def raw(self, msg_type: int, body: bytes = b"", seq: int = 0x7000) -> str:
        """Put one frame straight at the device; its verdict."""
        self.link.host.send(encode_frame(seq, msg_type, body))
        self.clock.advance(0.2)
        return next(c.result for c in reversed(self.device.commands) if c.frame_seq == seq)


def test_the_budget_of_a_10_hz_stream_is_under_half_the_link():
    """From the frames' sizes: SET_GAIT 6 + 4 header + 2 CRC + 1 COBS + 1 delimiter = 14 bytes, TELEMETRY
    18 + 8 = 26 bytes; at 10 Hz that is 400 B/s of 960 B/s, 41.7 %."""
    budget = link_budget(10.0, 9600)
    assert (budget.host_frame_bytes, budget.telemetry_frame_bytes) == (14, 26)
    assert frame_bytes(SET_GAIT_BODY.size) == SET_GAIT_BODY.size + 8 == 14
    assert frame_bytes(TELEMETRY_BODY.size) == TELEMETRY_BODY.size + 8 == 26
    assert budget.utilisation == pytest.approx(10 * (14 + 26) / 960) and budget.utilisation < 0.5
    FishConfig()  # the default configuration passes its own check


@pytest.mark.parametrize(("rate_hz", "baudrate"), [(12.0, 9600), (10.0, 4800), (30.0, 19200)])
def test_a_stream_over_budget_is_refused_by_name(rate_hz, baudrate):
    with pytest.raises(LimitViolation) as err:
        FishConfig(gait_rate_hz=rate_hz, baudrate=baudrate)
    assert err.value.limit_name == "link_budget" and err.value.limit == 0.5
    assert err.value.value == pytest.approx(rate_hz * 40 / (baudrate / 10), abs=1e-4)
    FishConfig(gait_rate_hz=11.0)  # 440 B/s: 45.8 %, allowed
    with pytest.raises(ConfigError, match="not an APC220 UART rate"):
        FishConfig(baudrate=115200)


def test_the_measured_stream_stays_within_the_budget_however_often_the_host_writes():
    """The controller writes a new gait at 100 Hz for 20 s: the bridge sends at most 10 frames a second,
    each with the newest gait, and both directions together use what the budget says, under half."""
    rig = Rig()
    bridge = rig.start()
    before, t0 = len(rig.sent), rig.clock.now
    rng = random.Random(1)
    rig.run(20.0, each=lambda now: bridge.set_gait(rng.uniform(0.0, 0.5), rng.uniform(0.5, 3.0), 0.0))
    seconds = rig.clock.now - t0
    gaits = [t for t, f in rig.sent_frames(before) if f.msg_type == MsgType.SET_GAIT]
    assert all(b - a >= 0.1 - 1e-9 for a, b in zip(gaits, gaits[1:], strict=False))
    assert 195 <= len(gaits) <= 201
    link = rig.link
    used = (sum(len(w) for _, w in rig.sent[before:]) + link.device_to_host.bytes_sent) / seconds / 960.0
    assert used == pytest.approx(bridge.config.budget.utilisation, rel=0.03) and used < 0.5
    last = SET_GAIT_BODY.unpack(next(f for _, f in reversed(rig.sent_frames(before))).payload)
    assert rig.device.gait_wire == last  # the newest gait is the one running


def test_gait_limits_are_refused_by_name_on_host_and_device():
    rig = Rig()
    bridge = rig.start()
    lim = GaitLimits()
    assert lim.wire == (3000, 500, 3000, 3000)  # softsim's ACT_SPEC: 30 deg, 0.5-3 Hz, +-30 deg
    bridge.check(math.radians(30.0), 3.0, -math.radians(30.0))  # the bounds pass
    bridge.check(0.0, 0.5, 0.0)
    for args, name in (
        ((math.radians(30.01), 1.0, 0.0), "amplitude"),
        ((-0.01, 1.0, 0.0), "amplitude"),
        ((0.2, 3.001, 0.0), "frequency"),
        ((0.2, 0.499, 0.0), "frequency"),
        ((0.2, 1.0, -math.radians(30.01)), "bias"),
        ((0.2, math.nan, 0.0), "frequency"),
    ):
        with pytest.raises(LimitViolation) as err:
            bridge.check(*args)
        assert err.value.limit_name == name
    for body, name in (
        (SET_GAIT_BODY.pack(3001, 1000, 0), "amplitude"),
        (SET_GAIT_BODY.pack(1000, 3001, 0), "frequency"),
        (SET_GAIT_BODY.pack(1000, 499, 0), "frequency"),
        (SET_GAIT_BODY.pack(1000, 1000, -3001), "bias"),
        (b"\x01\x02", "malformed"),
    ):
        assert rig.raw(MsgType.SET_GAIT, body) == name
    assert rig.device.executed == [] and rig.device.gait_wire[0] == 0
    before = len(rig.sent)
    with pytest.raises(LimitViolation, match="amplitude"):
        bridge.set_gait(math.radians(45.0), 1.0)
    assert bridge.state is LifecycleState.UNCONFIGURED
    rig.clock.advance(0.3)
    types = [f.msg_type for _, f in rig.sent_frames(before)]
    assert MsgType.SET_GAIT not in types and types.count(MsgType.DISARM) == 3 and not rig.device.armed


@pytest.mark.parametrize("latency_s", [0.0, 0.05])
def test_a_silent_host_zeroes_the_amplitude_within_two_heartbeats(latency_s):
    rig = Rig(faults=LinkFaults(bytes_per_s=960.0, half_duplex=True, latency_s=latency_s))
    bridge = rig.start()
    bridge.set_gait(*GAIT)
    rig.run(1.0)
    assert rig.device.gait_wire == (2000, 1500, -500)
    silent_from = bridge.stats.last_sent_s
    arrival = silent_from + 14 / 960.0 + latency_s  # the last frame's bytes reach the STM32
    rig.clock.advance(3.0)  # nobody calls read() or write()
    (trip,) = [e for e in rig.device.events if e.kind == "watchdog"]
    assert arrival + 1.0 < trip.time_s <= silent_from + latency_s + 2 * HEARTBEAT_S
    assert rig.device.gait_wire[0] == 0 and rig.device.gait_wire[2] == 0 and rig.device.servo_command == 0.0


def test_an_unplugged_radio_zeroes_the_gait_and_the_host_raises_link_lost():
    rig = Rig(faults=LinkFaults(**RADIO, unplug_at_s=2.0))
    bridge = rig.start()
    bridge.set_gait(*GAIT)
    with pytest.raises(LinkLost, match="no valid frame from the device"):
        rig.run(6.0, each=lambda now: bridge.set_gait(*GAIT))
    timeout = bridge.link_config.link_timeout_s
    assert 2.0 + timeout - 0.2 < rig.clock.now <= 2.0 + timeout + 0.02
    (trip,) = [e for e in rig.device.events if e.kind == "watchdog"]
    assert 2.0 < trip.time_s <= 2.0 + 2 * HEARTBEAT_S
    assert rig.device.gait_wire[0] == 0 and bridge.state is LifecycleState.UNCONFIGURED


def test_loss_and_bit_errors_execute_no_corrupted_gait():
    """60 s over the radio with 10 % loss and a 1e-3 bit error rate both ways, a new random gait every
    0.1 s: every gait the STM32 ran is one the host sent, field for field, within the limits."""
    rig = Rig(seed=3, faults=LinkFaults(**RADIO, loss_rate=0.1, bit_error_rate=1e-3))
    bridge = rig.start()
    rng = random.Random(3)

    def controller(now):
        if round(now / 0.01) % 10 == 0:
            bridge.set_gait(rng.uniform(0.0, 0.52), rng.uniform(0.5, 3.0), rng.uniform(-0.5, 0.5))

    rig.run(60.0, each=controller)
    sent = {SET_GAIT_BODY.unpack(f.payload) for _, f in rig.sent_frames() if f.msg_type == MsgType.SET_GAIT}
    executed = rig.device.executed
    assert len(sent) > 500 and len(executed) > 300
    assert all((e.amplitude_cdeg, e.frequency_mhz, e.bias_cdeg) in sent for e in executed)
    for e in executed:
        assert e.amplitude_cdeg <= 3000 and 500 <= e.frequency_mhz <= 3000 and abs(e.bias_cdeg) <= 3000
    link = rig.link
    # 14-byte frames: 10.6 % carry a flipped bit at 1e-3; 26-byte telemetry: 18.8 %
    assert link.host_to_device.corrupted > 30 and link.device_to_host.corrupted > 50
    assert rig.device.decoder.rejected_count > 20 and bridge.stats.framing_rejected["crc"] > 30
    assert bridge.stats.frames_unanswered > link.host_to_device.lost
    assert not [e for e in rig.device.events if e.kind == "watchdog"], "the 10 Hz stream rides out the losses"


def test_a_device_reboot_makes_the_host_rehandshake_and_rearm():
    rig = Rig()
    bridge = rig.start()
    bridge.set_gait(*GAIT)
    rig.link.reboot_device_at(rig.clock.now + 0.5, rig.device.reboot)
    rig.run(4.0)
    device = rig.device
    assert device.boot_count == 1 and bridge.stats.device_reboots == 1 and bridge.state is LifecycleState.ACTIVE
    after = [c for c in device.commands if c.time_s > 0.5 + 0.27]
    assert [c.msg_type for c in after if c.msg_type in (MsgType.HELLO, MsgType.ARM)][:2] == [MsgType.HELLO, MsgType.ARM]
    assert device.armed and device.gait_wire == (2000, 1500, -500)  # the latest gait stands again
    assert bridge.read()["device/boot_id"] == device.boot_id


def test_the_host_refuses_a_device_with_tighter_limits():
    from bridges.emulators.fish import FishDeviceConfig

    rig = Rig(device_config=FishDeviceConfig(limits=GaitLimits(amplitude_max_rad=math.radians(20.0))))
    with pytest.raises(ConfigError, match="looser than the device's"):
        rig.bridge.configure()


def test_the_fish_swims_behind_the_bytes_and_the_imu_resyncs_after_garbage():
    """With the softsim fish behind the STM32: the gait sent over the radio makes it swim; the IMU's
    JY901B frames, with garbage and truncated frames on their UART, still give the host the plant's yaw
    and yaw rate, to one JY901B unit, of the plant step before the telemetry's device time."""
    rig = Rig(plant=make_fish_plant())
    plant, steps = rig.device.plant, []
    step = plant.step

    def recording_step(u):
        obs = step(u)
        steps.append((plant.time, obs[0].copy()))
        return obs

    plant.step = recording_step
    bridge = rig.start()
    bridge.set_gait(math.radians(25.0), 2.0, 0.0)
    noise = random.Random(0)

    def garbage(now):
        if round(now / 0.01) % 7 == 0:
            rig.device.inject_imu_bytes(bytes(noise.randrange(256) for _ in range(noise.randrange(1, 20))))
            rig.device.inject_imu_bytes(b"\x55\x53\x01")  # a truncated angle frame

    checked = []

    def compare(now):
        garbage(now)
        bridge.set_gait(math.radians(25.0), 2.0, 0.0)  # every loop: the bridge sends 10 a second
        state = bridge.read()
        t = state["device/time_s"]
        if t is not None and t > 1.0 and (not checked or checked[-1][0] != t):
            _, obs = [s for s in steps if s[0] < t - 0.0005][-1]
            checked.append((t, state["imu/yaw"] - obs[5], state["imu/yaw_rate"] - obs[6]))
            assert state["imu/stale"] is False and abs(state["tail/servo_command"]) <= math.radians(25.0) + 1e-9

    rig.run(6.0, each=compare)
    parser = rig.device.imu
    assert parser.rejected["checksum"] + parser.rejected["type"] > 50 and parser.garbage_bytes > 1000
    assert parser.frames_decoded >= 3 * len(steps) - 3
    obs = rig.device.last_observation[0]
    assert obs[0] > 0.2 and obs[3] > 0.05, "the fish swims forward"
    assert len(checked) > 40  # one telemetry per 0.1 s
    assert max(abs(d) for _, d, _ in checked) <= math.pi / 32768
    assert max(abs(d) for _, _, d in checked) <= math.radians(2000) / 32768
    assert max(abs(obs[6]) for _, obs in steps) > 0.3, "the yaw rate swings: a stale sample would show"
    assert rig.device.gait == pytest.approx((math.radians(25.0), 2.0, 0.0))


def test_deactivate_disarms_and_the_tail_goes_neutral():
    rig = Rig()
    bridge = rig.start()
    bridge.set_gait(*GAIT)
    rig.run(0.5)
    bridge.deactivate()
    assert not rig.device.armed and rig.device.gait_wire[0] == 0 and rig.device.gait_wire[2] == 0
    assert rig.raw(MsgType.SET_GAIT, SET_GAIT_BODY.pack(1000, 1000, 0)) == "not_armed"


def test_the_pacing_layer_imposes_the_byte_time_half_duplex():
    """PacedTransport (the real-time emulator's) on an instant link: 96 bytes at 960 B/s arrive after
    0.1 s; with one medium, a reply waits for the request."""

    class Instant:
        datagram = False

        def __init__(self):
            self.inbox, self.outbox = [], []

        def send(self, data):
            self.outbox.append(bytes(data))

        def receive(self, timeout_s):
            return self.inbox.pop(0) if self.inbox else b""

        def close(self):
            pass

    clock = SimClock()
    inner = Instant()
    paced = PacedTransport(inner, 960.0, half_duplex=True, clock=clock)
    inner.inbox.append(bytes(96))  # the host's request, 0.1 s of line time
    assert paced.receive(0.0) == b""
    clock.advance(0.1 - 1e-6)
    assert paced.receive(0.0) == b""
    clock.advance(2e-6)
    assert paced.receive(0.0) == bytes(96)
    paced.send(bytes(48))  # the reply: 0.05 s of line time after the medium is free
    assert inner.outbox == []
    clock.advance(0.05 + 1e-6)
    paced.receive(0.0)
    assert inner.outbox == [bytes(48)]
    with pytest.raises(ConfigError):
        PacedTransport(inner, 0.0)


def test_cdeg_is_exact_at_the_limits():
    assert cdeg(math.radians(30.0)) == 3000 and cdeg(-math.radians(30.0)) == -3000
    host = FishConfig(link=LinkConfig(heartbeat_period_s=0.5, link_timeout_s=3.0))
    assert host.budget.utilisation < 0.5


def test_the_fish_test_vector_of_docs_bridges_md():
    from bridges.fish_protocol import encode_gait
    from bridges.framing import HEADER, crc16_ccitt_false

    documented = documented_vector("### Fish test vector")
    gait = encode_gait(math.radians(20.0), 1.5, math.radians(-5.0), GaitLimits())
    assert (gait.amplitude_cdeg, gait.frequency_mhz, gait.bias_cdeg) == (2000, 1500, -500)
    assert gait.body() == documented["body"]
    assert crc16_ccitt_false(HEADER.pack(1, 7, MsgType.SET_GAIT) + gait.body()) == documented["crc"]
    assert encode_frame(7, MsgType.SET_GAIT, gait.body()) == documented["wire"]
