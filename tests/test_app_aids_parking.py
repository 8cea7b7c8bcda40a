"""Issue 12, done-when 1: a scripted driver parks by the aids alone, reverse-in, within the acceptance
bound (0.3 m, 1 deg) on 5 seeds, through posted key events in the headless app.

The bot (parkpilot/app/aids_bot.py) is handed a window facade that has only what a person at the screen
has: the window's pixels, the view's scale and anchor, the HUD's numbers, and whether the episode runs.
Anything else it touched (the episode, the simulator's truth) would raise here. The harness, not the bot,
picks the seeds: starts where the textbook manoeuvre applies (the target ahead in the same aisle)."""
import math
import os

import numpy as np
import pytest
from shapely.geometry import Polygon
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from parkpilot.app.aids_bot import COARSE_STEP_DEG, FINE_STEP_DEG, AidsBotConfig, AidsParkingBot, see_target
from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.app.view import EpisodeLayer, FollowView, ViewState
from parkpilot.app.window import AppConfig, DriveApp
from parkpilot.drivers.keyboard import KeyboardConfig, KeyboardDriver
from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.geometry import Pose2, footprint, wrap_angle
from parkpilot.recording import EpisodeReader
from parkpilot.scene import DEFAULT_SCENE, load_scene
from parkpilot.types import Command, EgoState, SensorBundle, VehicleParams
from parkpilot.viz.topdown import TopDownConfig, TopDownRenderer

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
P = VehicleParams()
CFG = EpisodeConfig(distance_class="short")          # the default lot with 60 % of the slots taken


def applicable(ep) -> bool:
    """The target slot is ahead in the car's aisle, across it, and at least a car length off."""
    st_, sl = ep.start, ep.target
    c, s = math.cos(st_.yaw), math.sin(st_.yaw)
    dx, dy = sl.x - st_.x, sl.y - st_.y
    ahead, side = c * dx + s * dy, -s * dx + c * dy
    return abs(math.cos(sl.yaw - st_.yaw)) < 0.2 and 6.0 <= ahead <= 18.0 and 2.0 <= abs(side) <= 6.0


class ScreenOnly:
    """What the bot may look at: the window, the view's geometry, the HUD, and the episode's state."""

    class _Session:
        def __init__(self, session):
            self._s = session

        @property
        def state(self):
            return self._s.state

    class _View:
        def __init__(self, view):
            self.px_per_m, self.anchor, self.heading_up = view.px_per_m, view.anchor, view.heading_up

    def __init__(self, app):
        self.screen, self.view_rect, self.minimap_rect = app.screen, app.view_rect, app.minimap_rect
        self.view = self._View(app.view)
        self.session = self._Session(app.session)
        self.hud_state = app.hud_state


def park_by_aids(seed, out):
    session = DriveSession(DriveOptions(seed=seed, out=str(out), episode_config=CFG, render_cameras=False))
    bot = AidsParkingBot(session.params, AidsBotConfig(quit_after_save=True))
    app = DriveApp(session, AppConfig(headless=True, lockstep=True))
    episode = session.episode                        # saving starts the next one
    result = app.run(max_frames=2500, script=lambda a, frame: bot(ScreenOnly(a), frame))
    return result, bot, episode


SEEDS = [s for s in range(200) if applicable(sample_episode(load_scene(DEFAULT_SCENE), s, CFG, P))][:5]


@pytest.mark.parametrize("seed", SEEDS)
def test_the_aids_alone_park_the_car_reverse_in(seed, tmp_path):
    result, bot, ep = park_by_aids(seed, tmp_path)
    assert bot.saved, bot.log
    assert len(result["saved"]) == 1
    rd = EpisodeReader(result["saved"][0])
    oc = rd.outcome
    assert oc["outcome"] == "success" and oc["accepted"], (oc, bot.log)
    assert oc["position_error_m"] <= 0.3 and oc["heading_error_deg"] <= 1.0
    assert oc["slot_id"] == ep.target.id
    # reverse-in: the car faces out of the slot (a slot's heading is a nose-in car's)
    last = list(rd.messages("/ground_truth/vehicle"))[-1].value
    assert abs(wrap_angle(last.yaw - ep.target.yaw - math.pi)) < math.radians(1.0)
    assert any("-> reverse" in line for line in bot.log) and bot.corrections <= AidsBotConfig().corrections


