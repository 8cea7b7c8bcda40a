"""The simulator over CAN (`--vehicle sim-can`): the simulated car's ECUs (parkpilot/sim/can_ecus.py) on
one end of an in-process python-can `virtual` bus and a `CanVehicle` (parkpilot/vehicle/can.py, the
real-car code, unchanged) on the other, so the whole stack runs against the car's CAN interface.

This is the wiring, so it lives above both packages: it loads the car's codec (DBC + profile) and
injects it into the ECU simulator, which imports nothing from `vehicle`. Ground truth (`truth()`,
`new_collisions`, `world`) stays available for labels and judging, as with SimVehicle.
"""
from __future__ import annotations

import itertools
import threading
import time

from parkpilot.sim.can_ecus import CanEcuSimulator, RealtimeEcus
from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
from parkpilot.types import Command, Gear, SensorBundle, VehicleParams
from parkpilot.vehicle.can import CanVehicle, CanVehicleConfig
from parkpilot.vehicle.codec import default_codec
from parkpilot.vehicle.integrity import IntegrityConfig

_channels = itertools.count()


class SimCanVehicle:
    """The simulator over CAN: ECU simulator <-> virtual bus <-> CanVehicle, in lockstep (default) or,
    with realtime=True, on the wall clock (the ECUs in their own thread, CanVehicle pacing its reads as
    on the car and stamping frames on arrival)."""

    def __init__(self, scene, episode, params: VehicleParams | None = None, config=None, *, profile=None,
                 log: str | None = None, autonomy: str = "manual", channel: str | None = None, integrity=None,
                 sensors=None, rig=None, renderer=None, realtime: bool = False):
        import can
        config = config or SimVehicleConfig()
        self.sim = SimVehicle(scene, episode, params, config, sensors=sensors, rig=rig, renderer=renderer)
        self.config = config
        self.params = self.sim.params
        self.cameras = self.sim.cameras
        self.channel = channel or f"parkpilot-sim-can-{next(_channels)}"
        self.realtime = realtime
        self.car_bus = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=not realtime)
        self.bus = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=not realtime)
        codec = default_codec(profile)
        self.ecus = CanEcuSimulator(self.sim, self.car_bus, codec)
        self._lock = threading.Lock()
        self._thread = None
        cfg = CanVehicleConfig(interface="virtual", channel=self.channel, profile=profile,
                               control_period=config.control_period, realtime=realtime, log=log,
                               integrity=integrity or IntegrityConfig())
        if realtime:
            t0 = time.time()
            self.can = CanVehicle(cfg, bus=self.bus, time_origin=t0, params=self.params)
        else:
            self.can = CanVehicle(cfg, bus=self.bus, clock=lambda: self.sim.world.t, time_origin=0.0,
                                  params=self.params)
        self.can.set_autonomy_state(autonomy)
        self.can.write(Command(0.0, 0.0, 1.0, Gear.P))      # t = 0: parkpilot announces itself
        if realtime:
            self._thread = RealtimeEcus(self.ecus, self.car_bus, self._lock, t0)
            self._thread.start()

    @property
    def t(self) -> float:
        return self.can.t if self.realtime else self.sim.world.t

    @property
    def world(self):
        return self.sim.world

    def read(self) -> SensorBundle:
        if self.realtime:
            bundle = self.can.read()                  # waits for the tick; the ECU thread runs the car
            with self._lock:
                bundle.cameras.update(self.ecus.cameras)
            return bundle
        self.ecus.step()
        bundle = self.can.read()
        bundle.cameras.update(self.ecus.cameras)
        return bundle

    def write(self, command: Command) -> None:
        self.can.write(command)
        self.ecus.set_person(command)

    def set_autonomy_state(self, state) -> None:
        self.can.set_autonomy_state(state)

    @property
    def faults(self) -> tuple[str, ...]:
        return self.can.faults

    @property
    def fault_events(self):
        return self.can.fault_events

    @property
    def driver_inputs(self):
        return self.can.driver_inputs

    @property
    def raw_frames(self):
        return self.can.raw_frames

    def tick_frames(self):
        return self.can.tick_frames()

    def inject(self, *args, **kwargs):
        return self.ecus.inject(*args, **kwargs)

    @property
    def new_collisions(self) -> list:
        return self.ecus.new_collisions

    def truth(self):
        with self._lock:
            return self.sim.world.truth()

    def close(self) -> None:
        if self._thread is not None:
            self._thread.stop()
        self.can.close()
        self.car_bus.shutdown()
        self.bus.shutdown()
