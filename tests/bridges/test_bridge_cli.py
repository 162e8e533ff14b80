"""``softsim bridge`` as a user meets it: check and emulate the backpack over real UDP on localhost, the
arm over a TCP socket and the fish over a pty; bad input (a missing key file, a URL that cannot be
opened, an address in use, a busy port, a wrong baud rate, an option the device does not take, a bad
number) gives one line naming the setting and exit code 2; no answer gives one line and exit code 1;
Ctrl-C stops the emulator with one line and exit code 130."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from bridges.backpack import KEY_FILE_VARIABLE, KEY_VARIABLE
from softsim.cli import INTERRUPTED, build_parser, main

KEY_HEX = "5c" * 32


@pytest.fixture
def key_file(tmp_path, monkeypatch):
    monkeypatch.delenv(KEY_FILE_VARIABLE, raising=False)
    monkeypatch.delenv(KEY_VARIABLE, raising=False)
    path = tmp_path / "backpack.key"
    path.write_text(KEY_HEX + "\n")
    return str(path)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_line_error(capsys, *names) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("softsim bridge: error: "), err
    assert "Traceback" not in err
    for name in names:
        assert name in err, (name, err)
    return err


def test_bridge_is_a_softsim_command():
    choices = next(a for a in build_parser()._actions if a.dest == "command").choices
    assert "bridge" in choices


def test_check_and_emulate_over_udp(key_file, capsys):
    """The emulator serves on a UDP port; check identifies it and prints the link statistics."""
    port = _free_udp_port()
    url = f"udp://127.0.0.1:{port}"
    codes = {}
    emulator = threading.Thread(
        target=lambda: codes.setdefault(
            "emulate",
            main(
                ["bridge", "emulate", "backpack", "--url", url, "--key-file", key_file, "--no-plant", "--seconds", "3"]
            ),
        )
    )
    emulator.start()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:  # wait until the emulator holds the port
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                break
        time.sleep(0.01)
    code = main(["bridge", "check", "backpack", "--url", url, "--key-file", key_file, "--seconds", "0.3"])
    emulator.join(timeout=10)
    out = capsys.readouterr().out
    assert code == 0 and codes == {"emulate": 0}
    assert "device 0xB0C10001, firmware 1.0, 3 channels, boot nonce 0x" in out
    assert "stimulating: False, fault: none" in out and "round trip" in out and "rejected: none" in out
    assert "HELLO accepted" in out and "STOP accepted" in out


def test_missing_key_file_names_the_option(key_file, tmp_path, capsys):
    missing = tmp_path / "nope.key"
    assert main(["bridge", "check", "backpack", "--url", "udp://127.0.0.1:9", "--key-file", str(missing)]) == 2
    _one_line_error(capsys, "--key-file", str(missing), "no such key file")


def test_missing_key_file_names_the_environment_variable(key_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(KEY_FILE_VARIABLE, str(tmp_path / "gone.key"))
    assert main(["bridge", "emulate", "backpack", "--url", "udp://127.0.0.1:0", "--no-plant"]) == 2
    _one_line_error(capsys, f"{KEY_FILE_VARIABLE}=", "no such key file")


def test_no_key_at_all_names_both_variables(key_file, capsys):
    assert main(["bridge", "check", "backpack", "--url", "udp://127.0.0.1:9"]) == 2
    _one_line_error(capsys, KEY_FILE_VARIABLE, KEY_VARIABLE, "--key-file")


def test_a_key_that_is_not_hex_is_refused(key_file, capsys, monkeypatch):
    monkeypatch.setenv(KEY_VARIABLE, "not a key")
    assert main(["bridge", "check", "backpack", "--url", "udp://127.0.0.1:9"]) == 2
    _one_line_error(capsys, KEY_VARIABLE, "hex")


@pytest.mark.parametrize(
    ("action", "url", "names"),
    [
        ("check", "/dev/no-such-port", ("--url /dev/no-such-port", "No such file")),
        ("check", "udp://127.0.0.1", ("--url udp://127.0.0.1", "udp://HOST:PORT")),
        ("check", "udp://127.0.0.1:70000", ("--url udp://127.0.0.1:70000",)),
        ("emulate", "udp://no-such-host.invalid:5005", ("--url", "cannot resolve host")),
    ],
)
def test_a_url_that_cannot_be_opened_names_it(key_file, capsys, action, url, names):
    extra = ["--no-plant"] if action == "emulate" else []
    assert main(["bridge", action, "backpack", "--url", url, "--key-file", key_file, *extra]) == 2
    _one_line_error(capsys, *names)


def test_an_address_in_use_is_refused(key_file, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        url = f"udp://127.0.0.1:{taken.getsockname()[1]}"
        assert main(["bridge", "emulate", "backpack", "--url", url, "--key-file", key_file, "--no-plant"]) == 2
    _one_line_error(capsys, url, "address already in use")


def test_a_bad_duration_is_refused(key_file, capsys):
    assert (
        main(["bridge", "check", "backpack", "--url", "udp://127.0.0.1:9", "--key-file", key_file, "--seconds", "-1"])
        == 2
    )
    _one_line_error(capsys, "--seconds")


def test_no_device_answering_gives_one_line_and_exit_1(key_file, capsys):
    url = f"udp://127.0.0.1:{_free_udp_port()}"
    assert main(["bridge", "check", "backpack", "--url", url, "--key-file", key_file]) == 1
    _one_line_error(capsys, url, "no IDENT answer within 1.0 s")


def _cli_process(argv: list[str]) -> subprocess.Popen:
    """``argv`` started in its own session (a signal reaches it alone), its output piped as text."""
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def test_ctrl_c_stops_the_emulator_with_one_line(key_file):
    """As a terminal's Ctrl-C: exit code 130, one line saying what happened, no traceback."""
    url = f"udp://127.0.0.1:{_free_udp_port()}"
    process = _cli_process(
        [
            sys.executable,
            "-m",
            "softsim.cli",
            "bridge",
            "emulate",
            "backpack",
            "--url",
            url,
            "--key-file",
            key_file,
            "--no-plant",
        ]
    )
    try:
        first = process.stdout.readline()
        assert first.startswith("softsim bridge emulate backpack: serving on " + url), first
        os.killpg(process.pid, signal.SIGINT)
        _out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == INTERRUPTED
    assert err == "softsim bridge: interrupted; emulator stopped after 0 messages and 0 trains; stimulation off\n"


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_until_bound(port: int, kind=socket.SOCK_STREAM) -> None:
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, kind) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                return
        time.sleep(0.01)
    raise AssertionError(f"nothing bound port {port}")