def test_five_seeds_qualify():
    assert len(SEEDS) == 5


# --- the bot's eyes and hands ---------------------------------------------------------------------------
SCENE = load_scene(DEFAULT_SCENE)
BASE = TopDownRenderer(SCENE, None, P, TopDownConfig(px_per_m=16.0))
FREE = sample_episode(SCENE, 3, EpisodeConfig(occupancy=0.0))
BUSY = sample_episode(SCENE, 3, EpisodeConfig(occupancy=0.6))
LAYERS = {"free": EpisodeLayer(BASE, FREE), "busy": EpisodeLayer(BASE, BUSY), "none": EpisodeLayer(BASE, None)}


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(dx=st.floats(-8.0, 8.0), dy=st.floats(-6.0, 6.0), dyaw=st.floats(-60.0, 60.0),
       zoom=st.sampled_from([1.0, 1.25, 1.5625, 1.953125]))
def test_the_outline_on_the_screen_gives_the_slot_relative_to_the_car(dx, dy, dyaw, zoom):
    """Rendered exactly as the app draws it, the target outline read back from the pixels puts the slot
    within 4 cm and 0.6 deg of where it is (relative to the car), at any zoom: the first sighting, with
    the car clear of the slot (nearly axis-aligned lines at zoom 1 are what cost the half degree)."""
    slot = FREE.target
    ego = Pose2(slot.x + dx, slot.y + dy, slot.yaw + math.pi / 2 + math.radians(dyaw))
    body = Polygon(footprint(ego, P.length, P.width, P.rear_overhang))
    assume(body.distance(Polygon(slot.corners())) > 0.3)
    view = FollowView(LAYERS["free"], (800, 720), zoom=zoom)
    bgr = view.render(ViewState(ego=ego, target=slot))
    s = see_target(bgr[..., ::-1], view.px_per_m, view.anchor)
    rel = ego.inverse().compose(Pose2(slot.x, slot.y, slot.yaw))
    corners = np.array([ego.inverse().transform_points(slot.corners())]).reshape(-1, 2)
    u = view.anchor[0] * 800 - corners[:, 1] * view.px_per_m
    v = view.anchor[1] * 720 - corners[:, 0] * view.px_per_m
    if not ((u > 6).all() and (u < 794).all() and (v > 6).all() and (v < 714).all()):
        assert s is None                               # cut by the view's edge: no size to trust
        return
    assert s is not None
    assert np.hypot(*(s.centre - [rel.x, rel.y])) < 0.04
    err = abs(wrap_angle(math.atan2(s.axis[1], s.axis[0]) - rel.yaw))
    assert min(err, math.pi - err) < math.radians(0.6)
    assert s.length == pytest.approx(slot.length, abs=0.1) and s.width == pytest.approx(slot.width, abs=0.1)


@settings(max_examples=20, deadline=None, derandomize=True, database=None)
@given(lat=st.floats(-0.3, 0.3), lon=st.floats(-1.0, 1.0), dyaw=st.floats(-5.0, 5.0),
       jx=st.floats(-0.1, 0.1), jy=st.floats(-0.1, 0.1), jyaw=st.floats(-2.0, 2.0))
