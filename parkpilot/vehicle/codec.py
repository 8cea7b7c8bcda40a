"""The car's CAN messages: the DBC (cantools), the car profile (TOML), CRC-8 SAE J1850 checksums and
rolling counters, and the conversion between frames and the port's measurement types.

Checksum scheme (every message of the reference car, see the DBC's comments):

    CHECKSUM (byte 7) = CRC-8 SAE J1850 over  [frame_id & 0xFF, frame_id >> 8] + data[0:7]
    polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection (check value of b"123456789": 0x4B)
    COUNTER: 4 bits (bits 48..51), +1 modulo 16 per frame of that message

The frame ID is folded into the CRC (as AUTOSAR E2E's data ID is) so a frame that lands on the wrong ID
fails its check. Another car is another DBC plus a profile: the profile names the DBC, the counter and
checksum signal names, the message periods' timeout rule and each message's latency (receive time minus
the time the value is valid).
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from parkpilot.errors import ConfigError

PROFILE_DIR = Path(__file__).parent / "profiles"
DEFAULT_PROFILE = PROFILE_DIR / "parkpilot_car.toml"

# Autonomy states as the heartbeat carries them (the supervisor's Mode values).
AUTONOMY_STATES = ("manual", "engaged", "overriding", "soft_stop", "emergency_stop")
# States in which the car acts on parkpilot's requests: only these set the enable bits.
ACTUATING_STATES = frozenset({"engaged", "soft_stop", "emergency_stop"})
GEARS = ("P", "R", "N", "D")            # raw value = index
NO_ECHO_RAW = 4095                      # PDC distance raw value meaning "no echo"


# --- CRC-8 SAE J1850 -------------------------------------------------------------------------------

def _crc_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_J1850 = _crc_table(0x1D)


def crc8_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF). crc8_j1850(b"123456789") == 0x4B."""
    t = _J1850
    for b in data:
        crc = t[crc ^ b]
    return crc ^ 0xFF


def frame_checksum(frame_id: int, data: bytes | bytearray, skip: int = 7) -> int:
    """The CHECKSUM byte of a frame: over the ID (2 bytes, LE) and every data byte but the checksum's own
    (`skip`; byte 7 on the reference car, i.e. bytes 0..6)."""
    t = _J1850
    crc = t[0xFF ^ (frame_id & 0xFF)]
    crc = t[crc ^ ((frame_id >> 8) & 0xFF)]
    for i, b in enumerate(data):
        if i != skip:
            crc = t[crc ^ b]
    return crc ^ 0xFF


# --- profile -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CarProfile:
    """What parkpilot needs to know about a car beyond its DBC (a small TOML file, see profiles/)."""

    name: str
    dbc: Path
    bitrate: int = 500_000
    counter_signal: str = "COUNTER"
    checksum_signal: str = "CHECKSUM"
    timeout_factor: float = 10.0          # a message times out after factor x period ...
    timeout_max_s: float = 0.1            # ... at most this ...
    timeout_min_periods: float = 2.5      # ... and never under this many periods
    latency_s: dict = field(default_factory=dict)    # message -> receive time minus validity time, s
    tx: tuple[str, ...] = ("STEER_COMMAND", "LONG_COMMAND", "GEAR_COMMAND", "HEARTBEAT")
    vehicle: dict = field(default_factory=dict)      # VehicleParams overrides (geometry, steering ratio)
    source: str = ""

    def timeout(self, period_s: float) -> float:
        return max(min(self.timeout_factor * period_s, self.timeout_max_s), self.timeout_min_periods * period_s)


def load_profile(path: str | Path | None = None) -> CarProfile:
    path = Path(path) if path is not None else DEFAULT_PROFILE
    try:
        d = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read the car profile ({exc})", source=str(path)) from None
    try:
        dbc = (path.parent / d["dbc"]).resolve()
        t = d.get("timeouts", {})
        prof = CarProfile(
            name=str(d["name"]), dbc=dbc, bitrate=int(d.get("bitrate", 500_000)),
            counter_signal=str(d.get("counter_signal", "COUNTER")),
            checksum_signal=str(d.get("checksum_signal", "CHECKSUM")),
            timeout_factor=float(t.get("factor", 10.0)), timeout_max_s=float(t.get("max_s", 0.1)),
            timeout_min_periods=float(t.get("min_periods", 2.5)),
            latency_s={str(k): float(v) for k, v in d.get("latency_s", {}).items()},
            tx=tuple(str(m) for m in d.get("tx", {}).get("messages", CarProfile.tx)),
            vehicle=dict(d.get("vehicle", {})), source=str(path))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"bad or missing entry ({exc})", source=str(path)) from None
    return prof


