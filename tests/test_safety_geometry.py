"""The supervisor's geometry helpers: stopping distance, echo points, footprint sweeps."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from parkpilot.geometry import Pose2, wrap_angle
from parkpilot.safety.supervisor import (UltrasonicMount, arc_poses, collision_ahead_m, default_ultrasonic_mounts,
                                         echo_points, first_contact, path_poses, reexpress_points,
                                         stopping_distance)
from parkpilot.types import VehicleParams

P = VehicleParams()
XF = P.length - P.rear_overhang          # front bumper, ego frame


def test_mounts_agree_with_the_simulator():
    from parkpilot.sim.sensors import default_ultrasonic_mounts as sim_mounts
    for p in (P, VehicleParams(length=4.2, width=1.8, rear_overhang=0.8)):
        a, b = sim_mounts(p), default_ultrasonic_mounts(p)
        assert [(m.name, m.x, m.y, m.yaw) for m in a] == [(m.name, m.x, m.y, m.yaw) for m in b]


def test_stopping_distance():
    assert stopping_distance(0.0, 4.0, 0.2, 0.1) == pytest.approx(0.1)
    assert stopping_distance(-2.0, 4.0, 0.2, 0.1) == pytest.approx(0.5 + 0.4 + 0.1)


def test_echo_points_drop_missing_echoes():
    m = (UltrasonicMount("a", 1.0, 0.0, 0.0), UltrasonicMount("b", 0.0, 1.0, math.pi / 2),
         UltrasonicMount("c", 0.0, 0.0, 0.0))
    pts = echo_points((0.5, 2.0, math.inf), m)
    assert pts == pytest.approx(np.array([[1.5, 0.0], [0.0, 3.0]]))
    assert echo_points((math.nan, -1.0), m).shape == (0, 2)
    assert echo_points((1.0, 1.0, 1.0, 1.0), m).shape == (3, 2)     # extra ranges without a mount: dropped


def test_arc_poses_straight_and_turning():
    poses, s = arc_poses(0.0, -1, 1.0, 0.25, P.wheelbase)
    assert s == pytest.approx([0, 0.25, 0.5, 0.75, 1.0])
    assert poses[-1] == pytest.approx([-1.0, 0.0, 0.0])
    poses, s = arc_poses(0.3, 1, math.pi, 0.01, P.wheelbase)
    r = P.wheelbase / math.tan(0.3)
    assert np.hypot(poses[:, 0], poses[:, 1] - r) == pytest.approx(np.full(len(s), r))
    assert poses[-1, 2] == pytest.approx(s[-1] / r)


def test_path_poses_resample_and_reverse_at_a_cusp():
    pts = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])      # forward 1 m, then back 2 m
    poses, s = path_poses(pts, 10.0, 0.5)
    assert s == pytest.approx([0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    assert poses[:, 2] == pytest.approx(np.zeros(7))       # reversing keeps the car's heading
    assert poses[-1, :2] == pytest.approx([-1.0, 0.0])
    poses, s = path_poses(np.array([[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]), 1.5, 1.0)
    assert poses[1, 2] == 0.0                              # car -> plan: the car's own heading
    assert poses[2, 2] == pytest.approx(math.pi / 2)
    assert s[-1] == pytest.approx(1.5)                     # resampled out to `length`, no further
    poses, s = path_poses(np.array([[1e6, 0.0]]), 2.0, 0.05)   # a huge segment costs only what is swept
    assert len(s) == 41 and s[-1] == pytest.approx(2.0)


def test_path_poses_ignore_cross_track_offset_and_point_noise():
    # a plan 3 cm to the right of the car, points 0.1 m apart with +-1 cm of noise: the heading stays ~0
    rng = np.random.default_rng(0)
    x = np.arange(0.1, 3.0, 0.1)
    pts = np.stack([x, -0.03 + rng.uniform(-0.01, 0.01, len(x))], axis=1)
    poses, _ = path_poses(pts, 3.0, 0.05)
    assert np.max(np.abs(poses[:, 2])) < math.radians(3.0)
    poses, _ = path_poses(np.array([[0.01, 0.0], [0.02, 0.1]]), 1.0, 0.05)   # closer than min_segment: dropped
    assert len(poses) == 1 + 3


def test_path_poses_average_headings_past_the_sweep():
    # 0.1 m points straight to x = 1, then a left turn; swept to 0.95 m, the last segment's heading
    # averages the segments whose middles lie within 0.25 m of its own: three straight, two turned
    pts = [(x / 10, 0.0) for x in range(1, 11)] + [(1.0, y / 10) for y in range(1, 6)]
    poses, s = path_poses(np.array(pts), 0.95, 0.05)
    assert s[-1] == pytest.approx(0.95)
    assert poses[-1, 2] == pytest.approx(math.radians(90.0 * 2 / 5))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 60), st.floats(0.05, 4.0), st.sampled_from([0.05, 0.1, 0.5]))
def test_path_poses_do_not_depend_on_the_path_beyond_the_sweep(seed, n, length, step):
    # path_poses stops reading the path where no heading average can reach: whatever follows a point
    # more than length + smooth along the path must not change the poses
    rng = np.random.default_rng(seed)
    pts = np.cumsum(rng.normal(0.05, 0.4, (n, 2)), axis=0)
    # the path's arc length as path_poses keeps it (points under 5 cm from the last kept one dropped)
    last, along, crossed, far = np.zeros(2), 0.0, None, None
    for i, p in enumerate(pts):
        d = float(np.hypot(*(p - last)))
        if d < 0.05:
            continue
        along, last = along + d, p
        crossed = along if crossed is None and along >= length else crossed
        if crossed is not None and along > crossed + 0.5:    # half the 0.5 m smoothing window, and more
            far = i + 1
            break
    if far is None:
        return
    tail = np.cumsum(rng.normal(0.0, 1.0, (20, 2)), axis=0) + pts[far - 1]
    a = path_poses(pts, length, step)
    b = path_poses(np.vstack([pts[:far], tail]), length, step)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def _path_headings_by_definition(points, length, min_segment=0.05, smooth=0.5):
    """The heading of each swept segment as path_poses defines it, the slow way: every segment's length-
    weighted average over all segments whose middles lie within smooth / 2 of its own."""
    kept, seg, yaw, start = [(0.0, 0.0)], [], 0.0, 0.0
    for px, py in np.asarray(points, dtype=float).tolist():
        dx, dy = px - kept[-1][0], py - kept[-1][1]
        d = math.hypot(dx, dy)
        if d < min_segment:
            continue
        if seg:
            ang = math.atan2(dy, dx)
            car = ang if math.cos(ang - yaw) >= 0.0 else ang + math.pi
            yaw = yaw + wrap_angle(car - yaw)
        seg.append((start, d, yaw))
        kept.append((px, py))
        start += d
    mids = [(a + 0.5 * d, d, y) for a, d, y in seg]
    out = []
    for a, d, _ in seg:
        num = den = 0.0
        for m, dk, yk in mids:
            if abs(m - (a + 0.5 * d)) <= 0.5 * smooth:
                num += dk * yk
                den += dk
        out.append(num / den)
        if a + d >= length:
            break
    return out


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 80), st.floats(0.05, 4.0), st.sampled_from([0.02, 0.05, 0.1, 0.3]))
def test_path_poses_headings_are_the_windowed_averages(seed, n, length, spacing):
    # path_poses only visits the segments near each one: the same headings, bit for bit, as averaging
    # over all of them
    rng = np.random.default_rng(seed)
    pts = np.cumsum(rng.normal(spacing, spacing * rng.choice([0.1, 1.0, 3.0]), (n, 2)), axis=0)
    poses, _ = path_poses(pts, length, 0.05)
    headings = list(dict.fromkeys(poses[1:, 2].tolist()))        # one per swept segment, in order
    expected = _path_headings_by_definition(pts, length)
    assert all(h in expected for h in headings)
    assert headings == list(dict.fromkeys(expected))[:len(headings)]


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 12), st.sampled_from([-1, 0, 1]), st.floats(-0.6, 0.6),
       st.floats(0.0, 6.0))
def test_collision_ahead_is_first_contact_on_each_sweep(seed, n_obstacles, direction, wheel_angle, length):
    # both sweeps go through one footprint test: the same answer as testing each on its own
    rng = np.random.default_rng(seed)
    obstacles = rng.uniform(-3.0, 8.0, (n_obstacles, 2))
    plan = np.cumsum(rng.normal(0.1, 0.05, (40, 2)), axis=0)
    arc, along = collision_ahead_m(obstacles, P, direction=direction, wheel_angle=wheel_angle, length=length,
                                   margin=0.05, plan_points=plan)
    alone = (first_contact(*arc_poses(wheel_angle, direction, length, 0.05, P.wheelbase), obstacles, P, 0.05)
             if direction else math.inf)
    assert arc == alone
    assert along == first_contact(*path_poses(plan, length, 0.05), obstacles, P, 0.05)


def test_first_contact():
    poses, s = arc_poses(0.0, 1, 2.0, 0.1, P.wheelbase)
    obstacle = np.array([[XF + 0.5, 0.0]])
    assert first_contact(poses, s, obstacle, P, 0.0) == pytest.approx(0.4)     # last pose before contact
    assert first_contact(poses, s, obstacle, P, 0.2) == pytest.approx(0.2)
    assert first_contact(poses, s, np.array([[XF - 0.1, 0.0]]), P, 0.0) == 0.0  # already touching
    assert first_contact(poses, s, np.array([[XF + 0.5, 1.2]]), P, 0.0) == math.inf
    assert first_contact(poses, s, np.zeros((0, 2)), P, 0.0) == math.inf
    assert first_contact(np.zeros((0, 3)), np.zeros(0), obstacle, P, 0.0) == math.inf


def test_collision_ahead_along_the_arc_and_the_plan():
    obstacle = np.array([[XF + 0.3, 1.1]])                 # ahead-left, outside the straight corridor
    arc, plan = collision_ahead_m(obstacle, P, direction=1, wheel_angle=0.0, length=3.0)
    assert arc == math.inf and plan == math.inf
    turn = P.wheelbase / math.tan(0.4)
    pts = np.array([[turn * math.sin(a), turn * (1 - math.cos(a))] for a in np.linspace(0.02, 1.0, 30)])
    arc, plan = collision_ahead_m(obstacle, P, direction=1, wheel_angle=0.0, length=3.0, plan_points=pts)
    assert arc == math.inf and plan < 1.0
    arc, _ = collision_ahead_m(obstacle, P, direction=1, wheel_angle=0.4, length=3.0)
    assert arc < 1.0
    arc, plan = collision_ahead_m(obstacle, P, direction=0, wheel_angle=0.4, length=3.0,
                                  plan_points=np.zeros((0, 2)))
    assert arc == math.inf and plan == math.inf


def test_reexpress_points():
    then, now = Pose2(0.0, 0.0, 0.0), Pose2(1.0, 0.0, math.pi / 2)
    assert reexpress_points(np.array([[2.0, 0.0]]), then, now) == pytest.approx(np.array([[0.0, -1.0]]))
