"""Longitudinal layer: desired acceleration -> throttle / brake, the way a car's calibration does it.

The powertrain is described by two tables over (speed in the gear's direction, pedal), built once from
VehicleParams with the documented pedal map (the same map the simulator integrates; a test checks the
two agree so they can't drift apart, and control never imports sim):

    drive(s, u)  = u * max_accel * clip(1 - s / v_top) + creep_accel * clip(1 - s / creep_speed)
    resist(s, b) = b * max_decel + rolling_resistance + drag_coeff * s^2

and the steady-state acceleration along the gear's direction is accel(s, p) = drive(s, p+) - resist(s, p-)
with one pedal axis p in [-1, 1] (negative = brake). Drive torque reaches the wheels through a first-order
lag (throttle_tau); brakes act at once. So throttle is chosen for the acceleration wanted one lag ahead,
and brake for what is wanted now given the drive torque still in the driveline (tracked by a small model
of the lag fed with the throttle we commanded). In D/R the car creeps at idle: holding still takes brake.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parkpilot.types import Gear, VehicleParams

STANDSTILL_SPEED = 0.05   # m/s: the car counts as stopped below this (same value as the simulator's)


@dataclass(frozen=True)
class LongitudinalConfig:
    speed_step: float = 0.1          # m/s between table rows (1.5 m/s creep fade lands on a row)
    pedal_step: float = 0.05         # pedal resolution of the table columns
    hold_brake: float = 0.3          # brake that holds the car at standstill: 2.4 m/s^2 >> 0.6 creep
    lag_compensation: bool = True    # throttle for the acceleration wanted one powertrain lag ahead
    standstill_speed: float = STANDSTILL_SPEED


@dataclass(frozen=True)
class PedalTable:
    """Calibration for one gear direction. Rows: speed along the gear's direction (>= 0); columns:
    pedal fraction. `drive` and `resist` are accelerations (m/s^2) along that direction."""

    speeds: np.ndarray        # (S,)
    pedals: np.ndarray        # (P,) 0..1
    drive: np.ndarray         # (S, P) drive(s, throttle)
    resist: np.ndarray        # (S, P) resist(s, brake), >= 0

    def _row(self, table: np.ndarray, s: float) -> np.ndarray:
        """Linear interpolation between the two rows around speed s (clamped to the table)."""
        s = min(max(s, self.speeds[0]), self.speeds[-1])
        i = min(int(np.searchsorted(self.speeds, s, side="right")) - 1, len(self.speeds) - 2)
        w = (s - self.speeds[i]) / (self.speeds[i + 1] - self.speeds[i])
        return table[i] * (1.0 - w) + table[i + 1] * w

    def drive_at(self, s: float, throttle: float) -> float:
        return float(np.interp(throttle, self.pedals, self._row(self.drive, s)))

    def resist_at(self, s: float, brake: float) -> float:
        return float(np.interp(brake, self.pedals, self._row(self.resist, s)))

    def accel(self, s: float, pedal: float) -> float:
        """Steady-state acceleration along the gear's direction; pedal in [-1, 1], negative = brake."""
        return self.drive_at(s, max(pedal, 0.0)) - self.resist_at(s, max(-pedal, 0.0))

    def throttle_for(self, s: float, drive: float) -> float:
        """Smallest throttle giving at least `drive` (clamped to [0, 1])."""
        row = self._row(self.drive, s)
        if drive <= row[0]:
            return 0.0
        if row[-1] - row[0] < 1e-9:      # at the gear's top speed the engine gives nothing more
            return 0.0
        return float(np.interp(drive, row, self.pedals))

    def brake_for(self, s: float, resist: float) -> float:
        row = self._row(self.resist, s)
        return float(np.interp(resist, row, self.pedals))


def build_pedal_table(params: VehicleParams, direction: int, config: LongitudinalConfig) -> PedalTable:
    """Tabulate the pedal map for D (direction +1) or R (-1) from the vehicle parameters."""
    p = params
    v_top = p.max_speed_forward if direction > 0 else p.max_speed_reverse
    n_s = int(math.ceil(v_top / config.speed_step)) + 1
    speeds = np.linspace(0.0, (n_s - 1) * config.speed_step, n_s)
    n_p = int(round(1.0 / config.pedal_step)) + 1
    pedals = np.linspace(0.0, 1.0, n_p)
    fade = np.clip(1.0 - speeds / v_top, 0.0, 1.0)[:, None]
    creep = p.creep_accel * np.clip(1.0 - speeds / p.creep_speed, 0.0, 1.0)[:, None]
    drive = pedals[None, :] * p.max_accel * fade + creep
    resist = pedals[None, :] * p.max_decel + p.rolling_resistance + p.drag_coeff * speeds[:, None] ** 2
    return PedalTable(speeds, pedals, drive, resist)


