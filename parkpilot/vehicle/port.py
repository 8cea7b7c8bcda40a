"""The Vehicle port: the only thing that touches the world. SimVehicle and CanVehicle implement it;
nothing downstream knows which it has."""
from __future__ import annotations

from typing import Protocol

from parkpilot.types import CameraCalibration, Command, SensorBundle, VehicleParams


class Vehicle(Protocol):
    params: VehicleParams
    cameras: list[CameraCalibration]

    def read(self) -> SensorBundle:
        """Block until the next tick; return every measurement that arrived since the last read."""
        ...

    def write(self, command: Command) -> None:
        """Send steering-wheel angle, pedals and gear; held until the next write."""
        ...

    def close(self) -> None:
        ...
