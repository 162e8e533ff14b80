"""The plumbing every emulated firmware shares: frame intake, replies, boot ids and the logs.

:class:`EmulatedFirmware` is the base of :class:`~bridges.emulators.arm.ArmEmulator`,
:class:`~bridges.emulators.fish.FishEmulator` and :class:`~bridges.emulators.backpack.BackpackEmulator`;
each adds its protocol, its checks and its plant.
"""

from __future__ import annotations

import logging
import random
import secrets
from collections.abc import Callable

from bridges.emulators.records import EventRecord
from bridges.framing import SEQ_MODULUS, Frame, FrameDecoder, encode_frame
from bridges.transport import Transport


class EmulatedFirmware:
    """The shared part of an emulated device's firmware behind a transport.

    Subclasses set :attr:`_logger` (their module's logger) and create ``self._decoder`` and
    ``self._frame_seq`` in their boot. Events are :class:`~bridges.emulators.records.EventRecord`.

    Args:
        transport: the device end of the link.
        config: device settings.
        clock: monotonic time source [s] (the :class:`~bridges.linkdouble.SimClock` in tests).
        plant: the softsim plant behind the device, or None.
        seed: seed of the boot ids; None draws them from ``secrets``.
        on_record: called with each command and event record as it is logged.
    """

    _logger: logging.Logger
    """Where events are logged (the emulator's module logger)."""
    _decoder: FrameDecoder
    _frame_seq: int

    def __init__(
        self,
        transport: Transport,
        *,
        config,
        clock: Callable[[], float],
        plant=None,
        seed: int | None = None,
        on_record: Callable[[object], None] | None = None,
    ):
        self.transport = transport
        self.config = config
        self.clock = clock
        self.plant = plant
        self._on_record = on_record
        self._rng = random.Random(seed) if seed is not None else secrets.SystemRandom()
        self.commands: list = []
        """Every host frame, with its verdict (kept across reboots)."""
        self.events: list = []
        """Everything the device did by itself (kept across reboots)."""
        self.boot_count = 0
        """Reboots since construction."""
        self._plant_t0_s = self.clock()
        self._plant_steps = 0
        self.last_observation = None
        """The plant's last observation, or None."""
        self.plant_running = plant is not None
        """Whether the plant is stepped as time passes (from construction on; see :meth:`hold_plant`)."""

    def hold_plant(self) -> None:
        """Stop stepping the plant (it keeps its state) until :meth:`start_plant`: e.g. while the host
        connects and homes before a trial."""
        self.plant_running = False

    def start_plant(self) -> None:
        """Restart the plant behind the device at rest from now on (a trial begins): ``plant.reset()``, and
        its periods counted from this moment. Needs a plant."""
        if self.plant is None:
            raise ValueError("start_plant: this device has no plant")
        self.plant_running = True
        self.last_observation = self.plant.reset()
        self._plant_t0_s = self.clock()
        self._plant_steps = 0
        self._on_plant_observation(self.last_observation, self._plant_t0_s)

    def _on_plant_observation(self, obs, time_s: float) -> None:
        """What the device does with each plant observation (e.g. send a pose); nothing by default."""

    @property
    def decoder(self) -> FrameDecoder:
        """The frame decoder of the current boot (its rejection counters)."""
        return self._decoder

    # ---- frames ----------------------------------------------------------------------------------------
    def _receive(self, wait_s: float, handle: Callable[[list[Frame]], None]) -> None:
        """Read every byte waiting (up to ``wait_s`` [s] for the first) and pass each batch of decoded
        frames to ``handle``; a datagram transport's packet never carries a frame over into the next."""
        data = self.transport.receive(wait_s)
        while data:
            frames = self._decoder.feed(data)
            if self.transport.datagram:
                self._decoder.flush()
            handle(frames)
            data = self.transport.receive(0.0)

    def _send(self, msg_type: int, body: bytes) -> None:
        self.transport.send(encode_frame(self._frame_seq, msg_type, body))
        self._frame_seq = (self._frame_seq + 1) % SEQ_MODULUS

    def _draw_boot_id(self, old: int, bits: int) -> int:
        """A fresh random boot id of ``bits`` bits, neither ``old`` nor 0."""
        new = old
        while new in (old, 0):
            new = self._rng.getrandbits(bits)
        return new

    # ---- logs ------------------------------------------------------------------------------------------
    def _log(self, record) -> None:
        self.commands.append(record)
        if self._on_record is not None:
            self._on_record(record)

    def _event(self, kind: str, detail: str) -> None:
        record = EventRecord(self.clock(), kind, detail)
        self.events.append(record)
        self._logger.info("%.6f s %s: %s", record.time_s, kind, detail)
        if self._on_record is not None:
            self._on_record(record)
