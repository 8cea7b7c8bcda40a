"""A key bot that reverses into the target slot by the driving aids alone, as a person at the screen does.

What it may use is what the window shows, nothing of the simulator or of the episode:
- the follow view's pixels (read back from the window's surface): the target slot's outline, found by
  its colour, gives the slot's centre and axis relative to the car, which the heading-up view draws
  pointing up at a fixed place (`FollowView.anchor`) and scale (`px_per_m`: the guide lines' 1 m marks);
- the HUD's printed numbers, rounded as printed: speed, gear, steering command, the park-distance
  readings, the distance and heading error to the target, the outcome line ("SUCCESS ACCEPTED");
- the guide lines: the arc the view draws for a steering angle and gear (the bicycle model of
  `aids.predict_guides`); the bot turns the wheel until that arc runs through a point on the slot's centre
  line (or on the lane along the aisle), as a person lines the guide lines up with the slot.

The manoeuvre is the textbook reverse-in: drive along the aisle past the slot, keeping to its far side;
stop; select R; steer so that the guide lines' end lies on the slot's centre line (full lock at first,
straightening as the car comes in line); creep in and stop with the car's centre on the slot's; where
the HUD then says the car is off by more than the acceptance bound, pull forward along the slot and
reverse in again. Steering uses the latch mode's steps (coarse, and fine with Shift held).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from parkpilot.app.keyscript import KeyHands
from parkpilot.types import VehicleParams

COARSE_STEP_DEG = 30.0                 # KeyboardConfig.latch_step_deg (the app's latch mode)
FINE_STEP_DEG = 6.0                    # ... times fine_frac, with Shift held


@dataclass(frozen=True)
class SlotSighting:
    """The target outline as seen in the view, in the ego frame (rear axle, x forward, y left), m."""

    centre: np.ndarray                 # (2,)
    axis: np.ndarray                   # (2,) unit, along the slot's length (sign: see AidsParkingBot)
    length: float
    width: float
    state: str                         # idle | success | accepted (the outline's colour)
    pixels: int


def target_mask(rgb: np.ndarray) -> np.ndarray:
    """Pixels of the target outline: its three colours (view.TARGET_*) are the only ones drawn with
    almost no red and a strong green (RGB)."""
    return (rgb[..., 0] < 40) & (rgb[..., 1] > 200)


def _outline_points(rgb: np.ndarray, px_per_m: float, anchor: tuple[float, float]):
    """The target outline's pixels of a view image `rgb` (H, W, 3) in the ego frame (N, 2) m, their blue
    channel (the outline's colour says the judge's state), and whether the outline runs off the view."""
    vs, us = np.nonzero(target_mask(rgb))
    h, w = rgb.shape[:2]
    return _to_ego(us, vs, w, h, px_per_m, anchor), rgb[vs, us, 2], _clipped(us, vs, w, h)


def _clipped(us: np.ndarray, vs: np.ndarray, w: int, h: int) -> bool:
    return bool(len(us)) and bool((us.min() <= 1) | (vs.min() <= 1) | (us.max() >= w - 2) | (vs.max() >= h - 2))


def _to_ego(us: np.ndarray, vs: np.ndarray, w: int, h: int, px_per_m: float, anchor) -> np.ndarray:
    """Pixel columns / rows of a heading-up view (w x h, the rear axle at `anchor`) -> ego frame, m."""
    return np.stack([(anchor[1] * h - vs) / px_per_m, (anchor[0] * w - us) / px_per_m], axis=1)


def window_outline_points(app):
    """_outline_points of the app's view as it is on the window now, read in place (no copy of the
    window: this runs every frame), without the minimap's own small outline."""
    import pygame
    r = app.view_rect
    px = pygame.surfarray.pixels3d(app.screen)[r.left:r.right, r.top:r.bottom]     # (W, H, 3), a view
    try:
        us, vs = np.nonzero(target_mask(px))                                           # (column, row)
        blue = px[us, vs, 2].copy()
    finally:
        del px                                                                       # unlocks the window
    m = app.minimap_rect
    if m is not None:
        keep = ~((us >= m.left - r.left) & (us < m.right - r.left) & (vs >= m.top - r.top) & (vs < m.bottom - r.top))
        us, vs, blue = us[keep], vs[keep], blue[keep]
    return _to_ego(us, vs, r.w, r.h, app.view.px_per_m, app.view.anchor), blue, _clipped(us, vs, r.w, r.h)


