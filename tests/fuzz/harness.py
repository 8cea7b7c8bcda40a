"""Seeded fuzz harness: builds damaged recordings, mutated scenes, hostile CLI arguments and bad output
paths in a temporary folder (nothing binary is committed), runs the CLI on each in this process, and
classifies every outcome.

    python -m tests.fuzz.harness --cases 1200 --seed 0      # what `make fuzz` runs

A case fails as
- traceback: an exception other than a clean exit escaped the CLI;
- hang: it ran past the per-case time limit;
- wrong exit code: not 0 / 2 (or 1 where a check may fail), or a refusal not on exactly one line;
- silent acceptance: damaged input the CLI must refuse came back with exit code 0.
The summary prints the counts per class and the first failures (with their reproducing case).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import re
import shutil
import signal
import struct
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SCENE = ROOT / "scenes" / "default.toml"
CASE_TIMEOUT_S = 20


@dataclass
class Case:
    kind: str                  # recording | partial | scene | cli | path
    name: str                  # what was done (reproducible from the seed)
    argv: list[str]
    must_refuse: bool          # exit 0 would be a silent acceptance
    ok_codes: tuple[int, ...] = (0, 2)


@dataclass
class Result:
    case: Case
    rc: int | None
    stderr: str
    seconds: float
    failure: str | None = None     # traceback | hang | wrong exit code | silent acceptance
    detail: str = ""


@dataclass
class Summary:
    results: list[Result] = field(default_factory=list)

    def count(self, failure: str | None = None, kind: str | None = None) -> int:
        return sum(1 for r in self.results if (failure is None or r.failure == failure)
                   and (kind is None or r.case.kind == kind))

    def failures(self) -> list[Result]:
        return [r for r in self.results if r.failure]

    def to_dict(self) -> dict:
        kinds = sorted({r.case.kind for r in self.results})
        return {"cases": len(self.results),
                "by_kind": {k: self.count(kind=k) for k in kinds},
                "refused": sum(1 for r in self.results if r.rc == 2),
                "accepted": sum(1 for r in self.results if r.rc == 0),
                "tracebacks": self.count("traceback"), "hangs": self.count("hang"),
                "wrong_exit_codes": self.count("wrong exit code"),
                "silent_acceptances": self.count("silent acceptance"),
                "slowest_s": round(max((r.seconds for r in self.results), default=0.0), 2)}

    def report(self) -> str:
        d = self.to_dict()
        lines = [f"fuzz: {d['cases']} cases ({', '.join(f'{k} {n}' for k, n in d['by_kind'].items())}); "
                 f"refused {d['refused']}, accepted {d['accepted']}",
                 f"tracebacks {d['tracebacks']}, hangs {d['hangs']}, wrong exit codes {d['wrong_exit_codes']}, "
                 f"silent acceptances {d['silent_acceptances']}; slowest case {d['slowest_s']} s"]
        for r in self.failures()[:10]:
            lines.append(f"  FAIL {r.failure}: [{r.case.kind}] {r.case.name}: rc={r.rc} {r.detail[:300]}")
        return "\n".join(lines)


class _Hang(BaseException):
    pass


def run_case(case: Case, timeout_s: float = CASE_TIMEOUT_S) -> Result:
    from parkpilot.cli import main
    out, err = io.StringIO(), io.StringIO()
    rc: int | None = None
    failure = detail = None
    use_alarm = hasattr(signal, "SIGALRM") and os.name == "posix"

    def on_alarm(signum, frame):
        raise _Hang()

    old = signal.signal(signal.SIGALRM, on_alarm) if use_alarm else None
    if use_alarm:
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(case.argv)
            except SystemExit as exc:          # argparse: usage error
                rc = exc.code if isinstance(exc.code, int) else 2
    except _Hang:
        failure, detail = "hang", f"still running after {timeout_s} s"
    except BaseException as exc:               # noqa: BLE001 - that is what we look for
        failure, detail = "traceback", "".join(traceback.format_exception(exc))[-600:]
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    seconds = time.perf_counter() - t0
    stderr = err.getvalue()
    if failure is None:
        lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
        if "Traceback" in stderr:
            failure, detail = "traceback", stderr[-600:]
        elif rc not in case.ok_codes:
            failure, detail = "wrong exit code", f"expected {case.ok_codes}: {stderr[-300:]}"
        elif rc == 2 and len(lines) != 1 and not _is_usage(stderr):
            failure, detail = "wrong exit code", f"refusal on {len(lines)} lines: {stderr[-300:]}"
        elif rc == 0 and case.must_refuse:
            failure, detail = "silent acceptance", out.getvalue()[-200:]
    return Result(case, rc, stderr, seconds, failure, detail or "")


def _is_usage(stderr: str) -> bool:
    """argparse's refusal: the usage line(s) and one `error:` line."""
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    return bool(lines) and lines[0].startswith("usage:") and sum("error:" in ln for ln in lines) == 1


