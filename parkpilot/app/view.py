"""The follow view: a window onto the top-down scene that moves (and optionally turns) with the car.

TopDownRenderer.render() copies the whole scene image every call (tens of MB at a driving zoom), too
slow for 30+ fps, so this view crops the renderer's static `background` around the car first, draws the
moving parts on the small crop, and then rotates/zooms it in one cv2.warpAffine. Pure numpy/OpenCV:
used by the pygame app and by the headless video writer alike.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from parkpilot.geometry import Pose2, footprint, rect_corners
from parkpilot.types import Slot, VehicleParams
from parkpilot.viz.topdown import EGO, GROUND, TARGET, TopDownRenderer

TRAIL = (255, 200, 80)
PLAN = (255, 60, 220)                        # the predicted trajectory (BGR magenta)
PLAN_DIM = (150, 90, 140)
# The target outline's colours (BGR) are the only ones drawn with almost no red and a strong green, so
# that neither a person nor aids_bot.see_target mistakes the guide lines (yellow) or the green distance
# band for the slot: azure while driving, green once within the success bound, bright green accepted.
TARGET_IDLE = TARGET                         # (255, 230, 0)
TARGET_OK = (110, 235, 0)
TARGET_ACCEPT = (0, 255, 0)
COLLISION = (40, 40, 255)
ROUTE = (255, 150, 40)                       # the route to the target (BGR light blue)


class EpisodeLayer:
    """The static picture of one episode (scene + parked cars + target) for FollowView, made from a
    scene-only TopDownRenderer that is drawn once per session: a new episode costs one image copy and
    a few polygons instead of redrawing the whole scene (~0.5 s for the default lot)."""

    def __init__(self, base: TopDownRenderer, episode=None):
        self.frame = base.frame
        self.params = base.params
        img = base.background.copy()
        if episode is not None:
            f = base.frame
            lw = max(2, int(0.15 * f.s))
            for car in episode.parked:
                pts = _px(f, car.corners())
                cv2.fillPoly(img, [pts], car.color, cv2.LINE_AA, shift=2)
                cv2.polylines(img, [pts], True, (20, 20, 20), 1, cv2.LINE_AA, shift=2)
            cv2.polylines(img, [_px(f, episode.target.corners())], True, TARGET_IDLE, lw, cv2.LINE_AA, shift=2)
        self.background = img


def _px(frame, pts) -> np.ndarray:
    pts = np.asarray(pts, dtype=float).reshape(-1, 2)
    out = np.empty_like(pts)
    out[:, 0] = (pts[:, 0] - frame.x0) * frame.s
    out[:, 1] = (frame.y1 - pts[:, 1]) * frame.s
    return np.round(out * 4).astype(np.int32)


@dataclass
class ViewState:
    """What moves in the picture, for one frame."""

    ego: Pose2                                   # rear-axle pose to draw (ground truth in the sim)
    wheel_angle: float = 0.0                     # road-wheel angle, rad (front wheels drawn turned)
    brake: float = 0.0
    reverse: bool = False
    trail: np.ndarray | None = None              # (N, 2) driven path, world frame
    target: Slot | None = None
    target_state: str = "idle"                   # idle | success | accepted (colour of the slot outline)
    collision_xy: tuple[float, float] | None = None
    plan: np.ndarray | None = None               # (N, 2) the policy's predicted trajectory, world frame
    plan_engaged: bool = False                   # drawn bright while the autonomy drives, dim otherwise
    guides: object | None = None                 # aids.Guides in the ego frame (the predicted path)
    bands: list | None = None                    # aids.distance_bands(): (range, (n, 2) ego arc, colour)
    route: np.ndarray | None = None              # (N, 2) route still to drive, world frame


class FollowView:
    """`renderer`: a TopDownRenderer or anything with its `frame`, `background` and `params` (EpisodeLayer).
    Renders `size` (w, h) pixel views around the car. `heading_up`: the car points up the screen;
    otherwise north is up. `zoom` scales the renderer's px_per_m. The car sits at `anchor` (fractions of
    the view), a little below the middle so more of what lies ahead is visible."""

    def __init__(self, renderer, size: tuple[int, int], *, heading_up: bool = True,
                 zoom: float = 1.0, anchor: tuple[float, float] = (0.5, 0.6)):
        self.r = renderer
        self.params: VehicleParams = renderer.params
        self.size = size
        self.heading_up = heading_up
        self.zoom = zoom
        self.anchor = anchor

    @property
    def px_per_m(self) -> float:
        return self.r.frame.s * self.zoom

    def set_zoom(self, zoom: float) -> None:
        self.zoom = float(min(max(zoom, 0.25), 4.0))

    # --- helpers ------------------------------------------------------------------------------------
    def _to_px(self, pts: np.ndarray, ox: float, oy: float) -> np.ndarray:
        """World (N, 2) -> crop pixels with 2 fractional bits (cv2 shift=2)."""
        f = self.r.frame
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        out = np.empty_like(pts)
        out[:, 0] = (pts[:, 0] - f.x0) * f.s - ox
        out[:, 1] = (f.y1 - pts[:, 1]) * f.s - oy
        return np.round(out * 4).astype(np.int32)

    def _crop(self, cx: float, cy: float, side: int) -> tuple[np.ndarray, int, int]:
        bg = self.r.background
        x0, y0 = int(round(cx - side / 2)), int(round(cy - side / 2))
        sx0, sy0 = max(x0, 0), max(y0, 0)
        sx1, sy1 = min(x0 + side, bg.shape[1]), min(y0 + side, bg.shape[0])
        if sx0 == x0 and sy0 == y0 and sx1 == x0 + side and sy1 == y0 + side:
            return bg[sy0:sy1, sx0:sx1].copy(), x0, y0
        out = np.empty((side, side, 3), np.uint8)
        out[:] = GROUND
        if sx1 > sx0 and sy1 > sy0:
            out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = bg[sy0:sy1, sx0:sx1]
        return out, x0, y0

    # --- drawing ------------------------------------------------------------------------------------
    def render(self, state: ViewState) -> np.ndarray:
        w, h = self.size
        f = self.r.frame
        ego = state.ego
        ex, ey = (ego.x - f.x0) * f.s, (f.y1 - ego.y) * f.s
        # The crop must cover the rotated view wherever the anchor puts the car.
        reach = math.hypot(max(self.anchor[0], 1 - self.anchor[0]) * w, max(self.anchor[1], 1 - self.anchor[1]) * h)
        side = int(2 * reach / self.zoom) + 8
        img, ox, oy = self._crop(ex, ey, side)
        lw = max(1, int(round(0.08 * f.s)))

        guides = state.guides.to_world(ego) if state.guides is not None else None
        if guides is not None:
            self._draw_swept(img, guides, ox, oy)      # under the target: it must not hide the slot's lines
        if state.target is not None:
            color = {"success": TARGET_OK, "accepted": TARGET_ACCEPT}.get(state.target_state, TARGET_IDLE)
            cv2.polylines(img, [self._to_px(state.target.corners(), ox, oy)], True, color,
                          max(2, int(0.18 * f.s)), cv2.LINE_AA, shift=2)
        if state.trail is not None and len(state.trail) > 1:
            cv2.polylines(img, [self._to_px(state.trail, ox, oy)], False, TRAIL, lw, cv2.LINE_AA, shift=2)
        if state.route is not None and len(state.route) > 1:
            cv2.polylines(img, [self._to_px(state.route, ox, oy)], False, ROUTE, max(2, int(0.25 * f.s)),
                          cv2.LINE_AA, shift=2)
        if guides is not None:
            self._draw_guide_lines(img, guides, ox, oy, lw)
        self._draw_car(img, state, ox, oy)
        if state.bands:
            bw = max(3, int(round(0.18 * f.s)))
            for _r, arc, colour in state.bands:
                cv2.polylines(img, [self._to_px(ego.transform_points(arc), ox, oy)], False, colour, bw,
                              cv2.LINE_AA, shift=2)
        if state.plan is not None and len(state.plan) > 1:
            colour = PLAN if state.plan_engaged else PLAN_DIM
            px = self._to_px(np.asarray(state.plan, dtype=float), ox, oy)
            cv2.polylines(img, [px], False, colour, lw, cv2.LINE_AA, shift=2)
            for c in px:
                cv2.circle(img, (int(c[0]), int(c[1])), max(2, lw) * 4, colour, -1, cv2.LINE_AA, shift=2)
        if state.collision_xy is not None:
            c = self._to_px(np.array([state.collision_xy]), ox, oy)[0]
            cv2.circle(img, (int(c[0]), int(c[1])), int(0.9 * f.s * 4), COLLISION, max(2, lw), cv2.LINE_AA, shift=2)

        # Rotate about the car (heading up) and zoom, putting the car at the anchor.
        angle = 90.0 - math.degrees(ego.yaw) if self.heading_up else 0.0
        M = cv2.getRotationMatrix2D((ex - ox, ey - oy), angle, self.zoom)
        M[0, 2] += self.anchor[0] * w - (ex - ox)
        M[1, 2] += self.anchor[1] * h - (ey - oy)
        return cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=GROUND)

    def _draw_swept(self, img: np.ndarray, g, ox: float, oy: float) -> None:
        """The predicted path's swept footprint, translucent."""
        from parkpilot.app.aids import SWEPT
        if g.swept is not None and len(g.swept) > 2:
            pts = self._to_px(g.swept, ox, oy)
            x, y, w, h = cv2.boundingRect(pts >> 2)
            x0, y0 = max(x - 2, 0), max(y - 2, 0)
            x1, y1 = min(x + w + 2, img.shape[1]), min(y + h + 2, img.shape[0])
            if x1 > x0 and y1 > y0:
                roi = img[y0:y1, x0:x1]
                layer = roi.copy()
                cv2.fillPoly(layer, [pts - np.array([x0 * 4, y0 * 4], np.int32)], SWEPT, cv2.LINE_AA, shift=2)
                cv2.addWeighted(layer, 0.28, roi, 0.72, 0.0, dst=roi)

    def _draw_guide_lines(self, img: np.ndarray, g, ox: float, oy: float, lw: int) -> None:
        """The predicted path's lines: both body edges, both wheel tracks per axle and distance bars at
        1 / 2 / 3 m from the leading bumper."""
        from parkpilot.app.aids import BAND_GREEN, BAND_RED, BAND_YELLOW, EDGE, TRACK_FRONT, TRACK_REAR
        for line in g.edges:
            cv2.polylines(img, [self._to_px(line, ox, oy)], False, EDGE, lw + 1, cv2.LINE_AA, shift=2)
        for line in g.rear_tracks:
            cv2.polylines(img, [self._to_px(line, ox, oy)], False, TRACK_REAR, lw, cv2.LINE_AA, shift=2)
        for line in g.front_tracks:
            cv2.polylines(img, [self._to_px(line, ox, oy)], False, TRACK_FRONT, lw, cv2.LINE_AA, shift=2)
        for d, bar in g.marks:
            colour = BAND_RED if d <= 1.0 else (BAND_YELLOW if d <= 2.0 else BAND_GREEN)
            cv2.polylines(img, [self._to_px(bar, ox, oy)], False, colour, lw + 1, cv2.LINE_AA, shift=2)

    def _draw_car(self, img: np.ndarray, st: ViewState, ox: float, oy: float) -> None:
        p = self.params
        ego = st.ego
        body = footprint(ego, p.length, p.width, p.rear_overhang)
        cv2.fillPoly(img, [self._to_px(body, ox, oy)], EGO, cv2.LINE_AA, shift=2)
        cv2.polylines(img, [self._to_px(body, ox, oy)], True, (20, 20, 20), 1, cv2.LINE_AA, shift=2)
        # wheels, drawn over the body's edge so the front ones show the steering angle
        wl, ww = 0.7, 0.28
        wy = 0.5 * p.width - 0.5 * ww + 0.05
        for (x, y, yaw) in ((0.0, wy, 0.0), (0.0, -wy, 0.0), (p.wheelbase, wy, st.wheel_angle),
                            (p.wheelbase, -wy, st.wheel_angle)):
            wp = ego.compose(Pose2(x, y, yaw))
            cv2.fillPoly(img, [self._to_px(rect_corners(wp.x, wp.y, wp.yaw, wl, ww), ox, oy)], (25, 25, 25),
                         cv2.LINE_AA, shift=2)
        # windscreen (shows which end is the front at a glance)
        fo = p.wheelbase + p.front_overhang
        ws = [ego.compose(Pose2(fo - 1.5, 0.42 * p.width, 0)), ego.compose(Pose2(fo - 1.0, 0.38 * p.width, 0)),
              ego.compose(Pose2(fo - 1.0, -0.38 * p.width, 0)), ego.compose(Pose2(fo - 1.5, -0.42 * p.width, 0))]
        cv2.fillPoly(img, [self._to_px(np.array([q.xy for q in ws]), ox, oy)], (90, 60, 30), cv2.LINE_AA, shift=2)
        # rear lights: red when braking, white when reversing
        ro = -p.rear_overhang
        for side in (1, -1):
            a = ego.compose(Pose2(ro + 0.05, side * 0.45 * p.width, 0))
            b = ego.compose(Pose2(ro + 0.05, side * 0.25 * p.width, 0))
            if st.reverse:
                color = (255, 255, 255)
            elif st.brake > 0.05:
                color = (40, 40, 255)
            else:
                color = (30, 30, 110)
            cv2.polylines(img, [self._to_px(np.array([a.xy, b.xy]), ox, oy)], False, color,
                          max(2, int(0.15 * self.r.frame.s)), cv2.LINE_AA, shift=2)


