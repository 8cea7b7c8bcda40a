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
    time_left_s: float | None = None     # until the time-out (shown as a countdown in its last 30 s)
    route_m: float | None = None         # remaining route to the target (long-range starts)
    steer_mode: str = "centre"           # keyboard steering: centre (self-centring) | latch
    fine: bool = False                   # Shift held: fine steps
    speed_limit_kmh: float | None = None
    nearest_m: float | None = None       # nearest ultrasonic echo, m


COUNTDOWN_S = 30.0


MODE_COLORS = {"manual": BLUE, "engaged": GREEN, "overriding": AMBER, "soft_stop": AMBER,
               "emergency_stop": RED}

BINDINGS_HELP = [
    ("Drive", [("W / Up", "throttle (ramps; speed limiter in the lot)"), ("S / Down", "brake"),
               ("A D / Left Right", "steer: latch steps the wheel, it stays"),
               ("Shift + key", "fine: small steering steps, creep"),
               ("E", "centre the wheel (latch mode)"),
               ("L", "steering mode latch <-> self-centring"),
               ("Space", "full brake"), ("G", "gear D <-> R (at standstill)"),
               ("Tab", "autonomy on / off (drive --model)")]),
    ("Episode", [("Enter / N", "save episode, start the next"),
                 ("R / Backspace", "discard, restart (press twice)"),
                 ("Esc / Q", "save and quit (press twice)"), ("P", "pause / resume")]),
    ("View", [("V", "heading-up / north-up"), ("+ / -", "zoom"), ("C", "cameras on / off (R: rear view)"),
              ("M", "minimap on / off"), ("F12", "screenshot (into the output folder)"),
              ("H / F1", "this help")]),
]


