"""Controls a person can be precise with (issue 12, item 2): latch steering (a press steps the wheel, it
stays where it was left; E centres; L switches to self-centring), fine steps and a creep with Shift,
a lower throttle cap and a speed limiter; the drive app uses them by default, and a drive recorded with
them replays exactly through the keyboard driver."""
import math

import pytest

from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.drivers.keyboard import KeyboardConfig, KeyboardDriver
from parkpilot.episode import EpisodeConfig

from tests.test_keyboard_driver import DT, Clock

LATCH = KeyboardConfig(steer_mode="latch")


def tap(d, key, *mods):
    for m in mods:
        d.key_down(m)
    d.key_down(key)
    d.key_up(key)
    for m in mods:
        d.key_up(m)


def deg(rad):
    return math.degrees(rad)


def test_latch_a_tap_steps_the_wheel_and_it_stays_after_release():
    d = KeyboardDriver(config=LATCH)
    c = Clock(d)
    tap(d, "a")
    c.step(n=50)                                   # a second later: still where the tap left it
    assert deg(d.steering) == pytest.approx(LATCH.latch_step_deg)
    tap(d, "a")
    tap(d, "left")
    c.step(n=50)
    assert deg(d.steering) == pytest.approx(3 * LATCH.latch_step_deg)
    tap(d, "d")
    c.step(n=50)
    assert deg(d.steering) == pytest.approx(2 * LATCH.latch_step_deg)
    tap(d, "e")                                    # E centres
    cmd = c.step(n=50)
    assert d.steering == 0.0 and cmd.steering_wheel_angle == 0.0


def test_shift_gives_fine_steps():
    d = KeyboardDriver(config=LATCH)
    c = Clock(d)
    tap(d, "a", "left shift")
    c.step(n=20)
    assert deg(d.steering) == pytest.approx(LATCH.latch_step_deg * LATCH.fine_frac)    # 6 deg of wheel
    tap(d, "d", "right shift")
    tap(d, "d", "right shift")
    c.step(n=20)
    assert deg(d.steering) == pytest.approx(-LATCH.latch_step_deg * LATCH.fine_frac)


def test_latch_key_held_keeps_turning_then_holds():
    d = KeyboardDriver(config=LATCH)
    c = Clock(d)
    d.key_down("a")
    c.step(n=int(LATCH.latch_repeat_s / DT))       # only the step so far
    assert deg(d.steering) == pytest.approx(LATCH.latch_step_deg, abs=1e-6)
    c.step(n=25)                                   # held on: it turns at the rate
    turned = deg(d.steering)
    assert turned > LATCH.latch_step_deg + 100.0
    d.key_up("a")
    c.step(n=50)
    assert deg(d.steering) == pytest.approx(turned, abs=LATCH.steer_rate_deg_s * DT)   # and stays
    d.key_down("a")                                # never past the lock
    c.step(n=300)
    assert d.steering == pytest.approx(d.steer_max)


def test_l_switches_between_latch_and_self_centring():
    d = KeyboardDriver(config=LATCH)
    c = Clock(d)
    tap(d, "l")
    c.step()
    assert d.steer_mode == "centre" and any("self-centring" in m for m in d.pop_messages())
    d.key_down("a")
    c.step(n=20)
    assert d.steering > 0.0
    d.key_up("a")
    c.step(n=100)
    assert d.steering == 0.0                       # self-centred
    tap(d, "l")
    c.step()
    assert d.steer_mode == "latch"


def test_default_config_keeps_the_old_self_centring_behaviour():
    d = KeyboardDriver()                           # recordings made before the latch replay unchanged
    assert d.steer_mode == "centre" and d.config.speed_limit_kmh is None
    c = Clock(d)
    d.key_down("a")
    c.step(n=10)
    d.key_up("a")
    c.step(n=100)
    assert d.steering == 0.0


def test_speed_limiter_and_shift_creep_cap_the_throttle():
    cfg = KeyboardConfig(throttle_max=0.35, speed_limit_kmh=8.0, fine_speed_limit_kmh=3.0)
    d = KeyboardDriver(config=cfg)
    assert d.throttle_cap(0.0) == pytest.approx(0.35)
    assert d.throttle_cap(0.0, fine=True) == pytest.approx(0.35 * cfg.fine_throttle_frac)
    assert d.throttle_cap(7.0 / 3.6) == pytest.approx(0.35 * 0.5)       # halfway into the 2 km/h band
    assert d.throttle_cap(8.0 / 3.6) == 0.0 and d.throttle_cap(-9.0 / 3.6) == 0.0    # R too
    assert d.throttle_cap(3.0 / 3.6, fine=True) == 0.0
    c = Clock(d)
    d.key_down("w")
    assert c.step(v=0.0, n=60).throttle == pytest.approx(0.35)
    assert c.step(v=8.5 / 3.6, n=60).throttle == 0.0


def test_the_drive_app_defaults_to_latch_and_the_limiter(tmp_path):
    s = DriveSession(DriveOptions(seed=1, out=str(tmp_path), record=False, render_cameras=False))
    assert s.driver.steer_mode == "latch" and s.driver.config.speed_limit_kmh == 8.0
    assert s.driver.config.throttle_max < KeyboardConfig().throttle_max
    s.close(save=False)
    s = DriveSession(DriveOptions(seed=1, out=str(tmp_path), record=False, render_cameras=False,
                                  steering="centre", speed_limit_kmh=None))
    assert s.driver.steer_mode == "centre" and s.driver.config.speed_limit_kmh is None
    s.close(save=False)


