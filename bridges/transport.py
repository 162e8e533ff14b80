"""Transports: how a bridge's bytes reach the device, behind one small protocol.

A :class:`Transport` sends bytes and returns received bytes; framing (:mod:`bridges.framing`) sits on
top, so the same bridge runs over a serial port, a pty, a TCP socket, UDP or the test double of
:mod:`bridges.linkdouble`. Serial links open with ``serial.serial_for_url`` (research/bridges.md 3.4):
real ports (``/dev/ttyACM0``), ``loop://`` (writes come back), ``socket://host:port`` (raw TCP),
``rfc2217://``, ``hwgrep://``; pyserial is imported only when one is opened. ``udp://host:port`` is a
UDP link (bridges.md 4.3), as the backpack's Wi-Fi board speaks it.

The device end of a serial link (an emulator) opens the same URLs with ``listen=True``: a path (one end
of a socat pair), ``socket://host:port`` as a TCP server (:class:`TcpServerTransport`: pyserial's
``socket://`` is the client), or ``pty://``, a new pseudo-terminal whose path a host opens
(:class:`PtyTransport`). ptys and sockets pass bytes instantly; :class:`PacedTransport` imposes a serial
line's byte time on them (bridges.md 3.5). Those three live in :mod:`bridges.device_end`.

:func:`open_transport` turns a URL into a transport and reports a URL that cannot be opened as a
:class:`~bridges.errors.ConfigError` naming the setting, for the one-line errors of the command line.
"""

from __future__ import annotations

import errno
import os
import select
import socket
from typing import Protocol, runtime_checkable
from urllib.parse import urlsplit

from bridges.errors import ConfigError, LinkLost

UDP_SCHEME = "udp"
"""URL scheme of UDP links: ``udp://host:port``."""

SOCKET_SCHEME = "socket"
"""pyserial's raw TCP URL scheme, ``socket://host:port``; the device end serves it."""

PTY_URL = "pty://"
"""Device-end URL asking for a new pseudo-terminal (:class:`PtyTransport`)."""

MAX_DATAGRAM_BYTES = 2048
"""Largest datagram read [bytes]; frames are at most 248 bytes (:mod:`bridges.framing`)."""


@runtime_checkable
class Transport(Protocol):
    """A bidirectional byte link.

    ``datagram`` tells the framing layer whether each :meth:`receive` returns whole datagrams (UDP, the
    link double in datagram mode) or a slice of a byte stream (serial).
    """

    datagram: bool
    """True if :meth:`receive` returns one whole datagram, False for a byte stream."""

    def send(self, data: bytes) -> None:
        """Send ``data`` (for a datagram transport: as one datagram).

        Raises:
            LinkLost: if the link has failed (port gone, socket error).
        """

    def receive(self, timeout_s: float) -> bytes:
        """Return received bytes, waiting at most ``timeout_s`` [s] (0: do not wait); ``b""`` if none.

        Raises:
            LinkLost: if the link has failed.
        """

    def close(self) -> None:
        """Release the link; idempotent."""