class Hud:
    def __init__(self, size: tuple[int, int]):
        self.size = size
        pygame.font.init()
        self._fonts: dict[tuple[int, bool], pygame.font.Font] = {}
        self._cache: OrderedDict = OrderedDict()
        self._overlay_cache: dict[tuple[int, int, int], pygame.Surface] = {}
        self._has_description = False
        self.log: list[tuple[str, pygame.Rect, str]] = []   # (text, rect, layer) of every text drawn
        self.layer = "hud"                    # "hud" | "help": what the log files the text under
        self.top_bottom = 0                   # y below the view's top-stack this frame (banners go lower)

    def begin_frame(self) -> None:
        self.log.clear()
        self.layer = "hud"
        self.top_bottom = 0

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
        self.log.append((s, rect.copy(), self.layer))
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
        # the right-hand block first; the left-hand items are drawn while they fit before it
        lc = GREEN if st.loop_hz >= 0.95 * st.target_hz else (AMBER if st.loop_hz >= 0.8 * st.target_hz else RED)
        fc = GREEN if st.fps >= 30 else (AMBER if st.fps >= 20 else RED)
        r = self.blit_text(dst, f"{st.fps:4.0f} fps", (bar.right - 12, cy), 22, fc, False, "midright")
        right = r.x
        if right - 140 > bar.x + 420:
            right = self.blit_text(dst, f"loop {st.loop_hz:4.1f} Hz", (r.x - 14, cy), 22, lc, False, "midright").x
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
        m, sec = divmod(max(st.elapsed_s, 0.0), 60.0)
        items = [(f"Episode {st.episode}", 28, WHITE, True, 22), (f"({st.saved} saved)", 22, GREY, False, 10),
                 (f"{int(m):02d}:{sec:04.1f}", 30, WHITE, True, 20), (f"seed {st.seed}", 22, GREY, False, 20)]
        x = r.right
        for text, size, color, bold, gap in items:
            w = self.text(text, size, color, bold).get_width()
            if x + gap + w + 12 > right:
                continue                      # no room: leave it out rather than draw over the rates
            r = self.blit_text(dst, text, (x + gap, cy), size, color, bold, "midleft")
            x = r.right
        self.top_bottom = max(self.top_bottom, bar.bottom)

    def draw_autonomy(self, dst: pygame.Surface, st: HudState, view: pygame.Rect) -> None:
        """Below the top bar: the supervisor's mode and why (a refusal, a takeover, a stop); at the
        bottom of the view: the model's scene description."""
        self._has_description = bool(st.description)
        if st.autonomy is None and st.mode == "manual" and not st.mode_note:
            return
        y = view.y + 44
        self.top_bottom = max(self.top_bottom, y + 28)
        label = st.mode.replace("_", " ").upper()
        text = f"{label}" + (f"  -  {st.mode_note}" if st.mode_note else "") + \
            ("" if st.autonomy is None else ("" if st.mode != "manual" else "  (Tab engages)"))
        r = pygame.Rect(view.x, y, view.w, 28)
        self.shade(dst, r, 140)
        self.blit_text(dst, self.fit(text, 22, view.w - 24, True), (view.x + 12, r.centery), 22,
                       MODE_COLORS.get(st.mode, WHITE), True, "midleft")
        if st.description:
            d = pygame.Rect(view.x, view.bottom - 30, view.w, 30)
            self.shade(dst, d, 150)
            self.blit_text(dst, self.fit(st.description, 20, view.w - 24), (view.x + 12, d.centery), 20, WHITE,
                           False, "midleft")

    def draw_messages(self, dst: pygame.Surface, msgs: list[tuple[str, str, float]], view: pygame.Rect) -> None:
        """msgs: (level, text, alpha 0..1), newest last; drawn bottom-up above the view's bottom edge."""
        y = view.bottom - (46 if self._has_description else 16)
        for level, text, a in reversed(msgs[-4:]):
            text = self.fit(text, 24, view.w - 40, True)
            surf = self.text(text, 24, LEVEL_COLORS.get(level, WHITE), True)
            rect = surf.get_rect(midbottom=(view.centerx, y))
            self.log.append((text, rect.copy(), self.layer))
            bg = rect.inflate(18, 8)
            self.shade(dst, bg, int(170 * a))
            if a < 1.0:
                surf = surf.copy()
                surf.set_alpha(int(255 * a))
            dst.blit(surf, rect)
            y = bg.top - 4

    def draw_banner(self, dst: pygame.Surface, st: HudState, view: pygame.Rect) -> None:
        if st.prompt:
            head, _, sub = st.prompt.partition("\n")
            self._banner(dst, view, head, (sub + "  -  " if sub else "") + "any other key cancels", AMBER)
        elif st.ended == "collision":
            self._banner(dst, view, "COLLISION", st.outcome_detail + "   -   Enter/N save, R discard", RED)
        elif st.ended == "timeout":
            self._banner(dst, view, "TIME-OUT", "Enter/N save, R discard", RED)
        elif st.paused:
            self._banner(dst, view, "PAUSED", "P resumes (keys held stay held)", WHITE)
        elif st.outcome == "success":
            head = "PARKED - ACCEPTED" if st.accepted else "PARKED"
            sub = f"{st.distance_m:.2f} m, {st.heading_err_deg:.1f} deg   -   Enter/N save & next"
            self._banner(dst, view, head, sub, GREEN, small=True)

    def fit(self, text: str, size: int, width: int, bold: bool = False) -> str:
        """`text`, cut with an ellipsis so that it is at most `width` px wide at `size`."""
        f = self.font(size, bold)
        if f.size(text)[0] <= width:
            return text
        while text and f.size(text + "...")[0] > width:
            text = text[:-1]
        return text.rstrip() + "..."

    def _fit_size(self, text: str, size: int, width: int, bold: bool, smallest: int = 14) -> int:
        while size > smallest and self.font(size, bold).size(text)[0] > width:
            size -= 2
        return size

    def _banner(self, dst, view, head, sub, color, small=False) -> pygame.Rect:
        """A boxed headline and a line below it, centred in the view below the top stack; both texts are
        shrunk (then cut) to fit inside the box, and the box inside the view, at any window size."""
        inner = max(view.w - 60, 40)                     # box at most view.w - 20, text padding 20 each side
        s1 = self._fit_size(head, 48 if small else 72, inner, True)
        s2 = self._fit_size(sub, 24, inner, False)
        head, sub = self.fit(head, s1, inner, True), self.fit(sub, s2, inner)
        h1, h2 = self.text(head, s1, color, True), self.text(sub, s2, WHITE)
        w = max(h1.get_width(), h2.get_width()) + 40
        rect = pygame.Rect(0, 0, w, h1.get_height() + h2.get_height() + 22)
        y = max(view.y + (70 if small else view.h // 3), self.top_bottom + 8)
        rect.midtop = (view.centerx, y)
        self.shade(dst, rect, 170)
        pygame.draw.rect(dst, color, rect, 2)
        r1 = h1.get_rect(midtop=(rect.centerx, rect.y + 8))
        r2 = h2.get_rect(midtop=(rect.centerx, rect.y + 12 + h1.get_height()))
        dst.blit(h1, r1)
        dst.blit(h2, r2)
        self.log += [(head, r1, self.layer), (sub, r2, self.layer)]
        self.banner_rect = rect
        return rect

    def draw_aids(self, dst: pygame.Surface, st: HudState, view: pygame.Rect, minimap_rect=None) -> None:
        """Below the top stack: the time-out countdown (its last 30 s) on the left; the remaining route
        under the minimap (or top right without one)."""
        top = max(self.top_bottom, view.y + 38) + 6
        bottom = top
        if st.time_left_s is not None and st.time_left_s <= COUNTDOWN_S:
            left = max(st.time_left_s, 0.0)
            color = RED if left <= 10.0 else AMBER
            text = f"{int(left // 60)}:{left % 60:04.1f} left"
            surf = self.text(text, 40, color, True)
            box = surf.get_rect(topleft=(view.x + 12, top)).inflate(16, 8)
            box.topleft = (view.x + 6, top)
            self.shade(dst, box, 160)
            r = self.blit_text(dst, text, (box.x + 8, box.y + 4), 40, color, True)
            bottom = max(bottom, box.bottom)
        if st.route_m is not None:
            text = f"route {st.route_m:.0f} m to {st.target_label}"
            if minimap_rect is not None:
                pos, anchor = (minimap_rect.right, minimap_rect.bottom + 4), "topright"
            else:
                pos, anchor = (view.right - 12, top + 4), "topright"
            surf = self.text(text, 24, WHITE, True)
            box = surf.get_rect(**{anchor: pos}).inflate(12, 6)
            self.shade(dst, box, 150)
            r = self.blit_text(dst, text, pos, 24, WHITE, True, anchor)
            bottom = max(bottom, box.bottom)
        if minimap_rect is not None:
            bottom = max(bottom, minimap_rect.bottom)
        self.top_bottom = max(self.top_bottom, bottom)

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
        mw = self.font(24, True).size(st.mode.upper())[0]
        my = y0 + 14 if rect.right - 16 - mw > gx + 4 * 44 + 6 else y0 + 72     # beside the gears, else below
        self.blit_text(dst, st.mode.upper(), (rect.right - 16, my), 24, MODE_COLORS.get(st.mode, BLUE), True,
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
        self.blit_text(dst, "steering (latch)" if st.steer_mode == "latch" else "steering (self-centring)",
                       (bx, by), 20, GREY)
        right = "FINE" if st.fine else (f"limit {st.speed_limit_kmh:.0f} km/h" if st.speed_limit_kmh else "")
        if right:
            self.blit_text(dst, right, (rect.right - 16, by), 20, AMBER if st.fine else GREY, st.fine, "topright")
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
        self.blit_text(dst, self.fit(label, 26, rect.right - 16 - x0, True), (x0, ty + 32), 26, oc, True)
        # park distance control (nearest echo front / rear / sides), right-aligned on the line below;
        # the outcome's detail takes what room is left on its left
        x = rect.right - 16
        if st.park_distances:
            for g in ("all", "side", "rear", "front"):
                if g not in st.park_distances:
                    continue
                d = st.park_distances[g]
                color = (GREEN if d >= 1.5 else (AMBER if d >= 0.5 else RED)) if math.isfinite(d) else DIM
                text = f"{g[0].upper()} {d:.1f}" if math.isfinite(d) else f"{g[0].upper()} -"
                r = self.blit_text(dst, text, (x, ty + 60), 22, color, True, "topright")
                x = r.x - 12
            x = self.blit_text(dst, "PDC m", (x, ty + 62), 20, GREY, False, "topright").x - 12
        if st.outcome_detail and st.outcome not in ("running", "success") and x - x0 > 40:
            self.blit_text(dst, self.fit(st.outcome_detail, 20, x - x0), (x0, ty + 62), 20, GREY)
        if rect.bottom - 22 > ty + 84:
            self.blit_text(dst, "H: keys", (rect.right - 16, rect.bottom - 8), 20, DIM, False, "bottomright")

    def draw_help(self, dst: pygame.Surface) -> pygame.Rect:
        """Every key, in two columns when the window is too short for one; the font shrinks until the
        box fits the window."""
        w, h = dst.get_size()
        prev, self.layer = self.layer, "help"
        sections = BINDINGS_HELP
        for size in (24, 22, 20, 18, 16, 14):
            key_w = max(self.font(size, True).size(k)[0] for _, rows in sections for k, _ in rows) + 16
            what_w = max(self.font(size).size(t)[0] for _, rows in sections for _, t in rows)
            col_w = 20 + key_w + what_w + 20
            row_h, head_h = size + 1, size + 6
            heights = [head_h + len(rows) * row_h + 8 for _, rows in sections]
            title_h, foot_h = 2 * size, size
            for ncols in (1, 2):
                cols, cur, used = [[]], 0, 0
                target = sum(heights) / ncols
                for i, hh in enumerate(heights):
                    if ncols == 2 and len(cols) == 1 and used >= target - 1e-9 and cur:
                        cols.append([])
                        used = 0
                    cols[-1].append(i)
                    used += hh
                    cur += 1
                box_h = title_h + max(sum(heights[i] for i in c) for c in cols) + foot_h + 24
                box_w = col_w * len(cols) + 20
                if box_w <= w - 16 and box_h <= h - 16:
                    break
            else:
                continue
            break
        box = pygame.Rect(0, 0, box_w, box_h)
        box.center = (w // 2, h // 2)
        self.shade(dst, box, 225)
        pygame.draw.rect(dst, BLUE, box, 2, border_radius=8)
        self.blit_text(dst, "Keys", (box.centerx, box.y + 8), int(1.6 * size), WHITE, True, "midtop")
        for ci, col in enumerate(cols):
            x = box.x + 10 + ci * col_w
            y = box.y + title_h + 12
            for i in col:
                section, rows = sections[i]
                self.blit_text(dst, section, (x + 10, y), size + 2, AMBER, True)
                y += head_h
                for key, what in rows:
                    self.blit_text(dst, key, (x + 20, y), size, WHITE, True)
                    self.blit_text(dst, what, (x + 20 + key_w, y), size, GREY)
                    y += row_h
                y += 8
        self.blit_text(dst, "H closes this help", (box.centerx, box.bottom - 6), max(size - 4, 12), DIM, False,
                       "midbottom")
        self.layer = prev
        self.help_rect = box
        return box
