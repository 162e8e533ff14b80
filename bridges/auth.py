"""Message authentication for links that command an animal: HMAC-SHA256 tags, boot nonce, sequence.

research/bridges.md 4.3. An authenticated payload is::

    boot_nonce:u32 | auth_seq:u32 | body | tag[16]
    tag := HMAC-SHA256(key, version:u8 | msg_type:u8 | boot_nonce | auth_seq | body)[:16]

The tag covers the frame's version and message type as well, so a tag cannot be moved to another
message type (or reflected from the other direction, whose types differ). Truncating the tag to 128
bits is allowed by RFC 2104 section 5 (at least half the output and at least 80 bits). The receiver
checks the tag first (constant-time, ``hmac.compare_digest``), and trusts no field before; freshness
(the boot nonce is the current one, the sequence number increases) is the receiver's check, since only
it knows its state.

Keys are 16 to 64 random bytes, written as hex; they never live in the repository. :func:`load_key`
reads them from a file or an environment variable.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import struct
from pathlib import Path

from bridges.errors import AuthError, ConfigError

TAG_BYTES = 16
"""Length of the truncated HMAC-SHA256 tag (bridges.md 4.3)."""

AUTH_HEADER = struct.Struct("<II")
"""Boot nonce (u32) and authentication sequence number (u32) in front of the body."""

MIN_KEY_BYTES = 16
"""Shortest key accepted (128 bits); 32 bytes is the recommendation (bridges.md 4.3)."""

MAX_KEY_BYTES = 64
"""Longest key accepted (the SHA-256 block size; longer keys are hashed by HMAC anyway)."""


def compute_tag(key: bytes, version: int, msg_type: int, header_and_body: bytes) -> bytes:
    """The 16-byte tag of an authenticated payload (``header_and_body`` = nonce | seq | body)."""
    return hmac.digest(key, bytes((version, msg_type)) + header_and_body, hashlib.sha256)[:TAG_BYTES]


def seal(key: bytes, version: int, msg_type: int, boot_nonce: int, auth_seq: int, body: bytes = b"") -> bytes:
    """An authenticated payload: ``boot_nonce | auth_seq | body | tag``.

    Raises:
        ValueError: if the nonce or sequence number does not fit 32 bits.
    """
    if not 0 <= boot_nonce <= 0xFFFFFFFF or not 0 <= auth_seq <= 0xFFFFFFFF:
        raise ValueError(f"boot_nonce = {boot_nonce!r} and auth_seq = {auth_seq!r} must fit 32 bits")
    signed = AUTH_HEADER.pack(boot_nonce, auth_seq) + bytes(body)
    return signed + compute_tag(key, version, msg_type, signed)


def unseal(key: bytes, version: int, msg_type: int, payload: bytes) -> tuple[int, int, bytes]:
    """Check an authenticated payload's tag; return ``(boot_nonce, auth_seq, body)``.

    Raises:
        AuthError: reason ``"unsigned"`` if the payload is too short to hold nonce, sequence and tag;
            ``"bad_tag"`` if the tag does not match.
    """
    if len(payload) < AUTH_HEADER.size + TAG_BYTES:
        raise AuthError("unsigned", f"payload of {len(payload)} bytes has no room for nonce, sequence and tag")
    signed, tag = payload[:-TAG_BYTES], payload[-TAG_BYTES:]
    if not hmac.compare_digest(compute_tag(key, version, msg_type, signed), tag):
        raise AuthError("bad_tag", "the message tag does not match (wrong key or altered message)")
    boot_nonce, auth_seq = AUTH_HEADER.unpack_from(signed)
    return boot_nonce, auth_seq, signed[AUTH_HEADER.size :]


def parse_key(text: str, *, setting: str) -> bytes:
    """A key from its hex text (whitespace ignored).

    Raises:
        ConfigError: naming ``setting``, if the text is not hex or the key is not 16 to 64 bytes.
    """
    digits = "".join(text.split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ConfigError(f"{setting}: the key must be written as hex digits (e.g. secrets.token_hex(32))") from None
    if not MIN_KEY_BYTES <= len(key) <= MAX_KEY_BYTES:
        raise ConfigError(
            f"{setting}: the key has {len(key)} bytes; use {MIN_KEY_BYTES} to {MAX_KEY_BYTES} (32 advised)"
        )
    return key


def load_key(*, key_file=None, file_variable: str, key_variable: str, environ=None) -> bytes:
    """Load a key: from ``key_file`` if given, else the file named by ``environ[file_variable]``, else the
    hex in ``environ[key_variable]``.

    Args:
        key_file: path of a file holding the key as hex (a command-line option); takes precedence.
        file_variable: environment variable naming a key file, e.g. ``SOFTSIM_BACKPACK_KEY_FILE``.
        key_variable: environment variable holding the key as hex, e.g. ``SOFTSIM_BACKPACK_KEY``.
        environ: the environment; ``os.environ`` by default.

    Raises:
        ConfigError: one line naming the setting, if no key is configured, the file is missing or
            unreadable, or the key is malformed.
    """
    env = os.environ if environ is None else environ
    if key_file is not None:
        source, path = "--key-file", Path(key_file)
    elif env.get(file_variable):
        source, path = file_variable, Path(env[file_variable])
    elif env.get(key_variable):
        return parse_key(env[key_variable], setting=key_variable)
    else:
        raise ConfigError(
            f"no key configured: set {file_variable} to a file holding the key as hex, or {key_variable} "
            "to the hex key, or pass --key-file"
        )
    setting = f"{source} {path}" if source == "--key-file" else f"{source}={path}"
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise ConfigError(f"{setting}: no such key file") from None
    except IsADirectoryError:
        raise ConfigError(f"{setting}: is a directory, not a key file") from None
    except PermissionError:
        raise ConfigError(f"{setting}: permission denied reading the key file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{setting}: the key file must hold the key as hex text") from None
    return parse_key(text, setting=setting)
