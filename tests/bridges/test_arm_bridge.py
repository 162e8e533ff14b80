"""The tendon arm's bridge (bridges/arm.py) against its emulated firmware (bridges/emulators/arm.py) on
the seeded link double and simulated clock: units and limits from softsim's arm, soft and motion limits
refused by name on both sides and never clamped, trapezoidal ramps within the speed and acceleration
limits, homing, the 250 ms watchdog (decelerate and hold within two heartbeat periods of a silent
host), an unplugged cable, 10 % loss with a 1e-3 bit error rate (no corrupted setpoint executes), a
device reboot (the host re-configures), step loss from the encoder and from the stall flag, the tip
pose stream, and a short closed loop against softsim's arm."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from bridge_rig import BridgeRig, documented_vector

from bridges.arm import ArmBridge, ArmConfig
from bridges.arm_protocol import SET_TARGETS_BODY, MotionLimits, MotorGeometry, MsgType
from bridges.emulators.arm import ArmDeviceConfig, ArmEmulator, make_arm_plant
from bridges.errors import DeviceFault, LimitViolation, LinkLost
from bridges.framing import FrameDecoder, encode_frame
from bridges.lifecycle import LifecycleState, LinkConfig
from bridges.linkdouble import LinkDouble, LinkFaults, SimClock
from bridges.pose import POSE_BODY, POSE_TYPE, PoseSource, encode_pose

TICK_S = 0.001
"""The emulated firmware's main-loop period [s]."""

HEARTBEAT_S = ArmConfig().link.heartbeat_period_s


class Rig(BridgeRig):
    """Host bridge and emulated controller on one simulated clock and a stream-mode link double; with
    ``plant``, the softsim arm behind the controller and its tip pose on a second (datagram) double."""

    def __init__(self, *, seed=0, faults=None, device_config=None, host_config=None, plant=None, rotors=None):
        self.clock = SimClock()
        self.link = LinkDouble(self.clock, seed=seed, faults=faults, datagram=False)
        self.pose_link = LinkDouble(self.clock, seed=seed + 100) if plant is not None else None
        self.device = ArmEmulator(
            self.link.device,
            config=device_config,
            clock=self.clock,
            plant=plant,
            pose_transport=self.pose_link.device if plant is not None else None,
            seed=seed,
        )
        for m, r in zip(self.device.motors, rotors or (), strict=False):
            m.rotor = m.encoder_zero = float(r)
        self.clock.every(TICK_S, self.device.service)
        self.pose = PoseSource(self.pose_link.host, clock=self.clock) if plant is not None else None
        self.bridge = ArmBridge(self.link.host, config=host_config, pose=self.pose, clock=self.clock)
        self.tap_host()

    def start(self) -> ArmBridge:
        return super().start()

    def sent_targets(self, since: int = 0) -> list[tuple]:
        """Every SET_TARGETS body put on the host's end of the wire (from send number ``since``), decoded."""
        decoder = FrameDecoder()
        frames = [f for _, wire in self.sent[since:] for f in decoder.feed(wire)]
        return [SET_TARGETS_BODY.unpack(f.payload) for f in frames if f.msg_type == MsgType.SET_TARGETS]

    def raw(self, msg_type: int, body: bytes = b"", seq: int = 0x7000) -> str:
        """Put one frame straight at the device; its verdict."""
        self.link.host.send(encode_frame(seq, msg_type, body))
        self.clock.advance(2 * TICK_S)
        return next(c.result for c in reversed(self.device.commands) if c.frame_seq == seq)


def test_units_and_limits_come_from_softsims_arm():
    from softsim.arm.config import RodArmConfig

    rod, g = RodArmConfig(), MotorGeometry()
    lim = MotionLimits.from_rod_arm(g)
    assert g.usteps_per_rev == 3200 and g.capstan_radius_m == rod.capstan_radius
    assert lim.soft_max_usteps == (3200,) * 4 and lim.soft_min_usteps == (-3200,) * 4  # +-2 pi: one turn
    assert g.to_rad(lim.soft_max_usteps[0]) == pytest.approx(rod.capstan_angle_limit)
    assert g.to_rad(lim.max_speed_usteps_s) == pytest.approx(rod.capstan_rate_limit)  # 9600 usteps/s
    assert 0 <= rod.capstan_accel_limit - g.to_rad(lim.max_accel_usteps_s2) < 1 / g.usteps_per_rad
    assert g.tendon_m(3200) == pytest.approx(2 * math.pi * 0.010)  # one turn pulls 2 pi r of tendon