class SerialTransport:
    """A pyserial port opened from a URL (``serial.serial_for_url``): a byte stream.

    Args:
        url: a device path or pyserial URL (``loop://``, ``socket://host:port``, ...).
        baudrate: line rate [bit/s] for real ports (pyserial's URL handlers accept and ignore it).
        exclusive: lock the port against a second opener (POSIX native ports; bridges.md 3.4).
        setting: name of the setting the URL came from, used in error messages.

    Raises:
        ConfigError: if the port cannot be opened (missing, busy, bad URL or baud rate).
    """

    datagram = False

    def __init__(self, url: str, *, baudrate: int = 115200, exclusive: bool = True, setting: str = "--url"):
        try:
            import serial
        except ModuleNotFoundError as err:  # pragma: no cover - pyserial is a dependency
            raise ConfigError(f"{setting} {url}: serial links need pyserial (pip install pyserial)") from err
        self.url = url
        self._serial_exception = serial.SerialException
        try:
            self._port = serial.serial_for_url(url, baudrate=baudrate, timeout=0, exclusive=exclusive)
        except ValueError as err:
            raise ConfigError(f"{setting} {url}: {_one_line(err)} (baud rate {baudrate})") from err
        except (serial.SerialException, OSError) as err:
            code = getattr(err, "errno", None)
            if code in (errno.EAGAIN, errno.EBUSY):
                why = "the port is busy (another program has it open)"
            else:
                why = os.strerror(code) if isinstance(code, int) else _one_line(err)
            raise ConfigError(f"{setting} {url}: cannot open the port: {why}") from err
        self._timeout = 0.0

    def send(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except (self._serial_exception, OSError) as err:
            raise LinkLost(f"{self.url}: write failed: {_one_line(err)}") from err

    def receive(self, timeout_s: float) -> bytes:
        timeout_s = max(0.0, float(timeout_s))
        try:
            if timeout_s != self._timeout:
                self._port.timeout = timeout_s
                self._timeout = timeout_s
            waiting = self._port.in_waiting
            data = self._port.read(max(1, waiting))
            if data and not waiting:
                more = self._port.in_waiting
                if more:
                    data += self._port.read(more)
            return bytes(data)
        except (self._serial_exception, OSError) as err:
            raise LinkLost(f"{self.url}: read failed: {_one_line(err)}") from err

    def close(self) -> None:
        self._port.close()

    def __repr__(self) -> str:
        return f"SerialTransport({self.url!r})"


def parse_udp_url(url: str, *, setting: str = "--url", allow_any_port: bool = False) -> tuple[str, int]:
    """Host and port of ``udp://host:port``.

    Args:
        url: the URL.
        setting: the setting it came from, for error messages.
        allow_any_port: accept port 0 (bind to a free port the system picks).

    Raises:
        ConfigError: if the URL is not of that form or the port is not in 1..65535.
    """
    host, port = _split_host_port(url, UDP_SCHEME, setting)
    if not (0 if allow_any_port else 1) <= port <= 65535:
        raise ConfigError(f"{setting} {url}: port {port} is outside 1..65535")
    return host, port


def _split_host_port(url: str, scheme: str, setting: str) -> tuple[str, int]:
    """Host and port of ``<scheme>://host:port``.

    Raises:
        ConfigError: if the URL is not of that form (a port outside 0..65535 included).
    """
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as err:
        raise ConfigError(f"{setting} {url}: {_one_line(err)}; expected {scheme}://HOST:PORT") from None
    if parts.scheme != scheme or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise ConfigError(f"{setting} {url}: expected {scheme}://HOST:PORT")
    return parts.hostname, port


def _resolve(host: str, port: int, url: str, setting: str):
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except socket.gaierror as err:
        raise ConfigError(f"{setting} {url}: cannot resolve host {host!r}: {err.strerror}") from None
    family, _, _, _, address = infos[0]
    return family, address


class _UdpBase:
    datagram = True

    def __init__(self, url: str):
        self.url = url
        self._sock: socket.socket | None = None
        self.refused_count = 0
        """Receives that found an ICMP 'port unreachable' (nothing listening at the far end)."""

    def _recv(self, timeout_s: float):
        sock = self._sock
        if sock is None:
            raise LinkLost(f"{self.url}: the transport is closed")
        try:
            if timeout_s > 0.0:
                ready, _, _ = select.select([sock], [], [], timeout_s)
                if not ready:
                    return b"", None
            return sock.recvfrom(MAX_DATAGRAM_BYTES)
        except (BlockingIOError, InterruptedError):
            return b"", None
        except ConnectionRefusedError:
            self.refused_count += 1
            return b"", None
        except OSError as err:
            raise LinkLost(f"{self.url}: receive failed: {_one_line(err)}") from err

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class UdpTransport(_UdpBase):
    """The host end of a UDP link: datagrams to and from ``udp://host:port``.

    Raises:
        ConfigError: if the URL is malformed or its host cannot be resolved.
    """

    def __init__(self, url: str, *, setting: str = "--url"):
        super().__init__(url)
        host, port = parse_udp_url(url, setting=setting)
        family, self.address = _resolve(host, port, url, setting)
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.connect(self.address)
        except OSError as err:
            sock.close()
            raise ConfigError(f"{setting} {url}: {_one_line(err)}") from err
        sock.setblocking(False)
        self._sock = sock

    def send(self, data: bytes) -> None:
        if self._sock is None:
            raise LinkLost(f"{self.url}: the transport is closed")
        try:
            self._sock.send(data)
        except ConnectionRefusedError:  # an earlier datagram found no listener; this one still goes out
            self.refused_count += 1
        except (BlockingIOError, InterruptedError) as err:
            raise LinkLost(f"{self.url}: send would block") from err
        except OSError as err:
            raise LinkLost(f"{self.url}: send failed: {_one_line(err)}") from err

    def receive(self, timeout_s: float) -> bytes:
        data, _ = self._recv(max(0.0, float(timeout_s)))
        return data

    def __repr__(self) -> str:
        return f"UdpTransport({self.url!r})"


class UdpServerTransport(_UdpBase):
    """The device end of a UDP link: bound to ``udp://host:port``, answering the last sender.

    Replies go to the address of the most recent datagram (a device answers whoever talks to it, as the
    backpack's board does); with no sender yet, :meth:`send` drops the data and counts it. Port 0 binds
    to a free port, which :attr:`address` then gives.

    Raises:
        ConfigError: if the URL is malformed, its host cannot be resolved, or the address is in use.
    """

    def __init__(self, url: str, *, setting: str = "--url"):
        super().__init__(url)
        host, port = parse_udp_url(url, setting=setting, allow_any_port=True)
        family, address = _resolve(host, port, url, setting)
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.bind(address)
        except OSError as err:
            sock.close()
            if err.errno == errno.EADDRINUSE:
                raise ConfigError(f"{setting} {url}: address already in use (another emulator?)") from None
            raise ConfigError(f"{setting} {url}: cannot bind: {_one_line(err)}") from err
        sock.setblocking(False)
        self._sock = sock
        self.address = sock.getsockname()
        """Bound address (host, port); the port is the real one when the URL asked for port 0."""
        self.peer = None
        """Address of the last sender, or None."""
        self.unaddressed_count = 0
        """Sends dropped because no datagram had arrived yet."""

    def send(self, data: bytes) -> None:
        if self._sock is None:
            raise LinkLost(f"{self.url}: the transport is closed")
        if self.peer is None:
            self.unaddressed_count += 1
            return
        try:
            self._sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            pass  # the peer went away: UDP loses the datagram, as a radio would
        except OSError as err:
            raise LinkLost(f"{self.url}: send failed: {_one_line(err)}") from err

    def receive(self, timeout_s: float) -> bytes:
        data, peer = self._recv(max(0.0, float(timeout_s)))
        if data:
            self.peer = peer
        return data

    def __repr__(self) -> str:
        return f"UdpServerTransport({self.url!r})"


def open_transport(url: str, *, listen: bool = False, baudrate: int = 115200, setting: str = "--url") -> Transport:
    """Open the transport a URL names.

    Args:
        url: ``udp://host:port``, or anything ``serial.serial_for_url`` opens.
        listen: for UDP, bind to the address (the device end) instead of sending to it (the host end).
            Serial URLs open the same way at both ends.
        baudrate: line rate of a serial port [bit/s].
        setting: the name of the setting the URL came from, for error messages.

    Raises:
        ConfigError: one line naming ``setting`` and the URL, if it cannot be opened.
    """
    if not isinstance(url, str) or not url:
        raise ConfigError(f"{setting}: a URL is required, got {url!r}")
    if url.startswith(UDP_SCHEME + ":"):
        return UdpServerTransport(url, setting=setting) if listen else UdpTransport(url, setting=setting)
    if listen:
        from bridges.device_end import PtyTransport, TcpServerTransport

        if url == PTY_URL:
            return PtyTransport(setting=setting)
        if url.startswith(SOCKET_SCHEME + ":"):
            return TcpServerTransport(url, setting=setting)
        if url.startswith("loop:"):
            raise ConfigError(
                f"{setting} {url}: a loopback has no far end to serve; use socket://HOST:PORT, {PTY_URL} or a pty path"
            )
    elif url == PTY_URL:
        raise ConfigError(f"{setting} {url}: only a device end creates a pty; open its path (/dev/pts/N) instead")
    return SerialTransport(url, baudrate=baudrate, setting=setting)


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__
