"""GenericController (loop, records, determinism, fallback, input checks), reciprocal mapping, baselines."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from control.baselines import PID, LinearModel, PassThroughFilter
from control.controller import CUDAGraphRollout, GenericController
from control.costs import QuadraticCost
from control.mapping import ReciprocalMapping
from control.safety import AdaptiveCBF, OutsideCircles
from control.sbmpc import SBMPC

DT = 0.1  # control period [s]
H = 15


def _controller(*, seed=0, eps=None, safety=True, samples=128, device="cpu", sampler_class=SBMPC, **options):
    """Double integrator from the origin to a goal behind a circular obstacle of radius 0.2 m."""
    model = LinearModel.double_integrator(2, dt=DT, device=device)
    cost = QuadraticCost(
        state_weight=[10.0, 10.0, 1.0, 1.0],
        action_weight=0.01,
        reference=[1.0, 1.0, 0.0, 0.0],
        terminal_weight=[50.0, 50.0, 5.0, 5.0],
    )
    sampler = sampler_class(
        model,
        cost,
        horizon=H,
        samples=samples,
        lambda_=0.1,
        noise_sigma=0.5,
        action_low=-2.0,
        action_high=2.0,
        generator=torch.Generator(device).manual_seed(seed),
    )
    safe = OutsideCircles([[0.5, 0.5]], 0.2, indices=(0, 1))
    cbf = AdaptiveCBF(safe, gamma=0.3, eps=np.zeros(H) if eps is None else eps)
    return model, safe, GenericController(model, sampler, cbf if safety else PassThroughFilter(safe), **options)


def _run(controller, model, steps, x0=None):
    x = np.zeros(4) if x0 is None else np.asarray(x0, dtype=np.float64)
    actions, records, path = [], [], [x]
    for _ in range(steps):
        u, rec = controller.step(x)
        x = model.A @ x + model.B @ u
        actions.append(u)
        records.append(rec)
        path.append(x)
    return np.array(actions), records, np.array(path)


def test_controller_reaches_the_goal_around_an_obstacle_and_records_each_step():
    """The exact model makes eps = 0 exact: the path never enters the obstacle, the goal is reached, and the
    records agree with the filter's decisions and the mapping (action = first input of the chosen sample)."""
    model, safe, ctrl = _controller()
    ctrl.reset(1)
    actions, records, path = _run(ctrl, model, 80)
    h = safe.h(torch.tensor(path[:, :2])).numpy()
    assert h.min() >= 0.0
    assert np.linalg.norm(path[-10:, :2] - [1.0, 1.0], axis=1).mean() < 0.1  # see test_sbmpc goal tolerance
    assert np.abs(actions).max() <= 2.0
    assert any(r.intervened for r in records)
    for k, r in enumerate(records):
        assert r.step == k and r.intervened == (r.chosen_index != r.optimum_index) and not r.fallback
        assert r.cost >= r.optimum_cost
        assert r.min_h >= 0.0
        t = r.timings
        parts = (t.sample_ms, t.rollout_ms, t.cost_ms, t.filter_ms, t.mapping_ms, t.update_ms, t.total_ms)
        assert all(math.isfinite(v) and v >= 0 for v in parts)
    assert math.isnan(records[0].prediction_error)
    # The exact model predicts the next state up to float32 rounding of ~1 m states.
    assert max(r.prediction_error for r in records[1:]) < 1e-5
    assert len(ctrl.safety_filter.interventions) == sum(r.intervened for r in records)
    last = ctrl.mapping
    np.testing.assert_array_equal(actions[-1], last.inputs[records[-1].chosen_index, 0].double().numpy())


def test_without_the_filter_the_same_task_enters_the_obstacle():
    """The baseline (pass-through) reports h but never intervenes; on this task it cuts through the obstacle."""
    model, safe, ctrl = _controller(safety=False)
    ctrl.reset(1)
    _, records, path = _run(ctrl, model, 80)
    assert not any(r.intervened or r.fallback for r in records)
    assert safe.h(torch.tensor(path[:, :2])).min() < 0
    assert all(math.isfinite(r.min_h) and math.isfinite(r.h_now) for r in records)