# --- building the inputs ---------------------------------------------------------------------------------

def _good_recording(folder: Path) -> Path:
    from parkpilot.recording.synthetic import write_synthetic_episode
    return write_synthetic_episode(folder / "good.mcap", 40, images=False)


def _good_partial(folder: Path) -> Path:
    from parkpilot.recording.synthetic import write_synthetic_episode
    return write_synthetic_episode(folder / "goodp.mcap", 160, finish=False, images=False)


def chunk_spans(data: bytes) -> list[tuple[int, int]]:
    from mcap.opcode import Opcode
    spans, pos = [], 8
    while pos + 9 <= len(data):
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > len(data):
            break
        if data[pos] == Opcode.CHUNK:
            spans.append((pos, end))
        pos = end
    return spans


def rewrite(src: Path, dst: Path, *, groups=None, episode=None, outcome=None, checksum: bool = True,
            payload=None) -> Path:
    """Copy a recording message by message into a new, CRC-valid file, changing what the callbacks say:
    groups(list of ticks' message lists) -> list; episode(record) / outcome(record) edit the metadata;
    payload(topic, dict) -> dict | None (None drops the message). Shared by the fuzz corpus and the
    content tests."""
    from mcap.reader import make_reader

    from parkpilot.recording import EpisodeReader
    from parkpilot.recording.container import LIBRARY, finish_open_chunk, new_mcap_writer
    from parkpilot.recording.metadata import with_checksum
    with open(src, "rb") as f:
        records = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    msgs = list(EpisodeReader(src).raw_messages())
    ticks: list[list] = []
    for item in msgs:
        if not ticks or ticks[-1][0][2].sequence != item[2].sequence:
            ticks.append([])
        ticks[-1].append(item)
    if groups is not None:
        ticks = groups(ticks)
    with open(dst, "wb") as f:
        w = new_mcap_writer(f)
        w.start(profile="", library=LIBRARY)
        ep = dict(records["parkpilot.episode"])
        if episode is not None:
            episode(ep)
        w.add_metadata("parkpilot.episode", with_checksum(ep) if checksum else ep)
        schemas, channels = {}, {}
        for tick in ticks:
            for schema, channel, m in tick:
                data = m.data
                if payload is not None:
                    d = payload(channel.topic, json.loads(data))
                    if d is None:
                        continue
                    data = json.dumps(d).encode()
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                              schemas[schema.id])
                w.add_message(channels[channel.id], log_time=m.log_time, data=data,
                              publish_time=m.publish_time, sequence=m.sequence)
            finish_open_chunk(w)
        if "parkpilot.outcome" in records:
            oc = dict(records["parkpilot.outcome"])
            if outcome is not None:
                outcome(oc)
            w.add_metadata("parkpilot.outcome", with_checksum(oc) if checksum else oc)
        w.finish()
    return dst


HOSTILE_JSON = ['"12"', "1e400", "-1e400", "7.5", "-3", "null", "[]", "{}", '"../../x"', "true", '"\\u0000"',
                "[" * 2000 + "]" * 2000, '{"id": "x"}', '[{"name": "a/b"}]', '["front"]', "1" * 400,
                '{"length": "long"}', '{"width": 0}']
