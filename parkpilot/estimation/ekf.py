"""Ekf: raw measurements (SensorBundle) -> EgoState. The same code runs on the simulator and the real car:
it never sees ground truth.

Every measurement is fused at its own validity time. The filter keeps a short, time-ordered log of the
inputs it has fused (IMU, wheel speed, steering, GNSS) with the state after each; a measurement that
arrives late (GNSS: ~120 ms) rolls the filter back to its timestamp, is fused there, and the later
inputs are replayed. The result is the same as if it had arrived on time.

Input hygiene: non-finite or implausible samples are ignored (stats["ignored_invalid"]), samples older
than the log are ignored (stats["ignored_out_of_order"]); neither can touch the state. Innovations are
chi-square gated per sensor (counted rejections). If GNSS is rejected for `reloc_after_s` with all the
rejected fixes agreeing with one another (a real jump, not noise), the position is re-initialised from
GNSS with inflated covariance (stats["relocalizations"]).
"""
from __future__ import annotations

import bisect
import heapq
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from parkpilot.estimation.config import EkfConfig
from parkpilot.estimation.filter import GatedEkf
from parkpilot.estimation.model import (BA, BG, DOFF, EX, EY, EYAW, KS, LABELS, N, V, X, Y, YAW,
                                        gnss_model, initial_covariance, kinematic_model, pose_residual,
                                        wheel_model)
from parkpilot.types import (EgoState, Gear, GnssSample, ImuSample, SensorBundle, SteeringSample,
                             VehicleParams, WheelSpeedSample)

_PRIO = {"init": -1, "imu": 0, "wheel": 1, "steering": 2, "gnss": 3}   # order of equal timestamps
_STATS = ("gnss_accepted", "gnss_rejected", "wheel_rejected", "steering_rejected", "relocalizations",
          "velocity_resets", "ignored_invalid", "ignored_out_of_order", "before_init", "replays",
          "numerical_resets")


@dataclass(frozen=True)
class InitPose:
    """An explicit initialisation (Ekf.initialize), logged like a measurement so replays keep it."""

    t: float
    x: float
    y: float
    yaw: float
    v: float
    cov: np.ndarray | None


@dataclass(slots=True)
class _Event:
    t: float
    prio: int
    seq: int
    kind: str
    sample: object
    snap: tuple | None = None          # filter state after this event was applied
    first: bool = True                 # not applied yet: stats and relocalisation logic run once
    action: str = ""                   # "reloc": this GNSS fix relocalised the filter (replayed as such)

    @property
    def key(self) -> tuple[float, int, int]:
        return (self.t, self.prio, self.seq)


def _key(e: _Event) -> tuple[float, int, int]:
    return (e.t, e.prio, e.seq)


_sum = np.add.reduce          # = ndarray.sum() (axis None), without its Python-level wrapper


def _finite(*vals) -> bool:
    try:
        return all(map(math.isfinite, vals))
    except TypeError:
        return False


@dataclass
class _Passthrough:
    """Latest driver-input samples (not estimated, just handed on)."""

    steering_t: float = -math.inf
    steering: float = 0.0
    pedals_t: float = -math.inf
    throttle: float = 0.0
    brake: float = 0.0
    gear_t: float = -math.inf
    gear: Gear = Gear.P


