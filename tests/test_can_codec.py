"""The reference car's DBC, profile, CRC-8 SAE J1850 checksums and counters; the integrity monitor on
hand-made frames (one check per fault reason)."""
from __future__ import annotations

import math

import pytest

from parkpilot.errors import ConfigError
from parkpilot.vehicle.codec import (DEFAULT_PROFILE, CarCodec, crc8_j1850, default_codec, frame_checksum,
                                     load_profile)
from parkpilot.vehicle.integrity import CAN_ERR_BUSOFF, IntegrityConfig, IntegrityMonitor

SENSORS = ("WHEEL_SPEEDS", "STEERING_SENSOR", "ESC_IMU", "POWERTRAIN", "EPS_STATUS", "BYWIRE_STATUS",
           "GNSS_POSITION", "GNSS_HEADING", "PDC_FRONT", "PDC_REAR", "PDC_SIDE")
COMMANDS = ("STEER_COMMAND", "LONG_COMMAND", "GEAR_COMMAND", "HEARTBEAT")


@pytest.fixture(scope="module")
def codec():
    return default_codec()


def test_crc8_sae_j1850_check_value():
    # The catalogue check value of CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF).
    assert crc8_j1850(b"123456789") == 0x4B
    assert crc8_j1850(b"") == 0x00


def test_frame_checksum_covers_the_id_and_seven_bytes():
    data = bytes([1, 2, 3, 4, 5, 6, 7, 0])
    assert frame_checksum(0x0C0, data) == crc8_j1850(bytes([0xC0, 0x00]) + data[:7])
    assert frame_checksum(0x0C0, data) != frame_checksum(0x0C1, data)      # a frame on the wrong ID fails
    assert frame_checksum(0x0C0, data) == frame_checksum(0x0C0, data[:7] + b"\xff")   # byte 7 excluded


def test_dbc_has_the_issue_signals(codec):
    names = {m.name for m in codec.db.messages}
    assert set(SENSORS) | set(COMMANDS) <= names
    sig = {s.name for m in codec.db.messages for s in m.signals}
    for s in ("WHEEL_SPEED_FL", "WHEEL_SPEED_FR", "WHEEL_SPEED_RL", "WHEEL_SPEED_RR", "STEER_ANGLE", "STEER_RATE",
              "YAW_RATE", "LONG_ACCEL", "LAT_ACCEL", "GEAR", "ACCEL_PEDAL", "BRAKE_PEDAL", "BRAKE_SWITCH",
              "DRIVER_TORQUE", "BYWIRE_READY", "BYWIRE_FAULT", "STEER_ANGLE_REQ", "STEER_REQ_ENABLE",
              "THROTTLE_REQ", "BRAKE_REQ", "LONG_REQ_ENABLE", "GEAR_REQ", "AUTONOMY_STATE"):
        assert s in sig, s
    for m in codec.db.messages:          # every message: counter + checksum, a period, 8 bytes
        assert {"COUNTER", "CHECKSUM"} <= {s.name for s in m.signals}
        assert m.cycle_time and m.length == 8
    assert "CRC-8 SAE J1850" in (DEFAULT_PROFILE.parent.parent / "dbc" / "parkpilot_car.dbc").read_text()


def test_profile_timeouts_and_tx_whitelist(codec):
    s = codec.by_name
    assert s["ESC_IMU"].timeout_s == pytest.approx(0.1)          # 10 x 10 ms
    assert s["WHEEL_SPEEDS"].timeout_s == pytest.approx(0.1)     # 10 x 20 ms capped at 100 ms
    assert s["GNSS_HEADING"].timeout_s == pytest.approx(0.25)    # never under 2.5 periods
    assert codec.tx_ids == {s[n].frame_id for n in COMMANDS}
    assert all(not s[n].tx for n in SENSORS)


def test_encode_decode_roundtrip(codec):
    data = codec.encode("ESC_IMU", {"YAW_RATE": -0.1234, "LONG_ACCEL": 1.5, "LAT_ACCEL": -0.25}, 7)
    assert codec.checksum_ok(0x0C0, data) and codec.counter(0x0C0, data) == 7
    v = codec.decode(0x0C0, data)
    assert v["YAW_RATE"] == pytest.approx(-0.1234) and v["LONG_ACCEL"] == pytest.approx(1.5)
    with pytest.raises(Exception):
        codec.encode("ESC_IMU", {"YAW_RATE": 9.0, "LONG_ACCEL": 0, "LAT_ACCEL": 0}, 0)   # outside its range


def test_bad_profile_is_one_config_error(tmp_path):
    p = tmp_path / "car.toml"
    p.write_text('name = "x"\n')
    with pytest.raises(ConfigError, match="car.toml"):
        load_profile(p)
    p.write_text('name = "x"\ndbc = "missing.dbc"\n')
    with pytest.raises(ConfigError, match="DBC"):
        CarCodec(p)


