"""The bridge base: a ros2_control-style lifecycle, link statistics, heartbeats and loss detection.

research/bridges.md section 5 (ros2_control hardware components)::

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE
         ^   <--cleanup--            <--deactivate--
         |
    any state --shutdown--> FINALIZED;   an error in a hook, read or write --on_error--> UNCONFIGURED

* ``configure``: open the transport, identify the device (INACTIVE: communication is up).
* ``activate``: arm the device (ACTIVE: commands accepted). ``read()`` and ``write()`` only here.
* ``deactivate``: put the device in its safe state (stop and hold, amplitude 0, stimulation off).
* ``cleanup``: back to UNCONFIGURED, transport closed if the bridge opened it.
* ``shutdown``: FINALIZED from any state (safe state first if ACTIVE); idempotent.
* An exception in a lifecycle hook or in ``read``/``write`` calls :meth:`Bridge.on_error`, which must put
  the device in its safe state; the bridge then goes to UNCONFIGURED (FINALIZED if ``on_error`` itself
  fails) and the typed error is raised (an ``OSError`` of the transport becomes
  :class:`~bridges.errors.LinkLost`).

There is no background thread: the caller's loop drives the link. Every ``read()`` and ``write()``
receives what has arrived, checks the link (:class:`~bridges.errors.LinkLost` once no valid frame has
come for ``link_timeout_s``) and sends a heartbeat frame when nothing has been sent for
``heartbeat_period_s`` (any frame doubles as a heartbeat), so the loop must call one of them at least
every heartbeat period; a host that stops calling goes silent and the device's own watchdog puts it in
the safe state.

Round-trip times come from sequence numbers the device echoes (the subclass reports them with
:meth:`LinkStatistics.note_echo`); the clock is injected, so the same code runs on ``time.monotonic``
and on the simulated clock of :mod:`bridges.linkdouble`.
"""

from __future__ import annotations

import logging
import math
import time
from abc import ABC, abstractmethod
from collections import Counter, OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum

from bridges.errors import BridgeError, ConfigError, LifecycleError, LinkLost
from bridges.framing import MAX_PAYLOAD_BYTES, SEQ_MODULUS, Frame, FrameDecoder, encode_frame
from bridges.transport import Transport, open_transport

logger = logging.getLogger(__name__)

MAX_DRAIN_READS = 1000
"""Most transport reads one :meth:`Bridge.poll` makes, so a flooding device cannot stall the loop."""


