"""Replay a CAN log (ASC, BLF, candump .log, ... through python-can's LogReader) or the raw frames a
recording of a drive over CAN holds (/can/frames) headless: frames -> the CanVehicle's decoder and
integrity checks -> the EKF -> the supervisor, tick by tick as the live loop saw them.

    report = replay_can_log("drive.can.asc")       # or "drive.mcap"
    report.track          # [(t, x, y, yaw)] the EKF's estimate after each tick
    report.faults         # [{"t", "fault", "detail"}] every integrity fault with the time it appeared
    report.to_dict()

    planner = replay_planner("drive.mcap", "runs/x/last")   # the model plans along (recordings only)
    report = replay_can_log("drive.mcap", on_tick=planner, images=planner.needs_images)

Ticks: parkpilot sends its command frames once per control tick, after the read of that tick, the
HEARTBEAT last; a log that holds them (every log CanVehicle writes) is cut at each HEARTBEAT, which
reproduces the live ticks exactly. A log of the car alone is cut every `control_period` from its first
frame. Times are seconds from the log's first frame (CanVehicle's own logs start with its t = 0
heartbeat, so they are the drive's times); a recording's frames are on the drive's clock already.

Lives above `vehicle` and `estimation` (it runs both), like recording/replay.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from parkpilot.errors import ConfigError, RecordingError
from parkpilot.types import VehicleParams

CAN_LOG_SUFFIXES = (".asc", ".blf", ".log", ".trc", ".mf4", ".csv")


def is_can_log(path) -> bool:
    name = str(path).lower()
    for z in (".gz",):
        if name.endswith(z):
            name = name[: -len(z)]
    return Path(name).suffix in CAN_LOG_SUFFIXES


@dataclass
class CanReplayReport:
    path: str
    frames: int = 0
    ticks: int = 0
    duration_s: float = 0.0
    decode_errors: int = 0                # frames that failed a check (checksum, counter, range, ...)
    error_frames: int = 0
    foreign_frames: int = 0               # IDs the car does not send (and not parkpilot's own)
    faults: list = field(default_factory=list)        # FaultEvent.to_dict(), in order of appearance
    timeouts: list = field(default_factory=list)      # the timeout faults among them
    autonomy_states: list = field(default_factory=list)   # [(t, state)] changes of parkpilot's heartbeat
    track: list = field(default_factory=list)         # [(t, x, y, yaw)] the EKF after each tick
    initialized_at_s: float | None = None
    path_length_m: float = 0.0
    end: tuple | None = None
    tick_source: str = "heartbeat"        # heartbeat | period
    against: dict | None = None           # compare_tracks() with a recording's /ego (recording_beside)
    supervisor_events: list = field(default_factory=list)   # what a supervisor fed this log would do
    planner: dict | None = None           # ReplayPlanner.to_dict() with --model

    def to_dict(self, *, with_track: bool = True) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        if not with_track:
            d.pop("track")
        d["track_points"] = len(self.track)
        return d


def _messages(path: str):
    import can
    # The readers raise what their parsers meet (struct.error, zlib.error, ValueError, BLFParseError, ...):
    # any of it is a damaged file.
    try:
        reader = can.LogReader(path)
    except Exception as exc:
        raise RecordingError(f"cannot read the CAN log ({type(exc).__name__}: {exc})", source=str(path)) from None
    try:
        yield from reader
    except Exception as exc:
        raise RecordingError(f"damaged CAN log ({type(exc).__name__}: {exc})", source=str(path)) from None
    finally:
        try:
            reader.stop()
        except Exception:
            pass


def _can_recording(path: str):
    """The recording at `path`, if it holds raw CAN frames."""
    from parkpilot.recording import EpisodeReader
    from parkpilot.recording.codec import CAN_FRAMES
    reader = EpisodeReader(path)
    if not reader.topics().get(CAN_FRAMES):
        raise RecordingError(f"the recording has no raw CAN frames ({CAN_FRAMES}): only drives over CAN "
                             f"(--vehicle sim-can or can) record them", source=path)
    return reader


def _recorded_frames(reader, images: bool):
    """(python-can Message, camera frames) for every frame of a recording; a recorded tick's camera
    frames come with its first frame (decoded with images=True, else None)."""
    import can
    for tick in reader.iter_ticks(decode_images=images):
        cams = tick.bundle.cameras if images and tick.bundle is not None else None
        for f in tick.can_frames:
            yield can.Message(timestamp=f.t, arbitration_id=f.arbitration_id, data=f.data, dlc=f.dlc,
                              is_rx=f.is_rx, is_extended_id=f.is_extended_id, is_error_frame=f.is_error_frame,
                              is_remote_frame=f.is_remote_frame), cams
            cams = None


def _vehicle_params(values: dict) -> VehicleParams:
    return VehicleParams(**{k: v for k, v in values.items() if k in VehicleParams.__dataclass_fields__})


def replay_can_log(path, *, profile: str | None = None, control_period: float = 0.02,
                   params: VehicleParams | None = None, on_tick=None, images: bool = False) -> CanReplayReport:
    """A CAN log, or a recording's /can/frames (anything that is not a CAN log by its suffix).
    on_tick(t, bundle, ego, decoder) is called after each tick (a supervisor or planner can follow);
    images: a recording's camera frames go into the bundles, decoded (for a planner)."""
    from parkpilot.estimation import Ekf
    from parkpilot.vehicle.can import CanDecoder
    from parkpilot.vehicle.codec import AUTONOMY_STATES, default_codec

    from parkpilot.safety.supervisor import Supervisor, SupervisorInputs

    path = str(path)
    if not Path(path).is_file():
        raise RecordingError("no such file", source=path)
    codec = default_codec(profile)
    if is_can_log(path):
        source, origin = ((m, None) for m in _messages(path)), None      # times from the first frame
        vehicle = codec.profile.vehicle
    else:
        reader = _can_recording(path)
        source, origin = _recorded_frames(reader, images), 0.0         # the drive's clock already
        vehicle = reader.metadata.vehicle                               # what the live stack used
    params = params or _vehicle_params(vehicle)
    hb = codec.by_name.get("HEARTBEAT")
    hb_id = hb.frame_id if hb is not None else None
    report = CanReplayReport(path=path)
    ekf = Ekf(params)
    # The supervisor, fed what the live loop fed it except the drivers (no plan: it never engages):
    # its fault, emergency-stop (ultrasonic) and driver-input events, with their times.
    sup = Supervisor(params=params)
    streams: dict[str, float] = {}
    ranges: tuple = ()
    dec: CanDecoder | None = None
    rx_since_start = False
    next_cut = None
    first_t = last_t = None
    state = None
    cameras: dict = {}                    # a recording's camera frames, for the next tick's bundle

    def tick(t: float) -> None:
        nonlocal ranges
        bundle = dec.flush(t)
        bundle.cameras.update(cameras)
        cameras.clear()
        ego = ekf.process(bundle)
        report.ticks += 1
        for name in ("imu", "wheel_speed", "steering", "pedals", "gear", "gnss", "ultrasonic"):
            samples = getattr(bundle, name)
            if samples:
                streams[name] = float(samples[-1].t)
        if bundle.ultrasonic:
            ranges = tuple(bundle.ultrasonic[-1].ranges)
        raw = dec.driver
        out = sup.step(SupervisorInputs(t=bundle.t, ego=ego, stream_times=dict(streams), ultrasonic_ranges=ranges,
                                        faults=dec.faults, brake_pedal=raw.supervisor_brake,
                                        steer_torque=raw.steer_torque, throttle_pedal=raw.throttle_pedal))
        report.supervisor_events += [e.to_dict() for e in out.events]
        if ego is not None:
            if report.initialized_at_s is None:
                report.initialized_at_s = bundle.t
            if report.track:
                _, x0, y0, _ = report.track[-1]
                report.path_length_m += math.hypot(ego.x - x0, ego.y - y0)
            report.track.append((bundle.t, ego.x, ego.y, ego.yaw))
        if on_tick is not None:
            on_tick(bundle.t, bundle, ego, dec)

    saw_heartbeat = False
    last_cut, since_cut = None, 0
    for msg, cams in source:
        if cams:
            cameras.update(cams)
        report.frames += 1
        ts = float(msg.timestamp)
        if dec is None:
            first_t = ts
            dec = CanDecoder(codec, params=params, time_origin=ts if origin is None else origin)
            next_cut = ts + control_period
        last_t = ts
        is_hb = hb_id is not None and not msg.is_error_frame and msg.arbitration_id == hb_id
        if is_hb:
            saw_heartbeat = True
            data = bytes(msg.data)
            if codec.checksum_ok(hb_id, data):
                s = AUTONOMY_STATES[min(int(codec.decode(hb_id, data)["AUTONOMY_STATE"]), len(AUTONOMY_STATES) - 1)]
                if s != state:
                    report.autonomy_states.append((round(ts - dec.time_origin, 6), s))
                    state = s
            if rx_since_start and not (since_cut == 0 and ts == last_cut):
                tick(ts)                # (a second heartbeat at the same time, e.g. close(): no tick)
                last_cut, since_cut = ts, 0
            continue
        if not saw_heartbeat:
            while ts > next_cut + 1e-9 and rx_since_start:      # a log without parkpilot's frames
                tick(next_cut)
                next_cut += control_period
        if msg.is_error_frame or codec.specs.get(msg.arbitration_id) is None or \
                not codec.specs[msg.arbitration_id].tx:
            rx_since_start = True
            since_cut += 1
        dec.feed_message(msg)
    if dec is None:
        raise RecordingError("the CAN log holds no frames", source=path)
    if not saw_heartbeat:
        report.tick_source = "period"
        tick(next_cut)
    st = dec.monitor.stats
    report.decode_errors, report.error_frames, report.foreign_frames = st.bad, st.error_frames, st.foreign
    report.faults = [e.to_dict() for e in dec.monitor.events]
    report.timeouts = [f for f in report.faults if f["fault"].startswith("timeout:")]
    report.duration_s = (last_t - first_t) if first_t is not None else 0.0
    if report.track:
        report.end = tuple(report.track[-1][1:])
    return report


