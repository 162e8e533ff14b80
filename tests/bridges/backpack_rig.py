"""Shared by the backpack tests, imported as ``backpack_rig`` (pytest puts this directory on sys.path,
as for every test directory without ``__init__.py``): host bridge and emulated firmware on a seeded link
double and a simulated clock, a raw sender that puts arbitrary frames straight at the device, and an
independent check that delivered trains respected the limits."""

from __future__ import annotations

import random

from bridge_rig import BridgeRig

from bridges.auth import seal
from bridges.backpack import RHS2116_MAX_CODE, STIM_TRAIN_BODY, BackpackBridge, StimTrain
from bridges.emulators.backpack import BackpackEmulator
from bridges.framing import PROTOCOL_VERSION, encode_frame
from bridges.linkdouble import LinkDouble, LinkFaults, SimClock

TEST_KEY = bytes.fromhex("8f1c0b7e5a3d29c4e6f0a1b2c3d4e5f60718293a4b5c6d7e8f90a1b2c3d4e5f6")
"""A key for tests only (no device holds it)."""

OTHER_KEY = bytes.fromhex("00" * 31 + "01")
"""A wrong key."""

TICK_S = 0.001
"""The emulated firmware's main-loop period [s]."""

BASE_TRAIN = dict(channel=0, amplitude_ua=100.0, phase_width_us=200.0, frequency_hz=50.0, train_length_s=0.5)
"""A train inside every default limit: 100 uA x 200 us = 20 nC per phase, 50 Hz, 0.5 s (the paper's)."""


def train(**changes) -> StimTrain:
    """:data:`BASE_TRAIN` with ``changes``."""
    return StimTrain(**{**BASE_TRAIN, **changes})


def raw_body(t: StimTrain, train_id: int = 1) -> bytes:
    """A STIM_TRAIN body for ``t`` without any host-side check (values rounded to the wire's units)."""
    a2 = t.amplitude_ua if t.second_amplitude_ua is None else t.second_amplitude_ua
    w2 = t.phase_width_us if t.second_phase_width_us is None else t.second_phase_width_us
    return STIM_TRAIN_BODY.pack(
        train_id,
        t.channel,
        int(t.polarity),
        round(t.amplitude_ua * 1000),
        round(t.phase_width_us),
        round(a2 * 1000),
        round(w2),
        round(t.frequency_hz * 1000),
        round(t.train_length_s * 1000),
    )


class Rig(BridgeRig):
    """Host bridge + emulator on one simulated clock and link double.

    The emulator's main loop runs every :data:`TICK_S` on the clock; :meth:`run` is the host's control
    loop; :meth:`send_raw` bypasses the host and puts a frame at the device (as an attacker or a buggy
    host would), and :attr:`sent` taps every datagram the host end sent.
    """

    def __init__(self, *, seed=0, faults=None, device_config=None, host_config=None, plant=None, tick_s=TICK_S):
        self.clock = SimClock()
        self.link = LinkDouble(self.clock, seed=seed, faults=faults if faults is not None else LinkFaults())
        self.device = BackpackEmulator(
            self.link.device, TEST_KEY, config=device_config, clock=self.clock, plant=plant, seed=seed
        )
        if tick_s is not None:
            self.clock.every(tick_s, self.device.service)
        self.bridge = BackpackBridge(
            self.link.host, TEST_KEY, config=host_config, clock=self.clock, challenge=random.Random(seed).randbytes
        )
        self.tap_host()
        self._raw_seq = 0x8000

    def start(self) -> BackpackBridge:
        return super().start()

    def signed(self, msg_type: int, body: bytes = b"", *, key=TEST_KEY, nonce=None, auth_seq=None, sealed_type=None):
        """An authenticated payload: the device's current nonce and next sequence number by default."""
        return seal(
            key,
            PROTOCOL_VERSION,
            msg_type if sealed_type is None else sealed_type,
            self.device.boot_nonce if nonce is None else nonce,
            self.device.last_host_seq + 1 if auth_seq is None else auth_seq,
            body,
        )

    def send_raw(self, msg_type: int, payload: bytes) -> bytes:
        """Send one frame straight to the device; return its wire bytes."""
        wire = encode_frame(self._raw_seq, msg_type, payload)
        self._raw_seq = (self._raw_seq + 1) % 65536
        self.link.host.send(wire)
        return wire

    def drain_host(self) -> None:
        """Discard what the device sent to the host end (when the bridge is not reading)."""
        while self.link.host.receive(0.0):
            pass


