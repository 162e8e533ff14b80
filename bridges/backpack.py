"""Host side of the cockroach's stimulator backpack: authenticated stimulus trains over UDP.

The backpack carries an Intan RHS2116-class stimulator behind a Wi-Fi board (research/bridges.md 4).
The host sends self-contained, bounded commands: ``STIM_TRAIN`` (one biphasic pulse train on one
electrode pair, which ends by itself) and ``STOP``. Every command is authenticated (HMAC-SHA256 over the
device's boot nonce, a monotonic sequence number and the command bytes, :mod:`bridges.auth`), and every
command is checked against the safety limits of :class:`~bridges.stim_limits.StimLimits` twice: here
before it is sent, and again, independently, by the device (:mod:`bridges.emulators.backpack` emulates
that firmware). A command over a limit raises :class:`~bridges.errors.LimitViolation` naming the limit;
nothing is clamped. The limits and the train encoding are :mod:`bridges.stim_limits` (re-exported here).

Wire format (docs/bridges.md has it byte by byte): the frames of :mod:`bridges.framing`, one per UDP
datagram, with the message types of :class:`MsgType` and the bodies of the ``*_BODY`` structs below.

Example::

    key = load_backpack_key()                      # SOFTSIM_BACKPACK_KEY_FILE or SOFTSIM_BACKPACK_KEY
    with BackpackBridge("udp://192.168.4.1:5005", key) as backpack:
        backpack.stimulate(StimTrain(channel=0, amplitude_ua=100, phase_width_us=200,
                                     frequency_hz=50, train_length_s=0.5))
        while True:
            state = backpack.read()                # at least every heartbeat period (0.1 s)
            ...
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum

from bridges.auth import load_key, seal, unseal
from bridges.errors import AuthError, BridgeError, ConfigError, DeviceFault, LifecycleError, LinkLost
from bridges.framing import PROTOCOL_VERSION, Frame
from bridges.lifecycle import Bridge, LinkConfig, TransportSource

# The limits and the train encoding live in bridges.stim_limits; the names below are re-exported.
from bridges.stim_limits import HARD_AMPLITUDE_CEILING_UA as HARD_AMPLITUDE_CEILING_UA
from bridges.stim_limits import HARD_TRAIN_LENGTH_CEILING_S as HARD_TRAIN_LENGTH_CEILING_S
from bridges.stim_limits import PHASE_WIDTH_CEILING_US as PHASE_WIDTH_CEILING_US
from bridges.stim_limits import RHS2116_MAX_CODE as RHS2116_MAX_CODE
from bridges.stim_limits import RHS2116_STEP_SIZES_NA as RHS2116_STEP_SIZES_NA
from bridges.stim_limits import STIM_TRAIN_BODY as STIM_TRAIN_BODY
from bridges.stim_limits import (
    EncodedTrain,
    StimLimits,
    StimTrain,
    TrainHistory,
    encode_train,
)
from bridges.stim_limits import Polarity as Polarity

KEY_FILE_VARIABLE = "SOFTSIM_BACKPACK_KEY_FILE"
"""Environment variable naming the file that holds the backpack's key (hex)."""

KEY_VARIABLE = "SOFTSIM_BACKPACK_KEY"
"""Environment variable holding the backpack's key as hex (used when no key file is named)."""


# ---- wire format ---------------------------------------------------------------------------------------
class MsgType(IntEnum):
    """Message types of the backpack link. Host to device below 0x80, device to host from 0x80."""

    HELLO = 0x01
    """Host asks for the device's identity. Not authenticated; body: ``challenge[8]``."""
    HEARTBEAT = 0x10
    """Host keeps the link alive (authenticated, empty body); answered by STATUS."""
    STIM_TRAIN = 0x11
    """Host starts one stimulus train (authenticated, :data:`STIM_TRAIN_BODY`); answered by ACK."""
    STOP = 0x12
    """Host stops stimulation at once (authenticated, empty body); answered by ACK."""
    IDENT = 0x81
    """Device identity and boot nonce, answering HELLO (authenticated, :data:`IDENT_BODY`)."""
    STATUS = 0x90
    """Device state, answering HEARTBEAT (authenticated, :data:`STATUS_BODY`)."""
    ACK = 0x91
    """Accept or reject one host message, with the reason (authenticated, :data:`ACK_BODY`)."""


