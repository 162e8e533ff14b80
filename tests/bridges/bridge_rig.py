"""Shared by the bridge tests, imported as ``bridge_rig`` (like ``backpack_rig``): the part of a test rig
that every device's rig repeats (the host's end of the wire tapped, the bridge started, the host's
control loop, the test vectors of docs/bridges.md)."""

from __future__ import annotations

from pathlib import Path

from bridges.linkdouble import LinkDouble, SimClock


class BridgeRig:
    """A host bridge and an emulated device on one simulated clock and link double.

    A subclass builds :attr:`clock`, :attr:`link`, the emulator and :attr:`bridge`, then calls
    :meth:`tap_host`; :attr:`sent` then holds every write of the host's end.
    """

    clock: SimClock
    link: LinkDouble
    bridge: object

    def tap_host(self) -> None:
        """Record ``(time [s], bytes)`` of every write of the host's end in :attr:`sent`."""
        self.sent: list[tuple[float, bytes]] = []
        send = self.link.host.send

        def tap(data: bytes) -> None:
            self.sent.append((self.clock.now, bytes(data)))
            send(data)

        self.link.host.send = tap

    def start(self):
        """``configure`` and ``activate`` the bridge; the bridge."""
        self.bridge.configure()
        self.bridge.activate()
        return self.bridge

    def run(self, seconds: float, *, period_s: float = 0.01, each=None) -> None:
        """The host's loop: ``read()`` (and ``each(now)``) every ``period_s`` for ``seconds``."""
        for _ in range(round(seconds / period_s)):
            self.bridge.read()
            if each is not None:
                each(self.clock.now)
            self.clock.advance(period_s)


def documented_vector(heading: str) -> dict:
    """The ``body``, ``frame crc`` and ``wire`` lines under ``heading`` in docs/bridges.md."""
    lines = (Path(__file__).resolve().parents[2] / "docs" / "bridges.md").read_text().splitlines()
    out = {}
    for line in lines[lines.index(heading) + 1 :]:
        if line.startswith("#"):
            break
        for name in ("body", "wire"):
            if line.startswith(name + " "):
                out[name] = bytes.fromhex(line[len(name) :])
        if line.startswith("frame crc"):
            out["crc"] = int(line.split()[2], 16)
    return out