def test_soft_and_motion_limits_are_refused_by_name_on_host_and_device():
    rig = Rig()
    bridge = rig.start()
    limit = 2 * math.pi
    assert bridge.check([limit, -limit, 0.0, 0.0]).usteps == (3200, -3200, 0, 0)  # the bounds pass
    cases = [
        (([limit + 1e-3, 0, 0, 0], None, None), "soft_limit_max", "motor 0"),
        (([0, 0, -limit - 1e-3, 0], None, None), "soft_limit_min", "motor 2"),
        (([0, 0, 0, math.nan], None, None), "soft_limit_min", "motor 3"),
        (([0, 0, 0, 0], 6 * math.pi + 0.01, None), "speed", ""),
        (([0, 0, 0, 0], 0.0, None), "speed", ""),
        (([0, 0, 0, 0], None, 201.0), "acceleration", ""),
    ]
    for args, name, detail in cases:
        with pytest.raises(LimitViolation) as err:
            bridge.check(*args)
        assert err.value.limit_name == name and detail in str(err.value)
    # the device checks again, with its own code, and refuses by the same names
    for body, name in (
        (SET_TARGETS_BODY.pack(3201, 0, 0, 0, 100, 1000), "soft_limit_max"),
        (SET_TARGETS_BODY.pack(0, -3201, 0, 0, 100, 1000), "soft_limit_min"),
        (SET_TARGETS_BODY.pack(0, 0, 0, 0, 9601, 1000), "speed"),
        (SET_TARGETS_BODY.pack(0, 0, 0, 0, 100, 101860), "acceleration"),
        (SET_TARGETS_BODY.pack(0, 0, 0, 0, 100, 0), "acceleration"),
    ):
        assert rig.raw(MsgType.SET_TARGETS, body) == name
    assert rig.device.executed == [] and all(m.target == 0 for m in rig.device.motors)
    # over a limit in write(): refused, nothing sent but DISARM, the arm stays where it is
    before = len(rig.sent)
    with pytest.raises(LimitViolation, match="soft_limit_max"):
        bridge.move_to([7.0, 0.0, 0.0, 0.0])
    assert bridge.state is LifecycleState.UNCONFIGURED
    rig.clock.advance(0.01)
    assert rig.sent_targets(before) == [] and rig.device.executed == [] and not rig.device.armed
    assert [c.msg_type for c in rig.device.commands[-3:]] == [MsgType.DISARM] * 3


def test_moves_ramp_trapezoidally_within_the_speed_and_acceleration_limits():
    rig = Rig()
    bridge = rig.start()
    speed, accel = 2.0 * math.pi, 50.0  # rad/s, rad/s^2
    bridge.move_to([1.5, -0.75, 0.0, 0.3], speed_rad_s=speed, accel_rad_s2=accel)
    k = bridge.geometry.usteps_per_rad
    v_limit, a_limit = round(speed * k), round(accel * k)
    history = []
    for _ in range(1500):  # 1.5 s sampled every tick
        rig.clock.advance(TICK_S)
        history.append([(m.position, m.velocity) for m in rig.device.motors])
        if len(history) % 100 == 0:
            bridge.read()
    pos = np.array([[p for p, _ in step] for step in history])
    vel = np.array([[v for _, v in step] for step in history])
    assert np.abs(vel).max() <= v_limit + 1e-9
    assert np.abs(np.diff(vel, axis=0)).max() <= a_limit * TICK_S * (1 + 1e-9)
    assert abs(vel[:, 0]).max() == pytest.approx(v_limit)  # motor 0 cruises at its limit
    targets = [round(a * k) for a in (1.5, -0.75, 0.0, 0.3)]
    assert pos[-1].tolist() == targets and not bridge.read()["arm/moving"]
    for j, t in enumerate(targets):  # no overshoot
        assert pos[:, j].min() >= min(0, t) - 1e-9 and pos[:, j].max() <= max(0, t) + 1e-9
    assert bridge.read()["capstan_0/position"] == pytest.approx(1.5, abs=1 / k)