def recording_beside(log_path) -> Path | None:
    """The episode recording a CAN log was written beside (X.can.asc -> X.mcap), if it is there."""
    p = Path(log_path)
    name = p.name[:-3] if p.name.endswith(".gz") else p.name
    stem = name.rsplit(".", 1)[0]
    stem = stem[:-4] if stem.endswith(".can") else stem
    rec = p.with_name(stem + ".mcap")
    return rec if rec.is_file() else None


def recorded_track(mcap_path) -> list[tuple[float, float, float, float]]:
    """The EKF track a recording holds: [(t, x, y, yaw)] of its /ego messages."""
    from parkpilot.recording import EpisodeReader
    with EpisodeReader(mcap_path) as r:
        return [(tick.t, tick.ego.x, tick.ego.y, tick.ego.yaw) for tick in r.iter_ticks(decode_images=False)
                if tick.ego is not None]


def compare_tracks(a: list, b: list) -> dict:
    """Largest position difference between two [(t, x, y, yaw)] tracks, matched by time (1 us)."""
    ib = {round(t, 6): (x, y) for t, x, y, _ in b}
    worst, matched = 0.0, 0
    for t, x, y, _ in a:
        p = ib.get(round(t, 6))
        if p is None:
            continue
        matched += 1
        worst = max(worst, math.hypot(x - p[0], y - p[1]))
    return {"matched": matched, "of": len(a), "max_diff_m": worst}


