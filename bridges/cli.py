"""``softsim bridge``: check a device's link, or serve a device emulator for manual runs.

::

    softsim bridge check backpack --url udp://192.168.4.1:5005 [--key-file KEY] [--seconds 1]
    softsim bridge emulate backpack --url udp://127.0.0.1:5005 [--key-file KEY] [--seed N] [--no-plant]

``check`` opens the link, identifies the device (IDENT: id, firmware, channels, boot nonce), exchanges
heartbeats for ``--seconds`` without stimulating, stops, and prints the link statistics. ``emulate``
serves the emulated firmware on the URL (bound there) until Ctrl-C or ``--seconds``, printing every
command it judges. The key comes from ``--key-file``, ``SOFTSIM_BACKPACK_KEY_FILE`` or
``SOFTSIM_BACKPACK_KEY``.

Bad settings (a URL that cannot be opened, an address in use, a missing key file) raise
:class:`~bridges.errors.ConfigError`, which the ``softsim`` command prints in one line with exit code 2;
a link that opens but where no device answers, or a device fault, prints one line and exits with code 1.
The arm and fish devices are not written yet.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from bridges.errors import BridgeError, ConfigError

DEVICES = ("backpack",)
"""Devices the ``check`` and ``emulate`` actions know."""

POLL_PERIOD_S = 0.001
"""Period of ``check``'s read loop [s]: short, so that a round trip is timed when its answer arrives
rather than at the next read."""

LINK_FAILURE = 1
"""Exit code when the link opens but the device does not answer or reports a fault."""


def add_cli(sub) -> None:
    """Register ``softsim bridge`` on the ``softsim`` sub-parsers (entry point ``softsim.commands``)."""
    parser = sub.add_parser(
        "bridge",
        help="hardware bridges: check a device's link, serve a device emulator",
        description="Check a device's link, or serve a device emulator for manual runs (devices: "
        + ", ".join(DEVICES)
        + "; the arm and fish are not written yet).",
    )
    actions = parser.add_subparsers(dest="bridge_action", required=True)
    check = actions.add_parser("check", help="open the link, identify the device, print link statistics")
    check.add_argument("device", choices=DEVICES)
    check.add_argument("--url", required=True, help="the device's link, e.g. udp://192.168.4.1:5005")
    check.add_argument("--key-file", default=None, help="file holding the key as hex (default: environment)")
    check.add_argument("--seconds", type=float, default=1.0, help="how long to exchange heartbeats [s]")
    check.set_defaults(func=_check)
    emulate = actions.add_parser("emulate", help="serve a device emulator on a URL until Ctrl-C")
    emulate.add_argument("device", choices=DEVICES)
    emulate.add_argument("--url", required=True, help="where to listen, e.g. udp://127.0.0.1:5005")
    emulate.add_argument("--key-file", default=None, help="file holding the key as hex (default: environment)")
    emulate.add_argument("--seed", type=int, default=None, help="seed of the boot nonces and the animal")
    emulate.add_argument("--no-plant", action="store_true", help="the stimulator alone, without a cockroach")
    emulate.add_argument("--seconds", type=float, default=None, help="stop after this long [s] (default: never)")
    emulate.set_defaults(func=_emulate)


def _seconds(name: str, value, *, optional: bool = False):
    if value is None and optional:
        return None
    if value is None or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} = {value!r} must be a number of seconds > 0")
    return float(value)


def _check(args: argparse.Namespace) -> int:
    from bridges.backpack import BackpackBridge, load_backpack_key

    seconds = _seconds("--seconds", args.seconds)
    key = load_backpack_key(key_file=args.key_file)
    bridge = BackpackBridge(args.url, key)
    try:
        bridge.configure()
        print(f"{bridge.name}: {bridge.identity.describe()}")
        bridge.activate()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            bridge.read()
            time.sleep(POLL_PERIOD_S)
        state = bridge.read()
        bridge.deactivate()
    except ValueError:
        raise
    except BridgeError as err:
        print(f"softsim bridge: error: {' '.join(str(err).split())}", file=sys.stderr)
        return LINK_FAILURE
    finally:
        bridge.shutdown()
    print(f"  stimulating: {state['stim/active']}, fault: {state['device/fault']}")
    for line in bridge.stats.summary(bridge.clock()).splitlines():
        print(f"  {line}")
    return 0


def _emulate(args: argparse.Namespace) -> int:
    from bridges.backpack import load_backpack_key
    from bridges.emulators.backpack import BackpackEmulator, CommandRecord, make_cockroach_plant
    from bridges.framing import PROTOCOL_VERSION
    from bridges.transport import open_transport

    seconds = _seconds("--seconds", args.seconds, optional=True)
    key = load_backpack_key(key_file=args.key_file)
    transport = open_transport(args.url, listen=True)
    try:
        plant = None if args.no_plant else make_cockroach_plant(seed=args.seed or 0)

        def show(record) -> None:
            if isinstance(record, CommandRecord):
                if record.reason == "accepted" and record.msg_type == 0x10:
                    return  # heartbeats: too many to print
                name = _type_name(record.msg_type)
                verdict = "accepted" if record.accepted else f"rejected: {record.reason}"
                train = f" train {record.train_id}" if record.train_id is not None else ""
                print(f"{record.time_s - start:10.3f} s  {name}{train} {verdict}", flush=True)
            else:
                print(f"{record.time_s - start:10.3f} s  {record.kind}: {record.detail}", flush=True)

        start = time.monotonic()
        emulator = BackpackEmulator(transport, key, plant=plant, seed=args.seed, on_record=show)
        address = getattr(transport, "address", None)
        where = f"udp://{address[0]}:{address[1]}" if address else args.url
        args.on_interrupt = lambda: (
            f"emulator stopped after {len(emulator.commands)} messages and {len(emulator.delivered)} trains; "
            "stimulation off"
        )
        print(
            f"softsim bridge emulate backpack: serving on {where} (protocol {PROTOCOL_VERSION}, device "
            f"0x{emulator.config.device_id:08X}, boot nonce 0x{emulator.boot_nonce:08X}, "
            f"{'with' if plant is not None else 'without'} a cockroach); Ctrl-C stops",
            flush=True,
        )
        end = math.inf if seconds is None else time.monotonic() + seconds
        while time.monotonic() < end:
            emulator.service(wait_s=0.001)
    finally:
        transport.close()
    print(f"emulator stopped after {len(emulator.commands)} messages and {len(emulator.delivered)} trains")
    return 0


def _type_name(msg_type: int) -> str:
    from bridges.backpack import MsgType

    try:
        return MsgType(msg_type).name
    except ValueError:
        return f"type 0x{msg_type:02X}"
