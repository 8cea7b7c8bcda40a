"""The pygame app, headless (SDL dummy driver), driven by posted key events in lockstep."""
import os

import pygame
import pytest

from parkpilot.app.keyscript import KeyScript, post_key
from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.app.window import AppConfig, DriveApp
from parkpilot.recording import EpisodeReader

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def make_app(tmp_path, **kw):
    opts = dict(seed=3, out=str(tmp_path / "rec"))
    opts.update(kw)
    s = DriveSession(DriveOptions(**opts))
    return DriveApp(s, AppConfig(headless=True, lockstep=True))


def saved(tmp_path):
    d = tmp_path / "rec"
    return sorted(d.glob("*.mcap")) if d.exists() else []


def test_posted_keys_drive_the_car_and_quit_saves(tmp_path):
    app = make_app(tmp_path)
    script = KeyScript(KeyScript.hold("w", 2, 30) + KeyScript.hold("a", 10, 20)
                       + [(60, "q", True), (60, "q", False), (61, "q", True), (61, "q", False)])
    r = app.run(max_frames=200, script=script)
    assert app.frames == 61                                    # frames 0-60 ran; Q, Q at 60/61 quits
    assert len(r["saved"]) == 1
    rd = EpisodeReader(r["saved"][0])
    assert rd.outcome["ended_by"] == "quit" and rd.outcome["distance_driven_m"] > 0.3
    keys = [m.value for m in rd.messages("/input/keys")]
    assert [(k.key, k.down) for k in keys] == [("w", True), ("a", True), ("a", False), ("w", False)]
    assert rd.topics()["/tick"] == 2 * 60                      # the quit prompt (frame 60) holds the car
    assert r["ticks"] == 2 * 60


def test_single_quit_press_asks_and_other_keys_cancel(tmp_path):
    app = make_app(tmp_path)
    app.frame()
    post_key("escape", True)
    app.frame()
    assert app.hud_state().prompt and "quit" in app.hud_state().prompt.lower()
    post_key("h", True)                                        # any other key cancels
    assert app.frame()
    assert app.hud_state().prompt is None and app.show_help
    assert not app.quit_requested
    app.session.close()


def test_discard_needs_two_presses(tmp_path):
    app = make_app(tmp_path)
    post_key("w", True)
    for _ in range(40):
        app.frame()
    post_key("w", False)
    post_key("r", True)
    app.frame()
    assert app.session.index == 0 and "Discard" in app.hud_state().prompt
    post_key("backspace", True)
    app.frame()
    assert app.session.index == 1 and app.session.ticks == 2  # a fresh episode, already running
    app.session.close()
    assert saved(tmp_path) == []


def test_gear_while_moving_is_refused_with_a_message(tmp_path):
    app = make_app(tmp_path)
    post_key("w", True)
    for _ in range(40):
        app.frame()
    assert app.session.last.ego.v > 0.3
    post_key("g", True)
    post_key("g", False)
    app.frame()
    texts = [t for _, t, _ in app._toasts]
    assert any("Stop the car" in t for t in texts)
    assert app.session.driver.gear.value == "D"
    app.session.close(save=False)


def test_save_twice_quickly_and_window_close(tmp_path):
    app = make_app(tmp_path)
    script = KeyScript(KeyScript.hold("w", 1, 40)
                       + [(50, "return", True), (50, "return", False), (51, "n", True), (51, "n", False)])
    for f in range(55):
        script(app, f)
        assert app.frame()
    assert len(saved(tmp_path)) == 1 and app.session.index == 1
    assert any("nothing to save" in t for _, t, _ in app._toasts)
    post_key("w", True)
    for _ in range(40):
        app.frame()
    pygame.event.post(pygame.event.Event(pygame.QUIT))
    r = app.run(max_frames=1000)                               # window close: save and quit at once
    assert len(r["saved"]) == 2 and len(saved(tmp_path)) == 2


def test_focus_loss_releases_held_keys(tmp_path):
    app = make_app(tmp_path)
    post_key("w", True)
    app.frame()
    assert "throttle" in app.session.driver.held
    pygame.event.post(pygame.event.Event(pygame.WINDOWFOCUSLOST))
    app.frame()
    assert app.session.driver.held == set()
    app.session.close(save=False)


def test_pause_view_zoom_and_help_keys(tmp_path):
    app = make_app(tmp_path)
    app.frame()
    for k in ("p", "v", "=", "h", "c"):
        post_key(k, True)
        post_key(k, False)
    app.frame()
    assert app.paused and not app.heading_up and app.zoom > 1.0 and app.show_help and not app.show_cams
    n = app.session.ticks
    app.frame()
    assert app.session.ticks == n                              # paused: no ticks
    post_key("p", True)
    app.frame()
    assert app.session.ticks == n + 2
    app.session.close(save=False)


def test_screenshot_and_hud(tmp_path):
    app = make_app(tmp_path)
    post_key("w", True)
    r = app.run(max_frames=30, screenshot=str(tmp_path / "shot.png"))
    img = pygame.image.load(str(tmp_path / "shot.png"))
    assert img.get_size() == (1280, 720)
    assert len(r["saved"]) == 1


def test_a_crash_keeps_the_work(tmp_path, monkeypatch):
    app = make_app(tmp_path)
    s = app.session
    real_tick = s.tick
    calls = {"n": 0}

    def tick():
        calls["n"] += 1
        if calls["n"] > 80:
            raise RuntimeError("simulated bug")
        return real_tick()
    monkeypatch.setattr(s, "tick", tick)
    post_key("w", True)
    with pytest.raises(RuntimeError):
        app.run(max_frames=100)
    files = saved(tmp_path)
    assert len(files) == 1 and EpisodeReader(files[0]).outcome["ended_by"] == "quit"


def test_quit_pressed_during_a_save(tmp_path):
    app = make_app(tmp_path)
    post_key("w", True)
    for _ in range(40):
        app.frame()
    post_key("w", False)
    for k in ("n", "q", "q"):                                  # all queued while the save runs
        post_key(k, True)
        post_key(k, False)
    assert not app.frame()                                     # saved, next episode, then quit
    app.session.close()
    files = saved(tmp_path)
    assert len(files) == 1 and EpisodeReader(files[0]).outcome["ended_by"] == "user"
    assert not list((tmp_path / "rec").glob("*.partial"))


def test_keys_after_a_collision(tmp_path):
    from parkpilot.episode import EpisodeConfig
    from parkpilot.safety.supervisor import SupervisorConfig
    # the supervisor's emergency brake (on in every mode by default) would stop the car short: off here
    app = make_app(tmp_path, episode_config=EpisodeConfig(occupancy=0.9),
                   supervisor=SupervisorConfig(emergency_in_manual=False))
    post_key("w", True)
    for _ in range(1500):
        app.frame()
        if app.session.state == "ended":
            break
    assert app.session.end_reason == "collision"
    assert app.hud_state().ended == "collision"
    for k in ("g", "w", "space"):
        post_key(k, True)
        post_key(k, False)
    app.frame()                                                # no exception, nothing moves
    assert app.session.state == "ended"
    post_key("n", True)
    app.frame()
    assert app.session.index == 1 and app.session.state == "driving"
    assert len(saved(tmp_path)) == 1
    app.session.close(save=False)
