"""The ``softsim`` command line as a new user meets it: sub-commands from entry points, no Warp noise on a
CPU machine, bad paths refused before any work with one line and exit code 2, Ctrl-C with one line and
exit code 130."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from softsim.cli import ENTRY_POINT_GROUP, INTERRUPTED, build_parser, main

REPO = Path(__file__).resolve().parents[2]


def _softsim(*args, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "softsim.cli", *args], capture_output=True, text=True, timeout=300, **kwargs
    )


def test_sub_commands_come_from_entry_points():
    from importlib.metadata import entry_points

    names = {e.name for e in entry_points(group=ENTRY_POINT_GROUP)}
    assert {"demo", "datagen", "train", "run"} <= names
    parser = build_parser()
    choices = next(a for a in parser._actions if a.dest == "command").choices
    assert names == set(choices)


def test_the_core_cli_names_no_higher_layer():
    """softsim is the lowest layer: its CLI finds control's and scenes' commands by entry point only."""
    source = (REPO / "softsim" / "cli.py").read_text()
    for layer in ("control", "scenes", "bridges"):
        assert f'"{layer}.' not in source and f"import {layer}" not in source and f"from {layer}" not in source


def test_no_cuda_driver_warning_on_a_cpu_machine():
    import warp as wp

    from softsim.device import warp

    warp()
    if wp.is_cuda_available():
        pytest.skip("this machine has a CUDA device: Warp prints no driver warning")
    done = _softsim("demo", "arm", "--seconds", "0.02", "--out", "", "--device", "cpu")
    assert done.returncode == 0, done.stderr
    assert "CUDA" not in done.stderr and "CUDA driver" not in done.stdout


def test_asking_for_cuda_without_a_driver_says_so(capsys):
    from softsim.device import warp

    if warp().is_cuda_available():
        pytest.skip("this machine has a CUDA device")
    assert main(["demo", "arm", "--device", "cuda", "--out", ""]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no CUDA driver" in err


def _one_line_error(capsys, command: str, *fragments: str) -> None:
    err = capsys.readouterr().err
    assert err.startswith(f"softsim {command}: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err


def test_demo_checks_its_recording_path_first(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    assert main(["demo", "arm", "--out", "/proc/softsim-x/arm.rrd", "--device", "cpu"]) == 2
    _one_line_error(capsys, "demo", "/proc/softsim-x", "cannot be created")
    assert main(["demo", "arm", "--out", str(a_file / "arm.rrd"), "--device", "cpu"]) == 2
    _one_line_error(capsys, "demo", "is a file, not a directory")
    assert main(["demo", "arm", "--out", str(tmp_path), "--device", "cpu"]) == 2
    _one_line_error(capsys, "demo", "is a directory, not a file")


def test_train_checks_its_checkpoint_path_before_loading_data(tmp_path, capsys, monkeypatch):
    import control.training as training

    def never(*_args, **_kwargs):
        raise AssertionError("data were loaded before the output was checked")

    monkeypatch.setattr(training, "load_trajectories", never)
    store = _tiny_store(tmp_path / "s.zarr")
    assert main(["train", "--data", str(store), "--out", str(tmp_path)]) == 2
    _one_line_error(capsys, "train", "is a directory, not a file")
    assert main(["train", "--data", str(store), "--out", "/proc/softsim-x/m.pt"]) == 2
    _one_line_error(capsys, "train", "cannot be created")


def test_run_checks_out_and_model_before_any_work(tmp_path, capsys, monkeypatch):
    from scenes import arm_square

    def never(*_args, **_kwargs):
        raise AssertionError("the scene ran before its paths were checked")

    monkeypatch.setattr(arm_square, "simulate_lanes", never)
    monkeypatch.setattr("scenes.arm_model.build_arm_model", never)
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    base = ["run", "arm-square", "--trials", "1", "--device", "cpu"]
    assert main([*base, "--out", str(a_file)]) == 2
    _one_line_error(capsys, "run", "is an existing file, not a directory")
    assert main([*base, "--out", str(a_file / "sub")]) == 2
    _one_line_error(capsys, "run", "cannot be created")
    assert main([*base, "--out", str(tmp_path / "o"), "--model", str(tmp_path / "missing.pt")]) == 2
    _one_line_error(capsys, "run", "missing.pt does not exist")
    (tmp_path / "o2").mkdir()
    (tmp_path / "o2" / "arm-square.rrd").mkdir()
    assert main([*base, "--out", str(tmp_path / "o2")]) == 2
    _one_line_error(capsys, "run", "arm-square.rrd is a directory")
    assert main([*base, "--out", str(tmp_path / "o3"), "--rebuild-model", "--cache-dir", str(a_file)]) == 2
    _one_line_error(capsys, "run", "model cache")


def test_datagen_checks_its_store_path(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    base = ["datagen", "arm", "--episodes", "1", "--seconds", "0.1", "--device", "cpu"]
    assert main([*base, "--out", str(a_file)]) == 2
    _one_line_error(capsys, "datagen", "is an existing file, not a dataset store")
    assert main([*base, "--out", "/proc/softsim-x/s.zarr"]) == 2
    _one_line_error(capsys, "datagen", "cannot be created")


def _tiny_store(path: Path) -> Path:
    from softsim.datagen import generate

    generate("arm", episodes=4, seconds=0.3, out=path, device="cpu", world_count=4, progress=False)
    return path


# ---------------------------------------------------------------------------------------------- Ctrl-C
def _interrupt_when(process: subprocess.Popen, ready, timeout: float = 240.0) -> tuple[int, str]:
    deadline = time.monotonic() + timeout
    while not ready():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "the command never got going"
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole foreground group
    _out, err = process.communicate(timeout=120)
    return process.returncode, err


def _spawn(*args) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "softsim.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _committed(store: Path) -> int:
    index = store / "meta" / "index.json"
    try:
        return len(json.loads(index.read_text())["episodes"])
    except (OSError, ValueError, KeyError):
        return 0


def test_ctrl_c_in_datagen_keeps_the_episodes_and_says_so(tmp_path):
    from softsim.datasets import DatasetStore

    store = tmp_path / "s.zarr"
    args = ["datagen", "arm", "--episodes", "400", "--seconds", "0.5", "--world-count", "2", "--workers", "1"]
    process = _spawn(*args, "--out", str(store), "--device", "cpu")
    code, err = _interrupt_when(process, lambda: _committed(store) >= 2)
    assert code == INTERRUPTED, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    kept = len(DatasetStore.open(store, mode="r"))
    assert 2 <= kept < 400
    assert (
        err.strip().splitlines()[-1]
        == f"softsim datagen: interrupted; {kept} episodes kept in {store} (rerun to resume)"
    )


def test_ctrl_c_in_a_scene_run_stops_every_process_quietly(tmp_path):
    out = tmp_path / "out"
    args = ["run", "arm-square", "--trials", "2", "--seconds", "40", "--no-recording", "--processes", "2"]
    process = _spawn(*args, "--out", str(out), "--device", "cpu")
    started = time.monotonic()
    # wait until the scene is under way (its out directory exists once the paths are checked), and past
    # the workers' start-up
    code, err = _interrupt_when(process, lambda: out.is_dir() and time.monotonic() - started > 12)
    assert code == INTERRUPTED, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1] == "softsim run: interrupted; results not written"
    assert not (out / "metrics.json").exists()


def test_the_readme_output_directory_is_not_tracked():
    """``runs/`` (the README's --out) is ignored by git, so a user's results never show as changes."""
    import shutil

    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    done = subprocess.run(["git", "check-ignore", "-q", "runs/square/metrics.json"], cwd=REPO, check=False)
    assert done.returncode == 0


def test_the_readme_installs_cpu_torch_and_ci_runs_its_test_command():
    """The quick start gives a CPU-only user PyTorch's CPU build; .ci/run ends with the README's test command."""
    readme = (REPO / "README.md").read_text()
    blocks = [b.split("```", 1)[0].strip() for b in readme.split("```bash\n")[1:]]
    main_command, test_command = blocks[0], blocks[1]
    assert "pip install torch --index-url https://download.pytorch.org/whl/cpu" in main_command
    assert "softsim run arm-square" in main_command
    assert "download.pytorch.org" not in test_command  # CI cannot reach it
    ci = (REPO / ".ci" / "run").read_text().strip().splitlines()
    assert ci[-1] == test_command
