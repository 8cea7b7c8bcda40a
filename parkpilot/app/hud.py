"""The HUD: speed, gear, steering wheel, pedals, recording state, episode, clock, loop rate, target
errors, the judged outcome, messages and the key-binding overlay. Draws with pygame onto the window
surface; every value comes in a HudState, so the HUD holds no driving logic."""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import pygame

WHITE = (240, 240, 240)
GREY = (150, 150, 155)
DIM = (90, 90, 95)
PANEL = (22, 24, 28)
RED = (235, 60, 55)
GREEN = (70, 210, 100)
AMBER = (255, 190, 40)
BLUE = (90, 170, 255)
LEVEL_COLORS = {"ok": GREEN, "info": WHITE, "warn": AMBER, "error": RED}
OUTCOME_COLORS = {"running": GREY, "success": GREEN, "target_failure": AMBER, "not_target": AMBER,
                  "collision": RED, "timeout": RED, "not_parked": GREY}


@dataclass
class HudState:
    speed_kmh: float = 0.0
    gear: str = "P"                      # measured gear (what the car is in)
    gear_cmd: str = "D"                  # gear the driver asks for
    steering_deg: float = 0.0            # steering-wheel angle (measured)
    steering_cmd_deg: float = 0.0
    steering_max_deg: float = 525.0
    throttle: float = 0.0                # commanded pedals
    brake: float = 0.0
    hold: bool = False                   # auto hold active
    mode: str = "manual"
    recording: bool = False
    rec_error: str | None = None
    episode: int = 1
    saved: int = 0
    seed: int = 0
    elapsed_s: float = 0.0
    loop_hz: float = 0.0
    target_hz: float = 50.0
    fps: float = 0.0
    target_label: str = ""
    distance_m: float = 0.0              # centre to target-slot centre
    heading_err_deg: float = 0.0
    outcome: str = "running"
    accepted: bool = False
    outcome_detail: str = ""
    ended: str | None = None             # collision | timeout
    paused: bool = False
    prompt: str | None = None            # a confirmation question
    messages: list[tuple[str, str]] = field(default_factory=list)   # (level, text), newest last
    camera_names: list[str] = field(default_factory=list)
    park_distances: dict[str, float] = field(default_factory=dict)   # front / rear / side, m
    autonomy: str | None = None          # the autonomous driver loaded (policy), None: keyboard only
    mode_note: str | None = None         # why: the last refusal, or the reasons of a takeover / stop
    description: str | None = None       # the model's scene description (about once a second)


MODE_COLORS = {"manual": BLUE, "engaged": GREEN, "overriding": AMBER, "soft_stop": AMBER,
               "emergency_stop": RED}

BINDINGS_HELP = [
    ("Drive", [("W / Up", "throttle (ramps while held)"), ("S / Down", "brake"),
               ("A D / Left Right", "steer (self-centres on release)"), ("Space", "full brake"),
               ("G", "gear D <-> R (at standstill)"),
               ("Tab", "autonomy on / off (drive --model); any driving key takes over")]),
    ("Episode", [("Enter / N", "save episode, start the next"), ("R / Backspace", "discard, restart (press twice)"),
                 ("Esc / Q", "save and quit (press twice)"), ("P", "pause / resume")]),
    ("View", [("V", "heading-up / north-up"), ("+ / -", "zoom"), ("C", "camera thumbnails on/off"),
              ("H / F1", "this help")]),
]


