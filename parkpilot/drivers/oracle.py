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

`noise_m` > 0 (`eval --oracle --oracle-noise M`) makes it a model with a known error: each plan gets a
seeded error that grows linearly along the plan, from 0 at the car to a 2D offset d at its last point, so
its points lie M metres from the label on average (the plan L2 that `eval` reports against the driven
future mixes this with how the car tracks). d is a Gauss-Markov process over the plans (correlation time
`noise_corr_s`): a model's error persists from one frame to the next, it does not flicker at 10 Hz. Its
TSR against M is how good a model's plans must be for this loop to park.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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
    noise_m: float = 0.0                 # > 0: each plan's points this far from the label on average (above)
    noise_corr_s: float = 1.0            # the error's correlation time from plan to plan

    def __post_init__(self):
        if not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ConfigError(f"must be finite and > 0, got {self.step_s!r}", field="step_s")
        if int(self.count) < 1:
            raise ConfigError(f"must be >= 1, got {self.count!r}", field="count")
        if not (math.isfinite(self.noise_m) and self.noise_m >= 0):
            raise ConfigError(f"must be a finite number of metres >= 0, got {self.noise_m!r}", field="noise_m")
        if not (math.isfinite(self.noise_corr_s) and self.noise_corr_s > 0):
            raise ConfigError(f"must be finite and > 0 s, got {self.noise_corr_s!r}", field="noise_corr_s")


class PlanNoise:
    """The noisy oracle's error (module docstring): `offsets(t)` -> (count, 2) metres to add to the plan
    made at time t, in the plan's frame. Seeded: the same seed and plan times give the same errors."""

    def __init__(self, config: OracleConfig, seed: int):
        c = config
        ramp = np.arange(1, int(c.count) + 1) / int(c.count)
        # E|d| of a 2D Gaussian of per-axis sigma s is s * sqrt(pi / 2); the ramp's mean scales it down
        self.sigma = c.noise_m / (math.sqrt(math.pi / 2.0) * float(ramp.mean()))
        self.ramp, self.corr_s = ramp, c.noise_corr_s
        self.rng = np.random.default_rng([int(seed), 0x0AC1E])
        self.d, self.t = None, None

    def offsets(self, t: float) -> np.ndarray:
        xi = self.rng.standard_normal(2) * self.sigma
        if self.d is None:                       # the first plan: from the stationary distribution
            self.d = xi
        else:
            rho = math.exp(-max(0.0, t - self.t) / self.corr_s)
            self.d = rho * self.d + math.sqrt(1.0 - rho * rho) * xi
        self.t = t
        return self.ramp[:, None] * self.d[None, :]


@dataclass(frozen=True)
class OraclePlan:
    """learning/planner.py's PlanResult, without importing torch for a driver that needs none."""

    trajectory: Trajectory
    description: str | None = None
    latency_s: float = 0.0


class ExpertPlanPlanner:
    """The planner interface PolicyDriver calls (learning/planner.py's Planner): reset, observe, ready,
    plan. `make_expert()` builds a fresh ExpertDriver for the episode (on every reset); `seed` (the
    episode's) seeds the plan noise when config.noise_m > 0."""

    def __init__(self, make_expert, config: OracleConfig = OracleConfig(), seed: int = 0):
        self.make_expert, self.config, self.seed = make_expert, config, seed
        self.reset()

    def reset(self, cameras=None, params=None, *, hide_past: bool | None = None, scene=None) -> None:
        self.expert = self.make_expert()
        self.labeler = PlanLabeler(self.config.label)
        self.noise = PlanNoise(self.config, self.seed) if self.config.noise_m > 0 else None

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
        if self.noise is not None:
            pts = (pts + self.noise.offsets(float(ego.t))).astype(np.float32)
        return OraclePlan(Trajectory(pts, c.step_s, float(ego.t)))
