"""`parkpilot eval`: closed-loop evaluation, headless, in parallel worker processes.

    parkpilot eval --model runs/x/last --range short --episodes 100 --seed 1000000 --workers 2 --out eval/x
    parkpilot eval --expert --range long --episodes 100 --out eval/expert_long --no-cameras

Each episode runs through the SAME episode runner as `collect` (collection.run_episode: SimVehicle, or
with --vehicle sim-can the simulated car behind its CAN bus, + EKF + the driver + the safety Supervisor
in the DriveLoop, judged by evaluation/outcome.py); the expert is
evaluated by the same code as the reference row. Writes DIR/episodes.csv (a row per episode), one
recording per episode, DIR/summary.json (the paper's metrics, evaluation/closed_loop.py), DIR/paths.png
(the driven paths over the lot) and DIR/eval_config.toml; prints the summary (with --json: one JSON
object on the last line).
"""
from __future__ import annotations


import json
import math
import re
import sys
from pathlib import Path

from parkpilot.backends import add_arguments as add_backend_arguments
from parkpilot.commands.drive import _int_in
from parkpilot.errors import ConfigError
from parkpilot.scene import DEFAULT_SCENE

# --ablate NAME -> the ModelConfig switch that checkpoint must have turned off
ABLATIONS = {"no-tca": "use_tca", "no-sca": "use_sca", "no-llm": "use_language", "no-3dpe": "use_3d_pe",
             "no-cameras": "use_cameras"}
OUT_FILES = ("episodes.csv", "summary.json", "paths.png", "eval_config.toml")
DEFAULT_SEED = 1_000_000      # far from the seeds `collect` uses for training data (0, 1, 2, ...)


