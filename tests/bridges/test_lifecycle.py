"""The bridge core (bridges/lifecycle.py, bridges/transport.py): the ros2_control lifecycle table,
errors in read/write forcing the safe state, heartbeats, round-trip times from echoed sequence numbers,
host-side loss detection, and the transports (pyserial URLs, UDP)."""

from __future__ import annotations

import math
import socket

import pytest

from bridges.errors import ConfigError, LifecycleError, LimitViolation, LinkLost
from bridges.framing import Frame, encode_frame
from bridges.lifecycle import Bridge, LifecycleState, LinkConfig
from bridges.linkdouble import LinkDouble, SimClock
from bridges.transport import SerialTransport, UdpServerTransport, UdpTransport, open_transport

HEARTBEAT = 0x7E
COMMAND = 0x42

S = LifecycleState
TRANSITIONS = {
    # transition: (states it is allowed from, state it leads to)
    "configure": ({S.UNCONFIGURED}, S.INACTIVE),
    "activate": ({S.INACTIVE}, S.ACTIVE),
    "deactivate": ({S.ACTIVE}, S.INACTIVE),
    "cleanup": ({S.INACTIVE}, S.UNCONFIGURED),
    "shutdown": ({S.UNCONFIGURED, S.INACTIVE, S.ACTIVE, S.FINALIZED}, S.FINALIZED),
}
"""ros2_control's lifecycle (research/bridges.md 5); shutdown from FINALIZED is a no-op."""


class MirrorBridge(Bridge):
    """A bridge whose 'device' echoes its frames: over loop:// every frame comes back, so a returning
    frame is an echo of its own sequence number. Records the hooks it ran."""

    device_name = "mirror"

    def __init__(self, transport, **kwargs):
        super().__init__(transport, **kwargs)
        self.calls: list[str] = []
        self.errors: list[BaseException] = []
        self.fail_on_write: BaseException | None = None

    def state_interfaces(self):
        return ("mirror/echoes",)

    def command_interfaces(self):
        return ("mirror/value",)

    def on_frame(self, frame: Frame):
        if frame.msg_type not in (HEARTBEAT, COMMAND):
            return "unknown_type"
        self.stats.note_echo(frame.seq, self.clock())
        return None

    def heartbeat_frame(self):
        return HEARTBEAT, b""

    def on_read(self):
        return {"mirror/echoes": self.stats.echoes}

    def on_write(self, command):
        if self.fail_on_write is not None:
            raise self.fail_on_write
        self.send_frame(COMMAND, bytes([int(command["mirror/value"])]))

    def on_configure(self):
        self.calls.append("configure")

    def on_activate(self):
        self.calls.append("activate")

    def on_deactivate(self):
        self.calls.append("deactivate (safe state)")

    def on_cleanup(self):
        self.calls.append("cleanup")

    def on_shutdown(self):
        self.calls.append("shutdown")

    def on_error(self, error):
        self.calls.append("on_error (safe state)")
        self.errors.append(error)


def _reach(bridge: Bridge, state: LifecycleState) -> None:
    path = {
        S.UNCONFIGURED: [],
        S.INACTIVE: ["configure"],
        S.ACTIVE: ["configure", "activate"],
        S.FINALIZED: ["shutdown"],
    }[state]
    for step in path:
        getattr(bridge, step)()
    assert bridge.state is state


@pytest.mark.parametrize("start", list(S))
@pytest.mark.parametrize("transition", list(TRANSITIONS))
def test_lifecycle_table(start, transition):
    """Every (state, transition) pair: allowed ones reach the documented state, the others raise
    LifecycleError and leave the state as it was."""
    bridge = MirrorBridge("loop://", clock=SimClock())
    _reach(bridge, start)
    allowed, target = TRANSITIONS[transition]
    if start in allowed:
        getattr(bridge, transition)()
        assert bridge.state is target
    else:
        with pytest.raises(LifecycleError, match=f"cannot {transition} in state {start.value}"):
            getattr(bridge, transition)()
        assert bridge.state is start


@pytest.mark.parametrize("start", [S.UNCONFIGURED, S.INACTIVE, S.FINALIZED])
def test_read_and_write_only_when_active(start):
    bridge = MirrorBridge("loop://", clock=SimClock())
    _reach(bridge, start)
    with pytest.raises(LifecycleError, match="cannot read"):
        bridge.read()
    with pytest.raises(LifecycleError, match="cannot write"):
        bridge.write({"mirror/value": 1})
    assert bridge.state is start
    assert "on_error (safe state)" not in bridge.calls