class Hud:
    def __init__(self, size: tuple[int, int]):
        self.size = size
        pygame.font.init()
        self._fonts: dict[tuple[int, bool], pygame.font.Font] = {}
        self._cache: OrderedDict = OrderedDict()
        self._overlay_cache: dict[tuple[int, int, int], pygame.Surface] = {}

    # --- text ---------------------------------------------------------------------------------------
    def font(self, size: int, bold: bool = False) -> pygame.font.Font:
        key = (size, bold)
        if key not in self._fonts:
            f = pygame.font.Font(None, size)
            f.set_bold(bold)
            self._fonts[key] = f
        return self._fonts[key]

    def text(self, s: str, size: int, color=WHITE, bold: bool = False) -> pygame.Surface:
        key = (s, size, color, bold)
        surf = self._cache.get(key)
        if surf is None:
            surf = self.font(size, bold).render(s, True, color)
            self._cache[key] = surf
            if len(self._cache) > 600:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return surf

    def blit_text(self, dst, s, pos, size, color=WHITE, bold=False, anchor="topleft", shadow=False):
        surf = self.text(s, size, color, bold)
        rect = surf.get_rect(**{anchor: pos})
        if shadow:
            dst.blit(self.text(s, size, (0, 0, 0), bold), rect.move(2, 2))
        dst.blit(surf, rect)
        return rect

    def shade(self, dst: pygame.Surface, rect: pygame.Rect, alpha: int = 150, color=(0, 0, 0)) -> None:
        key = (rect.w, rect.h, alpha)
        s = self._overlay_cache.get(key)
        if s is None:
            s = pygame.Surface((rect.w, rect.h), pygame.SRCALPHA)
            s.fill((*color, alpha))
            self._overlay_cache[key] = s
        dst.blit(s, rect.topleft)

    # --- pieces -------------------------------------------------------------------------------------
    def draw_top_bar(self, dst: pygame.Surface, st: HudState, view: pygame.Rect, blink: bool) -> None:
        bar = pygame.Rect(view.x, view.y, view.w, 38)
        self.shade(dst, bar, 160)
        x = bar.x + 12
        cy = bar.centery
        if st.rec_error:
            r = self.blit_text(dst, "NOT RECORDING", (x, cy), 26, RED, True, "midleft")
        elif st.recording:
            if blink:
                pygame.draw.circle(dst, RED, (x + 9, cy), 9)
            r = self.blit_text(dst, "REC", (x + 24, cy), 28, RED, True, "midleft")
        elif st.ended:
            r = self.blit_text(dst, "REC stopped", (x, cy), 26, AMBER, True, "midleft")
        else:
            r = self.blit_text(dst, "REC off", (x, cy), 26, GREY, True, "midleft")
        x = r.right + 22
        r = self.blit_text(dst, f"Episode {st.episode}", (x, cy), 28, WHITE, True, "midleft")
        x = r.right + 10
        r = self.blit_text(dst, f"({st.saved} saved)", (x, cy), 22, GREY, False, "midleft")
        x = r.right + 20
        m, s = divmod(max(st.elapsed_s, 0.0), 60.0)
        r = self.blit_text(dst, f"{int(m):02d}:{s:04.1f}", (x, cy), 30, WHITE, True, "midleft")
        x = r.right + 20
        self.blit_text(dst, f"seed {st.seed}", (x, cy), 22, GREY, False, "midleft")
        lc = GREEN if st.loop_hz >= 0.95 * st.target_hz else (AMBER if st.loop_hz >= 0.8 * st.target_hz else RED)
        fc = GREEN if st.fps >= 30 else (AMBER if st.fps >= 20 else RED)
        r = self.blit_text(dst, f"{st.fps:4.0f} fps", (bar.right - 12, cy), 22, fc, False, "midright")
        self.blit_text(dst, f"loop {st.loop_hz:4.1f} Hz", (r.x - 14, cy), 22, lc, False, "midright")

    def draw_autonomy(self, dst: pygame.Surface, st: HudState, view: pygame.Rect) -> None:
        """Below the top bar: the supervisor's mode and why (a refusal, a takeover, a stop); at the
        bottom of the view: the model's scene description."""
        if st.autonomy is None and st.mode == "manual" and not st.mode_note:
            return
        y = view.y + 44
        label = st.mode.replace("_", " ").upper()
        text = f"{label}" + (f"  -  {st.mode_note}" if st.mode_note else "") + \
            ("" if st.autonomy is None else ("" if st.mode != "manual" else "  (Tab engages)"))
        r = pygame.Rect(view.x, y, view.w, 28)
        self.shade(dst, r, 140)
        self.blit_text(dst, text[:110], (view.x + 12, r.centery), 22, MODE_COLORS.get(st.mode, WHITE), True,
                       "midleft")
        if st.description:
            d = pygame.Rect(view.x, view.bottom - 30, view.w, 30)
            self.shade(dst, d, 150)
            self.blit_text(dst, st.description[:120], (view.x + 12, d.centery), 20, WHITE, False, "midleft")

    def draw_messages(self, dst: pygame.Surface, msgs: list[tuple[str, str, float]], view: pygame.Rect) -> None:
        """msgs: (level, text, alpha 0..1), newest last; drawn bottom-up above the view's bottom edge."""
        y = view.bottom - 16
        for level, text, a in reversed(msgs[-4:]):
            surf = self.text(text, 24, LEVEL_COLORS.get(level, WHITE), True)
            rect = surf.get_rect(midbottom=(view.centerx, y))
            bg = rect.inflate(18, 8)
            self.shade(dst, bg, int(170 * a))
            if a < 1.0:
                surf = surf.copy()
                surf.set_alpha(int(255 * a))
            dst.blit(surf, rect)
            y = bg.top - 4

    def draw_banner(self, dst: pygame.Surface, st: HudState, view: pygame.Rect) -> None:
        if st.prompt:
            self._banner(dst, view, st.prompt, "any other key cancels", AMBER)
        elif st.ended == "collision":
            self._banner(dst, view, "COLLISION", st.outcome_detail + "   -   Enter/N save, R discard", RED)
        elif st.ended == "timeout":
            self._banner(dst, view, "TIME-OUT", "Enter/N save, R discard", RED)
        elif st.paused:
            self._banner(dst, view, "PAUSED", "P resumes", WHITE)
        elif st.outcome == "success":
            head = "PARKED - ACCEPTED" if st.accepted else "PARKED"
            sub = f"{st.distance_m:.2f} m, {st.heading_err_deg:.1f} deg   -   Enter/N save & next"
            self._banner(dst, view, head, sub, GREEN, small=True)

    def _banner(self, dst, view, head, sub, color, small=False) -> None:
        y = view.y + (70 if small else view.h // 3)
        h1 = self.text(head, 48 if small else 72, color, True)
        h2 = self.text(sub, 24, WHITE)
        w = max(h1.get_width(), h2.get_width()) + 40
        rect = pygame.Rect(0, 0, w, h1.get_height() + h2.get_height() + 22)
        rect.midtop = (view.centerx, y)
        self.shade(dst, rect, 170)
        pygame.draw.rect(dst, color, rect, 2)
        dst.blit(h1, h1.get_rect(midtop=(rect.centerx, rect.y + 8)))
        dst.blit(h2, h2.get_rect(midtop=(rect.centerx, rect.y + 12 + h1.get_height())))

    def draw_panel(self, dst: pygame.Surface, st: HudState, rect: pygame.Rect) -> None:
        pygame.draw.rect(dst, PANEL, rect)
        x0, y0 = rect.x + 16, rect.y + 8
        # speed
        self.blit_text(dst, f"{abs(st.speed_kmh):.0f}", (x0 + 70, y0 + 2), 96, WHITE, True, "midtop")
        self.blit_text(dst, "km/h", (x0 + 70, y0 + 72), 24, GREY, False, "midtop")
        # gear strip
        gx = x0 + 150
        for i, g in enumerate("PRND"):
            active = g == st.gear
            asked = g == st.gear_cmd and not active
            color = (AMBER if g == "R" else GREEN) if active else (BLUE if asked else DIM)
            r = pygame.Rect(gx + i * 44, y0 + 14, 38, 48)
            if active:
                pygame.draw.rect(dst, (50, 52, 58), r, border_radius=6)
            pygame.draw.rect(dst, color, r, 2, border_radius=6)
            self.blit_text(dst, g, r.center, 44, color, True, "center")
        hold = "AUTO HOLD" if st.hold else ""
        self.blit_text(dst, hold, (gx + 88, y0 + 70), 22, AMBER, True, "midtop")
        self.blit_text(dst, st.mode.upper(), (rect.right - 16, y0 + 14), 24, MODE_COLORS.get(st.mode, BLUE), True,
                       "topright")
        # steering wheel
        cx, cy, rad = x0 + 60, y0 + 168, 50
        pygame.draw.circle(dst, (60, 62, 70), (cx, cy), rad, 8)
        ang = math.radians(st.steering_deg)
        for spoke in (0.0, math.pi * 2 / 3, -math.pi * 2 / 3):
            a = ang + spoke - math.pi / 2 + math.pi
            ex, ey = cx + rad * 0.92 * math.cos(-a), cy + rad * 0.92 * math.sin(-a)
            pygame.draw.line(dst, (160, 160, 170), (cx, cy), (ex, ey), 5)
        a = ang + math.pi / 2                      # top marker turns with the wheel (+ = left)
        pygame.draw.circle(dst, AMBER, (cx + rad * math.cos(a), cy - rad * math.sin(a)), 6)
        pygame.draw.circle(dst, (60, 62, 70), (cx, cy), 10)
        self.blit_text(dst, f"{st.steering_deg:+.0f} deg", (cx, cy + rad + 8), 24, WHITE, False, "midtop")
        # steering bar (commanded)
        bx, by, bw = x0 + 140, y0 + 120, rect.right - x0 - 156
        self.blit_text(dst, "steering", (bx, by), 20, GREY)
        bar = pygame.Rect(bx, by + 18, bw, 14)
        pygame.draw.rect(dst, (45, 47, 52), bar, border_radius=4)
        frac = max(-1.0, min(1.0, st.steering_cmd_deg / max(st.steering_max_deg, 1.0)))
        mid = bar.centerx
        fill = pygame.Rect(min(mid, mid - frac * bar.w / 2), bar.y, abs(frac) * bar.w / 2, bar.h)
        pygame.draw.rect(dst, BLUE, fill, border_radius=4)
        pygame.draw.line(dst, WHITE, (mid, bar.y - 2), (mid, bar.bottom + 2), 1)
        # pedals
        for i, (label, val, color) in enumerate((("throttle", st.throttle, GREEN), ("brake", st.brake, RED))):
            py = by + 44 + i * 34
            self.blit_text(dst, label, (bx, py), 20, GREY)
            pb = pygame.Rect(bx, py + 16, bw, 12)
            pygame.draw.rect(dst, (45, 47, 52), pb, border_radius=4)
            pygame.draw.rect(dst, color, pygame.Rect(pb.x, pb.y, int(pb.w * max(0.0, min(val, 1.0))), pb.h),
                             border_radius=4)
            self.blit_text(dst, f"{val * 100:3.0f}%", (pb.right, py), 20, WHITE, False, "topright")
        # target and outcome
        ty = y0 + 250
        pygame.draw.line(dst, (50, 52, 58), (rect.x + 10, ty - 8), (rect.right - 10, ty - 8), 1)
        self.blit_text(dst, f"Target {st.target_label}", (x0, ty), 28, AMBER, True)
        self.blit_text(dst, f"{st.distance_m:5.2f} m", (x0 + 170, ty), 28, WHITE, True)
        self.blit_text(dst, f"{st.heading_err_deg:5.1f} deg", (x0 + 290, ty), 28, WHITE, True)
        oc = OUTCOME_COLORS.get(st.outcome, WHITE)
        label = st.outcome.replace("_", " ").upper()
        if st.outcome == "success":
            label += "  ACCEPTED" if st.accepted else "  (not within 0.3 m / 1 deg)"
        self.blit_text(dst, label, (x0, ty + 32), 26, oc, True)
        if st.outcome_detail and st.outcome not in ("running", "success"):
            self.blit_text(dst, st.outcome_detail[:60], (x0, ty + 58), 20, GREY)
        # park distance control (nearest echo front / rear / sides), right-aligned on the outcome line
        if st.park_distances:
            x = rect.right - 16
            for g in ("all", "side", "rear", "front"):
                if g not in st.park_distances:
                    continue
                d = st.park_distances[g]
                color = (GREEN if d > 1.5 else (AMBER if d > 0.6 else RED)) if math.isfinite(d) else DIM
                text = f"{g[0].upper()} {d:.1f}" if math.isfinite(d) else f"{g[0].upper()} -"
                r = self.blit_text(dst, text, (x, ty + 36), 22, color, True, "topright")
                x = r.x - 12
            self.blit_text(dst, "PDC m", (x, ty + 36), 20, GREY, False, "topright")
        self.blit_text(dst, "H: keys", (rect.right - 16, rect.bottom - 8), 20, DIM, False, "bottomright")

    def draw_help(self, dst: pygame.Surface) -> None:
        w, h = dst.get_size()
        box = pygame.Rect(0, 0, 640, 520)
        box.center = (w // 2, h // 2)
        self.shade(dst, box, 215)
        pygame.draw.rect(dst, BLUE, box, 2, border_radius=8)
        self.blit_text(dst, "Keys", (box.centerx, box.y + 14), 44, WHITE, True, "midtop")
        y = box.y + 62
        for section, rows in BINDINGS_HELP:
            self.blit_text(dst, section, (box.x + 30, y), 28, AMBER, True)
            y += 30
            for key, what in rows:
                self.blit_text(dst, key, (box.x + 50, y), 24, WHITE, True)
                self.blit_text(dst, what, (box.x + 250, y), 24, GREY)
                y += 25
            y += 8
        self.blit_text(dst, "H closes this help", (box.centerx, box.bottom - 12), 20, DIM, False, "midbottom")