def test_homing_finds_the_index_edge_from_any_side():
    rig = Rig(rotors=(500.0, -300.0, 0.0, 2.5))
    bridge = rig.start()
    state = bridge.read()
    assert state["arm/homed"] and state["arm/armed"]
    assert all(abs(m.rotor) <= 1.0 and m.position == 0.0 for m in rig.device.motors)
    assert [e.kind for e in rig.device.events].count("homed") == 4


@pytest.mark.parametrize("latency_s", [0.0, 0.05])
def test_a_silent_host_stops_the_arm_within_two_heartbeats_and_it_holds(latency_s):
    rig = Rig(faults=LinkFaults(latency_s=latency_s))
    bridge = rig.start()
    bridge.move_to([2.0, -2.0, 1.0, 0.0], speed_rad_s=2.0)
    rig.run(0.2)
    silent_from = bridge.stats.last_sent_s
    assert any(m.velocity != 0 for m in rig.device.motors)
    speeds, positions, times = [], [], []
    for _ in range(500):  # nobody calls read() or write() for 0.5 s (less than the host's link timeout)
        rig.clock.advance(TICK_S)
        speeds.append(max(abs(m.velocity) for m in rig.device.motors))
        positions.append([m.position for m in rig.device.motors])
        times.append(rig.clock.now)
    (trip,) = [e for e in rig.device.events if e.kind == "watchdog"]
    assert silent_from + latency_s < trip.time_s <= silent_from + latency_s + 2 * HEARTBEAT_S
    after = [s for s, t in zip(speeds, times, strict=True) if t > trip.time_s]
    assert all(b <= a + 1e-9 for a, b in zip(after, after[1:], strict=False)), "decelerating, never speeding up"
    assert speeds[-1] == 0.0 and positions[-1] == positions[-200], "stopped and holding"
    assert not rig.device.armed and positions[-1][0] < 2.0 * bridge.geometry.usteps_per_rad
    with pytest.raises(LinkLost, match="watchdog"):
        rig.run(0.2)  # the host comes back: the device says its watchdog stopped the arm


def test_an_unplugged_cable_stops_the_arm_and_the_host_raises_link_lost():
    rig = Rig(faults=LinkFaults(unplug_at_s=1.0))
    bridge = rig.start()
    start = rig.clock.now
    bridge.move_to([2.0, 0.0, 0.0, 0.0], speed_rad_s=1.0)
    with pytest.raises(LinkLost, match="no valid frame from the device"):
        rig.run(3.0)
    assert 1.0 + bridge.link_config.link_timeout_s - HEARTBEAT_S < rig.clock.now <= 1.6 + 0.02
    (trip,) = [e for e in rig.device.events if e.kind == "watchdog"]
    assert 1.0 < trip.time_s <= 1.0 + 2 * HEARTBEAT_S and start < 1.0
    assert bridge.state is LifecycleState.UNCONFIGURED and not rig.device.armed


def test_loss_and_bit_errors_execute_no_corrupted_setpoint():
    """20 s at 10 % frame loss and a 1e-3 bit error rate both ways, new random targets at 50 Hz: every
    target the controller took on is one the host sent, field for field, and within the soft limits."""
    faults = LinkFaults(loss_rate=0.1, bit_error_rate=1e-3)
    host = ArmConfig(link=LinkConfig(heartbeat_period_s=0.02, link_timeout_s=0.6, handshake_timeout_s=1.0))
    rig = Rig(seed=5, faults=faults, host_config=host)
    bridge = rig.start()
    rng = random.Random(5)

    def controller(now):
        if round(now / 0.01) % 2 == 0:
            bridge.move_to([rng.uniform(-3.0, 3.0) for _ in range(4)], speed_rad_s=rng.uniform(0.5, 10.0))

    rig.run(20.0, each=controller)
    sent = set(rig.sent_targets())
    executed = rig.device.executed
    assert len(sent) > 900 and len(executed) > 500
    assert all((*e.usteps, e.speed_usteps_s, e.accel_usteps_s2) in sent for e in executed)
    assert all(abs(x) <= 3200 for e in executed for x in e.usteps)
    link, stats = rig.link, bridge.stats
    assert link.host_to_device.corrupted > 100 and link.device_to_host.corrupted > 100
    assert rig.device.decoder.rejected_count > 50 and stats.framing_rejected["crc"] > 50
    # a byte stream: a damaged delimiter can take an intact neighbour frame down with it
    intact = link.device_to_host.delivered - link.device_to_host.delivered_corrupted
    assert intact - link.device_to_host.delivered_corrupted <= stats.frames_received <= intact