def test_same_seed_gives_identical_action_sequences():
    model, _, a = _controller()
    _, _, b = _controller()
    a.reset(5)
    b.reset(5)
    ua, ra, _ = _run(a, model, 20)
    ub, rb, _ = _run(b, model, 20)
    np.testing.assert_array_equal(ua, ub)
    assert [r.chosen_index for r in ra] == [r.chosen_index for r in rb]
    a.reset(5)  # reset reproduces the episode on the same object
    np.testing.assert_array_equal(_run(a, model, 20)[0], ua)
    a.reset(6)
    assert not np.array_equal(_run(a, model, 20)[0], ua)


def test_fallback_flag_fires_when_no_candidate_is_admissible():
    """A margin larger than any reachable h makes every candidate inadmissible: the step is flagged and the
    candidate with the largest min h is applied."""
    model, safe, ctrl = _controller(eps=np.full(H, 10.0))
    ctrl.reset(0)
    u, rec = ctrl.step(np.zeros(4))
    assert rec.fallback and rec.intervention is not None and rec.intervention.fallback
    X = ctrl.mapping.predictions
    min_h = safe.h(X).amin(-1)
    assert rec.chosen_index == int(torch.argmax(min_h))
    np.testing.assert_allclose(rec.min_h, float(min_h.max()), rtol=1e-6)
    np.testing.assert_array_equal(u, ctrl.mapping.inputs[rec.chosen_index, 0].double().numpy())


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.gpu)])
@pytest.mark.parametrize("eps", [0.0, 0.04])
def test_step_makes_the_decisions_of_the_calls_made_one_by_one(device, eps):
    """step() reads the device back once per period; the stage-by-stage API (sample, rollout, evaluate,
    optimum, filter, first_input, update) on an identically seeded copy makes the same decisions, with
    interventions (and, with a margin, fallbacks) among them."""
    model, _, ctrl = _controller(seed=2, eps=np.full(H, eps), device=device)
    _, _, twin = _controller(seed=2, eps=np.full(H, eps), device=device)
    ctrl.reset(3)
    twin.reset(3)
    sampler, cbf, mapping = twin.sampler, twin.safety_filter, ReciprocalMapping()
    x, predicted, kinds = np.zeros(4), None, set()
    A, B = np.asarray(model.A), np.asarray(model.B)
    for k in range(50):
        u, rec = ctrl.step(x)
        x0 = torch.as_tensor(x, dtype=sampler.dtype)
        if predicted is not None:
            assert rec.prediction_error == cbf.update(x0, predicted)
        x0 = x0.to(device)
        samples = sampler.sample()
        X = model.rollout(x0.expand(sampler.samples, -1), samples.actions)
        costs = sampler.evaluate(X, samples.actions)
        opt = sampler.optimum(costs)
        decision = cbf.filter(x0, X, samples.actions, opt, step=k)
        mapping.bind(X, samples.actions)
        u_twin = mapping.first_input(decision.index)
        sampler.update(samples, costs, admissible=decision.admissible, applied_action=u_twin)
        predicted = X[decision.index, 0].cpu()
        np.testing.assert_array_equal(u, u_twin.double().cpu().numpy())
        assert (rec.chosen_index, rec.optimum_index) == (decision.index, opt)
        assert (rec.intervened, rec.fallback) == (decision.intervened, decision.fallback)
        assert rec.min_h == decision.min_h and rec.h_now == decision.h_now
        assert rec.cost == float(costs[decision.index]) and rec.clipped_count == samples.clipped_count
        kinds.add("fallback" if rec.fallback else "intervened" if rec.intervened else "kept")
        x = A @ x + B @ u
    assert {"intervened", "kept"} <= kinds
    assert ctrl.safety_filter.interventions == cbf.interventions
    torch.testing.assert_close(ctrl.sampler.mean, sampler.mean, rtol=0, atol=0)


