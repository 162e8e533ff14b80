"""The backpack over a faulty link (bridges/linkdouble.py), on the simulated clock: a silent host or a
pulled cable turns the stimulator off within two heartbeat periods; 10 % frame loss with a 1e-3 bit
error rate executes no invalid command and the host's statistics match the injected faults; added
latency shows in the round trip; a device reboot makes old-nonce commands fail and the host
re-handshake; unsigned, wrongly signed and replayed commands are all refused; faults and host-side
limit violations force the safe state."""

from __future__ import annotations

import dataclasses

import pytest
from backpack_rig import OTHER_KEY, TICK_S, Rig, limit_violations, raw_body, train

from bridges.backpack import BackpackConfig, Fault, MsgType
from bridges.emulators.backpack import BackpackDeviceConfig
from bridges.errors import DeviceFault, LifecycleError, LimitViolation, LinkLost
from bridges.framing import FrameDecoder
from bridges.lifecycle import LifecycleState, LinkConfig
from bridges.linkdouble import LinkFaults

HEARTBEAT_S = BackpackConfig().link.heartbeat_period_s
LONG_TRAIN = train(train_length_s=1.0)


@pytest.mark.parametrize("latency_s", [0.0, 0.2])
def test_silent_host_stimulator_off_within_two_heartbeats(latency_s):
    """The host stops its loop mid-train: the device's watchdog ends the train no later than two
    heartbeat periods after the host's last frame reached it, long before the train's own end."""
    rig = Rig(faults=LinkFaults(latency_s=latency_s))
    bridge = rig.start()
    bridge.stimulate(LONG_TRAIN)
    rig.run(0.3)
    silent_from = bridge.stats.last_sent_s
    rig.clock.advance(2.0)  # nobody calls read() or write()
    (delivered,) = rig.device.delivered
    assert delivered.end_reason == "link_lost"
    end_s = delivered.end_us / 1e6
    assert silent_from + latency_s < end_s <= silent_from + latency_s + 2 * HEARTBEAT_S
    assert end_s < delivered.start_us / 1e6 + 1.0
    assert not rig.device.stimulating


def test_unplugged_cable_stops_the_device_and_the_host_raises_link_lost_then_recovers():
    """The cable is pulled at 0.5 s and put back at 3 s: the device stops within two heartbeats, the
    host raises LinkLost after its link timeout (safe state: STOPs sent, UNCONFIGURED), a configure
    while unplugged fails with LinkLost, and after the replug configure and stimulation work again."""
    rig = Rig(faults=LinkFaults(unplug_at_s=0.5, replug_at_s=3.0))
    bridge = rig.start()
    rig.run(0.2)
    bridge.stimulate(LONG_TRAIN)
    with pytest.raises(LinkLost, match="no valid frame from the device"):
        rig.run(2.0)
    raised_at = rig.clock.now
    timeout = bridge.link_config.link_timeout_s
    assert 0.5 + timeout - HEARTBEAT_S < raised_at <= 0.5 + timeout + 0.02
    assert bridge.state is LifecycleState.UNCONFIGURED
    (delivered,) = rig.device.delivered
    assert delivered.end_reason == "link_lost" and delivered.end_us / 1e6 <= 0.5 + 2 * HEARTBEAT_S
    assert rig.link.host_to_device.unplugged >= BackpackConfig().stop_attempts
    with pytest.raises(LinkLost, match="no IDENT answer"):
        bridge.configure()
    rig.clock.advance_to(3.0)
    bridge.configure()
    bridge.activate()
    assert bridge.stats.device_reboots == 0
    bridge.stimulate(train(channel=1))
    rig.run(1.0)
    assert [t.end_reason for t in rig.device.delivered] == ["link_lost", "completed"]


