"""`parkpilot collect`: expert demonstrations, headless, in parallel worker processes.

    parkpilot collect --expert --episodes 200 --range mixed --seed 0 --workers 2 --out recordings/expert

Writes one .mcap per kept episode (expert_<scene>_<seed>.mcap), collect_config.toml (the resolved
configuration), summary.json and episodes.jsonl next to them; prints a summary (with --json: one JSON
object on the last line).
"""
from __future__ import annotations

import json
from pathlib import Path

from parkpilot.backends import add_arguments as add_backend_arguments
from parkpilot.commands.drive import _int_in
from parkpilot.scene import DEFAULT_SCENE


def register(sub) -> None:
    p = sub.add_parser("collect", help="collect expert demonstrations headlessly")
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene file (default: scenes/default.toml)")
    p.add_argument("--episodes", type=_int_in(1, 1_000_000), default=10, help="episodes to run (default 10)")
    p.add_argument("--range", choices=("short", "long", "mixed"), default="mixed",
                   help="start distance class; mixed alternates short and long")
    p.add_argument("--seed", type=_int_in(0, 2**63 - 1), default=0, help="episode i uses seed SEED+i")
    p.add_argument("--workers", type=_int_in(1, 256), default=1,
                   help="parallel worker processes (with --backend ray: the local Ray instance's CPUs)")
    p.add_argument("--out", default="recordings/expert", help="output folder")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object (last line)")
    p.add_argument("--keep-all", action="store_true",
                   help="keep every episode (default: only those within the acceptance bound)")
    p.add_argument("--expert", action="store_true", help="drive with the expert (the only driver for now)")
    p.add_argument("--perturb", type=float, default=0.0, metavar="SIGMA",
                   help="DART-style perturbed demonstrations: seeded bursts (0.5-1.5 s, 2-5 s apart) that hold the "
                        "expert's steering wheel plus an offset of up to SIGMA x 3 rad and add up to SIGMA x 0.15 to "
                        "its pedals, none near the slot or a cusp; the expert recovers, and its plan from each state "
                        "is recorded as the label (default 0: clean; must be finite and >= 0)")
    p.add_argument("--target-kinds", default="", metavar="KIND[,KIND]",
                   help="only slots of these kinds are targets: regular, narrow, disabled, ev (scene rows "
                        "declare them; default: any slot)")
    p.add_argument("--no-cameras", action="store_true", help="do not render or record camera images")
    p.add_argument("--no-record", action="store_true", help="run and judge only, write no recordings")
    p.add_argument("--park", choices=("reverse", "forward", "either"), default="reverse",
                   help="reverse into the slot (default), nose in, or whichever is shorter")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--vehicle", choices=("sim", "sim-can"), default="sim",
                   help="sim: the simulator directly; sim-can: the simulated car's ECUs on a virtual CAN bus, "
                        "driven through CanVehicle as a real car is")
    p.add_argument("--can-log", choices=("asc", "blf", "log"), default="",
                   help="with --vehicle sim-can: write each kept episode's raw CAN frames beside its recording")
    p.add_argument("--resume", action="store_true",
                   help="continue a killed run in the same --out folder with the same options: finished "
                        "episodes are kept, the rest run (again)")
    add_backend_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from parkpilot.backends import check, from_args
    from parkpilot.collection import CollectConfig, collect, run_summary

    backend = from_args(args)
    check(backend)           # Ray missing or its cluster unreachable: one line, before anything is written
    config = CollectConfig(scene=args.scene, episodes=args.episodes, range=args.range, seed=args.seed,
                           workers=args.workers, out=args.out, keep_all=args.keep_all,
                           cameras=not args.no_cameras, record=not args.no_record, park=args.park,
                           vehicle=args.vehicle, can_log=args.can_log, perturb=args.perturb,
                           target_kinds=tuple(k for k in args.target_kinds.split(",") if k))
    # with recording on, the config, episodes.jsonl and summary.json are written as episodes finish
    results, wall = collect(config, progress=not args.quiet, log=config.record, resume=args.resume,
                            backend=backend)
    if config.record:        # the summary as the run log wrote it (with what a resumed run took over)
        summary = json.loads((Path(args.out) / "summary.json").read_text())
    else:
        summary = run_summary(config, results, wall)
    print_summary(summary)
    if args.json:
        print(json.dumps(summary))
    return 0


def plural(n, word: str) -> str:
    """`1 episode`, `2 episodes`, `0 episodes`."""
    return f"{n} {word}" + ("" if n == 1 else "s")


def print_summary(s: dict, file=None) -> None:
    # file None: print's own default, the sys.stdout of the call (a default of sys.stdout would bind the
    # stream of the first import, which a test's captured and closed stream can be)
    n = s["episodes"]
    print(f"{plural(n, 'episode')}: success {s['success']} (tsr {100 * s['tsr']:.1f}%), accepted {s['accepted']} "
          f"({100 * s['accept_rate']:.1f}%), collisions {s['collisions']}, planning failures "
          f"{s['planning_failures']}, timeouts {s['timeouts']}", file=file)
    if s.get("mean_position_error_m") is not None:
        print(f"accuracy (successes): mean {s['mean_position_error_m']:.3f} m / {s['mean_heading_error_deg']:.2f} deg, "
              f"max {s['max_position_error_m']:.3f} m / {s['max_heading_error_deg']:.2f} deg", file=file)
    print(f"mean episode {s['mean_time_s']:.1f} s simulated; {plural(s['frames'], 'camera frame')}, "
          f"{s['bytes'] / 1e6:.1f} MB kept in {plural(s['kept'], 'file')}; {s['episodes_per_min']:.1f} episodes/min, "
          f"{s['realtime_factor']:.1f}x real time per worker ({plural(s['workers'], 'worker')}, {s['wall_s']:.0f} s)",
          file=file)
    if s.get("rejections"):
        print(f"rejected {sum(s['rejections'].values())}: "
              + ", ".join(f"{why} {n}" for why, n in s["rejections"].items()), file=file)
    for cls, r in s.get("by_range", {}).items():
        print(f"  {cls}: {plural(r['episodes'], 'episode')}, tsr {100 * r['tsr']:.1f}%, accepted "
              f"{100 * r['accept_rate']:.1f}%, collisions {r['collisions']}, mean {r['mean_time_s']:.1f} s",
              file=file)
