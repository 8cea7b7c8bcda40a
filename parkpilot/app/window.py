"""DriveApp: the pygame window of `parkpilot drive`.

Each frame: read the event queue (our own key state: posted events drive the app exactly like real
ones), advance the simulation by as many fixed 20 ms control ticks as wall time asks for (catching up
after a slow frame, up to a limit), then draw the follow view, the four camera thumbnails and the HUD.
`lockstep=True` instead advances a fixed number of ticks per frame, so tests are deterministic.
"""
from __future__ import annotations

import math
import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from parkpilot.app.hud import Hud, HudState
from parkpilot.app.session import DriveSession
from parkpilot.app.view import ROUTE, TARGET_IDLE, EpisodeLayer, FollowView, ViewState
from parkpilot.types import Gear
from parkpilot.viz.topdown import TopDownConfig, TopDownRenderer

SAVE_KEYS = ("return", "enter", "n")
ENGAGE_KEYS = ("tab",)                 # autonomy on / off (the supervisor decides)
DISCARD_KEYS = ("r", "backspace")
QUIT_KEYS = ("escape", "q")
HELP_KEYS = ("h", "f1")
ZOOM_IN_KEYS = ("=", "+", "[+]")
ZOOM_OUT_KEYS = ("-", "[-]")
MINIMAP_KEYS = ("m",)
CONFIRM_S = 3.0
PANEL_MIN_W = 440                      # the HUD panel's drawing needs this much width ...
PANEL_MIN_H = 372                      # ... and this much height below the cameras
GUIDE_LENGTH_M = 4.0                   # predicted path drawn this far ahead (D) / behind (R)


@dataclass(frozen=True)
class AppConfig:
    size: tuple[int, int] = (1280, 720)
    view_width: int = 800                # the follow view; the camera/HUD column takes the rest (at least
    #                                      PANEL_MIN_W px of it: a smaller window narrows the view)
    px_per_m: float = 16.0               # top-down background resolution (zoom 1.0 = this)
    heading_up: bool = True
    fps_cap: int = 60                    # frame limiter in real-time mode (0: none)
    max_catchup_ticks: int = 8           # a frame never runs more ticks than this (then sim time slips)
    lockstep: bool = False               # fixed ticks per frame instead of wall time (tests)
    ticks_per_frame: int = 2             # in lockstep
    headless: bool = False               # SDL dummy video driver
    show_help_at_start: bool = False
    trail_points: int = 4000


