"""control.innovation: what a filter's mismatch estimate adapts to (chosen components, averaged, measured by
the sensor), in AdaptiveCBF, PaperCBF and the pass-through filter alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from control.baselines import PassThroughFilter
from control.innovation import InnovationAverage
from control.paper_cbf import PaperCBF
from control.safety import AdaptiveCBF, Tube


def test_cbf_adapts_to_the_averaged_sensor_innovation_of_its_error_components():
    """Zero-mean noise averages out of the mismatch estimate; a persistent error goes in."""
    tube = Tube(np.array([[0.0, 0.0], [0.1, 0.0]]), 0.01, indices=(0, 1))
    cbf = AdaptiveCBF(
        tube, gamma=0.5, eps=np.full(3, 1e-3), adapt_rate=0.05, error_components=(0, 1), error_smoothing=0.1
    )
    rng = np.random.default_rng(0)
    predicted = np.zeros(10)
    for _ in range(400):
        cbf.innovation.measurement = rng.normal(0.0, 1e-3, 2)
        cbf.update(np.zeros(10), predicted)
    noisy = cbf.mismatch
    for _ in range(100):
        cbf.innovation.measurement = np.array([3e-3, 0.0])
        cbf.update(np.zeros(10), predicted)
    assert noisy < 0.5e-3  # the raw one-step errors (Rayleigh, mean 1.25 mm) would exceed eps_1 = 1 mm
    assert cbf.mismatch == pytest.approx(2e-3, abs=0.1e-3)  # 3 mm persistent, less eps_1


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))
def test_without_options_the_states_pass_unchanged(observed, predicted):
    """The default (all components, no averaging, no measurement): the filter sees the states as given, so
    its error is the plain ||x_obs - x_pred||."""
    avg = InnovationAverage()
    o, p = avg(np.array(observed), np.array(predicted))
    assert o is not None and np.array_equal(o, observed) and np.array_equal(p, predicted)
    cbf = AdaptiveCBF(Tube(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.5, indices=(0, 1)), gamma=0.5, eps=[0.0])
    expected = float(
        torch.linalg.vector_norm(
            torch.tensor(observed, dtype=torch.float64) - torch.tensor(predicted, dtype=torch.float64)
        )
    )
    assert cbf.update(np.array(observed), np.array(predicted)) == pytest.approx(expected, abs=1e-12)


def test_error_components_leave_the_other_components_out_of_the_error():
    """A 3 rad error on a component the safe set does not read does not enter the error on (0, 1)."""
    tube = Tube(np.array([[0.0, 0.0], [0.1, 0.0]]), 0.01, indices=(0, 1))
    observed, predicted = np.array([0.003, 0.004, 3.0]), np.zeros(3)
    for flt in (
        AdaptiveCBF(tube, gamma=0.5, eps=[0.0], error_components=(0, 1)),
        PaperCBF(tube, gamma=0.5, eps=[0.0], error_components=(0, 1)),
        PassThroughFilter(tube, error_components=(0, 1)),
    ):
        assert flt.update(observed, predicted) == pytest.approx(0.005, rel=1e-12), type(flt).__name__
    assert AdaptiveCBF(tube, gamma=0.5, eps=[0.0]).update(observed, predicted) > 3.0


def test_the_average_resets_with_the_filter():
    cbf = AdaptiveCBF(
        Tube(np.array([[0.0, 0.0], [0.1, 0.0]]), 0.01, indices=(0, 1)), gamma=0.5, eps=[0.0], error_smoothing=0.5
    )
    cbf.update(np.array([0.002, 0.0]), np.zeros(2))
    assert cbf.update(np.zeros(2), np.zeros(2)) == pytest.approx(0.001)  # half of the last innovation kept
    cbf.reset()
    assert cbf.update(np.zeros(2), np.zeros(2)) == 0.0


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [({"components": (0, 0)}, "distinct"), ({"components": (-1,)}, "distinct"), ({"smoothing": 0.0}, "smoothing")],
)
def test_bad_options_name_themselves(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        InnovationAverage(**kwargs)


def test_a_measurement_of_the_wrong_size_is_refused():
    avg = InnovationAverage(components=(0, 1))
    avg.measurement = np.zeros(3)
    with pytest.raises(ValueError, match="3 entries"):
        avg(np.zeros(4), np.zeros(4))


def test_groups_give_the_largest_point_error_that_a_bound_per_point_covers():
    """Two tracked points off by 3 mm and 4 mm: the grouped error is 4 mm (the joint norm would be 5 mm)."""
    tube = Tube(np.array([[0.0, 0.0], [0.1, 0.0]]), 0.01, indices=(0, 1))
    observed, predicted = np.array([0.003, 0.0, 7.0, 0.0, 0.004]), np.zeros(5)
    grouped = AdaptiveCBF(tube, gamma=0.5, eps=[0.0], error_components=((0, 1), (3, 4)))
    assert grouped.update(observed, predicted) == pytest.approx(0.004, rel=1e-12)
    joint = PassThroughFilter(tube, error_components=(0, 1, 3, 4))
    assert joint.update(observed, predicted) == pytest.approx(0.005, rel=1e-12)
    with pytest.raises(ValueError, match="distinct"):
        InnovationAverage(components=((0, 1), (1, 2)))
