"""Split-conformal bounds (rank rule, coverage on fresh toy episodes) and adaptive conformal under drift."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from control.conformal import AdaptiveConformal, ConformalBound, calibrate, conformal_quantile, rollout_scores
from control.node import NeuralODE
from control.training import load_trajectories, make_windows
from softsim.datagen import RobotEntry, generate, register_robot
from softsim.spec import Spec

DT = 0.1  # control period of the toy [s]


class NoisyPointMass:
    """1-D mass-spring-damper with random parameters per world and a random force disturbance."""

    def __init__(self, world_count, parameters, seed, device):
        self.k, self.c = parameters["stiffness"], parameters["damping"]
        self.rng = np.random.default_rng(seed)
        self.n = world_count

    def reset(self):
        self.x = self.rng.uniform(-0.5, 0.5, (self.n, 2))
        return self.x.copy()

    def step(self, act):
        for _ in range(10):  # explicit Euler substeps; the model below does not know them
            force = act[:, 0] + self.rng.normal(0.0, 0.3, self.n) - self.k * self.x[:, 0] - self.c * self.x[:, 1]
            self.x = self.x + DT / 10 * np.stack([self.x[:, 1], force], axis=1)
        return self.x.copy()


SPEC_X = Spec(names=("q", "qdot"), units=("m", "m/s"), low=(-10.0, -10.0), high=(10.0, 10.0))
SPEC_U = Spec(names=("f",), units=("N",), low=(-1.0,), high=(1.0,))
register_robot(
    RobotEntry(
        name="toy_conformal",
        obs_spec=SPEC_X,
        act_spec=SPEC_U,
        control_dt=DT,
        parameter_ranges={"stiffness": (1.0, 3.0), "damping": (0.2, 0.8)},
        make_plant=NoisyPointMass,
    ),
    replace=True,
)


class NominalModel(NeuralODE):
    """The mean-parameter physics (k = 2, c = 0.5) without noise: imperfect for every episode."""

    def __init__(self):
        super().__init__(2, 1, dt=DT, hidden=(1,))

    def vector_field(self, x, u):
        return torch.stack([x[:, 1], u[:, 0] - 2.0 * x[:, 0] - 0.5 * x[:, 1]], dim=1)


def test_quantile_is_the_conformal_rank():
    s = np.random.default_rng(0).permutation(np.arange(1.0, 20.0))  # n = 19
    assert conformal_quantile(s, 0.05) == 19.0  # ceil(20 * 0.95) = 19th smallest
    s = np.arange(1.0, 100.0)  # n = 99
    assert conformal_quantile(s, 0.1) == 90.0  # ceil(100 * 0.9) = 90
    assert conformal_quantile(s, 0.5) == 50.0
    with pytest.raises(ValueError, match="needs at least 19 calibration scores"):
        conformal_quantile(np.ones(18), 0.05)
    with pytest.raises(ValueError, match="alpha"):
        conformal_quantile(s, 1.0)
    with pytest.raises(ValueError, match="finite"):
        conformal_quantile([1.0, np.nan] * 20, 0.1)


def test_split_conformal_coverage_on_exchangeable_scores():
    # Over draws of calibration and test scores, 1 - alpha <= P(R <= q_hat) <= 1 - alpha + 1/(n + 1).
    rng = np.random.default_rng(1)
    n, alpha, trials = 39, 0.1, 4000
    hits = 0
    for _ in range(trials):
        scores = rng.exponential(size=n + 1)
        hits += scores[-1] <= conformal_quantile(scores[:-1], alpha)
    p = hits / trials
    sd = math.sqrt(0.9 * 0.1 / trials)
    assert 1 - alpha - 4 * sd <= p <= 1 - alpha + 1 / (n + 1) + 4 * sd


@pytest.fixture(scope="module")
def toy_windows(tmp_path_factory):
    root = tmp_path_factory.mktemp("conformal")
    # Windows of one episode share its parameters, so the effective sample size is about the episode
    # count: with 3000 calibration and 2000 fresh episodes the coverage's spread is ~0.005, well inside
    # the 0.02 the test allows (with 1000 episodes one seed came within 0.004 of the limit).
    kw = dict(seconds=3.0, device="cpu", world_count=500, progress=False)
    generate("toy_conformal", episodes=3000, out=root / "cal.zarr", seed=10, **kw)
    generate("toy_conformal", episodes=2000, out=root / "fresh.zarr", seed=11, **kw)
    model = NominalModel()
    out = {}
    for name in ("cal", "fresh"):
        trajs, _, _ = load_trajectories(root / f"{name}.zarr")
        x0, U, X = make_windows(trajs, 10, stride=5)
        out[name] = rollout_scores(model, x0, U, X)
    return out


def test_per_step_bounds_cover_fresh_toy_episodes(toy_windows):
    alpha = 0.05
    bound = calibrate(toy_windows["cal"], alpha=alpha)
    assert bound.horizon == 10 and bound.n == toy_windows["cal"].shape[0]
    assert all(a < b for a, b in zip(bound.eps, bound.eps[1:], strict=False))  # errors grow along the horizon
    coverage = bound.covered(toy_windows["fresh"]).mean(axis=0)
    assert (coverage >= 1 - alpha - 0.02).all(), coverage
    # not vacuous: the bound is a quantile, not an upper envelope of the scores
    assert (coverage <= 1 - alpha + 0.02).all(), coverage


def test_joint_bounds_cover_whole_horizons(toy_windows):
    alpha = 0.05
    joint = calibrate(toy_windows["cal"], alpha=alpha, joint=True)
    marginal = calibrate(toy_windows["cal"], alpha=alpha)
    assert all(j >= m for j, m in zip(joint.eps, marginal.eps, strict=True))
    all_steps = joint.covered(toy_windows["fresh"]).all(axis=1).mean()
    assert all_steps >= 1 - alpha - 0.02


def test_bound_round_trips_through_a_checkpoint(tmp_path, toy_windows):
    bound = calibrate(toy_windows["cal"], alpha=0.1, components=(0,))
    assert ConformalBound.from_dict(bound.to_dict()) == bound
    model = NominalModel()
    model.save(
        tmp_path / "m.pt",
        robot="toy_conformal",
        state_names=("q", "qdot"),
        action_names=("f",),
        extra={"conformal": bound.to_dict()},
    )
    assert ConformalBound.from_model(NeuralODE.load(tmp_path / "m.pt")) == bound
    with pytest.raises(ValueError, match="carries no conformal bound"):
        ConformalBound.from_model(NominalModel())


def _drifting_scores(rng, T):
    # scale grows fourfold over the run, with a jump a third of the way in
    t = np.arange(T)
    scale = 1.0 + 3.0 * t / T + 2.0 * (t > T // 3)
    return np.abs(rng.normal(size=T)) * scale


def test_adaptive_conformal_tracks_alpha_under_drift():
    rng = np.random.default_rng(2)
    alpha, eta, T = 0.05, 0.01, 20000
    calibration = np.abs(rng.normal(size=200))
    stream = _drifting_scores(rng, T)
    aci = AdaptiveConformal(calibration, alpha=alpha, eta=eta)
    lo, hi = alpha, alpha
    for r in stream:
        aci.update(r)
        lo, hi = min(lo, aci.alpha_t), max(hi, aci.alpha_t)
    # Gibbs & Candes: alpha_t stays in [-eta, 1 + eta], so |miscoverage - alpha| <= (max(a1, 1 - a1) + eta)/(eta T)
    assert -eta <= lo and hi <= 1 + eta
    assert abs(aci.miscoverage - alpha) <= (max(alpha, 1 - alpha) + eta) / (eta * T)
    # the fixed split-conformal threshold, calibrated before the drift, misses far more often
    fixed = conformal_quantile(calibration, alpha)
    assert (stream > fixed).mean() > 0.5


def test_adaptive_conformal_checks_its_inputs():
    with pytest.raises(ValueError, match="scores"):
        AdaptiveConformal([])
    aci = AdaptiveConformal(np.ones(50), alpha=0.1)
    with pytest.raises(ValueError, match="score"):
        aci.update(-1.0)
    with pytest.raises(ValueError, match="eta"):
        AdaptiveConformal(np.ones(5), eta=0.0)
    assert aci.threshold == 1.0 and not aci.update(1.0) and aci.update(1.5)