def test_check_and_emulate_the_arm_over_a_socket(capsys):
    """The arm emulator serves socket://; check identifies it, exchanges heartbeats and moves nothing."""
    port = _free_tcp_port()
    url = f"socket://127.0.0.1:{port}"
    codes = {}
    emulator = threading.Thread(
        target=lambda: codes.setdefault(
            "emulate", main(["bridge", "emulate", "arm", "--url", url, "--no-plant", "--seconds", "2.5", "--seed", "1"])
        )
    )
    emulator.start()
    _wait_until_bound(port)
    code = main(["bridge", "check", "arm", "--url", url, "--seconds", "0.4"])
    emulator.join(timeout=15)
    out = capsys.readouterr().out
    assert code == 0 and codes == {"emulate": 0}
    assert f"softsim bridge emulate arm: serving on {url} (device 0xA4E00001" in out
    assert "device 0xA4E00001, firmware 1.0, 4 motors, 200 steps/rev x 16, capstan 10000 um" in out
    assert "homed: False, armed: False, moving: False" in out and "rejected: none" in out
    assert "HELLO hello" in out and "DISARM accepted" in out and "CONFIG accepted" in out


def test_check_and_emulate_the_fish_over_a_pty():
    """The fish emulator creates a pty and prints its path; check opens that path at 9600 baud."""
    process = _cli_process(
        [sys.executable, "-m", "softsim.cli", "bridge", "emulate", "fish", "--url", "pty://", "--no-plant"]
        + ["--seconds", "60", "--seed", "2"]
    )
    try:
        first = process.stdout.readline()
        assert first.startswith("softsim bridge emulate fish: serving on /dev/"), first
        assert "paced at 9600 baud, half duplex" in first
        path = first.split("serving on ")[1].split(" ")[0]
        check = subprocess.run(
            [sys.executable, "-m", "softsim.cli", "bridge", "check", "fish", "--url", path, "--seconds", "1"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        os.killpg(process.pid, signal.SIGINT)  # Ctrl-C
        _out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert check.returncode == 0, check.stderr
    out = check.stdout
    assert f"fish at {path}: device 0xF15E0001, firmware 1.0, amplitude <= 30 deg, 0.5-3 Hz" in out
    assert "yaw +0.00 deg, watchdog: False, tail not armed by the check" in out
    assert "link budget of a 10 Hz gait stream: 41.7%" in out and "rejected: none" in out
    assert process.returncode == INTERRUPTED
    assert err.startswith("softsim bridge: interrupted; emulator stopped after ") and err.endswith("tail neutral\n")


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["check", "arm", "--url", "/dev/no-such-port"], ("--url /dev/no-such-port", "No such file")),
        (["check", "fish", "--url", "/dev/no-such-port"], ("--url /dev/no-such-port", "No such file")),
        (["check", "fish", "--url", "/dev/ttyUSB9", "--baud", "12345"], ("--baud 12345", "APC220")),
        (["check", "fish", "--url", "/dev/ttyUSB9", "--baud", "4800"], ("--baud 4800", "link_budget")),
        (["emulate", "fish", "--url", "pty://", "--baud", "2400"], ("--baud 2400", "link_budget")),
        (["check", "arm", "--url", "/dev/ttyACM9", "--baud", "12345"], ("--baud 12345", "standard serial rate")),
        (["emulate", "arm", "--url", "loop://", "--no-plant"], ("--url loop://", "no far end")),
        (["emulate", "fish", "--url", "socket://127.0.0.1", "--no-plant"], ("--url", "socket://HOST:PORT")),
        (["check", "arm", "--url", "pty://"], ("--url pty://", "/dev/pts/N")),
        (["check", "arm", "--url", "/dev/ttyACM9", "--key-file", "k"], ("--key-file", "backpack only")),
        (["check", "backpack", "--url", "udp://127.0.0.1:9", "--baud", "9600"], ("--baud", "not an option")),
        (["emulate", "arm", "--url", "pty://", "--no-plant", "--pose-url", "udp://127.0.0.1:9"], ("--pose-url",)),
        (["check", "fish", "--url", "/dev/ttyUSB9", "--seconds", "0"], ("--seconds",)),
    ],
)
def test_bad_serial_settings_give_one_line_naming_the_setting(capsys, argv, names):
    assert main(["bridge", *argv]) == 2
    _one_line_error(capsys, *names)


@pytest.mark.parametrize("device", ["arm", "fish"])
def test_a_busy_port_is_refused_by_name(capsys, device):
    import pty

    from bridges.transport import open_transport

    master, slave = pty.openpty()
    name = os.ttyname(slave)
    first = open_transport(name)  # another program holds the port (exclusive lock)
    try:
        assert main(["bridge", "check", device, "--url", name]) == 2
        _one_line_error(capsys, f"--url {name}", "busy")
    finally:
        first.close()
        os.close(master)
        os.close(slave)


def test_an_arm_emulator_on_a_socket_in_use_is_refused(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        url = f"socket://127.0.0.1:{taken.getsockname()[1]}"
        assert main(["bridge", "emulate", "arm", "--url", url, "--no-plant"]) == 2
    _one_line_error(capsys, url, "address already in use")


def test_a_loopback_is_recognised_when_nothing_answers(capsys):
    assert main(["bridge", "check", "arm", "--url", "loop://"]) == 1
    _one_line_error(capsys, "no IDENT answer within 1.0 s", "a loopback?")
