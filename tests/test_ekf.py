"""EKF: convergence, gating of GNSS jumps and relocalisation, input hygiene (NaN/inf, out-of-order),
late GNSS fused at its own timestamp, explicit initialisation; a hypothesis property test that random
garbage never yields a non-finite state."""
from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.estimation import Ekf, EkfConfig
from parkpilot.scene import DEFAULT_SCENE, load_scene
from parkpilot.sim.sensors import GnssConfig, SensorSuite, SensorSuiteConfig
from parkpilot.sim.world import SimConfig, World
from parkpilot.types import (Command, GearSample, Gear, GnssSample, ImuSample, PedalSample, SensorBundle,
                             SteeringSample, VehicleParams, WheelSpeedSample)

DT = 0.02
STEADY_GNSS = GnssConfig(drop_prob=0.0, outage_rate_hz=0.0)   # default noise, no random dropouts


def _command(t: float, v: float) -> Command:
    """2 s in P, forward at ~3 m/s weaving, stop, reverse with steering, stop."""
    if t < 2.0:
        return Command(0.0, 0.0, 0.5, Gear.P)
    if t < 14.0:
        sw = 2.0 * math.sin(0.9 * (t - 2.0))
        return Command(sw, 0.3 if v < 3.0 else 0.0, 0.0, Gear.D)
    if t < 16.0:
        return Command(0.0, 0.0, 0.8, Gear.D)
    if t < 20.0:
        return Command(-3.0, 0.1 if abs(v) < 1.5 else 0.0, 0.0, Gear.R)
    return Command(0.0, 0.0, 0.8, Gear.R)


@lru_cache(maxsize=None)
def record(seconds: float = 22.0, gnss: GnssConfig = STEADY_GNSS, seed: int = 5):
    """(bundles, truths, suite) of a scripted drive; cached, so treat the result as read-only."""
    scene = load_scene(DEFAULT_SCENE)
    ep = sample_episode(scene, seed, EpisodeConfig(occupancy=0.0, distance_class="long"))
    world = World(scene, ep, config=SimConfig(stop_on_collision=False))
    suite = SensorSuite(world, ep, replace(SensorSuiteConfig(), gnss=gnss, ultrasonic=None))
    bundles, truths = [], []
    for _ in range(int(round(seconds / DT))):
        world.step(_command(world.t, world.state.v))
        truths.append(world.truth())
        bundles.append(suite.collect(world))
    return tuple(bundles), tuple(truths), suite


def run(bundles, config: EkfConfig | None = None, ekf: Ekf | None = None):
    ekf = ekf or Ekf(VehicleParams(), config or EkfConfig())
    states = [ekf.process(b) for b in bundles]
    return ekf, states


def pos_err(est, tr) -> float:
    return math.hypot(est.x - tr.x, est.y - tr.y)


def with_gnss(bundles, f):
    """Copy of the bundles with every GNSS fix passed through f (which may return None to drop it)."""
    out = []
    for b in bundles:
        g = [f(s) for s in b.gnss]
        out.append(replace(b, gnss=[s for s in g if s is not None]))
    return out


# --- convergence ---------------------------------------------------------------------------------