def test_a_period_without_a_finite_cost_is_refused_and_changes_nothing():
    class Diverged(LinearModel):
        def rollout(self, x0, U):
            return torch.full_like(super().rollout(x0, U), math.nan)

    model, safe, ctrl = _controller()
    ctrl.reset(0)
    ctrl.step(np.zeros(4))
    mean, previous = ctrl.sampler.mean.clone(), ctrl.sampler.previous_action.clone()
    logged, step = len(ctrl.safety_filter.interventions), ctrl.step_index
    ctrl.model = Diverged(model.A, model.B, dt=DT)
    with pytest.raises(ValueError, match="finite cost"):
        ctrl.step(np.zeros(4))
    torch.testing.assert_close(ctrl.sampler.mean, mean, rtol=0, atol=0)
    torch.testing.assert_close(ctrl.sampler.previous_action, previous, rtol=0, atol=0)
    assert len(ctrl.safety_filter.interventions) == logged and ctrl.step_index == step


def test_bad_inputs_raise_clear_errors():
    model, _, ctrl = _controller()
    with pytest.raises(ValueError, match=r"obs_state\[2\] = nan"):
        ctrl.step(np.array([0.0, 0.0, math.nan, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        ctrl.step(np.zeros(3))
    with pytest.raises(ValueError, match="sampler dims"):
        GenericController(LinearModel.double_integrator(1, dt=DT), ctrl.sampler)
    short = AdaptiveCBF(OutsideCircles([[0.5, 0.5]], 0.2, indices=(0, 1)), gamma=0.5, eps=np.zeros(H - 1))
    with pytest.raises(ValueError, match="horizon"):
        GenericController(model, ctrl.sampler, short)

    class WrongShape(LinearModel):
        def rollout(self, x0, U):
            return super().rollout(x0, U)[:, :-1]

    bad = WrongShape(model.A, model.B, dt=DT)
    with pytest.raises(ValueError, match="rollout returned shape"):
        GenericController(bad, ctrl.sampler).step(np.zeros(4))


def test_mapping_pairs_predictions_and_inputs_one_to_one():
    K = 5
    X = torch.arange(K, dtype=torch.float64)[:, None, None].expand(K, 3, 2) * 10
    U = torch.arange(K, dtype=torch.float64)[:, None, None].expand(K, 3, 1).clone()
    m = ReciprocalMapping()
    with pytest.raises(ValueError, match="nothing is bound"):
        m.inverse(0)
    m.bind(X, U)
    for i in range(K):
        assert torch.equal(m.inverse(i), U[i]) and torch.equal(m.forward(i), X[i])
        assert float(m.first_input(i)) == i
    perm = torch.tensor([2, 0, 4, 1, 3])  # prediction i came from inputs perm[i]
    m.bind(X[perm], U, perm)
    for i in range(K):
        assert torch.equal(m.inverse(i), U[perm[i]])
        assert m.prediction_index(m.input_index(i)) == i
        assert torch.equal(m.forward(int(perm[i])), X[perm][i])
    with pytest.raises(ValueError, match="permutation"):
        m.bind(X, U, torch.tensor([0, 0, 1, 2, 3]))
    with pytest.raises(ValueError, match="agree"):
        m.bind(X, U[:4])
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        m.inverse(5)
    with pytest.raises(ValueError, match="integer"):
        m.inverse(1.5)


def _pid_run(anti_windup, steps=200):
    """Double integrator, set-point step of 1 m, |a| <= 0.5 m/s^2: the integral winds up while saturated."""
    model = LinearModel.double_integrator(1, dt=DT)
    pid = PID(
        kp=4.0,
        ki=2.0,
        kd=3.0,
        dt=DT,
        action_low=-0.5,
        action_high=0.5,
        measured_indices=[0],
        reference=[1.0],
        anti_windup=anti_windup,
    )
    x, path, us = np.zeros(2), [], []
    for _ in range(steps):
        u, rec = pid.step(x)
        assert rec.saturated[0] == (abs(rec.unsaturated[0]) > 0.5)
        x = model.A @ x + model.B @ u
        path.append(x[0])
        us.append(u[0])
    return np.array(path), np.array(us)


def test_pid_saturates_and_anti_windup_cuts_the_overshoot():
    path_aw, u_aw = _pid_run(True)
    path_raw, u_raw = _pid_run(False)
    assert np.abs(u_aw).max() <= 0.5 and np.abs(u_raw).max() <= 0.5
    assert (np.abs(u_aw) == 0.5).any()  # the limit is active
    overshoot_aw, overshoot_raw = path_aw.max() - 1.0, path_raw.max() - 1.0
    assert overshoot_aw < 0.5 * overshoot_raw
    assert abs(path_aw[-1] - 1.0) < 0.01  # integral action removes the steady-state error


def test_pid_rejects_bad_arguments():
    base = dict(kp=1.0, ki=0.0, kd=0.0, dt=DT, action_low=-1.0, action_high=1.0, measured_indices=[0], reference=[0.0])
    for key, value, match in [
        ("kp", -1.0, "kp"),
        ("dt", 0.0, "dt"),
        ("action_low", 2.0, "low <= high"),
        ("reference", [math.nan], "reference"),
        ("measured_indices", [-1], "measured_indices"),
    ]:
        with pytest.raises(ValueError, match=match):
            PID(**{**base, key: value})
    with pytest.raises(ValueError, match="not finite"):
        PID(**base).step([math.nan])


@pytest.mark.gpu
def test_cuda_graph_rollout_matches_eager_and_the_controller_runs_on_cuda():
    """The captured rollout replays the eager kernels (float32 rounding at most); the loop runs on CUDA."""
    model, safe, ctrl = _controller(device="cuda", samples=256)
    x0 = torch.randn(256, 4, device="cuda")
    U = torch.randn(256, H, 2, device="cuda")
    graphed = CUDAGraphRollout(model, samples=256, horizon=H, device="cuda")
    torch.testing.assert_close(graphed.rollout(x0, U), model.rollout(x0, U), rtol=1e-5, atol=1e-6)
    ctrl.model = graphed
    ctrl.reset(1)
    _, records, path = _run(ctrl, model, 60)
    assert safe.h(torch.tensor(path[:, :2])).min() >= 0.0


def test_the_captured_form_of_a_period_computes_what_the_eager_one_does():
    """What cuda_graph=True captures, the period with its step and the filter's mismatch as tensors (read
    when the work runs), gives the eager period's read-back bit for bit (checked here on the CPU)."""
    _, _, eager = _controller(seed=2, eps=np.full(H, 0.04))
    _, _, captured = _controller(seed=2, eps=np.full(H, 0.04))
    eager.reset(3)
    captured.reset(3)
    kinds = set()
    for k in range(12):
        # at rest at the start, or moving nearer and nearer the obstacle: kept, replaced and fallback periods
        x0 = torch.tensor([0.0] * 4 if k % 2 else [0.03 * k, 0.035 * k, 0.4, 0.2], dtype=eager.sampler.dtype)
        mismatch = 0.002 * k
        eager.safety_filter.mismatch = captured.safety_filter.mismatch = mismatch
        a = eager._enqueue(x0, k, None, lambda _stage: None)
        b = captured._enqueue(x0, torch.tensor(k), torch.tensor(mismatch, dtype=x0.dtype), lambda _stage: None)
        torch.testing.assert_close(b.host, a.host, rtol=0, atol=0)
        decision = b.pending.finish(b.host.numpy()[: b.sizes[0]])
        expected = a.pending.finish(a.host.numpy()[: a.sizes[0]])
        assert dataclasses.replace(decision, admissible=None) == dataclasses.replace(expected, admissible=None)
        torch.testing.assert_close(decision.admissible, expected.admissible, rtol=0, atol=0)
        kinds.add("fallback" if decision.fallback else "intervened" if decision.intervened else "kept")
    assert {"fallback", "intervened"} <= kinds
    assert [r.step for r in captured.safety_filter.interventions] == [r.step for r in eager.safety_filter.interventions]


def test_cuda_graph_is_refused_where_it_cannot_run():
    with pytest.raises(ValueError, match="not a CUDA device"):
        _controller(cuda_graph=True)


@pytest.mark.gpu
@pytest.mark.parametrize("safety", [True, False])
@pytest.mark.parametrize("eps", [0.0, 0.04])
def test_a_period_replayed_as_a_cuda_graph_decides_as_the_eager_one(eps, safety):
    """cuda_graph=True replays one captured period (the generator registered with the graph, the state,
    step and mismatch copied in): on the same seed and the same observations it applies the inputs the
    eager controller applies, logs the same interventions (step and mismatch included), and a reset
    replays the episode."""
    model, _, eager = _controller(seed=2, eps=np.full(H, eps), device="cuda", safety=safety)
    _, _, graphed = _controller(seed=2, eps=np.full(H, eps), device="cuda", safety=safety, cuda_graph=True)
    A, B = np.asarray(model.A), np.asarray(model.B)

    def episode(steps=40):
        for c in (eager, graphed):
            c.reset(3)
        x, out = np.zeros(4), []
        for _ in range(steps):
            u, rec = eager.step(x)
            u_graph, rec_graph = graphed.step(x)
            np.testing.assert_array_equal(u_graph, u)
            assert dataclasses.replace(rec_graph, timings=None) == dataclasses.replace(rec, timings=None)
            out.append(u)
            x = A @ x + B @ u
        return np.array(out), rec_graph

    first, last = episode()
    assert math.isnan(last.timings.rollout_ms) and last.timings.update_ms > 0  # a replayed period
    assert any(v is not None for v in graphed._graphs.values())
    if safety:
        assert graphed.safety_filter.interventions == eager.safety_filter.interventions
        assert len(eager.safety_filter.interventions) > 0
    torch.testing.assert_close(graphed.sampler.mean, eager.sampler.mean, rtol=0, atol=0)
    np.testing.assert_array_equal(episode()[0], first)


def test_a_samplers_own_optimum_is_honoured():
    """A sampler subclass that picks its optimum differently (here: the second-best cost) is asked."""

    class SecondBest(SBMPC):
        @staticmethod
        def optimum(costs):
            return int(torch.argsort(costs)[1])

    _, _, controller = _controller(safety=False, sampler_class=SecondBest)
    controller.reset(1)
    _, record = controller.step(np.zeros(4))
    costs = controller.sampler.evaluate(controller.mapping.predictions, controller.mapping.inputs)
    assert record.optimum_index == record.chosen_index == int(torch.argsort(costs)[1])


def test_a_filter_that_overrides_only_filter_is_asked_through_it():
    """A subclass of AdaptiveCBF with its own ``filter`` (here: always the optimum) is not bypassed by the
    inherited ``decide``."""

    class KeepOptimum(AdaptiveCBF):
        def filter(self, x0, X, U, optimum_index, *, step=0):
            decision = super().filter(x0, X, U, optimum_index, step=step)
            return dataclasses.replace(decision, index=int(optimum_index), intervened=False)

    model, safe, ctrl = _controller()
    ctrl.safety_filter = KeepOptimum(safe, gamma=0.3, eps=np.zeros(H))
    ctrl.reset(1)
    _, records, _ = _run(ctrl, model, 30)
    assert all(r.chosen_index == r.optimum_index for r in records)
    assert any(r.intervention is not None for r in records)  # the parent's decision did differ somewhere


def test_a_sampler_that_overrides_only_update_is_asked_through_it():
    class Counting(SBMPC):
        calls = 0

        def update(self, *args, **kwargs):
            Counting.calls += 1
            return super().update(*args, **kwargs)

    model, _, controller = _controller(sampler_class=Counting)
    controller.reset(1)
    _run(controller, model, 5)
    assert Counting.calls == 5