# --- the integrity monitor, frame by frame ---------------------------------------------------------

def _frames(codec, name, n, t0=0.0, start_counter=0, values=None):
    spec = codec.by_name[name]
    vals = values or {"YAW_RATE": 0.01, "LONG_ACCEL": 0.1, "LAT_ACCEL": 0.0}
    out = []
    for k in range(n):
        v = dict(vals, YAW_RATE=0.01 + 0.0001 * k) if name == "ESC_IMU" else vals
        out.append((t0 + k * spec.period_s, spec.frame_id, codec.encode(name, v, start_counter + k)))
    return out


def _mon(codec):
    return IntegrityMonitor(codec, watch=frozenset({codec.by_name["ESC_IMU"].frame_id}))


def test_good_frames_are_trusted(codec):
    m = _mon(codec)
    for t, fid, d in _frames(codec, "ESC_IMU", 30):
        assert m.feed(t, fid, d) is not None
        m.check(t)
    assert m.faults() == () and m.stats.bad == 0


@pytest.mark.parametrize("damage, reason", [
    (lambda d: d[:7] + bytes([d[7] ^ 1]), "checksum"),
    (lambda d: d[:7], "dlc"),
])
def test_damaged_frame_rejected(codec, damage, reason):
    m = _mon(codec)
    fr = _frames(codec, "ESC_IMU", 10)
    for t, fid, d in fr[:5]:
        m.feed(t, fid, d)
    t, fid, d = fr[5]
    assert m.feed(t, fid, damage(d)) is None
    assert m.faults() == (f"{reason}:ESC_IMU",)
    assert m.events[-1].t == t


def test_counter_repeat_skip_and_frozen(codec):
    m = _mon(codec)
    fr = _frames(codec, "ESC_IMU", 12)
    for t, fid, d in fr[:4]:
        m.feed(t, fid, d)
    t, fid, d = fr[3]
    assert m.feed(t + 0.01, fid, d) is None                          # the same frame again
    assert "frozen:ESC_IMU" in m.faults()
    repeat = codec.encode("ESC_IMU", {"YAW_RATE": 0.5, "LONG_ACCEL": 0, "LAT_ACCEL": 0}, 3)
    assert m.feed(t + 0.02, fid, repeat) is None
    assert "counter_repeat:ESC_IMU" in m.faults()
    skipped = codec.encode("ESC_IMU", {"YAW_RATE": 0.6, "LONG_ACCEL": 0, "LAT_ACCEL": 0}, 6)
    assert m.feed(t + 0.03, fid, skipped) is None
    assert "counter_skip:ESC_IMU" in m.faults()


def test_out_of_range_value(codec):
    m = IntegrityMonitor(codec)
    spec = codec.by_name["WHEEL_SPEEDS"]
    d = codec.encode("WHEEL_SPEEDS", {"WHEEL_SPEED_FL": 38.0, "WHEEL_SPEED_FR": 1, "WHEEL_SPEED_RL": 1,
                                      "WHEEL_SPEED_RR": 1, "WHEEL_DIRECTION": 1}, 0, strict=False)
    assert m.feed(0.0, spec.frame_id, d) is None
    assert m.faults() == ("range:WHEEL_SPEEDS",)
    assert "WHEEL_SPEED_FL = 38" in m.events[0].detail


def test_timeout_and_recovery(codec):
    m = IntegrityMonitor(codec, IntegrityConfig(hold_s=0.5), watch=frozenset({0x0C0}))
    fr = _frames(codec, "ESC_IMU", 40)
    for t, fid, d in fr[:10]:
        m.feed(t, fid, d)
        m.check(t)
    last = fr[9][0]
    assert m.check(last + 0.1) == ()                                 # exactly at the limit: fine
    assert m.check(last + 0.11) == ("timeout:ESC_IMU",)
    for t, fid, d in fr[25:]:                                        # frames resume (any counter)
        m.feed(t, fid, d)
        m.check(t)
    assert m.faults() == ("timeout:ESC_IMU",)                        # held ...
    assert m.check(fr[-1][0] + 0.06 + 0.5) != ()                     # ... (silent again: timed out anew)


def test_leaky_counter_drops_a_flaky_message(codec):
    m = _mon(codec)
    fr = _frames(codec, "ESC_IMU", 40)
    trusted = []
    for k, (t, fid, d) in enumerate(fr):
        if k % 2 == 1 and k < 20:
            d = d[:7] + bytes([d[7] ^ 0xFF])
        trusted.append(m.feed(t, fid, d) is not None)
    assert "unreliable:ESC_IMU" not in m.faults()      # one bad, one good: the bucket never fills
    m2 = _mon(codec)
    for k, (t, fid, d) in enumerate(fr):
        bad = 5 <= k < 12
        r = m2.feed(t, fid, d[:7] + bytes([d[7] ^ 0xFF]) if bad else d)
        if k == 12:
            assert r is None                           # good, but the bucket is still over its limit
    assert "unreliable:ESC_IMU" in m2.faults()