def test_a_device_reboot_makes_the_host_reconfigure():
    rig = Rig()
    bridge = rig.start()
    bridge.move_to([1.0, 0.5, 0.0, 0.0])
    rig.link.reboot_device_at(rig.clock.now + 0.1, rig.device.reboot)
    rig.run(6.0)
    device = rig.device
    assert device.boot_count == 1 and bridge.stats.device_reboots == 1 and bridge.state is LifecycleState.ACTIVE
    accepted = [(c.msg_type, c.time_s) for c in device.commands if c.result == "accepted"]
    for msg_type in (MsgType.CONFIG, MsgType.HOME, MsgType.ARM):
        assert sum(t == msg_type for t, _ in accepted) == 2, msg_type.name
    assert device.armed and device.homed
    k = bridge.geometry.usteps_per_rad
    assert [round(m.position) for m in device.motors] == [round(1.0 * k), round(0.5 * k), 0, 0]  # the latest stands
    assert bridge.read()["device/boot_id"] == device.boot_id


@pytest.mark.parametrize(
    ("encoder", "stall_flag", "why"), [(4096, False, "encoder"), (0, True, "stall flag")], ids=["encoder", "stall"]
)
def test_step_loss_is_detected_and_the_arm_holds_until_rehomed(encoder, stall_flag, why):
    config = ArmDeviceConfig(encoder_counts_per_rev=encoder, stall_detection=stall_flag)
    rig = Rig(device_config=config)
    bridge = rig.start()
    bridge.move_to([0.0, 3.0, 0.0, 0.0], speed_rad_s=2.0)
    rig.run(0.3)
    rig.device.inject_stall(1, 64)  # a slipped pole pitch: four full steps
    with pytest.raises(DeviceFault, match=f"step loss on motor 1 \\({why}\\)"):
        rig.run(1.0)
    assert rig.device.fault and not rig.device.armed and bridge.state is LifecycleState.UNCONFIGURED
    rig.clock.advance(0.5)
    assert all(m.velocity == 0.0 for m in rig.device.motors)
    motor = rig.device.motors[1]
    swallowed = 64 - motor.slip  # the counter is ahead of the rotor by what the stall swallowed
    assert motor.position - motor.rotor == pytest.approx(swallowed + 0.8, abs=1.0)  # homed 0.8 usteps past 0
    assert swallowed > (ArmDeviceConfig().step_loss_tolerance_usteps if encoder else 0)
    bridge.configure()
    bridge.activate()  # re-homes: counter and rotor agree again
    assert not rig.device.fault and abs(motor.rotor - motor.position) <= 1.0
    bridge.move_to([0.0, 0.5, 0.0, 0.0])
    rig.run(1.0)
    assert abs(rig.device.rotor_angles()[1] - 0.5) < 2 / bridge.geometry.usteps_per_rad


def test_a_refreshed_read_reports_the_motors_as_of_now_and_survives_a_reboot():
    """``read(refresh=True)`` asks for the state: the positions are those of this moment, not of the
    answer to the last command; after a device reboot it re-handshakes instead of waiting out a timeout."""
    rig = Rig()
    bridge = rig.start()
    bridge.move_to([0.5, 0.0, 0.0, 0.0])
    rig.clock.advance(0.2)  # the move is done (0.1 s at the top acceleration); the host has read nothing since
    assert bridge.read()["capstan_0/position"] < 0.1  # the answer to SET_TARGETS: the move had not begun
    assert bridge.read(refresh=True)["capstan_0/position"] == pytest.approx(0.5, abs=1 / bridge.geometry.usteps_per_rad)
    rig.device.reboot()
    start = rig.clock.now
    state = bridge.read(refresh=True)
    assert state["device/reboots"] == 1 and rig.clock.now - start < bridge.link_config.handshake_timeout_s
    assert bridge.read()["arm/armed"] and rig.device.armed