HOST_AUTHENTICATED_TYPES = frozenset({MsgType.HEARTBEAT, MsgType.STIM_TRAIN, MsgType.STOP})
"""Host messages that carry a boot nonce, sequence number and tag."""

DEVICE_TYPES = frozenset({MsgType.IDENT, MsgType.STATUS, MsgType.ACK})
"""Device messages (all authenticated)."""


class Result(IntEnum):
    """The device's verdict on a host message (ACK ``result``); ``reason`` is the name in logs and in
    :class:`~bridges.errors.LimitViolation`. Codes from 16 are limits, in the order they are checked."""

    ACCEPTED = 0
    MALFORMED = 1
    """Wrong body length or an undefined field value (e.g. polarity 2)."""
    UNSIGNED = 2
    """Too short to carry boot nonce, sequence number and tag."""
    BAD_TAG = 3
    """The tag does not match (wrong key, altered bytes)."""
    STALE_NONCE = 4
    """Signed for another boot of the device (before a reboot)."""
    REPLAYED = 5
    """Sequence number not above the last accepted one of this boot."""
    UNKNOWN_TYPE = 6
    """Not a host message type."""
    DEVICE_FAULT = 7
    """The device has a fault; no stimulation until it reboots."""
    CHANNEL = 16
    AMPLITUDE = 17
    AMPLITUDE_STEP = 18
    PHASE_WIDTH = 19
    CHARGE_BALANCE = 20
    PHASE_CHARGE = 21
    FREQUENCY = 22
    PULSE_PERIOD = 23
    TRAIN_LENGTH = 24
    TRAIN_ACTIVE = 25
    REST = 26
    DUTY_BUDGET = 27

    @property
    def reason(self) -> str:
        """Lower-case name, e.g. ``"duty_budget"``."""
        return _REASONS[self]


_REASONS = {r: r.name.lower() for r in Result}

LIMIT_ORDER = tuple(r.reason for r in Result if r >= 16)
"""Limit names in the order both sides check them; the first one violated is reported."""


class Fault(IntEnum):
    """Fault a device reports; any but NONE stops stimulation until the device reboots."""

    NONE = 0
    COMPLIANCE = 1
    """The electrode voltage hit the compliance limit (about +-7 V, bridges.md 4.1)."""
    HARDWARE = 2
    """Another hardware fault (supply, stimulator chip)."""


STATUS_STIMULATING = 0x01
"""STATUS ``flags`` bit: a train is running."""

NO_CHANNEL = 0xFF
"""STATUS ``channel`` when no train runs."""

CHALLENGE_BYTES = 8
"""Length of the HELLO challenge that IDENT echoes (freshness of the identity)."""

HELLO_BODY = struct.Struct("<8s")
"""HELLO: challenge[8] (random per handshake)."""
IDENT_BODY = struct.Struct("<8sIBBBIHB")
"""IDENT: challenge[8], device_id u32, firmware major u8, minor u8, channel_count u8, last_host_seq u32
(highest host sequence number accepted in this boot), echo_seq u16 (frame seq of the HELLO), fault u8."""
STATUS_BODY = struct.Struct("<HBBBHIII")
"""STATUS: echo_seq u16 (frame seq of the HEARTBEAT), flags u8 (:data:`STATUS_STIMULATING`), fault u8,
channel u8 (:data:`NO_CHANNEL` if none), train_id u16, trains_delivered u32, commands_rejected u32
(both since boot), uptime_ms u32 (since boot)."""
ACK_BODY = struct.Struct("<HBIBH")
"""ACK: echo_seq u16 (frame seq of the message), echo_type u8, echo_auth_seq u32 (0 if unreadable),
result u8 (:class:`Result`), train_id u16 (of a STIM_TRAIN, else 0)."""


