"""Process replay (`parkpilot replay FILE --check`): re-run the software stack on a recording's sensor
streams and compare what it computes, tick by tick, with what was recorded, as openpilot's process
replay does. A change that alters behaviour (the EKF, the expert's planner, the keyboard driver, the
supervisor) shows up as a difference at the first tick it matters.

How: the stack is rebuilt from the recording's metadata exactly as the live run built it (the episode
runner's `collection.episode_stack` for the expert, the policy and the oracle; the drive session's wiring
for the keyboard) and driven by the one `DriveLoop` every drive runs, with a `ReplayVehicle` in place of
the car: its `read()` hands the loop the recorded sensor bundle of the tick, `write()` goes nowhere.
The keyboard gets the recorded key events before its tick, as the app gave them (Tab: the engage toggle).
No ground truth is read: the physics are not re-run (that is `--check-sim`, recording/replay.py).

Compared, every tick: the estimate (/estimation/ego_state, every field and the covariance), every
driver's command (/command/<name>), the command sent (/command/final), the supervisor's mode and its
events, in their recorded encoding: exact equality by default, numbers within `tolerance` if given.

What cannot be re-run, refused with one line (RecordingError): a recording that names no driver or no
scene/seed (the expert needs the lot and its parked cars); a policy recording without `--model`, or one
whose planner ran on the wall clock (background thread, measured latency, MPC time budget) or saw camera
frames (the recording holds only their JPEG encoding); a `drive --model` recording (threaded planner).
"""
from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from parkpilot.errors import ConfigError, RecordingError
from parkpilot.recording import codec
from parkpilot.recording.reader import EpisodeReader
from parkpilot.types import Command, VehicleParams

ENGAGE_KEY = "tab"          # DriveSession.request_engage records the engage toggle as this key
_EPISODE = "parkpilot.episode"


@dataclass(frozen=True)
class Difference:
    tick: int
    t: float
    topic: str
    field: str
    recorded: Any                        # as encoded in the recording (None: not finite, or "absent")
    recomputed: Any


@dataclass
class ProcessReplayReport:
    path: str
    driver: str
    ticks: int
    tolerance: float
    messages: dict[str, int] = field(default_factory=dict)      # topic -> ticks compared
    differing: dict[str, int] = field(default_factory=dict)     # topic -> ticks that differ
    first: Difference | None = None

    @property
    def differences(self) -> int:
        return sum(self.differing.values())

    @property
    def ok(self) -> bool:
        return self.ticks > 0 and self.first is None

    def to_dict(self) -> dict:
        return {"path": self.path, "driver": self.driver, "ticks": self.ticks, "tolerance": self.tolerance,
                "ok": self.ok, "differences": self.differences, "messages": dict(self.messages),
                "differing": dict(self.differing),
                "first_difference": None if self.first is None else dataclasses.asdict(self.first)}


class ReplayVehicle:
    """The Vehicle port over a recording: `read()` returns the bundle set for this tick; `write()` keeps
    nothing (the recomputed command is compared from the loop's tick)."""

    def __init__(self, params: VehicleParams):
        self.params = params
        self.bundle = None

    def read(self):
        return self.bundle

    def write(self, command: Command) -> None:
        pass


# --- rebuilding the stack from the metadata --------------------------------------------------------------

@dataclass
class _Stack:
    loop: Any                            # DriveLoop over a ReplayVehicle
    vehicle: ReplayVehicle
    images: bool = False                 # the policy's planner needs the camera frames decoded
    close: Any = None


def _bad(src: str, field_name: str, what: str) -> RecordingError:
    return RecordingError(what, source=src, field=f"{_EPISODE}.{field_name}")


def _config(cls, data, src: str, field_name: str):
    from parkpilot.config import from_dict
    try:
        return from_dict(cls, data, source=src, prefix=field_name)
    except ConfigError as exc:
        raise RecordingError(exc.message, source=src, field=f"{_EPISODE}.{exc.field or field_name}") from None


def build_stack(reader: EpisodeReader, model: str | Path | None = None) -> _Stack:
    """The stack the recording's driver ran, behind a ReplayVehicle. Raises RecordingError (one line)
    for a recording it cannot re-run."""
    meta, src = reader.metadata, str(reader.path)
    driver = meta.driver
    if driver == "keyboard":
        return _keyboard_stack(reader)
    if driver in ("expert", "policy", "oracle"):
        return _episode_stack(reader, model)
    raise _bad(src, "driver", f"names no driver that can be re-run ({driver!r}; expected keyboard, expert, "
                              f"policy or oracle)")


