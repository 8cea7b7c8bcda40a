"""Every message of recordings that `collect` (on the simulator, and over sim-can with its raw CAN frames)
and `drive` write validates against its own channel's declared JSON schema (a JSON-Schema validator,
message by message; Foxglove's scene channels of schema 1.3 too: /tf, /scene/lot, /calibration/NAME,
/planning/trajectory), nulls included: ultrasonic "no echo" and the keyboard drive's pose before the
estimator's first fix."""
from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from parkpilot.app.session import DriveOptions
from parkpilot.cli import main
from parkpilot.recording import EpisodeReader
from parkpilot.recording.synthetic import write_synthetic_episode
from tests.conftest import ROOT, drive_and_save

COMPACT = str(ROOT / "scenes" / "compact.toml")


def validate_every_message(path: Path) -> dict[str, int]:
    """Validate each message against its channel's schema; returns topic -> number of null values seen."""
    validators: dict[int, jsonschema.protocols.Validator] = {}
    nulls: dict[str, int] = {}
    checked = 0
    for schema, channel, message in EpisodeReader(path).raw_messages():
        assert schema is not None and schema.encoding == "jsonschema", channel.topic
        v = validators.get(schema.id)
        if v is None:
            doc = json.loads(schema.data)
            cls = jsonschema.validators.validator_for(doc)
            cls.check_schema(doc)
            v = validators[schema.id] = cls(doc)
        payload = json.loads(message.data)
        errors = sorted(v.iter_errors(payload), key=lambda e: list(e.path))
        assert not errors, f"{path.name} {channel.topic} tick {message.sequence}: {errors[0].message} at " \
                           f"{list(errors[0].path)}"
        nulls[channel.topic] = nulls.get(channel.topic, 0) + json.dumps(payload).count("null")
        checked += 1
    assert checked > 0
    return nulls


def test_collect_recording_validates_against_its_schemas(tmp_path):
    out = tmp_path / "run"
    assert main(["collect", "--scene", COMPACT, "--episodes", "1", "--range", "short", "--seed", "2",
                 "--keep-all", "--quiet", "--out", str(out)]) == 0        # with cameras
    (path,) = out.glob("*.mcap")
    topics = EpisodeReader(path).topics()
    assert any(t.startswith("/camera/") for t in topics) and "/sensors/ultrasonic" in topics
    # schema 1.3: Foxglove's scene channels, in Foxglove's schemas, validate like the rest
    assert {"/tf", "/scene/lot", "/calibration/front", "/planning/trajectory"} <= set(topics)
    nulls = validate_every_message(path)
    assert nulls["/sensors/ultrasonic"] > 0            # "no echo" values are there, and validate


def test_sim_can_recording_validates_against_its_schemas(tmp_path):
    """A drive over CAN adds its raw frames (/can/frames) to the channels above: they validate too. A
    short episode (3 s, cameras on): every CAN frame is a message, ~1,200 a second."""
    from parkpilot.collection import CollectConfig, run_episode
    from parkpilot.evaluation.outcome import JudgeConfig
    r = run_episode(CollectConfig(scene=COMPACT, episodes=1, range="short", seed=2, out=str(tmp_path),
                                  keep_all=True, vehicle="sim-can", judge=JudgeConfig(timeout_s=3.0)), 0)
    topics = EpisodeReader(r.file).topics()
    assert topics["/can/frames"] > 1000 and any(t.startswith("/camera/") for t in topics)
    validate_every_message(Path(r.file))


def test_drive_recording_validates_against_its_schemas(tmp_path):
    r = drive_and_save(DriveOptions(scene=COMPACT, seed=4, out=str(tmp_path / "rec"), render_cameras=True))
    nulls = validate_every_message(r.path)
    assert nulls["/estimation/ego_state"] > 0         # the pose before the first fix is null, and validates


def test_synthetic_recording_validates_against_its_schemas(tmp_path):
    validate_every_message(write_synthetic_episode(tmp_path / "ep.mcap", 60))


@pytest.mark.parametrize("bad", [{"ranges": ["far"]}, {"ranges": "none"}])
def test_the_validator_does_refuse_wrong_types(bad):
    from parkpilot.recording.codec import schema_bytes
    doc = json.loads(schema_bytes("parkpilot.UltrasonicSample"))
    payload = {"timestamp": {"sec": 0, "nsec": 0}, "t": 0.0, "ranges": [1.0, None], **bad}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validators.validator_for(doc)(doc).validate(payload)