def test_error_frames_bus_off_and_babbling(codec):
    m = IntegrityMonitor(codec)
    for k in range(3):
        m.feed(0.01 * k, 0x004, b"", is_error_frame=True)
    assert "error_frames:bus" in m.faults()
    m.feed(0.05, CAN_ERR_BUSOFF, b"", is_error_frame=True)
    assert "bus_off:bus" in m.faults()
    m = IntegrityMonitor(codec)
    for k in range(25):
        m.feed(0.001 * k, 0x001, bytes(8))
    assert m.faults() == ("babbling:0x001",)
    m = IntegrityMonitor(codec)                         # parkpilot's own frames are not foreign
    for k in range(50):
        m.feed(0.001 * k, codec.by_name["HEARTBEAT"].frame_id, bytes(8))
    assert m.faults() == ()


def test_all_messages_time_out_before_any_frame(codec):
    m = IntegrityMonitor(codec)
    m.check(0.0)
    faults = m.check(0.3)
    assert {f"timeout:{n}" for n in SENSORS} == set(faults)
    assert all(math.isfinite(e.t) for e in m.events)


# --- anything on the bus: the decoder never raises ------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(sorted(default_codec().specs) + [0x001, 0x7FF]),
                          st.binary(min_size=0, max_size=8), st.booleans(), st.booleans()), max_size=40))
def test_decoder_survives_any_frames(frames):
    from parkpilot.vehicle.can import CanDecoder
    codec = default_codec()
    dec = CanDecoder(codec)
    t = 0.0
    for fid, data, fix_crc, err in frames:
        t += 0.003
        if fix_crc and len(data) == 8 and fid in codec.specs:
            data = data[:7] + bytes([frame_checksum(fid, data)])      # a valid frame with arbitrary content
        dec.feed(t, fid, data, is_error_frame=err and fid == 0x001)
        if len(frames) % 5 == 0:
            b = dec.flush(t)
            for s in b.wheel_speed + b.steering + b.pedals + b.imu + b.gnss:
                assert all(math.isfinite(v) for v in (s.t,))
    dec.flush(t + 1.0)


def test_counter_and_checksum_positions_come_from_the_dbc(tmp_path):
    dbc = (DEFAULT_PROFILE.parent.parent / "dbc" / "parkpilot_car.dbc").read_text()
    # ESC_IMU with its checksum in byte 0 and a 3-bit counter at bits 60..62
    dbc = dbc.replace(' SG_ YAW_RATE : 0|16@1- (0.0001,0) [-3|3] "rad/s" PARKPILOT\n SG_ LONG_ACCEL : 16|16@1-',
                      ' SG_ YAW_RATE : 8|16@1- (0.0001,0) [-3|3] "rad/s" PARKPILOT\n SG_ LONG_ACCEL : 24|16@1-')
    dbc = dbc.replace(' SG_ LAT_ACCEL : 32|16@1- (0.001,0) [-15|15] "m/s2" PARKPILOT\n SG_ COUNTER : 48|4@1+ (1,0) [0|15] "" PARKPILOT\n SG_ CHECKSUM : 56|8@1+',
                      ' SG_ LAT_ACCEL : 40|16@1- (0.001,0) [-15|15] "m/s2" PARKPILOT\n SG_ COUNTER : 60|3@1+ (1,0) [0|7] "" PARKPILOT\n SG_ CHECKSUM : 0|8@1+')
    (tmp_path / "c.dbc").write_text(dbc)
    (tmp_path / "c.toml").write_text('name = "c"\ndbc = "c.dbc"\n')
    codec = CarCodec(tmp_path / "c.toml")
    spec = codec.by_name["ESC_IMU"]
    assert (spec.checksum_byte, spec.counter_byte, spec.counter_shift, spec.counter_mask) == (0, 7, 4, 7)
    m = IntegrityMonitor(codec, watch=frozenset({spec.frame_id}))
    for k in range(20):                                  # wraps at 8
        d = codec.encode("ESC_IMU", {"YAW_RATE": 0.001 * k, "LONG_ACCEL": 0, "LAT_ACCEL": 0}, k)
        assert codec.counter(spec.frame_id, d) == k % 8 and codec.checksum_ok(spec.frame_id, d)
        assert m.feed(0.01 * k, spec.frame_id, d) is not None
    assert m.faults() == ()
