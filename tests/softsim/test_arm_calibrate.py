"""softsim calibrate arm: the wp.Tape gradient of the window loss against central differences, recovery of
known parameters, windows from recorded stores, the CLI and ``softsim datagen arm --params``."""

import json

import numpy as np
import pytest

from softsim.arm import calibrate as cal
from softsim.arm.config import RodArmConfig
from softsim.cli import main
from softsim.datasets import DatasetStore

E0, C0 = RodArmConfig().youngs_modulus, RodArmConfig().damping_constant
DT = 0.02
TRUTH = np.array([1.25 * E0, 1.5 * C0, 1.0e-3, 0.5e-3, 0.0, 2.0e-3])


@pytest.fixture(scope="module")
def windows():
    # Two arms from rest: tendon 0 pulled; tendon 1 pulled, then tendon 3 too (both taut and slack tendons).
    act = np.zeros((2, 3, 4))
    act[0, :, 0] = 0.6
    act[1, :, 1] = 0.4
    act[1, 1:, 3] = 0.5
    return cal.Windows(act, cal.simulate_tips(TRUTH, act, DT), DT, (0, 1))


def test_tape_gradient_matches_central_differences(windows):
    x = np.array([E0, C0, 0.5e-3, 1.0e-3, 0.5e-3, 1.0e-3])
    value, gradient = cal.window_loss(x, windows)
    assert value == pytest.approx(cal.window_loss(x, windows, gradient=False)[0], rel=1e-6)
    # steps small against each parameter's curvature of the loss (E's is strong: 1 % gives 13 % off)
    for i, h in ((0, 1e-3 * E0), (1, 1e-2 * C0), (2, 2.5e-5), (3, 5e-5), (5, 5e-5)):
        plus, minus = x.copy(), x.copy()
        plus[i] += h
        minus[i] -= h
        up, down = (cal.window_loss(v, windows, gradient=False)[0] for v in (plus, minus))
        numeric = (up - down) / (2 * h)
        assert abs(numeric) > 0, cal.PARAMETERS[i]
        assert gradient[i] == pytest.approx(numeric, rel=0.02), cal.PARAMETERS[i]


def test_the_loss_is_zero_at_the_truth_and_the_fit_recovers_e_and_damping(windows, tmp_path):
    assert cal.window_loss(TRUTH, windows, gradient=False)[0] < 1e-16
    store = DatasetStore.create(tmp_path / "rec.zarr", robot="arm", obs_spec=_obs_spec(), act_spec=_act_spec())
    store.append_episodes([_episode(a, tip) for a, tip in zip(windows.act, windows.tip, strict=True)])
    start = {n: float(v) for n, v in zip(cal.PARAMETERS, TRUTH, strict=True)}
    start.update(youngs_modulus=E0, damping_constant=C0)
    result = cal.calibrate(
        store,
        window=len(windows.act[0]) * DT,
        start=start,
        latency_periods=0,
        fit=("youngs_modulus", "damping_constant"),
        progress=False,
    )
    fitted = result["parameters"]
    assert fitted["youngs_modulus"] == pytest.approx(TRUTH[0], rel=0.01)
    assert fitted["damping_constant"] == pytest.approx(TRUTH[1], rel=0.05)
    assert fitted["tendon_slack_3"] == TRUTH[5]  # not fitted: kept
    assert result["loss"] < 1e-3 * result["loss_start"] and result["at_bound"] == []


def _obs_spec():
    from softsim.arm.datagen import ENTRY

    return ENTRY.obs_spec


def _act_spec():
    from softsim.arm.datagen import ENTRY

    return ENTRY.act_spec


def _episode(act, tip, *, start=0.0, lag=0):
    rows = len(tip)
    obs = np.zeros((rows, 11))
    obs[:, 3:7] = (0, 0, 0, 1)
    obs[lag:, :3] = tip[: rows - lag]
    obs[:lag, :3] = tip[0]
    full = np.zeros((rows, 4))
    full[: len(act)] = act
    obs[1 : len(act) + 1, 7:11] = act  # the encoders: each period's angle reached at its end
    return dict(
        obs=obs,
        act=full,
        t=np.arange(rows) * DT,
        source="real",
        dt=DT,
        parameters={},
        seed=None,
        provenance={"device_time_start_s": start},
    )


def test_windows_start_at_rest_and_the_camera_lag_is_found(windows, tmp_path):
    store = DatasetStore.create(tmp_path / "rec.zarr", robot="arm", obs_spec=_obs_spec(), act_spec=_act_spec())
    act = np.concatenate([windows.act[0], np.full((7, 4), [0.6, 0, 0, 0])])
    tip = cal.simulate_tips(TRUTH, act[None], DT)[0]
    store.append_episodes(
        [
            _episode(act, tip, lag=2),
            _episode(act, tip, start=0.4, lag=2),  # a part after a dropped frame: not at rest
        ]
    )
    w = cal.load_windows(store, 0.12, latency_periods=2)
    assert w.episodes == (0,) and w.act.shape == (1, 6, 4)
    np.testing.assert_array_equal(w.act, cal.load_windows(store, 0.12, latency_periods=2, drive="commands").act)
    np.testing.assert_allclose(w.tip[0], tip[:7])
    assert cal.best_latency(TRUTH, store, 0.12) == 2
    with pytest.raises(ValueError, match="starts at rest and lasts 1 s"):
        cal.load_windows(store, 1.0)


def test_cli_refuses_bad_input(tmp_path, capsys):
    assert (
        main(["calibrate", "arm-markers", "--data", str(tmp_path / "x.zarr"), "--out", str(tmp_path / "p.json")]) == 2
    )
    assert "has no calibration; softsim calibrate fits arm, fish" in capsys.readouterr().err
    assert main(["calibrate", "arm", "--data", str(tmp_path / "x.zarr"), "--out", str(tmp_path / "no" / "p.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_datagen_params_simulates_around_the_fit(tmp_path, capsys):
    fitted = dict(
        youngs_modulus=7.0e5,
        damping_constant=5.0,
        tendon_slack_0=1e-3,
        tendon_slack_1=2e-3,
        tendon_slack_2=1.5e-3,
        tendon_slack_3=0.0,
    )
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"robot": "arm", "parameters": fitted}))
    out = tmp_path / "around.zarr"
    args = ["datagen", "arm", "--params", str(params), "--episodes", "3", "--seconds", "0.2", "--world-count", "3"]
    assert main([*args, "--out", str(out)]) == 0
    drawn = [e.parameters for e in DatasetStore.open(out, mode="r").episodes()]
    assert all(abs(d["youngs_modulus"] / 7.0e5 - 1) <= 0.1 for d in drawn)
    assert all(abs(d["damping_constant"] / 5.0 - 1) <= 0.25 for d in drawn)
    params.write_text(json.dumps({"robot": "arm", "parameters": {**fitted, "tendon_slack_2": -1.0}}))
    assert main([*args, "--out", str(tmp_path / "bad.zarr")]) == 2
    assert "tendon_slack_2 = -1.0" in capsys.readouterr().err
    markers = ["datagen", "arm-markers", "--params", str(params), "--episodes", "1", "--seconds", "1"]
    assert main([*markers, "--out", str(out)]) == 2
    assert "has no calibration" in capsys.readouterr().err