def test_the_slot_is_tracked_with_the_car_in_it(lat, lon, dyaw, jx, jy, jyaw):
    """With the car in the slot (hiding much of its outline, the reversing guide lines over the rest) and
    the last frame's fit a little off, the fit of the known rectangle finds the slot within 3 cm and
    0.4 deg (the acceptance bound is 1 deg), at the zoom the bot reverses with (at zoom 1 the pixels'
    6 cm limit it to about half a degree)."""
    from parkpilot.app.aids import predict_guides
    from parkpilot.app.aids_bot import SlotSighting, _outline_points, fit_outline
    slot = BUSY.target
    out = slot.yaw + math.pi                          # reverse-in: the car faces out of the slot
    c = Pose2(slot.x, slot.y, out).compose(Pose2(lon, lat, math.radians(dyaw)))       # the car's centre
    ego = c.compose(Pose2(-P.center_offset, 0.0, 0.0))
    view = FollowView(LAYERS["busy"], (800, 720), zoom=1.25 ** AidsBotConfig().zoom_presses)
    bgr = view.render(ViewState(ego=ego, target=slot, reverse=True, guides=predict_guides(P, 0.05, -1)))
    pts, blue, _ = _outline_points(bgr[..., ::-1], view.px_per_m, view.anchor)
    rel = ego.inverse().compose(Pose2(slot.x, slot.y, slot.yaw))
    prior = SlotSighting(np.array([rel.x + jx, rel.y + jy]), np.array([math.cos(rel.yaw + math.radians(jyaw)),
                         math.sin(rel.yaw + math.radians(jyaw))]), slot.length, slot.width, "idle", 0)
    s = fit_outline(pts, blue, prior)
    assert s is not None
    assert np.hypot(*(s.centre - [rel.x, rel.y])) < 0.03
    err = abs(wrap_angle(math.atan2(s.axis[1], s.axis[0]) - rel.yaw))
    assert err < math.radians(0.4)


def test_no_outline_is_seen_where_none_is_drawn():
    view = FollowView(LAYERS["none"], (800, 720))
    bgr = view.render(ViewState(ego=BUSY.start, target=None))
    assert see_target(bgr[..., ::-1], view.px_per_m, view.anchor) is None


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(wants=st.lists(st.floats(-600.0, 600.0), min_size=1, max_size=6))
def test_the_keys_put_the_wheel_where_the_bot_thinks_it_is(wants):
    """The bot's key presses (latch steps, fine with Shift) move a real KeyboardDriver's wheel to the bot's
    own count, and that lies within half a fine step of what it wanted (or at the lock)."""
    bot = AidsParkingBot(P)
    drv = KeyboardDriver(P, KeyboardConfig(steer_mode="latch"))
    ego = EgoState(t=0.0, x=0.0, y=0.0, yaw=0.0, v=0.0)
    lock = math.degrees(P.max_steering_wheel_angle)
    for i, want in enumerate(wants):
        for key, down in bot._steer_keys(want):
            (drv.key_down if down else drv.key_up)(key)
        for k in range(150):                         # let the wheel get there (450 deg/s)
            cmd = drv.act(ego, SensorBundle(t=i + k * 0.02))
        assert isinstance(cmd, Command)
        assert math.degrees(cmd.steering_wheel_angle) == pytest.approx(bot.sw, abs=1e-6)
        assert abs(bot.sw - max(-lock, min(lock, want))) <= max(bot.config.deadband_deg, FINE_STEP_DEG / 2) + 1e-9
    assert COARSE_STEP_DEG == KeyboardConfig().latch_step_deg
    assert FINE_STEP_DEG == pytest.approx(KeyboardConfig().latch_step_deg * KeyboardConfig().fine_frac)


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(x=st.floats(-6.0, 6.0), y=st.floats(-3.0, 3.0))
def test_the_wheel_it_chooses_puts_the_guide_lines_through_the_point(x, y):
    """steer_onto's angle, drawn as the view draws the guide lines, runs through the point (unless the
    point needs more than full lock)."""
    from parkpilot.app.aids import predict_guides
    assume(math.hypot(x, y) > 1.0 and abs(x) > 0.5)
    bot = AidsParkingBot(P)
    sw = bot.steer_onto(np.array([x, y]))
    lock = math.degrees(P.max_steering_wheel_angle)
    g = predict_guides(P, math.radians(sw / P.steering_ratio), 1 if x > 0 else -1, length=8.0, step=0.02)
    miss = float(np.min(np.hypot(g.axle[:, 0] - x, g.axle[:, 1] - y)))
    if abs(sw) < lock - 1e-9:
        assert miss < 0.03
    else:                                          # beyond the lock: the lock's arc is the closest
        tighter = predict_guides(P, math.radians(sw / P.steering_ratio) * 0.9, 1 if x > 0 else -1, length=8.0,
                                 step=0.02)
        assert miss <= float(np.min(np.hypot(tighter.axle[:, 0] - x, tighter.axle[:, 1] - y))) + 1e-9
