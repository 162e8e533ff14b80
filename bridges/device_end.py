"""Transports for the device end of a serial link, where an emulator serves what a host opens.

* :class:`TcpServerTransport`: ``socket://host:port`` as a TCP server (pyserial's ``socket://`` handler,
  which the host uses, is the client).
* :class:`PtyTransport`: ``pty://``, a new pseudo-terminal; the host opens its path (``/dev/pts/N``).
* :class:`PacedTransport`: a serial line's byte time (and, for a radio, one shared medium) imposed on
  either of them, which pass bytes instantly (research/bridges.md 3.5).

:func:`bridges.transport.open_transport` with ``listen=True`` opens the first two from a URL.
"""

from __future__ import annotations

import errno
import math
import os
import select
import socket
import time
from collections import deque
from collections.abc import Callable

from bridges.errors import ConfigError, LinkLost
from bridges.transport import PTY_URL, SOCKET_SCHEME, Transport, _one_line, _split_host_port

STREAM_READ_BYTES = 4096
"""Most bytes one stream read returns."""


def parse_socket_url(url: str, *, setting: str = "--url") -> tuple[str, int]:
    """Host and port of ``socket://host:port`` (port 0: a free port).

    Raises:
        ConfigError: if the URL is not of that form or the port is outside 0..65535.
    """
    return _split_host_port(url, SOCKET_SCHEME, setting)


class TcpServerTransport:
    """The device end of ``socket://host:port``: a TCP server holding one client at a time, a byte stream.

    A host opens the same URL with pyserial (its ``socket://`` handler is a TCP client). When the client
    goes, the server waits for the next one, as a device waits for a cable to be plugged back; bytes sent
    while no client is connected are dropped and counted.

    Raises:
        ConfigError: if the URL is malformed, its host cannot be resolved, or the address is in use.
    """

    datagram = False

    def __init__(self, url: str, *, setting: str = "--url"):
        self.url = url
        host, port = parse_socket_url(url, setting=setting)
        try:
            family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
        except socket.gaierror as err:
            raise ConfigError(f"{setting} {url}: cannot resolve host {host!r}: {err.strerror}") from None
        listener = socket.socket(family, socket.SOCK_STREAM)
        try:
            listener.bind(address)
            listener.listen(1)
        except OSError as err:
            listener.close()
            if err.errno == errno.EADDRINUSE:
                raise ConfigError(f"{setting} {url}: address already in use (another emulator?)") from None
            raise ConfigError(f"{setting} {url}: cannot listen: {_one_line(err)}") from err
        listener.setblocking(False)
        self._listener: socket.socket | None = listener
        self._client: socket.socket | None = None
        self.address = listener.getsockname()
        """Bound address (host, port); the real port when the URL asked for port 0."""
        self.connections = 0
        """Clients accepted so far."""
        self.unconnected_count = 0
        """Sends dropped because no client was connected."""

    def _accept(self) -> None:
        if self._client is not None or self._listener is None:
            return
        try:
            client, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self.connections += 1

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def send(self, data: bytes) -> None:
        if self._listener is None:
            raise LinkLost(f"{self.url}: the transport is closed")
        self._accept()
        if self._client is None:
            self.unconnected_count += 1
            return
        try:
            self._client.sendall(data)
        except (BlockingIOError, InterruptedError):
            self.unconnected_count += 1  # the client does not read: the bytes are lost, as on a full UART
        except OSError:
            self._drop_client()

    def receive(self, timeout_s: float) -> bytes:
        if self._listener is None:
            raise LinkLost(f"{self.url}: the transport is closed")
        deadline = time.monotonic() + max(0.0, float(timeout_s))
        while True:
            self._accept()
            sock = self._client if self._client is not None else self._listener
            remaining = deadline - time.monotonic()
            ready, _, _ = select.select([sock], [], [], max(0.0, remaining))
            if ready and self._client is not None:
                try:
                    data = self._client.recv(STREAM_READ_BYTES)
                except (BlockingIOError, InterruptedError):
                    data = None
                except OSError:
                    data = b""
                if data == b"":
                    self._drop_client()  # the host closed the port
                elif data:
                    return data
            if time.monotonic() >= deadline:
                return b""

    def close(self) -> None:
        self._drop_client()
        if self._listener is not None:
            self._listener.close()
            self._listener = None

    def __repr__(self) -> str:
        return f"TcpServerTransport({self.url!r})"


