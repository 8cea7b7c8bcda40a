"""Top-down view of a scene: lot, slots (target highlighted), parked cars, ego footprint, and overlays
(trajectories, driven paths). Draws with OpenCV into a BGR numpy image, so it works headless and the
pygame app only blits the result."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from parkpilot.episode import Episode
from parkpilot.geometry import Pose2, footprint
from parkpilot.scene import Scene
from parkpilot.types import VehicleParams

GROUND = (40, 90, 50)          # grass around everything
ASPHALT = (70, 70, 70)
LOT = (85, 85, 85)
MARKING = (235, 235, 235)
TARGET = (255, 230, 0)         # azure, a colour of its own (app.view: the target outline's colours)
EGO = (230, 140, 30)
WALL = (200, 200, 200)


@dataclass(frozen=True)
class TopDownConfig:
    px_per_m: float = 8.0
    margin_m: float = 4.0
    region: tuple[float, float, float, float] | None = None   # (xmin, ymin, xmax, ymax); None = whole scene


@dataclass
class Overlay:
    points: np.ndarray             # (N, 2) world frame
    color: tuple[int, int, int] = (0, 0, 255)
    thickness: int = 2
    closed: bool = False
    dots: bool = False             # draw points instead of a line (e.g. predicted waypoints)


@dataclass
class _Frame:
    x0: float
    y1: float
    s: float
    size: tuple[int, int]          # (width, height)

    def px(self, pts: np.ndarray) -> np.ndarray:
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        out = np.empty_like(pts)
        out[:, 0] = (pts[:, 0] - self.x0) * self.s
        out[:, 1] = (self.y1 - pts[:, 1]) * self.s
        return np.round(out * 4).astype(np.int32)    # 2 fractional bits for cv2's shift=2


class TopDownRenderer:
    """Renders the static layer once; each frame copies it (or a crop) and draws the moving parts."""

    def __init__(self, scene: Scene, episode: Episode | None = None, params: VehicleParams | None = None,
                 config: TopDownConfig = TopDownConfig()):
        self.scene, self.episode = scene, episode
        self.params = params or VehicleParams()
        self.config = config
        xmin, ymin, xmax, ymax = config.region or scene.bounds()
        m = config.margin_m
        s = config.px_per_m
        self.frame = _Frame(xmin - m, ymax + m, s,
                            (int(math.ceil((xmax - xmin + 2 * m) * s)), int(math.ceil((ymax - ymin + 2 * m) * s))))
        self.background = self._draw_static()

    # --- static layer -------------------------------------------------------------------------------
    def _poly(self, img, pts, color, thickness=-1, closed=True):
        p = self.frame.px(pts)
        if thickness < 0:
            cv2.fillPoly(img, [p], color, lineType=cv2.LINE_AA, shift=2)
        else:
            cv2.polylines(img, [p], closed, color, thickness, lineType=cv2.LINE_AA, shift=2)

    def _arrows(self, img, line, every_m: float = 10.0, length_m: float = 2.5) -> None:
        """Direction arrows along a one-way centre-line (painted on the ground, as in a real lot)."""
        s = 0.5 * every_m
        while s + length_m <= line.length:
            a, b = line.interpolate(s), line.interpolate(s + length_m)
            p = self.frame.px(np.array([[a.x, a.y], [b.x, b.y]]))
            cv2.arrowedLine(img, tuple(int(v) for v in p[0]), tuple(int(v) for v in p[1]), MARKING,
                            max(1, int(round(0.15 * self.frame.s))), cv2.LINE_AA, 2, 0.4)
            s += every_m

    def _draw_static(self) -> np.ndarray:
        sc, f = self.scene, self.frame
        img = np.empty((f.size[1], f.size[0], 3), np.uint8)
        img[:] = GROUND
        for r in sc.roads:
            self._poly(img, np.asarray(r.area.exterior.coords), ASPHALT)
        self._poly(img, sc.boundary, LOT)
        for r in sc.roads:
            self._poly(img, r.points, (0, 190, 230), 1, closed=False)     # centre-line
        lw = max(1, int(round(sc.marking_width * f.s)))
        rows = {r.name: r for r in sc.rows}
        for slot in sc.slots:
            row = rows[slot.row]
            if row.markings == "lines" and getattr(row, "layout", "perpendicular") == "perpendicular":
                c = slot.corners()     # front-left, rear-left, rear-right, front-right (front = deep end)
                self._poly(img, c[[1, 0, 3, 2]], MARKING, lw, closed=False)
            elif row.markings == "lines":   # angled, parallel: open on the side it is entered from
                for edge in sc.marking_lines(slot):
                    self._poly(img, edge, MARKING, lw, closed=False)
        for lane in (*sc.aisles, *sc.roads):
            if getattr(lane, "one_way", False):
                self._arrows(img, lane.line)
        for isl in sc.islands:
            self._poly(img, isl.polygon, (60, 130, 60))
        for p in sc.pillars:
            self._poly(img, p.corners(), (120, 120, 130))
        for line in sc.wall_lines():
            self._poly(img, line, WALL, max(2, int(0.25 * f.s)), closed=False)
        for line in sc.curb_lines():
            self._poly(img, line, (160, 160, 160), 1, closed=False)
        if self.episode is not None:
            for car in self.episode.parked:
                self._poly(img, car.corners(), car.color)
                self._poly(img, car.corners(), (20, 20, 20), 1)
            self._poly(img, self.episode.target.corners(), TARGET, max(2, int(0.15 * f.s)))
        return img

    # --- per frame ----------------------------------------------------------------------------------
    def render(self, ego: Pose2 | None = None, overlays: list[Overlay] = (), *,
               center: tuple[float, float] | None = None, view_m: tuple[float, float] | None = None,
               ghosts: list[Pose2] = ()) -> np.ndarray:
        """The scene with the ego footprint (rear-axle pose) and overlays. With `center` and `view_m`
        (width, height in metres) returns a crop around `center` (a view that follows the car)."""
        img = self.background.copy()
        for o in overlays:
            if len(o.points) == 0:
                continue
            if o.dots:
                for p in self.frame.px(o.points):
                    cv2.circle(img, (int(p[0]), int(p[1])), 2 * 4, o.color, -1, cv2.LINE_AA, shift=2)
            elif len(o.points) > 1:
                self._poly(img, o.points, o.color, o.thickness, closed=o.closed)
        p = self.params
        for g in ghosts:
            self._poly(img, footprint(g, p.length, p.width, p.rear_overhang), (180, 180, 180), 1)
        if ego is not None:
            fp = footprint(ego, p.length, p.width, p.rear_overhang)
            self._poly(img, fp, EGO)
            nose = ego.compose(Pose2(p.wheelbase + p.front_overhang * 0.5, 0.0, 0.0))
            self._poly(img, np.array([[ego.x, ego.y], [nose.x, nose.y]]), (255, 255, 255), 2, closed=False)
        if center is None or view_m is None:
            return img
        return self._crop(img, center, view_m)

    def _crop(self, img: np.ndarray, center, view_m) -> np.ndarray:
        f = self.frame
        w, h = int(view_m[0] * f.s), int(view_m[1] * f.s)
        cx, cy = (center[0] - f.x0) * f.s, (f.y1 - center[1]) * f.s
        x0, y0 = int(cx - w / 2), int(cy - h / 2)
        out = np.empty((h, w, 3), np.uint8)
        out[:] = GROUND
        sx0, sy0 = max(x0, 0), max(y0, 0)
        sx1, sy1 = min(x0 + w, img.shape[1]), min(y0 + h, img.shape[0])
        if sx1 > sx0 and sy1 > sy0:
            out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = img[sy0:sy1, sx0:sx1]
        return out


def save_png(path, img: np.ndarray) -> None:
    from pathlib import Path

    from parkpilot.errors import ConfigError
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise ConfigError(f"expected a .png file name, got {p.name!r}", source=str(p))
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        ok = cv2.imwrite(str(p), img)
    except (OSError, cv2.error) as exc:
        raise ConfigError(f"cannot write the image ({exc})", source=str(p)) from None
    if not ok:
        raise ConfigError("cannot write the image", source=str(p))
