"""What the command line prints: every option of every sub-command has a help text, `--json` output piped
into a reader that stops early (`| head`) ends quietly, summaries say "1 episode" (never "1 episodes"), and
`inspect` prints the outcome as a person reads it (slot label, rounded errors)."""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from parkpilot.cli import build_parser, main
from parkpilot.commands.collect import plural, print_summary
from parkpilot.recording.inspection import outcome_line

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "data" / "replay"


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    """(command path, action) for every argument of every (sub-)parser; and each sub-command's own help."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helped = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield path + (name,), helped.get(name)
                yield from _walk(sub, path + (name,))
        elif not isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
            yield path, action


def test_every_option_of_every_sub_command_has_a_help_text():
    items = list(_walk(build_parser(), ("parkpilot",)))
    commands = {p for p, a in items if not isinstance(a, argparse.Action)}
    assert len(commands) >= 10                      # the walk does reach the sub-commands
    missing = []
    for path, a in items:
        if isinstance(a, argparse.Action):
            text = a.help
            what = " ".join(path) + " " + ("/".join(a.option_strings) or a.dest)
        else:
            text, what = a, " ".join(path) + " (the sub-command itself)"
        if not text or text == argparse.SUPPRESS or not str(text).strip():
            missing.append(what)
    assert missing == [], f"arguments without a help text: {missing}"


def _closed_reader(args: list[str]) -> subprocess.CompletedProcess:
    """Run the CLI with stdout a pipe whose reader is already gone (what `| head` leaves after its lines)."""
    p = subprocess.Popen([sys.executable, str(ROOT / "main.py"), *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, cwd=ROOT)
    p.stdout.close()
    err = p.stderr.read()
    p.wait(timeout=120)
    return subprocess.CompletedProcess(p.args, p.returncode, b"", err)


def test_json_into_a_closed_pipe_ends_quietly():
    for args in (["inspect", str(CORPUS / "expert_short.mcap"), "--json"],
                 ["replay", str(CORPUS / "keyboard.mcap"), "--json"]):
        r = _closed_reader(args)
        assert b"Traceback" not in r.stderr and b"BrokenPipeError" not in r.stderr, r.stderr.decode()
        assert r.stderr.strip() == b"" and r.returncode == 141, (args, r.returncode, r.stderr)


def test_json_into_head_prints_its_first_line_and_nothing_on_stderr():
    r = subprocess.run(f"'{sys.executable}' main.py replay '{CORPUS / 'expert_long.mcap'}' --json | head -c 20",
                       shell=True, cwd=ROOT, capture_output=True, timeout=120)
    assert r.stdout.startswith(b'{"file": ') and r.stderr == b""


def test_plural():
    assert [plural(n, "episode") for n in (0, 1, 2)] == ["0 episodes", "1 episode", "2 episodes"]


def test_a_summary_of_one_episode_says_episode(capsys):
    s = {"episodes": 1, "success": 1, "tsr": 1.0, "accepted": 1, "accept_rate": 1.0, "collisions": 0,
         "planning_failures": 0, "timeouts": 0, "mean_time_s": 20.0, "frames": 1, "bytes": 1e6, "kept": 1,
         "episodes_per_min": 3.0, "realtime_factor": 5.0, "workers": 1, "wall_s": 20.0,
         "by_range": {"short": {"episodes": 1, "tsr": 1.0, "accept_rate": 1.0, "collisions": 0,
                                "mean_time_s": 20.0}}}
    print_summary(s)
    out = capsys.readouterr().out
    assert "1 episode:" in out and "short: 1 episode," in out and "1 file;" in out and "1 worker," in out
    assert "1 episodes" not in out and "1 files" not in out and "1 workers" not in out


def test_an_evaluation_of_one_episode_says_episode(capsys):
    from parkpilot.commands.eval import print_summary as print_eval
    s = {"episodes": 1, "range": "short", "seed": 7, "tsr": 1.0, "tfr": 0.0, "ntr": 0.0, "cr": 0.0,
         "other_rate": 0.0, "outcomes": {"success": 1}, "ape_m": 0.05, "aoe_deg": 0.5, "aot_s": 30.0,
         "planner_p50_ms": None, "planner_p99_ms": None, "emergency_stops": 0, "emergency_episodes": 0,
         "soft_stops": 0, "out": "e", "wall_s": 20.0, "workers": 1}
    print_eval(s)
    out = capsys.readouterr().out
    assert "1 short-range episode," in out and "1 worker)" in out
    assert "1 short-range episodes" not in out and "1 workers" not in out


def test_inspect_prints_the_outcome_readably(capsys):
    assert main(["inspect", str(CORPUS / "expert_short.mcap")]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("outcome:"))
    # the corpus episode timed out short of its slot (D12 when this was written): label, errors rounded
    # to 2 and 1 decimals, the reason, the time
    from parkpilot.recording import EpisodeReader
    r = EpisodeReader(CORPUS / "expert_short.mcap")
    o, label = r.outcome, r.metadata.extra["episode"]["target_label"]
    assert line == (f"outcome: {o['outcome']} in {label}: {o['position_error_m']:.2f} m, "
                    f"{o['heading_error_deg']:.1f} deg off (not accepted); {o['detail']}; after {o['t']:.1f} s")
    assert repr(o["heading_error_deg"]) not in out and repr(o["plan"]["cost"]) not in out    # no raw floats


def test_outcome_line_cases():
    assert outcome_line(None) == "none recorded (episode did not finish cleanly)"
    assert outcome_line({"outcome": "success", "position_error_m": 0.1234, "heading_error_deg": 0.456,
                         "accepted": True}, "B3") == "success in B3: 0.12 m, 0.5 deg off (accepted)"
    line = outcome_line({"outcome": "collision", "collision": {"t": 3.21, "kind": "wall", "name": "wall"}})
    assert line == "collision: collision with wall at 3.21 s"
