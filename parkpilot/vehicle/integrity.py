"""Integrity of the received CAN traffic, as opendbc does it: a value is trusted only after its frame
passed the checksum and counter checks; every message times out; bad frames fill a leaky counter;
error frames and bus-off are seen.

    mon = IntegrityMonitor(codec)
    values = mon.feed(t, frame_id, data, is_error_frame=False)   # dict of signals, or None: not trusted
    mon.check(t)                                                 # timeouts, once per control tick
    mon.faults()          # ("checksum:ESC_IMU", "timeout:WHEEL_SPEEDS", ...) -> SupervisorInputs.faults
    mon.events            # FaultEvent(t, fault, detail): when each fault (re)appeared, and why

Fault strings are `reason:subject` and stay the same while the condition lasts (the supervisor logs a
fault when it first appears and soft-stops on any). Reasons:

    checksum        CRC-8 mismatch                   counter_repeat  counter did not advance
    counter_skip    counter jumped (a lost frame)     frozen          byte-identical frame repeated
    range           a signal outside its DBC range   dlc             wrong frame length
    timeout         no good frame for timeout_s      unreliable      leaky counter over its limit
    error_frames    error frames on the bus          bus_off         a controller went bus-off
    babbling        a flood of frames with IDs the car does not send
    tx_conflict     another node sends on one of parkpilot's command IDs (CanVehicle)
    bywire_fault / eps_fault / bywire_not_ready      reported by the car itself (see can.py)

A fault raised by a bad frame stays active for `hold_s` after its last occurrence and until the
message's leaky counter has drained (one good frame drains one bad one); while the counter is at or
over `leaky_limit` the message's values are not used at all (opendbc's MAX_WRONG_COUNTERS rule).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from parkpilot.vehicle.codec import NO_ECHO_RAW, CarCodec

CAN_ERR_BUSOFF = 0x40            # SocketCAN error class bit in an error frame's ID (linux/can/error.h)


@dataclass(frozen=True)
class IntegrityConfig:
    hold_s: float = 1.0                  # a fault stays reported this long after it was last seen
    leaky_limit: int = 5                 # bad frames (net of good ones) before a message is dropped
    leaky_max: int = 20
    error_frame_window_s: float = 0.1
    error_frame_limit: int = 3           # error frames in the window -> "error_frames"
    babble_window_s: float = 0.1
    babble_limit: int = 20               # frames with foreign IDs in the window -> "babbling"
    frozen_repeats: int = 1              # byte-identical repeats of a frame that make it 'frozen'


@dataclass(frozen=True)
class FaultEvent:
    t: float
    fault: str
    detail: str = ""

    def to_dict(self) -> dict:
        return {"t": self.t, "fault": self.fault, "detail": self.detail}


@dataclass
class _Rx:
    last_t: float | None = None          # last good frame
    last_counter: int | None = None
    last_data: bytes | None = None
    repeats: int = 0
    unread: int = 0                      # frames rejected before their counter could be read
    leaky: int = 0
    frames: int = 0
    bad: int = 0


@dataclass
class _Active:
    since: float
    last: float
    condition: bool = False              # still true (timeouts, car-reported faults): held regardless


@dataclass
class IntegrityStats:
    frames: int = 0
    good: int = 0
    bad: int = 0
    error_frames: int = 0
    foreign: int = 0
    by_reason: dict = field(default_factory=dict)


class IntegrityMonitor:
    def __init__(self, codec: CarCodec, config: IntegrityConfig = IntegrityConfig(), *,
                 watch: frozenset[int] | None = None):
        """watch: the IDs to check (default: every message the car sends, i.e. not parkpilot's own)."""
        self.codec, self.config = codec, config
        self.watch = watch if watch is not None else frozenset(
            fid for fid, s in codec.specs.items() if not s.tx)
        self.rx = {fid: _Rx() for fid in self.watch}
        self._active: dict[str, _Active] = {}
        self.events: list[FaultEvent] = []
        self.stats = IntegrityStats()
        self._t0: float | None = None
        self._errors: deque = deque()
        self._foreign: deque = deque()
        self._checks = tuple((fid, codec.specs[fid]) for fid in sorted(self.watch))

    # --- faults -----------------------------------------------------------------------------------
    def raise_fault(self, t: float, fault: str, detail: str = "", *, condition: bool = False) -> None:
        a = self._active.get(fault)
        if a is None:
            self._active[fault] = _Active(t, t, condition)
            self.events.append(FaultEvent(t, fault, detail))
            reason = fault.split(":", 1)[0]
            self.stats.by_reason[reason] = self.stats.by_reason.get(reason, 0) + 1
        else:
            a.last, a.condition = max(a.last, t), condition or a.condition

    def clear_condition(self, fault: str) -> None:
        a = self._active.get(fault)
        if a is not None:
            a.condition = False

    def faults(self) -> tuple[str, ...]:
        return tuple(sorted(self._active))

    def _bad(self, t: float, fid: int, st: _Rx, reason: str, detail: str) -> None:
        st.bad += 1
        st.leaky = min(st.leaky + 1, self.config.leaky_max)
        self.stats.bad += 1
        name = self.codec.specs[fid].name
        self.raise_fault(t, f"{reason}:{name}", detail)
        if st.leaky >= self.config.leaky_limit:
            self.raise_fault(t, f"unreliable:{name}", f"{st.leaky} bad frames not yet made up by good ones")

    # --- frames -----------------------------------------------------------------------------------
    def feed(self, t: float, frame_id: int, data: bytes | bytearray, *, is_error_frame: bool = False,
             is_extended: bool = False) -> dict | None:
        """Check one received frame at time t; return its decoded signals if they can be trusted."""
        self.stats.frames += 1
        if self._t0 is None:
            self._t0 = t
        if is_error_frame:
            self._error_frame(t, frame_id)
            return None
        st = self.rx.get(frame_id) if not is_extended else None
        if st is None:
            if frame_id not in self.codec.tx_ids or is_extended:
                self._foreign_frame(t, frame_id)
            return None
        st.frames += 1
        spec = self.codec.specs[frame_id]
        data = bytes(data)
        if len(data) != spec.length:
            st.unread += 1
            self._bad(t, frame_id, st, "dlc", f"{len(data)} bytes, expected {spec.length}")
            return None
        if not self.codec.checksum_ok(frame_id, data):
            st.unread += 1
            self._bad(t, frame_id, st, "checksum", f"got 0x{data[spec.checksum_byte]:02X}")
            return None
        counter = self.codec.counter(frame_id, data)
        prev_data, prev_counter = st.last_data, st.last_counter
        st.last_data = data
        if prev_data == data:
            st.repeats += 1
            if st.repeats >= self.config.frozen_repeats:
                self._bad(t, frame_id, st, "frozen", f"identical frame x{st.repeats + 1}")
                return None
        else:
            st.repeats = 0
        fresh = st.last_t is None or t - st.last_t > spec.timeout_s
        unread, st.unread = st.unread, 0
        if prev_counter is not None and not fresh:
            step = (counter - prev_counter) & spec.counter_mask
            if counter == prev_counter:
                st.last_counter = counter
                self._bad(t, frame_id, st, "counter_repeat", f"counter {counter} again")
                return None
            if not 1 <= step <= 1 + unread:     # frames rejected unread in between may account for a gap
                st.last_counter = counter
                self._bad(t, frame_id, st, "counter_skip", f"counter {prev_counter} -> {counter}")
                return None
        st.last_counter = counter
        values = self.codec.decode(frame_id, data)
        for sig, lo, hi in spec.ranges:
            v = values[sig]
            if not lo - 1e-9 <= v <= hi + 1e-9:
                if spec.name.startswith("PDC_") and round(v / 0.01) == NO_ECHO_RAW:
                    continue
                self._bad(t, frame_id, st, "range", f"{sig} = {v:g} outside [{lo:g}, {hi:g}]")
                return None
        # A good frame.
        self.stats.good += 1
        st.last_t = t
        if st.leaky > 0:
            st.leaky -= 1
        if st.leaky >= self.config.leaky_limit:
            return None                               # still draining: not trusted yet
        return values

    def _error_frame(self, t: float, frame_id: int) -> None:
        self.stats.error_frames += 1
        if frame_id & CAN_ERR_BUSOFF:
            self.raise_fault(t, "bus_off:bus", f"error frame 0x{frame_id:X} (bus-off)")
            return
        w = self._errors
        w.append(t)
        while w and w[0] < t - self.config.error_frame_window_s:
            w.popleft()
        if len(w) >= self.config.error_frame_limit:
            self.raise_fault(t, "error_frames:bus", f"{len(w)} error frames in {self.config.error_frame_window_s:g} s")

    def _foreign_frame(self, t: float, frame_id: int) -> None:
        self.stats.foreign += 1
        w = self._foreign
        w.append((t, frame_id))
        while w and w[0][0] < t - self.config.babble_window_s:
            w.popleft()
        if len(w) >= self.config.babble_limit:
            ids = sorted({f for _, f in w})
            self.raise_fault(t, f"babbling:0x{ids[0]:03X}",
                             f"{len(w)} frames with foreign IDs ({', '.join(f'0x{i:03X}' for i in ids[:4])}) "
                             f"in {self.config.babble_window_s:g} s")

    # --- once per tick ----------------------------------------------------------------------------
    def check(self, t: float) -> tuple[str, ...]:
        """Timeouts at time t, expiry of held faults; returns the active faults."""
        if self._t0 is None:
            self._t0 = t
        for fid, spec in self._checks:
            st = self.rx[fid]
            since = st.last_t if st.last_t is not None else self._t0
            key = f"timeout:{spec.name}"
            if t - since > spec.timeout_s + 1e-9:
                self.raise_fault(t, key, f"no good frame for {t - since:.3f} s (limit {spec.timeout_s:g} s)",
                                 condition=True)
            else:
                self.clear_condition(key)
        hold = self.config.hold_s
        for fault in list(self._active):
            a = self._active[fault]
            if a.condition:
                a.last = t
                continue
            reason, _, subject = fault.partition(":")
            st = self._rx_by_name(subject)
            draining = st is not None and st.leaky > 0 and reason not in ("timeout",)
            if t - a.last >= hold and not draining:
                del self._active[fault]
        return self.faults()

    def _rx_by_name(self, name: str) -> _Rx | None:
        spec = self.codec.by_name.get(name)
        return self.rx.get(spec.frame_id) if spec is not None else None

    def message_ok(self, name: str) -> bool:
        st = self._rx_by_name(name)
        return st is not None and st.last_t is not None and st.leaky < self.config.leaky_limit

    def reset_times(self) -> None:
        self._t0 = None

