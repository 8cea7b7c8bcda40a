"""GNSS from NMEA 0183 (for a car whose INS is not on CAN): checksums, GGA/RMC/HDT, the local frame."""
from __future__ import annotations

import math
import time

import can
import pytest

from parkpilot.errors import ConfigError
from parkpilot.vehicle.can import CanVehicle, CanVehicleConfig
from parkpilot.vehicle.nmea import LocalFrame, NmeaParser, heading_to_yaw, nmea_checksum_ok, parse_nmea


def sentence(body: str) -> str:
    x = 0
    for ch in body:
        x ^= ord(ch)
    return f"${body}*{x:02X}\r\n"


def test_checksum_and_the_classic_gga():
    gga = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
    assert nmea_checksum_ok(gga)
    s = parse_nmea(gga)
    assert s["type"] == "GGA" and s["lat"] == pytest.approx(48 + 7.038 / 60) and s["lon"] == pytest.approx(11 + 31 / 60)
    assert s["quality"] == 1 and s["hdop"] == pytest.approx(0.9)
    assert parse_nmea(gga.replace("*47", "*48")) is None                    # bad checksum
    assert parse_nmea(sentence("GNHDT,274.07,T"))["heading_deg"] == pytest.approx(274.07)
    assert parse_nmea(sentence("GPGSV,3,1,11")) is None                     # another type
    assert parse_nmea(sentence("GPGGA,1,xx,N")) is None                     # a broken field


def test_local_frame_and_heading():
    f = LocalFrame(48.0, 11.0)
    x, y = f.to_xy(48.0 + 100 / 111_200, 11.0)
    assert x == pytest.approx(0.0) and y == pytest.approx(100.0, rel=2e-3)
    x, _ = f.to_xy(48.0, 11.0 + 0.001)
    assert x == pytest.approx(74.6, abs=0.2)                                # 0.001 deg of longitude at 48 N
    assert heading_to_yaw(0.0) == pytest.approx(math.pi / 2)               # north
    assert heading_to_yaw(90.0) == pytest.approx(0.0)                      # east


def test_parser_pairs_fix_with_heading():
    p = NmeaParser((48.0, 11.0), latency_s=0.1, uere_m=1.5)
    assert p.feed(1.0, sentence("GPGGA,000001,4800.000,N,01100.000,E,1,08,1.0,0,M,0,M,,")) is None   # no heading
    p.feed(1.01, sentence("GPHDT,90.0,T"))
    s = p.feed(1.02, sentence("GPGGA,000001,4800.060,N,01100.000,E,4,12,0.8,0,M,0,M,,"))
    assert s.t == pytest.approx(0.92) and s.yaw == pytest.approx(0.0) and s.y == pytest.approx(111.2, rel=3e-3)
    assert s.sigma_xy == pytest.approx(1.2)
    assert p.feed(1.03, sentence("GPGGA,000001,4800.060,N,01100.000,E,0,00,,0,M,0,M,,")) is None     # no fix


def test_can_vehicle_takes_gnss_from_a_file(tmp_path):
    log = tmp_path / "gnss.nmea"
    log.write_text("".join(sentence("GPHDT,0.0,T") + sentence(f"GPGGA,0000{k:02d},4800.{k:03d},N,01100.000,E,1,08,1.0,0,M,0,M,,")
                           for k in range(5)))
    ch = "test-nmea"
    car = can.Bus(interface="virtual", channel=ch)
    v = CanVehicle(CanVehicleConfig(interface="virtual", channel=ch, realtime=False, nmea=str(log),
                                    nmea_datum=(48.0, 11.0)))
    try:
        got = []
        t_end = time.monotonic() + 3.0
        while len(got) < 5 and time.monotonic() < t_end:
            got += v.read().gnss
            time.sleep(0.01)
        assert len(got) == 5 and got[-1].y == pytest.approx(4 * 1.853, rel=5e-3)
        assert got[0].yaw == pytest.approx(math.pi / 2)
    finally:
        v.close()
        car.shutdown()
    with pytest.raises(ConfigError, match="datum"):
        CanVehicle(CanVehicleConfig(interface="virtual", channel=ch, nmea=str(log)))
