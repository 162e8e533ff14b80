"""Stimulator fuzz: correctly signed commands with random fields, straight at the device side (no host
checks), and not one over-limit train reaches the emulated chip.

The count is 1e5 commands in CI (the issue asks 1e6; SOFTSIM_BACKPACK_FUZZ_COUNT=1000000 runs that,
about ten times as long)."""

from __future__ import annotations

import os
from collections import Counter

import numpy as np
from backpack_rig import TEST_KEY, limit_violations

from bridges.auth import seal
from bridges.backpack import LIMIT_ORDER, STIM_TRAIN_BODY, MsgType
from bridges.emulators.backpack import BackpackDeviceConfig, BackpackEmulator
from bridges.framing import PROTOCOL_VERSION, encode_frame
from bridges.linkdouble import SimClock

COUNT = int(os.environ.get("SOFTSIM_BACKPACK_FUZZ_COUNT", 100_000))
"""Number of fuzzed commands: 1e5 by default."""


class _Inbox:
    """A datagram transport fed by the test; the device's answers are counted and dropped."""

    datagram = True

    def __init__(self):
        self.inbox: list[bytes] = []
        self.answers = 0

    def send(self, data):
        self.answers += 1

    def receive(self, timeout_s):
        return self.inbox.pop() if self.inbox else b""

    def close(self):
        pass


def _commands(rng: np.random.Generator, n: int) -> dict[str, list]:
    """Field values near and across every limit: mostly plausible trains, some wild, some malformed.

    One block of 200 commands in five is a burst of plausible trains on rotating channels, each soon
    after the last, which is what runs into the rest and duty limits."""
    burst = (np.arange(n) // 200) % 5 == 0
    pick = rng.random((8, n))
    code = rng.integers(1, 230, n)
    amplitude = np.select(
        [pick[0] < 0.4, pick[0] < 0.6, pick[0] < 0.9],
        [1000 * code, 10_000 * (code // 10), rng.integers(1, 300_000, n)],
        default=0,
    )
    width = np.where(pick[1] < 0.7, rng.integers(40, 260, n), rng.integers(1, 1400, n))
    shape = np.where(burst, 0.0, pick[2])
    amplitude2 = np.select(
        [shape < 0.65, shape < 0.75, shape < 0.85], [amplitude, amplitude // 2, amplitude], rng.integers(0, 300_000, n)
    )
    width2 = np.select(
        [shape < 0.65, shape < 0.75, shape < 0.85],
        [width, 2 * width, width + rng.integers(1, 5, n)],
        rng.integers(1, 1400, n),
    )
    fields = {
        "channel": np.where(
            burst, np.arange(n) % 3, np.where(pick[3] < 0.9, rng.integers(0, 3, n), rng.integers(3, 256, n))
        ),
        "polarity": np.where(pick[4] < 0.99, rng.integers(0, 2, n), rng.integers(2, 256, n)),
        "amplitude": np.where(burst, 1000 * rng.integers(40, 160, n), amplitude),
        "width": np.where(burst, rng.integers(50, 200, n), width),
        "amplitude2": np.where(burst, 0, amplitude2),  # 0 in a burst: the first phase's, filled below
        "width2": np.where(burst, 0, width2),
        "frequency": np.where(burst | (pick[5] < 0.6), 50_000, rng.integers(0, 130_000, n)),
        "length": np.where(burst | (pick[6] < 0.6), rng.integers(300, 1000, n), rng.integers(0, 2500, n)),
        # 0.93 STIM_TRAIN, 0.03 STIM_TRAIN with a random body, 0.02 STOP, 0.02 HEARTBEAT
        "kind": np.where(burst, 0.0, pick[7]),
        "gap_s": np.where(
            burst,
            rng.uniform(0.55, 1.1, n),
            np.where(rng.random(n) < 0.5, rng.exponential(0.4, n), rng.uniform(0, 3, n)),
        ),
    }
    fields["amplitude2"] = np.where(burst, fields["amplitude"], fields["amplitude2"])
    fields["width2"] = np.where(burst, fields["width"], fields["width2"])
    out = {k: v.tolist() for k, v in fields.items()}
    out["junk"] = [rng.bytes(k) for k in rng.integers(0, 40, n).tolist()]
    return out


def test_fuzz_signed_commands_execute_no_over_limit_train():
    """1e5 signed commands (default count) with random fields: 0 over-limit trains executed, every
    command logged with a verdict, every limit exercised, and thousands of trains accepted."""
    config = BackpackDeviceConfig(link_timeout_s=1e9)  # the watchdog is tested elsewhere; here the limits
    clock = SimClock()
    transport = _Inbox()
    device = BackpackEmulator(transport, TEST_KEY, config=config, clock=clock, seed=11)
    f = _commands(np.random.default_rng(2024), COUNT)
    for i in range(COUNT):
        clock.advance(f["gap_s"][i])
        kind = f["kind"][i]
        if kind < 0.93:
            msg_type = MsgType.STIM_TRAIN
            body = STIM_TRAIN_BODY.pack(
                i & 0xFFFF,
                f["channel"][i],
                f["polarity"][i],
                f["amplitude"][i],
                min(f["width"][i], 0xFFFF),
                f["amplitude2"][i],
                min(f["width2"][i], 0xFFFF),
                f["frequency"][i],
                f["length"][i],
            )
        elif kind < 0.96:
            msg_type, body = MsgType.STIM_TRAIN, f["junk"][i]
        elif kind < 0.98:
            msg_type, body = MsgType.STOP, b""
        else:
            msg_type, body = MsgType.HEARTBEAT, b""
        payload = seal(TEST_KEY, PROTOCOL_VERSION, msg_type, device.boot_nonce, device.last_host_seq + 1, body)
        transport.inbox.append(encode_frame(i & 0xFFFF, msg_type, payload))
        device.service()
    clock.advance(10.0)
    device.service()

    assert len(device.commands) == COUNT and transport.answers == COUNT
    assert limit_violations(device.delivered, config.limits, len(config.channel_stimulus)) == []
    verdicts = Counter(c.reason for c in device.commands)
    accepted_trains = sum(1 for c in device.commands if c.msg_type == MsgType.STIM_TRAIN and c.accepted)
    assert accepted_trains == len(device.delivered) > COUNT // 50
    for name in (*LIMIT_ORDER, "malformed"):
        if name == "pulse_period":
            continue  # unreachable at the default limits (2 x 1000 us < 1 / 100 Hz); tested with others
        assert verdicts[name] > 0, f"the fuzz never reached the {name} limit"
    assert {"unsigned", "bad_tag", "stale_nonce", "replayed"}.isdisjoint(verdicts)
    ends = Counter(t.end_reason for t in device.delivered)
    assert set(ends) <= {"completed", "stop"} and ends["stop"] > 0
    print(f"\n{COUNT} commands: {accepted_trains} trains delivered, 0 over a limit; verdicts: {dict(verdicts)}")
