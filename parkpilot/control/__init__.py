"""parkpilot.control: MPC tracking controller (CasADi) and longitudinal pedal mapping.

    MpcController(params, MpcConfig).step(ego, trajectory) -> Command     the model's 30 ego-frame points
    PathTracker(params, TrackerConfig).set_path(xy, speeds); .step(ego)    a planner's long world path
    LongitudinalMap(params).pedals(a, v, gear, dt)                         acceleration -> throttle/brake
    detect_cusps(points)                                                   where the direction reverses
    limit_acceleration(points, dt)                                         a prediction made drivable

Never imports parkpilot.sim: on the car the same code runs against CanVehicle.
"""
from parkpilot.control.decimated import DecimatedTracker
from parkpilot.control.cusps import detect_cusps, segment_directions, split_at_cusps
from parkpilot.control.follower import Directive, TrackerConfig
from parkpilot.control.longitudinal import LongitudinalConfig, LongitudinalMap, PedalTable, build_pedal_table
from parkpilot.control.mpc import MpcConfig, MpcController, MpcSolver, MpcWeights
from parkpilot.control.plan_filter import limit_acceleration
from parkpilot.control.reference import SpeedLimits
from parkpilot.control.tracker import PathTracker

__all__ = [
    "DecimatedTracker", "Directive", "LongitudinalConfig", "LongitudinalMap", "MpcConfig", "MpcController", "MpcSolver",
    "MpcWeights", "PathTracker", "PedalTable", "SpeedLimits", "TrackerConfig", "build_pedal_table",
    "detect_cusps", "limit_acceleration", "segment_directions", "split_at_cusps",
]