def test_converges_on_short_drive():
    bundles, truths, suite = record()
    ekf, states = run(bundles)
    assert states[0] is None                        # no estimate before the first GNSS fix arrives
    assert ekf.initialized
    errs = [pos_err(s, t) for s, t in zip(states, truths) if s is not None and t.t > 10.0]
    yaw = [abs(math.remainder(s.yaw - t.yaw, 2 * math.pi)) for s, t in zip(states, truths)
           if s is not None and t.t > 10.0]
    assert np.sqrt(np.mean(np.square(errs))) < 0.25
    assert math.degrees(max(yaw)) < 1.0
    final, tr = states[-1], truths[-1]
    assert abs(final.v - tr.v) < 0.1
    # gyro bias (0.1-0.5 deg/s) learnt to a small fraction of itself
    bias_true = suite.imu.gyro_bias[2]
    bias_est = ekf.x[ekf.labels.index("gyro_bias")]
    assert abs(bias_est - bias_true) < math.radians(0.05), (math.degrees(bias_est), math.degrees(bias_true))
    # covariance exposed, labelled, symmetric positive definite
    assert final.cov.shape == (len(final.cov_labels),) * 2
    assert final.cov_labels[:3] == ("x", "y", "yaw")
    assert np.allclose(final.cov, final.cov.T)
    assert np.all(np.linalg.eigvalsh(final.cov) > 0)
    # pass-through of the driver inputs
    assert final.gear is Gear.R
    assert final.brake > 0.5
    assert ekf.stats["gnss_accepted"] > 150 and ekf.stats["relocalizations"] == 0


# --- GNSS jumps ----------------------------------------------------------------------------------

def _jump(t0: float, t1: float, dx: float = 20.0):
    return lambda s: replace(s, x=s.x + dx) if t0 <= s.t < t1 else s


def test_rejects_short_gnss_jump():
    bundles, truths, _ = record()
    jumped = with_gnss(bundles, _jump(10.0, 11.0))
    ekf, states = run(jumped)
    assert ekf.stats["gnss_rejected"] >= 10
    assert ekf.stats["relocalizations"] == 0
    i = int(round(11.5 / DT))
    assert pos_err(states[i], truths[i]) < 0.5
    clean, clean_states = run(bundles)
    assert clean.stats["gnss_rejected"] < 3


def test_relocalises_on_persistent_jump():
    bundles, truths, _ = record()
    jumped = with_gnss(bundles, _jump(8.0, 1e9))
    ekf, states = run(jumped)
    assert ekf.stats["relocalizations"] == 1
    # rejected for reloc_after_s first, then the filter follows the (now consistent) GNSS
    assert ekf.stats["gnss_rejected"] >= EkfConfig().reloc_min_samples
    i = int(round(7.9 / DT)) + 6
    assert pos_err(states[i], truths[i]) < 0.5       # the jump had not been believed yet
    final, tr = states[-1], truths[-1]
    assert math.hypot(final.x - (tr.x + 20.0), final.y - tr.y) < 0.6
    assert ekf.stats["gnss_accepted"] > 100


def test_scattered_outliers_do_not_relocalise():
    bundles, truths, _ = record()
    rng = np.random.default_rng(0)

    def scatter(s):
        if s.t > 6.0 and rng.random() < 0.7:
            return replace(s, x=s.x + rng.uniform(-30, 30), y=s.y + rng.uniform(-30, 30))
        return s
    ekf, states = run(with_gnss(bundles, scatter))
    assert ekf.stats["relocalizations"] == 0
    assert ekf.stats["gnss_rejected"] > 50
    assert pos_err(states[-1], truths[-1]) < 0.5


# --- input hygiene -------------------------------------------------------------------------------

