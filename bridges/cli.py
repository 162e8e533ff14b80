"""``softsim bridge``: check a device's link, or serve a device emulator for manual runs.

::

    softsim bridge check backpack --url udp://192.168.4.1:5005 [--key-file KEY] [--seconds 1]
    softsim bridge check arm --url /dev/ttyACM0 [--baud 115200] [--pose-url udp://0.0.0.0:5006]
    softsim bridge check fish --url /dev/ttyUSB0 [--baud 9600]
    softsim bridge emulate backpack --url udp://127.0.0.1:5005 [--key-file KEY] [--seed N] [--no-plant]
    softsim bridge emulate arm --url pty:// [--pose-url udp://127.0.0.1:5006] [--seed N] [--no-plant]
    softsim bridge emulate fish --url socket://127.0.0.1:7000 [--baud 9600] [--no-pacing] [--no-plant]

``check`` opens the link, identifies the device, exchanges heartbeats for ``--seconds`` and prints the
link statistics. It moves nothing: the backpack is not stimulated, the arm is disarmed and not homed,
the fish's tail is not armed. ``emulate`` serves the emulated firmware until Ctrl-C or ``--seconds``,
printing every command it refuses and everything it does by itself. The arm and fish emulators serve a
serial URL: ``socket://HOST:PORT`` (a TCP server; the host opens the same URL), ``pty://`` (a new
pseudo-terminal, whose path it prints) or a path (one end of a socat pair). The fish emulator paces its
link at ``--baud`` / 10 bytes per second, half duplex, as the APC220 does (``--no-pacing`` turns it
off). The backpack's key comes from ``--key-file``, ``SOFTSIM_BACKPACK_KEY_FILE`` or
``SOFTSIM_BACKPACK_KEY``.

Bad settings (a URL that cannot be opened, an address in use, a busy port, a baud rate the device cannot
run, a missing key file) raise :class:`~bridges.errors.ConfigError`, which the ``softsim`` command
prints in one line with exit code 2; a link that opens but where no device answers, or a device fault,
prints one line and exits with code 1.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable

from bridges.errors import BridgeError, ConfigError, LimitViolation

DEVICES = ("arm", "backpack", "fish")
"""Devices the ``check`` and ``emulate`` actions know."""

DEFAULT_BAUD = {"arm": 115200, "fish": 9600}
"""Line rate of each serial device [baud]."""

SERIAL_BAUDRATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000)
"""Rates ``--baud`` accepts for the arm's USB serial link [baud]."""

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
        + ").",
    )
    actions = parser.add_subparsers(dest="bridge_action", required=True)
    check = actions.add_parser("check", help="open the link, identify the device, print link statistics")
    check.add_argument("device", choices=DEVICES)
    check.add_argument("--url", required=True, help="the device's link: udp://HOST:PORT, a serial port or URL")
    check.add_argument("--key-file", default=None, help="backpack: file holding the key as hex (default: env)")
    check.add_argument("--baud", type=int, default=None, help="arm, fish: line rate [baud] (115200, 9600)")
    check.add_argument("--pose-url", default=None, help="arm: also listen for tip poses here, e.g. udp://0.0.0.0:5006")
    check.add_argument("--seconds", type=float, default=1.0, help="how long to exchange heartbeats [s]")
    check.set_defaults(func=_check)
    emulate = actions.add_parser("emulate", help="serve a device emulator on a URL until Ctrl-C")
    emulate.add_argument("device", choices=DEVICES)
    emulate.add_argument("--url", required=True, help="where to serve: udp://HOST:PORT, socket://HOST:PORT, pty://")
    emulate.add_argument(
        "--key-file", default=None, help="backpack: file holding the key as hex (default: environment)"
    )
    emulate.add_argument("--baud", type=int, default=None, help="arm, fish: line rate [baud] (115200, 9600)")
    emulate.add_argument("--pose-url", default=None, help="arm: send the tip's pose there, e.g. udp://127.0.0.1:5006")
    emulate.add_argument("--no-pacing", action="store_true", help="fish: pass bytes at once, not at the baud rate")
    emulate.add_argument("--seed", type=int, default=None, help="seed of the boot nonces or ids and of the plant")
    emulate.add_argument("--no-plant", action="store_true", help="the device alone, without the softsim robot")
    emulate.add_argument("--seconds", type=float, default=None, help="stop after this long [s] (default: never)")
    emulate.set_defaults(func=_emulate)


def _check(args: argparse.Namespace) -> int:
    _options(args)
    return {"arm": _check_arm, "backpack": _check_backpack, "fish": _check_fish}[args.device](args)


def _emulate(args: argparse.Namespace) -> int:
    _options(args)
    return {"arm": _emulate_arm, "backpack": _emulate_backpack, "fish": _emulate_fish}[args.device](args)


