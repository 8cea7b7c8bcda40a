"""control/plan_filter.py: a predicted trajectory made drivable before the MPC reads it, and the follower's
pre-steering that gives way to tracking (TrackerConfig.presteer_max_s)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from parkpilot.control import MpcConfig, MpcController, TrackerConfig, detect_cusps, limit_acceleration
from parkpilot.types import EgoState, Gear, Trajectory

DT = 0.2


def _second_differences(pts: np.ndarray) -> np.ndarray:
    p = np.vstack([[0.0, 0.0], pts])
    return np.hypot(*(p[:-2] - 2 * p[1:-1] + p[2:]).T) / DT ** 2


def _smooth_trajectory(v0: float, accel: float, curvature: float, n: int = 30) -> np.ndarray:
    """A car's timed trajectory at parking speeds: v0 + accel t, held within 0..3 m/s (a stop, a cruise),
    on an arc of constant curvature."""
    t = DT * np.arange(0, n + 1)
    v = np.clip(v0 + accel * t, 0.0, 3.0)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])[1:]
    if abs(curvature) < 1e-9:
        return np.stack([s, np.zeros_like(s)], axis=1)
    return np.stack([np.sin(curvature * s) / curvature, (1 - np.cos(curvature * s)) / curvature], axis=1)


@settings(max_examples=60, deadline=None)
@given(v0=st.floats(0.0, 3.0), accel=st.floats(-1.5, 1.5), curvature=st.floats(-0.2, 0.2),
       reverse=st.booleans())
def test_a_drivable_trajectory_is_followed_as_predicted(v0, accel, curvature, reverse):
    pts = _smooth_trajectory(v0, accel, curvature) * (-1 if reverse else 1)
    assert _second_differences(pts).max() <= 4.0 + 1e-9
    assert np.array_equal(limit_acceleration(pts, DT), pts)


def test_a_genuine_cusp_stays():
    """Forward 1 m, slowing into a stop, then back out: the points bunch up at the cusp, and it stays."""
    fwd = _smooth_trajectory(1.0, -0.5, 0.0, 10)
    back = fwd[-1] - _smooth_trajectory(0.0, 1.0, 0.0, 20) * [1, 1]
    pts = np.vstack([fwd, back])
    out = limit_acceleration(pts, DT)
    assert np.array_equal(out, pts) and len(detect_cusps(np.vstack([[0, 0], out]))) == 1


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.floats(0.1, 1.0))
def test_jumps_are_replaced_and_the_end_is_kept(seed, noise):
    """A forward trajectory with jumps of up to `noise` m per point: the jitter's cusps go, the length
    stays, the point where the car is to stop is kept, and nothing else moves more than needed."""
    rng = np.random.default_rng(seed)
    clean = _smooth_trajectory(2.0, 0.0, 0.05)
    noisy = clean + rng.uniform(-noise, noise, clean.shape)
    out = limit_acceleration(noisy, DT)
    assert out.shape == noisy.shape and np.isfinite(out).all()
    assert np.array_equal(out[-1], noisy[-1])
    assert len(detect_cusps(np.vstack([[0, 0], out[:-1]]))) <= len(detect_cusps(np.vstack([[0, 0], noisy[:-1]])))
    assert np.abs(out - clean).max() <= np.abs(noisy - clean).max() * 2 + 0.05
    assert _second_differences(out[:-1]).max() < _second_differences(noisy[:-1]).max() + 1e-9


def test_a_zigzag_from_rest_loses_its_phantom_cusps():
    """The long-range eval's plan that held the car at the start: forward to 14 m, but back and forth by
    up to a metre on the way (8 cusps taken literally)."""
    x = [0.24, 0.52, 0.67, 0.69, 0.49, 0.99, 1.33, 1.35, 0.38, 0.69, 1.79, 1.73, 1.89, 3.68, 3.46, 4.68, 5.21,
         5.21, 5.88, 7.33, 7.97, 9.73, 9.54, 10.88, 11.98, 11.96, 11.8, 13.17, 13.53, 13.8]
    y = [0.1, -0.12, 0.05, 0.02, -0.11, -0.17, 0.22, -0.4, -0.25, 0.21, -0.16, -0.27, 0.21, -0.08, -0.12, 0.2,
         -0.05, -0.32, -0.0, -0.37, -0.01, 0.13, -1.21, -0.34, -0.53, 0.1, -0.94, 0.63, -0.13, -0.16]
    pts = np.stack([x, y], axis=1)
    assert len(detect_cusps(np.vstack([[0, 0], pts]))) >= 8
    out = limit_acceleration(pts, DT)
    assert len(detect_cusps(np.vstack([[0, 0], out]))) == 0 and np.all(np.diff(out[:, 0]) > 0)


@pytest.mark.parametrize("bad", [0.0, -0.2, math.nan])
def test_a_bad_step_is_an_error(bad):
    with pytest.raises(ValueError, match="dt"):
        limit_acceleration(np.ones((3, 2)), bad)


def test_zero_bound_follows_as_predicted():
    pts = np.array([[0.5, 0.0], [0.1, 0.4], [1.0, -0.3]])
    assert np.array_equal(limit_acceleration(pts, DT, 0.0), pts)


def _ego(t: float, wheel: float) -> EgoState:
    return EgoState(t=t, x=0.0, y=0.0, yaw=0.0, v=0.0, accel=0.0, steering_wheel_angle=wheel * 16.0,
                    wheel_angle=wheel, throttle=0.0, brake=0.3, gear=Gear.D)


@pytest.mark.parametrize("limit, sets_off", [(math.inf, False), (2.0, True)])
def test_presteering_gives_way_when_every_plan_wants_another_angle(limit, sets_off):
    """A fresh plan every 0.1 s, curving left then right in turn from a standstill: pre-steering for each
    would hold the car for good (the wheels never get there); with presteer_max_s it drives off."""
    mpc = MpcController(config=MpcConfig(time_budget_ms=math.inf), tracker_config=TrackerConfig(
        presteer_max_s=limit))
    s = np.linspace(0.3, 6.0, 30)
    kinds = []
    for i in range(150):                      # 3 s of 20 ms ticks, wheels straight (they never get there)
        t = 0.02 * i
        k = 0.25 if (i // 5) % 2 == 0 else -0.25
        pts = np.stack([np.sin(k * s) / k, (1 - np.cos(k * s)) / k], axis=1)
        mpc.step(_ego(t, 0.0), Trajectory(pts, DT, 0.1 * (i // 5)))
        kinds.append(mpc.last_status)
    assert kinds[0] == "presteer"
    assert ("presteer" not in kinds[-40:]) is sets_off
    if sets_off:
        assert kinds.index("solved") * 0.02 == pytest.approx(2.0, abs=0.05)