def _state(blue: np.ndarray) -> str:
    med = float(np.median(blue))
    return "idle" if med > 200 else ("success" if med > 50 else "accepted")


def see_target(rgb: np.ndarray, px_per_m: float, anchor: tuple[float, float]) -> SlotSighting | None:
    """The target slot in a heading-up follow view `rgb` (H, W, 3) seen whole (the first sighting), or
    None if too little of it shows. The axis' sign is arbitrary (an outline has no front)."""
    return sight_outline(*_outline_points(rgb, px_per_m, anchor), px_per_m)


def sight_outline(pts: np.ndarray, blue: np.ndarray, clipped: bool, px_per_m: float) -> SlotSighting | None:
    """see_target from the outline's pixels (ego frame): None unless it lies wholly inside the view."""
    if len(pts) < 40 or clipped:
        return None
    (cx, cy), (a, b), ang = cv2.minAreaRect(pts.astype(np.float32))
    length, width = max(a, b), min(a, b)
    if width < 1.5 or length < 3.0:
        return None                    # partly hidden: no size to trust
    # The rectangle round the pixels is the outline's outer edge; the slot's lines run through the
    # middle of the drawn line, whose width is about its area over its length. The fit then sizes it.
    thick = len(pts) / px_per_m ** 2 / (2.0 * (a + b))
    th = math.radians(ang) if a >= b else math.radians(ang + 90.0)
    prior = SlotSighting(np.array([cx, cy]), np.array([math.cos(th), math.sin(th)]), float(length - thick),
                         float(width - thick), "idle", len(pts))
    return fit_outline(pts, blue, prior, fit_size=True)


def fit_outline(pts: np.ndarray, blue: np.ndarray, prior: SlotSighting, fit_size: bool = False
                ) -> SlotSighting | None:
    """The rectangle that the outline pixels `pts` lie on, from `prior`'s pose (and size, unless
    `fit_size`): a least-squares fit of centre and angle (and length and width) to the pixels'
    distances from the rectangle's edges. Parts of the outline hidden under the car or the guide lines
    just have no pixels; what shows is enough once the size is known."""
    from scipy.optimize import least_squares
    if len(pts) < 25:
        return None
    if len(pts) > 600:                 # plenty for a few parameters, and the fit runs every frame
        # A seeded random subset, not every k-th pixel: a stride through the rows of a nearly upright
        # line picks its left edge at the top and its right edge lower down, i.e. a tilted line.
        sel = np.random.default_rng(len(pts)).choice(len(pts), 600, replace=False)
        pts, blue = pts[sel], blue[sel]
    th0 = math.atan2(prior.axis[1], prior.axis[0])

    def residuals(q):
        hl, hw = (q[3] / 2, q[4] / 2) if fit_size else (prior.length / 2, prior.width / 2)
        c, s_ = math.cos(q[2]), math.sin(q[2])
        d = pts - q[:2]
        u = np.abs(d[:, 0] * c + d[:, 1] * s_) - hl
        v = np.abs(-d[:, 0] * s_ + d[:, 1] * c) - hw
        outside = np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0))
        return np.where((u < 0) & (v < 0), np.maximum(u, v), outside)

    q0 = np.array([prior.centre[0], prior.centre[1], th0] + ([prior.length, prior.width] if fit_size else []))
    # Robust by gating (pixels far from the prior's outline are something else) and then MINPACK's
    # Levenberg-Marquardt, which is several times faster here than a robust loss (this runs every frame).
    near = np.abs(residuals(q0)) < 0.3
    if near.sum() < 25:
        return None
    pts = pts[near]
    sol = least_squares(residuals, q0, method="lm", x_scale=[1.0, 1.0, 0.1] + [1.0, 1.0] * fit_size,
                        max_nfev=200)
    r = np.abs(sol.fun)
    if np.median(r) > 0.08 or abs(sol.x[2] - th0) > 0.5 or np.hypot(*(sol.x[:2] - q0[:2])) > 1.5:
        return None                    # the pixels are not this rectangle (or it jumped): don't trust it
    length, width = (float(sol.x[3]), float(sol.x[4])) if fit_size else (prior.length, prior.width)
    return SlotSighting(sol.x[:2].copy(), np.array([math.cos(sol.x[2]), math.sin(sol.x[2])]), length, width,
                        _state(blue), len(pts))