def limit_violations(delivered, limits, channel_count: int) -> list[str]:
    """Every way the delivered trains break ``limits``, checked from the chip's registers.

    Written from the limit definitions in docs/bridges.md, independently of the host's and the device's
    checks: per train the channel, amplitudes (codes x step), step, widths, balance, charge, frequency,
    pulse period, length and time run; across trains, overlap, rest per channel and the duty budget
    over every window ending at a train's end (the windows of largest use).
    """
    out = []
    cap_na = limits.amplitude_cap_ua * 1000
    budget_us = limits.duty_max_fraction * limits.duty_window_s * 1e6
    for t in delivered:
        name = f"train {t.train_id} at {t.start_us} us"
        if not 0 <= t.channel < channel_count:
            out.append(f"{name}: channel {t.channel}")
        if t.step_na not in limits.step_sizes_na:
            out.append(f"{name}: step {t.step_na} nA")
        for code, width in ((t.first_code, t.first_width_us), (t.second_code, t.second_width_us)):
            if not 0 < code <= RHS2116_MAX_CODE or code * t.step_na > cap_na:
                out.append(f"{name}: amplitude {code} x {t.step_na} nA")
            if not limits.phase_width_min_us <= width <= limits.phase_width_max_us:
                out.append(f"{name}: phase width {width} us")
            if code * t.step_na * width > limits.phase_charge_max_nc * 1e6:
                out.append(f"{name}: phase charge {code * t.step_na * width / 1e6} nC")
        if t.first_code * t.first_width_us != t.second_code * t.second_width_us:
            out.append(f"{name}: unbalanced")
        if not limits.frequency_min_hz * 1000 <= t.frequency_mhz <= limits.frequency_max_hz * 1000:
            out.append(f"{name}: frequency {t.frequency_mhz} mHz")
        if (t.first_width_us + t.second_width_us) * 1e-6 >= 1000.0 / t.frequency_mhz:
            out.append(f"{name}: pulse longer than its period")
        if not 0 < t.length_us <= limits.train_length_max_s * 1e6:
            out.append(f"{name}: length {t.length_us} us")
        if t.end_us is None or not 0 <= t.end_us - t.start_us <= t.length_us:
            out.append(f"{name}: ran {None if t.end_us is None else t.end_us - t.start_us} us of {t.length_us}")
    if out:
        return out
    ordered = sorted(delivered, key=lambda t: t.start_us)
    last_end: dict[int, int] = {}
    first_in_window = 0
    for i, t in enumerate(ordered):
        if i and t.start_us < ordered[i - 1].end_us:
            out.append(f"trains {ordered[i - 1].train_id} and {t.train_id} overlap")
        if t.channel in last_end and t.start_us - last_end[t.channel] < limits.rest_min_s * 1e6:
            out.append(f"train {t.train_id}: rest {(t.start_us - last_end[t.channel]) / 1e6} s")
        last_end[t.channel] = t.end_us
        window_start = t.end_us - limits.duty_window_s * 1e6
        while ordered[first_in_window].end_us <= window_start:
            first_in_window += 1
        used = sum(
            max(0, min(p.end_us, t.end_us) - max(p.start_us, window_start)) for p in ordered[first_in_window : i + 1]
        )
        if used > budget_us:
            out.append(f"train {t.train_id}: {used / 1e6} s of stimulation in the window ending at its end")
    return out
