"""The expert's plan in the model's place (`parkpilot eval --oracle`): the ceiling of the closed loop.

A trained model drives through the PolicyDriver: 30 points 0.2 s apart, made at 10 Hz from the estimate,
applied a latency later, tracked by the MPC, behind the supervisor. Its closed-loop figures mix two
things: how well it imitates its label, and how well that kind of plan drives the car at all. This
planner takes the model's place with the label itself: at each plan, the scripted expert's plan from the
current estimate as a timed trajectory (drivers/plan_label.py, the `expert_plan` label the model is
trained on), resampled to the model's points (learning/data/features.resample_plan). Its TSR is what a
model that imitated its label perfectly would reach; a gap between it and the expert's own row is the
loop's (the trajectory form, the MPC, the latency), not the model's.

The expert keeps its plan and its tracker on the car's real states (as in a DAgger rollout,
drivers/dagger.py): it replans when the car leaves its path. Its tracker's commands go nowhere; only its
plan is read. Nothing here looks at a camera, so `eval --oracle --no-cameras` is the fast way to run it.
It knows the lot and the parked cars, as the expert does: it is an upper bound, not a driver for a car.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from parkpilot.drivers.plan_label import PlanLabelConfig, PlanLabeler
from parkpilot.errors import ConfigError
from parkpilot.learning.data.features import resample_plan          # numpy and cv2 only, no torch
from parkpilot.types import EgoState, SensorBundle, Slot, Trajectory

# The plans take effect this long after their observation unless a latency is given (the CPU model's
# plans take 65-70 ms at p50 and about 100 ms at p99 here, `eval` of runs/dagger1): one planning period,
# a little worse than the model, so the ceiling is not flattered by a planner that takes no time.
ORACLE_LATENCY_S = 0.1


@dataclass(frozen=True)
class OracleConfig:
    step_s: float = 0.2                  # the model's points (DataConfig.future_step_s / future_count)
    count: int = 30
    max_replans: int = 60                # as a DAgger rollout: the car follows another controller
    label: PlanLabelConfig = PlanLabelConfig()

    def __post_init__(self):
        if not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ConfigError(f"must be finite and > 0, got {self.step_s!r}", field="step_s")
        if int(self.count) < 1:
            raise ConfigError(f"must be >= 1, got {self.count!r}", field="count")


@dataclass(frozen=True)
class OraclePlan:
    """learning/planner.py's PlanResult, without importing torch for a driver that needs none."""

    trajectory: Trajectory
    description: str | None = None
    latency_s: float = 0.0


class ExpertPlanPlanner:
    """The planner interface PolicyDriver calls (learning/planner.py's Planner): reset, observe, ready,
    plan. `make_expert()` builds a fresh ExpertDriver for the episode (on every reset)."""

    def __init__(self, make_expert, config: OracleConfig = OracleConfig()):
        self.make_expert, self.config = make_expert, config
        self.reset()

    def reset(self, cameras=None, params=None, *, hide_past: bool | None = None) -> None:
        self.expert = self.make_expert()
        self.labeler = PlanLabeler(self.config.label)

    def observe(self, ego: EgoState, bundle: SensorBundle | None) -> None:
        # Every tick, as the expert drives: its settling wait, replans and cusp logic follow the car. A
        # planning failure propagates: the episode ends as the expert's own would (planning_failure).
        self.expert.act(ego, bundle)

    def ready(self) -> bool:
        return self.expert.plan is not None and self.expert.failure is None

    def plan(self, ego: EgoState, bundle: SensorBundle | None, goal: Slot, *, describe: bool = False
             ) -> OraclePlan:
        c = self.config
        points = self.labeler.future(self.expert.plan, ego)
        pts = resample_plan(points, c.label.step_s, c.step_s, int(c.count))
        return OraclePlan(Trajectory(pts, c.step_s, float(ego.t)))
