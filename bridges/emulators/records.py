"""Log records of the emulators: every host frame with its verdict (the arm and fish emulators; the
backpack's has its own :class:`~bridges.emulators.backpack.CommandRecord`), and every action the device
took by itself (all three). Both lists are kept across reboots (a lab's log keeps everything)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class CommandRecord:
    """One host frame as the device judged it."""

    time_s: float
    """Device clock when it was handled [s]."""
    frame_seq: int
    msg_type: int
    result: str
    """``"accepted"``, ``"hello"`` (answered by IDENT) or the device's ``Result`` reason."""


@dataclass(slots=True)
class EventRecord:
    """Something the device did by itself (watchdog, step loss, homing, a train ended, a fault, a reboot,
    the plant)."""

    time_s: float
    kind: str
    detail: str