def _keyboard_stack(reader: EpisodeReader) -> _Stack:
    """As DriveSession.start_episode wires a drive: the EKF behind its warm-up estimator, the keyboard
    with the recorded KeyboardConfig, the default supervisor, nothing autonomous."""
    from parkpilot.drivers.keyboard import KeyboardConfig, KeyboardDriver
    from parkpilot.estimation import Ekf, EkfConfig
    from parkpilot.estimation.warmup import WarmupEstimator
    from parkpilot.loop import DriveLoop
    from parkpilot.safety.supervisor import Supervisor
    meta, src = reader.metadata, str(reader.path)
    if meta.extra.get("model"):
        raise _bad(src, "extra.model", "cannot be re-run exactly: `drive --model` planned in a background "
                                       "thread, on the wall clock")
    params = _config(VehicleParams, meta.vehicle, src, "vehicle")
    kcfg = _config(KeyboardConfig, meta.extra.get("keyboard_config", {}), src, "extra.keyboard_config")
    vehicle = ReplayVehicle(params)
    try:
        loop = DriveLoop(vehicle, WarmupEstimator(Ekf(params, EkfConfig())), KeyboardDriver(params, kcfg),
                         supervisor=Supervisor(params=params))
    except ConfigError as exc:           # vehicle parameters the supervisor refuses
        raise _bad(src, "vehicle", exc.message) from None
    return _Stack(loop, vehicle)


def _episode_stack(reader: EpisodeReader, model) -> _Stack:
    """As the episode runner (collection.run_episode) builds it, from the scene, seed and options."""
    from parkpilot.collection import CollectConfig, episode_stack
    from parkpilot.drivers.planning.planner import PARK_MODES
    from parkpilot.recording.replay import sim_setup
    from parkpilot.types import CameraCalibration
    meta, src = reader.metadata, str(reader.path)
    for key, have in (("scene_text", meta.scene_text), ("seed", meta.seed is not None)):
        if not have:
            raise _bad(src, key, f"holds no {key.replace('_', ' ')}: the {meta.driver} drove a simulated episode "
                                 f"(its lot and parked cars) that cannot be rebuilt without it")
    setup = sim_setup(reader)            # scene, episode (parked cars, target), vehicle parameters
    park = meta.extra.get("park", "reverse")
    if park not in PARK_MODES:
        raise _bad(src, "extra.park", f"expected one of {', '.join(PARK_MODES)}, got {park!r}")
    policy = _policy_config(reader, model) if meta.driver in ("policy", "oracle") else None
    try:
        cameras = [CameraCalibration.from_dict(c) for c in meta.cameras]
    except TypeError as exc:
        raise _bad(src, "cameras", f"not a camera calibration ({exc})") from None
    # a perturbed demonstration (collect --perturb): the same seeded bursts again
    sigma = (meta.extra.get("perturb") or {}).get("sigma", 0.0) if isinstance(meta.extra.get("perturb"), dict) else 0.0
    oracle = None
    if meta.driver == "oracle" and meta.extra.get("oracle") is not None:    # the noisy oracle's settings
        from parkpilot.drivers.oracle import OracleConfig
        oracle = _config(OracleConfig, meta.extra["oracle"], src, "extra.oracle")
    try:
        config = CollectConfig(driver=meta.driver, park=park, policy=policy, perturb=sigma, oracle=oracle)
    except ConfigError as exc:
        raise _bad(src, "extra.perturb", exc.message) from None
    try:
        stack = episode_stack(config, setup.scene, setup.episode, setup.params, cameras)
    except ConfigError as exc:
        raise _bad(src, "vehicle", exc.message) from None
    if meta.driver == "policy" and stack.policy.planner.run.model.use_cameras:
        stack.policy.close()
        raise _bad(src, "driver", "cannot be re-run exactly: the model saw the rendered camera frames and the "
                                  "recording holds only their JPEG encoding")
    vehicle = ReplayVehicle(setup.params)
    return _Stack(stack.loop(vehicle, goal=setup.episode.target), vehicle, images=meta.driver == "policy",
                  close=stack.policy.close if stack.policy is not None else None)


def _policy_config(reader: EpisodeReader, model):
    from parkpilot.drivers.policy import PolicyConfig
    meta, src = reader.metadata, str(reader.path)
    data = meta.extra.get("policy")
    if not isinstance(data, dict):
        raise _bad(src, "extra.policy", "a policy recording without its PolicyConfig")
    # JSON has no inf: the metadata holds a non-finite number as null, and the one non-finite setting a
    # float field takes is "unlimited" (the MPC's time budget in headless runs)
    floats = {k for k, tp in typing.get_type_hints(PolicyConfig).items() if tp is float}
    cfg = _config(PolicyConfig, {k: math.inf if v is None and k in floats else v for k, v in data.items()},
                  src, "extra.policy")
    if model is None and meta.driver == "policy":
        raise _bad(src, "driver", f"driven by the model {cfg.checkpoint!r}: give --model CKPT to re-run it")
    # The plan a tick acts on must follow from the recorded inputs alone, not from how long it took.
    if cfg.threaded:
        why = "the planner ran in a background thread, on the wall clock"
    elif cfg.planner_latency_s is None:
        why = "its plans took effect after their measured latency (record with `eval --planner-latency S`)"
    elif math.isfinite(cfg.mpc_time_budget_ms):
        why = "the MPC ran under a wall-clock time budget"
    else:
        return dataclasses.replace(cfg, checkpoint=str(model)) if meta.driver == "policy" else cfg
    raise _bad(src, "extra.policy", f"cannot be re-run exactly: {why}")


