"""Scripted key input for the drive app: timed key sequences and a parking "key bot".

Both produce pygame key events and post them to the event queue, so the app cannot tell them from a
person at the keyboard (tests, benchmarks and demos drive the real app loop this way).

- KeyScript: a list of (frame, key name, down) posted at those frames.
- ParkingKeyBot: watches the simulated car (ground truth: it stands in for a person who sees the lot)
  and presses W/S/A/D/Enter to follow a simple path — along the aisle, one arc, straight into the
  target slot, nose in — then saves the episode. It needs a free path (e.g. occupancy 0) and a start
  that is far enough from the slot along the aisle; `feasible()` says whether an episode qualifies.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parkpilot.geometry import Pose2
from parkpilot.types import VehicleParams


def post_key(name: str, down: bool) -> None:
    import pygame
    code = pygame.key.key_code(name)
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN if down else pygame.KEYUP, key=code, mod=0,
                                         unicode="", scancode=0))


class KeyHands:
    """A bot's hands on the keyboard: it says which keys it wants held each frame (and any presses), and
    only the changes are posted; `save()` lets go of everything and presses Enter; after that
    `close_window()` posts the window's QUIT once (DriveApp.run then ends)."""

    def __init__(self):
        self.held: set[str] = set()
        self.saved = False
        self._quit_posted = False

    def hold(self, want: set[str], presses: list[tuple[str, bool]] = ()) -> None:
        for k in sorted(self.held - want):
            post_key(k, False)
        for k, down in presses:
            post_key(k, down)
        for k in sorted(want - self.held):
            post_key(k, True)
        self.held = set(want)

    def save(self) -> None:
        self.hold(set())
        post_key("return", True)
        post_key("return", False)
        self.saved = True

    def close_window(self) -> None:
        if not self._quit_posted:
            import pygame
            pygame.event.post(pygame.event.Event(pygame.QUIT))
            self._quit_posted = True


class KeyScript:
    """Post `events` = [(frame, key, down), ...] at the start of those frames."""

    def __init__(self, events: list[tuple[int, str, bool]]):
        self.events = sorted(events, key=lambda e: e[0])
        self._i = 0

    def __call__(self, app, frame: int) -> None:
        while self._i < len(self.events) and self.events[self._i][0] <= frame:
            _, key, down = self.events[self._i]
            post_key(key, down)
            self._i += 1

    @staticmethod
    def hold(key: str, start: int, frames: int) -> list[tuple[int, str, bool]]:
        return [(start, key, True), (start + frames, key, False)]


@dataclass(frozen=True)
class BotConfig:
    turn_radius: float = 4.4             # rear-axle radius of the arc into the slot, m (lock: 4.0)
    lookahead: float = 2.2               # pure-pursuit lookahead, m
    steer_deadband_deg: float = 12.0     # steering-wheel error tolerated before pressing A/D
    stop_margin_m: float = 0.12          # brake this far before the goal (plus the stopping distance)
    settle_frames: int = 15              # stand still this long before saving
    save: bool = True                    # press Enter once parked
    quit_after_save: bool = False        # then close the window (ends DriveApp.run)