@dataclass(frozen=True)
class AidsBotConfig:
    lane_offset_m: float = 3.9         # rear axle this far out from the slot's mouth along the aisle
    setup_past_m: float = 4.3          # ... and this far past the slot's centre line before reversing
    lookahead_m: float = 2.6           # where on the slot's centre line the guide lines' end is put
    final_lookahead_m: float = 5.0     # the same once in the slot: mostly the heading, which matters most
    approach_speed: float = 1.4        # m/s along the aisle
    reverse_speed: float = 0.7         # m/s while turning in
    final_speed: float = 0.35          # m/s for the last metre
    stop_latency_s: float = 0.06       # Space: full brake; its stopping distance is v * this + v^2 / (2 a)
    stop_decel: float = 6.0
    accept_m: float = 0.25             # what the bot calls good enough (the bound: 0.3 m, 1 deg) ...
    accept_deg: float = 0.8
    corrections: int = 3               # ... else pull forward and reverse in again, at most this often
    pull_forward_m: float = 2.2
    deadband_deg: float = 3.0          # steering-wheel error left alone (half a fine step)
    wait_wheel_deg: float = 60.0       # in and near the slot, stand still while the wheel is this far off
    zoom_presses: int = 3              # the view zoomed in x1.25 per press before reversing
    min_rear_m: float = 0.35           # stop if the rear park-distance reading gets this short
    settle_frames: int = 12
    save: bool = True
    quit_after_save: bool = False


