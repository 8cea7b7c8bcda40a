"""The DAgger rollout driver (`parkpilot dagger`, issue 13): the policy drives, the expert labels.

A policy trained on the expert's clean drives never sees the states its own errors lead to; DAgger
(Ross et al. 2011) runs the policy, asks the expert what it would do in the states the policy reaches,
and trains on those labels. Here, every tick:

- both drivers act on the same estimate: the model through its PolicyDriver (planner + MPC), and the
  scripted expert, which keeps its plan and its tracker on the car's real states, so it replans when
  the car leaves its path (on cross-track or heading error or lost clearance, expert.py);
- a seeded mixing schedule decides whose command goes to the supervisor: per segment of `segment_s`,
  the expert with probability `beta`, the policy otherwise (beta = 1: the expert's own drive; beta = 0:
  the policy's). Segments, not ticks: a 50 Hz coin flip between two controllers only shakes the wheel;
- the label is the expert's plan from this tick's estimate as a timed trajectory (plan_label.py, the
  same label as perturbed demonstrations), recorded on /planning/expert_plan with `perturbed = true`
  when the command sent was not the expert's; /planning/trajectory carries the plan of whoever drove
  (the policy's own plan while it drives), the plan the supervisor sweeps for obstacles.

Labelling stops where the expert itself cannot plan: before its first plan (it waits for the EKF), after
a planning failure, and while the car is farther than `max_label_offset_m` from the expert's current
plan (its replans failed or ran out): those ticks get no label and are counted (`unlabelled_ticks`,
`summary()`), and the dataset gives such frames no loss (dataset.py). The expert replans up to
`max_replans` times per episode (its own default of 6 is for a car that follows it).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from parkpilot.drivers.plan_label import PlanLabelConfig, PlanLabeler
from parkpilot.errors import ConfigError, PlanningError
from parkpilot.types import Command, EgoState, ExpertPlan, SensorBundle

DAGGER_STREAM = 0x44414747          # "DAGG": the SeedSequence spawn key of the mixing schedule


@dataclass(frozen=True)
class DaggerConfig:
    beta: float = 0.0                # probability that a segment is the expert's (0: the policy drives)
    segment_s: float = 2.0           # who drives is drawn once per segment
    max_label_offset_m: float = 1.5  # farther than this from the expert's plan: no label
    max_replans: int = 60            # the expert's replans per episode
    label: PlanLabelConfig = PlanLabelConfig()

    def __post_init__(self):
        b = self.beta
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not 0.0 <= b <= 1.0:
            raise ConfigError(f"must be a number in [0, 1], got {b!r}", field="beta")
        for name in ("segment_s", "max_label_offset_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"must be finite and > 0, got {v!r}", field=name)
        if not (isinstance(self.max_replans, int) and self.max_replans >= 0):
            raise ConfigError(f"must be an integer >= 0, got {self.max_replans!r}", field="max_replans")


class DaggerDriver:
    """The Driver the loop sees: the command of whoever drives this segment, and a PlanStatus carrying
    the expert's label (`expert_plan`)."""

    name = "dagger"
    role = "autonomy"

    def __init__(self, expert, policy, seed: int, config: DaggerConfig = DaggerConfig()):
        self.expert, self.policy, self.config = expert, policy, config
        self.params = policy.params
        self.rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(DAGGER_STREAM,)))
        self.labeler = PlanLabeler(config.label)
        self.driving = "policy"          # who drives the current segment
        self.drove = "policy"            # whose command this tick sent
        self._segment_end = -math.inf
        self.expert_ticks = self.policy_ticks = 0
        self.labelled_ticks = self.unlabelled_ticks = 0
        self.segments = {"expert": 0, "policy": 0}
        self.expert_failure: str | None = None

    # --- Driver protocol ----------------------------------------------------------------------------
    def act(self, ego: EgoState, bundle: SensorBundle | None = None) -> Command:
        expert_cmd = None
        try:
            expert_cmd = self.expert.act(ego, bundle)
        except PlanningError as exc:     # the expert cannot plan from here: the policy drives on, unlabelled
            self.expert_failure = str(exc)
        policy_cmd = self.policy.act(ego, bundle)
        if ego is not None and ego.t >= self._segment_end - 1e-9:
            # one draw per segment whatever beta is: the same seed gives the same schedule
            self.driving = "expert" if float(self.rng.uniform()) < self.config.beta else "policy"
            self.segments[self.driving] += 1
            self._segment_end = ego.t + self.config.segment_s
        expert_can = expert_cmd is not None and self._expert_planning()
        self.drove = "expert" if self.driving == "expert" and expert_can else "policy"
        if self.drove == "expert":
            self.expert_ticks += 1
            return expert_cmd
        self.policy_ticks += 1
        return policy_cmd

    def plan_status(self, ego: EgoState):
        from parkpilot.loop import PlanStatus
        policy_status = self.policy.plan_status(ego)
        expert_status = self.expert.plan_status(ego) if self._expert_planning() else PlanStatus(None)
        status = expert_status if self.drove == "expert" else policy_status
        record = None
        if expert_status.plan_t is not None:
            points = self.labeler.future(self.expert.plan, ego)
            if self.labeler.offset_m <= self.config.max_label_offset_m:
                record = ExpertPlan(float(ego.t), self.config.label.step_s, points, perturbed=self.drove != "expert")
        if record is not None:
            self.labelled_ticks += 1
        elif self.expert.plan is not None or self.expert_failure is not None:
            self.unlabelled_ticks += 1   # after the expert's first plan: a state it could not label
        return dataclasses.replace(status, expert_plan=record)

    def _expert_planning(self) -> bool:
        return self.expert.plan is not None and self.expert.failure is None

    # --- the episode runner's view ------------------------------------------------------------------
    def summary(self) -> dict:
        ticks = self.expert_ticks + self.policy_ticks
        return {"beta": self.config.beta, "expert_ticks": self.expert_ticks, "policy_ticks": self.policy_ticks,
                "policy_share": round(self.policy_ticks / ticks, 4) if ticks else None,
                "segments": dict(self.segments), "labelled_ticks": self.labelled_ticks,
                "unlabelled_ticks": self.unlabelled_ticks, "expert_replans": self.expert.replans,
                "expert_replan_failures": self.expert.replan_failures, "expert_failure": self.expert_failure}
