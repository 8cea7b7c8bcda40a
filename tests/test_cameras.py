"""Camera rig and projection maths: layout, calibration round trip, frames, project_points, pixel_rays."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from parkpilot.errors import ConfigError
from parkpilot.sim.cameras import (CameraRigConfig, camera_rotation, camera_to_ego, clip_polygon,
                                   default_rig, ego_to_camera, pixel_rays, project_points)
from parkpilot.types import CameraCalibration, VehicleParams


@pytest.fixture(scope="module")
def rig():
    return {c.name: c for c in default_rig()}


def test_default_rig_is_a_surround_rig(rig):
    assert list(rig) == ["front", "rear", "left", "right"]
    f, r, le, ri = rig["front"], rig["rear"], rig["left"], rig["right"]
    assert f.x == pytest.approx(3.7, abs=0.1) and 0.6 <= f.z <= 0.8 and f.yaw == 0.0
    assert 15 <= math.degrees(f.pitch) <= 25
    assert r.x == pytest.approx(-0.9, abs=0.1) and r.yaw == pytest.approx(math.pi)
    for cam, side in ((le, 1.0), (ri, -1.0)):
        assert (cam.x, cam.y, cam.z) == pytest.approx((2.0, side * 0.95, 1.0), abs=0.05)
        assert cam.yaw == pytest.approx(side * math.pi / 2)
        assert 30 <= math.degrees(cam.pitch) <= 40
    for cam in rig.values():
        assert (cam.width, cam.height) == (160, 120)
        assert 100 <= math.degrees(2 * math.atan(0.5 * cam.width / cam.fx)) <= 120
        assert cam.fx == cam.fy and cam.roll == 0.0


def test_rig_follows_resolution_and_vehicle():
    small = default_rig(config=CameraRigConfig(width=64, height=48))
    big = default_rig(320, 240)
    assert (small[0].width, small[0].height, big[0].width, big[0].height) == (64, 48, 320, 240)
    assert big[0].fx == pytest.approx(5 * small[0].fx)                 # same field of view
    assert big[0].cx == pytest.approx(159.5) and big[0].cy == pytest.approx(119.5)
    long_car = VehicleParams(length=5.2)
    assert default_rig(vehicle=long_car)[0].x == pytest.approx(default_rig()[0].x + 0.5)
    with pytest.raises(ConfigError):
        CameraRigConfig(hfov_deg=180.0)
    with pytest.raises(ConfigError):
        default_rig(0, 120)


def test_calibration_round_trips_through_json(rig):
    for cam in rig.values():
        back = CameraCalibration.from_dict(json.loads(json.dumps(cam.to_dict())))
        assert back == cam
        np.testing.assert_array_equal(camera_to_ego(back), camera_to_ego(cam))
        np.testing.assert_array_equal(back.K, cam.K)


def test_camera_frames(rig):
    def axis(name, col):
        return camera_rotation(rig[name])[:, col]      # columns: camera x (right), y (down), z (optical)

    p = rig["front"].pitch
    np.testing.assert_allclose(axis("front", 2), [math.cos(p), 0, -math.sin(p)], atol=1e-12)
    np.testing.assert_allclose(axis("front", 0), [0, -1, 0], atol=1e-12)    # image right = ego right
    p = rig["rear"].pitch
    np.testing.assert_allclose(axis("rear", 2), [-math.cos(p), 0, -math.sin(p)], atol=1e-12)
    np.testing.assert_allclose(axis("rear", 0), [0, 1, 0], atol=1e-12)
    p = rig["left"].pitch
    np.testing.assert_allclose(axis("left", 2), [0, math.cos(p), -math.sin(p)], atol=1e-12)
    np.testing.assert_allclose(axis("right", 2), [0, -math.cos(p), -math.sin(p)], atol=1e-12)
    for cam in rig.values():
        t = camera_to_ego(cam)
        np.testing.assert_allclose(t[:3, 3], [cam.x, cam.y, cam.z])
        np.testing.assert_allclose(ego_to_camera(cam) @ t, np.eye(4), atol=1e-12)
        r = t[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    # Roll turns the image about the optical axis and leaves the axis alone.
    rolled = CameraCalibration(**{**rig["front"].to_dict(), "roll": 0.3})
    np.testing.assert_allclose(camera_rotation(rolled)[:, 2], camera_rotation(rig["front"])[:, 2], atol=1e-12)


def test_project_points(rig):
    cam = rig["front"]
    r = camera_rotation(cam)
    origin = np.array([cam.x, cam.y, cam.z])
    on_axis = origin + 6.0 * r[:, 2]
    behind = origin - 6.0 * r[:, 2]
    off_image = origin + 6.0 * r[:, 2] + 50.0 * r[:, 0]
    uv, ok = project_points(cam, np.array([on_axis, behind, off_image]))
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy], atol=1e-9)
    assert ok.tolist() == [True, False, False]
    assert np.isnan(uv[1]).all()                       # never a mirrored pixel for a point behind
    assert uv[2, 0] > cam.width
    # 1 m to the camera's right at 6 m depth lands fx/6 pixels right of centre.
    uv, ok = project_points(cam, on_axis + r[:, 0])
    np.testing.assert_allclose(uv[0], [cam.cx + cam.fx / 6.0, cam.cy], atol=1e-9)


def test_a_point_is_seen_by_exactly_its_camera(rig):
    targets = {"front": (8.0, 0.0, 0.2), "rear": (-5.0, 0.0, 0.2), "left": (2.0, 5.0, 0.2),
               "right": (2.0, -5.0, 0.2)}
    for want, p in targets.items():
        seen = [name for name, cam in rig.items() if project_points(cam, np.array([p]))[1][0]]
        assert seen == [want]


def test_pixel_rays_match_projection(rig):
    for cam in rig.values():
        rays = pixel_rays(cam)
        assert rays.shape == (cam.height, cam.width, 3)
        np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
        pts = np.array([cam.x, cam.y, cam.z]) + 7.0 * rays.reshape(-1, 3)
        uv, ok = project_points(cam, pts)
        assert ok.all()
        v, u = np.mgrid[0:cam.height, 0:cam.width]
        np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-9)
        # The centre ray is the optical axis.
        np.testing.assert_allclose(rays[cam.height // 2, cam.width // 2],
                                   camera_rotation(cam)[:, 2], atol=0.02)


def test_clip_polygon_against_near_plane():
    near = [(0.0, 0.0, 1.0, -0.05)]
    # A ground-like quad that runs from 5 m behind to 5 m in front of the camera.
    quad = [[-1.0, 1.0, -5.0], [1.0, 1.0, -5.0], [1.0, 1.0, 5.0], [-1.0, 1.0, 5.0]]
    out = clip_polygon(quad, near)
    assert len(out) == 4
    z = sorted(p[2] for p in out)
    assert z[0] == pytest.approx(0.05) and z[-1] == pytest.approx(5.0)
    assert clip_polygon([[0, 0, -1.0], [1, 0, -1.0], [0, 1, -2.0]], near) == []
    tri = [[0, 0, 1.0], [1, 0, 1.0], [0, 1, 2.0]]
    assert clip_polygon(tri, near) == tri
    # A plane cutting one corner turns a triangle into a quad.
    assert len(clip_polygon([[0, 0, -1.0], [1, 0, 3.0], [0, 1, 3.0]], near)) == 4