def test_the_limiter_holds_the_simulated_car_below_the_limit(tmp_path):
    s = DriveSession(DriveOptions(seed=2, out=str(tmp_path), record=False, render_cameras=False,
                                  episode_config=EpisodeConfig(occupancy=0.0)))
    s.key("w", True)
    top = 0.0
    for _ in range(400):                           # 8 s of full W
        s.tick()
        if s.state != "driving" or s.last.final.brake > 0.0:
            break
        top = max(top, abs(s.vehicle.truth().v) * 3.6)
    assert 5.0 < top <= 8.0 + 0.5
    s.close(save=False)


def test_a_latch_drive_replays_exactly(tmp_path):
    from parkpilot.process_replay import replay
    s = DriveSession(DriveOptions(seed=4, out=str(tmp_path), render_cameras=False))
    s.key("w", True)
    for i in range(150):
        if i in (10, 30):
            s.key("a", True)
            s.key("a", False)
        if i == 50:
            s.key("left shift", True)
            s.key("d", True)
            s.key("d", False)
            s.key("left shift", False)
        if i == 70:
            s.key("l", True)
            s.key("l", False)
        s.tick()
    s.key("w", False)
    r = s.save_and_next()
    s.close(save=False)
    assert r.saved
    rep = replay(r.path)
    assert rep.ok, rep.to_dict()


def test_one_fine_step_turns_the_car_by_a_fraction_of_the_1_deg_bound(tmp_path):
    """The 1 deg acceptance bound is reachable: with Shift, one press turns the heading by ~0.15 deg per
    metre driven (measured on the simulated car), so a careful person can null a heading error in steps
    far finer than the bound, at the 3 km/h creep limit."""
    s = DriveSession(DriveOptions(seed=2, out=str(tmp_path), record=False, render_cameras=False,
                                  episode_config=EpisodeConfig(occupancy=0.0)))
    s.key("left shift", True)
    s.key("w", True)
    for _ in range(100):                           # up to the creep limit, wheel straight
        s.tick()
    top = abs(s.vehicle.truth().v) * 3.6
    y0, x0 = s.vehicle.truth().pose.yaw, s.vehicle.truth().pose.xy
    s.key("a", True)
    s.key("a", False)
    while math.dist(s.vehicle.truth().pose.xy, x0) < 1.5 and s.state == "driving":
        s.tick()
    s.key("e", True)
    s.key("e", False)
    for _ in range(25):
        s.tick()
    dyaw = math.degrees(s.vehicle.truth().pose.yaw - y0)
    s.close(save=False)
    assert top <= 3.0 + 0.3                        # the creep limit
    assert math.degrees(s.driver.steering) == 0.0
    print(f"creep {top:.2f} km/h, one fine step: {dyaw:.3f} deg over ~1.5 m")
    assert 0.1 < dyaw < 0.5                        # ~1.5 m at 0.4 deg of road wheel: about 0.25 deg


def test_drive_cli_takes_the_steering_mode_and_speed_limit(monkeypatch, capsys):
    from parkpilot.app import session as session_mod
    from parkpilot.cli import main
    seen = []
    real = session_mod.DriveSession.__init__

    def spy(self, options, *a, **kw):
        seen.append(options)
        real(self, options, *a, **kw)

    monkeypatch.setattr(session_mod.DriveSession, "__init__", spy)
    args = ["drive", "--headless", "--no-record", "--lockstep", "--max-frames", "3"]
    assert main(args + ["--steering", "centre", "--speed-limit", "0"]) == 0
    assert seen[-1].steering == "centre" and seen[-1].speed_limit_kmh is None
    assert main(args + ["--speed-limit", "5"]) == 0
    assert seen[-1].steering == "latch" and seen[-1].speed_limit_kmh == 5.0
    capsys.readouterr()
    assert main(args + ["--speed-limit", "-1"]) == 2
    assert "--speed-limit" in capsys.readouterr().err


def test_drive_takes_the_shipped_model_unless_told_otherwise(monkeypatch, tmp_path, capsys):
    """Without --model, `drive` loads models/parkpilot-cpu when the checkout has it (Tab engages it out of
    the box); --no-model drives without; a checkout without it drives without, as before."""
    import parkpilot.app.session as session_mod
    import parkpilot.paths as paths
    from parkpilot.cli import main
    seen = []
    monkeypatch.setattr(session_mod, "DriveSession", lambda options: seen.append(options) or _Stop())
    monkeypatch.setattr(paths, "SHIPPED_MODEL", tmp_path / "parkpilot-cpu")
    args = ["drive", "--headless", "--no-record", "--lockstep", "--max-frames", "1"]
    for extra in ([], ["--no-model"], ["--model", "elsewhere"]):
        with pytest.raises(_Stopped):
            main(args + extra)
    (tmp_path / "parkpilot-cpu").mkdir()
    (tmp_path / "parkpilot-cpu" / "provenance.json").write_text("{}")
    for extra in ([], ["--no-model"]):
        with pytest.raises(_Stopped):
            main(args + extra)
    assert [o.model for o in seen] == [None, None, "elsewhere", str(tmp_path / "parkpilot-cpu"), None]
    with pytest.raises(SystemExit) as exc:
        main(args + ["--no-model", "--model", "x"])
    assert exc.value.code == 2 and "not allowed with" in capsys.readouterr().err


class _Stopped(Exception):
    pass


class _Stop:
    """Stands in for the session: the test only looks at the options drive built."""
    def __init__(self):
        raise _Stopped