class Ekf:
    def __init__(self, params: VehicleParams | None = None, config: EkfConfig | None = None):
        self.params = params or VehicleParams()
        self.config = cfg = config or EkfConfig()
        self._gate1 = float(chi2.ppf(cfg.gate_prob, 1))
        self._gate3 = float(chi2.ppf(cfg.gate_prob, 3))
        self._kf = GatedEkf(cfg)
        self._seq = itertools.count()
        self.stats: dict[str, int] = dict.fromkeys(_STATS, 0)
        self._log: list[_Event] = []
        self._pass = _Passthrough()
        self._reloc_window: list[tuple[float, float, float, float]] = []   # (t, dx, dy, dyaw) rejected
        # Filter run-time state (snapshotted with x and P).
        self._init = False
        self._t = -math.inf
        self._imu: tuple[float, float] | None = None                         # (accel_x, gyro_z)
        self._last_ws = 0.0
        self._ws_reject_since: float | None = None

    # --- public -----------------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._init

    @property
    def t(self) -> float:
        return self._t

    @property
    def x(self) -> np.ndarray:
        """State vector (N,), order in `labels`."""
        return self._kf.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        return self._kf.P.copy()

    labels = LABELS

    def initialize(self, x: float, y: float, yaw: float, t: float, v: float = 0.0,
                   cov: np.ndarray | None = None) -> None:
        """Start the filter at a known pose (e.g. the car was parked where it was switched off). Without
        this call the filter starts itself from the first GNSS fix."""
        if cov is not None:
            cov = np.array(cov, dtype=float)
        if not _finite(x, y, yaw, t, v) or (cov is not None and (cov.shape != (N, N)
                                                                 or not np.all(np.isfinite(cov)))):
            self.stats["ignored_invalid"] += 1
            return
        self._insert([_Event(t, _PRIO["init"], next(self._seq), "init", InitPose(t, x, y, yaw, v, cov))])

    def process(self, bundle: SensorBundle) -> EgoState | None:
        """Fuse everything in the bundle; returns the estimate at bundle.t (None until initialised)."""
        t_ref = bundle.t if _finite(bundle.t) else (self._t if self._init else math.inf)
        events = []
        for kind, samples in (("imu", bundle.imu), ("wheel", bundle.wheel_speed),
                              ("steering", bundle.steering), ("gnss", bundle.gnss)):
            prio = _PRIO[kind]
            for s in samples:
                if self._valid(kind, s, t_ref):
                    events.append(_Event(s.t, prio, next(self._seq), kind, s))
                else:
                    self.stats["ignored_invalid"] += 1
        self._passthrough(bundle, [e.sample for e in events if e.kind == "steering"], t_ref)
        events.sort(key=_key)
        self._insert(events)
        return self.estimate(bundle.t)

    def estimate(self, t: float | None = None) -> EgoState | None:
        """The current estimate, extrapolated (mean only) to t if t is a little ahead of the filter."""
        if not self._init:
            return None
        xs = self._kf.x[:, 0]
        px, py, yaw, v = float(xs[X]), float(xs[Y]), float(xs[YAW]), float(xs[V])
        a, w = self._imu if self._imu is not None else (xs[BA], xs[BG])
        w, a = float(w - xs[BG]), float(a - xs[BA])
        t_out = self._t
        if t is not None and _finite(t) and 0.0 < t - self._t <= self.config.max_future_s:
            dt = t - self._t
            ym = yaw + 0.5 * w * dt
            px, py = px + v * dt * math.cos(ym), py + v * dt * math.sin(ym)
            yaw, v, t_out = math.remainder(yaw + w * dt, 2 * math.pi), v + a * dt, t
        pt = self._pass
        return EgoState(t=t_out, x=px, y=py, yaw=yaw, v=v, yaw_rate=w, accel=a,
                        steering_wheel_angle=pt.steering,
                        wheel_angle=pt.steering / self.params.steering_ratio - float(xs[DOFF]),
                        throttle=pt.throttle, brake=pt.brake, gear=pt.gear,
                        cov=self._kf.P.copy(), cov_labels=LABELS)

    # --- input checks -----------------------------------------------------------------------------
    def _valid(self, kind: str, s, t_ref: float) -> bool:
        try:
            return self._check(kind, s, t_ref)
        except (TypeError, ValueError, AttributeError):
            return False

    def _check(self, kind: str, s, t_ref: float) -> bool:
        c = self.config
        t = getattr(s, "t", None)
        if not _finite(t) or t > t_ref + c.max_future_s:
            return False
        if kind == "imu":
            if not isinstance(s, ImuSample) or len(s.accel) != 3 or len(s.gyro) != 3:
                return False
            return (_finite(*s.accel, *s.gyro) and max(map(abs, s.accel)) <= c.max_abs_accel
                    and max(map(abs, s.gyro)) <= c.max_abs_gyro)
        if kind == "wheel":
            return isinstance(s, WheelSpeedSample) and _finite(s.speed) and abs(s.speed) <= c.max_abs_speed
        if kind == "steering":
            return (isinstance(s, SteeringSample) and _finite(s.steering_wheel_angle)
                    and abs(s.steering_wheel_angle) <= c.max_abs_steering)
        if kind == "gnss":
            return (isinstance(s, GnssSample) and _finite(s.x, s.y, s.yaw, s.sigma_xy, s.sigma_yaw)
                    and abs(s.x) <= c.max_abs_position and abs(s.y) <= c.max_abs_position
                    and s.sigma_xy >= 0 and s.sigma_yaw >= 0)
        return False

    def _passthrough(self, b: SensorBundle, steering: list[SteeringSample], t_ref: float) -> None:
        """`steering`: the bundle's valid steering samples (already checked for fusion), in order."""
        pt, c = self._pass, self.config
        for s in steering:
            if s.t >= pt.steering_t:
                pt.steering_t, pt.steering = s.t, s.steering_wheel_angle
        for s in b.pedals:
            ok = _finite(s.t, s.throttle, s.brake) and s.t <= t_ref + c.max_future_s
            if ok and s.t >= pt.pedals_t:
                pt.pedals_t = s.t
                pt.throttle, pt.brake = min(max(s.throttle, 0.0), 1.0), min(max(s.brake, 0.0), 1.0)
            elif not ok:
                self.stats["ignored_invalid"] += 1
        for s in b.gear:
            ok = _finite(s.t) and isinstance(s.gear, Gear) and s.t <= t_ref + c.max_future_s
            if ok and s.t >= pt.gear_t:
                pt.gear_t, pt.gear = s.t, s.gear
            elif not ok:
                self.stats["ignored_invalid"] += 1

    # --- event log: in-order fusion, rollback and replay -----------------------------------------
    def _insert(self, events: list[_Event]) -> None:
        if not events:
            return
        log = self._log
        if log:
            oldest = log[0].key
            fresh = [e for e in events if e.key > oldest]
            self.stats["ignored_out_of_order"] += len(events) - len(fresh)
            events = fresh
            if not events:
                return
        i = bisect.bisect_right(log, events[0].key, key=_key)
        if i < len(log):
            # Late arrival: back to the state just before it, then everything from there in time order.
            tail = log[i:]
            del log[i:]
            self._restore(log[i - 1].snap)
            self.stats["replays"] += 1
            stream = heapq.merge(tail, events, key=_key)
        else:
            stream = events
        for e in stream:
            self._apply(e)
            e.snap = self._snapshot()
            log.append(e)
        # Forget what is older than the history window (but keep the newest event as the anchor).
        cut = bisect.bisect_left(log, (log[-1].t - self.config.history_s,), key=_key)
        if cut:
            del log[:min(cut, len(log) - 1)]

    # Snapshots hold kf.x and kf.P themselves, not copies: the filter replaces those arrays on every
    # predict and update, and the few in-place edits (_writable) copy them first, so a logged array is
    # never modified.
    def _snapshot(self) -> tuple:
        kf = self._kf
        return (kf.x, kf.P, self._init, self._t, self._imu, self._last_ws, self._ws_reject_since)

    def _restore(self, snap: tuple) -> None:
        self._kf.x, self._kf.P, self._init, self._t, self._imu, self._last_ws, self._ws_reject_since = snap

    def _writable(self) -> tuple[np.ndarray, np.ndarray]:
        """kf.x and kf.P as fresh copies, to be modified in place (they may be held by a snapshot)."""
        kf = self._kf
        kf.x, kf.P = kf.x.copy(), kf.P.copy()
        return kf.x, kf.P

    def _apply(self, e: _Event) -> None:
        # The state before e is the last logged snapshot (events are applied in log order).
        before = self._log[-1].snap if self._log else self._snapshot()
        try:
            self._apply_unchecked(e)
        except (np.linalg.LinAlgError, ValueError, OverflowError, ZeroDivisionError):
            self._kf.x = np.full((N, 1), np.nan)        # handled just below
        if not (math.isfinite(_sum(self._kf.x, None)) and math.isfinite(_sum(self._kf.P, None))):
            # Defence in depth: inputs are validated, so this should never happen; if it does, the
            # event is dropped and the state is the one before it.
            self._restore(before)
            if e.first:
                self.stats["numerical_resets"] += 1
        e.first = False

    def _apply_unchecked(self, e: _Event) -> None:
        k, s = e.kind, e.sample
        if k == "init":
            self._start(s.x, s.y, s.yaw, s.t, s.v, s.cov)
            return
        if not self._init:
            if k == "imu":
                self._imu = (s.accel[0], s.gyro[2])
            elif k == "wheel":
                self._last_ws = s.speed
            elif k == "gnss":
                self._start(s.x, s.y, s.yaw, s.t, self._last_ws, None)
                return
            if e.first:
                self.stats["before_init"] += 1
            return
        if k == "imu":
            # An IMU sample describes the motion over the interval that ends at its timestamp.
            self._imu = (s.accel[0], s.gyro[2])
            self._predict_to(s.t)
            return
        self._predict_to(s.t)            # other sensors: hold the latest IMU input up to their time
        if k == "wheel":
            self._update_wheel(e)
        elif k == "steering":
            self._update_steering(e)
        elif k == "gnss":
            self._update_gnss(e)

    def _start(self, x, y, yaw, t, v, cov) -> None:
        kf, c = self._kf, self.config
        kf.x = np.zeros((N, 1))
        kf.x[X, 0], kf.x[Y, 0], kf.x[YAW, 0], kf.x[V, 0] = x, y, math.remainder(yaw, 2 * math.pi), v
        kf.P = np.array(cov, dtype=float) if cov is not None else initial_covariance(c)
        self._init, self._t, self._ws_reject_since = True, t, None

    def _predict_to(self, t: float) -> None:
        dt = t - self._t
        if dt <= 0.0:
            return
        xs = self._kf.x
        accel, gyro = self._imu if self._imu is not None else (xs[BA, 0], xs[BG, 0])
        while dt > 1e-12:
            h = min(dt, self.config.max_predict_dt)
            self._kf.predict(u=(accel, gyro, h))
            dt -= h
        self._t = t

    # --- measurement updates ----------------------------------------------------------------------
    def _update_wheel(self, e: _Event) -> None:
        s, kf = e.sample, self._kf
        H, hx, r = wheel_model(kf.x, self.config, s.speed)
        ok, _ = kf.gated_update_scalar(s.speed, H, hx, r, self._gate1)
        self._last_ws = s.speed
        if ok:
            self._ws_reject_since = None
            return
        if e.first:
            self.stats["wheel_rejected"] += 1
        if self._ws_reject_since is None:
            self._ws_reject_since = s.t
        elif s.t - self._ws_reject_since >= self.config.wheel_reset_s:
            # Every wheel sample disagrees with the speed estimate for a second: the estimate is wrong.
            x, P = self._writable()
            P[V, :] = 0.0
            P[:, V] = 0.0
            P[V, V] = self.config.init_sigma_v ** 2
            x[V, 0] = s.speed / (1.0 + x[KS, 0])
            self._ws_reject_since = None
            if e.first:
                self.stats["velocity_resets"] += 1

    def _update_steering(self, e: _Event) -> None:
        if self._imu is None:
            return
        kf, p = self._kf, self.params
        H, hx, r = kinematic_model(kf.x, self.config, e.sample.steering_wheel_angle, p.steering_ratio,
                                   p.wheelbase)
        ok, _ = kf.gated_update_scalar(self._imu[1], H, hx, r, self._gate1)
        if not ok and e.first:
            self.stats["steering_rejected"] += 1

    def _update_gnss(self, e: _Event) -> None:
        s, kf, c = e.sample, self._kf, self.config
        if e.action == "reloc":
            self._relocalize(s, self._reloc_yaw_of(e))
            return
        z = np.array([[s.x], [s.y], [s.yaw]])
        H, hx, R = gnss_model(kf.x, c, s.sigma_xy, s.sigma_yaw)
        res = pose_residual(z, hx)
        ok, _ = kf.gated_update(z, H, hx, R, self._gate3, residual=pose_residual)
        if not e.first:
            return
        if ok:
            self.stats["gnss_accepted"] += 1
            self._reloc_window.clear()
            return
        self.stats["gnss_rejected"] += 1
        w = self._reloc_window
        r = (s.t, float(res[0, 0]), float(res[1, 0]), float(res[2, 0]))
        if w:
            mx = float(np.median([q[1] for q in w]))
            my = float(np.median([q[2] for q in w]))
            if math.hypot(r[1] - mx, r[2] - my) > c.reloc_consistency_m:
                w.clear()                # not the same offset: scattered outliers, start over
        w.append(r)
        if len(w) >= c.reloc_min_samples and w[-1][0] - w[0][0] >= c.reloc_after_s:
            yaw_med = float(np.median([q[3] for q in w]))
            e.action = "reloc"
            e.sample = _RelocFix(s, abs(yaw_med) > c.reloc_yaw_reset)
            self._relocalize(s, abs(yaw_med) > c.reloc_yaw_reset)
            self.stats["relocalizations"] += 1
            w.clear()

    @staticmethod
    def _reloc_yaw_of(e: _Event) -> bool:
        return e.sample.reset_yaw if isinstance(e.sample, _RelocFix) else False

    def _relocalize(self, s, reset_yaw: bool) -> None:
        """Position (and yaw, if it too disagrees) from this fix; their correlations with the rest of the
        state are dropped and their variances inflated, so the next fixes pull the filter in quickly."""
        s = s.fix if isinstance(s, _RelocFix) else s
        c = self.config
        x, P = self._writable()
        P0 = initial_covariance(c)
        idx = [X, Y, EX, EY] + ([YAW, EYAW] if reset_yaw else [])
        P[idx, :] = 0.0
        P[:, idx] = 0.0
        for i in idx:
            for j in idx:
                P[i, j] = P0[i, j]
        P[X, X] *= c.reloc_inflation
        P[Y, Y] *= c.reloc_inflation
        x[X, 0], x[Y, 0], x[EX, 0], x[EY, 0] = s.x, s.y, 0.0, 0.0
        if reset_yaw:
            P[YAW, YAW] *= c.reloc_inflation
            x[YAW, 0], x[EYAW, 0] = s.yaw, 0.0


@dataclass(frozen=True)
class _RelocFix:
    """A GNSS fix that triggered a relocalisation (and whether it reset yaw), so replays repeat it."""

    fix: GnssSample
    reset_yaw: bool

    @property
    def t(self) -> float:
        return self.fix.t