def test_the_pose_source_follows_several_markers_each_with_its_newest_pose():
    clock = SimClock()
    link = LinkDouble(clock, seed=0)
    source = PoseSource(link.host, markers=(1, 2), clock=clock)
    q = (0.0, 0.0, 0.0, 1.0)
    for seq, (t, marker, x) in enumerate([(1.0, 0, 0.1), (1.0, 1, 0.2), (1.0, 2, 0.3), (0.9, 1, 9.0), (1.0, 3, 9.0)]):
        link.device.send(encode_pose(seq, t, (x, 0.0, 0.0), q, marker_id=marker))
    assert source.poll() == 3
    assert source.markers == (0, 1, 2)
    assert [source.fresh(m).position[0] for m in (0, 1, 2)] == pytest.approx([0.1, 0.2, 0.3])
    assert source.fresh() is source.latest is source.newest[0]
    assert source.rejected["old"] == 1 and source.rejected["marker"] == 1


def test_the_pose_source_keeps_the_newest_valid_pose():
    clock = SimClock()
    link = LinkDouble(clock, seed=0)
    source = PoseSource(link.host, clock=clock, max_age_s=0.1)
    q = (0.0, 0.0, 0.0, 1.0)
    link.device.send(encode_pose(0, 1.0, (0.1, 0.2, -0.3), q))
    bad = [
        encode_pose(1, 0.5, (9.0, 9.0, 9.0), q),  # older than the newest
        encode_pose(2, 1.1, (9.0, 9.0, 9.0), (0.0, 0.0, 0.5, 0.5)),  # not a unit quaternion
        encode_pose(3, 1.2, (math.nan, 0.0, 0.0), q),
        encode_pose(4, 1.3, (9.0, 9.0, 9.0), q, marker_id=7),
        encode_pose(5, 1.4, (9.0, 9.0, 9.0), q, tracked=False),
        encode_frame(6, POSE_TYPE, bytes(POSE_BODY.size - 1)),
        encode_frame(7, 0x42, bytes(POSE_BODY.size)),
        b"\x01\x02\x03\x00",
    ]
    for wire in bad:
        link.device.send(wire)
    assert source.poll() == 1
    assert source.latest.position == pytest.approx((0.1, 0.2, -0.3)) and source.latest.time_s == 1.0
    for reason in ("old", "not_unit", "not_finite", "marker", "untracked", "malformed", "type"):
        assert source.rejected[reason] == 1, reason
    assert sum(source.rejected.values()) == len(bad)
    assert source.fresh() is source.latest
    clock.advance(0.2)
    assert source.fresh() is None


def test_closed_loop_the_tip_moves_as_softsims_arm_does_for_that_angle():
    """The host commands capstan 0 to 0.6 rad through the bytes; after 3 s the tip pose the host reads
    from the UDP stream matches softsim's arm driven directly with that angle, and it moved away from the
    straight pose."""
    rig = Rig(plant=make_arm_plant())
    bridge = rig.start()
    rig.run(0.2)
    straight = np.array(bridge.read()["tip/position"])
    angle = 0.6
    bridge.move_to([angle, 0.0, 0.0, 0.0])
    rig.run(3.0)
    state = bridge.read()
    tip = np.array(state["tip/position"])
    assert state["tip/age_s"] <= 0.02 + 1e-9

    reference = make_arm_plant()
    commanded = round(angle * bridge.geometry.usteps_per_rad) / bridge.geometry.usteps_per_rad
    for _ in range(round(3.0 / reference.dt)):
        obs = reference.step(np.array([[commanded, 0.0, 0.0, 0.0]]))
    assert np.linalg.norm(tip - straight) > 0.02
    assert np.linalg.norm(tip - obs[0, :3]) < 1e-3
    assert np.allclose(rig.device.rotor_angles(), [commanded, 0, 0, 0], atol=2 / bridge.geometry.usteps_per_rad)


def test_the_arm_test_vector_of_docs_bridges_md():
    from bridges.framing import HEADER, crc16_ccitt_false

    documented = documented_vector("### Arm test vector")
    targets = ArmBridge(LinkDouble(SimClock(), seed=0).host).check([0.5, 0.0, 0.0, -1.0], 3.0, 100.0)
    assert (targets.usteps, targets.speed_usteps_s, targets.accel_usteps_s2) == ((255, 0, 0, -509), 1528, 50930)
    assert targets.body() == documented["body"]
    assert crc16_ccitt_false(HEADER.pack(1, 5, MsgType.SET_TARGETS) + targets.body()) == documented["crc"]
    assert encode_frame(5, MsgType.SET_TARGETS, targets.body()) == documented["wire"]
