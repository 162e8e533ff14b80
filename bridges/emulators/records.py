"""Log records of the arm and fish emulators: every host frame with its verdict, and every action the
device took by itself. Both lists are kept across reboots (a lab's log keeps everything)."""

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
    """Something the device did by itself (watchdog, step loss, homing, reboot)."""

    time_s: float
    kind: str
    detail: str