# --- the codec ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MessageSpec:
    name: str
    frame_id: int
    length: int
    period_s: float
    timeout_s: float
    latency_s: float
    tx: bool                              # parkpilot sends it (on the whitelist)
    ranges: tuple[tuple[str, float, float], ...]     # (signal, min, max) plausibility from the DBC
    checksum_byte: int = 7                # where the CHECKSUM signal sits (a whole byte)
    counter_byte: int = 6                 # where the COUNTER signal sits: byte, shift, mask
    counter_shift: int = 0
    counter_mask: int = 0xF


class CarCodec:
    """Encode and decode the car's frames (one per profile; cheap to share)."""

    # The value tables, on the object too: the ECU simulator gets the codec injected and imports
    # nothing from this package (sim may not use vehicle).
    autonomy_states = AUTONOMY_STATES
    actuating_states = ACTUATING_STATES
    gears = GEARS
    no_echo_raw = NO_ECHO_RAW

    def __init__(self, profile: CarProfile | str | Path | None = None):
        import cantools
        self.profile = profile if isinstance(profile, CarProfile) else load_profile(profile)
        try:
            self.db = cantools.database.load_file(str(self.profile.dbc))
        except Exception as exc:            # cantools raises several kinds for a bad file
            raise ConfigError(f"cannot load the DBC ({exc})", source=str(self.profile.dbc)) from None
        p = self.profile
        self.specs: dict[int, MessageSpec] = {}
        self.by_name: dict[str, MessageSpec] = {}
        self._msgs = {}
        for m in self.db.messages:
            names = {s.name for s in m.signals}
            if p.counter_signal not in names or p.checksum_signal not in names:
                raise ConfigError(f"message {m.name} has no {p.counter_signal}/{p.checksum_signal} signal",
                                  source=str(p.dbc))
            if not m.cycle_time:
                raise ConfigError(f"message {m.name} has no GenMsgCycleTime", source=str(p.dbc))
            period = m.cycle_time / 1000.0
            ranges = tuple((s.name, float(s.minimum), float(s.maximum)) for s in m.signals
                           if s.name not in (p.counter_signal, p.checksum_signal)
                           and s.minimum is not None and s.maximum is not None)
            cs, ctr = m.get_signal_by_name(p.checksum_signal), m.get_signal_by_name(p.counter_signal)
            if cs.length != 8 or cs.start % 8 or cs.byte_order != "little_endian" or cs.start // 8 >= m.length:
                raise ConfigError(f"{m.name}.{cs.name} must be one whole byte", source=str(p.dbc))
            if ctr.byte_order != "little_endian" or ctr.start % 8 + ctr.length > 8 or ctr.length > 8:
                raise ConfigError(f"{m.name}.{ctr.name} must lie within one byte", source=str(p.dbc))
            spec = MessageSpec(m.name, m.frame_id, m.length, period, p.timeout(period),
                               p.latency_s.get(m.name, 0.0), m.name in p.tx, ranges, cs.start // 8,
                               ctr.start // 8, ctr.start % 8, (1 << ctr.length) - 1)
            self.specs[m.frame_id] = spec
            self.by_name[m.name] = spec
            self._msgs[m.frame_id] = m
        missing = [n for n in p.tx if n not in self.by_name]
        if missing:
            raise ConfigError(f"tx messages not in the DBC: {', '.join(missing)}", source=p.source or None)
        self.tx_ids = frozenset(self.by_name[n].frame_id for n in p.tx)
        self._counter_sig = {fid: m.get_signal_by_name(p.counter_signal) for fid, m in self._msgs.items()}

    def encode(self, name: str, values: dict, counter: int, *, strict: bool = True) -> bytes:
        """The frame's data with COUNTER set and CHECKSUM computed. strict=False lets a value outside its
        DBC range through (the ECU simulator's out-of-range fault)."""
        spec = self.by_name[name]
        msg = self._msgs[spec.frame_id]
        v = dict(values)
        v[self.profile.counter_signal] = counter & spec.counter_mask
        v[self.profile.checksum_signal] = 0
        data = bytearray(msg.encode(v, scaling=True, padding=False, strict=strict))
        data[spec.checksum_byte] = frame_checksum(spec.frame_id, data, spec.checksum_byte)
        return bytes(data)

    def checksum_ok(self, frame_id: int, data: bytes | bytearray) -> bool:
        spec = self.specs[frame_id]
        return len(data) == spec.length and data[spec.checksum_byte] == frame_checksum(frame_id, data,
                                                                                      spec.checksum_byte)

    def counter(self, frame_id: int, data: bytes | bytearray) -> int:
        spec = self.specs[frame_id]
        return (data[spec.counter_byte] >> spec.counter_shift) & spec.counter_mask

    def next_counter(self, frame_id: int, counter: int) -> int:
        return (counter + 1) & self.specs[frame_id].counter_mask

    def decode(self, frame_id: int, data: bytes | bytearray) -> dict:
        return self._msgs[frame_id].decode(bytes(data), decode_choices=False, scaling=True)


@lru_cache(maxsize=8)
def default_codec(profile: str | None = None) -> CarCodec:
    return CarCodec(profile)

