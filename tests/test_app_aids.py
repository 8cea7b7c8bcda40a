"""Driving aids (issue 12, item 1): the predicted path from the bicycle model for the wheel angle and
gear (wheel tracks, body edges, swept footprint, distance bars), the ultrasonic distance bands, the rear
camera view with the same guide lines projected while in R, and the route and minimap on long starts."""
import math
import os

import numpy as np
import pytest
from shapely.geometry import Polygon

from parkpilot.app.aids import (BAND_AMBER, BAND_GREEN, BAND_RED, BAND_YELLOW, band_colour, distance_bands,
                                predict_guides, project_guides, route_remaining, route_to_target)
from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.geometry import Pose2, footprint
from parkpilot.safety.supervisor import arc_poses
from parkpilot.types import UltrasonicMount, VehicleParams

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
P = VehicleParams()


def test_straight_guides_run_ahead_in_d_and_behind_in_r():
    d = predict_guides(P, 0.0, +1, length=4.0)
    for tr in (*d.rear_tracks, *d.front_tracks):
        assert np.allclose(np.diff(tr[:, 1]), 0.0) and tr[-1, 0] - tr[0, 0] == pytest.approx(4.0)
    assert d.rear_tracks[0][0, 1] == pytest.approx(-d.rear_tracks[1][0, 1])            # left, right
    assert d.rear_tracks[0][0, 1] > 0.5
    assert d.front_tracks[0][0, 0] == pytest.approx(P.wheelbase)
    assert d.edges[0][0, 0] == pytest.approx(P.length - P.rear_overhang)               # front bumper leads
    r = predict_guides(P, 0.0, -1, length=4.0)
    assert r.rear_tracks[0][-1, 0] == pytest.approx(-4.0)
    assert r.edges[0][0, 0] == pytest.approx(-P.rear_overhang)                         # rear bumper leads
    assert [m for m, _ in r.marks] == [1.0, 2.0, 3.0]
    assert r.marks[0][1][0, 0] == pytest.approx(-P.rear_overhang - 1.0, abs=0.06)


def test_turning_guides_follow_the_bicycle_model():
    wa = math.radians(20.0)
    g = predict_guides(P, wa, +1, length=4.0, step=0.1)
    axle, _ = arc_poses(wa, +1, 4.0, 0.1, P.wheelbase)
    assert np.allclose(g.axle, axle)                                     # the supervisor's model, reused
    r = P.wheelbase / math.tan(wa)                                       # turn centre at (0, r)
    left, right = g.rear_tracks
    assert np.allclose(np.hypot(left[:, 0], left[:, 1] - r), r - (0.5 * P.width - 0.15))
    assert np.allclose(np.hypot(right[:, 0], right[:, 1] - r), r + (0.5 * P.width - 0.15))
    fl = g.front_tracks[1]                                               # outer front wheel: widest arc
    assert np.hypot(fl[0, 0], fl[0, 1] - r) > np.hypot(right[0, 0], right[0, 1] - r)
    assert left[-1, 1] > 0.5 and g.axle[-1, 2] > 0.3                     # it turns left
    r_guides = predict_guides(P, wa, -1, length=4.0)
    assert r_guides.axle[-1, 0] < 0 and r_guides.axle[-1, 2] < 0         # reversing, nose swings right


def test_swept_footprint_covers_the_body_along_the_path():
    g = predict_guides(P, math.radians(30.0), -1, length=4.0)
    swept = Polygon(g.swept)
    start = Polygon(footprint(Pose2(0, 0, 0), P.length, P.width, P.rear_overhang))
    end = Polygon(footprint(Pose2(*g.axle[-1]), P.length, P.width, P.rear_overhang))
    assert swept.buffer(1e-6).contains(start) and swept.buffer(1e-6).contains(end)
    assert swept.area > start.area * 1.5
    w = g.to_world(Pose2(10.0, 5.0, math.pi / 2))                       # world frame for the view
    assert Polygon(w.swept).area == pytest.approx(swept.area)
    assert w.rear_tracks[0][0] == pytest.approx([10.0 - (0.5 * P.width - 0.15), 5.0])


def test_distance_bands_are_coloured_by_range():
    assert [band_colour(d) for d in (0.3, 0.7, 1.2, 2.0)] == [BAND_RED, BAND_AMBER, BAND_YELLOW, BAND_GREEN]
    mounts = [UltrasonicMount("rear_left_inner", -1.0, 0.3, math.pi), UltrasonicMount("front", 3.7, 0.0, 0.0),
              UltrasonicMount("far", 3.7, 0.5, 0.0)]
    bands = distance_bands(mounts, [0.4, math.inf, 4.0], max_range=2.5)
    assert len(bands) == 1                                               # no echo / out of range: no band
    r, arc, colour = bands[0]
    assert r == 0.4 and colour == BAND_RED
    assert np.allclose(np.hypot(arc[:, 0] + 1.0, arc[:, 1] - 0.3), 0.4)   # at the echo's range
    assert (arc[:, 0] < -1.0).all()                                      # behind the rear sensor