class LongitudinalMap:
    """Desired signed acceleration (along the car's x) at the current speed and gear -> throttle, brake.

    Stateful only through the model of the powertrain lag: call one of `pedals`, `hold` or `brake_full`
    every control tick, so it knows what throttle was last applied.
    """

    def __init__(self, params: VehicleParams | None = None, config: LongitudinalConfig | None = None):
        self.p = params or VehicleParams()
        self.cfg = config or LongitudinalConfig()
        self.tables = {1: build_pedal_table(self.p, 1, self.cfg), -1: build_pedal_table(self.p, -1, self.cfg)}
        self._drive = 0.0            # estimated lagged drive acceleration along the gear's direction
        self._gear: Gear | None = None

    # --- steady state (no lag): the calibration table and its inverse -------------------------------

    def accel(self, v: float, throttle: float, brake: float, gear: Gear) -> float:
        """Steady-state signed acceleration of a car moving at v (in the gear's direction)."""
        d = gear.direction
        if d == 0:
            return 0.0
        t = self.tables[d]
        return d * (t.drive_at(max(d * v, 0.0), throttle) - t.resist_at(max(d * v, 0.0), brake))

    def steady_pedals(self, a_des: float, v: float, gear: Gear) -> tuple[float, float]:
        """Throttle and brake that give `a_des` once the powertrain has settled."""
        d = gear.direction
        if d == 0:
            return 0.0, self.cfg.hold_brake
        t = self.tables[d]
        s = d * v
        if s < -self.cfg.standstill_speed:          # rolling against the gear: stop first
            return 0.0, 1.0
        s = max(s, 0.0)
        a = d * a_des
        if s < self.cfg.standstill_speed and a <= 0.0:
            return 0.0, self.cfg.hold_brake
        u = t.throttle_for(s, a + t.resist_at(s, 0.0))
        if u > 0.0:
            return u, 0.0
        return 0.0, t.brake_for(s, t.drive_at(s, 0.0) - a)

    # --- per tick, with the powertrain lag ------------------------------------------------------------

    def pedals(self, a_des: float, v: float, gear: Gear, dt: float,
               a_ahead: float | None = None) -> tuple[float, float]:
        """Pedals for this tick of length dt. `a_des`: acceleration wanted over this tick; `a_ahead`:
        wanted one powertrain lag (throttle_tau) from now, the throttle's target (lag compensation)."""
        d = gear.direction
        self._sync(gear)
        if d == 0:
            return self._apply(0.0, self.cfg.hold_brake, v, gear, dt)
        t = self.tables[d]
        s = d * v
        if s < -self.cfg.standstill_speed:
            return self._apply(0.0, 1.0, v, gear, dt)
        s = max(s, 0.0)
        a_now = d * a_des
        a_later = d * (a_ahead if (a_ahead is not None and self.cfg.lag_compensation) else a_des)
        hold = s < self.cfg.standstill_speed and a_now <= 0.0
        u = 0.0 if hold else t.throttle_for(s, a_later + t.resist_at(s, 0.0))
        b = self._brake_needed(t, s, u, a_now, dt)
        if b > 0.0 and u > 0.0:     # never press both: drop throttle, the brake covers the rest
            u = 0.0
            b = self._brake_needed(t, s, u, a_now, dt)
        if hold:
            b = max(b, self.cfg.hold_brake)
        return self._apply(u, b, v, gear, dt)

    def hold(self, v: float, gear: Gear, dt: float, brake: float | None = None) -> tuple[float, float]:
        """Stand still (or stop): no throttle, the hold brake."""
        self._sync(gear)
        return self._apply(0.0, self.cfg.hold_brake if brake is None else brake, v, gear, dt)

    def brake_full(self, v: float, gear: Gear, dt: float) -> tuple[float, float]:
        self._sync(gear)
        return self._apply(0.0, 1.0, v, gear, dt)

    def reset(self) -> None:
        self._drive = 0.0
        self._gear = None

    # --- internals -------------------------------------------------------------------------------------

    def _alpha(self, dt: float) -> float:
        return 1.0 - math.exp(-max(dt, 0.0) / self.p.throttle_tau)

    def _brake_needed(self, t: PedalTable, s: float, u: float, a_now: float, dt: float) -> float:
        # Drive over the coming tick: the lag model's mean between now and the end of the tick.
        target = t.drive_at(s, u)
        nxt = self._drive + (target - self._drive) * self._alpha(dt)
        drive_mid = 0.5 * (self._drive + nxt) if self.cfg.lag_compensation else target
        excess = drive_mid - a_now                  # what brake + resistance must take away
        if excess <= t.resist_at(s, 0.0):
            return 0.0
        return min(t.brake_for(s, excess), 1.0)

    def _sync(self, gear: Gear) -> None:
        if gear != self._gear:                      # a shift resets the driveline (as on the car)
            self._drive = 0.0
            self._gear = gear

    def _apply(self, u: float, b: float, v: float, gear: Gear, dt: float) -> tuple[float, float]:
        d = gear.direction
        if d != 0:
            target = self.tables[d].drive_at(max(d * v, 0.0), u)
            self._drive += (target - self._drive) * self._alpha(dt)
        else:
            self._drive = 0.0
        return float(min(max(u, 0.0), 1.0)), float(min(max(b, 0.0), 1.0))
