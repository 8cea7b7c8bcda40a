"""The supervisor against the simulator: a person holding the throttle drives straight at whatever is
ahead. Without the supervisor the car hits it; with it between the driver and write() the emergency
brake stops the car short, each time the person tries again, and nothing is hit."""
from __future__ import annotations

import pytest

from parkpilot.safety.supervisor import Mode, Supervisor, SupervisorInputs
from parkpilot.types import Command, Gear, VehicleParams

STREAMS = ("imu", "wheel_speed", "steering", "ultrasonic")


def drive_straight(default_scene, supervised: bool, seed: int = 1, gear: Gear = Gear.D, seconds: float = 10.0):
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig

    params = VehicleParams()
    episode = sample_episode(default_scene, seed, EpisodeConfig(distance_class="short"), params)
    vehicle = SimVehicle(default_scene, episode, params, SimVehicleConfig(render_cameras=False))
    ekf, sup = Ekf(params), Supervisor(params=params)
    last, ranges, events, modes = {}, (), [], set()
    person = Command(0.0, 0.3, 0.0, gear)
    for _ in range(int(seconds / 0.02)):
        bundle = vehicle.read()
        for name in STREAMS:
            if getattr(bundle, name):
                last[name] = bundle.t
        if bundle.ultrasonic:
            ranges = bundle.ultrasonic[-1].ranges
        ego = ekf.process(bundle)
        out = sup.step(SupervisorInputs(t=bundle.t, ego=ego, driver_command=person, driver_throttle=True,
                                        stream_times=dict(last), ultrasonic_ranges=tuple(ranges)))
        events += out.events
        modes.add(out.mode)
        vehicle.write(out.command if supervised else person)
        if vehicle.new_collisions:
            return True, events, modes
    return False, events, modes


@pytest.mark.parametrize("seed,gear", [(1, Gear.D), (4, Gear.R)])
def test_emergency_brake_prevents_the_collision(default_scene, seed, gear):
    hit, _, _ = drive_straight(default_scene, supervised=False, seed=seed, gear=gear, seconds=25.0)
    assert hit                                              # the scenario is a real one
    hit, events, modes = drive_straight(default_scene, supervised=True, seed=seed, gear=gear, seconds=25.0)
    assert not hit
    kinds = [e.kind for e in events]
    assert "emergency_stop" in kinds and Mode.ENGAGED not in modes
    assert all(e.reasons for e in events)
