"""The expert's speed profile drives like a good driver (issue 11): a wheel swing at a cusp is made
standing still, so it does not slow the approach; a swing while moving slows only around it."""

import numpy as np

from parkpilot.drivers.planning import SpeedConfig, speed_profile
from parkpilot.drivers.planning.path import MANOEUVRE
from parkpilot.drivers.planning import reeds_shepp as rs
from parkpilot.geometry import Pose2
from parkpilot.types import VehicleParams

P = VehicleParams()


def _arcs(kinds_dirs, length=5.0, radius=5.0):
    names = {"L": "left", "R": "right", "S": "straight"}
    segs = tuple(rs.RsSegment(names[k], d, length) for k, d in kinds_dirs)
    return rs.sample(Pose2(0.0, 0.0, 0.0), rs.RsCandidate(segs, radius), 0.1, MANOEUVRE)


def _time(path, v):
    v = np.abs(v)
    return float(np.sum(path.step_lengths / np.maximum(0.5 * (v[:-1] + v[1:]), 1e-3)))


def test_a_wheel_swing_at_a_cusp_does_not_slow_the_approach():
    path = _arcs((("L", 1), ("R", -1)))                  # full swing left -> right, at the cusp
    assert len(path.cusps) == 1
    v = np.abs(speed_profile(path, P, SpeedConfig()))
    c = int(path.cusps[0])
    cfg = SpeedConfig()
    # 1.5 m before the cusp it is still at manoeuvring speed (the stop's ramp is ~1 m long).
    i = int(np.searchsorted(path.s, path.s[c] - 1.5))
    assert v[i] > 0.9 * cfg.v_manoeuvre
    assert v[c] == 0.0


def test_a_wheel_swing_while_moving_slows_only_around_it():
    path = _arcs((("L", 1), ("R", 1)))                   # the same swing, driving on through it
    assert len(path.cusps) == 0
    v = np.abs(speed_profile(path, P, SpeedConfig()))
    j = int(np.argmax(np.abs(np.diff(path.curvature)) > 0.05))
    assert v[j] <= 0.5                                   # slow across the swing ...
    far = np.abs(path.s - path.s[j]) > 2.0
    assert np.all(v[far & (path.s > 2.0) & (path.s < path.s[-1] - 2.0)] > 1.0)   # ... and not elsewhere
    # About 10 m of manoeuvre in well under the 17 s the old profile (1.5 m slow window) needed.
    assert _time(path, v) < 14.0
