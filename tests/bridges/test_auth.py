"""Authentication helpers (bridges/auth.py): the tag is HMAC-SHA256 truncated to 16 bytes over version,
type, boot nonce, sequence and body; keys load from a file or the environment in a fixed order; and
``import bridges`` stays light."""

from __future__ import annotations

import hashlib
import hmac
import subprocess
import sys

import pytest

from bridges.auth import TAG_BYTES, load_key, seal, unseal
from bridges.errors import AuthError, ConfigError

KEY = bytes(range(32))


def test_tag_is_truncated_hmac_sha256_over_the_documented_bytes():
    """docs/bridges.md: tag = HMAC-SHA256(key, version | type | nonce LE | seq LE | body)[:16]."""
    payload = seal(KEY, 1, 0x11, 0xA1B2C3D4, 7, b"body")
    message = bytes([1, 0x11]) + (0xA1B2C3D4).to_bytes(4, "little") + (7).to_bytes(4, "little") + b"body"
    assert payload == message[2:] + hmac.new(KEY, message, hashlib.sha256).digest()[:16]
    assert unseal(KEY, 1, 0x11, payload) == (0xA1B2C3D4, 7, b"body")
    assert TAG_BYTES == 16


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda p: p[:23], "unsigned"),
        (lambda p: p[:-1] + bytes([p[-1] ^ 1]), "bad_tag"),
        (lambda p: bytes([p[0] ^ 1]) + p[1:], "bad_tag"),
    ],
)
def test_any_change_fails_the_tag(change, reason):
    payload = seal(KEY, 1, 0x11, 5, 7, b"body")
    with pytest.raises(AuthError) as err:
        unseal(KEY, 1, 0x11, change(payload))
    assert err.value.reason == reason
    for version, msg_type, key in ((2, 0x11, KEY), (1, 0x10, KEY), (1, 0x11, bytes(32))):
        with pytest.raises(AuthError, match="does not match"):
            unseal(key, version, msg_type, payload)


def test_key_sources_in_order(tmp_path):
    a, b = tmp_path / "a.key", tmp_path / "b.key"
    a.write_text("aa" * 32 + "\n")
    b.write_text("bb" * 16)
    env = {"F": str(b), "K": "cc" * 32}
    assert load_key(key_file=a, file_variable="F", key_variable="K", environ=env) == b"\xaa" * 32
    assert load_key(file_variable="F", key_variable="K", environ=env) == b"\xbb" * 16
    assert load_key(file_variable="F", key_variable="K", environ={"K": "cc" * 32}) == b"\xcc" * 32
    with pytest.raises(ConfigError, match=r"^K: the key has 8 bytes"):
        load_key(file_variable="F", key_variable="K", environ={"K": "dd" * 8})
    with pytest.raises(ConfigError, match=f"^--key-file {tmp_path}: is a directory"):
        load_key(key_file=tmp_path, file_variable="F", key_variable="K", environ={})


def test_importing_bridges_does_not_import_warp_or_pyserial():
    code = (
        "import sys, bridges, bridges.backpack, bridges.lifecycle, bridges.linkdouble, bridges.emulators.backpack;"
        "import bridges.stim_limits, bridges.device_end, bridges.jy901b, bridges.pose, bridges.cli;"
        "import bridges.arm, bridges.arm_protocol, bridges.emulators.arm, bridges.emulators.stepper;"
        "import bridges.fish, bridges.fish_protocol, bridges.emulators.fish;"
        "bridges.arm.ArmConfig(), bridges.fish.FishConfig();"
        "print(sorted(m for m in ('warp', 'serial', 'torch', 'softsim.cockroach') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_worked_example_of_docs_bridges_md():
    """The test vector a firmware developer checks against: the code produces exactly its bytes."""
    from pathlib import Path

    from bridges.backpack import MsgType, StimLimits, StimTrain, encode_train
    from bridges.framing import HEADER, crc16_ccitt_false, encode_frame

    lines = (Path(__file__).resolve().parents[2] / "docs" / "bridges.md").read_text().splitlines()
    start = lines.index("### Worked example (a test vector)")
    documented = {}
    for line in lines[start:]:
        for name in ("body", "wire"):
            if line.startswith(name + " "):
                documented[name] = bytes.fromhex(line[len(name) :])
        if line.startswith("frame crc"):
            documented["crc"] = int(line.split()[2], 16)
        if line.startswith("## "):
            break
    t = StimTrain(channel=0, amplitude_ua=100, phase_width_us=200, frequency_hz=50, train_length_s=0.5)
    body = encode_train(t, StimLimits(), channel_count=3).body(1)
    payload = seal(bytes(range(32)), 1, MsgType.STIM_TRAIN, 0x12345678, 1, body)
    assert body == documented["body"]
    assert crc16_ccitt_false(HEADER.pack(1, 0, MsgType.STIM_TRAIN) + payload) == documented["crc"]
    assert encode_frame(0, MsgType.STIM_TRAIN, payload) == documented["wire"]
