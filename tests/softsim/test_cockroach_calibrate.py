"""softsim calibrate cockroach: the fair CRPS against its closed form and its propriety, the statistics'
frame, recovery of known parameters from softsim's own animal, windows from rest clear of the walls, the CLI
end to end with ``softsim datagen cockroach --params``, and bad input."""

import json
import math

import numpy as np
import pytest

from softsim.cli import main
from softsim.cockroach import calibrate as cal
from softsim.cockroach.datagen import CALIBRATED_SPREAD, ENTRY
from softsim.datagen import draw_episode, get_robot
from softsim.datasets import DatasetStore

DT = 0.5
TRUTH = {
    **cal.default_values(),
    "base_speed": 0.035,
    "turn_gain": 0.6,
    "response_probability": 0.9,
    "stop_bout_mean": 4.0,
    "heading_noise_std": 0.25,
}
"""softsim's animal off the default in its own speed (0.025 m/s), turn gain (1), response probability (0.7), stop
bout (10 s) and heading noise (0.35 rad/s)."""


def _excitation(episodes: int, rows: int) -> np.ndarray:
    """The data generator's excitation of ``episodes`` episodes of ``rows`` rows (its seed 7)."""
    return np.stack([draw_episode(ENTRY, 7, i, rows)[1] for i in range(episodes)])


def _turns(episodes: int, rows: int) -> np.ndarray:
    """A turn protocol: a 100 uA antennal train every 6 s, left and right by turns, from a row 1-4 s in."""
    act = np.zeros((episodes, rows, 2))
    act[..., 1] = 40.0
    for w in range(episodes):
        for j, k in enumerate(range(1 + w % 4, rows - 1, 12)):
            act[w, k] = ((w + j) % 2 + 1, 100.0)
    return act


def _store(path, episodes: int, seconds: float, *, protocol=_excitation, seed=5, robot="cockroach", starts=None):
    """A store of ``episodes`` of softsim's animal with :data:`TRUTH` under ``protocol``, as a recording stores
    them (source real); ``starts``: each one's first device time [s]."""
    rows = round(seconds / DT) + 1
    act = protocol(episodes, rows)
    pose = cal.simulate_poses(TRUTH, act[:, :-1], DT, draws=1, seed=seed)[:, 0]
    starts = [0.0] * episodes if starts is None else starts
    store = DatasetStore.create(path, robot=robot, obs_spec=ENTRY.obs_spec, act_spec=ENTRY.act_spec)
    store.append_episodes(
        [
            dict(obs=o, act=a, t=np.arange(rows) * DT, source="real", dt=DT, parameters={}, seed=None, provenance=p)
            for o, a, p in zip(pose, act, ({"device_time_start_s": s} for s in starts), strict=True)
        ]
    )
    return store


def test_the_fair_crps_has_its_closed_form_and_is_least_at_the_true_spread():
    # two members: mean |X - y| less half their distance, exactly
    assert cal.crps(np.array([1.0, 4.0]), np.array(2.0)) == pytest.approx(0.5 * (1 + 2) - 0.5 * 3, abs=1e-12)
    # a large ensemble of N(0, 1) at y = 0.3: sigma [z (2 Phi(z) - 1) + 2 phi(z) - 1 / sqrt(pi)] (Gneiting and
    # Raftery 2007, eq. 21); the ensemble's sampling error at M = 40 000 is well under 1 %
    rng = np.random.default_rng(0)
    z = 0.3
    closed = (
        z * math.erf(z / math.sqrt(2)) + 2 * math.exp(-0.5 * z * z) / math.sqrt(2 * math.pi) - 1 / math.sqrt(math.pi)
    )
    assert cal.crps(rng.standard_normal(40_000), np.array(z)) == pytest.approx(closed, rel=0.01)
    # proper: observations of N(0, 1) score best under an ensemble of the same spread; a mean squared error over
    # the draws would prefer the narrower ensemble (it grows with the ensemble's variance)
    y = rng.standard_normal(4000)
    members = rng.standard_normal((4000, 16))
    score = {s: float(np.mean(cal.crps(s * members, y))) for s in (0.5, 1.0, 2.0)}
    assert score[1.0] < min(score[0.5], score[2.0])
    mse = {s: float(np.mean((s * members - y[:, None]) ** 2)) for s in (0.5, 1.0)}
    assert mse[0.5] < mse[1.0]


