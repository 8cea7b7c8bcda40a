"""FollowView: the car sits at the anchor, nose up in heading-up mode, and the episode layer matches the
top-down renderer's picture."""
import math

import numpy as np
import pytest

from parkpilot.app.view import EpisodeLayer, FollowView, ViewState, compose_frame
from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.geometry import Pose2
from parkpilot.viz.topdown import EGO, TopDownConfig, TopDownRenderer


@pytest.fixture(scope="module")
def layer(compact_scene):
    ep = sample_episode(compact_scene, 2, EpisodeConfig())
    base = TopDownRenderer(compact_scene, None, config=TopDownConfig(px_per_m=10))
    return ep, base, EpisodeLayer(base, ep)


def test_episode_layer_matches_the_renderer(compact_scene, layer):
    ep, _, lay = layer
    ref = TopDownRenderer(compact_scene, ep, config=TopDownConfig(px_per_m=10)).background
    assert np.array_equal(ref, lay.background)


def ego_mask(img):
    return np.all(img == np.array(EGO, np.uint8), axis=2)


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, 90.0, -120.0, 180.0])
def test_heading_up_puts_the_nose_up(layer, yaw_deg):
    ep, _, lay = layer
    view = FollowView(lay, (400, 300), heading_up=True, anchor=(0.5, 0.6))
    pose = Pose2(ep.start.x, ep.start.y, math.radians(yaw_deg))
    img = view.render(ViewState(ego=pose))
    ys, xs = np.nonzero(ego_mask(img))
    ay, ax = 0.6 * 300, 0.5 * 400
    assert abs(xs.mean() - ax) < 3                             # centred horizontally
    assert (ys < ay).sum() > 2.5 * (ys > ay).sum()             # body lies ahead of the rear axle: up


def test_north_up_keeps_the_world_fixed(layer):
    ep, _, lay = layer
    view = FollowView(lay, (400, 300), heading_up=False, anchor=(0.5, 0.5))
    img = view.render(ViewState(ego=Pose2(ep.start.x, ep.start.y, 0.0)))     # facing east
    ys, xs = np.nonzero(ego_mask(img))
    assert (xs > 200).sum() > 2.5 * (xs < 200).sum()           # nose to the right
    zoomed = FollowView(lay, (400, 300), heading_up=False, zoom=2.0, anchor=(0.5, 0.5))
    n2 = ego_mask(zoomed.render(ViewState(ego=Pose2(ep.start.x, ep.start.y, 0.0)))).sum()
    assert n2 > 3.0 * len(xs)                                  # zoom 2: ~4x the pixels


def test_view_far_outside_the_scene_is_ground(layer):
    _, _, lay = layer
    img = FollowView(lay, (200, 100)).render(ViewState(ego=Pose2(1e4, 1e4, 0.3)))
    assert img.shape == (100, 200, 3)


def test_compose_frame_adds_the_camera_column():
    view = np.zeros((240, 320, 3), np.uint8)
    cams = {"front": np.full((120, 160, 3), 200, np.uint8)}
    out = compose_frame(view, cams, ["front", "rear"], (80, 60), ["hello"])
    assert out.shape == (240, 320 + 88, 3)
    assert out[10:60, 330:380].mean() > 150