# --- comparing ---------------------------------------------------------------------------------------------

def _payloads(t: float, ego, commands: dict, final, mode, events) -> dict[str, dict]:
    """topic -> the message as the recorder encodes it, without its Foxglove timestamp (derived from t)."""
    out: dict[str, dict] = {}
    if ego is not None:
        d = codec.encode_ego(ego)
        labels, cov = d.pop("cov_labels"), d.pop("cov")
        n = d["cov_shape"][1] if len(d["cov_shape"]) == 2 else 0
        for i, v in enumerate(cov):          # name covariance entries by their states: cov[x,yaw]
            row, col = divmod(i, n) if n else (i, 0)
            name = f"{labels[row]},{labels[col]}" if n and len(labels) == n else str(i)
            d[f"cov[{name}]"] = v
        d["cov_labels"] = labels
        out[codec.EGO] = d
    for name, c in commands.items():
        out[codec.command_topic(name)] = codec.encode_command(c, t)
    if final is not None:
        out[codec.FINAL_COMMAND] = codec.encode_command(final, t)
    if mode is not None:
        out[codec.MODE] = codec.encode_mode(mode, t)
    if events:
        out[codec.SUPERVISOR_EVENTS] = {"events": [codec.encode_supervisor_event(e) for e in events]}
    for d in out.values():
        d.pop("timestamp", None)
        for e in d.get("events", ()):
            e.pop("timestamp", None)
    return out


def _flat(value, prefix: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _flat(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _flat(v, f"{prefix}[{i}]")
        if not value:
            yield prefix, []
    else:
        yield prefix, value


def _same(a, b, tolerance: float) -> bool:
    if a == b and type(a) is type(b):
        return True
    nums = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (a, b))
    return nums and (a == b or abs(a - b) <= tolerance)


def _first_field(rec: dict | None, new: dict | None, tolerance: float) -> tuple[str, Any, Any] | None:
    if rec is None or new is None:
        return "(message)", "absent" if rec is None else "present", "absent" if new is None else "present"
    a, b = dict(_flat(rec)), dict(_flat(new))
    for k in list(a) + [k for k in b if k not in a]:
        va, vb = a.get(k, "absent"), b.get(k, "absent")
        if not _same(va, vb, tolerance):
            return k, va, vb
    return None


# --- the replay --------------------------------------------------------------------------------------------

def replay(path: str | Path, *, model: str | Path | None = None, tolerance: float = 0.0) -> ProcessReplayReport:
    """Re-run the recording's stack on its sensor streams; compare every tick (see the module doc)."""
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance >= 0):
        raise ConfigError(f"expected a number >= 0, got {tolerance!r}", field="--tolerance")
    reader = EpisodeReader(path)
    src = str(reader.path)
    stack = build_stack(reader, model)
    loop, vehicle = stack.loop, stack.vehicle
    report = ProcessReplayReport(src, reader.metadata.driver, 0, float(tolerance))
    try:
        for tick in reader.iter_ticks(decode_images=stack.images):
            if tick.bundle is None:
                raise RecordingError(f"tick {tick.index} holds no sensor bundle: nothing to re-run it from",
                                     source=src, field=codec.TICK)
            engage = False
            for key in tick.keys:            # applied before the tick, as the app applied them
                if key.key == ENGAGE_KEY:
                    engage = engage or key.down
                elif loop.person is not None:
                    (loop.person.key_down if key.down else loop.person.key_up)(key.key)
            vehicle.bundle = tick.bundle
            out = loop.step(tick.keys, engage=engage)
            report.ticks += 1
            recorded = _payloads(tick.t, tick.ego, tick.commands, tick.final, tick.mode, tick.events)
            recomputed = _payloads(out.t, out.ego, out.commands, out.final, out.mode, out.events)
            for topic in list(recorded) + [k for k in recomputed if k not in recorded]:
                report.messages[topic] = report.messages.get(topic, 0) + 1
                diff = _first_field(recorded.get(topic), recomputed.get(topic), tolerance)
                if diff is None:
                    continue
                report.differing[topic] = report.differing.get(topic, 0) + 1
                if report.first is None:
                    report.first = Difference(tick.index, tick.t, topic, *diff)
    finally:
        if stack.close is not None:
            stack.close()
    if report.ticks == 0:
        raise RecordingError("holds no ticks: nothing to re-run", source=src)
    report.messages = dict(sorted(report.messages.items(), key=lambda kv: _topic_rank(kv[0])))
    report.differing = dict(sorted(report.differing.items(), key=lambda kv: _topic_rank(kv[0])))
    return report


def _topic_rank(topic: str) -> tuple[int, str]:
    """The loop's order: estimate, the drivers' commands, the command sent, the supervisor."""
    order = {codec.EGO: 0, codec.FINAL_COMMAND: 2, codec.MODE: 3, codec.SUPERVISOR_EVENTS: 4}
    return order.get(topic, 1), topic