def _inject_nan(bundles, every: int = 37):
    """Corrupt one sample of some kind in every `every`-th bundle; returns (corrupted, cleaned, count)."""
    bad, clean, n = [], [], 0
    kinds = ["imu", "wheel_speed", "steering", "gnss"]
    for i, b in enumerate(bundles):
        k = kinds[(i // every) % len(kinds)]
        samples = getattr(b, k)
        if i % every or not samples:
            bad.append(b)
            clean.append(b)
            continue
        s = samples[0]
        if k == "imu":
            s2 = replace(s, gyro=(s.gyro[0], s.gyro[1], math.nan))
        elif k == "wheel_speed":
            s2 = replace(s, speed=math.inf)
        elif k == "steering":
            s2 = replace(s, steering_wheel_angle=math.nan)
        else:
            s2 = replace(s, x=math.nan)
        bad.append(replace(b, **{k: [s2] + samples[1:]}))
        clean.append(replace(b, **{k: samples[1:]}))
        n += 1
    return bad, clean, n


def test_nan_inputs_are_ignored_and_counted():
    bundles, _, _ = record()
    bad, clean, n = _inject_nan(bundles)
    assert n > 10
    ekf_bad, s_bad = run(bad)
    ekf_clean, s_clean = run(clean)
    assert ekf_bad.stats["ignored_invalid"] == n
    assert np.all(np.isfinite(ekf_bad.x)) and np.all(np.isfinite(ekf_bad.P))
    # exactly as if the bad samples had never been sent
    np.testing.assert_array_equal(ekf_bad.x, ekf_clean.x)
    np.testing.assert_array_equal(ekf_bad.P, ekf_clean.P)


def test_out_of_order_input_is_ignored():
    bundles, _, _ = record()
    ekf, _ = run(bundles[:500])                       # up to t = 10 s
    x0, P0 = ekf.x, ekf.P
    stale = SensorBundle(t=10.0, imu=[ImuSample(2.0, (5.0, 0.0, 9.8), (0.0, 0.0, 1.0))],
                         wheel_speed=[WheelSpeedSample(2.0, 10.0)],
                         gnss=[GnssSample(3.0, 0.0, 0.0, 0.0, 0.3, 0.01)])
    ekf.process(stale)
    assert ekf.stats["ignored_out_of_order"] == 3
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)


def test_implausible_and_future_samples_are_invalid():
    bundles, _, _ = record()
    ekf, _ = run(bundles[:300])
    x0 = ekf.x
    junk = SensorBundle(t=6.0, imu=[ImuSample(6.0, (1e6, 0.0, 9.8), (0.0, 0.0, 0.0))],
                        steering=[SteeringSample(6.0, 1e3)],
                        gnss=[GnssSample(60.0, 1.0, 1.0, 0.0, 0.3, 0.01),         # 54 s in the future
                              GnssSample(5.9, 1.0, 1.0, 0.0, -1.0, 0.01)],
                        pedals=[PedalSample(6.0, math.nan, 0.0)], gear=[GearSample(6.0, "D")])
    ekf.process(junk)
    assert ekf.stats["ignored_invalid"] == 6
    np.testing.assert_array_equal(ekf.x, x0)


# --- latency -------------------------------------------------------------------------------------

def test_late_gnss_applied_at_its_own_timestamp():
    late, truths, _ = record(gnss=STEADY_GNSS)                       # 120 ms latency
    on_time, truths2, _ = record(gnss=replace(STEADY_GNSS, latency_s=0.0))
    assert truths == truths2
    assert any(s.t < b.t - 0.1 for b in late for s in b.gnss)
    # The last fixes of the late run are still in flight at the end: give both runs the same fixes.
    in_flight = late[-1].t - STEADY_GNSS.latency_s
    on_time = with_gnss(on_time, lambda s: s if s.t <= in_flight + 1e-9 else None)
    ekf_late, s_late = run(late)
    ekf_now, s_now = run(on_time)
    assert ekf_late.stats["replays"] > 100
    assert ekf_late.stats["gnss_accepted"] == ekf_now.stats["gnss_accepted"] > 150
    np.testing.assert_allclose(ekf_late.x, ekf_now.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ekf_late.P, ekf_now.P, rtol=0, atol=1e-12)

    # Fusing the same fixes at their arrival time instead is clearly worse while moving.
    def restamp(b):
        return replace(b, gnss=[replace(s, t=b.t) for s in b.gnss])
    ekf_naive, s_naive = run([restamp(b) for b in late])
    moving = [i for i, t in enumerate(truths) if abs(t.v) > 2.0]

    def rmse(states):
        return math.sqrt(np.mean([pos_err(states[i], truths[i]) ** 2 for i in moving]))
    assert rmse(s_naive) > 1.25 * rmse(s_late)           # 0.38 vs 0.26 m on this drive


def test_late_wheel_speed_is_fused_in_place():
    """Deliver every wheel-speed sample one bundle later than the sensor did: same result."""
    bundles, _, _ = record()
    shifted = []
    carry = []
    for b in bundles:
        shifted.append(replace(b, wheel_speed=carry))
        carry = b.wheel_speed
    ekf_a, _ = run(list(bundles[:-1]) + [replace(bundles[-1], wheel_speed=[])])
    ekf_b, _ = run(shifted)
    assert ekf_b.stats["replays"] > 500
    np.testing.assert_allclose(ekf_a.x, ekf_b.x, rtol=0, atol=1e-9)


# --- initialisation --------------------------------------------------------------------------------

def test_explicit_initialize():
    bundles, truths, _ = record()
    tr0 = truths[0]
    ekf = Ekf(VehicleParams(), EkfConfig())
    ekf.initialize(tr0.x, tr0.y, tr0.yaw, tr0.t)
    est = ekf.process(bundles[1])
    assert est is not None and pos_err(est, truths[1]) < 1e-3
    ekf, states = run(bundles, ekf=ekf)
    assert pos_err(states[-1], truths[-1]) < 0.4


def test_gnss_reported_accuracy_scales_trust():
    """A fix reporting 10x worse accuracy moves the state less."""
    bundles, _, _ = record()
    ekf, _ = run(bundles[:400])
    base = ekf.x
    fix = bundles[405].gnss[0] if bundles[405].gnss else next(s for b in bundles[400:] for s in b.gnss)
    moves = []
    for sigma in (fix.sigma_xy, 10 * fix.sigma_xy):
        e = Ekf(VehicleParams(), EkfConfig())
        e, _ = run(bundles[:400], ekf=e)
        e.process(SensorBundle(t=fix.t + 0.12, gnss=[replace(fix, x=fix.x + 0.8, sigma_xy=sigma)]))
        moves.append(abs(e.x[0] - base[0]))
    assert moves[1] < 0.5 * moves[0]


# --- property: garbage never makes the state non-finite -------------------------------------------

_BAD = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e6, -1e6, 0.0])
_FIELDS = {"imu": ["t", "a0", "a1", "g2"], "wheel_speed": ["t", "speed"], "steering": ["t", "steering_wheel_angle"],
           "gnss": ["t", "x", "y", "yaw", "sigma_xy", "sigma_yaw"], "pedals": ["t", "throttle", "brake"],
           "gear": ["t"]}


