"""Hardware bridges: the host side of softsim's robots, their wire protocols and emulated firmware.

The layer follows ros2_control's hardware components (research/bridges.md section 5) and python-can's
shape (STYLE.md): one :class:`~bridges.lifecycle.Bridge` base with a lifecycle and a typed error tree
(:mod:`bridges.errors`), transports behind one small protocol (:mod:`bridges.transport`: a pyserial URL
or UDP), one frame format for every link (:mod:`bridges.framing`: COBS, CRC-16/CCITT-FALSE, version,
sequence number, message type), HMAC authentication for links that command an animal
(:mod:`bridges.auth`), and a seeded link double on a simulated clock for tests
(:mod:`bridges.linkdouble`).

Devices:

* :mod:`bridges.backpack`: the cockroach's stimulator backpack over UDP, with host-side limits; its
  emulated firmware, which steps the softsim cockroach behind its bytes, is
  :mod:`bridges.emulators.backpack`.
* The tendon arm (stepper motors over USB serial) and the fish (APC220 radio) are not written yet.

``import bridges`` imports nothing heavy: pyserial is imported when a serial URL is opened, and Warp only
when an emulator builds its plant. docs/bridges.md has the wire formats byte by byte.
"""

from bridges.errors import (
    AuthError,
    BridgeError,
    ConfigError,
    DeviceFault,
    FrameError,
    LifecycleError,
    LimitViolation,
    LinkLost,
)

__all__ = [
    "AuthError",
    "BridgeError",
    "ConfigError",
    "DeviceFault",
    "FrameError",
    "LifecycleError",
    "LimitViolation",
    "LinkLost",
]