class ReplayPlanner:
    """The model's planner following a replay (pass it as on_tick): every tick it observes the EKF state
    and the recording's camera frames and, every 1 / planning_hz s once each camera has given a frame,
    plans, as PolicyDriver does in lockstep (learning/planner.py). Nothing it plans reaches a car: the
    replay reports how many plans it made and their latency."""

    def __init__(self, planner, goal, cameras, params: VehicleParams, planning_hz: float = 10.0, scene=None):
        self.planner, self.goal, self.period = planner, goal, 1.0 / planning_hz
        self.needs_images = bool(planner.run.model.use_cameras)
        planner.reset(cameras, params, scene=scene)
        self.latencies_s: list[float] = []
        self.errors = 0
        self.last_error: str | None = None
        self._next_t = -math.inf

    def __call__(self, t, bundle, ego, decoder) -> None:
        if ego is None:
            return
        self.planner.observe(ego, bundle)
        if ego.t < self._next_t - 1e-9 or not self.planner.ready():
            return
        self._next_t = ego.t + self.period
        try:
            res = self.planner.plan(ego, None, self.goal)
        except Exception as exc:            # a planner fault is reported, as the policy driver counts it
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return
        self.latencies_s.append(res.latency_s)

    def to_dict(self) -> dict:
        import numpy as np
        ms = [1e3 * x for x in self.latencies_s]
        pct = (lambda q: round(float(np.percentile(ms, q)), 2)) if ms else (lambda q: None)
        return {"checkpoint": self.planner.source, "plans": len(ms), "errors": self.errors,
                "latency_p50_ms": pct(50), "latency_p99_ms": pct(99), "last_error": self.last_error}


def replay_planner(path, checkpoint, *, planning_hz: float = 10.0) -> ReplayPlanner:
    """The planner of `checkpoint` set up for replaying `path` (its goal slot, camera calibrations and
    vehicle). Refuses a source without what the model needs: a CAN log has no camera frames and no goal;
    a recording made without cameras has none for a model that needs them."""
    from parkpilot.config import from_dict
    from parkpilot.drivers.policy import load_planner
    from parkpilot.recording.codec import CAMERA_PREFIX
    from parkpilot.types import CameraCalibration, Slot

    path = str(path)
    if not (math.isfinite(planning_hz) and planning_hz > 0):
        raise ConfigError(f"must be a positive number, got {planning_hz}", field="--planning-hz")
    if is_can_log(path):
        raise ConfigError("a CAN log has no camera frames (nor the goal slot) and the model needs them; replay "
                          "the drive's recording (.mcap) with --can instead", source=path, field="--model")
    reader = _can_recording(path)
    planner = load_planner(checkpoint)
    meta = reader.metadata
    cams = [CameraCalibration.from_dict(c) for c in meta.cameras]
    topics = reader.topics()
    if planner.run.model.use_cameras and (not cams or not all(topics.get(CAMERA_PREFIX + c.name) for c in cams)):
        raise ConfigError("the recording has no camera frames and the model needs them (was it recorded "
                          "with --no-cameras?)", source=path, field="--model")
    if not meta.target_slot:
        raise ConfigError("the recording has no goal slot (parkpilot.episode.target_slot) for the model",
                          source=path, field="--model")
    try:
        goal = from_dict(Slot, meta.target_slot, source=path, prefix="parkpilot.episode.target_slot")
    except ConfigError as exc:
        raise RecordingError(exc.message, source=path, field=exc.field) from None
    # route guidance: the map the drive was made on
    scene = meta.scene(path) if planner.run.model.route_points else None
    return ReplayPlanner(planner, goal, cams, _vehicle_params(meta.vehicle), planning_hz, scene)
