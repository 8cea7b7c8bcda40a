"""SimVehicle: the Vehicle port over the simulated world. read() advances the physics by one control
period under the last written command and returns what the sensors delivered meanwhile (cameras when
due). Ground truth is reachable separately (`truth()`, `world`) for labels, metrics and tests only."""
from __future__ import annotations

from dataclasses import dataclass, field

from parkpilot.episode import Episode
from parkpilot.errors import ConfigError
from parkpilot.scene import Scene
from parkpilot.sim.world import Collision, SimConfig, World
from parkpilot.types import (CameraCalibration, CameraFrame, Command, Gear, SensorBundle, VehicleParams,
                             VehicleTruth)


@dataclass(frozen=True)
class SimVehicleConfig:
    control_period: float = 0.02         # s per read(); a multiple of the physics step
    camera_rate_hz: float = 10.0
    render_cameras: bool = True
    sim: SimConfig = field(default_factory=SimConfig)


class SimVehicle:
    def __init__(self, scene: Scene, episode: Episode, params: VehicleParams | None = None,
                 config: SimVehicleConfig = SimVehicleConfig(), sensors=None, rig=None, renderer=None):
        from parkpilot.sim.cameras import RendererConfig, SurroundRenderer, default_rig
        from parkpilot.sim.sensors import SensorSuite, SensorSuiteConfig

        self.params = params or VehicleParams()
        self.config = config
        self.world = World(scene, episode, self.params, config.sim)
        self.sensors = sensors or SensorSuite(self.world, episode, SensorSuiteConfig())
        self.cameras: list[CameraCalibration] = list(rig) if rig is not None else default_rig(vehicle=self.params)
        self.renderer = renderer
        if self.renderer is None and config.render_cameras:
            self.renderer = SurroundRenderer(scene, episode, self.world.obstacles, self.cameras, RendererConfig())
        n = config.control_period / config.sim.dt
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ConfigError(f"must be a positive multiple of the physics step ({config.sim.dt} s), got "
                              f"{config.control_period}", field="control_period")
        self._substeps = int(round(n))
        cam_n = 1.0 / (config.camera_rate_hz * config.sim.dt)
        self._camera_every = max(int(round(cam_n)), 1)
        self._command = Command(0.0, 0.0, 1.0, Gear.P)
        self._new_collisions: list[Collision] = []

    @property
    def t(self) -> float:
        return self.world.t

    def write(self, command: Command) -> None:
        self._command = command

    def read(self) -> SensorBundle:
        bundle = SensorBundle(t=0.0)
        self._new_collisions = []
        for _ in range(self._substeps):
            self._new_collisions += self.world.step(self._command)
            _merge(bundle, self.sensors.collect(self.world))
            if self.renderer is not None and self.world.steps % self._camera_every == 0:
                t = self.world.t
                for name, img in self.renderer.render(self.world.truth().pose).items():
                    bundle.cameras[name] = CameraFrame(t, name, img)
        bundle.t = self.world.t
        return bundle

    @property
    def new_collisions(self) -> list[Collision]:
        """Collisions that began during the last read()."""
        return self._new_collisions

    def truth(self) -> VehicleTruth:
        return self.world.truth()

    def close(self) -> None:
        pass


def _merge(bundle: SensorBundle, pieces) -> None:
    """Append a sensor-suite delivery (a SensorBundle or a dict of lists) to the bundle."""
    items = pieces.items() if isinstance(pieces, dict) else (
        (k, getattr(pieces, k)) for k in ("imu", "wheel_speed", "steering", "pedals", "gear", "gnss",
                                          "ultrasonic"))
    for key, values in items:
        if key == "cameras":
            bundle.cameras.update(values)
        elif values:
            getattr(bundle, key).extend(values)
