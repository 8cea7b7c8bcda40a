import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from shapely.geometry import Polygon

from parkpilot.geometry import (Pose2, footprint, polygons_overlap, rect_corners, vehicle_center,
                                wrap_angle)

coord = st.floats(-500, 500, allow_nan=False)
angle = st.floats(-20, 20, allow_nan=False)
poses = st.builds(Pose2, coord, coord, angle)


@given(angle)
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@given(poses, poses)
def test_compose_inverse_round_trip(a, b):
    back = a.compose(b).relative_to(a)
    assert math.isclose(back.x, b.x, abs_tol=1e-6) and math.isclose(back.y, b.y, abs_tol=1e-6)
    assert abs(wrap_angle(back.yaw - b.yaw)) < 1e-9


@given(poses, st.lists(st.tuples(coord, coord), min_size=1, max_size=8))
def test_transform_points_inverse(pose, pts):
    pts = np.asarray(pts)
    assert np.allclose(pose.inverse_transform_points(pose.transform_points(pts)), pts, atol=1e-6)


@given(poses)
def test_footprint_centre_and_area(pose):
    fp = footprint(pose, 4.7, 1.9, 0.95)
    c = vehicle_center(pose, 0.5 * 4.7 - 0.95)
    assert np.allclose(fp.mean(axis=0), [c.x, c.y], atol=1e-6)
    assert math.isclose(Polygon(fp).area, 4.7 * 1.9, rel_tol=1e-6)


rects = st.builds(lambda x, y, yaw, l, w: rect_corners(x, y, yaw, l, w),
                  st.floats(-10, 10), st.floats(-10, 10), angle, st.floats(0.5, 6), st.floats(0.5, 3))


@given(rects, rects)
def test_sat_matches_shapely(a, b):
    pa, pb = Polygon(a), Polygon(b)
    inter = pa.intersection(pb).area
    if inter > 1e-6:
        assert polygons_overlap(a, b)
    elif pa.distance(pb) > 1e-6:
        assert not polygons_overlap(a, b)
