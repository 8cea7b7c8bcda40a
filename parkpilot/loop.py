"""The one tick that every drive runs, simulated or real:

    vehicle.read() -> estimator -> driver -> limits -> vehicle.write() -> recorder

The loop knows nothing of which vehicle it has. Ground truth (simulator only) is passed to the recorder
marked as such, for labels and metrics; the driver never sees it."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from parkpilot.safety.limits import clamp_command
from parkpilot.types import Command, EgoState, Gear, SensorBundle, Slot, VehicleTruth


class Driver(Protocol):
    name: str

    def act(self, ego: EgoState, bundle: SensorBundle) -> Command:
        ...


class Estimator(Protocol):
    def process(self, bundle: SensorBundle) -> EgoState | None:
        """The state estimate, or None while the estimator has none yet (the EKF before its first fix)."""
        ...


# Until the estimator has a state there is nothing to drive from: the car stands still in park.
HOLD = Command(0.0, 0.0, 1.0, Gear.P)


@dataclass
class Tick:
    t: float
    bundle: SensorBundle
    ego: EgoState | None                 # None until the estimator has its first state
    commands: dict[str, Command]
    final: Command
    mode: str
    truth: VehicleTruth | None = None
    collisions: list = field(default_factory=list)


class DriveLoop:
    def __init__(self, vehicle, estimator: Estimator, driver: Driver, *, recorder=None, mode: str = "manual",
                 goal: Slot | None = None):
        self.vehicle, self.estimator, self.driver = vehicle, estimator, driver
        self.recorder, self.mode, self.goal = recorder, mode, goal
        self.last: Tick | None = None

    def step(self, keys: list[Any] = ()) -> Tick:
        bundle = self.vehicle.read()
        ego = self.estimator.process(bundle)
        if ego is None:
            commands, final = {}, HOLD           # no driver was asked: record only what the car got
        else:
            cmd = self.driver.act(ego, bundle)
            commands = {self.driver.name: cmd}
            final = clamp_command(self.vehicle.params, cmd, ego.v, ego.gear)
        self.vehicle.write(final)
        truth = self.vehicle.truth() if hasattr(self.vehicle, "truth") else None
        collisions = list(getattr(self.vehicle, "new_collisions", []))
        tick = Tick(bundle.t, bundle, ego, commands, final, self.mode, truth, collisions)
        if self.recorder is not None:
            self.recorder.write_tick(bundle.t, bundle=bundle, ego=ego, commands=tick.commands, final=final,
                                     mode=self.mode, truth=truth, keys=list(keys))
        self.last = tick
        return tick
