"""The DriveLoop asks every driver (keyboard and policy) every tick and the Supervisor alone decides:
engage on a fresh toggle once its checks pass (refused with reasons before), the car moves under the
policy, a driving key takes over in the same tick, a raising driver soft-stops an engaged car instead
of crashing the loop; every mode change, refusal and takeover lands on /supervisor/events with its
reasons, validates against its JSON schema, and a reader that does not know that topic still reads
the file."""
from __future__ import annotations

import pytest

from parkpilot.drivers.keyboard import KeyboardDriver
from parkpilot.drivers.policy import PolicyConfig, PolicyDriver
from parkpilot.loop import DriveLoop
from parkpilot.recording import EpisodeReader, EpisodeWriter
from parkpilot.types import VehicleParams
from tests.test_policy_driver import FakePlanner


def build(default_scene, tmp_path=None, seed=2):
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.recording.metadata import sim_episode_metadata
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
    p = VehicleParams()
    ep = sample_episode(default_scene, seed, EpisodeConfig(distance_class="short", occupancy=0.0), p)
    veh = SimVehicle(default_scene, ep, p, SimVehicleConfig(render_cameras=False))
    kb = KeyboardDriver(p)
    pol = PolicyDriver(FakePlanner(), ep.target, [], p, PolicyConfig(planner_latency_s=0.1))
    writer = None
    if tmp_path is not None:
        meta = sim_episode_metadata(default_scene, ep, driver="keyboard", params=p, cameras=[],
                                    sim_vehicle_config=veh.config)
        writer = EpisodeWriter(tmp_path / "sup.mcap", meta)
    return DriveLoop(veh, Ekf(p), kb, pol, recorder=writer, goal=ep.target), kb, pol, writer


@pytest.fixture(scope="module")
def drive(default_scene, tmp_path_factory):
    """Tab early (refused), Tab every 0.5 s until engaged, 2 s under the policy, then S takes over."""
    loop, kb, pol, writer = build(default_scene, tmp_path_factory.mktemp("sup"))
    ticks, engaged_at = [], None
    for k in range(400):
        press = (k == 2) or (engaged_at is None and k % 25 == 0 and k > 0)
        tick = loop.step(engage=press)
        ticks.append(tick)
        if engaged_at is None and tick.mode == "engaged":
            engaged_at = k
        if engaged_at is not None and k == engaged_at + 100:
            break
    moving = ticks[-1].truth.v
    kb.key_down("s")
    takeover = loop.step()
    ticks.append(takeover)
    for _ in range(10):
        ticks.append(loop.step())
    writer.finish({"outcome": "test"})
    return ticks, engaged_at, moving, takeover, writer.path


def test_engage_is_refused_with_reasons_until_the_checks_pass(drive):
    ticks, engaged_at, *_ = drive
    assert engaged_at is not None
    refusals = [e for t in ticks[:engaged_at] for e in t.events if e["kind"] == "engage_refused"]
    assert refusals and all(e["reasons"] for e in refusals)
    assert any(r in ("no_state", "no_plan", "sensor_timeout:imu") or r.startswith(("ekf", "sensor_timeout"))
               for e in refusals for r in e["reasons"])
    assert [e["kind"] for e in ticks[engaged_at].events] == ["engage"]
    assert all(t.mode == "manual" for t in ticks[:engaged_at])


def test_the_car_moves_under_the_policy(drive):
    ticks, engaged_at, moving, *_ = drive
    under = ticks[engaged_at + 1:engaged_at + 100]
    assert all(t.mode == "engaged" and t.supervisor.source == "autonomy" for t in under)
    assert moving > 0.2
    assert ticks[engaged_at + 99].truth.x != ticks[engaged_at].truth.x


def test_a_key_takes_over_in_the_same_tick(drive):
    ticks, _, _, takeover, _ = drive
    prev = ticks[ticks.index(takeover) - 1]
    assert prev.mode == "engaged"
    assert takeover.mode == "manual" and takeover.supervisor.source == "driver"
    (e,) = takeover.events
    assert e["kind"] == "takeover" and e["reasons"] == ["driver_brake"]
    assert takeover.t - prev.t <= 0.02 + 1e-9                     # within one 50 Hz tick
    assert takeover.final.brake == pytest.approx(takeover.commands["keyboard"].brake)
    assert takeover.final.throttle == 0.0


def test_the_recording_shows_the_sequence_with_reasons(drive):
    *_, path = drive
    rd = EpisodeReader(path)
    assert rd.metadata.schema_version == "1.5"
    ticks = list(rd.iter_ticks(decode_images=False))
    kinds = [e["kind"] for t in ticks for e in t.events]
    assert "engage_refused" in kinds and kinds.index("engage") < kinds.index("takeover")
    assert kinds[-1] == "takeover"
    modes = [t.mode for t in ticks]
    assert "engaged" in modes and modes[-1] == "manual"
    assert set(ticks[0].commands) <= {"keyboard", "policy"} and "policy" in ticks[-1].commands
    from tests.test_recording_schemas import validate_every_message
    validate_every_message(path)


def test_a_reader_that_does_not_know_the_events_topic_still_reads_the_file(drive, monkeypatch):
    *_, path = drive
    from parkpilot.recording import codec
    monkeypatch.delitem(codec._DECODERS, "parkpilot.SupervisorEvent")     # a 1.0 reader
    ticks = list(EpisodeReader(path).iter_ticks(decode_images=False))
    assert ticks and all(t.events == [] for t in ticks) and ticks[-1].mode == "manual"


class Raising:
    name, role = "policy", "autonomy"

    def __init__(self, inner):
        self.inner, self.fail = inner, False

    def act(self, ego, bundle):
        if self.fail:
            raise RuntimeError("boom")
        return self.inner.act(ego, bundle)

    def plan_status(self, ego):
        return self.inner.plan_status(ego)


def test_a_driver_that_raises_is_a_fault_the_supervisor_handles(default_scene):
    loop, kb, pol, _ = build(default_scene)
    loop.autonomy = bad = Raising(pol)
    loop.auto_engage = True
    for _ in range(300):
        if loop.step().mode == "engaged":
            break
    assert loop.mode == "engaged"
    bad.fail = True
    tick = loop.step()
    assert isinstance(tick.errors["policy"], RuntimeError)
    assert tick.mode == "soft_stop" and "no_autonomous_command" in tick.events[0]["reasons"]
    assert tick.final.throttle == 0.0


def test_auto_engage_presses_the_toggle_at_most_every_200_ms(default_scene):
    loop, *_ = build(default_scene)
    loop.person = None
    loop.auto_engage = True
    times = []
    for _ in range(300):
        tick = loop.step()
        times += [e["t"] for e in tick.events if e["kind"] in ("engage_refused", "engage")]
        if tick.mode == "engaged":
            break
    assert loop.mode == "engaged"
    assert all(b - a >= 0.2 - 1e-9 for a, b in zip(times, times[1:]))