def test_the_statistics_are_in_the_body_frame_of_each_row():
    # a straight walk at 2 cm/s heading 0.4 rad, then the whole path moved and turned: same statistics
    t = np.arange(10) * DT
    pose = np.stack([0.02 * t * math.cos(0.4), 0.02 * t * math.sin(0.4), np.full_like(t, 0.4)], axis=1)
    forward, lateral, turn = cal.statistics(pose, 2)
    np.testing.assert_allclose(forward, 0.02, atol=1e-12)
    np.testing.assert_allclose([lateral, turn], 0.0, atol=1e-12)
    a = 1.1
    rotated = np.stack(
        [
            0.3 + math.cos(a) * pose[:, 0] - math.sin(a) * pose[:, 1],
            -0.2 + math.sin(a) * pose[:, 0] + math.cos(a) * pose[:, 1],
            pose[:, 2] + a,
        ],
        axis=1,
    )
    for mine, theirs in zip(cal.statistics(rotated, 2), (forward, lateral, turn), strict=True):
        np.testing.assert_allclose(mine, theirs, atol=1e-12)


def test_the_fit_recovers_the_speed_and_the_turn_gain_of_softsims_animal(tmp_path):
    # 16 windows of 10 s of softsim's animal under the turn protocol (its own random streams, seed 5, not the
    # fit's), 8 draws each, from the default speed and gain, the other parameters at the truth. Measured over
    # data seeds 1-3: speed within 2.2 %, turn gain within 11 % (about 40 responses; the draws' own sample is
    # fixed, so its error does not average out over data seeds); the tolerances are twice that.
    store = _store(tmp_path / "rec.zarr", 16, 10.0, protocol=_turns)
    fit = ("base_speed", "turn_gain")
    start = {n: TRUTH[n] for n in cal.SEARCHED if n not in fit}
    result = cal.calibrate(
        store, window=10.0, start=start, fit=fit, draws=8, max_iterations=40, arena_bounds=None, progress=False
    )
    got = result["parameters"]
    assert got["base_speed"] == pytest.approx(TRUTH["base_speed"], rel=0.05)
    assert got["turn_gain"] == pytest.approx(TRUTH["turn_gain"], rel=0.2)
    assert all(got[n] == TRUTH[n] for n in cal.SEARCHED if n not in fit)  # the others exactly as given
    assert result["loss"] < result["loss_start"] and result["fitted"] == list(fit) and result["at_bound"] == []


def test_windows_start_at_rest_and_keep_clear_of_the_walls(tmp_path):
    store = _store(tmp_path / "rec.zarr", 3, 5.0, starts=[0.0, 2.5, 0.0])  # the second is a part after a cut
    assert cal.episodes_from_rest(store, 4.0, arena_bounds=None) == [0, 2]
    assert cal.episodes_from_rest(store, 6.0, arena_bounds=None) == []  # too short
    # the first episode moved into the band along the +x wall, and 0.3 m inside it (more than it walks in 4 s)
    ep, x_wall = store.episode(0), cal.LAB_ARENA[1] - cal.WALL_MARGIN
    spec = dict(robot="cockroach", obs_spec=ENTRY.obs_spec, act_spec=ENTRY.act_spec)
    walled = DatasetStore.create(tmp_path / "walled.zarr", **spec)
    for x in (x_wall + 0.01, x_wall - 0.3):
        walled.append_episode(
            obs=ep.obs + [x, 0.0, 0.0], act=ep.act, t=ep.t, source="real", dt=DT, parameters={}, seed=None
        )
    assert cal.episodes_from_rest(walled, 4.0) == [1]
    assert cal.episodes_from_rest(walled, 4.0, arena_bounds=None) == [0, 1]
    with pytest.raises(ValueError, match="longer than the longest horizon 3 s"):
        cal.load_windows(store, 2.5, arena_bounds=None)
    with pytest.raises(ValueError, match="starts at rest and lasts 6 s"):
        cal.load_windows(store, 6.0, arena_bounds=None)


