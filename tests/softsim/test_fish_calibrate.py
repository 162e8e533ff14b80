"""softsim calibrate fish: the loss and the profiled lags at the truth, recovery of known parameters from
softsim-generated windows, windows from rest clear of the walls, the generic CLI's dispatch (the arm through
it too) and ``softsim datagen fish --params``."""

import json

import numpy as np
import pytest

from softsim.cli import main
from softsim.datasets import DatasetStore
from softsim.fish import calibrate as cal
from softsim.fish.datagen import DATAGEN_CONFIG, ENTRY
from softsim.fish.plant import FishPlant

DT = 0.1
TRUTH = {
    "head_drag_coefficient": 1.9,
    "added_mass_coefficient": 0.85,
    "servo_time_constant": 0.06,
    "servo_rate_limit": 5.0,
}
X_TRUTH = [TRUTH[n] for n in cal.PARAMETERS]
X_DEFAULT = [getattr(DATAGEN_CONFIG, n) for n in cal.PARAMETERS]


def _gaits(rows: int) -> np.ndarray:
    """Three gaits per window: one the servo's rate limit caps (2 pi f A = 7.9 rad/s > 5), one it does not,
    switched to a full beat halfway, and a slow turn."""
    act = np.zeros((3, rows, 3))
    act[0] = (0.5, 2.5, 0.2)
    act[1, : rows // 2] = (0.3, 1.5, -0.3)
    act[1, rows // 2 :] = (0.52, 3.0, 0.0)
    act[2] = (0.4, 1.0, 0.1)
    return act


def _swim(act: np.ndarray, delay: int = 0) -> np.ndarray:
    """Observations (W, 5 R + 1, 9) every 20 ms of softsim's fish with :data:`TRUTH` from rest at the origin
    under ``act`` (W, R, 3), each gait reaching it ``delay`` x 20 ms after it is sent (its oscillator idling
    at :data:`~softsim.fish.calibrate.IDLE_FREQUENCY` before the first, as the emulated firmware's)."""
    plant = FishPlant(DATAGEN_CONFIG, world_count=act.shape[0], device="cpu", control_dt=0.02, **TRUTH)
    idle = np.broadcast_to([0.0, cal.IDLE_FREQUENCY, 0.0], (act.shape[0], 3))
    inputs = [idle] * delay + [act[:, k] for k in range(act.shape[1]) for _ in range(5)]
    return np.stack([plant.reset(), *(plant.step(a) for a in inputs[: 5 * act.shape[1]])], axis=1)


def _store(path, act, obs, starts=None):
    """A store of the fish with one episode per window; ``starts``: each one's first device time [s]."""
    store = DatasetStore.create(path, robot="fish", obs_spec=ENTRY.obs_spec, act_spec=ENTRY.act_spec)
    rows = obs.shape[1]
    starts = [0.0] * len(obs) if starts is None else starts
    full = np.concatenate([act, act[:, -1:]], axis=1)[:, :rows]  # the last row's action is not applied
    store.append_episodes(
        [
            dict(obs=o, act=a, t=np.arange(rows) * DT, source="real", dt=DT, parameters={}, seed=None, provenance=p)
            for o, a, p in zip(obs, full, ({"device_time_start_s": s} for s in starts), strict=False)
        ]
    )
    return store


def test_the_loss_is_zero_at_the_truth_with_the_lags_found():
    # a lab's recording, made exactly: the gaits reach the fish 40 ms late (its oscillator idling meanwhile),
    # its position is seen 20 ms late, its heading 100 ms: 60 and 140 ms after the recorded gaits
    act = _gaits(15)
    ticks = _swim(act, delay=2)[..., :3]
    rows = np.arange(16) * 5
    recorded = ticks[:, np.maximum(rows - 1, 0)].copy()
    recorded[..., 2] = ticks[:, np.maximum(rows - 5, 0), 2]
    windows = cal.Windows(act, recorded, DT, (0, 1, 2))
    value, lags = cal.window_loss([*X_TRUTH, 0.04], windows)
    assert value < 1e-12
    assert lags == pytest.approx({"command": 0.04, "position": 0.06, "heading": 0.14}, abs=1e-9)
    # the loss sees the delay (the oscillator's phase at the first gait) and the parameters
    assert cal.window_loss([*X_TRUTH, 0.0], windows)[0] > 1e-8
    assert cal.window_loss([*X_DEFAULT, 0.04], windows)[0] > 1e-5


def test_the_fit_recovers_the_drag_the_servo_lag_and_the_command_delay(tmp_path):
    act = _gaits(20)
    store = _store(tmp_path / "rec.zarr", act, _swim(act, delay=2)[:, ::5])  # the gaits 40 ms late
    start = {**TRUTH, "head_drag_coefficient": 1.5, "servo_time_constant": 0.03}  # the default fish's, no delay
    result = cal.calibrate(
        store,
        window=2.0,
        start=start,
        fit=("head_drag_coefficient", "servo_time_constant", "command_delay"),
        tank_bounds=None,
        progress=False,
    )
    fitted = result["parameters"]
    # Nelder-Mead stops at 1e-4 of the starting loss: within 0.02 % and 0.03 ms here; 1 % and 1 ms allowed [choice]
    assert fitted["head_drag_coefficient"] == pytest.approx(1.9, rel=0.01)
    assert fitted["servo_time_constant"] == pytest.approx(0.06, rel=0.01)
    assert fitted["servo_rate_limit"] == TRUTH["servo_rate_limit"]  # not fitted: kept
    lags = result["latency_s"]
    assert lags["command"] == pytest.approx(0.04, abs=1e-3) and lags["position"] == lags["heading"] == lags["command"]
    assert result["loss"] < 1e-3 * result["loss_start"] and result["at_bound"] == []


def test_windows_start_at_rest_and_keep_clear_of_the_walls(tmp_path):
    act = _gaits(12)
    obs = _swim(act)[:, ::5]
    obs[2, :, 0] += 1.7  # 0.3 m from the tank's wall at x = 2 m: the tail could touch it
    store = _store(tmp_path / "rec.zarr", act, obs, starts=[0.0, 0.4, 0.0])  # 1: a part after a dropped frame
    assert cal.episodes_from_rest(store, 1.0) == [0]
    assert cal.episodes_from_rest(store, 1.0, tank_bounds=None) == [0, 2]
    w = cal.load_windows(store, 1.0)
    assert w.episodes == (0,) and w.act.shape == (1, 10, 3) and w.pose.shape == (1, 11, 3)
    np.testing.assert_allclose(w.pose[0], obs[0, :11, :3])
    with pytest.raises(ValueError, match="starts at rest and lasts 2 s clear of the tank's walls"):
        cal.load_windows(store, 2.0)


def test_the_cli_dispatches_by_robot(tmp_path, capsys):
    data, out = str(tmp_path / "x.zarr"), str(tmp_path / "p.json")
    assert main(["calibrate", "submarine", "--data", data, "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'submarine' is not a known robot; softsim calibrate fits arm, fish" in err
    assert main(["calibrate", "arm-markers", "--data", data, "--out", out]) == 2
    assert "'arm-markers' has no calibration" in capsys.readouterr().err
    # the arm through the generic CLI: one window of two periods from rest, one L-BFGS-B iteration
    from softsim.arm import calibrate as arm
    from softsim.arm.config import RodArmConfig
    from softsim.arm.datagen import ENTRY as ARM

    x = [1.2 * RodArmConfig().youngs_modulus, RodArmConfig().damping_constant, 0.0, 0.0, 0.0, 0.0]
    act = np.full((1, 3, 4), [0.6, 0.0, 0.0, 0.0])
    obs = np.zeros((1, 3, 11))
    obs[..., :3], obs[..., 6] = arm.simulate_tips(x, act[:, :2], 0.02), 1.0
    store = DatasetStore.create(tmp_path / "arm.zarr", robot="arm", obs_spec=ARM.obs_spec, act_spec=ARM.act_spec)
    store.append_episode(
        obs=obs[0], act=act[0], t=np.arange(3) * 0.02, source="real", dt=0.02, parameters={}, seed=None
    )
    args = ["--data", str(tmp_path / "arm.zarr"), "--out", out, "--window", "0.04", "--held-out", "0"]
    assert main(["calibrate", "arm", *args, "--iterations", "1", "--latency", "0"]) == 0
    report = json.loads((tmp_path / "p.json").read_text())
    keys = ["robot", "data", "parameters", "at_bound", "latency_periods", "loss_start", "loss", "evaluations"]
    assert list(report)[: len(keys)] == keys and report["robot"] == "arm" and report["loss"] < report["loss_start"]
    assert "fitted on 1 episodes" in capsys.readouterr().out
    assert main(["calibrate", "fish", *args]) == 2
    assert "the store holds robot 'arm'; calibrate fish needs the fish's episodes" in capsys.readouterr().err


def test_cli_fits_the_fish_and_datagen_simulates_around_it(tmp_path, capsys):
    act = np.concatenate([_gaits(11), _gaits(11)[:1]])
    store = tmp_path / "rec.zarr"
    _store(store, act, _swim(act)[:, ::5])
    params = tmp_path / "params.json"
    args = ["--data", str(store), "--out", str(params), "--window", "1", "--iterations", "4", "--held-out", "0.25"]
    assert main(["calibrate", "fish", *args, "--latency", "2"]) == 2
    assert "the fish's lags are fitted" in capsys.readouterr().err
    assert main(["calibrate", "fish", *args]) == 0
    printed = capsys.readouterr().out
    assert "fitted on 3 episodes" in printed and "held-out 1 s head position RMSE" in printed
    report = json.loads(params.read_text())
    assert report["robot"] == "fish" and report["held_out_episodes"] == [3] and report["fit_episodes"] == [0, 1, 2]
    assert set(report["prediction_error_1s_m"]) == {"before", "after"}
    assert set(report["latency_s"]) == {"command", "position", "heading"}
    assert list(report["parameters"]) == list(cal.PARAMETERS)
    assert report["loss"] <= report["loss_start"]

    fitted = report["parameters"]
    out = tmp_path / "around.zarr"
    datagen = ["datagen", "fish", "--params", str(params), "--episodes", "3", "--seconds", "0.3", "--world-count", "3"]
    assert main([*datagen, "--out", str(out)]) == 0
    drawn = [e.parameters for e in DatasetStore.open(out, mode="r").episodes()]
    for name in cal.PARAMETERS:
        assert all(abs(d[name] / fitted[name] - 1) <= 0.1 + 1e-9 for d in drawn), name
    assert all(0.45 <= d["joint1_stiffness"] <= 0.75 for d in drawn)  # not fitted: the generator's range
    params.write_text(json.dumps({"robot": "fish", "parameters": {**fitted, "servo_rate_limit": 0.0}}))
    assert main([*datagen, "--out", str(tmp_path / "bad.zarr")]) == 2
    assert "servo_rate_limit = 0.0 must be a finite number > 0" in capsys.readouterr().err
