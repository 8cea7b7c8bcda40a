"""Time-out and prompts (issue 12, item 3): the time-out starts at the first movement and scales with the
range, a countdown shows in its last 30 s; the confirmation prompts fit their box at every window size
and hold the car still; the help overlay lists every key; a key held through a pause is still held after
it; the HUD's texts never overlap."""
import os

import pygame
import pytest

from parkpilot.app.hud import BINDINGS_HELP, HudState
from parkpilot.app.keyscript import post_key
from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.app.window import (DISCARD_KEYS, ENGAGE_KEYS, HELP_KEYS, MINIMAP_KEYS, QUIT_KEYS, SAVE_KEYS,
                                  ZOOM_IN_KEYS, ZOOM_OUT_KEYS, AppConfig, DriveApp)
from parkpilot.drivers.keyboard import BINDINGS
from parkpilot.evaluation.outcome import JudgeConfig

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
SIZES = [(640, 480), (800, 600), (1024, 600), (1280, 720), (1600, 900), (1920, 1080)]


def session(tmp_path, **kw):
    opts = dict(seed=1, out=str(tmp_path / "rec"), record=False, render_cameras=False)
    opts.update(kw)
    return DriveSession(DriveOptions(**opts))


def app_for(s, size=(1280, 720)):
    return DriveApp(s, AppConfig(size=size, headless=True, lockstep=True))


# --- time-out ------------------------------------------------------------------------------------------
def test_timeout_starts_at_the_first_movement(tmp_path):
    s = session(tmp_path, judge=JudgeConfig(timeout_s=2.0), timeout_per_m=0.0)
    for _ in range(200):                                 # 4 s standing still: the clock has not started
        s.tick()
    assert s.state == "driving" and s.moved_at is None and s.time_left() == 2.0
    s.key("w", True)
    while s.moved_at is None:
        s.tick()
    t0 = s.moved_at
    assert 4.0 <= t0 < 5.0
    while s.state == "driving":
        s.tick()
        s.key("w", False) if s.t > t0 + 0.5 else None
    assert s.end_reason == "timeout"
    assert s.t == pytest.approx(t0 + 2.0, abs=0.03)
    s.close(save=False)


def test_timeout_scales_with_the_route(tmp_path):
    short = session(tmp_path)
    long = session(tmp_path, range="long")
    base = JudgeConfig().timeout_s
    assert short.timeout_budget_s == pytest.approx(base + short.episode.route_distance_m)
    assert long.timeout_budget_s == pytest.approx(base + long.episode.route_distance_m)
    assert long.timeout_budget_s > short.timeout_budget_s + 30.0
    # the judge's time-out counts from the first movement too (the outcome written with a recording)
    assert short.judge_config().timeout_s == float("inf")
    short.close(save=False)
    long.close(save=False)


def test_countdown_shows_in_the_last_30_s(tmp_path):
    app = app_for(session(tmp_path))
    st = app.hud_state()
    assert st.time_left_s == app.session.timeout_budget_s
    app.hud.begin_frame()
    app.hud.draw_aids(app.screen, HudState(time_left_s=45.0), app.view_rect)
    assert not [t for t, _, _ in app.hud.log if t.endswith(" left")]
    app.hud.begin_frame()
    app.hud.draw_aids(app.screen, HudState(time_left_s=27.25), app.view_rect)
    assert [t for t, _, _ in app.hud.log] == ["0:27.2 left"]
    app.session.moved_at, app.session.timeout_budget_s = 0.0, 10.0      # the app passes the session's
    assert app.hud_state().time_left_s == pytest.approx(10.0 - app.session.t)
    app.session.close(save=False)


# --- prompts -----------------------------------------------------------------------------------------
def test_a_prompt_holds_the_car_still_until_it_is_answered(tmp_path):
    app = app_for(session(tmp_path))
    s = app.session
    post_key("w", True)
    for _ in range(40):
        app.frame()
    assert s.vehicle.truth().v > 0.3
    post_key("escape", True)
    post_key("escape", False)
    app.frame()
    pose, ticks = s.pose(), s.ticks
    for _ in range(10):
        app.frame()
    assert app.hud_state().prompt and s.ticks == ticks and s.pose() == pose
    post_key("p", True)                                  # another key cancels; driving goes on
    post_key("p", False)
    app.frame()
    assert app.hud_state().prompt is None
    post_key("p", True)                                  # (that P paused: resume)
    app.frame()
    assert s.ticks > ticks and s.pose() != pose
    s.close(save=False)


@pytest.mark.parametrize("size", SIZES)
def test_prompts_fit_their_box_at_every_window_size(tmp_path, size):
    app = app_for(session(tmp_path), size)
    app.frame()
    for key in ("escape", "r"):
        app.session.ticks = max(app.session.ticks, 1)   # something to discard
        post_key(key, True)
        post_key(key, False)
        app.frame()
        assert app.hud_state().prompt
        box = app.hud.banner_rect
        assert app.view_rect.contains(box), (size, box)
        texts = [(t, r) for t, r, _ in app.hud.log if box.colliderect(r)]
        assert len(texts) >= 2
        for t, r in texts:
            assert box.contains(r), (size, t, r, box)
        post_key("p", True)                              # cancel (and pause), then resume
        post_key("p", False)
        app.frame()
        app.paused = False
    app.session.close(save=False)