EPISODE_KEYS = ["seed", "cameras", "target_slot", "vehicle", "extra", "driver", "schema_version", "scene_name",
                "scene_sha256", "episode_range", "start_time"]
OUTCOME_KEYS = ["outcome", "ticks", "duration_s"]
HOSTILE_TEXT = ["hacker", "../x", "", "2.0", "1.x", "x" * 300, "\u202e", "not-a-time", "short\n", "0" * 64]


def recording_cases(rng: random.Random, folder: Path, good: Path, n: int) -> list[Case]:
    data = good.read_bytes()
    cases: list[Case] = []
    for k in range(n):
        p = folder / f"rec{k}.mcap"
        what = rng.choice(["flip", "truncate", "zero", "insert", "ticks", "meta", "meta-flip"])
        must = True
        if what == "flip":
            b = bytearray(data)
            for _ in range(rng.randint(1, 4)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            p.write_bytes(bytes(b))
            name = "bit flips"
        elif what == "truncate":
            cut = rng.randrange(len(data))
            p.write_bytes(data[:cut])
            name = f"truncated at {cut}"
        elif what == "zero":
            i = rng.randrange(len(data))
            p.write_bytes(data[:i] + bytes(min(64, len(data) - i)) + data[i + 64:])
            name = f"64 zero bytes at {i}"
        elif what == "insert":
            i = rng.randrange(len(data))
            p.write_bytes(data[:i] + rng.randbytes(rng.randint(1, 32)) + data[i:])
            name = f"bytes inserted at {i}"
        elif what == "ticks":
            op = rng.choice(["swap", "repeat", "drop", "reverse", "drop-stamp"])
            i = rng.randrange(1, 30)

            def groups(g, op=op, i=i):
                if op == "swap":
                    return g[:i] + [g[i + 1], g[i]] + g[i + 2:]
                if op == "repeat":
                    return g[:i] + [g[i]] + g[i:]
                if op == "drop":
                    return g[:i] + g[i + 1 + i % 5:]
                if op == "reverse":
                    return list(reversed(g))
                return g[:i] + [[m for m in g[i] if m[1].topic != "/tick"]] + g[i + 1:]
            rewrite(good, p, groups=groups)
            name = f"ticks {op} at {i}"
        else:
            which = rng.choice(["episode", "outcome"])
            key = rng.choice(EPISODE_KEYS if which == "episode" else OUTCOME_KEYS)
            text_keys = {"driver", "schema_version", "scene_name", "scene_sha256", "episode_range", "start_time",
                         "ticks", "duration_s"}
            value = rng.choice(HOSTILE_TEXT if key in text_keys else HOSTILE_JSON)

            def edit(rec, key=key, value=value):
                rec[key] = value
            rewrite(good, p, **{which: edit}, checksum=(what == "meta"))
            name = f"{which}.{key} = {value[:30]!r}" + ("" if what == "meta" else " (checksum not updated)")
            # a few hostile values are in fact valid for their field
            must = not (what == "meta" and _valid_anyway(key, value))
        cmd = rng.choice([["inspect"], ["inspect", "--json"], ["replay"], ["replay", "--check"]])
        argv = [cmd[0], str(p)] + cmd[1:]
        cases.append(Case("recording", f"{name}; {' '.join(cmd)}", argv, must_refuse=must))
    return cases


# (key, hostile value) pairs that are in fact valid for their field: the reader may accept them
VALID_ANYWAY = {("seed", "null"), ("extra", "{}"), ("target_slot", "{}"), ("vehicle", "{}"), ("cameras", "[]"),
                ("driver", ""), ("scene_name", ""), ("episode_range", ""), ("start_time", ""), ("scene_sha256", ""),
                ("outcome", "{}"), ("extra", '{"id": "x"}'), ("extra", '{"length": "long"}'),
                ("extra", '{"width": 0}'), ("scene_sha256", "0" * 64), ("duration_s", "0" * 64),
                ("duration_s", "2.0"), ("scene_name", "2.0"), ("scene_name", "hacker"), ("scene_name", "0" * 64),
                ("outcome", '{"id": "x"}'), ("outcome", '{"length": "long"}'), ("outcome", '{"width": 0}'),
                ("target_slot", '{"length": "long"}')}


def _valid_anyway(key: str, value: str) -> bool:
    return (key, value) in VALID_ANYWAY and not (key, value) == ("target_slot", '{"length": "long"}')


def partial_cases(rng: random.Random, folder: Path, partial: Path, n: int) -> list[Case]:
    data = partial.read_bytes()
    spans = chunk_spans(data)
    cases = []
    for k in range(n):
        sub = folder / f"p{k}"
        sub.mkdir()
        p = sub / "ep.mcap.partial"
        what = rng.choice(["truncate", "flip", "swap", "duplicate", "remove", "garbage-tail"])
        if what == "truncate":
            p.write_bytes(data[:rng.randrange(len(data))])
        elif what == "flip":
            b = bytearray(data)
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
            p.write_bytes(bytes(b))
        elif what == "garbage-tail":
            p.write_bytes(data + rng.randbytes(rng.randint(1, 4000)))
        else:
            i = rng.randrange(1, len(spans) - 1)
            (a0, a1), (b0, b1) = spans[i], spans[i + 1]
            p.write_bytes({"swap": data[:a0] + data[b0:b1] + data[a0:a1] + data[b1:],
                           "duplicate": data[:a1] + data[a0:a1] + data[a1:],
                           "remove": data[:a0] + data[a1:]}[what])
        cases.append(Case("partial", f"partial {what}", ["recordings", "recover", str(p), "--json"],
                          must_refuse=False))
    return cases


SCENE_VALUES = ["0", "-1", "1e308", "1e-300", "nan", "inf", "-inf", "1000000000", '"x"', "[]", "true",
                "[[1.0, 2.0]]", "[" * 500 + "]" * 500, "9" * 400, "0.05", "1e12", '"../../etc"', "{}"]
SCENE_NAMES = ["../../escaped", "a/b", ".hidden", "", "x" * 200, "nul\\u0000", "sp ace", "ok-name"]


def scene_cases(rng: random.Random, folder: Path, n: int) -> list[Case]:
    text = DEFAULT_SCENE.read_text()
    lines = text.splitlines()
    numeric = [i for i, ln in enumerate(lines) if re.match(r"^\w+ = [-\d\[]", ln)]
    cases = []
    for k in range(n):
        what = rng.choice(["value", "name", "delete", "duplicate", "bytes", "nest", "undrivable"])
        new = list(lines)
        must = False
        if what == "undrivable":
            name, new = _undrivable(rng, new)
            must = True
        elif what == "value":
            i = rng.choice(numeric)
            key = new[i].split(" = ")[0]
            value = rng.choice(SCENE_VALUES)
            new[i] = f"{key} = {value}"
            name = f"{key} = {value[:20]}"
            must = value in ("nan", "inf", "-inf", '"x"', "true", "1e308", "1e-300", "1000000000", "1e12",
                             "[" * 500 + "]" * 500, "9" * 400, '"../../etc"', "{}") or \
                (value in ("0", "-1", "0.05") and key in ("width", "slot_width", "slot_length", "count",
                                                         "wall_height"))
        elif what == "name":
            value = rng.choice(SCENE_NAMES)
            new[new.index('name = "default"')] = f'name = "{value}"'
            name = f"scene.name = {value[:20]!r}"
            must = value != "ok-name"
        elif what == "delete":
            del new[rng.randrange(len(new))]
            name = "a line deleted"
        elif what == "duplicate":
            i = rng.randrange(len(new))
            new.insert(i, new[i])
            name = "a line duplicated"
        elif what == "nest":
            new.append("[extra]\nx = " + "[" * rng.randint(9, 5000) + "]" * 5000)
            name = "deep nesting"
            must = True
        else:
            b = bytearray("\n".join(new).encode())
            for _ in range(rng.randint(1, 5)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            p = folder / f"scene{k}.toml"
            p.write_bytes(bytes(b))
            cases.append(Case("scene", "random bytes", ["scenes", "validate", str(p)], must_refuse=False))
            continue
        p = folder / f"scene{k}.toml"
        p.write_text("\n".join(new) + "\n")
        cases.append(Case("scene", name, ["scenes", "validate", str(p)], must_refuse=must))
    return cases


def _undrivable(rng: random.Random, lines: list[str]) -> tuple[str, list[str]]:
    """The default lot made unusable for a car in one of a few ways (parkpilot/drivability.py)."""
    how = rng.choice(["pillar", "island", "wide aisle", "slot mouth", "short road"])
    at = lines.index("[[lot.entrances]]")
    if how == "pillar":                 # somewhere on the south or north aisle's centre-line
        x, y, side = rng.uniform(5.0, 53.0), rng.choice([8.75, 25.25]), rng.uniform(0.3, 2.0)
        extra = ["[[lot.pillars]]", f"center = [{x:.2f}, {y}]", f"size = [{side:.2f}, {side:.2f}]", ""]
    elif how == "island":               # across the south aisle, a little asphalt left on either side
        x, gap = rng.uniform(12.0, 44.0), rng.uniform(0.3, 1.5)
        extra = ["[[lot.islands]]", f"polygon = [[{x:.2f}, {5.5 + gap:.2f}], [{x + 2:.2f}, {5.5 + gap:.2f}], "
                 f"[{x + 2:.2f}, {12.0 - gap:.2f}], [{x:.2f}, {12.0 - gap:.2f}]]", ""]
    elif how == "slot mouth":           # in front of a slot of row A, clear of the aisle's centre-line
        k = rng.randrange(16)
        extra = ["[[lot.pillars]]", f"center = [{10.25 + 2.5 * k:.2f}, 6.2]", "size = [0.8, 0.8]", ""]
    elif how == "wide aisle":           # the south aisle drawn over rows A and B
        i = lines.index("points = [[4.0, 8.75], [54.0, 8.75]]")
        width = rng.choice([8.0, 12.0, 20.0, 50.0])
        return f"undrivable: {how}", lines[:i + 1] + [f"width = {width}"] + lines[i + 2:]
    else:                               # the east road ends just outside the gate
        i = lines.index("points = [[54.0, 17.0], [160.0, 17.0]]")
        end = 58.0 + rng.uniform(0.01, 4.0)
        return f"undrivable: {how}", lines[:i] + [f"points = [[54.0, 17.0], [{end:.2f}, 17.0]]"] + lines[i + 1:]
    return f"undrivable: {how}", lines[:at] + extra + lines[at:]


CLI_BAD = [
    ["scenes", "show", str(DEFAULT_SCENE), "--png", "{tmp}/x.png", "--px-per-m", "{v}"],
    ["collect", "--scene", str(DEFAULT_SCENE), "--episodes", "{v}", "--out", "{tmp}/c", "--quiet"],
    ["collect", "--scene", str(DEFAULT_SCENE), "--episodes", "1", "--workers", "{v}", "--out", "{tmp}/c", "--quiet"],
    ["collect", "--scene", str(DEFAULT_SCENE), "--episodes", "1", "--seed", "{v}", "--out", "{tmp}/c", "--quiet",
     "--no-record"],
    ["drive", "--scene", str(DEFAULT_SCENE), "--headless", "--max-frames", "{v}", "--no-record"],
    ["drive", "--scene", str(DEFAULT_SCENE), "--headless", "--jpeg-quality", "{v}", "--max-frames", "1"],
    ["drive", "--scene", str(DEFAULT_SCENE), "--headless", "--size", "{v}", "--max-frames", "1"],
    ["demo", "--short", "{v}", "--long", "0", "--out", "{tmp}/d"],
    ["replay", "{tmp}/none.mcap", "--fps", "{v}", "--video", "{tmp}/v.mp4"],
]
CLI_VALUES = ["0", "-1", "nan", "inf", "-inf", "1e400", "10000", "abc", "", "-0", "1e-300", "99999999999999999999",
              "0x10", "1x1", "100000x100000"]


def cli_cases(rng: random.Random, folder: Path, n: int) -> list[Case]:
    cases = []
    for k in range(n):
        tmpl = rng.choice(CLI_BAD)
        v = rng.choice(CLI_VALUES)
        if v == "10000" and tmpl[0] != "scenes":     # a valid count there: it would just run long
            v = "-5"
        if v in ("0", "-0") and "--seed" in tmpl:     # seed 0 is valid
            v = "-1"
        sub = folder / f"cli{k}"
        argv = [a.replace("{tmp}", str(sub)).replace("{v}", v) for a in tmpl]
        cases.append(Case("cli", " ".join(argv[:1] + [a for a in argv[1:] if a.startswith("--")][:3]) + f" = {v!r}",
                          argv, must_refuse=True))
    return cases


def path_cases(rng: random.Random, folder: Path, good: Path, n: int) -> list[Case]:
    f = folder / "a_file"
    f.write_text("x")
    places = [str(f), str(f / "sub"), "/proc/parkpilot/none", "/dev/null", "/proc/self/x", str(f / "a" / "b")]
    cases = []
    for k in range(n):
        place = rng.choice(places)
        which = rng.choice(["collect", "demo", "drive", "screenshot", "video", "png"])
        argv = {"collect": ["collect", "--scene", str(DEFAULT_SCENE), "--episodes", "1", "--out", place, "--quiet"],
                "demo": ["demo", "--short", "1", "--long", "0", "--out", place],
                "drive": ["drive", "--headless", "--max-frames", "1", "--out", place],
                "screenshot": ["drive", "--headless", "--max-frames", "1", "--no-record", "--screenshot",
                               place + "/s.png"],
                "video": ["replay", str(good), "--video", place + "/v.mp4"],
                "png": ["scenes", "show", str(DEFAULT_SCENE), "--png", place + "/x.png"]}[which]
        cases.append(Case("path", f"{which} into {place}", argv, must_refuse=True))
    return cases


def build_cases(folder: Path, total: int, seed: int) -> list[Case]:
    rng = random.Random(seed)
    good = _good_recording(folder)
    partial = _good_partial(folder)
    shares = {"recording": 0.45, "partial": 0.15, "scene": 0.25, "cli": 0.08, "path": 0.07}
    counts = {k: max(1, round(total * v)) for k, v in shares.items()}
    cases = (recording_cases(rng, folder, good, counts["recording"])
             + partial_cases(rng, folder, partial, counts["partial"])
             + scene_cases(rng, folder, counts["scene"])
             + cli_cases(rng, folder, counts["cli"])
             + path_cases(rng, folder, good, counts["path"]))
    rng.shuffle(cases)
    return cases[:total] if len(cases) > total else cases


def run(total: int, seed: int, *, progress: bool = False) -> Summary:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    summary = Summary()
    folder = Path(tempfile.mkdtemp(prefix="parkpilot-fuzz-"))
    try:
        cases = build_cases(folder, total, seed)
        for i, case in enumerate(cases):
            r = run_case(case)
            if r.case.kind == "partial" and r.rc == 0 and r.failure is None:
                _check_recovered(r)
            summary.results.append(r)
            if progress and (i + 1) % 100 == 0:
                print(f"  {i + 1}/{len(cases)} cases, {len(summary.failures())} failures", file=sys.stderr)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return summary


def _check_recovered(r: Result) -> None:
    """A recovery that reports success must have written a file the reader accepts whole."""
    from parkpilot.errors import RecordingError
    from parkpilot.recording import EpisodeReader
    partial = Path(r.case.argv[2])
    for out in partial.parent.glob("*.mcap"):
        try:
            ticks = [t.index for t in EpisodeReader(out).iter_ticks(decode_images=False)]
        except RecordingError as exc:
            r.failure, r.detail = "silent acceptance", f"recovered file is unreadable: {exc}"
            return
        if ticks != list(range(len(ticks))):
            r.failure, r.detail = "silent acceptance", "recovered ticks are not continuous"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=1200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="also print the summary as one JSON object")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    s = run(args.cases, args.seed, progress=True)
    print(s.report())
    print(f"fuzz: {time.perf_counter() - t0:.0f} s")
    if args.json:
        print(json.dumps(s.to_dict()))
    return 1 if s.failures() else 0


if __name__ == "__main__":
    raise SystemExit(main())
