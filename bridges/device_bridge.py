"""The host-side plumbing the arm and fish bridges share: a serial device that is armed and disarmed.

Both devices speak the same session pattern over :mod:`bridges.framing`: HELLO answered by IDENT (with a
boot id), idempotent requests answered by one device frame that echoes the request's sequence number and
carries a result code, HEARTBEATs while idle, and DISARM frames sent without waiting when the bridge
fails. :class:`ArmedDeviceBridge` holds that pattern; :class:`~bridges.arm.ArmBridge` and
:class:`~bridges.fish.FishBridge` add their protocol's frames, checks and state interfaces.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from enum import IntEnum
from typing import Any

from bridges.errors import LifecycleError, LinkLost
from bridges.framing import Frame
from bridges.lifecycle import Bridge, LifecycleState, TransportSource
from bridges.transport import open_transport


class ArmedDeviceBridge(Bridge):
    """A :class:`~bridges.lifecycle.Bridge` for a device with HELLO/IDENT sessions, answered requests and
    DISARM.

    Subclasses set :attr:`msg_types` (their protocol's ``MsgType`` with ``HELLO``, ``IDENT``, ``DISARM``
    and ``HEARTBEAT``), :attr:`answer_type` and :attr:`answer_size` (the device frame that answers every
    host frame), :attr:`ident_size`, and implement :meth:`unpack_ident`, :meth:`on_answer` and
    ``_snapshot`` (the state interfaces).

    * ``on_cleanup`` forgets the session; ``on_error`` sends ``config.disarm_attempts`` DISARMs without
      waiting (only within a session).
    * ``send_frame`` remembers the type of each frame sent, for the echo window.
    * A device frame with a new boot id counts a reboot, disarms and sets ``_resync``: the subclass
      re-handshakes on its next ``read``/``write``.

    Args:
        transport: a serial URL (opened at ``config.baudrate``), an open transport or a factory
            (:data:`~bridges.lifecycle.TransportSource`).
        config: the device's settings; needs ``baudrate``, ``link`` and ``disarm_attempts``.
        clock: monotonic time source [s].
        name: how messages name this link; a URL's default is ``"<device_name> at <url>"``.
    """

    msg_types: type[IntEnum]
    """The protocol's message types."""
    answer_type: int
    """The device frame that answers every host frame (STATE, TELEMETRY)."""
    answer_size: int
    """Its payload length [bytes]."""
    ident_size: int
    """IDENT's payload length [bytes]."""

    def __init__(
        self,
        transport: TransportSource,
        *,
        config: Any,
        clock: Callable[[], float] = time.monotonic,
        name: str | None = None,
    ):
        self.config = config
        if isinstance(transport, str):
            url, baudrate = transport, config.baudrate
            name = name if name is not None else f"{self.device_name} at {url}"
            transport = lambda: open_transport(url, baudrate=baudrate)  # noqa: E731 - the bridge owns it
        super().__init__(transport, link=config.link, clock=clock, name=name)
        self.identity = None
        """The device's identity from the last handshake."""
        self.last_rejection: tuple[str, str] | None = None
        """(message name, reason) of the device's last refusal."""
        self._boot_id: int | None = None
        self._hello_seq: int | None = None
        self._answers: OrderedDict[int, int] = OrderedDict()
        self._sent_types: OrderedDict[int, int] = OrderedDict()
        self._armed = False
        self._resync = False

    def probe(self, seconds: float, *, period_s: float = 0.001, sleep: Callable[[float], None] = time.sleep) -> dict:
        """INACTIVE only: exchange heartbeats for ``seconds`` without arming or moving anything (for
        ``softsim bridge check``); return the state interfaces.

        Raises:
            LifecycleError: unless INACTIVE.
            LinkLost: if no valid frame comes for the link timeout.
        """
        if self.state is not LifecycleState.INACTIVE:
            raise LifecycleError(f"{self.name}: probe needs the INACTIVE state, not {self.state.value}")
        end = self.clock() + seconds
        while self.clock() < end:
            self._heartbeat_if_due()
            self.poll(0.0)
            if self.link_age_s() > self.link_config.link_timeout_s:
                raise LinkLost(f"{self.name}: no valid frame from the device for {self.link_age_s():.3f} s")
            sleep(period_s)
        return self._snapshot()

    # ---- lifecycle hooks -------------------------------------------------------------------------------
    def on_refresh(self) -> None:
        """A HEARTBEAT answered: the device's answer frame reports its state as of now.

        Raises:
            LinkLost: if no answer comes within the handshake timeout.
        """
        self._request(self.msg_types.HEARTBEAT, stop=lambda: self._resync)  # a reboot: read re-handshakes

    def on_cleanup(self) -> None:
        self._boot_id = None

    def on_error(self, error: BaseException) -> None:
        self._armed = False
        if self._boot_id is None:
            return
        for _ in range(self.config.disarm_attempts):
            self.send_frame(self.msg_types.DISARM, expects_echo=False)

    # ---- the link --------------------------------------------------------------------------------------
    def send_frame(self, msg_type: int, payload: bytes = b"", *, expects_echo: bool = True) -> int:
        seq = super().send_frame(msg_type, payload, expects_echo=expects_echo)
        self._sent_types[seq] = msg_type
        while len(self._sent_types) > self.link_config.echo_window:
            self._sent_types.popitem(last=False)
        return seq

    def on_frame(self, frame: Frame) -> str | None:
        if frame.msg_type < 0x80:
            return "host_type"  # our own frame: the link loops back
        if frame.msg_type == self.msg_types.IDENT:
            return self._on_ident(frame.payload)
        if frame.msg_type != self.answer_type:
            return "unknown_type"
        if len(frame.payload) != self.answer_size:
            return "malformed"
        if self._boot_id is None:
            return "no_session"
        return self.on_answer(frame.payload)

    def on_answer(self, payload: bytes) -> str | None:
        """Apply one answer frame's payload (its length checked, within a session); like :meth:`on_frame`."""
        raise NotImplementedError

    def unpack_ident(self, payload: bytes) -> tuple[object, int, int]:
        """(identity, echo sequence number, boot id) of an IDENT payload of :attr:`ident_size` bytes."""
        raise NotImplementedError

    # ---- internals -------------------------------------------------------------------------------------
    def _note_answer(self, echo_seq: int, result: int, boot_id: int) -> bool:
        """Record an answer's round trip and result; False (and ``_resync`` set) if the device rebooted."""
        self.stats.note_echo(echo_seq, self.clock())
        if boot_id != self._boot_id:
            self.stats.device_reboots += 1
            self._boot_id = boot_id
            self._armed = False
            self._resync = True
            return False
        self._answers[echo_seq] = result
        while len(self._answers) > 64:
            self._answers.popitem(last=False)
        return True

    def _hello(self) -> None:
        """HELLO, resent every heartbeat period, until IDENT comes.

        Raises:
            LinkLost: if no IDENT comes within the handshake timeout.
        """
        link = self.link_config
        self._boot_id = None
        self.identity = None
        deadline = self.clock() + link.handshake_timeout_s
        while self.identity is None:
            self._hello_seq = self.send_frame(self.msg_types.HELLO)
            wait = min(link.heartbeat_period_s, deadline - self.clock())
            if not self.wait_until(lambda: self.identity is not None, wait) and self.clock() >= deadline:
                hint = ""
                if self.stats.message_rejected["host_type"]:
                    hint = " (the link echoes the host's own frames: a loopback?)"
                raise LinkLost(f"{self.name}: no IDENT answer within {link.handshake_timeout_s} s{hint}")

    def _on_ident(self, payload: bytes) -> str | None:
        if len(payload) != self.ident_size:
            return "malformed"
        identity, echo_seq, boot_id = self.unpack_ident(payload)
        if self._hello_seq is None or echo_seq != self._hello_seq or self.identity is not None:
            return "unexpected_ident"
        self.identity = identity
        self._boot_id = boot_id
        self.stats.note_echo(echo_seq, self.clock())
        return None

    def _request(self, msg_type: IntEnum, body: bytes = b"", *, stop: Callable[[], bool] | None = None) -> int | None:
        """Send an idempotent request, resent every heartbeat period until its answer comes; its result
        (None if ``stop()`` came true first)."""
        link = self.link_config
        deadline = self.clock() + link.handshake_timeout_s
        sent: list[int] = []

        def answered() -> bool:
            return any(seq in self._answers for seq in sent) or (stop is not None and stop())

        while True:
            sent.append(self.send_frame(msg_type, body))
            if self.wait_until(answered, min(link.heartbeat_period_s, deadline - self.clock())):
                return next((self._answers[seq] for seq in sent if seq in self._answers), None)
            if self.clock() >= deadline:
                raise LinkLost(f"{self.name}: no answer to {msg_type.name} within {link.handshake_timeout_s} s")

    def _heartbeat_if_due(self) -> None:
        last = self.stats.last_sent_s
        if last is None or self.clock() - last >= self.link_config.heartbeat_period_s - 1e-9:
            self.send_frame(self.msg_types.HEARTBEAT)
            self.stats.heartbeats_sent += 1

    def _type_name(self, code: int | None) -> str:
        if code is None:
            return "unknown frame"
        try:
            return self.msg_types(code).name
        except ValueError:
            return f"type 0x{code:02X}"
