"""KeyboardDriver: the person at the keyboard, as a Driver.

The app feeds it key presses and releases (pygame key names, e.g. "w", "up", "space"); act() turns the
held keys into a Command every control tick:

- W / Up: throttle. The pedal ramps up while the key is held and back down on release.
- S / Down: brake, ramped the same way. Space: full brake at once (and throttle cut).
- A / D, Left / Right: turn the steering wheel. Two modes (`steer_mode`, L toggles them):
  "centre" (the default of this config): the wheel moves at a rate (gently for a tap, faster while the
  key stays down) and self-centres when released. "latch" (the drive app's default): each press steps
  the wheel by `latch_step_deg`, a key held past `latch_repeat_s` keeps turning it at the rate, and on
  release the wheel stays where it was left; E centres it.
- Shift held: fine control. Steps and steering rates shrink by `fine_frac` and the throttle cap by
  `fine_throttle_frac` (a slow creep into the slot).
- `speed_limit_kmh`: a speed limiter (as the expert has): throttle fades out as the speed nears it
  (`fine_speed_limit_kmh` with Shift held).
- G: toggle D <-> R. Only at standstill; otherwise ignored, with a message for the HUD.

The car starts in D with the brake held ("auto hold"): while it stands still and no throttle is asked
for, the driver holds `hold_brake`, so a person reading the HUD never creeps into anything. Throttle
releases the hold; when moving in D/R without pedals the car creeps, as an automatic does.

The driver is pure logic (no pygame): times come from the bundles, so a replayed key sequence gives the
same commands bit for bit.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from parkpilot.types import Command, EgoState, Gear, SensorBundle, VehicleParams

# action -> key names (pygame.key.name spelling)
BINDINGS: dict[str, tuple[str, ...]] = {
    "throttle": ("w", "up"),
    "brake": ("s", "down"),
    "left": ("a", "left"),
    "right": ("d", "right"),
    "full_brake": ("space",),
    "gear": ("g",),
    "fine": ("left shift", "right shift"),
    "centre": ("e",),
    "steer_mode": ("l",),
}
_ACTION_OF = {key: action for action, keys in BINDINGS.items() for key in keys}
STEER_MODES = ("centre", "latch")
_PRESS_ACTIONS = ("gear", "centre", "steer_mode")     # one request per press, no held state


@dataclass(frozen=True)
class KeyboardConfig:
    """Ramp rates and limits. Pedals are fractions in [0, 1]; times in seconds; angles of the steering
    wheel in degrees (the HUD's unit) per second."""

    throttle_max: float = 0.5            # pedal with W held: half throttle is ~1.5 m/s^2, plenty in a lot
    throttle_rise_s: float = 0.6         # 0 -> throttle_max while held
    throttle_fall_s: float = 0.15        # throttle_max -> 0 after release
    brake_max: float = 0.8               # S held (Space gives 1.0)
    brake_rise_s: float = 0.35
    brake_fall_s: float = 0.1
    steer_rate_deg_s: float = 450.0      # steering-wheel speed once a key has been held steer_accel_s
    steer_initial_frac: float = 0.35     # fraction of that rate right after the press (fine taps)
    steer_accel_s: float = 0.3
    center_rate_deg_s: float = 600.0     # self-centring speed after release
    self_centre: bool = True             # in "centre" mode: self-centre on release
    steer_mode: str = "centre"           # "centre" | "latch" (L toggles it while driving)
    latch_step_deg: float = 30.0         # steering-wheel step per press in latch mode (2 deg of road wheel)
    latch_repeat_s: float = 0.35         # a key held longer than this turns the wheel at the rate
    fine_frac: float = 0.2               # Shift held: steps and rates times this (6 deg per press)
    fine_throttle_frac: float = 0.5      # Shift held: throttle cap times this
    speed_limit_kmh: float | None = None     # speed limiter (None: none)
    fine_speed_limit_kmh: float | None = None    # with Shift held (None: speed_limit_kmh)
    speed_limit_band_kmh: float = 2.0    # throttle fades to 0 over this band below the limit
    steer_max_deg: float | None = None   # None: the car's lock (VehicleParams.max_steering_wheel_angle)
    hold_brake: float = 0.4              # auto hold at standstill without throttle; 0 disables it
    standstill_speed: float = 0.05       # m/s: gear changes and auto hold below this
    initial_gear: Gear = Gear.D
    default_dt: float = 0.02             # first tick (no previous bundle time)
    max_dt: float = 0.1                  # a stall never turns into a jump of the wheel or pedals

    def __post_init__(self):
        for name in ("throttle_rise_s", "throttle_fall_s", "brake_rise_s", "brake_fall_s", "steer_accel_s",
                     "default_dt", "max_dt"):
            if not getattr(self, name) > 0:
                raise ValueError(f"KeyboardConfig.{name} must be positive")
        if self.steer_mode not in STEER_MODES:
            raise ValueError(f"KeyboardConfig.steer_mode must be one of {STEER_MODES}, got {self.steer_mode!r}")
        for name in ("throttle_max", "brake_max", "hold_brake", "fine_frac", "fine_throttle_frac"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"KeyboardConfig.{name} must be in [0, 1]")


def _approach(value: float, target: float, step: float) -> float:
    if value < target:
        return min(value + step, target)
    return max(value - step, target)


class KeyboardDriver:
    name = "keyboard"
    role = "person"                      # loop.ROLE_PERSON: the supervisor hands control back to it

    def __init__(self, params: VehicleParams | None = None, config: KeyboardConfig = KeyboardConfig()):
        self.params = params or VehicleParams()
        self.config = config
        lock = self.params.max_steering_wheel_angle
        self.steer_max = min(math.radians(config.steer_max_deg), lock) if config.steer_max_deg else lock
        self._messages: deque[str] = deque(maxlen=16)
        self.reset()

    # --- episode lifecycle ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything held and start over in the initial gear (a new episode)."""
        self.held: set[str] = set()          # held actions
        self._held_keys: dict[str, str] = {}  # key name -> action
        self.gear: Gear = self.config.initial_gear
        self.throttle = 0.0
        self.brake = 0.0
        self.steering = 0.0                  # steering-wheel angle, rad (+ left)
        self._target = 0.0                   # latch mode: where the wheel is going
        self._steer_held_s = 0.0
        self._steer_dir = 0
        self._gear_requests = 0
        self._steps: list[float] = []        # latch mode: one signed step (in latch steps) per press since act()
        self._centre_requests = 0
        self._mode_requests = 0
        self.steer_mode: str = self.config.steer_mode
        self._last_t: float | None = None
        self.holding = False                 # auto hold active on the last tick
        self.gear_pressed = False            # G was pressed for the last act()
        self._messages.clear()

    # --- input --------------------------------------------------------------------------------------
    @staticmethod
    def handles(key: str) -> bool:
        return key in _ACTION_OF

    def key_down(self, key: str) -> bool:
        """A key went down. Returns whether this driver uses the key."""
        action = _ACTION_OF.get(key)
        if action is None:
            return False
        if action in _PRESS_ACTIONS:
            if key not in self._held_keys:      # auto-repeat or a duplicate event is one press
                if action == "gear":
                    self._gear_requests += 1
                elif action == "centre":
                    self._centre_requests += 1
                else:
                    self._mode_requests += 1
            self._held_keys[key] = action
            return True
        if action in ("left", "right") and key not in self._held_keys:    # a step, fine if Shift is held
            fine = self.config.fine_frac if "fine" in self.held else 1.0
            self._steps.append(fine if action == "left" else -fine)
        self._held_keys[key] = action
        self.held = set(self._held_keys.values())
        return True

    def key_up(self, key: str) -> bool:
        action = _ACTION_OF.get(key)
        if action is None:
            return False
        self._held_keys.pop(key, None)
        self.held = set(self._held_keys.values())
        return True

    @property
    def held_keys(self) -> list[str]:
        """Key names currently held (the app records their release when it lets go of them)."""
        return sorted(self._held_keys)

    def release_all(self) -> None:
        """Every key up at once (the window lost focus: no key stays stuck down)."""
        self._held_keys.clear()
        self.held = set()

    def pop_messages(self) -> list[str]:
        """Messages for the HUD since the last call (gear changes, refused gear changes)."""
        out = list(self._messages)
        self._messages.clear()
        return out

    # --- for the supervisor ---------------------------------------------------------------------------
    def touching(self) -> dict[str, bool]:
        """What the person is touching in the last act(): brake (S or Space), steer (A/D), throttle (W),
        gear (G pressed). The supervisor hands control back on any of them while engaged."""
        held = self.held
        return {"brake": bool(held & {"brake", "full_brake"}), "steer": bool(held & {"left", "right", "centre"}),
                "throttle": "throttle" in held, "gear": self.gear_pressed}

    def follow(self, ego: EgoState, command: Command | None = None) -> None:
        """While the autonomy drives: the wheel and the gear follow the car and the pedals rest, so a
        takeover starts from where the car is (no jump of the wheel, no surprise shift)."""
        if math.isfinite(ego.steering_wheel_angle):
            self.steering = min(max(ego.steering_wheel_angle, -self.steer_max), self.steer_max)
            self._target = self.steering
        if ego.gear in (Gear.D, Gear.R):
            self.gear = ego.gear
        self.throttle = 0.0
        self.brake = 0.0

    # --- the Driver interface -----------------------------------------------------------------------
    def act(self, ego: EgoState, bundle: SensorBundle) -> Command:
        cfg = self.config
        t = bundle.t
        dt = cfg.default_dt if self._last_t is None else min(max(t - self._last_t, 0.0), cfg.max_dt)
        self._last_t = t
        held = self.held
        stopped = abs(ego.v) < cfg.standstill_speed
        fine = "fine" in held
        while self._mode_requests:
            self._mode_requests -= 1
            self.steer_mode = "latch" if self.steer_mode == "centre" else "centre"
            self._target = self.steering
            self._messages.append("Steering: latch (keys step the wheel, it stays where left; E centres)"
                                  if self.steer_mode == "latch" else "Steering: self-centring")

        # Gear: each press of G is one request, honoured only at standstill.
        self.gear_pressed = self._gear_requests > 0
        while self._gear_requests:
            self._gear_requests -= 1
            if stopped:
                self.gear = Gear.R if self.gear is Gear.D else Gear.D
                self._messages.append(f"Gear {self.gear.value}")
            else:
                self._messages.append(f"Stop the car to change gear (G ignored at {abs(ego.v) * 3.6:.0f} km/h)")

        # Pedals.
        if "full_brake" in held:
            self.throttle, self.brake = 0.0, 1.0
        else:
            want_th = self.throttle_cap(ego.v, fine) if "throttle" in held else 0.0
            rate = cfg.throttle_max / (cfg.throttle_rise_s if want_th > self.throttle else cfg.throttle_fall_s)
            self.throttle = _approach(self.throttle, want_th, rate * dt)
            want_br = cfg.brake_max if "brake" in held else 0.0
            if self.brake > cfg.brake_max:          # coming down from a full (Space) brake
                rate = 1.0 / cfg.brake_fall_s
            else:
                rate = cfg.brake_max / (cfg.brake_rise_s if want_br > self.brake else cfg.brake_fall_s)
            self.brake = _approach(self.brake, want_br, rate * dt)
        brake = self.brake
        self.holding = False
        if stopped and "throttle" not in held and cfg.hold_brake > brake:
            brake = cfg.hold_brake
            self.holding = True
        throttle = self.throttle if brake == 0.0 else 0.0   # the brake pedal wins, as in a real car

        # Steering wheel: rate limited, accelerating while held; self-centring on release ("centre" mode)
        # or stepped per press and held where left ("latch" mode).
        direction = ("left" in held) - ("right" in held)
        steps, self._steps = self._steps, []
        centre, self._centre_requests = self._centre_requests > 0, 0
        if self.steer_mode == "latch":
            self._latch(direction, steps, centre, fine, dt)
            self._steer_dir = direction
            return Command(self.steering, throttle, brake, self.gear)
        if direction:
            self._steer_held_s = self._steer_held_s + dt if direction == self._steer_dir else dt
            frac = min(1.0, cfg.steer_initial_frac + (1.0 - cfg.steer_initial_frac) * self._steer_held_s
                       / cfg.steer_accel_s)
            step = math.radians(cfg.steer_rate_deg_s) * frac * dt * (cfg.fine_frac if fine else 1.0)
            self.steering = _approach(self.steering, direction * self.steer_max, step)
        else:
            self._steer_held_s = 0.0
            if cfg.self_centre:
                self.steering = _approach(self.steering, 0.0, math.radians(cfg.center_rate_deg_s) * dt)
        self._steer_dir = direction
        return Command(self.steering, throttle, brake, self.gear)

    def throttle_cap(self, v: float, fine: bool = False) -> float:
        """The most throttle W gives at speed `v` (m/s): the cap (smaller with Shift), faded to 0 over the
        limiter's band below the speed limit."""
        cfg = self.config
        cap = cfg.throttle_max * (cfg.fine_throttle_frac if fine else 1.0)
        limit = cfg.fine_speed_limit_kmh if fine and cfg.fine_speed_limit_kmh is not None else cfg.speed_limit_kmh
        if limit is None:
            return cap
        band = max(cfg.speed_limit_band_kmh, 1e-3)
        return cap * min(max((limit - abs(v) * 3.6) / band, 0.0), 1.0)

    def _latch(self, direction: int, steps: list[int], centre: bool, fine: bool, dt: float) -> None:
        cfg = self.config
        scale = cfg.fine_frac if fine else 1.0
        if centre:
            self._target = 0.0
        else:
            for d in steps:
                self._target += d * math.radians(cfg.latch_step_deg)
            if direction:
                self._steer_held_s = self._steer_held_s + dt if direction == self._steer_dir else dt
                if self._steer_held_s > cfg.latch_repeat_s:     # held: keep turning at the rate
                    self._target += direction * math.radians(cfg.steer_rate_deg_s) * scale * dt
            else:
                self._steer_held_s = 0.0
        self._target = min(max(self._target, -self.steer_max), self.steer_max)
        self.steering = _approach(self.steering, self._target, math.radians(cfg.steer_rate_deg_s) * dt)