def test_session_guides_use_the_measured_wheel_and_the_gear(tmp_path):
    s = DriveSession(DriveOptions(seed=1, out=str(tmp_path), record=False, render_cameras=False))
    for _ in range(5):
        s.tick()
    assert s.guides().direction == 1 and s.guides().wheel_angle == pytest.approx(0.0, abs=1e-3)
    for _ in range(3):
        s.key("a", True)
        s.key("a", False)
    for _ in range(50):
        s.tick()
    g = s.guides()
    assert g.wheel_angle == pytest.approx(s.last.ego.steering_wheel_angle / P.steering_ratio)
    assert math.degrees(g.wheel_angle) == pytest.approx(90.0 / P.steering_ratio, abs=0.5)
    s.key("g", True)
    s.key("g", False)
    s.tick()
    assert s.guides().direction == -1
    bands = s.bands()
    assert all(r <= 2.5 for r, _, _ in bands)
    s.close(save=False)


def test_rear_camera_guides_project_onto_the_ground_behind():
    from parkpilot.sim.camera_rig import default_rig
    cal = next(c for c in default_rig() if c.name == "rear")
    lines = project_guides(cal, predict_guides(P, 0.0, -1, length=4.0))
    edges = [pts for pts, kind in lines if kind == "edge"]
    assert len(edges) == 2
    a, b = edges
    assert np.allclose(a[:, 0] + b[:, 0], 2 * cal.cx, atol=1.0)          # straight back: symmetric
    assert (np.diff(a[:, 1]) < 0).all()                                  # farther is higher in the image
    bars = {kind: pts for pts, kind in lines if kind.startswith("mark:")}
    v = [bars[f"mark:{d}"][:, 1].mean() for d in (1, 2, 3)]
    assert v[0] > v[1] > v[2]                                            # 1 m bar nearest the bottom
    turned = project_guides(cal, predict_guides(P, math.radians(25.0), -1, length=4.0))
    tip = [pts for pts, kind in turned if kind == "edge"][0][-1]
    # wheel left in R: the tail swings to the car's left, which a camera looking back sees on its right
    assert tip[0] > [pts for pts, kind in lines if kind == "edge"][0][-1][0] + 10


def _app(tmp_path, **kw):
    from parkpilot.app.window import AppConfig, DriveApp
    opts = dict(seed=3, out=str(tmp_path / "rec"), record=False)
    opts.update(kw)
    return DriveApp(DriveSession(DriveOptions(**opts)), AppConfig(headless=True, lockstep=True))


def _near(surface, rect, rgb, tol=40) -> int:
    import pygame
    a = pygame.surfarray.pixels3d(surface)[rect.x:rect.right, rect.y:rect.bottom].astype(int)
    return int((np.abs(a - np.array(rgb)).sum(axis=2) < tol).sum())


def test_reverse_shows_the_large_rear_view_with_guide_lines(tmp_path):
    from parkpilot.app.aids import EDGE
    from parkpilot.app.keyscript import post_key
    app = _app(tmp_path)
    for _ in range(12):                                                  # camera frames arrive
        app.frame()
    assert not app.reversing_view()
    cam = app.panel_rect.copy()
    cam.h = 2 * app._thumb_size()[1]
    yellow = EDGE[::-1]                                                  # BGR -> RGB
    in_d = _near(app.screen, cam, yellow)
    post_key("g", True)
    post_key("g", False)
    for _ in range(6):
        app.frame()
    assert app.session.driver.gear.value == "R" and app.reversing_view()
    assert app.rear_view_image((320, 240)).shape == (240, 320, 3)
    in_r = _near(app.screen, cam, yellow)
    assert in_r > 20 * max(in_d, 50)
    assert any(t == "REAR VIEW (R)" for t, _, _ in app.hud.log)
    app.session.close(save=False)


def test_guides_and_bands_are_drawn_on_the_top_down_view(tmp_path):
    app = _app(tmp_path)
    for _ in range(12):
        app.frame()
    st = app.view_state()
    assert st.guides is not None and st.guides.direction == 1
    with_aids = app.view.render(st)
    app.show_aids = False
    plain = app.view.render(app.view_state())
    assert (np.abs(with_aids.astype(int) - plain).sum(axis=2) > 60).sum() > 500
    app.session.close(save=False)


def test_long_range_start_shows_the_route_and_a_minimap(tmp_path):
    from parkpilot.app.keyscript import post_key
    app = _app(tmp_path, range="long")
    s = app.session
    app.frame()
    route, length = s.route()
    assert np.allclose(route[0], (s.pose().x, s.pose().y))
    assert np.allclose(route[-1], (s.episode.target.x, s.episode.target.y))
    assert length == pytest.approx(s.episode.route_distance_m, rel=0.1, abs=5.0)
    assert app.minimap_visible() and app.minimap_rect is not None
    assert app.hud_state().route_m == pytest.approx(length)
    assert any(t.startswith("route ") and t.endswith(s.episode.target.row + str(s.episode.target.index))
               for t, _, _ in app.hud.log)
    ahead, rest = route_remaining(route, route[1])                       # further along: less to go
    assert rest < length and np.allclose(ahead[0], route[1])
    post_key("m", True)
    post_key("m", False)
    app.frame()
    assert not app.minimap_visible() and app.minimap_rect is None
    app.session.close(save=False)
    short = _app(tmp_path)                                               # a short start: neither
    short.frame()
    assert not short.minimap_visible() and short.hud_state().route_m is None
    short.session.close(save=False)


def test_route_to_target_off_the_graph_is_none(tmp_path):
    s = DriveSession(DriveOptions(seed=1, out=str(tmp_path), record=False, render_cameras=False))
    assert route_to_target(s.scene, (1e4, 1e4), s.episode.target) is None
    s.close(save=False)