def _options(args: argparse.Namespace) -> None:
    """Refuse options the device does not take, and check ``--baud``."""
    device = args.device
    for option, value, devices in (
        ("--key-file", args.key_file, ("backpack",)),
        ("--baud", args.baud, ("arm", "fish")),
        ("--pose-url", args.pose_url, ("arm",)),
        ("--no-pacing", getattr(args, "no_pacing", False), ("fish",)),
    ):
        if value not in (None, False) and device not in devices:
            raise ConfigError(f"{option}: not an option of the {device} ({', '.join(devices)} only)")
    if device in DEFAULT_BAUD:
        baud = DEFAULT_BAUD[device] if args.baud is None else args.baud
        if device == "fish":
            from bridges.fish import FishConfig
            from bridges.fish_protocol import APC220_UART_RATES

            if baud not in APC220_UART_RATES:
                raise ConfigError(
                    f"--baud {baud}: not a UART rate of the APC220 ({', '.join(map(str, APC220_UART_RATES))})"
                )
            try:
                FishConfig(baudrate=baud)
            except LimitViolation as err:
                raise ConfigError(f"--baud {baud}: {err}") from None
        elif baud not in SERIAL_BAUDRATES:
            raise ConfigError(f"--baud {baud}: not a standard serial rate ({', '.join(map(str, SERIAL_BAUDRATES))})")
        args.baud = baud


def _link_failure(err: BridgeError) -> int:
    print(f"softsim bridge: error: {' '.join(str(err).split())}", file=sys.stderr)
    return LINK_FAILURE


def _check_session(bridge, exchange: Callable[[], dict[str, object]]) -> dict[str, object] | None:
    """Configure ``bridge``, print its identity and run ``exchange`` (its state at the end); shut the bridge
    down either way.

    Returns:
        The state interfaces, or None after a link failure (its message printed).

    Raises:
        ValueError: as the bridge raised it (a bad option, not a link failure).
    """
    try:
        bridge.configure()
        print(f"{bridge.name}: {bridge.identity.describe()}")
        return exchange()
    except ValueError:
        raise
    except BridgeError as err:
        _link_failure(err)
        return None
    finally:
        bridge.shutdown()


def _print_link_summary(bridge) -> None:
    """The link statistics, indented, one line each."""
    for line in bridge.stats.summary(bridge.clock()).splitlines():
        print(f"  {line}")


def _check_arm(args: argparse.Namespace) -> int:
    from bridges.arm import ArmBridge, ArmConfig
    from bridges.pose import PoseSource

    seconds = _seconds("--seconds", args.seconds)
    pose = PoseSource(args.pose_url) if args.pose_url else None
    try:
        bridge = ArmBridge(args.url, config=ArmConfig(baudrate=args.baud), pose=pose)
        state = _check_session(bridge, lambda: bridge.probe(seconds))
        if state is None:
            return LINK_FAILURE
        angles = ", ".join(f"{state[f'capstan_{k}/position']:+.4f}" for k in range(4))
        print(f"  homed: {state['arm/homed']}, armed: {state['arm/armed']}, moving: {state['arm/moving']}")
        print(f"  capstan angles [rad]: {angles} (disarmed by the check, nothing moved)")
        if pose is not None:
            tip = pose.latest
            where = "none received" if tip is None else "(" + ", ".join(f"{v:+.4f}" for v in tip.position) + ") m"
            print(f"  tip pose: {where}; {pose.accepted} poses, refused: {dict(pose.rejected) or 'none'}")
        _print_link_summary(bridge)
        return 0
    finally:
        if pose is not None:
            pose.close()


def _check_fish(args: argparse.Namespace) -> int:
    from bridges.fish import FishBridge, FishConfig

    seconds = _seconds("--seconds", args.seconds)
    bridge = FishBridge(args.url, config=FishConfig(baudrate=args.baud))
    state = _check_session(bridge, lambda: bridge.probe(seconds))
    if state is None:
        return LINK_FAILURE
    yaw = state["imu/yaw"]
    imu = "no IMU frame" if yaw is None or state["imu/stale"] else f"yaw {math.degrees(yaw):+.2f} deg"
    print(f"  {imu}, watchdog: {state['device/watchdog']}, tail not armed by the check")
    print(f"  link budget of a {bridge.config.gait_rate_hz:g} Hz gait stream: {state['link/budget']:.1%}")
    _print_link_summary(bridge)
    return 0


