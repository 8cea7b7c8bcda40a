"""PathTracker: follow a long world-frame path (a planner's, with a signed speed per point) with the MPC.

It holds the path, keeps the progress along it (segment by segment: cusps are stops and gear changes),
builds the MPC's horizon-long reference from the current ego state every tick, and reports `done` once
the car stands at the end.
"""
from __future__ import annotations

import numpy as np

from parkpilot.control.follower import Follower, TrackerConfig
from parkpilot.control.mpc import MpcConfig, MpcController
from parkpilot.types import Command, EgoState, VehicleParams

__all__ = ["PathTracker", "TrackerConfig"]


class PathTracker:
    def __init__(self, params: VehicleParams | None = None, config: TrackerConfig | None = None,
                 mpc_config: MpcConfig | None = None, controller: MpcController | None = None):
        self.p = params or VehicleParams()
        self.cfg = config or TrackerConfig()
        self.mpc = controller or MpcController(self.p, mpc_config, self.cfg)
        self.follower = Follower(self.p, self.cfg, self.mpc.cfg.horizon, self.mpc.cfg.dt)

    def set_path(self, xy_world: np.ndarray, speeds: np.ndarray,
                 directions: np.ndarray | None = None) -> None:
        """xy_world (M, 2); speeds (M,) signed m/s (sign = direction of travel; zero at stops is fine).
        `directions` (M-1,) of +-1 per segment, if given, overrides the speeds' signs."""
        self.follower.set_path(xy_world, speeds, directions, stop_at_end=True)

    def reset(self) -> None:
        """A new episode: forget the path and the controller's plan and history."""
        self.follower.segments, self.follower.done = [], True
        self.mpc.reset()

    def step(self, ego: EgoState) -> Command:
        return self.mpc.execute(ego, self.follower.tick(ego))

    @property
    def done(self) -> bool:
        return self.follower.done

    @property
    def progress(self) -> float:
        """Fraction of the path's length covered, 0..1."""
        return self.follower.progress

    @property
    def cross_track_error(self) -> float:
        """Signed lateral offset of the rear axle from the current segment, m (+ left of travel)."""
        return self.follower.cross_track_error

    @property
    def segment_index(self) -> int:
        return self.follower.index

    @property
    def remaining(self) -> float:
        """Distance left to the end of the current segment, m."""
        return self.follower.remaining

    @property
    def last_status(self) -> str:
        return self.mpc.last_status

    @property
    def last_solve_ms(self) -> float:
        return self.mpc.last_solve_ms
