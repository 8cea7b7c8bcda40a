"""Headless app with a (tiny) model: Tab engages the policy through the supervisor, the car moves under
it, a posted driving key takes over within one tick (<= 20 ms of simulated time), the HUD shows the
mode, the refusal reason and the predicted trajectory, and the saved recording shows the sequence with
its reasons."""
from __future__ import annotations

import numpy as np
import pytest

from parkpilot.app.keyscript import post_key
from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.app.window import AppConfig, DriveApp
from parkpilot.drivers.policy import PolicyConfig
from parkpilot.episode import EpisodeConfig
from parkpilot.recording import EpisodeReader

CFG = EpisodeConfig(occupancy=0.0, distance_class="short")


class Script:
    """Tab at frame 3 (too early: refused), then every 20 frames until engaged; 60 frames (2.4 s) under
    the policy; then S. Records every tick and the HUD state."""

    def __init__(self):
        self.engaged_frame = self.key_frame = None
        self.hud_engaged = self.hud_refused = None
        self.plan_drawn = False
        self.x_engaged = None

    def __call__(self, app: DriveApp, frame: int) -> None:
        s = app.session
        if self.hud_refused is None and (s.supervisor_note or "").startswith("refused"):
            self.hud_refused = app.hud_state()
        if self.key_frame is not None:
            if frame == self.key_frame + 8:
                post_key("s", False)
                post_key("escape", True)
                post_key("escape", True)
            return
        if self.engaged_frame is None:
            if s.loop.mode == "engaged":
                self.engaged_frame = frame
                self.x_engaged = s.pose().x, s.pose().y
                self.hud_engaged = app.hud_state()
            elif frame == 3 or (frame > 3 and frame % 20 == 0):
                post_key("tab", True)
                post_key("tab", False)
            return
        vs = app.view_state()
        self.plan_drawn |= vs.plan is not None and len(vs.plan) == 30 and vs.plan_engaged
        if frame == self.engaged_frame + 60:
            self.moved = float(np.hypot(s.pose().x - self.x_engaged[0], s.pose().y - self.x_engaged[1]))
            self.key_frame = frame
            post_key("s", True)


@pytest.fixture(scope="module")
def run(tiny_checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("autonomy")
    ckpt = str(tiny_checkpoint)
    session = DriveSession(DriveOptions(seed=5, out=str(out), episode_config=CFG, model=ckpt,
                                        policy=PolicyConfig(ckpt, planning_hz=5.0, planner_latency_s=0.1,
                                                            describe_period_s=1.0)))
    ticks = []
    orig = session.tick

    def tick():
        t = orig()
        if t is not None:
            ticks.append(t)
        return t

    session.tick = tick
    script = Script()
    app = DriveApp(session, AppConfig(headless=True, lockstep=True, ticks_per_frame=2))
    result = app.run(max_frames=400, script=script)
    return result, script, ticks, session


def test_tab_engages_after_a_refusal_with_its_reason(run):
    _, script, ticks, _ = run
    assert script.engaged_frame is not None
    assert script.hud_refused is not None and script.hud_refused.mode_note.startswith("refused: ")
    assert script.hud_refused.autonomy == "policy"
    assert script.hud_engaged.mode == "engaged"


def test_the_car_moves_under_the_policy_and_the_plan_is_drawn(run):
    _, script, ticks, _ = run
    assert script.moved > 0.2
    assert script.plan_drawn
    engaged = [t for t in ticks if t.mode == "engaged"]
    assert len(engaged) >= 100 and all(t.supervisor.source == "autonomy" for t in engaged)


def test_a_posted_key_takes_over_within_one_tick(run):
    _, script, ticks, _ = run
    i = next(k for k, t in enumerate(ticks) if any(e["kind"] == "takeover" for e in t.events))
    prev, tk = ticks[i - 1], ticks[i]
    assert prev.mode == "engaged" and tk.mode == "manual" and tk.supervisor.source == "driver"
    key = next(k for k in _keys_of(run, tk.t) if k.key == "s" and k.down)
    assert tk.t - key.t <= 0.02 + 1e-9
    (e,) = [e for e in tk.events if e["kind"] == "takeover"]
    assert e["reasons"] == ["driver_brake"]


def _keys_of(run, t):
    result = run[0]
    rd = EpisodeReader(result["saved"][0])
    return [k for tick in rd.iter_ticks(decode_images=False) for k in tick.keys if tick.t <= t + 1e-9]


def test_the_recording_shows_the_sequence_with_reasons(run):
    result, *_ = run
    assert len(result["saved"]) == 1
    rd = EpisodeReader(result["saved"][0])
    events = [e for t in rd.iter_ticks(decode_images=False) for e in t.events]
    kinds = [e["kind"] for e in events]
    assert kinds.index("engage_refused") < kinds.index("engage") < kinds.index("takeover")
    assert all(e["reasons"] for e in events)
    topics = rd.topics()
    assert topics["/command/policy"] > 0 and topics["/command/keyboard"] > 0
    assert topics["/supervisor/events"] == len(events)
    assert rd.metadata.extra["model"]
