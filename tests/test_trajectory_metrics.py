"""The paper's open-loop metrics (eq. 7-9): hand-computed cases and properties."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from parkpilot.evaluation.trajectory_metrics import (fourier_difference, hausdorff_distance, l2_distance,
                                                      trajectory_metrics)

traj = arrays(np.float64, (30, 2), elements=st.floats(-50, 50, allow_nan=False, width=32))


def test_hand_computed():
    true = np.stack([np.arange(30) * 0.5, np.zeros(30)], axis=1)
    pred = true + np.array([0.0, 0.3])                        # shifted sideways by 0.3 m
    assert np.isclose(l2_distance(pred, true), 0.3)
    assert np.isclose(hausdorff_distance(pred, true), 0.3)
    # a constant offset only moves the DC coefficient: |sum z_P| - |sum z_G| over 30 points
    zp, zg = (pred[:, 0] + 1j * pred[:, 1]).sum(), (true[:, 0] + 1j * true[:, 1]).sum()
    assert np.isclose(fourier_difference(pred, true), abs(abs(zp) - abs(zg)))


def test_hausdorff_is_symmetric_max_of_min():
    a = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = np.array([[0.0, 0.0], [3.0, 0.0]])
    assert np.isclose(hausdorff_distance(a, b), 2.0)          # b's (3,0) is 2 m from a's nearest point
    assert np.isclose(l2_distance(a, b), 1.0)


def test_batched_matches_single():
    rng = np.random.default_rng(0)
    p, g = rng.normal(size=(5, 30, 2)), rng.normal(size=(5, 30, 2))
    m = trajectory_metrics(p, g)
    for i in range(5):
        assert np.isclose(m["l2"][i], l2_distance(p[i], g[i]))
        assert np.isclose(m["hausdorff"][i], hausdorff_distance(p[i], g[i]))
        assert np.isclose(m["fourier"][i], fourier_difference(p[i], g[i]))


@settings(max_examples=60, deadline=None)
@given(traj, traj)
def test_properties(p, g):
    assert l2_distance(p, p) == 0.0 and hausdorff_distance(p, p) == 0.0 and fourier_difference(p, p) == 0.0
    assert np.isclose(hausdorff_distance(p, g), hausdorff_distance(g, p))
    assert np.isclose(fourier_difference(p, g), fourier_difference(g, p))
    # the Hausdorff distance never exceeds the largest pointwise distance
    assert hausdorff_distance(p, g) <= np.linalg.norm(p - g, axis=1).max() + 1e-9
    assert l2_distance(p, g) >= 0.0
