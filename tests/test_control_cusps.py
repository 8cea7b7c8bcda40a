"""Cusp detection and direction of travel along polylines."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from parkpilot.control import detect_cusps, segment_directions, split_at_cusps
from parkpilot.control.cusps import first_direction
from parkpilot.control.follower import directions_from_speeds
from parkpilot.control.reference import build_segments


def test_straight_line_has_no_cusp():
    pts = np.column_stack([np.linspace(0, 5, 11), np.zeros(11)])
    assert detect_cusps(pts).tolist() == []
    assert segment_directions(pts).tolist() == [1] * 10


def test_back_and_forth_has_one_cusp_at_turning_point():
    pts = np.array([[0, 0], [1, 0], [2, 0], [1.5, 0.1], [1, 0.3]], dtype=float)
    assert detect_cusps(pts).tolist() == [2]
    assert segment_directions(pts, first=1).tolist() == [1, 1, -1, -1]
    assert split_at_cusps(len(pts), detect_cusps(pts)) == [(0, 2), (2, 4)]


def test_right_angle_is_not_a_cusp_and_duplicates_make_none():
    pts = np.array([[0, 0], [1, 0], [1, 1]], dtype=float)
    assert detect_cusps(pts).tolist() == []
    dup = np.array([[0, 0], [1, 0], [1, 0], [1, 0], [0, 0]], dtype=float)
    assert detect_cusps(dup).tolist() == [1]        # one cusp where the car stops, not three


def test_standstill_jitter_makes_no_cusp():
    rng = np.random.default_rng(0)
    pts = np.vstack([np.column_stack([np.linspace(0, 2, 5), np.zeros(5)]),
                     [2, 0] + rng.normal(0, 2e-4, (6, 2)),         # sub-mm noise at a stop
                     np.column_stack([np.linspace(2.5, 4, 4), np.zeros(4)])])
    assert detect_cusps(pts).tolist() == []


def test_first_direction_from_heading():
    pts = np.array([[0, 0], [-1, 0], [-2, 0]], dtype=float)
    assert first_direction(pts, 0.0) == -1
    assert first_direction(pts, math.pi) == 1


def test_directions_from_speeds_signed_and_magnitudes():
    pts = np.array([[0, 0], [1, 0], [2, 0], [1, 0.2], [0, 0.5]], dtype=float)
    assert directions_from_speeds(pts, np.array([0, 1, 0, -1, 0.0])).tolist() == [1, 1, -1, -1]
    # magnitudes only: the geometry's cusp decides
    assert directions_from_speeds(pts, np.array([0, 1, 0, 1, 0.0])).tolist() == [1, 1, -1, -1]
    segs = build_segments(pts, np.ones(5), np.array([1, 1, -1, -1]))
    assert [s.direction for s in segs] == [1, -1]
    assert segs[0].length == pytest.approx(2.0)
    # reversing: the car's heading is the path tangent + pi
    assert math.cos(segs[1].yaw[0] - segs[1].tangent_yaw[0]) == pytest.approx(-1.0)


@st.composite
def polylines(draw):
    """Random polylines with known cusps: pieces of gentle turns (< 60° per vertex), joined by
    reversals (turn of 180° +- 60°)."""
    n_pieces = draw(st.integers(1, 5))
    heading = draw(st.floats(-math.pi, math.pi))
    p = np.array([draw(st.floats(-50, 50)), draw(st.floats(-50, 50))])
    pts = [p.copy()]
    cusps = []
    for i in range(n_pieces):
        n_seg = draw(st.integers(1, 8))
        for j in range(n_seg):
            if j == 0 and i > 0:
                heading += math.pi + draw(st.floats(-math.pi / 3, math.pi / 3))
                cusps.append(len(pts) - 1)
            elif j > 0:
                heading += draw(st.floats(-math.pi / 3, math.pi / 3))
            length = draw(st.floats(0.05, 2.0))
            p = p + length * np.array([math.cos(heading), math.sin(heading)])
            pts.append(p.copy())
    return np.array(pts), cusps


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(polylines())
def test_detects_exactly_the_constructed_cusps(case):
    pts, cusps = case
    assert detect_cusps(pts).tolist() == cusps
    dirs = segment_directions(pts, first=1)
    flips = [i for i in range(1, len(dirs)) if dirs[i] != dirs[i - 1]]
    assert flips == cusps                      # direction changes exactly at the cusps


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(polylines(), st.floats(-math.pi, math.pi), st.floats(0.2, 5.0), st.floats(-20, 20))
def test_cusps_invariant_under_rigid_motion_and_scale(case, angle, scale, shift):
    pts, cusps = case
    c, s = math.cos(angle), math.sin(angle)
    moved = scale * pts @ np.array([[c, s], [-s, c]]) + shift
    assert detect_cusps(moved).tolist() == cusps


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(polylines())
def test_reversed_path_has_mirrored_cusps(case):
    pts, cusps = case
    m = len(pts) - 1
    assert detect_cusps(pts[::-1]).tolist() == sorted(m - c for c in cusps)


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(polylines(), st.data())
def test_duplicated_vertex_adds_no_cusp(case, data):
    pts, cusps = case
    j = data.draw(st.integers(0, len(pts) - 1))
    dup = np.insert(pts, j, pts[j], axis=0)
    assert detect_cusps(dup).tolist() == [c if c <= j else c + 1 for c in cusps]


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(polylines())
def test_segments_split_at_cusps_have_no_internal_cusps(case):
    pts, cusps = case
    segs = build_segments(pts, np.ones(len(pts)), segment_directions(pts, 1))
    assert len(segs) == len(cusps) + 1
    for seg in segs:
        assert detect_cusps(seg.xy).tolist() == []
        assert np.all(np.diff(seg.s) > 0)
    assert [s.direction for s in segs] == [(-1) ** i for i in range(len(segs))]


def test_a_tangent_span_steadies_the_headings_of_bunched_jittery_points():
    # A straight stop along x: points 3 cm apart with +-1.5 cm of jitter across (a model's, or a plan
    # made from a noisy estimate). Neighbouring chords make headings tens of degrees off; a 1 m span not.
    x = np.arange(0.0, 3.0, 0.03)
    y = 0.015 * np.where(np.arange(len(x)) % 2, 1.0, -1.0)
    pts = np.column_stack([x, y])
    speeds, dirs = np.full(len(x), 0.5), np.ones(len(x) - 1, int)
    near = build_segments(pts, speeds, dirs, 0.01)[0]
    spanned = build_segments(pts, speeds, dirs, 0.01, tangent_span_m=1.0)[0]
    assert np.degrees(np.abs(near.yaw)).max() > 20.0
    inner = (spanned.s >= 0.5) & (spanned.s <= spanned.s[-1] - 0.5)
    assert np.degrees(np.abs(spanned.yaw[inner])).max() < 0.5
    assert np.degrees(np.abs(spanned.yaw)).max() < 5.0                      # the ends: half a span
    assert np.allclose(spanned.xy, near.xy) and np.allclose(spanned.s, near.s)     # the path is the same


@settings(derandomize=True, database=None, max_examples=40, deadline=None)
@given(st.floats(3.0, 30.0), st.floats(0.02, 0.3), st.sampled_from([1, -1]))
def test_a_spanned_heading_on_a_circle_is_its_tangent_away_from_the_ends(radius, step, direction):
    phi = np.arange(0.0, 6.0 / radius, step / radius)
    pts = np.column_stack([radius * np.sin(phi), radius * (1.0 - np.cos(phi))])     # left turn from 0
    seg = build_segments(pts, np.full(len(pts), 0.5), np.full(len(pts) - 1, direction), 0.01,
                         tangent_span_m=1.0)[0]
    inner = (seg.s >= 0.5) & (seg.s <= seg.s[-1] - 0.5)
    want = phi + (0.0 if direction > 0 else math.pi)
    err = np.abs(np.angle(np.exp(1j * (seg.yaw[inner] - want[inner]))))
    assert np.degrees(err).max() < 0.05