def test_frame_loss_and_bit_errors_execute_no_invalid_command():
    """60 s with 10 % frame loss and a 1e-3 bit error rate both ways, a train attempted every 2 s:
    every train delivered is one the host sent, field for field, and within every limit; every frame is
    accounted for on both sides; the host reports the losses and rejections."""
    faults = LinkFaults(loss_rate=0.1, bit_error_rate=1e-3)
    # a 3 s link timeout: at these rates a heartbeat round trip fails about 60 % of the time, and
    # the default 1 s (10 heartbeats) would be lost about once a minute; here the host must keep going
    host = BackpackConfig(link=LinkConfig(heartbeat_period_s=0.1, link_timeout_s=3.0))
    rig = Rig(seed=7, faults=faults, host_config=host)
    bridge = rig.start()
    sent = {}

    def controller(now):
        k = round(now / 0.01)
        if k % 200 == 0:
            t = train(channel=(k // 200) % 3, amplitude_ua=80.0 + (k // 200) % 5 * 10)
            encoded = bridge.check(t)  # pure: what stimulate() is about to send
            sent[bridge.stimulate(t)] = encoded

    rig.run(60.0, each=controller)
    device, link, stats = rig.device, rig.link, bridge.stats
    assert len(sent) == 30
    assert len(device.delivered) >= 10, "enough trains got through to make the test meaningful"
    for d in device.delivered:
        e = sent[d.train_id]
        assert (d.channel, d.polarity, d.step_na, d.first_code, d.second_code) == (
            e.channel,
            e.polarity,
            e.step_na,
            e.first_code,
            e.second_code,
        )
        assert (d.first_width_us, d.second_width_us, d.frequency_mhz, d.length_us) == (
            e.first_width_us,
            e.second_width_us,
            e.frequency_mhz,
            e.train_length_ms * 1000,
        )
    assert limit_violations(device.delivered, BackpackDeviceConfig().limits, 3) == []
    # device side: every frame that arrived intact is logged as authentic; the damaged ones never are
    intact_to_device = link.host_to_device.delivered - link.host_to_device.delivered_corrupted
    authentic = [c for c in device.commands if c.reason not in ("bad_tag", "unsigned")]
    assert len(authentic) == intact_to_device
    assert device.decoder.frames_decoded == len(device.commands)
    # host side: what the link lost and damaged shows in the host's statistics
    assert stats.frames_sent == link.host_to_device.sent
    assert stats.frames_received == link.device_to_host.delivered - link.device_to_host.delivered_corrupted
    assert stats.rejected_count >= link.device_to_host.delivered_corrupted > 50
    assert stats.frames_unanswered > link.host_to_device.lost > 50
    assert link.host_to_device.corrupted > 50
    assert f"crc {stats.framing_rejected['crc']}" in stats.summary(rig.clock.now)


def test_added_latency_shows_in_the_round_trip():
    """200 ms each way: round trips of 0.4 s plus at most one device tick and one host loop period;
    the heartbeats still arrive every 0.1 s, so the train runs to its end."""
    rig = Rig(faults=LinkFaults(latency_s=0.2))
    bridge = rig.start()
    bridge.stimulate(train())
    sent_at = rig.clock.now
    rig.run(2.0)
    stats = bridge.stats
    assert 0.4 - 1e-9 <= stats.rtt_min_s and stats.rtt_max_s <= 0.4 + TICK_S + 0.01 + 1e-9
    (delivered,) = rig.device.delivered
    assert delivered.end_reason == "completed"
    assert 0.2 - 1e-9 <= delivered.start_us / 1e6 - sent_at <= 0.2 + TICK_S + 1e-9


def test_device_reboot_rejects_old_nonce_commands_and_the_host_rehandshakes():
    """The device reboots mid-train at 0.4 s: the train stops, the host's next frames (old nonce) are
    refused as stale, the host re-handshakes and counts the reboot, a replayed pre-reboot command is
    refused, and the next train runs under the new nonce."""
    rig = Rig()
    bridge = rig.start()
    old_nonce = rig.device.boot_nonce
    bridge.stimulate(LONG_TRAIN)
    (captured,) = [wire for _, wire in rig.sent if _frame_type(wire) == MsgType.STIM_TRAIN]
    rig.run(0.2)
    rig.link.host.send(captured)  # the same command again before the reboot: replayed
    rig.run(0.1)
    assert rig.device.rejected["replayed"] == 1 and len(rig.device.delivered) == 1
    rig.link.reboot_device_at(0.4, rig.device.reboot)
    rig.run(1.0)
    device = rig.device
    assert device.boot_nonce != old_nonce and device.boot_count == 1
    assert device.delivered[0].end_reason == "reboot"
    assert device.rejected["stale_nonce"] >= 1
    assert bridge.stats.device_reboots == 1 and bridge.state is LifecycleState.ACTIVE
    assert bridge.read()["device/boot_nonce"] == device.boot_nonce
    rig.link.host.send(captured)  # the pre-reboot command, replayed after the reboot
    stale_before = device.rejected["stale_nonce"]
    rig.run(0.1)
    assert device.rejected["stale_nonce"] == stale_before + 1
    assert len(device.delivered) == 1
    bridge.stimulate(train(channel=1))
    rig.run(1.0)
    assert [(t.end_reason, t.boot_nonce) for t in device.delivered] == [
        ("reboot", old_nonce),
        ("completed", device.boot_nonce),
    ]


def _frame_type(wire: bytes) -> int:
    (frame,) = FrameDecoder().feed(wire)
    return frame.msg_type


def test_unsigned_wrongly_signed_and_replayed_commands_are_all_refused():
    """200 of each kind straight at the device, interleaved with genuine heartbeats: 100 % refused with
    the right reason, none executed; the genuine ones are all accepted."""
    rig = Rig(tick_s=None)
    device = rig.device
    body = raw_body(train())
    kinds = {
        "unsigned": lambda: b"",
        "bare body": lambda: body,
        "truncated": lambda: rig.signed(MsgType.STIM_TRAIN, body)[:20],
        "wrong key": lambda: rig.signed(MsgType.STIM_TRAIN, body, key=OTHER_KEY),
        "tampered": lambda: _flip(rig.signed(MsgType.STIM_TRAIN, body), 12),
        "tag of another type": lambda: rig.signed(MsgType.STIM_TRAIN, body, sealed_type=MsgType.HEARTBEAT),
        "old nonce": lambda: rig.signed(MsgType.STIM_TRAIN, body, nonce=device.boot_nonce ^ 0x5A5A5A5A),
        "replayed sequence": lambda: rig.signed(MsgType.STIM_TRAIN, body, auth_seq=device.last_host_seq),
        "older sequence": lambda: rig.signed(MsgType.STIM_TRAIN, body, auth_seq=max(0, device.last_host_seq - 5)),
    }
    expected = {
        "unsigned": {"unsigned"},
        "bare body": {"bad_tag"},  # 24 bytes: room for a tag, but none matches
        "truncated": {"unsigned"},
        "wrong key": {"bad_tag"},
        "tampered": {"bad_tag"},
        "tag of another type": {"bad_tag"},
        "old nonce": {"stale_nonce"},
        "replayed sequence": {"replayed"},
        "older sequence": {"replayed"},
    }
    verdicts = {kind: [] for kind in kinds}
    genuine = []
    for _ in range(200):
        rig.send_raw(MsgType.HEARTBEAT, rig.signed(MsgType.HEARTBEAT))
        device.service()
        genuine.append(device.commands[-1].reason)
        for kind, payload in kinds.items():
            rig.send_raw(MsgType.STIM_TRAIN, payload())
            device.service()
            verdicts[kind].append(device.commands[-1].reason)
        rig.drain_host()
        rig.clock.advance(0.01)
    assert genuine == ["accepted"] * 200
    for kind, reasons in verdicts.items():
        assert len(reasons) == 200 and set(reasons) <= expected[kind], kind
    assert device.delivered == []
    assert sum(device.rejected.values()) == 200 * len(kinds)


def _flip(payload: bytes, index: int) -> bytes:
    b = bytearray(payload)
    b[index] ^= 0x01
    return bytes(b)


def test_forged_device_frames_are_refused_by_the_host():
    """A STATUS claiming a fault, signed with the wrong key, is refused (bad_tag): no DeviceFault."""
    from bridges.auth import seal
    from bridges.backpack import STATUS_BODY
    from bridges.framing import PROTOCOL_VERSION, encode_frame

    rig = Rig()
    bridge = rig.start()
    forged = seal(
        OTHER_KEY,
        PROTOCOL_VERSION,
        MsgType.STATUS,
        rig.device.boot_nonce,
        10**6,
        STATUS_BODY.pack(0, 0, 1, 255, 0, 0, 0, 0),
    )
    rig.link.device.send(encode_frame(0, MsgType.STATUS, forged))
    rig.run(0.1)
    assert bridge.stats.message_rejected["bad_tag"] == 1 and bridge.state is LifecycleState.ACTIVE


def test_device_fault_stops_the_train_and_raises_device_fault():
    rig = Rig()
    bridge = rig.start()
    bridge.stimulate(LONG_TRAIN)
    rig.run(0.2)
    rig.device.inject_fault(Fault.COMPLIANCE)
    with pytest.raises(DeviceFault, match="compliance"):
        rig.run(0.5)
    assert rig.device.delivered[0].end_reason == "fault"
    assert bridge.state is LifecycleState.UNCONFIGURED
    rig.clock.advance(0.01)
    assert [c.reason for c in rig.device.commands if c.msg_type == MsgType.STOP][-3:] == ["accepted"] * 3
    with pytest.raises(DeviceFault):
        bridge.configure()  # IDENT reports the fault too
    rig.device.reboot()
    bridge.configure()
    assert bridge.identity.fault is Fault.NONE


def test_a_host_side_limit_violation_sends_nothing_but_stop():
    rig = Rig()
    bridge = rig.start()
    with pytest.raises(LimitViolation) as err:
        bridge.stimulate(train(amplitude_ua=250.0))
    assert err.value.limit_name == "amplitude" and err.value.value == 250.0 and err.value.limit == 200.0
    assert bridge.state is LifecycleState.UNCONFIGURED
    rig.clock.advance(0.01)
    types = [c.msg_type for c in rig.device.commands]
    assert MsgType.STIM_TRAIN not in types and types.count(MsgType.STOP) == BackpackConfig().stop_attempts


def test_deactivate_stops_the_train_and_waits_for_the_ack():
    rig = Rig()
    bridge = rig.start()
    bridge.stimulate(LONG_TRAIN)
    rig.run(0.3)
    assert bridge.read()["stim/active"] is True
    bridge.deactivate()
    assert bridge.state is LifecycleState.INACTIVE
    assert rig.device.delivered[0].end_reason == "stop"
    with pytest.raises(LifecycleError):
        bridge.stimulate(train())
    bridge.shutdown()
    assert bridge.state is LifecycleState.FINALIZED


def test_device_rejections_are_reported_not_raised():
    """A train the host allows but the device refuses (its limits are stricter): read() reports it."""
    strict = BackpackDeviceConfig(limits=dataclasses.replace(BackpackDeviceConfig().limits, amplitude_cap_ua=90.0))
    rig = Rig(device_config=strict)
    bridge = rig.start()
    train_id = bridge.stimulate(train(amplitude_ua=100.0))
    rig.run(0.1)
    state = bridge.read()
    assert state["stim/trains_rejected"] == 1 and state["stim/last_rejection"] == "amplitude"
    assert bridge.last_rejection == (train_id, "amplitude") and rig.device.delivered == []