# ---- the bridge ----------------------------------------------------------------------------------------
def load_backpack_key(*, key_file=None, environ=None) -> bytes:
    """The backpack's key: ``key_file`` (``--key-file``), else :data:`KEY_FILE_VARIABLE`, else
    :data:`KEY_VARIABLE` (hex, 16-64 bytes; generate one with ``python -c "import secrets;
    print(secrets.token_hex(32))"``).

    Raises:
        ConfigError: one line naming the setting, if none is set, the file is missing, or the key is
            malformed.
    """
    return load_key(key_file=key_file, file_variable=KEY_FILE_VARIABLE, key_variable=KEY_VARIABLE, environ=environ)


def _default_link() -> LinkConfig:
    return LinkConfig(heartbeat_period_s=0.1, link_timeout_s=1.0, handshake_timeout_s=1.0)


@dataclass(frozen=True, kw_only=True)
class BackpackConfig:
    """Host-side settings of the backpack bridge."""

    limits: StimLimits = field(default_factory=StimLimits)
    """Limits the host checks before sending (the device checks its own again)."""
    link: LinkConfig = field(default_factory=_default_link)
    """Link timing: 10 Hz heartbeats (bridges.md 4.3 asks 2-5 Hz STATUS; 10 Hz keeps the device's
    0.15 s watchdog fed) [choice], link lost after 1 s without a valid frame [choice]."""
    stop_attempts: int = 3
    """STOP frames :meth:`BackpackBridge.on_error` sends without waiting (UDP may lose one) [choice]."""

    def __post_init__(self):
        if isinstance(self.stop_attempts, bool) or not isinstance(self.stop_attempts, int) or self.stop_attempts < 1:
            raise ConfigError(f"stop_attempts = {self.stop_attempts!r} must be an integer >= 1")


@dataclass(frozen=True)
class DeviceIdentity:
    """What IDENT tells about the backpack."""

    device_id: int
    firmware_version: tuple[int, int]
    channel_count: int
    boot_nonce: int
    fault: Fault

    def describe(self) -> str:
        """One line for a person."""
        return (
            f"device 0x{self.device_id:08X}, firmware {self.firmware_version[0]}.{self.firmware_version[1]}, "
            f"{self.channel_count} channels, boot nonce 0x{self.boot_nonce:08X}, fault {self.fault.name.lower()}"
        )