def test_an_error_in_write_forces_the_safe_state_and_raises_the_typed_error():
    bridge = MirrorBridge("loop://", clock=SimClock())
    bridge.configure()
    bridge.activate()
    bridge.fail_on_write = LimitViolation("amplitude", 300.0, 200.0, "uA")
    with pytest.raises(LimitViolation) as err:
        bridge.write({"mirror/value": 1})
    assert err.value.limit_name == "amplitude" and err.value.value == 300.0 and err.value.limit == 200.0
    assert bridge.calls[-1] == "on_error (safe state)" and bridge.errors == [err.value]
    assert bridge.state is S.UNCONFIGURED
    assert bridge.transport is None, "the bridge opened the URL, so it closes it"
    assert bridge.last_error is err.value
    bridge.configure()  # and it can start again
    assert bridge.state is S.INACTIVE


class _BrokenTransport:
    datagram = True

    def __init__(self):
        self.closed = False

    def send(self, data):
        raise OSError(5, "Input/output error")

    def receive(self, timeout_s):
        return b""

    def close(self):
        self.closed = True


def test_a_transport_oserror_becomes_link_lost():
    transport = _BrokenTransport()
    bridge = MirrorBridge(transport, clock=SimClock())
    bridge.configure()
    bridge.activate()
    with pytest.raises(LinkLost, match="Input/output error"):
        bridge.read()  # the heartbeat's send fails
    assert isinstance(bridge.errors[-1], LinkLost)
    assert bridge.state is S.UNCONFIGURED
    assert not transport.closed, "a transport the caller passed is the caller's to close"


def test_on_error_that_fails_finalizes_the_bridge():
    class NoSafeState(MirrorBridge):
        def on_error(self, error):
            raise RuntimeError("cannot reach the device")

    bridge = NoSafeState("loop://", clock=SimClock())
    bridge.configure()
    bridge.activate()
    bridge.fail_on_write = ValueError("bad command")
    with pytest.raises(ValueError, match="bad command") as err:
        bridge.write({"mirror/value": 1})
    assert bridge.state is S.FINALIZED
    assert any("could not reach the safe state" in note for note in err.value.__notes__)


def test_a_failing_configure_stays_unconfigured():
    with pytest.raises(ConfigError, match="--url /dev/no-such-port"):
        MirrorBridge("/dev/no-such-port", clock=SimClock()).configure()
    bridge = MirrorBridge("/dev/no-such-port", clock=SimClock())
    with pytest.raises(ConfigError):
        bridge.configure()
    assert bridge.state is S.UNCONFIGURED


def test_context_manager_shuts_down_on_an_exception():
    bridge = MirrorBridge("loop://", clock=SimClock())
    with pytest.raises(KeyError), bridge as b:
        assert b.state is S.ACTIVE
        raise KeyError("controller crashed")
    assert bridge.state is S.FINALIZED
    assert bridge.calls == ["configure", "activate", "deactivate (safe state)", "shutdown"]


def test_heartbeats_and_round_trip_times_over_loop():
    """Over pyserial's loop:// every frame returns: a heartbeat goes out when nothing has been sent for a
    heartbeat period of the (simulated) clock, any other frame resets that timer, and each frame comes
    back as an echo, timed when the next read() sees it."""
    clock = SimClock()
    bridge = MirrorBridge("loop://", clock=clock, link=LinkConfig(heartbeat_period_s=0.1, link_timeout_s=1.0))
    bridge.configure()
    bridge.activate()
    for _ in range(100):  # reads every 10 ms for 1 s: heartbeats at 0.0, 0.1, ..., 0.9 s
        bridge.read()
        clock.advance(0.01)
    stats = bridge.stats
    assert stats.heartbeats_sent == 10
    bridge.read()  # 1.0 s: the 11th heartbeat
    clock.advance(0.05)
    bridge.write({"mirror/value": 3})  # 1.05 s: a command resets the heartbeat timer
    clock.advance(0.06)
    bridge.read()  # 1.11 s: a heartbeat would have been due at 1.1 s without the command
    assert stats.heartbeats_sent == 11
    clock.advance(0.05)
    bridge.read()  # 1.16 s: 0.11 s since the command
    assert stats.heartbeats_sent == 12
    clock.advance(0.01)
    bridge.read()
    assert stats.frames_sent == 13 and stats.frames_received == 13 and stats.echoes == 13
    assert stats.frames_unanswered == 0 and stats.rejected_count == 0
    assert stats.rtt_min_s == pytest.approx(0.01) and stats.rtt_max_s == pytest.approx(0.06)