class ParkingKeyBot:
    def __init__(self, scene, episode, params: VehicleParams | None = None, config: BotConfig = BotConfig()):
        self.params = params or VehicleParams()
        self.config = config
        self.episode = episode
        self.path, self.goal = self._plan(episode)
        self._s = 0.0                    # progress along the path (arc length)
        self._cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.path, axis=0), axis=1))])
        self._goal_s = float(self._cum[self._goal_index])
        self.hands = KeyHands()
        self.done = False
        self._still = 0

    @property
    def saved(self) -> bool:
        return self.hands.saved

    # --- planning -------------------------------------------------------------------------------------
    def _plan(self, ep):
        p, cfg = self.params, self.config
        start, slot = ep.start, ep.target
        u = np.array([math.cos(start.yaw), math.sin(start.yaw)])
        n = np.array([math.cos(slot.yaw), math.sin(slot.yaw)])
        c = np.array([slot.x, slot.y])
        s0 = np.array([start.x, start.y])
        # X: where the start heading line meets the slot's axis line (c - n * t)
        a = np.column_stack([u, n])
        along, _ = np.linalg.solve(a, c - s0)
        x = s0 + along * u
        r = cfg.turn_radius
        goal = c - p.center_offset * n
        self._feasible = bool(along >= r + 1.0 and float(np.dot(goal - x, n)) >= r + 0.2
                              and abs(float(np.dot(u, n))) < 0.2)
        pts = [s0 + u * t for t in np.arange(0.0, max(along - r, 0.0), 0.25)]
        a0 = x - r * u                               # arc from a0 (tangent u) to x + r n (tangent n)
        centre = a0 + r * n
        th0 = math.atan2(a0[1] - centre[1], a0[0] - centre[0])
        turn = math.copysign(math.pi / 2, float(u[0] * n[1] - u[1] * n[0]))
        for k in range(1, 21):
            th = th0 + turn * k / 20
            pts.append(centre + r * np.array([math.cos(th), math.sin(th)]))
        b = x + r * n
        d_goal = float(np.dot(goal - b, n))
        for t in np.arange(0.25, d_goal + 0.01, 0.25):
            pts.append(b + n * t)
        pts.append(goal)
        self._goal_index = len(pts) - 1
        for t in np.arange(0.5, 4.0, 0.5):           # beyond the goal, for the lookahead
            pts.append(goal + n * t)
        return np.asarray(pts), Pose2(float(goal[0]), float(goal[1]), slot.yaw)

    def feasible(self) -> bool:
        return self._feasible

    # --- acting ---------------------------------------------------------------------------------------
    def desired_keys(self, truth, steering_cmd: float) -> set[str]:
        """Keys to hold now, from the car's true state and the current steering-wheel command."""
        cfg, p = self.config, self.params
        pos = np.array([truth.x, truth.y])
        # progress: nearest path point not behind the last progress
        lo = int(np.searchsorted(self._cum, self._s - 0.5))
        hi = int(np.searchsorted(self._cum, self._s + 3.0)) + 1
        seg = self.path[lo:hi]
        i = lo + int(np.argmin(np.linalg.norm(seg - pos, axis=1)))
        self._s = max(self._s, float(self._cum[i]))
        remaining = self._goal_s - self._s
        ahead = pos - self.goal.xy
        along = float(np.dot(ahead, [math.cos(self.goal.yaw), math.sin(self.goal.yaw)]))
        if remaining < 1.0:
            remaining = -along                        # in the slot: exact distance to the goal line
        target_s = self._s + cfg.lookahead
        j = min(int(np.searchsorted(self._cum, target_s)), len(self.path) - 1)
        tx, ty = self.path[j]
        alpha = math.atan2(ty - truth.y, tx - truth.x) - truth.yaw
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        ld = max(math.hypot(tx - truth.x, ty - truth.y), 0.5)
        delta = math.atan2(2.0 * p.wheelbase * math.sin(alpha), ld)
        want_sw = max(-p.max_steering_wheel_angle, min(p.max_steering_wheel_angle, delta * p.steering_ratio))
        keys: set[str] = set()
        if self.done:
            keys.add("s")
            return keys
        err = math.degrees(want_sw - steering_cmd)
        if err > cfg.steer_deadband_deg:
            keys.add("a")
        elif err < -cfg.steer_deadband_deg:
            keys.add("d")
        v = abs(truth.v)
        stop_dist = v * v / (2 * 5.0) + cfg.stop_margin_m + v * 0.08
        if remaining <= stop_dist:
            self.done = True
            keys = {"s"}
        elif v < 0.3:
            keys.add("w")
        return keys

    def __call__(self, app, frame: int) -> None:
        """Script hook for DriveApp.run: post the key changes for this frame."""
        s = app.session
        if self.saved:
            if self.config.quit_after_save:
                self.hands.close_window()
            return
        if s.state != "driving":
            return
        truth = s.vehicle.truth()
        self.hands.hold(self.desired_keys(truth, s.driver.steering))
        if self.done and abs(truth.v) < 0.01:
            self._still += 1
            if self._still >= self.config.settle_frames and self.config.save:
                self.hands.save()


def find_parking_seed(scene, episode_config, params: VehicleParams | None = None, seeds=range(200),
                      config: BotConfig = BotConfig()) -> int:
    """First seed whose episode the ParkingKeyBot can drive (deterministic for a scene and config)."""
    from parkpilot.episode import sample_episode
    for seed in seeds:
        ep = sample_episode(scene, seed, episode_config, params or VehicleParams())
        if ParkingKeyBot(scene, ep, params, config).feasible():
            return seed
    raise ValueError("no seed in range gives an episode the key bot can park")
