"""The typed errors of the bridge layer.

Every error a bridge raises derives from :class:`BridgeError`, so a controller can catch the layer's
failures in one clause and tell them apart by type. Two are also ``ValueError``: :class:`ConfigError`
(a setting the user can correct: the ``softsim`` command line prints it in one line and exits with code
2) and :class:`LimitViolation` (a command value outside a safety limit: the caller's input is wrong).
"""

from __future__ import annotations


class BridgeError(Exception):
    """Base of every error raised by the bridge layer."""


class LinkLost(BridgeError):
    """The link to the device is gone: no valid frame within the link timeout, or the transport failed."""


class FrameError(BridgeError):
    """A frame that cannot be decoded: bad COBS, bad CRC, too short or long, unknown version.

    Attributes:
        reason: one of :data:`bridges.framing.REJECT_REASONS`.
    """

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


class DeviceFault(BridgeError):
    """The device reports a fault (for the backpack: a compliance or hardware fault flag)."""


class LimitViolation(BridgeError, ValueError):
    """A command value outside a safety limit; the command is refused, never clamped.

    Attributes:
        limit_name: the limit's name, e.g. ``"amplitude"``, ``"rest"``, ``"soft_limit_max"`` or
            ``"link_budget"`` (the names of docs/bridges.md's limit tables).
        value: the offending value, in ``unit``.
        limit: the limit it violates, in ``unit``.
        unit: unit of ``value`` and ``limit`` (e.g. ``"uA"``, ``"s"``).
    """

    def __init__(self, limit_name: str, value, limit, unit: str = "", detail: str = ""):
        self.limit_name = limit_name
        self.value = value
        self.limit = limit
        self.unit = unit
        u = f" {unit}" if unit else ""
        text = f"limit {limit_name!r} violated: {value}{u} against the limit {limit}{u}"
        super().__init__(f"{text}; {detail}" if detail else text)


class AuthError(BridgeError):
    """A message failed authentication (missing or wrong tag, stale boot nonce, replayed sequence).

    Attributes:
        reason: ``"unsigned"``, ``"bad_tag"``, ``"stale_nonce"`` or ``"replayed"``.
    """

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


class ConfigError(BridgeError, ValueError):
    """A setting the user can correct (a URL that cannot be opened, a missing key file, a bad limit).

    The message names the setting (``--url``, ``SOFTSIM_BACKPACK_KEY_FILE``, a config field) and fits one
    line.
    """


class LifecycleError(BridgeError):
    """A lifecycle transition or call that the bridge's current state does not allow."""