def _corrupt(s, fld: str, v: float):
    if fld in ("a0", "a1"):
        acc = list(s.accel)
        acc[int(fld[1])] = v
        return replace(s, accel=tuple(acc))
    if fld == "g2":
        return replace(s, gyro=(s.gyro[0], s.gyro[1], v))
    return replace(s, **{fld: v})


@st.composite
def _injections(draw):
    n = draw(st.integers(1, 12))
    out = []
    for _ in range(n):
        kind = draw(st.sampled_from(sorted(_FIELDS)))
        out.append((draw(st.integers(0, 299)), kind, draw(st.sampled_from(_FIELDS[kind])), draw(_BAD)))
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_injections())
def test_random_garbage_never_yields_non_finite_state(injections):
    bundles = list(record()[0][:300])
    for i, kind, fld, v in injections:
        samples = list(getattr(bundles[i], kind))
        if samples:
            samples[0] = _corrupt(samples[0], fld, v)
            bundles[i] = replace(bundles[i], **{kind: samples})
    ekf = Ekf(VehicleParams(), EkfConfig())
    for b in bundles:
        est = ekf.process(b)
        if est is not None:
            assert all(math.isfinite(v) for v in (est.x, est.y, est.yaw, est.v, est.yaw_rate, est.accel,
                                                    est.throttle, est.brake, est.steering_wheel_angle))
            assert np.all(np.isfinite(est.cov))
    assert ekf.initialized
    assert np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.P))
    assert np.all(np.linalg.eigvalsh(ekf.P) > -1e-9)
