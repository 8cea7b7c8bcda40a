"""inspect_file(): what is in a recording, at a glance: duration, frames, rates and the largest gap
per topic, outcome, size, and a metadata summary. Reads message headers only (no JSON or JPEG
decoding), so it is fast even on long episodes."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from parkpilot.errors import RecordingError
from parkpilot.recording import codec
from parkpilot.recording.reader import EpisodeReader


def inspect_file(path: str | Path) -> dict:
    reader = EpisodeReader(path)
    times: dict[str, list[int]] = defaultdict(list)     # topic -> log times, ns, file order
    stamps = unstamped = 0  # /tick messages so far (tick k's stamp carries sequence k); messages since
    for _schema, channel, message in reader.raw_messages():     # raw_messages: sequences never go back
        times[channel.topic].append(message.log_time)
        if message.sequence > stamps:
            raise RecordingError(f"corrupt: a message of tick {message.sequence} where tick {stamps} was "
                                 f"due (missing ticks)", source=str(reader.path), field=channel.topic)
        if channel.topic == codec.TICK:
            if message.sequence != stamps:
                raise RecordingError(f"corrupt: tick {message.sequence} stamped twice", source=str(reader.path),
                                     field=codec.TICK)
            stamps += 1
            unstamped = 0
        else:
            unstamped += 1
    if unstamped:
        raise RecordingError(f"corrupt: {unstamped} message(s) of tick {stamps} without a tick stamp at "
                             f"the end of a finished file", source=str(reader.path))

    frames, rates, gaps = {}, {}, {}
    for topic in sorted(times):
        ts = sorted(times[topic])
        frames[topic] = len(ts)
        span = (ts[-1] - ts[0]) / 1e9
        rates[topic] = round((len(ts) - 1) / span, 3) if len(ts) > 1 and span > 0 else None
        gaps[topic] = round(max(b - a for a, b in zip(ts, ts[1:])) / 1e9, 6) if len(ts) > 1 else None

    ticks = sorted(times.get(codec.TICK, []))
    all_times = [t for ts in times.values() for t in (min(ts), max(ts))]
    if ticks:
        start, end = ticks[0] / 1e9, ticks[-1] / 1e9
    elif all_times:
        start, end = min(all_times) / 1e9, max(all_times) / 1e9
    else:
        start = end = None
    meta = reader.metadata
    return {
        "path": str(reader.path),
        "bytes": reader.layout.size,
        "schema_version": meta.schema_version,
        "duration_s": round(end - start, 6) if start is not None else 0.0,
        "start_t": start,
        "end_t": end,
        "ticks": len(ticks),
        "messages": sum(frames.values()),
        "frames": frames,
        "rates": rates,
        "gaps": gaps,
        "outcome": reader.outcome,
        "recovery": reader.recovery,
        "metadata": {
            "scene_name": meta.scene_name,
            "scene_sha256": meta.scene_sha256,
            "seed": meta.seed,
            "driver": meta.driver,
            "episode_range": meta.episode_range,
            "target_slot": meta.target_slot,
            "target_label": slot_label(meta),
            "cameras": [c.get("name", "?") for c in meta.cameras if isinstance(c, dict)],
            "start_time": meta.start_time,
            "end_time": meta.end_time,
            "parkpilot_version": meta.parkpilot_version,
            "extra": meta.extra,
        },
    }


def slot_label(meta) -> str:
    """The target slot as a person reads it ("D12"), from a recording's metadata; "" when unknown."""
    episode = meta.extra.get("episode") if isinstance(meta.extra, dict) else None
    if isinstance(episode, dict) and episode.get("target_label"):
        return str(episode["target_label"])
    slot = meta.target_slot if isinstance(meta.target_slot, dict) else {}
    if slot.get("row") is not None and slot.get("index") is not None:
        return f"{slot['row']}{slot['index']}"
    return ""


def _round(v, digits: int):
    return round(v, digits) if isinstance(v, float) else v


def outcome_line(outcome: dict | None, label: str = "") -> str:
    """One readable line for a recorded outcome: `success in D12: 0.12 m, 0.4 deg off (accepted)`."""
    if not outcome:
        return "none recorded (episode did not finish cleanly)"
    name = str(outcome.get("outcome", "?")).replace("_", " ")
    head = name + (f" in {label}" if label else "")
    bits = []
    pos, yaw = outcome.get("position_error_m"), outcome.get("heading_error_deg")
    if isinstance(pos, int | float) and isinstance(yaw, int | float):
        bits.append(f"{pos:.2f} m, {yaw:.1f} deg off" + (" (accepted)" if outcome.get("accepted") else
                                                          " (not accepted)" if "accepted" in outcome else ""))
    c = outcome.get("collision")
    if isinstance(c, dict):
        bits.append(f"collision with {c.get('name') or c.get('kind') or '?'}"
                    + (f" at {float(c['t']):.2f} s" if isinstance(c.get("t"), int | float) else ""))
    elif c:
        bits.append(f"collision with {c}")
    if outcome.get("detail"):
        bits.append(str(outcome["detail"]))
    t = outcome.get("t", outcome.get("episode_s"))
    if isinstance(t, int | float):
        bits.append(f"after {t:.1f} s")
    return head + (": " + "; ".join(bits) if bits else "")


def outcome_details(outcome: dict) -> list[str]:
    """The outcome's other fields, one `key: value` line each, floats rounded, long lists cut."""
    shown = {"outcome", "position_error_m", "heading_error_deg", "accepted", "collision", "detail", "t"}
    lines = []
    for k in sorted(outcome):
        if k in shown:
            continue
        v = outcome[k]
        if isinstance(v, dict):
            v = ", ".join(f"{a}={_round(b, 3)}" for a, b in v.items() if not isinstance(b, dict | list)) \
                + ("" if all(not isinstance(b, dict | list) for b in v.values()) else ", ...")
        elif isinstance(v, list):
            v = "; ".join(str(x) for x in v[:3]) + (f"; ... ({len(v)} in all)" if len(v) > 3 else "")
        else:
            v = _round(v, 3)
        lines.append(f"  {k}: {v}")
    return lines
