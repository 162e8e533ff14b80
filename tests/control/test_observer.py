"""control.observer: the alpha-beta observer with the model as process model, the offset-free disturbance
estimate, and a late sensor compared with the prediction for its period; here in the arm's layout (tip
position 0-2 measured by a camera, its velocity 3-5, four stepper angles 6-9 measured directly)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from control.observer import AlphaBetaObserver, OffsetEstimate

ARM = {"state_dim": 10, "position": (0, 1, 2), "velocity": (3, 4, 5), "direct": (6, 7, 8, 9)}


def arm_observer(**kwargs) -> AlphaBetaObserver:
    return AlphaBetaObserver(**(ARM | kwargs))


def test_observer_blends_prediction_and_camera_with_its_gains():
    obs = arm_observer(position_gain=0.5, velocity_gain=0.2, offset_gain=0.1, dt=0.02)
    capstans = np.array([0.1, 0.2, 0.3, 0.4])
    first = obs(np.array([0.01, 0.02, -0.3]), capstans, None)
    np.testing.assert_array_equal(first, [0.01, 0.02, -0.3, 0, 0, 0, 0.1, 0.2, 0.3, 0.4])  # at rest
    predicted = np.array([0.011, 0.02, -0.3, 0.05, 0.0, 0.0, 0, 0, 0, 0])
    camera = np.array([0.013, 0.018, -0.3])
    x = obs(camera, capstans, torch.as_tensor(predicted, dtype=torch.float32))
    predicted = predicted.astype(np.float32).astype(np.float64)  # as the controller holds it
    r = camera - predicted[:3]
    np.testing.assert_allclose(x[:3], predicted[:3] + 0.5 * r, atol=1e-9)
    np.testing.assert_allclose(x[3:6], predicted[3:6] + 0.2 / 0.02 * r, atol=1e-6)
    np.testing.assert_allclose(obs.offset.numpy()[:3], 0.1 * r, atol=1e-9)
    np.testing.assert_allclose(obs.offset.numpy()[3:6], 0.1 * r / 0.02, atol=1e-7)


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_observer_compares_a_late_frame_with_the_prediction_for_its_period(delay):
    """The tip moves at 16 mm/s and the model predicts it exactly; a camera ``delay`` periods late shows
    where it was. Compensated, the innovation is zero and the carried-forward frame is the tip now; without
    compensation the lag (16 mm/s x delay x 20 ms) is taken for a model error."""
    dt, v = 0.02, np.array([0.016, 0.0, 0.0])
    tip = lambda k: np.array([0.0, 0.0, -0.3]) + v * k * dt  # noqa: E731
    capstans = np.zeros(4)
    late = arm_observer(position_gain=0.6, velocity_gain=0.2, offset_gain=0.0, dt=dt, delay=delay)
    naive = arm_observer(position_gain=0.6, velocity_gain=0.2, offset_gain=0.0, dt=dt)
    for k in range(10):
        frame = tip(max(k - delay, 0))
        predicted = None if k == 0 else np.concatenate([tip(k), v, capstans])
        late(frame, capstans, predicted)
        naive(frame, capstans, predicted)
        if k > delay:
            np.testing.assert_allclose(late.innovation, 0.0, atol=1e-15)
            np.testing.assert_allclose(late.compensated, tip(k), atol=1e-15)
            np.testing.assert_allclose(naive.innovation, -v * delay * dt, atol=1e-15)
            np.testing.assert_array_equal(naive.compensated, frame)
    with pytest.raises(ValueError, match="delay"):
        arm_observer(position_gain=0.6, velocity_gain=0.2, offset_gain=0.0, dt=dt, delay=-1)


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_a_late_frame_corrects_once(delay):
    """The tip rests 10 mm from where the observer starts and the model predicts no motion; a late camera
    shows the true tip. Each correction is applied once: the position estimate closes the gap monotonically,
    (1 - alpha)^n as without latency, where applying it again for every period of the delay overshoots."""
    alpha, p_true = 0.6, np.array([0.01, 0.0, -0.3])
    obs = arm_observer(position_gain=alpha, velocity_gain=0.0, offset_gain=0.0, dt=0.02, delay=delay)
    state = np.zeros(10)
    state[2] = -0.3  # the first estimate: 10 mm off in x
    gaps = []
    for _ in range(12):
        state = obs(p_true, np.zeros(4), state.copy())  # the model predicts the last estimate again
        gaps.append(p_true[0] - state[0])
    assert all(0.0 <= b <= a + 1e-15 for a, b in zip(gaps, gaps[1:], strict=False)), gaps
    assert gaps[:delay] == [0.01] * delay  # until a prediction of the frame's period is kept
    np.testing.assert_allclose(gaps[-1], 0.01 * (1 - alpha) ** (12 - delay), rtol=1e-9)


def test_components_neither_measured_nor_direct_keep_the_prediction():
    """A state with an unmeasured component (here 2): the estimate keeps the model's prediction of it."""
    obs = AlphaBetaObserver(state_dim=3, position=(0,), velocity=(1,), position_gain=1.0, velocity_gain=0.0, dt=0.1)
    assert obs(np.array([0.5]), None, None).tolist() == [0.5, 0.0, 0.0]
    x = obs(np.array([0.7]), None, np.array([0.6, 1.0, -2.0]))
    np.testing.assert_allclose(x, [0.7, 1.0, -2.0])


def test_offset_estimate_integrates_the_innovation_into_position_and_velocity_bias():
    est = OffsetEstimate(state_dim=4, position=(0, 1), velocity=(2, 3), gain=0.25, dt=0.5)
    est.update([0.04, -0.08])
    est.update([0.04, 0.0])
    np.testing.assert_allclose(est.offset.numpy(), [0.02, -0.02, 0.04, -0.04])


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"position": ()}, "at least one"),
        ({"position": (0, 10)}, "position"),
        ({"velocity": (3, 4)}, "one component per position"),
        ({"direct": (2, 6)}, "overlap"),
        ({"position_gain": 0.0}, "position_gain"),
        ({"velocity_gain": 2.0}, "velocity_gain"),
        ({"dt": 0.0}, "dt"),
        ({"delay": 1.5}, "delay"),
        ({"offset_gain": 1.5}, "gain"),
    ],
)
def test_bad_observer_arguments_name_the_argument(kwargs, fragment):
    args = {"position_gain": 0.5, "velocity_gain": 0.2, "dt": 0.02} | kwargs
    with pytest.raises(ValueError, match=fragment):
        arm_observer(**args)


def test_a_non_finite_measurement_is_refused():
    obs = arm_observer(position_gain=0.5, velocity_gain=0.2, dt=0.02)
    with pytest.raises(ValueError, match="finite"):
        obs(np.array([0.0, np.nan, -0.3]), np.zeros(4), None)
    with pytest.raises(ValueError, match="measures 3"):
        obs(np.zeros(2), np.zeros(4), None)
