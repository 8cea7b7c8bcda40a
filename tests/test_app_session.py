"""DriveSession (no window): recording from the start, save / discard / next, quitting, collisions,
acceptance filter, and errors that must never end the session or lose saved work."""

from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.config import to_dict
from parkpilot.episode import EpisodeConfig
from parkpilot.recording import EpisodeReader
from parkpilot.safety.supervisor import SupervisorConfig

SEED = 1


NO_EMERGENCY_IN_MANUAL = SupervisorConfig(emergency_in_manual=False)


def make(tmp_path, **kw):
    opts = dict(seed=SEED, out=str(tmp_path / "rec"), render_cameras=False)
    opts.update(kw)
    return DriveSession(DriveOptions(**opts))


def drive(s, ticks, keys=("w",)):
    for k in keys:
        s.key(k, True)
    for _ in range(ticks):
        s.tick()
    for k in keys:
        s.key(k, False)


def files(tmp_path, pattern="*.mcap*"):
    d = tmp_path / "rec"
    return sorted(p.name for p in d.glob(pattern)) if d.exists() else []


def test_records_from_the_start_and_saves_with_the_outcome(tmp_path):
    s = make(tmp_path)
    assert s.recording and s.writer.partial_path.exists()          # no key press needed
    drive(s, 75)
    for _ in range(10):
        s.tick()
    r = s.save_and_next()
    assert r.saved and r.path.exists() and not r.path.with_name(r.path.name + ".partial").exists()
    rd = EpisodeReader(r.path)
    out = rd.outcome
    for key in ("outcome", "position_error_m", "heading_error_deg", "accepted", "slot_id", "t"):
        assert key in out                                            # Judgement.to_dict()
    assert out["ended_by"] == "user" and out["driver"] == "keyboard" and out["ticks"] == 85
    assert out["distance_driven_m"] > 0.5
    meta = rd.metadata
    assert meta.driver == "keyboard" and meta.seed == SEED and meta.scene_text == s.scene.text
    assert meta.extra["episode_config"] == to_dict(EpisodeConfig())
    assert meta.extra["sim_vehicle_config"]["control_period"] == 0.02
    assert meta.target_slot["id"] == out["target_slot"]
    topics = rd.topics()
    assert topics["/tick"] == 85 and topics["/input/keys"] == 2      # W down, W up
    assert topics["/command/keyboard"] == 85 and topics["/ground_truth/vehicle"] == 85
    # the next episode started at once, recording, with the next seed
    assert s.index == 1 and s.seed == SEED + 1 and s.recording and s.ticks == 0
    assert s.saved == [r.path]


def test_nothing_to_save_twice_quickly(tmp_path):
    s = make(tmp_path)
    drive(s, 75)
    assert s.save_and_next().saved
    r2 = s.save_and_next()                                          # N pressed again at once
    assert not r2.saved and "nothing to save" in r2.message
    assert s.index == 1                                             # still the same (new) episode
    assert len(files(tmp_path, "*.mcap")) == 1


def test_untouched_episode_is_not_saved_on_quit(tmp_path):
    s = make(tmp_path)
    for _ in range(100):
        s.tick()                                                    # 2 s, car held still
    assert s.close() is None
    assert files(tmp_path) == []


def test_quit_saves_the_episode_in_progress(tmp_path):
    s = make(tmp_path)
    drive(s, 60)
    r = s.close()
    assert r.saved and EpisodeReader(r.path).outcome["ended_by"] == "quit"
    assert s.state == "closed" and s.tick() is None and s.close() is None


def test_discard_removes_the_partial_and_restarts(tmp_path):
    s = make(tmp_path)
    drive(s, 60)
    s.discard_and_restart()
    assert files(tmp_path) == [s.writer.partial_path.name]          # only the new episode's partial
    assert s.index == 1


def test_collision_ends_the_episode(tmp_path):
    # the supervisor's emergency brake (on in every mode by default) would stop the car short: off here
    s = make(tmp_path, episode_config=EpisodeConfig(occupancy=0.9), supervisor=NO_EMERGENCY_IN_MANUAL)
    s.key("w", True)
    for _ in range(3000):
        s.tick()
        if s.state != "driving":
            break
    assert s.state == "ended" and s.end_reason == "collision" and s.collision is not None
    assert not s.recording
    n = s.ticks
    assert s.tick() is None and s.ticks == n                        # frozen until saved or discarded
    msgs = [m for _, m in s.pop_messages()]
    assert any("COLLISION" in m for m in msgs)
    r = s.save_and_next()
    assert r.saved and EpisodeReader(r.path).outcome["outcome"] == "collision"
    assert EpisodeReader(r.path).outcome["collision"]["kind"] in ("parked_car", "wall", "pillar", "curb", "island")


def test_keep_only_accepted_discards_the_rest(tmp_path):
    s = make(tmp_path, keep_only_accepted=True)
    drive(s, 75)
    r = s.save_and_next()
    assert not r.saved and "not accepted" in r.message
    assert files(tmp_path, "*.mcap") == []


def test_no_record(tmp_path):
    s = make(tmp_path, record=False)
    drive(s, 75)
    r = s.save_and_next()
    assert not r.saved and not r.error
    assert files(tmp_path) == []


def test_unwritable_output_is_reported_not_raised(tmp_path):
    blocker = tmp_path / "rec"
    blocker.write_text("a file where the folder should be")
    s = DriveSession(DriveOptions(seed=SEED, out=str(blocker), render_cameras=False))
    assert s.writer is None and s.record_error
    msgs = s.pop_messages()
    assert any(level == "error" and "NOT RECORDING" in text for level, text in msgs)
    drive(s, 60)                                                    # still drivable
    r = s.save_and_next()
    assert not r.saved and r.error
    assert s.index == 1


def test_save_failure_keeps_the_partial(tmp_path, monkeypatch):
    s = make(tmp_path)
    drive(s, 60)
    partial = s.writer.partial_path

    def boom(outcome=None):
        from parkpilot.errors import RecordingError
        raise RecordingError("disk full", source=str(partial))
    monkeypatch.setattr(s.writer, "finish", boom)
    r = s.save_and_next()
    assert not r.saved and r.error and "SAVE FAILED" in r.message
    assert partial.exists()                                         # recoverable, not lost
    assert s.index == 1 and s.recording


def test_driving_keys_are_recorded_with_the_next_tick(tmp_path):
    s = make(tmp_path)
    assert s.key("w", True) and not s.key("x", True)
    assert len(s._pending_keys) == 1
    s.tick()
    assert s._pending_keys == []


def test_hud_errors(tmp_path):
    s = make(tmp_path)
    d, h = s.errors()
    assert d > 0 and 0 <= h <= 90
    assert s.judgement.outcome.value == "running"
