"""Estimators for the first ticks of a drive, before the EKF has a state (it waits for its first GNSS fix).

The person's keyboard and the command limits need a state from the first tick; `WarmupEstimator` gives
them one with an unknown pose. The drive session runs it live and the process replay
(parkpilot/process_replay.py) rebuilds it, so both live here rather than in the app."""
from __future__ import annotations

import dataclasses
import math

from parkpilot.types import EgoState, Gear


class WarmupEstimator:
    """Wraps an estimator that returns None until it is initialised (the EKF waits for its first GNSS
    fix): until then it hands the loop an EgoState with an unknown (NaN) pose and the measured speed and
    gear, so the driver and the command limits always get a state. Never uses ground truth."""

    def __init__(self, inner):
        self.inner = inner
        self._raw = SensorPassThrough()

    def process(self, bundle):
        raw = self._raw.process(bundle)
        ego = self.inner.process(bundle)
        if ego is not None:
            return ego
        nan = math.nan
        return dataclasses.replace(raw, x=nan, y=nan, yaw=nan)


class SensorPassThrough:
    """Stand-in estimator (latest raw measurements, no filtering) for when no EKF is available. Never
    uses ground truth."""

    def __init__(self):
        self.x = self.y = self.yaw = self.v = self.sw = self.th = self.br = 0.0
        self.gear = Gear.P

    def process(self, bundle):
        if bundle.gnss:
            g = bundle.gnss[-1]
            self.x, self.y, self.yaw = g.x, g.y, g.yaw
        if bundle.wheel_speed:
            self.v = bundle.wheel_speed[-1].speed
        if bundle.steering:
            self.sw = bundle.steering[-1].steering_wheel_angle
        if bundle.pedals:
            self.th, self.br = bundle.pedals[-1].throttle, bundle.pedals[-1].brake
        if bundle.gear:
            self.gear = bundle.gear[-1].gear
        return EgoState(bundle.t, self.x, self.y, self.yaw, self.v, steering_wheel_angle=self.sw,
                        throttle=self.th, brake=self.br, gear=self.gear)
