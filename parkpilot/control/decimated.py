"""A PathTracker that solves the MPC at a lower rate than it acts (for faster-than-real-time collection)."""
from __future__ import annotations

import math

from parkpilot.types import Command, EgoState


class DecimatedTracker:
    """PathTracker that solves the MPC at most every `solve_period` s and, between solves, acts on the
    last solved plan (a 3 s trajectory in time, so it is good for a few control ticks). The follower's
    logic (progress, stops, shifts, the end) still runs every tick. Solving at 10 Hz instead of 50 Hz
    is what lets headless collection run well faster than real time.

    It lives beside MpcController because it uses the controller's plan (`_plan`, `_from_plan`); the
    `hasattr` check makes it fall back to solving every tick should those change."""

    def __init__(self, tracker, solve_period: float):
        self.tracker = tracker
        self.solve_period = solve_period
        self._t_solve = -math.inf
        self._last_kind = ""
        mpc = tracker.mpc
        self._ok = all(hasattr(mpc, a) for a in ("_plan", "_plan_valid", "_from_plan", "_period",
                                                    "_remember", "solved_this_tick"))

    def set_path(self, xy, speeds, directions=None) -> None:
        self.tracker.set_path(xy, speeds, directions)
        self._t_solve = -math.inf
        self._last_kind = ""

    def step(self, ego: EgoState) -> Command:
        tr = self.tracker
        if not self._ok:
            return tr.step(ego)
        mpc = tr.mpc
        fol = tr.follower
        fresh = (mpc._plan_valid and mpc._plan is not None
                 and 0.0 <= ego.t - self._t_solve < self.solve_period - 1e-6)
        # Far from the end of the segment the follower's bookkeeping can wait for the next solve too
        # (its projection window covers the distance driven meanwhile); near a stop it runs every tick.
        if (fresh and self._last_kind == "track"
                and fol.remaining > abs(ego.v) * 2.0 * self.solve_period + 0.5):
            return self._reuse(ego, mpc)
        d = fol.tick(ego)
        self._last_kind = d.kind
        if d.kind == "track" and fresh:
            mpc.last_directive = d
            return self._reuse(ego, mpc)
        cmd = mpc.execute(ego, d)
        if mpc.solved_this_tick:
            self._t_solve = ego.t
        return cmd

    def _reuse(self, ego: EgoState, mpc) -> Command:
        mpc._remember(ego)
        period = mpc._period(ego)
        mpc.solved_this_tick = False
        mpc.last_status = "reused"
        return mpc._from_plan(ego, mpc._plan, period)

    @property
    def done(self) -> bool:
        return self.tracker.done

    @property
    def progress(self) -> float:
        return self.tracker.progress

    @property
    def cross_track_error(self) -> float:
        return self.tracker.cross_track_error

    def __getattr__(self, name):
        return getattr(self.tracker, name)