def register(sub) -> None:
    p = sub.add_parser(
        "eval", help="closed-loop evaluation of a checkpoint (or the expert): TSR, TFR, NTR, CR, APE, AOE, AOT",
        description="Closed-loop episodes headless, through the same episode runner and safety supervisor as "
                    "`collect` and the app. Writes a recording and a CSV row per episode, summary.json, "
                    "paths.png.")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--model", metavar="CKPT",
                     help="checkpoint folder of the policy to evaluate (default: the shipped models/parkpilot-cpu)")
    who.add_argument("--expert", action="store_true", help="evaluate the scripted expert (the reference row)")
    who.add_argument("--oracle", action="store_true",
                     help="the ceiling of the policy's loop: the expert's plan from the estimate, as the model's "
                          "30 points at 0.2 s (its training label), through the policy's MPC and supervisor "
                          "(drivers/oracle.py; plans apply 0.1 s late unless --planner-latency); no model, "
                          "no cameras needed")
    p.add_argument("--oracle-noise", type=float, default=None, metavar="M",
                   help="with --oracle: a model with a known error; each plan gets a seeded error growing "
                        "along it, its points M metres from the label on average, persistent from plan to "
                        "plan (drivers/oracle.py); TSR against M says how good plans must be to park")
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene file (default: scenes/default.toml)")
    p.add_argument("--range", choices=("short", "long"), default="short", help="start distance class")
    p.add_argument("--episodes", type=_int_in(1, 1_000_000), default=10, help="episodes (default 10)")
    p.add_argument("--seed", type=_int_in(0, 2**63 - 1), default=DEFAULT_SEED,
                   help=f"episode i uses seed SEED+i (default {DEFAULT_SEED}: away from training seeds; "
                        "a checkpoint whose training recordings used one of these seeds is reported)")
    p.add_argument("--corrupt", choices=("camera-crash", "blur"), default=None,
                   help="robustness test: the planner sees one camera (--corrupt-camera) black or blurred; "
                        "the recording keeps the real images")
    p.add_argument("--corrupt-camera", default="front", help="which camera --corrupt hits (default front)")
    p.add_argument("--ablate", choices=sorted(ABLATIONS), default=None,
                   help="CHECK that the checkpoint IS that ablation (its config has model.use_tca / use_sca / "
                        "use_language / use_3d_pe / use_cameras = false) and label the run with it; it does "
                        "not switch anything off in a trained model: the paper trains one model per ablation, "
                        "so train it with that switch and evaluate that checkpoint")
    p.add_argument("--planner-latency", type=float, default=None, metavar="S",
                   help="apply each plan S seconds after its observation (reproducible figures); default: "
                        "its measured latency")
    p.add_argument("--hide-past", action="store_true",
                   help="the model sees no past track (zeros, as model.past_dropout trained it to): it plans "
                        "from the cameras, the ego state and the goal alone")
    p.add_argument("--planning-hz", type=float, default=10.0, help="planning rate (default 10 Hz)")
    p.add_argument("--workers", type=_int_in(1, 256), default=1,
                   help="parallel worker processes (with --backend ray: the local Ray instance's CPUs)")
    add_backend_arguments(p)
    p.add_argument("--vehicle", choices=("sim", "sim-can"), default="sim",
                   help="sim: the simulator directly; sim-can: the simulated car's ECUs on a virtual CAN bus, "
                        "driven through CanVehicle as a real car is (the same vehicles as collect --vehicle)")
    p.add_argument("--out", required=True, help="output folder (must not hold an earlier evaluation)")
    p.add_argument("--no-cameras", action="store_true",
                   help="do not render cameras (the expert, or a no-cameras model: much faster)")
    p.add_argument("--no-record", action="store_true", help="write no recordings (CSV, summary and PNG only)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="judge time-out for short episodes, s (default 120; long: x2.5)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object (last line)")
    p.set_defaults(func=run)


def check_ablation(checkpoint: str, ablate: str | None) -> dict:
    """The checkpoint's model switches; raises ConfigError if --ablate names one that is not off."""
    from parkpilot.learning import checkpoint as ckpt
    from parkpilot.learning.run_config import RunConfig
    run = ckpt.read_run_config(checkpoint, RunConfig)
    switches = {name: bool(getattr(run.model, attr)) for name, attr in ABLATIONS.items()}
    if ablate is not None and switches[ablate]:
        raise ConfigError(f"--ablate {ablate}: this checkpoint was trained with model.{ABLATIONS[ablate]} = true, "
                          f"so it is not the {ablate} ablation; train one with that switch set to false",
                          source=str(checkpoint), field="--ablate")
    return {ABLATIONS[k]: v for k, v in switches.items()}


def model_switches(checkpoint: str, ablate: str | None, no_cameras: bool, *, hint: str = "") -> dict:
    """check_ablation, and refuses --no-cameras for a model that reads the cameras (`hint`: the caller's
    other way out, appended to the message)."""
    switches = check_ablation(checkpoint, ablate)
    if no_cameras and switches["use_cameras"]:
        raise ConfigError(f"this model needs the cameras; drop --no-cameras{hint}", field="--no-cameras")
    return switches


def check_timeout(seconds: float | None) -> None:
    """--timeout (None: the judge's default) must be a positive number of seconds."""
    if seconds is not None and not (seconds > 0 and seconds < 1e6):
        raise ConfigError(f"must be a positive number of seconds, got {seconds}", field="--timeout")


def training_seeds(provenance: dict) -> set[int]:
    """Seeds of the training recordings a checkpoint lists (from collect's file names)."""
    out = set()
    for d in provenance.get("data", []) or []:
        m = re.search(r"_(\d+)\.mcap$", str(d.get("path", "")))
        if m:
            out.add(int(m.group(1)))
    return out


def command_line(args) -> str:
    """The evaluation as a command that reproduces it (for the summary and the README's tables)."""
    who = ["--model", str(args.model)] if args.model else ["--oracle"] if args.oracle else ["--expert"]
    parts = ["parkpilot", "eval", *who,
             "--scene", str(args.scene), "--range", args.range, "--episodes", str(args.episodes), "--seed",
             str(args.seed)]
    for flag, value in (("--oracle-noise", args.oracle_noise), ("--corrupt", args.corrupt),
                        ("--ablate", args.ablate), ("--planner-latency", args.planner_latency),
                        ("--timeout", args.timeout)):
        if value is not None:
            parts += [flag, str(value)]
    if args.corrupt:
        parts += ["--corrupt-camera", args.corrupt_camera]
    if args.model or args.oracle:
        parts += ["--planning-hz", str(args.planning_hz)]
    if args.hide_past:
        parts.append("--hide-past")
    if args.no_cameras:
        parts.append("--no-cameras")
    if args.vehicle != "sim":
        parts += ["--vehicle", args.vehicle]
    if getattr(args, "backend", "local") != "local":      # where it ran; the episodes are the same
        parts += ["--backend", args.backend, *(["--address", args.address] if args.address else [])]
    return " ".join(parts + ["--workers", str(args.workers), "--out", str(args.out)])


def driver_of(args) -> str:
    return "policy" if args.model else "oracle" if args.oracle else "expert"


def build_config(args):
    from parkpilot.collection import CollectConfig
    from parkpilot.evaluation.outcome import JudgeConfig
    policy = None
    if args.model:
        from parkpilot.drivers.policy import PolicyConfig
        policy = PolicyConfig(checkpoint=str(args.model), planning_hz=args.planning_hz,
                              planner_latency_s=args.planner_latency, corrupt=args.corrupt,
                              corrupt_camera=args.corrupt_camera, hide_past=args.hide_past)
    elif args.oracle:
        from parkpilot.drivers.oracle import ORACLE_LATENCY_S
        from parkpilot.drivers.policy import PolicyConfig
        latency = ORACLE_LATENCY_S if args.planner_latency is None else args.planner_latency
        policy = PolicyConfig(planning_hz=args.planning_hz, planner_latency_s=latency)
    oracle = None
    if args.oracle and args.oracle_noise:
        from parkpilot.drivers.oracle import OracleConfig
        oracle = OracleConfig(noise_m=args.oracle_noise)
    judge = JudgeConfig() if args.timeout is None else JudgeConfig(timeout_s=args.timeout)
    return CollectConfig(scene=args.scene, episodes=args.episodes, range=args.range, seed=args.seed,
                         workers=args.workers, out=args.out, keep_all=True, cameras=not args.no_cameras,
                         record=not args.no_record, keep_paths=True, judge=judge,
                         driver=driver_of(args), policy=policy, vehicle=args.vehicle, oracle=oracle)


def run(args) -> int:
    from parkpilot.collection import recording_name, resolved_config, run_jobs
    from parkpilot.commands.demo import draw_paths
    from parkpilot.evaluation.closed_loop import closed_loop_summary, write_csv
    from parkpilot.paths import inside, output_dir
    from parkpilot.scene import load_scene

    if not args.model and not args.expert and not args.oracle:
        from parkpilot.paths import SHIPPED_MODEL, shipped_model
        args.model = shipped_model()
        if args.model is None:
            raise ConfigError(f"give --model CKPT or --expert (this checkout has no shipped model in "
                              f"{SHIPPED_MODEL})", field="--model")
    if args.planner_latency is not None and not args.planner_latency >= 0:
        raise ConfigError(f"must be >= 0 s, got {args.planner_latency}", field="--planner-latency")
    check_timeout(args.timeout)
    if args.expert and (args.corrupt or args.ablate or args.planner_latency is not None or args.hide_past):
        raise ConfigError("--corrupt, --ablate, --planner-latency and --hide-past apply to --model only",
                          field="--expert")
    if args.oracle_noise is not None and not args.oracle:
        raise ConfigError("applies to --oracle only", field="--oracle-noise")
    if args.oracle_noise is not None and not (math.isfinite(args.oracle_noise) and args.oracle_noise >= 0):
        raise ConfigError(f"must be a finite number of metres >= 0, got {args.oracle_noise}", field="--oracle-noise")
    if args.oracle and (args.corrupt or args.ablate or args.hide_past):
        raise ConfigError("--corrupt, --ablate and --hide-past apply to --model only: the oracle sees no "
                          "camera and no past track", field="--oracle")
    from parkpilot.backends import check, from_args
    backend = from_args(args)
    check(backend)           # Ray missing or its cluster unreachable: one line, before anything is written
    config = build_config(args)
    meta: dict = {"driver": driver_of(args), "checkpoint": args.model, "ablate": args.ablate,
                  "corrupt": args.corrupt, "corrupt_camera": args.corrupt_camera if args.corrupt else None,
                  "hide_past": args.hide_past or None, "oracle_noise_m": args.oracle_noise or None,
                  "planner_latency_s": config.policy.planner_latency_s if config.policy else None,
                  "planning_hz": args.planning_hz if args.model or args.oracle else None,
                  "vehicle": args.vehicle, "command": command_line(args)}
    if args.model:
        from parkpilot.learning import checkpoint as ckpt
        prov = ckpt.read_provenance(args.model)
        switches = model_switches(args.model, args.ablate, args.no_cameras)
        overlap = sorted(training_seeds(prov) & set(range(args.seed, args.seed + args.episodes)))
        meta.update({"model": switches, "provenance": {k: prov.get(k) for k in (
            "git_commit", "steps", "epoch", "samples", "train_minutes", "seed", "torch")},
            "seeds_overlap_training": overlap})
        if overlap:
            print(f"parkpilot eval: warning: seeds {overlap[:10]} were used for this checkpoint's training "
                  f"data", file=sys.stderr)
    scene = load_scene(args.scene)
    out = Path(args.out)
    output_dir(out, field="--out")
    taken = [out / f for f in OUT_FILES]
    if config.record:
        for i in range(config.episodes):
            f = inside(out, recording_name(scene.name, config.seed + i, config.driver), field="--out")
            taken += [f, f.with_name(f.name + ".partial")]
    for p in taken:
        if p.exists():
            raise ConfigError(f"{p} already exists; nothing is overwritten: choose another --out",
                              source=str(out), field="--out")
    import tomli_w
    resolved = resolved_config(config)
    resolved["eval"] = {k: v for k, v in meta.items() if v is not None and not isinstance(v, (list, dict))}
    (out / "eval_config.toml").write_text(tomli_w.dumps(resolved))

    results, wall = run_jobs([(config, i) for i in range(config.episodes)], config.workers, not args.quiet,
                             backend=backend)
    write_csv(out / "episodes.csv", results)
    lat = [x for r in results for x in (r.latencies_ms or [])]
    summary = closed_loop_summary(results, latencies_ms=lat if args.model or args.oracle else None)
    summary.update({"scene": args.scene, "range": args.range, "seed": args.seed, "wall_s": round(wall, 2),
                    "workers": args.workers, "backend": backend.kind, "out": str(out), **meta})
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    draw_paths(scene, results, out / "paths.png")
    print_summary(summary)
    if args.json:
        print(json.dumps(summary))
    return 0


def _f(v, fmt: str, scale: float = 1.0) -> str:
    return "-" if v is None else format(v * scale, fmt)


def print_summary(s: dict, file=None) -> None:
    # file None: print's own default, the sys.stdout of the call (a default of sys.stdout would bind the
    # stream of the first import, which a test's captured and closed stream can be)
    who = s.get("checkpoint") or ("oracle (the expert's plan through the policy's loop)"
                                  if s.get("driver") == "oracle" else "expert")
    extra = ", ".join(x for x in (f"ablation {s['ablate']}" if s.get("ablate") else "",
                                  f"corrupt {s['corrupt']} ({s['corrupt_camera']})" if s.get("corrupt") else "",
                                  f"plan noise {s['oracle_noise_m']:g} m" if s.get("oracle_noise_m") else "") if x)
    from parkpilot.commands.collect import plural
    print(f"{who}{' [' + extra + ']' if extra else ''}: {plural(s['episodes'], s['range'] + '-range episode')}, seeds "
          f"{s['seed']}..{s['seed'] + s['episodes'] - 1}", file=file)
    print(f"TSR {_f(s['tsr'], '.1f', 100)}%  TFR {_f(s['tfr'], '.1f', 100)}%  NTR {_f(s['ntr'], '.1f', 100)}%  "
          f"CR {_f(s['cr'], '.1f', 100)}%  other {_f(s['other_rate'], '.1f', 100)}%  {s['outcomes']}", file=file)
    print(f"APE {_f(s['ape_m'], '.3f')} m  AOE {_f(s['aoe_deg'], '.2f')} deg  AOT {_f(s['aot_s'], '.1f')} s  "
          f"planner p50/p99 {_f(s['planner_p50_ms'], '.1f')}/{_f(s['planner_p99_ms'], '.1f')} ms  "
          f"emergency stops {s['emergency_stops']} in {s['emergency_episodes']} episode(s), soft stops "
          f"{s['soft_stops']}", file=file)
    if s.get("ol_l2_m") is not None:
        print(f"open loop: L2 {s['ol_l2_m']:.3f} m  Hausdorff {s['ol_hausdorff_m']:.3f} m  Fourier "
              f"{s['ol_fourier']:.3f}", file=file)
    print(f"wrote {s['out']}/episodes.csv, summary.json, paths.png ({s['wall_s']:.0f} s, {plural(s['workers'], 'worker')})",
          file=file)


__all__ = ["register", "run", "check_ablation", "model_switches", "check_timeout", "ABLATIONS"]