def test_the_lab_arena_is_the_twins():
    pytest.importorskip("pymunk")
    from bridges.twins.cockroach import CockroachTwin

    assert cal.LAB_ARENA == CockroachTwin().arena_bounds


def test_cli_fits_the_cockroach_and_datagen_simulates_around_it(tmp_path, capsys):
    store = tmp_path / "rec.zarr"
    _store(store, 5, 5.0)
    params = tmp_path / "params.json"
    args = ["--data", str(store), "--out", str(params), "--window", "4", "--iterations", "3", "--held-out", "0.4"]
    assert main(["calibrate", "cockroach", *args]) == 0
    printed = capsys.readouterr().out
    assert "fitted on 3 episodes" in printed and "held-out 1 s displacement RMSE (mean of the draws)" in printed
    report = json.loads(params.read_text())
    assert report["robot"] == "cockroach" and report["fit_episodes"] == [0, 1, 2]
    assert report["held_out_episodes"] == [3, 4]
    for key in ("prediction_error_1s_m", "prediction_error_1s_heading_rad", "prediction_error_1s_crps_m"):
        assert set(report[key]) == {"before", "after"} and all(v > 0 for v in report[key].values())
    assert list(report["parameters"]) == list(cal.SEARCHED) and report["loss"] <= report["loss_start"]

    fitted = report["parameters"]
    out = tmp_path / "around.zarr"
    datagen = ["datagen", "cockroach", "--params", str(params), "--episodes", "2", "--seconds", "1"]
    assert main([*datagen, "--world-count", "2", "--out", str(out)]) == 0
    drawn = [e.parameters for e in DatasetStore.open(out, mode="r").episodes()]
    for name in cal.PARAMETERS:
        high = min((1 + CALIBRATED_SPREAD) * fitted[name], 1.0 if name == "response_probability" else math.inf)
        assert all((1 - CALIBRATED_SPREAD) * fitted[name] - 1e-12 <= d[name] <= high + 1e-12 for d in drawn), name
    assert all(ENTRY.parameter_ranges["recovery_time"][0] <= d["recovery_time"] for d in drawn)  # not fitted
    plant = get_robot("cockroach").calibrated(fitted).make_plant(1, {}, 0, "cpu")
    assert plant.config.stop_bout_mean == fitted["stop_bout_mean"]
    assert plant.config.heading_noise_std == fitted["heading_noise_std"]


def test_bad_input_is_one_line(tmp_path, capsys):
    out = str(tmp_path / "p.json")

    def error(argv) -> str:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
        return err

    assert "no-such.zarr" in error(["calibrate", "cockroach", "--data", str(tmp_path / "no-such.zarr"), "--out", out])
    _store(tmp_path / "fish.zarr", 1, 4.0, robot="fish")
    fish = ["--data", str(tmp_path / "fish.zarr"), "--out", out, "--window", "3.5"]
    assert "the store holds robot 'fish'; calibrate cockroach needs" in error(["calibrate", "cockroach", *fish])
    _store(tmp_path / "rec.zarr", 2, 4.0)
    ours = ["--data", str(tmp_path / "rec.zarr"), "--out", out, "--window", "3.5"]
    assert "--latency is the arm's camera lag" in error(["calibrate", "cockroach", *ours, "--latency", "1"])
    params = tmp_path / "fish.json"
    params.write_text(json.dumps({"robot": "fish", "parameters": TRUTH}))
    datagen = ["datagen", "cockroach", "--episodes", "1", "--seconds", "1", "--out", str(tmp_path / "d.zarr")]
    assert "holds parameters of the 'fish', not the 'cockroach'" in error([*datagen, "--params", str(params)])
    params.write_text(json.dumps({"robot": "cockroach", "parameters": {**TRUTH, "response_probability": 1.2}}))
    assert "response_probability = 1.2 must be <= 1" in error([*datagen, "--params", str(params)])
    params.write_text(json.dumps({"robot": "cockroach", "parameters": {**TRUTH, "stop_bout_mean": None}}))
    assert "stop_bout_mean = None must be a finite number > 0" in error([*datagen, "--params", str(params)])