class PtyTransport:
    """A new pseudo-terminal, the device end: this end holds the master, a host opens :attr:`path`.

    The slave is set raw (no echo, no line editing) and kept open here, so the master reads nothing
    (rather than failing) while no host has the port open. Bytes the host does not read pile up in the
    pty's buffer; once it is full, sends are dropped and counted.

    Raises:
        ConfigError: if the system has no pseudo-terminals to give.
    """

    datagram = False

    def __init__(self, *, setting: str = "--url"):
        import tty

        try:
            master, slave = os.openpty()
        except OSError as err:
            raise ConfigError(f"{setting} {PTY_URL}: cannot create a pseudo-terminal: {_one_line(err)}") from err
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master: int | None = master
        self._slave = slave
        self.url = PTY_URL
        self.path = os.ttyname(slave)
        """Path a host opens (``/dev/pts/N``)."""
        self.dropped_count = 0
        """Sends dropped because the pty's buffer was full."""

    def send(self, data: bytes) -> None:
        if self._master is None:
            raise LinkLost(f"{self.path}: the transport is closed")
        try:
            os.write(self._master, data)
        except BlockingIOError:
            self.dropped_count += 1
        except OSError as err:
            raise LinkLost(f"{self.path}: write failed: {_one_line(err)}") from err

    def receive(self, timeout_s: float) -> bytes:
        if self._master is None:
            raise LinkLost(f"{self.path}: the transport is closed")
        ready, _, _ = select.select([self._master], [], [], max(0.0, float(timeout_s)))
        if not ready:
            return b""
        try:
            return os.read(self._master, STREAM_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as err:
            raise LinkLost(f"{self.path}: read failed: {_one_line(err)}") from err

    def close(self) -> None:
        if self._master is not None:
            os.close(self._master)
            os.close(self._slave)
            self._master = None

    def __repr__(self) -> str:
        return f"PtyTransport({self.path!r})"


class PacedTransport:
    """A serial line's byte time imposed on a transport that passes bytes instantly (pty, socket).

    Each chunk sent goes out when the line has carried it: ``len / bytes_per_s`` after the line is free.
    Each chunk received is handed on only after the same byte time. With ``half_duplex`` both directions
    share one medium (the APC220 radio, bridges.md 2), so a reply waits for the request to finish. It
    wraps the device end of a link, for real-time emulation (``softsim bridge emulate``); tests use
    :class:`bridges.linkdouble.LinkDouble`, which also paces, on a simulated clock.

    Args:
        inner: the transport to pace (a byte stream).
        bytes_per_s: line rate [B/s] (8N1 serial: baud / 10).
        half_duplex: both directions share the medium.
        clock: monotonic time source [s].
    """

    def __init__(
        self,
        inner: Transport,
        bytes_per_s: float,
        *,
        half_duplex: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not isinstance(bytes_per_s, int | float) or not math.isfinite(bytes_per_s) or bytes_per_s <= 0:
            raise ConfigError(f"bytes_per_s = {bytes_per_s!r} B/s must be a finite number > 0")
        self.inner = inner
        self.datagram = inner.datagram
        self.bytes_per_s = float(bytes_per_s)
        self.half_duplex = half_duplex
        self.clock = clock
        self._free_s = {"out": -math.inf, "in": -math.inf}
        self._out: deque = deque()
        self._in: deque = deque()

    def _slot(self, direction: str, size: int) -> float:
        now = self.clock()
        keys = ("out", "in") if self.half_duplex else (direction,)
        start = max(now, *(self._free_s[k] for k in keys))
        done = start + size / self.bytes_per_s
        for k in keys:
            self._free_s[k] = done
        return done

    def _pump(self) -> None:
        now = self.clock()
        while self._out and self._out[0][0] <= now:
            self.inner.send(self._out.popleft()[1])
        data = self.inner.receive(0.0)
        while data:
            self._in.append((self._slot("in", len(data)), data))
            data = self.inner.receive(0.0)

    def send(self, data: bytes) -> None:
        self._out.append((self._slot("out", len(data)), bytes(data)))
        self._pump()

    def receive(self, timeout_s: float) -> bytes:
        deadline = self.clock() + max(0.0, float(timeout_s))
        while True:
            self._pump()
            now = self.clock()
            out = b""
            while self._in and self._in[0][0] <= now:
                out += self._in.popleft()[1]
            if out or now >= deadline:
                return out
            due = min(q[0][0] for q in (self._in, self._out) if q) if (self._in or self._out) else math.inf
            wait = max(0.0, min(deadline, due) - now)
            data = self.inner.receive(wait)
            if data:
                self._in.append((self._slot("in", len(data)), data))

    def close(self) -> None:
        self.inner.close()

    def __repr__(self) -> str:
        return f"PacedTransport({self.inner!r}, {self.bytes_per_s:g} B/s)"