class AidsParkingBot:
    """Script hook for DriveApp.run (headless, lockstep). `log` keeps one line per phase change."""

    def __init__(self, params: VehicleParams | None = None, config: AidsBotConfig = AidsBotConfig()):
        self.params = params or VehicleParams()
        self.config = config
        self.phase = "look"
        self.hands = KeyHands()
        self.sw = 0.0                  # the latch target the bot has set, steering-wheel deg
        self.aisle_dir: float = 1.0    # which way along the aisle the car drives (+-1 x the axis' normal)
        self.sighting: SlotSighting | None = None
        self.corrections = 0
        self._pull_from = 0.0          # t_car where the last pull-forward started
        self.still = 0
        self.done = False
        self.log: list[str] = []

    @property
    def saved(self) -> bool:
        return self.hands.saved

    # --- what the screen shows ----------------------------------------------------------------------
    def observe(self, app) -> tuple[SlotSighting | None, object]:
        """The slot as the view shows it now, and the HUD's numbers. Once the whole outline has been seen,
        its size is known and each frame fits that rectangle to whatever part of the outline shows,
        starting from the last frame's fit (the car moves a few centimetres a frame)."""
        hud = app.hud_state()
        view = app.view
        if not view.heading_up:
            return None, hud
        pts, blue, clipped = window_outline_points(app)
        if self.sighting is not None:
            s = fit_outline(pts, blue, self.sighting)
        else:
            s = sight_outline(pts, blue, clipped, view.px_per_m)
        if s is not None:
            # The outline has no front or back: keep the axis pointing out of the slot, toward the aisle
            # (the side the car came from), continuous from frame to frame.
            a = s.axis
            ref = self.sighting.axis if self.sighting is not None else -s.centre
            if float(np.dot(a, ref)) < 0:
                a = -a
            s = replace(s, axis=a)
            self.sighting = s
        return s, hud

    # --- steering by the guide lines ---------------------------------------------------------------
    def steer_onto(self, point: np.ndarray) -> float:
        """Steering-wheel angle (deg) whose guide lines run through `point` (ego frame, ahead in D or
        behind in R): the rear axle's arc tangent to the car through the point, clipped to the lock. The
        guide lines are that arc (`predict_guides`: the same bicycle model), so this is what a person does
        with them: turn the wheel until the lines pass through the spot."""
        p = self.params
        kappa = 2.0 * float(point[1]) / max(float(point @ point), 1e-6)
        lock = math.degrees(p.max_steering_wheel_angle)
        return max(-lock, min(lock, math.degrees(math.atan(p.wheelbase * kappa)) * p.steering_ratio))

    def _steer_keys(self, want_deg: float) -> list[tuple[str, bool]]:
        """Key events that move the latch target from self.sw to near `want_deg`."""
        cfg = self.config
        lock = math.degrees(self.params.max_steering_wheel_angle)
        want = max(-lock, min(lock, want_deg))
        err = want - self.sw
        if abs(err) <= cfg.deadband_deg:
            return []
        ev: list[tuple[str, bool]] = []
        n = int(err / COARSE_STEP_DEG)
        for _ in range(abs(n)):
            k = "a" if n > 0 else "d"
            ev += [(k, True), (k, False)]
            self.sw = max(-lock, min(lock, self.sw + math.copysign(COARSE_STEP_DEG, n)))
        err = want - self.sw
        m = int(round(err / FINE_STEP_DEG))
        if m:
            ev.append(("left shift", True))
            for _ in range(abs(m)):
                k = "a" if m > 0 else "d"
                ev += [(k, True), (k, False)]
                self.sw = max(-lock, min(lock, self.sw + math.copysign(FINE_STEP_DEG, m)))
            ev.append(("left shift", False))
        return ev

    # --- one frame ------------------------------------------------------------------------------------
    def _set_phase(self, phase: str, why: str = "") -> None:
        self.log.append(f"{self.phase} -> {phase}{': ' + why if why else ''}")
        self.phase = phase
        self.still = 0

    def decide(self, s: SlotSighting | None, hud) -> tuple[set[str], list[tuple[str, bool]]]:
        """(pedal keys to hold, one-off key events) for this frame."""
        cfg, p = self.config, self.params
        speed = abs(round(hud.speed_kmh, 1)) / 3.6    # as printed
        stopped = speed < 0.05
        if self.phase == "done":
            return {"s"}, []
        if s is None:
            if self.phase == "look":
                return self._speed(set(), speed, 0.8), []          # creep on, wheel straight
            return {"space"}, []                       # lost sight of the slot: stop and wait
        a = s.axis
        n = np.array([-a[1], a[0]]) * self.aisle_dir
        mouth = s.centre + 0.5 * s.length * a
        goal = s.centre - p.center_offset * a          # rear axle with the car's centre on the slot's
        rear = np.zeros(2)
        t_car = float(np.dot(rear - goal, a))          # along the slot's centre line, 0 at the goal
        ev: list[tuple[str, bool]] = []

        if self.phase == "look":
            # Drive along the aisle on the side away from the slot; n points the way the car faces.
            if float(np.dot(np.array([-a[1], a[0]]), [1.0, 0.0])) < 0:
                self.aisle_dir = -1.0
                n = -n
            self._set_phase("approach", f"slot seen {np.linalg.norm(s.centre):.1f} m away")
        if self.phase == "approach":
            s_car = float(np.dot(rear - mouth, n))
            lane = mouth + cfg.lane_offset_m * a
            ahead = lane + (s_car + cfg.lookahead_m + 0.8) * n
            ev = self._steer_keys(self.steer_onto(ahead))
            left = cfg.setup_past_m - s_car
            if left <= self._stop_distance(speed):
                self._set_phase("stop_setup", f"{s_car:.2f} m past the slot's centre line")
                return {"space"}, ev
            return self._speed(set(), speed, cfg.approach_speed if left > 3.0 else 0.8), ev
        if self.phase in ("stop_setup", "stop_pulled"):
            if stopped:
                if self.phase == "stop_setup":
                    # Zoom in for the slot (the view's +): a pixel is 3 cm instead of 6, and the slot's
                    # lines give its heading to a tenth of a degree instead of half a degree.
                    ev += [("=", True), ("=", False)] * cfg.zoom_presses
                self._set_phase("shift_r")
            return {"space"}, ev
        if self.phase in ("shift_r", "shift_d"):
            gear = "R" if self.phase == "shift_r" else "D"
            if hud.gear == gear:
                if gear == "D":
                    self._pull_from = t_car
                self._set_phase("reverse" if gear == "R" else "pull")
            elif hud.gear_cmd != gear and stopped and self.still % 10 == 0:
                ev += [("g", True), ("g", False)]          # G is honoured at standstill only: again
            self.still += 1
            return {"space"}, ev
        if self.phase == "reverse":
            inside = t_car < 2.5
            ld = cfg.final_lookahead_m if inside else cfg.lookahead_m
            target = goal + (t_car - ld) * a
            ev = self._steer_keys(self.steer_onto(target))
            rear_m = hud.park_distances.get("rear", math.inf)
            if t_car <= self._stop_distance(speed) or rear_m < cfg.min_rear_m:
                self._set_phase("stop_in", f"{t_car:.2f} m to go, rear {rear_m:.2f} m")
                return {"space"}, ev
            if self._wheel_lags(hud):
                return {"space"}, ev
            want = cfg.final_speed if t_car < 1.0 else cfg.reverse_speed
            return self._speed(set(), speed, want), ev
        if self.phase == "stop_in":
            if not stopped:
                return {"space"}, ev
            self.still += 1
            if self.still < cfg.settle_frames:
                return {"space"}, ev
            dist, herr = round(hud.distance_m, 2), round(hud.heading_err_deg, 1)
            if (dist <= cfg.accept_m and herr <= cfg.accept_deg) or self.corrections >= cfg.corrections:
                self._set_phase("done", f"{dist:.2f} m, {herr:.1f} deg, {hud.outcome}")
                self.done = True
                return {"s"}, ev
            self.corrections += 1
            self._set_phase("shift_d", f"{dist:.2f} m, {herr:.1f} deg: pull forward")
            return {"space"}, ev
        if self.phase == "pull":
            target = goal + (t_car + cfg.lookahead_m) * a      # shorter: this is where the offset goes
            ev = self._steer_keys(self.steer_onto(target))
            if t_car - self._pull_from >= cfg.pull_forward_m - self._stop_distance(speed):
                self._set_phase("stop_pulled")
                return {"space"}, ev
            if self._wheel_lags(hud):
                return {"space"}, ev
            return self._speed(set(), speed, cfg.final_speed + 0.2), ev
        return {"space"}, ev

    def _wheel_lags(self, hud) -> bool:
        """The steering wheel (the HUD's command) is still far from where the keys put it: a careful
        driver waits for it rather than drive a curve they did not choose (stand-still steering)."""
        return abs(hud.steering_cmd_deg - self.sw) > self.config.wait_wheel_deg

    def _stop_distance(self, v: float) -> float:
        cfg = self.config
        return v * cfg.stop_latency_s + v * v / (2.0 * cfg.stop_decel)

    def _speed(self, keys: set[str], speed: float, want: float) -> set[str]:
        """W below the speed wanted (at standstill W is what releases the auto hold), S above it;
        in between the car creeps (an automatic's idle creep is about 1.2 m/s)."""
        if speed > want + 0.08:
            return keys | {"s"}
        if speed < want - 0.15:
            return keys | {"w"}
        return keys

    def __call__(self, app, frame: int) -> None:
        """Script hook for DriveApp.run: look, decide, post the key changes for this frame."""
        if self.saved:
            if self.config.quit_after_save:
                self.hands.close_window()
            return
        if app.session.state != "driving" or frame < 2:
            return
        want, presses = self.decide(*self.observe(app))
        self.hands.hold(want, presses)
        if self.done:
            self.still += 1
            if self.still >= self.config.settle_frames and self.config.save:
                self.hands.save()