# --- keys ----------------------------------------------------------------------------------------------
LABELS = {"up": "Up", "down": "Down", "left": "Left", "right": "Right", "space": "Space", "tab": "Tab",
          "return": "Enter", "enter": "Enter", "backspace": "Backspace", "escape": "Esc", "=": "+", "[+]": "+",
          "+": "+", "-": "-", "[-]": "-", "left shift": "Shift", "right shift": "Shift"}


def test_the_help_overlay_lists_every_key():
    keys = {k for ks in BINDINGS.values() for k in ks}
    keys |= set(SAVE_KEYS + ENGAGE_KEYS + DISCARD_KEYS + QUIT_KEYS + HELP_KEYS + ZOOM_IN_KEYS + ZOOM_OUT_KEYS
                + MINIMAP_KEYS) | {"p", "v", "c", "f12"}
    listed = set()
    for _section, rows in BINDINGS_HELP:
        for label, _what in rows:
            for part in label.replace("+ key", "").replace("/", " ").split():
                listed.add(part)
    missing = [k for k in keys if LABELS.get(k, k.upper()) not in listed]
    assert not missing, missing


@pytest.mark.parametrize("size", SIZES)
def test_the_help_overlay_fits_the_window(tmp_path, size):
    app = app_for(session(tmp_path), size)
    app.show_help = True
    app.frame()
    box = app.hud.help_rect
    assert pygame.Rect((0, 0), size).contains(box)
    texts = [r for _, r, layer in app.hud.log if layer == "help"]
    assert len(texts) > 2 * sum(len(rows) for _, rows in BINDINGS_HELP)
    for i, r in enumerate(texts):
        assert box.contains(r)
        assert not any(r.colliderect(o) for o in texts[i + 1:])
    app.session.close(save=False)


def test_a_key_held_through_a_pause_is_still_held_after_it(tmp_path):
    app = app_for(session(tmp_path))
    s = app.session
    post_key("w", True)
    app.frame()
    post_key("p", True)
    post_key("p", False)
    for _ in range(5):
        app.frame()
    assert app.paused and "throttle" in s.driver.held
    post_key("p", True)
    post_key("p", False)
    for _ in range(25):
        app.frame()
    assert not app.paused and "throttle" in s.driver.held and s.last.final.throttle > 0.1
    post_key("w", False)                                 # a release during a pause is seen too
    post_key("p", True)
    app.frame()
    post_key("p", True)
    app.frame()
    assert s.driver.held == set()
    s.close(save=False)


# --- HUD layout ----------------------------------------------------------------------------------------
def busy_state(app) -> HudState:
    st = app.hud_state()
    st.recording, st.episode, st.saved, st.seed, st.elapsed_s = True, 123, 45, 2147483000, 3599.9
    st.loop_hz, st.fps = 49.9, 60.0
    st.autonomy, st.mode, st.mode_note = "policy", "overriding", "takeover: steer, brake, throttle"
    st.description = "a parking lot with cars on both sides; the target slot is free, on the right " * 2
    st.time_left_s, st.route_m = 12.3, 187.0
    st.outcome, st.accepted, st.distance_m, st.heading_err_deg = "success", False, 0.45, 3.2
    st.park_distances = {"front": 0.4, "rear": 1.2, "side": 2.5}
    st.fine, st.speed_limit_kmh = True, 8.0
    return st


@pytest.mark.parametrize("size", [(1024, 600), (1280, 720), (1600, 900), (1920, 1080)])
@pytest.mark.parametrize("prompt", [None, "Save and quit?\nEsc / Q again quits"])
def test_the_hud_texts_never_overlap(tmp_path, size, prompt):
    app = app_for(session(tmp_path, range="long"), size)
    for _ in range(3):
        app.frame()
    for level in ("info", "warn", "error", "ok"):
        app.toast(level, f"a {level} message that is rather long so that it takes most of the view's width")
    st = busy_state(app)
    st.prompt = prompt
    app.hud_state = lambda: st
    app.render()
    texts = [(t, r) for t, r, layer in app.hud.log if layer == "hud" and r.w > 0]
    assert len(texts) > 25
    screen = pygame.Rect((0, 0), size)
    for i, (t, r) in enumerate(texts):
        assert screen.contains(r), (t, r)
        for u, o in texts[i + 1:]:
            assert not r.colliderect(o), (size, t, r, u, o)
    if app.minimap_rect is not None:
        assert not any(app.minimap_rect.colliderect(r) for _, r in texts)
    app.session.close(save=False)
