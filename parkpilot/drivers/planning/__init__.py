"""The expert's planner: route smoothing, Reeds-Shepp manoeuvres, collision checking, speed profiles."""
from parkpilot.drivers.planning.collision import CollisionChecker, footprint_corners
from parkpilot.drivers.planning.path import CRUISE_LOT, CRUISE_ROAD, FINAL, MANOEUVRE, Path
from parkpilot.drivers.planning.planner import Margins, ParkingPlanner, Plan, PlannerConfig, goal_pose
from parkpilot.drivers.planning.speed import SpeedConfig, speed_profile

__all__ = ["CollisionChecker", "footprint_corners", "Path", "CRUISE_ROAD", "CRUISE_LOT", "MANOEUVRE", "FINAL",
           "Margins", "ParkingPlanner", "Plan", "PlannerConfig", "goal_pose", "SpeedConfig", "speed_profile"]
