"""Perturbed demonstrations (DART-style; `parkpilot collect --expert --perturb SIGMA`).

A policy trained only on the expert's clean drives never sees the states it drifts into. So the
collection wraps the expert: in bursts (0.5-1.5 s, clean gaps of 2-5 s between) the command it hands
the supervisor is perturbed. Steering: the expert's wheel is held where it was when the burst began,
plus a bounded offset (a lapse), so the car really leaves the path; pedals: a bounded offset on
throttle minus brake. The expert keeps planning and tracking from the EKF's estimate as always, so once
the burst ends it recovers (and replans if the drift trips its limits).

Why hold the wheel: a plain additive steering offset is cancelled by the expert's MPC within a few
ticks (it sees the drift and steers against it): measured on seed 5 (short), the car came at most
0.17 m off the clean run's path at SIGMA 1 and 0.07 m at SIGMA 3, too close to teach recovery. The supervisor sits behind the wrapper unchanged: it clamps
the perturbed command to the vehicle's limits like any other, and its emergency stop still acts.

The label a perturbed state needs is the expert's plan from it, not the perturbed path that was driven:
every tick the wrapper attaches the expert's plan as a timed trajectory (plan_label.py) and the tick's
perturbation to its PlanStatus (`expert_plan`, a types.ExpertPlan), which the loop records on
/planning/expert_plan. With SIGMA 0 nothing is perturbed, and the plan is still recorded.

Bounded: per burst, each offset has a random sign and a magnitude uniform in [0.5, 1] x SIGMA x its
scale (`steer_rad`, `pedal`), blended in and out over `ramp_s` (the actuators are rate-limited anyway),
then clipped to the car's steering range and to pedals in [0, 1].
Seeded: one numpy Generator per episode, a child stream of the episode's seed (SeedSequence spawn
key), so the scene, start and sensor noise of a perturbed episode are those of the clean one.
Where not: no burst starts or continues while the expert has no plan, is on its final straight into
the slot, is within `min_goal_distance_m` of the slot centre or `min_stop_distance_m` (along the plan)
of its next cusp or its end, drives slower than `min_speed` (starting, stopping, creeping), or an
ultrasonic sensor reads closer than `min_range_m`: a shove there fails the 0.3 m / 1 deg acceptance
bound, overshoots a stop, or hits the car next to the slot.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from parkpilot.drivers.plan_label import PlanLabelConfig, PlanLabeler
from parkpilot.types import Command, EgoState, ExpertPlan, SensorBundle, VehicleParams

PERTURB_STREAM = 0x44415254         # "DART": the SeedSequence spawn key of the perturbation's stream


@dataclass(frozen=True)
class PerturbConfig:
    sigma: float = 0.0               # 0: no perturbation (the plan is recorded all the same)
    steer_rad: float = 3.0           # steering-wheel offset per unit sigma, rad (~11 deg at the road wheel)
    pedal: float = 0.15              # throttle-minus-brake offset per unit sigma
    burst_s: tuple[float, float] = (0.5, 1.5)
    gap_s: tuple[float, float] = (2.0, 5.0)
    ramp_s: float = 0.15
    min_speed: float = 0.4           # m/s
    min_goal_distance_m: float = 6.0
    min_stop_distance_m: float = 3.0
    min_range_m: float = 1.0
    label: PlanLabelConfig = PlanLabelConfig()

    def __post_init__(self):
        from parkpilot.errors import ConfigError
        if not (isinstance(self.sigma, (int, float)) and math.isfinite(self.sigma) and self.sigma >= 0):
            raise ConfigError(f"must be a finite number >= 0, got {self.sigma!r}", field="perturb")
        for name in ("burst_s", "gap_s"):
            lo, hi = getattr(self, name)
            if not (0 < lo <= hi and math.isfinite(hi)):
                raise ConfigError(f"expected (lo, hi) with 0 < lo <= hi, got {getattr(self, name)!r}", field=name)
            object.__setattr__(self, name, (float(lo), float(hi)))        # TOML gives a list


@dataclass
class _Burst:
    start: float
    end: float
    steer: float
    pedal: float


class PerturbedExpert:
    """The Driver the loop sees in place of the ExpertDriver (same name and role): the expert's command
    plus this tick's burst, and its plan_status plus the recorded plan (`expert_plan`)."""

    role = "autonomy"

    def __init__(self, expert, seed: int, config: PerturbConfig = PerturbConfig(),
                 params: VehicleParams | None = None):
        self.expert, self.config = expert, config
        self.name = expert.name
        self.params = params or expert.params
        self.rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(PERTURB_STREAM,)))
        self.labeler = PlanLabeler(config.label)
        self.burst: _Burst | None = None
        self.next_start: float | None = None
        self.bursts = 0                  # how many started
        self.perturbed_ticks = 0
        self._offsets = (0.0, 0.0)
        self._min_range = math.inf
        self._to_stop = math.inf         # along the plan to its next cusp or end (from plan_status)
        self._held: float | None = None  # the expert's steering when the burst began

    def __getattr__(self, name):         # done, plans, replans, ... : the expert's
        expert = self.__dict__.get("expert")
        if expert is None:               # before __init__ set it (copy, pickle): no such attribute
            raise AttributeError(name)
        return getattr(expert, name)

    # --- Driver protocol ----------------------------------------------------------------------------
    def act(self, ego: EgoState, bundle: SensorBundle | None = None) -> Command:
        cmd = self.expert.act(ego, bundle)
        self._offsets = (0.0, 0.0)
        if bundle is not None and bundle.ultrasonic:
            self._min_range = min(bundle.ultrasonic[-1].ranges, default=math.inf)
        if self.config.sigma <= 0 or ego is None:
            return cmd
        w, steer, pedal = self._schedule(ego)
        if w <= 0:
            self._held = None
            return cmd
        if self._held is None:
            self._held = cmd.steering_wheel_angle
        # blend from the expert's wheel to the held wheel plus the offset, and back at the end
        d_steer = w * (self._held + steer - cmd.steering_wheel_angle)
        self.perturbed_ticks += 1
        self._offsets = (d_steer, w * pedal)
        return perturb_command(cmd, d_steer, w * pedal, self.params)

    def plan_status(self, ego: EgoState):
        status = self.expert.plan_status(ego)
        plan = getattr(self.expert, "plan", None)
        if status is None or status.plan_t is None or plan is None:
            return status
        points = self.labeler.future(plan, ego)
        self._to_stop = self.labeler.to_stop
        record = ExpertPlan(float(ego.t), self.config.label.step_s, points, perturbed=self._offsets != (0.0, 0.0),
                            steer_offset=self._offsets[0], pedal_offset=self._offsets[1])
        return dataclasses.replace(status, expert_plan=record)

    # --- bursts ---------------------------------------------------------------------------------------
    def _eligible(self, ego: EgoState) -> bool:
        c, ex = self.config, self.expert
        if getattr(ex, "plan", None) is None or ex.done or getattr(ex, "failure", None) is not None:
            return False
        if ex.phase == "final" or abs(ego.v) < c.min_speed or self._min_range < c.min_range_m \
                or self._to_stop < c.min_stop_distance_m:
            return False
        goal = ex.target
        return math.hypot(ego.x - goal.x, ego.y - goal.y) >= c.min_goal_distance_m

    def _schedule(self, ego: EgoState) -> tuple[float, float, float]:
        """(window weight in [0, 1], steering offset, pedal offset) of this tick."""
        c, t = self.config, float(ego.t)
        if self.next_start is None:
            self.next_start = t + self._draw(c.gap_s)
        ok = self._eligible(ego)
        b = self.burst
        if b is not None and (t >= b.end or not ok):          # over, or into a place bursts stay out of
            self.burst, b = None, None
            self.next_start = t + self._draw(c.gap_s)
        if b is None and ok and t >= self.next_start:
            # draws in a fixed order: the same seed and the same ticks give the same bursts
            d = self._draw(c.burst_s)
            steer = self._signed() * c.sigma * c.steer_rad
            pedal = self._signed() * c.sigma * c.pedal
            b = self.burst = _Burst(t, t + d, steer, pedal)
            self.bursts += 1
        if b is None:
            return 0.0, 0.0, 0.0
        r = max(c.ramp_s, 1e-6)
        w = min(1.0, (t - b.start + 0.02) / r, (b.end - t) / r)
        return max(w, 0.0), b.steer, b.pedal

    def _draw(self, bounds: tuple[float, float]) -> float:
        return float(self.rng.uniform(*bounds))

    def _signed(self) -> float:
        return float(self.rng.choice((-1.0, 1.0)) * self.rng.uniform(0.5, 1.0))


def perturb_command(cmd: Command, steer: float, pedal: float, params: VehicleParams) -> Command:
    """`cmd` with `steer` added to its steering-wheel angle and `pedal` to throttle minus brake, clipped
    to the car's steering range and to pedals in [0, 1]; the gear is the expert's."""
    lim = params.max_steering_wheel_angle
    sw = float(np.clip(cmd.steering_wheel_angle + steer, -lim, lim))
    net = float(np.clip(cmd.throttle - cmd.brake + pedal, -1.0, 1.0))
    return Command(sw, max(net, 0.0), max(-net, 0.0), cmd.gear)