class DriveApp:
    def __init__(self, session: DriveSession, config: AppConfig = AppConfig()):
        self.session = session
        self.config = config
        if config.headless:
            os.environ["SDL_VIDEODRIVER"] = "dummy"
            os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame
        self.pg = pygame
        pygame.display.init()
        pygame.font.init()
        self.screen = pygame.display.set_mode(config.size)
        pygame.display.set_caption("parkpilot drive")
        pygame.key.set_repeat()                 # no auto-repeat: held state comes from down/up
        self.clock = pygame.time.Clock()
        self.hud = Hud(config.size)
        w, h = config.size
        vw = min(config.view_width, max(w - PANEL_MIN_W, w // 2))
        self.view_rect = pygame.Rect(0, 0, vw, h)
        self.panel_rect = pygame.Rect(vw, 0, w - vw, h)
        self.show_aids = True
        self.show_minimap: bool | None = None   # None: automatic (long-range starts)
        self._minimap = None                    # (BGR image, scale) of this episode's lot
        self.minimap_rect = None
        self.heading_up = config.heading_up
        self.zoom = 1.0
        self.show_help = config.show_help_at_start
        self.show_cams = True
        self.paused = False
        self.quit_requested = False
        self._confirm: tuple[str, float] | None = None
        self._toasts: list[tuple[str, str, float]] = []     # (level, text, wall time)
        self._tick_times: deque[float] = deque(maxlen=200)
        self._frame_times: deque[float] = deque(maxlen=240)
        self._acc = 0.0
        self._last_wall: float | None = None
        self.frames = 0
        self.total_ticks = 0
        self._view_episode = -1
        self._cam_seq = -1
        self._cam_surfs: dict[str, object] = {}
        self._period = float(getattr(getattr(session.vehicle, "config", None), "control_period", 0.02))
        self._setup_episode_view()

    # --- per-episode view ---------------------------------------------------------------------------
    def _setup_episode_view(self) -> None:
        s = self.session
        if self._view_episode == s.index:
            return
        if getattr(self, "_base", None) is None:
            self._base = TopDownRenderer(s.scene, None, s.params, TopDownConfig(px_per_m=self.config.px_per_m))
        self.renderer = EpisodeLayer(self._base, s.episode)
        self.view = FollowView(self.renderer, (self.view_rect.w, self.view_rect.h), heading_up=self.heading_up,
                               zoom=self.zoom)
        self._view_episode = s.index
        self._minimap = None
        self._cam_seq = -1
        self._cam_surfs = {}
        self._acc = 0.0
        self._last_wall = None

    # --- input ------------------------------------------------------------------------------------
    def handle_event(self, ev) -> None:
        pg = self.pg
        if ev.type == pg.QUIT:
            self.toast("info", "window closed: saving")
            self.quit_requested = True
            return
        if ev.type in (pg.WINDOWFOCUSLOST,) or (ev.type == pg.ACTIVEEVENT and getattr(ev, "gain", 1) == 0
                                                  and getattr(ev, "state", 0) & 2):
            self.session.release_all_keys()
            return
        if ev.type not in (pg.KEYDOWN, pg.KEYUP):
            return
        name = pg.key.name(ev.key) if getattr(ev, "key", None) is not None else ""
        if not name:
            return
        if ev.type == pg.KEYUP:
            self.session.key(name, False)
            return
        self.key_down(name)

    def key_down(self, name: str) -> None:
        if self._confirm is not None:
            action, deadline = self._confirm
            self._confirm = None
            keys = DISCARD_KEYS if action == "discard" else QUIT_KEYS
            if name in keys and time.perf_counter() <= deadline:
                if action == "discard":
                    self.session.discard_and_restart()
                    self._after_episode_change()
                else:
                    self.quit_requested = True
                return
            self.toast("info", "discard cancelled" if action == "discard" else "quit cancelled")
            if name in keys:
                return                      # a late second press only cancels
        self._dispatch(name)

    def _dispatch(self, name: str) -> None:
        s = self.session
        now = time.perf_counter()
        if self.session.driver.handles(name):
            if s.state == "driving" and not self.paused:
                s.key(name, True)
            elif name == "g" and s.state == "ended":
                self.toast("warn", "episode over: Enter/N saves, R discards")
            else:
                s.key(name, True)             # keep the held state right for when it resumes
            return
        if name in ENGAGE_KEYS:
            if s.state == "driving" and not self.paused:
                s.request_engage()
            return
        if name in SAVE_KEYS:
            s.save_and_next()
            self._after_episode_change()
        elif name in DISCARD_KEYS:
            if s.ticks == 0:
                self.toast("info", "nothing to discard yet")
            else:
                self._confirm = ("discard", now + CONFIRM_S)
        elif name in QUIT_KEYS:
            self._confirm = ("quit", now + CONFIRM_S)
        elif name in HELP_KEYS:
            self.show_help = not self.show_help
        elif name == "p":
            if s.state == "driving":
                # keys stay as they are: one held through the pause is still held after it (its release
                # during the pause arrives as a key-up and is recorded, with the paused time)
                self.paused = not self.paused
                self.toast("info", "paused" if self.paused else "resumed")
        elif name == "v":
            self.heading_up = not self.heading_up
            self.view.heading_up = self.heading_up
            self.toast("info", "heading-up view" if self.heading_up else "north-up view")
        elif name in ZOOM_IN_KEYS:
            self.zoom = min(self.zoom * 1.25, 4.0)
            self.view.set_zoom(self.zoom)
        elif name in ZOOM_OUT_KEYS:
            self.zoom = max(self.zoom / 1.25, 0.25)
            self.view.set_zoom(self.zoom)
        elif name == "c":
            self.show_cams = not self.show_cams
        elif name in MINIMAP_KEYS:
            self.show_minimap = not self.minimap_visible()
            self.toast("info", "minimap on" if self.show_minimap else "minimap off")
        elif name == "f12":
            from parkpilot.errors import ConfigError
            from parkpilot.paths import inside
            try:
                path = inside(self.session.out_dir, f"screenshot_{time.strftime('%Y%m%d-%H%M%S')}.png")
                self.save_screenshot(path)
                self.toast("ok", f"screenshot {path}")
            except (OSError, ConfigError, self.pg.error) as exc:
                self.toast("error", f"screenshot failed: {exc}")

    def _after_episode_change(self) -> None:
        self.paused = False
        self._setup_episode_view()

    def toast(self, level: str, text: str) -> None:
        self._toasts.append((level, text, time.perf_counter()))
        del self._toasts[:-6]

    # --- one frame ------------------------------------------------------------------------------------
    def frame(self) -> bool:
        """Run one frame. Returns False once the app should stop."""
        pg = self.pg
        for ev in pg.event.get():
            self.handle_event(ev)
            if self.quit_requested:
                break
        if self.quit_requested:
            return False
        if self._confirm is not None and time.perf_counter() > self._confirm[1]:
            self._confirm = None
            self.toast("info", "cancelled")
        self._advance()
        for level, text in self.session.pop_messages():
            self.toast(level, text)
        self.render()
        pg.display.flip()
        self.frames += 1
        now = time.perf_counter()
        self._frame_times.append(now)
        if not self.config.lockstep and self.config.fps_cap > 0:
            self.clock.tick(self.config.fps_cap)
        return True

    def _advance(self) -> None:
        s = self.session
        now = time.perf_counter()
        wall_dt = 0.0 if self._last_wall is None else now - self._last_wall
        self._last_wall = now
        if self.paused or self._confirm is not None or s.state != "driving":
            self._acc = 0.0                      # a prompt holds the car still, as a pause does
            return
        if self.config.lockstep:
            n_due = self.config.ticks_per_frame
        else:
            self._acc += min(wall_dt, 0.25)
            n_due = int(self._acc / self._period + 1e-9)
            self._acc -= n_due * self._period
            if n_due > self.config.max_catchup_ticks:
                n_due = self.config.max_catchup_ticks
                self._acc = 0.0                  # too far behind: let simulated time slip
        for _ in range(n_due):
            s.tick()
            self.total_ticks += 1
            self._tick_times.append(time.perf_counter())
            if s.state != "driving":
                self._acc = 0.0
                break

    # --- rates ------------------------------------------------------------------------------------------
    @staticmethod
    def _rate(times: deque, window: float = 1.0) -> float:
        if len(times) < 2:
            return 0.0
        now = time.perf_counter()
        recent = [t for t in times if now - t <= window]
        if len(recent) < 2:
            return 0.0
        span = max(now - recent[0], recent[-1] - recent[0], 1e-6)
        return (len(recent) - 1) / span if span < window * 0.5 else len(recent) / window

    @property
    def fps(self) -> float:
        return self._rate(self._frame_times)

    @property
    def loop_hz(self) -> float:
        if self.paused or self.session.state != "driving":
            return 0.0
        return self._rate(self._tick_times)

    # --- drawing ----------------------------------------------------------------------------------------
    def hud_state(self) -> HudState:
        s = self.session
        last = s.last
        ego = last.ego if last is not None else None
        final = last.final if last is not None else None
        j = s.judgement
        dist, herr = s.errors()
        tgt = s.episode.target
        confirm = None
        if self._confirm is not None:
            confirm = ("Discard this episode?\nR / Backspace again discards" if self._confirm[0] == "discard"
                       else "Save and quit?\nEsc / Q again quits")
        v = ego.v if ego is not None else 0.0
        if s.state == "ended" and hasattr(s.vehicle, "truth"):
            v = s.vehicle.truth().v           # the simulator stopped the car; no more estimates come
        return HudState(
            speed_kmh=v * 3.6,
            park_distances=s.park_distances(),
            gear=(ego.gear.value if ego is not None else Gear.P.value),
            gear_cmd=s.driver.gear.value,
            steering_deg=math.degrees(ego.steering_wheel_angle) if ego is not None else 0.0,
            steering_cmd_deg=math.degrees(final.steering_wheel_angle) if final is not None else 0.0,
            steering_max_deg=math.degrees(s.driver.steer_max),
            throttle=final.throttle if final is not None else 0.0,
            brake=final.brake if final is not None else 0.0,
            hold=s.driver.holding and s.state == "driving",
            autonomy=s.policy.name if s.policy is not None else None, mode_note=s.supervisor_note,
            description=s.description,
            mode=s.loop.mode, recording=s.recording, rec_error=s.record_error if s.options.record else None,
            episode=s.index + 1, saved=len(s.saved), seed=s.seed, elapsed_s=s.t, loop_hz=self.loop_hz,
            target_hz=1.0 / self._period, fps=self.fps, target_label=f"{tgt.row}{tgt.index}",
            distance_m=dist, heading_err_deg=herr, outcome=j.outcome.value, accepted=j.accepted,
            outcome_detail=j.detail, ended=s.end_reason if s.state == "ended" else None,
            paused=self.paused, prompt=confirm,
            time_left_s=s.time_left() if s.options.end_on_timeout and s.state == "driving" else None,
            route_m=self._route()[1] if self._route() is not None else None,
            steer_mode=s.driver.steer_mode, fine="fine" in s.driver.held,
            speed_limit_kmh=s.driver.config.speed_limit_kmh,
            nearest_m=min(s.park_distances().values(), default=None))

    def view_state(self) -> ViewState:
        s = self.session
        truth = s.vehicle.truth() if hasattr(s.vehicle, "truth") else None
        last = s.last
        wheel = truth.wheel_angle if truth is not None else (last.ego.wheel_angle if last else 0.0)
        final = last.final if last is not None else None
        trail = np.asarray(s.trail[-self.config.trail_points:], dtype=float)
        j = s.judgement
        tstate = "accepted" if j.accepted else ("success" if j.outcome.value == "success" else "idle")
        coll = (s.collision.x, s.collision.y) if s.collision is not None else None
        gear = truth.gear if truth is not None else (last.ego.gear if last else Gear.P)
        aids = self.show_aids and s.state == "driving"
        route = self._route()
        return ViewState(ego=s.pose(), wheel_angle=wheel, brake=final.brake if final else 1.0,
                         reverse=gear is Gear.R, trail=trail, target=s.episode.target, target_state=tstate,
                         collision_xy=coll, plan=s.predicted_world(), plan_engaged=s.loop.mode == "engaged",
                         guides=s.guides(GUIDE_LENGTH_M) if aids else None, bands=s.bands() if aids else None,
                         route=route[0] if route is not None else None)

    # --- aids ------------------------------------------------------------------------------------------
    def route_visible(self) -> bool:
        s = self.session
        return s.episode.distance_class == "long" or s.episode.route_distance_m > 25.0

    def minimap_visible(self) -> bool:
        return self.route_visible() if self.show_minimap is None else self.show_minimap

    def _route(self):
        if not (self.show_aids and self.route_visible()):
            return None
        r = self.session.route()
        if r is None or r[1] < 2.0:               # at the slot: the guide lines take over
            return None
        return r

    def reversing_view(self) -> bool:
        """The large rear camera view with guide lines: while R is selected and cameras are on."""
        return self.show_cams and self.session.driver.gear is Gear.R

    def rear_view_image(self, size: tuple[int, int]):
        """The rear camera frame with the predicted path's guide lines projected into it (BGR, `size`),
        or None without a rear camera image."""
        from parkpilot.app.aids import BAND_GREEN, BAND_RED, BAND_YELLOW, EDGE, TRACK_REAR, project_guides
        s = self.session
        cal = next((c for c in getattr(s.vehicle, "cameras", []) if c.name == "rear"), None)
        img = s.cameras.get("rear")
        if cal is None or img is None:
            return None
        img = img.copy()
        sc = max(1, int(round(img.shape[1] / 320)))
        for pts, kind in project_guides(cal, s.guides(GUIDE_LENGTH_M)):
            if kind == "front_track":
                continue
            if kind.startswith("mark:"):
                d = float(kind[5:])
                colour, th = (BAND_RED if d <= 1.0 else BAND_YELLOW if d <= 2.0 else BAND_GREEN), 2 * sc
            else:
                colour, th = (EDGE, 2 * sc) if kind == "edge" else (TRACK_REAR, sc)
            cv2.polylines(img, [np.round(pts * 4).astype(np.int32)], False, colour, th, cv2.LINE_AA, shift=2)
        return cv2.resize(img, size, interpolation=cv2.INTER_AREA if size[0] < img.shape[1] else cv2.INTER_LINEAR)

    def minimap_image(self, max_size: tuple[int, int]):
        """The whole lot, small, with the route, the target and the car (BGR), or None."""
        s = self.session
        if self._minimap is None:
            bg = self.renderer.background
            k = min(max_size[0] / bg.shape[1], max_size[1] / bg.shape[0])
            small = cv2.resize(bg, (max(int(bg.shape[1] * k), 1), max(int(bg.shape[0] * k), 1)),
                               interpolation=cv2.INTER_AREA)
            self._minimap = (small, k)
        small, k = self._minimap
        img = small.copy()
        f = self.renderer.frame

        def px(pts):
            pts = np.asarray(pts, dtype=float).reshape(-1, 2)
            return np.round(np.stack([(pts[:, 0] - f.x0) * f.s * k, (f.y1 - pts[:, 1]) * f.s * k], 1) * 4
                            ).astype(np.int32)
        route = self._route()
        if route is not None:
            cv2.polylines(img, [px(route[0])], False, ROUTE, 2, cv2.LINE_AA, shift=2)
        cv2.polylines(img, [px(s.episode.target.corners())], True, TARGET_IDLE, 2, cv2.LINE_AA, shift=2)
        pose = s.pose()
        c = px([[pose.x, pose.y]])[0]
        nose = px([[pose.x + 3.0 * math.cos(pose.yaw), pose.y + 3.0 * math.sin(pose.yaw)]])[0]
        cv2.circle(img, (int(c[0]), int(c[1])), 4 * 4, (30, 140, 230), -1, cv2.LINE_AA, shift=2)
        cv2.line(img, (int(c[0]), int(c[1])), (int(nose[0]), int(nose[1])), (255, 255, 255), 2, cv2.LINE_AA, shift=2)
        return img

    def _camera_surfaces(self):
        s = self.session
        if s.camera_seq != self._cam_seq:
            self._cam_seq = s.camera_seq
            tw, th = self._thumb_size()
            for name, img in s.cameras.items():
                small = cv2.resize(img, (tw, th), interpolation=cv2.INTER_LINEAR)
                self._cam_surfs[name] = self.pg.image.frombuffer(small.tobytes(), (tw, th), "BGR")
        return self._cam_surfs

    def _thumb_size(self) -> tuple[int, int]:
        pw = self.panel_rect.w
        tw = (pw - 12) // 2
        cams = list(getattr(self.session.vehicle, "cameras", []))
        aspect = (cams[0].height / cams[0].width) if cams else 0.75
        th = int(tw * aspect)
        max_th = (self.panel_rect.h - PANEL_MIN_H - 12) // 2       # the HUD below keeps its height
        if th > max_th:
            th = max(max_th, 8)
            tw = int(th / aspect)
        return tw, th

    def render(self) -> None:
        pg, hud = self.pg, self.hud
        hud.begin_frame()
        self._setup_episode_view()
        img = self.view.render(self.view_state())
        self.screen.blit(pg.image.frombuffer(img.tobytes(), (img.shape[1], img.shape[0]), "BGR"),
                         self.view_rect.topleft)
        st = self.hud_state()
        # camera column
        pr = self.panel_rect
        pg.draw.rect(self.screen, (14, 15, 18), pr)
        tw, th = self._thumb_size()
        order = [c.name for c in getattr(self.session.vehicle, "cameras", [])] or sorted(self.session.cameras)
        if self.reversing_view():
            rh = 2 * th + 4
            rw = min(pr.w - 8, int(rh * tw / max(th, 1)))
            rect = pg.Rect(pr.x + 4, pr.y + 4, rw, rh)
            img = self.rear_view_image((rw, rh))
            if img is not None:
                self.screen.blit(pg.image.frombuffer(img.tobytes(), (rw, rh), "BGR"), rect.topleft)
            else:
                pg.draw.rect(self.screen, (35, 35, 40), rect)
                hud.blit_text(self.screen, "no rear image yet", rect.center, 22, (120, 120, 120), anchor="center")
            hud.shade(self.screen, pg.Rect(rect.x, rect.y, 150, 22), 140)
            hud.blit_text(self.screen, "REAR VIEW (R)", (rect.x + 5, rect.y + 3), 22, (255, 190, 40), True)
            cam_bottom = rect.bottom + 4
        elif self.show_cams:
            surfs = self._camera_surfaces()
            for i, name in enumerate(order[:4]):
                x = pr.x + 4 + (i % 2) * (tw + 4)
                y = pr.y + 4 + (i // 2) * (th + 4)
                rect = pg.Rect(x, y, tw, th)
                surf = surfs.get(name)
                if surf is not None:
                    self.screen.blit(surf, rect.topleft)
                else:
                    pg.draw.rect(self.screen, (35, 35, 40), rect)
                    hud.blit_text(self.screen, "no image yet", rect.center, 20, (120, 120, 120), anchor="center")
                hud.shade(self.screen, pg.Rect(x, y, 64, 20), 140)
                hud.blit_text(self.screen, name, (x + 5, y + 3), 20, (255, 255, 255), True)
            cam_bottom = pr.y + 4 + 2 * (th + 4)
        else:
            cam_bottom = pr.y
        hud.draw_panel(self.screen, st, pg.Rect(pr.x, cam_bottom, pr.w, pr.bottom - cam_bottom))
        # overlays on the view
        blink = (time.perf_counter() % 1.0) < 0.6
        hud.draw_top_bar(self.screen, st, self.view_rect, blink)
        now = time.perf_counter()
        live = []
        for level, text, t0 in self._toasts:
            life = 10.0 if level == "error" else 4.0
            age = now - t0
            if age < life:
                live.append((level, text, min(1.0, (life - age) / 1.0)))
        self._toasts = [t for t in self._toasts if now - t[2] < (10.0 if t[0] == "error" else 4.0)]
        hud.draw_autonomy(self.screen, st, self.view_rect)
        self.minimap_rect = None
        if self.minimap_visible():
            vr = self.view_rect
            mm = self.minimap_image((int(min(240, 0.3 * vr.w)), int(min(180, 0.25 * vr.h))))
            if mm is not None:
                top = max(hud.top_bottom, vr.y + 38) + 6
                rect = pg.Rect(vr.right - 8 - mm.shape[1], top, mm.shape[1], mm.shape[0])
                self.screen.blit(pg.image.frombuffer(mm.tobytes(), (mm.shape[1], mm.shape[0]), "BGR"), rect.topleft)
                pg.draw.rect(self.screen, (200, 200, 200), rect, 1)
                self.minimap_rect = rect
        hud.draw_aids(self.screen, st, self.view_rect, self.minimap_rect)
        hud.draw_messages(self.screen, live, self.view_rect)
        hud.draw_banner(self.screen, st, self.view_rect)
        if self.show_help:
            hud.draw_help(self.screen)

    def save_screenshot(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.pg.image.save(self.screen, str(path))
        return path

    # --- the loop ---------------------------------------------------------------------------------------
    def run(self, max_frames: int | None = None, script: Callable[["DriveApp", int], None] | None = None,
            screenshot: str | None = None) -> dict:
        """Run until the person quits (or `max_frames`), then save the episode in progress and close.
        `script(app, frame)` runs before each frame's events are read (tests post key events there)."""
        t0 = time.perf_counter()
        try:
            while max_frames is None or self.frames < max_frames:
                if script is not None:
                    script(self, self.frames)
                if not self.frame():
                    break
            if screenshot:
                self.save_screenshot(screenshot)
        except BaseException:
            try:
                self.session.close(save=True)     # keep the person's work if at all possible
            except BaseException:
                self.session.abort()              # leaves the .partial for `recordings recover`
            raise
        else:
            self.session.close(save=True)
        finally:
            wall = time.perf_counter() - t0
            for _level, text in self.session.pop_messages():
                print(text)
            self.pg.display.quit()
        return {"frames": self.frames, "ticks": self.total_ticks, "wall_s": wall,
                "fps": self.frames / wall if wall > 0 else 0.0,
                "loop_hz": self.total_ticks / wall if wall > 0 else 0.0,
                "saved": [str(p) for p in self.session.saved]}