class LifecycleState(StrEnum):
    """Lifecycle states of a bridge (ros2_control's primary states)."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


@dataclass(frozen=True, kw_only=True)
class LinkConfig:
    """Timing of a bridge's link (host side).

    Raises:
        ConfigError: on a non-positive time, or a link timeout not longer than the heartbeat period.
    """

    heartbeat_period_s: float = 0.1
    """Longest time without a frame to the device [s]; a heartbeat frame fills any gap. 10 Hz
    [bridges.md 2 and 3.2: the fish's 10 Hz setpoints double as heartbeat, the arm needs >= 20 Hz (a
    device overrides this)]."""
    link_timeout_s: float = 1.0
    """The link counts as lost (:class:`~bridges.errors.LinkLost`) after this long without a valid frame
    from the device [s]: ten heartbeat periods [choice]."""
    handshake_timeout_s: float = 1.0
    """Longest wait for the device's answer in a lifecycle transition (identity, stop confirmation) [s]
    [choice]."""
    max_payload_bytes: int = MAX_PAYLOAD_BYTES
    """Frame payload limit [bytes] (:data:`bridges.framing.MAX_PAYLOAD_BYTES`)."""
    echo_window: int = 256
    """Most frames awaiting an echoed sequence number at once; older ones count as unanswered."""

    def __post_init__(self):
        for name in ("heartbeat_period_s", "link_timeout_s", "handshake_timeout_s"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"{name} = {value!r} s must be a finite number > 0")
        if self.link_timeout_s <= self.heartbeat_period_s:
            raise ConfigError(
                f"link_timeout_s = {self.link_timeout_s} s must exceed heartbeat_period_s = {self.heartbeat_period_s} s"
            )
        for name, low, high in (("max_payload_bytes", 1, 65535), ("echo_window", 1, SEQ_MODULUS // 2)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ConfigError(f"{name} = {value!r} must be an integer in {low}..{high}")


@dataclass
class LinkStatistics:
    """Counters of one bridge's link since :meth:`Bridge.configure`; times in seconds of the bridge's
    clock."""

    frames_sent: int = 0
    """Frames written to the transport."""
    bytes_sent: int = 0
    """Bytes written (COBS and delimiters included)."""
    heartbeats_sent: int = 0
    """Frames sent only as heartbeats (nothing else was sent for a heartbeat period)."""
    frames_received: int = 0
    """Valid frames received and accepted (framing, then the device layer's checks, e.g. the tag)."""
    bytes_received: int = 0
    """Bytes read from the transport."""
    framing_rejected: Counter = field(default_factory=Counter)
    """Received frames the framing rejected, by reason (:data:`bridges.framing.REJECT_REASONS`)."""
    message_rejected: Counter = field(default_factory=Counter)
    """Well-framed frames the device layer rejected, by reason (e.g. ``"bad_tag"``, ``"replayed"``)."""
    echoes: int = 0
    """Round-trip samples: sent frames whose sequence number came back."""
    frames_unanswered: int = 0
    """Frames awaiting an echo that none answered within the link timeout (or that a later frame's echo
    overtook). Meaningful where the device answers every frame, as the backpack does."""
    rtt_last_s: float = math.nan
    """Latest round-trip time [s]."""
    rtt_min_s: float = math.inf
    """Shortest round-trip time [s]."""
    rtt_max_s: float = 0.0
    """Longest round-trip time [s]."""
    rtt_sum_s: float = 0.0
    """Sum of the round-trip times [s] (for the mean)."""
    device_reboots: int = 0
    """Reboots of the device detected by the bridge (a new boot nonce or boot counter)."""
    last_sent_s: float | None = None
    """Clock time of the last frame sent [s]."""
    last_received_s: float | None = None
    """Clock time of the last valid frame received [s]."""
    _pending: OrderedDict = field(default_factory=OrderedDict, repr=False)

    @property
    def rejected(self) -> Counter:
        """All rejected frames by reason: framing and device layer."""
        return self.framing_rejected + self.message_rejected

    @property
    def rejected_count(self) -> int:
        """Rejected frames, all reasons."""
        return sum(self.framing_rejected.values()) + sum(self.message_rejected.values())

    @property
    def rtt_mean_s(self) -> float:
        """Mean round-trip time [s]; NaN before the first echo."""
        return self.rtt_sum_s / self.echoes if self.echoes else math.nan

    def heartbeat_age_s(self, now_s: float) -> float:
        """Time since the last valid frame from the device [s]; infinite if none came."""
        return math.inf if self.last_received_s is None else now_s - self.last_received_s

    def note_sent(self, seq: int, now_s: float, window: int = 256) -> None:
        """Remember that frame ``seq`` went out at ``now_s`` and awaits an echo."""
        pending = self._pending
        pending.pop(seq, None)
        pending[seq] = now_s
        while len(pending) > window:
            pending.popitem(last=False)
            self.frames_unanswered += 1

    def note_echo(self, seq: int, now_s: float) -> float | None:
        """Record that the device echoed frame ``seq``; return the round-trip time [s], or None if that
        frame was not awaiting an echo (already answered, expired, or never sent). Frames sent before it
        and still waiting count as unanswered: the link keeps order."""
        pending = self._pending
        sent_s = pending.pop(seq, None)
        if sent_s is None:
            return None
        while pending:
            first_seq, first_s = next(iter(pending.items()))
            if first_s > sent_s:
                break
            pending.popitem(last=False)
            self.frames_unanswered += 1
        rtt = now_s - sent_s
        self.echoes += 1
        self.rtt_last_s = rtt
        self.rtt_min_s = min(self.rtt_min_s, rtt)
        self.rtt_max_s = max(self.rtt_max_s, rtt)
        self.rtt_sum_s += rtt
        return rtt

    def expire(self, now_s: float, timeout_s: float) -> None:
        """Count frames that have waited longer than ``timeout_s`` for their echo as unanswered."""
        pending = self._pending
        while pending:
            first_seq, first_s = next(iter(pending.items()))
            if now_s - first_s <= timeout_s:
                break
            pending.popitem(last=False)
            self.frames_unanswered += 1

    def as_dict(self, now_s: float) -> dict[str, object]:
        """The statistics as plain values (for logs and JSON)."""
        return {
            "frames_sent": self.frames_sent,
            "bytes_sent": self.bytes_sent,
            "heartbeats_sent": self.heartbeats_sent,
            "frames_received": self.frames_received,
            "bytes_received": self.bytes_received,
            "frames_rejected": dict(self.rejected),
            "echoes": self.echoes,
            "frames_unanswered": self.frames_unanswered,
            "rtt_mean_s": self.rtt_mean_s,
            "rtt_min_s": self.rtt_min_s if self.echoes else math.nan,
            "rtt_max_s": self.rtt_max_s if self.echoes else math.nan,
            "heartbeat_age_s": self.heartbeat_age_s(now_s),
            "device_reboots": self.device_reboots,
        }

    def summary(self, now_s: float) -> str:
        """Two lines for a person: traffic, then timing."""
        rejected = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())) or "none"
        if self.echoes:
            rtt = (
                f"round trip {self.rtt_mean_s * 1e3:.3f} ms mean ({self.rtt_min_s * 1e3:.3f}-"
                f"{self.rtt_max_s * 1e3:.3f} ms, {self.echoes} echoes)"
            )
        else:
            rtt = "round trip: no echo yet"
        return (
            f"frames sent {self.frames_sent} ({self.heartbeats_sent} heartbeats, {self.bytes_sent} B), "
            f"received {self.frames_received} ({self.bytes_received} B), rejected: {rejected}\n"
            f"{rtt}, {self.frames_unanswered} unanswered; last valid frame "
            f"{self.heartbeat_age_s(now_s):.3f} s ago; {self.device_reboots} device reboots"
        )


