"""Turning the car round on the spot: a multi-point turn (a three-point turn, or more moves where the road
is narrow), for a car that faces away from the short way to its slot (issue 11).

The moves alternate forward and reverse at a fixed turning radius, the wheel full over one way going
forward and the other way reversing, so every move turns the car further the same way. Each move goes as
far as the free space allows (it stops `backoff_m` short of where the car's footprint, grown by the
margin, would first touch something) or until the car faces the way it wants to, whichever comes first.
Reeds-Shepp paths cannot do this: their words have at most two cusps, and in a 7 m road at this car's
turning radius none of them fits.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from parkpilot.drivers.planning import reeds_shepp as rs
from parkpilot.drivers.planning.path import Path, concat
from parkpilot.geometry import Pose2, wrap_angle

# Moves after which a turn is given up; the heading left to turn when it counts as done (the join onto
# the route takes the rest); the shortest move worth stopping and shifting gear for, m; how far short of
# contact a move stops, m.
MAX_MOVES = 12
DONE_RAD = math.radians(25.0)
MIN_MOVE_M = 0.4
BACKOFF_M = 0.3


def multi_point_turn(start: Pose2, target_yaw: float, radius: float, hits: Callable[[np.ndarray], np.ndarray],
                     side: int, *, step: float = 0.1, phase: int = 0) -> Path | None:
    """The turn from `start` until the car heads within DONE_RAD of `target_yaw`, turning left (side +1)
    or right (-1) at `radius`: forward moves with the wheel to that side, reverse moves with it to the
    other. `hits(poses) -> (K,) bool` says which poses touch something. None if a move cannot make
    MIN_MOVE_M or the car has not turned round within MAX_MOVES."""
    pose, pieces = start, []
    for move in range(MAX_MOVES):
        left = (side * wrap_angle(target_yaw - pose.yaw)) % (2.0 * math.pi)   # still to turn, that way
        if left <= DONE_RAD or left >= 2.0 * math.pi - DONE_RAD:
            return concat(pieces) if pieces else None
        direction = 1 if move % 2 == 0 else -1
        kind = ("left" if side > 0 else "right") if direction > 0 else ("right" if side > 0 else "left")
        arc = rs.sample(pose, rs.RsCandidate((rs.RsSegment(kind, direction, left * radius),), radius), step, phase)
        hit = np.asarray(hits(arc.poses), dtype=bool)
        end = len(arc) - 1
        if hit.any():
            first = int(np.argmax(hit))
            end = int(np.searchsorted(arc.s, arc.s[first] - BACKOFF_M, side="right")) - 1 if first else -1
        if end < 1 or arc.s[end] < MIN_MOVE_M:
            return None
        arc = arc.slice(0, end)
        pieces.append(arc)
        pose = arc.end_pose()
    return None