def _serve(args, emulator, transport, describe: str, kind: str) -> int:
    """Run ``emulator.service`` in real time until ``--seconds`` (or Ctrl-C)."""
    seconds = _seconds("--seconds", args.seconds, optional=True)
    path = getattr(transport, "path", None) or getattr(getattr(transport, "inner", None), "path", None)
    address = getattr(transport, "address", None) or getattr(getattr(transport, "inner", None), "address", None)
    where = path or (f"socket://{address[0]}:{address[1]}" if address else args.url)
    args.on_interrupt = lambda: f"emulator stopped after {len(emulator.commands)} frames; {kind}"
    print(f"softsim bridge emulate {args.device}: serving on {where} ({describe}); Ctrl-C stops", flush=True)
    end = math.inf if seconds is None else time.monotonic() + seconds
    while time.monotonic() < end:
        emulator.service(wait_s=0.001)
    print(f"emulator stopped after {len(emulator.commands)} frames")
    return 0


def _printer(start: float, msg_types, quiet_types: tuple[int, ...]):
    """A record printer for the arm and fish emulators: refusals and events; accepted heartbeats and
    setpoints (``quiet_types``) are too many to print."""

    def show(record) -> None:
        if hasattr(record, "result"):
            if record.result == "accepted" and record.msg_type in quiet_types:
                return
            try:
                name = msg_types(record.msg_type).name
            except ValueError:
                name = f"type 0x{record.msg_type:02X}"
            print(f"{record.time_s - start:10.3f} s  {name} {record.result}", flush=True)
        else:
            print(f"{record.time_s - start:10.3f} s  {record.kind}: {record.detail}", flush=True)

    return show


def _emulate_arm(args: argparse.Namespace) -> int:
    from bridges.arm_protocol import MsgType
    from bridges.emulators.arm import ArmEmulator, make_arm_plant
    from bridges.transport import open_transport

    if args.pose_url and args.no_plant:
        raise ConfigError("--pose-url: the tip's pose comes from the plant; drop --no-plant")
    _seconds("--seconds", args.seconds, optional=True)
    transport = open_transport(args.url, listen=True, baudrate=args.baud)
    pose = None
    try:
        pose = open_transport(args.pose_url, setting="--pose-url") if args.pose_url else None
        plant = None if args.no_plant else make_arm_plant(seed=args.seed or 0)
        show = _printer(time.monotonic(), MsgType, (MsgType.HEARTBEAT, MsgType.SET_TARGETS))
        emulator = ArmEmulator(transport, plant=plant, pose_transport=pose, seed=args.seed, on_record=show)
        describe = (
            f"device 0x{emulator.config.device_id:08X}, boot id 0x{emulator.boot_id:04X}, "
            f"{'with' if plant is not None else 'without'} a softsim arm"
            + (f", tip poses to {args.pose_url}" if pose is not None else "")
        )
        return _serve(args, emulator, transport, describe, "motors stopped")
    finally:
        transport.close()
        if pose is not None:
            pose.close()


def _emulate_fish(args: argparse.Namespace) -> int:
    from bridges.device_end import PacedTransport
    from bridges.emulators.fish import FishEmulator, make_fish_plant
    from bridges.fish_protocol import MsgType
    from bridges.transport import open_transport

    _seconds("--seconds", args.seconds, optional=True)
    transport = open_transport(args.url, listen=True, baudrate=args.baud)
    try:
        served = transport if args.no_pacing else PacedTransport(transport, args.baud / 10.0, half_duplex=True)
        plant = None if args.no_plant else make_fish_plant(seed=args.seed or 0)
        show = _printer(time.monotonic(), MsgType, (MsgType.HEARTBEAT, MsgType.SET_GAIT))
        emulator = FishEmulator(served, plant=plant, seed=args.seed, on_record=show)
        pacing = "no pacing" if args.no_pacing else f"paced at {args.baud} baud, half duplex"
        describe = (
            f"device 0x{emulator.config.device_id:08X}, boot id 0x{emulator.boot_id:04X}, {pacing}, "
            f"{'with' if plant is not None else 'without'} a softsim fish"
        )
        return _serve(args, emulator, served, describe, "tail neutral")
    finally:
        transport.close()


def _seconds(name: str, value, *, optional: bool = False):
    if value is None and optional:
        return None
    if value is None or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} = {value!r} must be a number of seconds > 0")
    return float(value)


def _check_backpack(args: argparse.Namespace) -> int:
    from bridges.backpack import BackpackBridge, load_backpack_key

    seconds = _seconds("--seconds", args.seconds)
    key = load_backpack_key(key_file=args.key_file)
    bridge = BackpackBridge(args.url, key)

    def exchange() -> dict[str, object]:
        bridge.activate()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            bridge.read()
            time.sleep(POLL_PERIOD_S)
        state = bridge.read()
        bridge.deactivate()
        return state

    state = _check_session(bridge, exchange)
    if state is None:
        return LINK_FAILURE
    print(f"  stimulating: {state['stim/active']}, fault: {state['device/fault']}")
    _print_link_summary(bridge)
    return 0


def _emulate_backpack(args: argparse.Namespace) -> int:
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