class BackpackBridge(Bridge):
    """Host bridge of the stimulator backpack.

    Command interfaces (``write``): ``"stim/train"`` (a :class:`StimTrain`) and ``"stim/stop"`` (true).
    State interfaces (``read``): see :meth:`state_interfaces`.

    * ``configure``: HELLO -> IDENT handshake (device identity, boot nonce, last accepted sequence).
    * ``activate``: a fresh handshake (the device may have rebooted while inactive).
    * ``deactivate``: STOP, confirmed by ACK (resent every heartbeat period, :class:`LinkLost` if no
      ACK within the handshake timeout).
    * ``on_error``: :attr:`BackpackConfig.stop_attempts` STOPs without waiting; the device's own
      watchdog ends stimulation anyway once the host's frames stop.
    * A device reboot (an authentic frame under a new boot nonce, or a rejection as stale) makes the
      bridge re-handshake at the next read or write and count the reboot; a train cut by the reboot is
      not resent.
    * A lost STIM_TRAIN is not resent either: a stimulus delivered late is worse than none. ``read()``
      reports which trains the device acknowledged.
    * A device fault (STATUS or IDENT) raises :class:`~bridges.errors.DeviceFault`.

    Args:
        transport: URL (``udp://host:port``), open transport or factory (see
            :data:`~bridges.lifecycle.TransportSource`).
        key: the device's HMAC key (:func:`load_backpack_key`); never from code.
        config: limits and link timing.
        clock: monotonic time source [s].
        challenge: source of random HELLO challenges, ``n -> bytes`` (``os.urandom``; seeded in tests).
        name: how messages name this link.
    """

    device_name = "backpack"

    def __init__(
        self,
        transport: TransportSource,
        key: bytes,
        *,
        config: BackpackConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        challenge: Callable[[int], bytes] = os.urandom,
        name: str | None = None,
    ):
        self.config = config if config is not None else BackpackConfig()
        super().__init__(transport, link=self.config.link, clock=clock, name=name)
        if not isinstance(key, bytes | bytearray) or not key:
            raise ConfigError("the backpack key must be non-empty bytes (see load_backpack_key)")
        self._key = bytes(key)
        self._challenge_source = challenge
        self.history = TrainHistory(self.config.limits)
        """Trains sent, for the host-side rest and duty checks."""
        self.identity: DeviceIdentity | None = None
        """The device's identity from the last handshake."""
        self._nonce: int | None = None
        self._auth_seq = 0
        self._device_seq = 0
        self._challenge: bytes | None = None
        self._rehandshake = False
        self._stop_acked_seq: int | None = None
        self._next_train_id = 1
        self.last_train_id: int | None = None
        """Id of the last train sent."""
        self._status: tuple | None = None
        self.trains_acked = 0
        """Trains the device accepted."""
        self.trains_rejected = 0
        """Trains the device rejected."""
        self.last_rejection: tuple[int, str] | None = None
        """(train_id, reason) of the device's last rejection of a train."""

    # ---- interfaces ------------------------------------------------------------------------------------
    def state_interfaces(self) -> tuple[str, ...]:
        """``stim/active`` (bool), ``stim/channel`` (int, -1 if none), ``stim/train_id``,
        ``stim/trains_acked``, ``stim/trains_rejected``, ``stim/last_rejection`` (reason or None),
        ``device/boot_nonce``, ``device/fault`` (name), ``device/reboots``, ``link/rtt_s`` (latest
        round trip [s]), ``link/heartbeat_age_s`` (since the last valid device frame [s])."""
        return (
            "stim/active",
            "stim/channel",
            "stim/train_id",
            "stim/trains_acked",
            "stim/trains_rejected",
            "stim/last_rejection",
            "device/boot_nonce",
            "device/fault",
            "device/reboots",
            "link/rtt_s",
            "link/heartbeat_age_s",
        )

    def command_interfaces(self) -> tuple[str, ...]:
        """``stim/train`` (a :class:`StimTrain`) and ``stim/stop`` (true)."""
        return ("stim/train", "stim/stop")

    def stimulate(self, train: StimTrain) -> int:
        """``write({"stim/train": train})``; return the train id the device will report."""
        self.write({"stim/train": train})
        return self.last_train_id

    def stop(self) -> None:
        """``write({"stim/stop": True})``: stop stimulation now (not waiting for the ACK)."""
        self.write({"stim/stop": True})

    def check(self, train: StimTrain) -> EncodedTrain:
        """Check ``train`` against every host-side limit now, without sending it or changing state.

        Raises:
            LimitViolation: naming the first limit violated.
            LifecycleError: before the first handshake (the channel count comes from the device).
        """
        if self.identity is None:
            raise LifecycleError(f"{self.name}: configure the bridge first (the device gives its channel count)")
        encoded = encode_train(train, self.config.limits, channel_count=self.identity.channel_count)
        self.history.check(encoded, self.clock())
        return encoded

    # ---- lifecycle hooks -------------------------------------------------------------------------------
    def on_configure(self) -> None:
        self._nonce = None
        self._auth_seq = 0
        self._device_seq = 0
        self._status = None
        self._handshake()

    def on_activate(self) -> None:
        self._handshake()

    def on_deactivate(self) -> None:
        link = self.link_config
        deadline = self.clock() + link.handshake_timeout_s
        self._stop_acked_seq = None
        while True:
            seq = self._send_stop()
            self.wait_until(
                lambda: self._stop_acked_seq is not None, min(link.heartbeat_period_s, deadline - self.clock())
            )
            if self._stop_acked_seq is not None:
                return
            if self.clock() >= deadline:
                raise LinkLost(f"{self.name}: STOP (frame {seq}) not acknowledged within {link.handshake_timeout_s} s")

    def on_cleanup(self) -> None:
        self._nonce = None

    def on_error(self, error: BaseException) -> None:
        if self._nonce is None:
            return
        for _ in range(self.config.stop_attempts):
            self._send_stop()

    # ---- the link --------------------------------------------------------------------------------------
    def heartbeat_frame(self) -> tuple[int, bytes]:
        return MsgType.HEARTBEAT, self._seal(MsgType.HEARTBEAT)

    def on_frame(self, frame: Frame) -> str | None:
        try:
            msg_type = MsgType(frame.msg_type)
        except ValueError:
            return "unknown_type"
        if msg_type not in DEVICE_TYPES:
            return "unknown_type"
        try:
            nonce, seq, body = unseal(self._key, frame.version, frame.msg_type, frame.payload)
        except AuthError as err:
            return err.reason
        if msg_type is MsgType.IDENT:
            return self._on_ident(nonce, seq, body)
        if self._nonce is None:
            return "no_session"
        if nonce != self._nonce:
            self._rehandshake = True  # authentic, but from another boot: the device has rebooted
            return "other_boot"
        if seq <= self._device_seq:
            return "replayed"
        now = self.clock()
        if msg_type is MsgType.STATUS:
            if len(body) != STATUS_BODY.size:
                return "malformed"
            self._device_seq = seq
            status = STATUS_BODY.unpack(body)
            self._status = status
            self.stats.note_echo(status[0], now)
            if status[2] != Fault.NONE:
                raise DeviceFault(f"{self.name}: the device reports a {_fault_name(status[2])} fault")
            return None
        if len(body) != ACK_BODY.size:
            return "malformed"
        self._device_seq = seq
        echo_seq, echo_type, echo_auth_seq, result, train_id = ACK_BODY.unpack(body)
        self.stats.note_echo(echo_seq, now)
        self._on_ack(echo_type, echo_auth_seq, result, train_id)
        return None

    def on_read(self) -> dict[str, object]:
        self._ensure_session()
        status = self._status
        active = bool(status and status[1] & STATUS_STIMULATING)
        return {
            "stim/active": active,
            "stim/channel": status[3] if active else -1,
            "stim/train_id": status[4] if active else 0,
            "stim/trains_acked": self.trains_acked,
            "stim/trains_rejected": self.trains_rejected,
            "stim/last_rejection": self.last_rejection[1] if self.last_rejection else None,
            "device/boot_nonce": self._nonce,
            "device/fault": _fault_name(status[2]) if status else "none",
            "device/reboots": self.stats.device_reboots,
            "link/rtt_s": self.stats.rtt_last_s,
            "link/heartbeat_age_s": self.stats.heartbeat_age_s(self.clock()),
        }

    def on_write(self, command: Mapping[str, object]) -> None:
        unknown = set(command) - set(self.command_interfaces())
        if unknown:
            raise ValueError(
                f"unknown command interfaces {sorted(unknown)}; the backpack's are {self.command_interfaces()}"
            )
        self._ensure_session()
        if command.get("stim/stop"):
            self._send_stop()
        train = command.get("stim/train")
        if train is not None:
            if not isinstance(train, StimTrain):
                raise ValueError(f"stim/train must be a StimTrain, got {type(train).__name__}")
            encoded = self.check(train)
            train_id = self._next_train_id
            self._next_train_id = train_id % 0xFFFF + 1
            self.send_frame(MsgType.STIM_TRAIN, self._seal(MsgType.STIM_TRAIN, encoded.body(train_id)))
            self.history.add(train_id, encoded.channel, self.clock(), encoded.train_length_s)
            self.last_train_id = train_id

    # ---- internals -------------------------------------------------------------------------------------
    def _seal(self, msg_type: MsgType, body: bytes = b"") -> bytes:
        if self._nonce is None:
            raise LinkLost(f"{self.name}: no session with the device (no boot nonce)")
        if self._auth_seq >= 0xFFFFFFFF:
            raise BridgeError(f"{self.name}: authentication sequence exhausted; reboot the device")
        self._auth_seq += 1
        return seal(self._key, PROTOCOL_VERSION, msg_type, self._nonce, self._auth_seq, body)

    def _send_stop(self) -> int:
        self.history.stop(self.clock())
        return self.send_frame(MsgType.STOP, self._seal(MsgType.STOP))

    def _ensure_session(self) -> None:
        if self._rehandshake:
            self._handshake()

    def _handshake(self) -> None:
        link = self.link_config
        challenge = bytes(self._challenge_source(CHALLENGE_BYTES))
        if len(challenge) != CHALLENGE_BYTES:
            raise ConfigError(f"challenge source gave {len(challenge)} bytes, {CHALLENGE_BYTES} needed")
        self._challenge = challenge
        deadline = self.clock() + link.handshake_timeout_s
        while self._challenge is not None:
            self.send_frame(MsgType.HELLO, HELLO_BODY.pack(challenge))
            wait = min(link.heartbeat_period_s, deadline - self.clock())
            if not self.wait_until(lambda: self._challenge is None, wait) and self.clock() >= deadline:
                self._challenge = None
                refused = getattr(self.transport, "refused_count", 0)
                hint = " (nothing listens there: connection refused)" if refused else ""
                raise LinkLost(f"{self.name}: no IDENT answer within {link.handshake_timeout_s} s{hint}")
        self._rehandshake = False
        if self.identity.fault != Fault.NONE:
            raise DeviceFault(f"{self.name}: the device reports a {self.identity.fault.name.lower()} fault")

    def _on_ident(self, nonce: int, seq: int, body: bytes) -> str | None:
        if len(body) != IDENT_BODY.size:
            return "malformed"
        challenge, device_id, major, minor, channels, last_host_seq, echo_seq, fault = IDENT_BODY.unpack(body)
        if self._challenge is None or challenge != self._challenge:
            return "unexpected_ident"
        if self._nonce is not None and nonce != self._nonce:
            self.stats.device_reboots += 1
            self.history.stop(self.clock())  # the reboot ended whatever ran
        if nonce != self._nonce:
            self._auth_seq = last_host_seq
        else:
            self._auth_seq = max(self._auth_seq, last_host_seq)
        self._nonce = nonce
        self._device_seq = seq
        self._challenge = None
        self._status = None
        try:
            fault_code = Fault(fault)
        except ValueError:
            fault_code = Fault.HARDWARE
        self.identity = DeviceIdentity(device_id, (major, minor), channels, nonce, fault_code)
        self.stats.note_echo(echo_seq, self.clock())
        return None

    def _on_ack(self, echo_type: int, echo_auth_seq: int, result: int, train_id: int) -> None:
        if result in (Result.STALE_NONCE, Result.REPLAYED):
            self._rehandshake = True
        if echo_type == MsgType.STOP and result == Result.ACCEPTED:
            self._stop_acked_seq = echo_auth_seq
        if echo_type == MsgType.STIM_TRAIN:
            if result == Result.ACCEPTED:
                self.trains_acked += 1
            else:
                self.trains_rejected += 1
                self.last_rejection = (train_id, _result_name(result))
                self.history.discard(train_id)


def _fault_name(code: int) -> str:
    try:
        return Fault(code).name.lower()
    except ValueError:
        return f"unknown ({code})"


def _result_name(code: int) -> str:
    try:
        return Result(code).reason
    except ValueError:
        return f"unknown ({code})"