def thumbnails(images: dict[str, np.ndarray], size: tuple[int, int]) -> dict[str, np.ndarray]:
    """Resize camera images (BGR) to `size` (w, h) thumbnails."""
    return {name: cv2.resize(img, size, interpolation=cv2.INTER_AREA) for name, img in images.items()}


def compose_frame(view: np.ndarray, cams: dict[str, np.ndarray], order: list[str], thumb: tuple[int, int],
                  lines: list[str] = ()) -> np.ndarray:
    """One video frame: the follow view with the camera thumbnails in a column on the right and a few
    lines of text on top (used by `replay --video`; the app draws its own HUD with pygame)."""
    h, w = view.shape[:2]
    tw, th = thumb
    col = np.full((h, tw + 8, 3), 25, np.uint8)
    y = 4
    for name in order:
        if y + th > h:
            break
        img = cams.get(name)
        if img is not None:
            if img.shape[1] != tw or img.shape[0] != th:
                img = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
            col[y:y + th, 4:4 + tw] = img
        cv2.putText(col, name, (8, y + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        y += th + 4
    out = np.concatenate([view, col], axis=1)
    for i, line in enumerate(lines):
        cv2.putText(out, line, (10, 22 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 2, cv2.LINE_AA)
        cv2.putText(out, line, (10, 22 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return out