TransportSource = Transport | Callable[[], Transport] | str
"""What a bridge talks through: an open transport (the caller owns it), a URL, or a function that opens
one (the bridge owns those: it opens them in :meth:`Bridge.configure` and closes them on cleanup,
shutdown and errors)."""


class Bridge(ABC):
    """Host side of one device: lifecycle, framing, heartbeats, loss detection, link statistics.

    A device bridge implements the hooks: :meth:`state_interfaces`, :meth:`command_interfaces`,
    :meth:`on_frame` (validate and apply one received frame), :meth:`heartbeat_frame`, :meth:`on_read`,
    :meth:`on_write`, and optionally :meth:`on_configure`, :meth:`on_activate`, :meth:`on_deactivate`,
    :meth:`on_cleanup`, :meth:`on_shutdown` and :meth:`on_error` (the safe state). Inside the hooks it
    uses :meth:`send_frame`, :meth:`poll` and :meth:`wait_until`.

    Use it as a context manager (``with Bridge(...) as b``: configure and activate on entry, shutdown on
    exit, even on an exception) or call the transitions yourself.

    Args:
        transport: see :data:`TransportSource`.
        link: link timing; :class:`LinkConfig` defaults.
        clock: monotonic time source [s]; ``time.monotonic``, or a simulated clock in tests.
        name: how messages name this link (default: the device name and the URL or transport).
    """

    device_name = "device"
    """Short name of the device kind, used in messages."""

    def __init__(
        self,
        transport: TransportSource,
        *,
        link: LinkConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        name: str | None = None,
    ):
        self.transport: Transport | None = None
        """The open transport, or None while the bridge owns none."""
        if isinstance(transport, str):
            url = transport
            self._transport_factory = lambda: open_transport(url)
            self._owns_transport, label = True, url
        elif isinstance(transport, Transport):
            self._transport_factory = None
            self._owns_transport, label = False, repr(transport)
            self.transport = transport
        elif callable(transport):
            self._transport_factory = transport
            self._owns_transport, label = True, getattr(transport, "__name__", "transport")
        else:
            raise TypeError(f"transport must be a Transport, a URL or a function returning one, got {transport!r}")
        self.link_config = link if link is not None else LinkConfig()
        self.clock = clock
        self.name = name if name is not None else f"{self.device_name} at {label}"
        self.stats = LinkStatistics()
        """Link statistics since the last :meth:`configure`."""
        self.last_error: BaseException | None = None
        """The error that last sent the bridge through :meth:`on_error`, or None."""
        self._state = LifecycleState.UNCONFIGURED
        self._decoder = FrameDecoder(max_payload_bytes=self.link_config.max_payload_bytes)
        self._next_seq = 0
        self._link_since_s = 0.0

    # ---- public: state and lifecycle -------------------------------------------------------------------
    @property
    def state(self) -> LifecycleState:
        """Current lifecycle state."""
        return self._state

    def configure(self) -> None:
        """UNCONFIGURED -> INACTIVE: open the transport (if the bridge owns it) and run
        :meth:`on_configure` (identify the device). Resets the link statistics.

        Raises:
            LifecycleError: from any other state.
            BridgeError: whatever :meth:`on_configure` raises (typically LinkLost: no answer), after
                :meth:`on_error`.
        """
        self._require("configure", LifecycleState.UNCONFIGURED)

        def action():
            if self._owns_transport:
                self.transport = self._transport_factory()
            self._decoder = FrameDecoder(max_payload_bytes=self.link_config.max_payload_bytes)
            self.stats = LinkStatistics(framing_rejected=self._decoder.rejected)
            self._next_seq = 0
            self._link_since_s = self.clock()
            self.on_configure()

        self._run("configure", action, LifecycleState.INACTIVE)

    def activate(self) -> None:
        """INACTIVE -> ACTIVE: run :meth:`on_activate` (arm the device); the link timeout restarts.

        Raises:
            LifecycleError: from any other state.
        """
        self._require("activate", LifecycleState.INACTIVE)

        def action():
            self._link_since_s = self.clock()
            self.on_activate()

        self._run("activate", action, LifecycleState.ACTIVE)

    def deactivate(self) -> None:
        """ACTIVE -> INACTIVE: run :meth:`on_deactivate` (the device's safe state).

        Raises:
            LifecycleError: from any other state.
        """
        self._require("deactivate", LifecycleState.ACTIVE)
        self._run("deactivate", self.on_deactivate, LifecycleState.INACTIVE)

    def cleanup(self) -> None:
        """INACTIVE -> UNCONFIGURED: run :meth:`on_cleanup`, close the transport if the bridge owns it.

        Raises:
            LifecycleError: from any other state.
        """
        self._require("cleanup", LifecycleState.INACTIVE)
        self._run("cleanup", self.on_cleanup, LifecycleState.UNCONFIGURED)
        self._close_owned()

    def shutdown(self) -> None:
        """Any state -> FINALIZED: the safe state first if ACTIVE, then :meth:`on_shutdown`; the owned
        transport is closed. Does nothing once FINALIZED."""
        if self._state is LifecycleState.FINALIZED:
            return
        was = self._state

        def action():
            if was is LifecycleState.ACTIVE:
                self.on_deactivate()
            if was is not LifecycleState.UNCONFIGURED:
                self.on_shutdown()

        try:
            self._run("shutdown", action, LifecycleState.FINALIZED)
        finally:
            self._state = LifecycleState.FINALIZED
            self._close_owned()

    def read(self, *, refresh: bool = False) -> dict[str, object]:
        """Service the link and return the device's state interfaces (name -> value).

        Args:
            refresh: first ask the device for its state and wait for the answer (:meth:`on_refresh`, one
                round trip), so that the values are as of now rather than as of the device's last answer
                (a control loop that samples the device once per period).

        Raises:
            LifecycleError: unless ACTIVE.
            LinkLost, DeviceFault, ...: after :meth:`on_error` has put the device in its safe state.
        """
        self._require("read", LifecycleState.ACTIVE)
        try:
            self._service()
            if refresh:
                self.on_refresh()
            return self.on_read()
        except BaseException as exc:
            typed = self._fail(exc)
            if typed is exc:
                raise
            raise typed from exc

    def write(self, command: Mapping[str, object]) -> None:
        """Send a command (command-interface name -> value) after servicing the link.

        Raises:
            LifecycleError: unless ACTIVE.
            LimitViolation, LinkLost, ...: after :meth:`on_error` has put the device in its safe state.
        """
        self._require("write", LifecycleState.ACTIVE)
        try:
            self._service()
            self.on_write(command)
        except BaseException as exc:
            typed = self._fail(exc)
            if typed is exc:
                raise
            raise typed from exc

    def __enter__(self):
        self.configure()
        self.activate()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.shutdown()

    # ---- for subclasses --------------------------------------------------------------------------------
    def send_frame(self, msg_type: int, payload: bytes = b"", *, expects_echo: bool = True) -> int:
        """Frame and send one message; return its sequence number.

        Args:
            msg_type: message type byte.
            payload: message fields.
            expects_echo: the device will echo this sequence number (a round-trip sample).

        Raises:
            LinkLost: if there is no open transport or the transport fails.
        """
        if self.transport is None:
            raise LinkLost(f"{self.name}: no open transport")
        seq = self._next_seq
        self._next_seq = (seq + 1) % SEQ_MODULUS
        data = encode_frame(seq, msg_type, payload, max_payload_bytes=self.link_config.max_payload_bytes)
        self.transport.send(data)
        now = self.clock()
        self.stats.frames_sent += 1
        self.stats.bytes_sent += len(data)
        self.stats.last_sent_s = now
        if expects_echo:
            self.stats.note_sent(seq, now, self.link_config.echo_window)
        return seq

    def poll(self, timeout_s: float = 0.0) -> int:
        """Read what has arrived (waiting up to ``timeout_s`` [s] for the first bytes), decode it and
        pass every frame to :meth:`on_frame`; return the number of frames accepted."""
        if self.transport is None:
            raise LinkLost(f"{self.name}: no open transport")
        accepted = 0
        data = self.transport.receive(timeout_s)
        reads = 0
        while data:
            self.stats.bytes_received += len(data)
            frames = self._decoder.feed(data)
            if self.transport.datagram:
                self._decoder.flush()
            for frame in frames:
                reason = self.on_frame(frame)
                if reason is None:
                    accepted += 1
                    self.stats.frames_received += 1
                    self.stats.last_received_s = self.clock()
                else:
                    self.stats.message_rejected[reason] += 1
            reads += 1
            if reads >= MAX_DRAIN_READS:
                break
            data = self.transport.receive(0.0)
        return accepted

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Poll until ``predicate()`` holds or ``timeout_s`` [s] has passed; return whether it holds."""
        deadline = self.clock() + timeout_s
        while not predicate():
            remaining = deadline - self.clock()
            if remaining <= 0.0:
                return False
            self.poll(remaining)
        return True

    def link_age_s(self) -> float:
        """Time since the last valid frame from the device, or since the link was (re)started [s]."""
        last = self.stats.last_received_s
        since = self._link_since_s if last is None else max(last, self._link_since_s)
        return self.clock() - since

    # ---- hooks -----------------------------------------------------------------------------------------
    @abstractmethod
    def state_interfaces(self) -> tuple[str, ...]:
        """Names of the values :meth:`read` returns, ``"<component>/<quantity>"``."""

    @abstractmethod
    def command_interfaces(self) -> tuple[str, ...]:
        """Names of the commands :meth:`write` accepts."""

    @abstractmethod
    def on_frame(self, frame: Frame) -> str | None:
        """Check and apply one well-framed frame from the device.

        Returns:
            None if the frame is valid and accepted (it refreshes the link timeout); otherwise the reason
            it is rejected, counted in :attr:`LinkStatistics.message_rejected`.

        May raise (e.g. :class:`~bridges.errors.DeviceFault`); inside :meth:`read` or :meth:`write` that
        goes through :meth:`on_error`.
        """

    @abstractmethod
    def heartbeat_frame(self) -> tuple[int, bytes]:
        """``(msg_type, payload)`` of a heartbeat frame."""

    @abstractmethod
    def on_read(self) -> dict[str, object]:
        """The state interfaces' current values."""

    @abstractmethod
    def on_write(self, command: Mapping[str, object]) -> None:
        """Validate and send a command; raise :class:`~bridges.errors.LimitViolation` for a value over a
        limit (never clamp)."""

    def on_refresh(self) -> None:
        """Ask the device for its state and wait for the answer (``read(refresh=True)``)."""
        raise NotImplementedError(f"{type(self).__name__} cannot refresh its state on request")

    def on_configure(self) -> None:  # noqa: B027 - an optional hook: doing nothing is its default
        """Identify the device (called with the transport open)."""

    def on_activate(self) -> None:  # noqa: B027 - an optional hook: doing nothing is its default
        """Arm the device."""

    def on_deactivate(self) -> None:  # noqa: B027 - an optional hook: doing nothing is its default
        """Put the device in its safe state and confirm it."""

    def on_cleanup(self) -> None:  # noqa: B027 - an optional hook: doing nothing is its default
        """Release what :meth:`on_configure` set up."""

    def on_shutdown(self) -> None:  # noqa: B027 - an optional hook: doing nothing is its default
        """Last words to the device before the transport closes."""

    def on_error(self, error: BaseException) -> None:  # noqa: B027 - an optional hook: doing nothing is its default
        """Put the device in its safe state after ``error``; best effort, must not wait long. The
        default does nothing: a device bridge overrides it."""

    # ---- internals -------------------------------------------------------------------------------------
    def _require(self, action: str, *states: LifecycleState) -> None:
        if self._state not in states:
            allowed = " or ".join(s.value for s in states)
            raise LifecycleError(f"{self.name}: cannot {action} in state {self._state.value} (only from {allowed})")

    def _run(self, action: str, fn: Callable[[], None], target: LifecycleState) -> None:
        try:
            fn()
        except BaseException as exc:
            typed = self._fail(exc)
            if typed is exc:
                raise
            raise typed from exc
        self._state = target

    def _service(self) -> None:
        config = self.link_config
        self.poll(0.0)
        now = self.clock()
        self.stats.expire(now, config.link_timeout_s)
        age = self.link_age_s()
        if age > config.link_timeout_s:
            raise LinkLost(
                f"{self.name}: no valid frame from the device for {age:.3f} s (link_timeout_s = "
                f"{config.link_timeout_s} s)"
            )
        last = self.stats.last_sent_s
        if last is None or now - last >= config.heartbeat_period_s - 1e-9:  # 1e-9 s: float sums of steps
            msg_type, payload = self.heartbeat_frame()
            self.send_frame(msg_type, payload)
            self.stats.heartbeats_sent += 1

    def _fail(self, exc: BaseException) -> BaseException:
        typed = exc
        if isinstance(exc, OSError) and not isinstance(exc, BridgeError):
            typed = LinkLost(f"{self.name}: transport failed: {exc}")
        self.last_error = typed
        try:
            if self.transport is not None:
                self.on_error(typed)
        except Exception as err:
            logger.exception("%s: on_error could not reach the safe state", self.name)
            typed.add_note(f"on_error could not reach the safe state ({err!r}); the bridge is finalized")
            self._state = LifecycleState.FINALIZED
        else:
            if self._state is not LifecycleState.FINALIZED:
                self._state = LifecycleState.UNCONFIGURED
        self._close_owned()
        return typed

    def _close_owned(self) -> None:
        if self._owns_transport and self.transport is not None:
            try:
                self.transport.close()
            finally:
                self.transport = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, state={self._state.value})"
