"""`softsim demo arm`: prints the tip trajectory and writes a readable rerun recording."""

import numpy as np
import pytest

from softsim.cli import main


def test_demo_arm_prints_the_trajectory_and_writes_a_recording(tmp_path, capsys):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    out = tmp_path / "arm.rrd"
    assert main(["demo", "arm", "--seconds", "0.2", "--out", str(out), "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert "tip x [mm]" in printed and f"wrote {out}" in printed
    rows = {}
    for chunk in RrdReader(out).stream().to_chunks():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/world/arm/rod"] == 11  # t = 0 and ten control periods
    assert rows["/plots/tension"] == 11


def test_demo_arm_bends_toward_the_pulled_tendon():
    from softsim.demo import run_arm_demo

    tips = run_arm_demo(seconds=0.5, pull=1.0, out=None, device="cpu")
    assert tips.shape == (26, 3)
    assert tips[-1, 0] > 0.02 and np.abs(tips[:, 1]).max() < 1e-6


def test_bad_device_is_a_clear_error(capsys):
    assert main(["demo", "arm", "--device", "cuda:7", "--out", ""]) == 2
    assert "cuda:7" in capsys.readouterr().err
