"""GNSS from an NMEA 0183 stream (a receiver's serial port, or a file): GGA position, HDT heading (RMC
course over ground when there is no HDT and the car moves), as GnssSample in the scene's local
east-north frame. For a car whose INS is not on CAN.

    src = NmeaGnss("/dev/ttyACM0", datum=(48.137154, 11.576124))    # lat, lon of the scene's origin
    samples = src.poll()           # GnssSample list since the last poll, on the vehicle's clock

Sentences are checked (the `*hh` checksum must match) and parsed here (GGA, RMC, HDT, any talker):
three sentence types do not need a dependency. Positions go to the local frame by the equirectangular
approximation on the WGS-84 ellipsoid around the datum (under 1 cm error within 1 km). A sample's time
is its receive time minus `latency_s`; its sigma is `hdop x uere_m` (GGA has no accuracy field).
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from parkpilot.errors import ConfigError
from parkpilot.types import GnssSample

_A = 6378137.0                       # WGS-84 semi-major axis, m
_E2 = 6.69437999014e-3               # first eccentricity squared


def nmea_checksum_ok(line: str) -> bool:
    line = line.strip()
    if not line.startswith(("$", "!")) or "*" not in line:
        return False
    body, _, cs = line[1:].partition("*")
    x = 0
    for ch in body:
        x ^= ord(ch)
    try:
        return int(cs[:2], 16) == x
    except ValueError:
        return False


def _deg(value: str, hemi: str) -> float:
    """ddmm.mmmm / dddmm.mmmm + N/S/E/W -> signed degrees."""
    if not value:
        return math.nan
    dot = value.index(".") if "." in value else len(value)
    d = float(value[: dot - 2]) + float(value[dot - 2:]) / 60.0
    return -d if hemi in ("S", "W") else d


def parse_nmea(line: str) -> dict | None:
    """One sentence -> {"type": "GGA"|"RMC"|"HDT", ...}; None for another type or a bad checksum/field."""
    if not nmea_checksum_ok(line):
        return None
    f = line.strip()[1:].split("*")[0].split(",")
    kind = f[0][-3:]
    try:
        if kind == "GGA":
            return {"type": "GGA", "lat": _deg(f[2], f[3]), "lon": _deg(f[4], f[5]), "quality": int(f[6] or 0),
                    "sats": int(f[7] or 0), "hdop": float(f[8]) if f[8] else math.nan}
        if kind == "RMC":
            return {"type": "RMC", "valid": f[2] == "A", "lat": _deg(f[3], f[4]), "lon": _deg(f[5], f[6]),
                    "speed_mps": float(f[7]) * 0.514444 if f[7] else math.nan,
                    "course_deg": float(f[8]) if f[8] else math.nan}
        if kind == "HDT":
            return {"type": "HDT", "heading_deg": float(f[1]) if f[1] else math.nan}
    except (IndexError, ValueError):
        return None
    return None


@dataclass(frozen=True)
class LocalFrame:
    """The scene's east-north frame: its origin's latitude and longitude (degrees)."""

    lat0: float
    lon0: float

    def to_xy(self, lat: float, lon: float) -> tuple[float, float]:
        phi = math.radians(self.lat0)
        s = math.sin(phi)
        rn = _A / math.sqrt(1.0 - _E2 * s * s)                    # prime vertical radius
        rm = rn * (1.0 - _E2) / (1.0 - _E2 * s * s)               # meridian radius
        return math.radians(lon - self.lon0) * rn * math.cos(phi), math.radians(lat - self.lat0) * rm


def heading_to_yaw(heading_deg: float) -> float:
    """True heading (clockwise from north) -> yaw (counter-clockwise from east), rad."""
    return math.remainder(math.radians(90.0 - heading_deg), 2 * math.pi)


class NmeaParser:
    """Sentences in, GnssSample out: one per GGA with a fix, with the freshest heading."""

    def __init__(self, datum: tuple[float, float], *, latency_s: float = 0.05, uere_m: float = 1.0,
                 sigma_yaw: float = math.radians(0.5), heading_max_age_s: float = 0.5, min_course_speed: float = 1.0):
        self.frame = LocalFrame(*datum)
        self.latency_s, self.uere_m, self.sigma_yaw = latency_s, uere_m, sigma_yaw
        self.heading_max_age_s, self.min_course_speed = heading_max_age_s, min_course_speed
        self._heading: tuple[float, float] | None = None          # (t, yaw)
        self.rejected = 0

    def feed(self, t_rx: float, line: str) -> GnssSample | None:
        s = parse_nmea(line)
        if s is None:
            self.rejected += line.strip().startswith("$")
            return None
        if s["type"] == "HDT" and math.isfinite(s["heading_deg"]):
            self._heading = (t_rx, heading_to_yaw(s["heading_deg"]))
        elif s["type"] == "RMC" and s["valid"] and math.isfinite(s["course_deg"]) \
                and s["speed_mps"] >= self.min_course_speed and (self._heading is None or
                                                                 t_rx - self._heading[0] > self.heading_max_age_s):
            self._heading = (t_rx, heading_to_yaw(s["course_deg"]))
        elif s["type"] == "GGA" and s["quality"] > 0 and math.isfinite(s["lat"]) and math.isfinite(s["lon"]):
            h = self._heading
            if h is None or t_rx - h[0] > self.heading_max_age_s:
                return None                                      # the EKF needs a heading with the fix
            x, y = self.frame.to_xy(s["lat"], s["lon"])
            hdop = s["hdop"] if math.isfinite(s["hdop"]) else 2.0
            return GnssSample(t_rx - self.latency_s, x, y, h[1], max(hdop * self.uere_m, 0.01), self.sigma_yaw)
        return None


class NmeaGnss:
    """An NMEA source read on its own thread (a serial device opened as a file, or a log file played at
    `file_rate_hz` sentences per second); poll() hands out the samples since the last poll."""

    def __init__(self, source: str | Path, datum: tuple[float, float], *, clock=None, file_rate_hz: float = 0.0,
                 **parser_kw):
        self.path = Path(source)
        try:
            self._f = open(self.path, "r", errors="replace", newline="")
        except OSError as exc:
            raise ConfigError(f"cannot open the NMEA source ({exc})", source=str(source), field="--nmea") from None
        self.clock = clock or time.monotonic
        self.parser = NmeaParser(datum, **parser_kw)
        self._period = 1.0 / file_rate_hz if file_rate_hz > 0 else 0.0
        self._lock = threading.Lock()
        self._out: list[GnssSample] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nmea", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for line in self._f:
            if self._stop.is_set():
                break
            s = self.parser.feed(self.clock(), line)
            if s is not None:
                with self._lock:
                    self._out.append(s)
            if self._period:
                time.sleep(self._period)

    def poll(self) -> list[GnssSample]:
        with self._lock:
            out, self._out = self._out, []
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._f.close()