def test_silence_from_the_device_raises_link_lost_after_the_timeout():
    """A device that never answers: read() raises LinkLost once link_timeout_s has passed without a
    valid frame, after putting the device in its safe state; unanswered frames are counted."""
    clock = SimClock()
    link = LinkDouble(clock, seed=0)  # nothing serves the device end
    bridge = MirrorBridge(link.host, clock=clock, link=LinkConfig(heartbeat_period_s=0.1, link_timeout_s=0.5))
    bridge.configure()
    bridge.activate()
    raised_at = None
    for _ in range(100):
        try:
            bridge.read()
        except LinkLost as err:
            raised_at = clock.now
            assert "no valid frame from the device" in str(err)
            break
        clock.advance(0.01)
    assert raised_at is not None and 0.5 < raised_at <= 0.52
    assert bridge.state is S.UNCONFIGURED and isinstance(bridge.errors[-1], LinkLost)
    # heartbeats went out at 0.0, 0.1, ..., 0.4 s; at 0.51 s only the first has waited over 0.5 s
    assert bridge.stats.frames_sent == 5 and bridge.stats.frames_unanswered == 1 and bridge.stats.echoes == 0
    assert link.host_to_device.sent == bridge.stats.frames_sent


def test_echo_statistics():
    from bridges.lifecycle import LinkStatistics

    stats = LinkStatistics()
    for seq, t in ((1, 0.0), (2, 0.1), (3, 0.2)):
        stats.note_sent(seq, t)
    assert stats.note_echo(3, 0.25) == pytest.approx(0.05)
    assert stats.frames_unanswered == 2, "frames 1 and 2, overtaken by frame 3's echo"
    assert stats.note_echo(3, 0.3) is None and stats.echoes == 1
    stats.note_sent(4, 1.0)
    stats.expire(2.5, 1.0)
    assert stats.frames_unanswered == 3
    assert math.isnan(LinkStatistics().rtt_mean_s)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(heartbeat_period_s=0.0), "heartbeat_period_s"),
        (dict(link_timeout_s=math.nan), "link_timeout_s"),
        (dict(heartbeat_period_s=0.5, link_timeout_s=0.5), "must exceed heartbeat_period_s"),
        (dict(max_payload_bytes=0), "max_payload_bytes"),
    ],
)
def test_link_config_refuses_bad_values(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        LinkConfig(**kwargs)


def test_serial_url_transport_loop():
    transport = open_transport("loop://")
    assert isinstance(transport, SerialTransport) and not transport.datagram
    frame = encode_frame(1, 2, b"abc")
    transport.send(frame)
    assert transport.receive(0.1) == frame
    assert transport.receive(0.0) == b""
    transport.close()


def test_udp_transports_round_trip_on_localhost():
    server = open_transport("udp://127.0.0.1:0", listen=True)
    assert isinstance(server, UdpServerTransport)
    client = open_transport(f"udp://127.0.0.1:{server.address[1]}")
    assert isinstance(client, UdpTransport) and client.datagram
    server.send(b"nobody yet")
    assert server.unaddressed_count == 1
    client.send(b"hello")
    assert server.receive(1.0) == b"hello"
    server.send(b"world")
    assert client.receive(1.0) == b"world"
    assert client.receive(0.0) == b""
    client.close()
    server.close()


def test_transport_errors_name_the_setting():
    with pytest.raises(ConfigError, match=r"^--url /dev/no-such-port: cannot open the port: No such file"):
        open_transport("/dev/no-such-port")
    with pytest.raises(ConfigError, match="expected udp://HOST:PORT"):
        open_transport("udp://127.0.0.1")
    with pytest.raises(ConfigError, match="port 0 is outside"):
        open_transport("udp://127.0.0.1:0")
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        with pytest.raises(ConfigError, match="address already in use"):
            open_transport(f"udp://127.0.0.1:{taken.getsockname()[1]}", listen=True, setting="--listen")
    finally:
        taken.close()


def test_a_busy_serial_port_is_reported(tmp_path):
    import os
    import pty

    master, slave = pty.openpty()
    name = os.ttyname(slave)
    try:
        first = open_transport(name)
        with pytest.raises(ConfigError, match="busy"):
            open_transport(name)
        first.close()
    finally:
        os.close(master)
        os.close(slave)
