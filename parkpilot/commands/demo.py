"""`parkpilot demo --out DIR` (what `make demo` runs): the shipped ParkingTransformer
(`models/parkpilot-cpu`, or `--model CKPT`) parks the car on the default scene, headless, short and long
range, through the same loop, MPC and safety supervisor as `eval`, with one scripted-expert episode beside
it as the reference; all episodes share one pool of worker processes. Prints the closed-loop metric table,
and writes DIR/demo_paths.png (the driven paths over the lot, with the model's predicted trajectories
every 2 s), DIR/demo_episode.mp4 (one model episode: the top-down view with its plan, the four camera views,
the HUD and the model's scene description, generated once a second) and the recordings. Without a shipped
model (or with `--expert-only`) the expert drives them all, as before a model shipped.

If a part it needs is missing (estimator, controller, renderer, recorder) it says which and stops with
exit code 1 instead of a traceback.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from parkpilot.commands.drive import _int_in
from parkpilot.errors import ConfigError
from parkpilot.scene import DEFAULT_SCENE

_NEEDED = (("parkpilot.estimation", "Ekf", "the EKF"), ("parkpilot.control", "PathTracker", "the MPC path tracker"),
           ("parkpilot.sim.sensors", "SensorSuite", "the sensor models"),
           ("parkpilot.sim.cameras", "SurroundRenderer", "the camera renderer"),
           ("parkpilot.recording", "EpisodeWriter", "the episode recorder"))

_COLOURS = [(255, 80, 255), (0, 220, 255), (80, 255, 80), (255, 160, 0), (0, 80, 255), (255, 255, 255)]


# The model's episodes are judged on a 60 s time-out (long range: 150 s): a model that loses its way must
# not hold the demo for the 5 minutes of eval's long-range default.
DEMO_TIMEOUT_S = 60.0
DEMO_PLANNER_LATENCY_S = 0.05        # as the shipped figures were measured: deterministic, not the clock's
DEMO_DESCRIBE_PERIOD_S = 1.0         # the model describes the scene once a second (recorded; in the video)
PLANS_EVERY_S = 2.0                  # predicted trajectories drawn on the path plot
VIDEO_FPS = 10.0


def register(sub) -> None:
    p = sub.add_parser("demo", help="the shipped model parks the car (one expert episode beside it); paths, video")
    p.add_argument("--out", default="demo_out", help="output folder (recordings, summary, demo_paths.png)")
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene file (default: the default lot)")
    p.add_argument("--model", default=None, metavar="CKPT",
                   help="checkpoint that drives (default: the shipped models/parkpilot-cpu when present)")
    p.add_argument("--expert-only", action="store_true", help="the scripted expert drives every episode")
    p.add_argument("--short", type=_int_in(0, 1000), default=3, help="short-range episodes")
    p.add_argument("--long", type=_int_in(0, 1000), default=1, help="long-range episodes")
    p.add_argument("--seed", type=_int_in(0, 2**63 - 1), default=0,
                   help="first seed (default 0): short episodes use seed, seed+1, ..., long ones seed+1000, ...")
    p.add_argument("--workers", type=_int_in(1, 256), default=2, help="parallel episode workers (default 2)")
    p.add_argument("--no-cameras", action="store_true", help="record no camera images (expert only)")
    p.add_argument("--timeout", type=float, default=DEMO_TIMEOUT_S, metavar="S",
                   help=f"the model's episodes: judge time-out of short range, s (long: x2.5; default "
                        f"{DEMO_TIMEOUT_S:g})")
    p.add_argument("--no-video", action="store_true", help="write no demo_episode.mp4")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object (last line)")
    p.set_defaults(func=run)


def missing_parts() -> list[str]:
    import importlib
    out = []
    for mod, name, what in _NEEDED:
        try:
            m = importlib.import_module(mod)
            getattr(m, name)
        except (ImportError, AttributeError) as exc:
            out.append(f"{what} ({mod}.{name}: {exc})")
    return out


def _model(args) -> str | None:
    """The checkpoint that drives, checked before anything runs; None: the expert drives."""
    if args.expert_only:
        if args.model:
            raise ConfigError("--model and --expert-only exclude each other", field="--expert-only")
        return None
    from parkpilot.paths import shipped_model
    model = args.model or shipped_model()
    if model is None:
        return None
    from parkpilot.commands.eval import model_switches
    # a missing or damaged checkpoint, or one that reads the cameras with --no-cameras: one line, now
    model_switches(model, None, args.no_cameras, hint=" (or add --expert-only)")
    return str(model)


def _configs(args, run_dir: Path, model: str | None) -> list:
    from parkpilot.collection import CollectConfig
    from parkpilot.evaluation.outcome import JudgeConfig
    base = dict(scene=args.scene, workers=args.workers, out=str(run_dir), keep_all=True,
                cameras=not args.no_cameras, keep_paths=True)
    drive: dict = {}
    if model is not None:
        from parkpilot.drivers.policy import PolicyConfig
        drive = dict(driver="policy", policy=PolicyConfig(checkpoint=model,
                                                          planner_latency_s=DEMO_PLANNER_LATENCY_S,
                                                          describe_period_s=DEMO_DESCRIBE_PERIOD_S),
                     judge=JudgeConfig(timeout_s=args.timeout))
    out = []
    # Short episodes use seeds seed.., long ones seed+1000.. (so the two sets never collide).
    if args.short:
        out.append(CollectConfig(episodes=args.short, range="short", seed=args.seed, **base, **drive))
    if args.long:
        out.append(CollectConfig(episodes=args.long, range="long", seed=args.seed + 1000, **base, **drive))
    if model is not None:
        # the reference: the expert on the first short seed (or long, when no short ones were asked for)
        rng, seed = ("short", args.seed) if args.short else ("long", args.seed + 1000)
        out.append(CollectConfig(episodes=1, range=rng, seed=seed, **base))
    return out


def run(args) -> int:
    missing = missing_parts()
    if missing:
        print("parkpilot demo: cannot run the expert yet, missing: " + "; ".join(missing), file=sys.stderr)
        return 1
    from parkpilot.collection import run_jobs, summarize, write_resolved_config
    from parkpilot.commands.collect import plural, print_summary
    from parkpilot.paths import output_dir
    from parkpilot.scene import load_scene

    scene = load_scene(args.scene)
    out = Path(args.out)
    output_dir(out, field="--out")
    if args.short <= 0 and args.long <= 0:
        raise ConfigError("nothing to run: --short and --long are both 0", field="short")
    from parkpilot.commands.eval import check_timeout
    check_timeout(args.timeout)
    model = _model(args)
    run_dir = _fresh_dir(out / "recordings")
    output_dir(run_dir, field="--out")
    configs = _configs(args, run_dir, model)
    if model is None:
        print("parkpilot demo: the scripted expert drives" + (" (no shipped model in models/parkpilot-cpu)"
                                                              if not args.expert_only else ""))
    else:
        print(f"parkpilot demo: {model} drives (through the MPC and the safety supervisor); "
              f"one expert episode as the reference")
    # One pool for every set; the long episodes go first so that they overlap the short ones.
    jobs = [(c, i) for c in sorted(configs, key=lambda c: c.range != "long") for i in range(c.episodes)]
    results, wall = run_jobs(jobs, args.workers)
    results = sorted(results, key=lambda r: (r.driver != "policy", r.range, r.index))
    summary = summarize(results, wall, args.workers)
    summary["out"] = str(run_dir)
    for c in configs:
        write_resolved_config(c, run_dir / f"collect_config_{c.driver}_{c.range}.toml")
    if model is None:
        print_summary(summary)
    else:
        summary["model"] = model
        summary["closed_loop"] = _metric_table(results)
    png = run_dir / "demo_paths.png"
    draw_paths(scene, results, png)
    shutil.copyfile(png, out / "demo_paths.png")
    wrote = [str(out / "demo_paths.png")]
    if model is not None and not args.no_video:
        episode = _video_episode(results)
        if episode is not None:
            from parkpilot.app.video import write_video
            mp4 = run_dir / "demo_episode.mp4"
            write_video(episode.file, mp4, fps=VIDEO_FPS)
            shutil.copyfile(mp4, out / "demo_episode.mp4")
            summary["video"] = {"file": str(out / "demo_episode.mp4"), "episode": episode.file}
            wrote.append(f"{out / 'demo_episode.mp4'} (seed {episode.seed}, {episode.range} range, "
                         f"{episode.outcome})")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {' and '.join(wrote)}; {plural(sum(r.kept for r in results), 'recording')}, summary and "
          f"configs in {run_dir}")
    if args.json:
        print(json.dumps(summary))
    return 0


def _metric_table(results) -> list[dict]:
    """The closed-loop figures (paper: TSR, CR, APE, AOE, AOT) per driver and range, printed as a table."""
    from parkpilot.evaluation.closed_loop import closed_loop_summary

    def f(v, fmt, unit=""):
        return "-" if v is None else format(v, fmt) + unit
    rows = []
    groups: dict[tuple[str, str], list] = {}
    for r in results:
        groups.setdefault((r.driver, r.range), []).append(r)
    print(f"{'driver':8} {'range':6} {'episodes':>8} {'TSR':>6} {'CR':>6} {'APE':>8} {'AOE':>7} {'AOT':>7}  outcomes")
    for (driver, rng), rs in groups.items():
        lat = [x for r in rs for x in (r.latencies_ms or [])]
        s = closed_loop_summary(rs, latencies_ms=lat or None)
        rows.append({"driver": driver, "range": rng, **s})
        print(f"{driver:8} {rng:6} {s['episodes']:>8} {f(s['tsr'] * 100, '.0f', '%'):>6} "
              f"{f(s['cr'] * 100, '.0f', '%'):>6} {f(s['ape_m'], '.3f', ' m'):>8} {f(s['aoe_deg'], '.2f', '°'):>7} "
              f"{f(s['aot_s'], '.1f', ' s'):>7}  "
              + ", ".join(f"{k} {v}" for k, v in s["outcomes"].items()))
    return rows


def _video_episode(results):
    """The model's episode to film: its first parked short-range one, else its first recorded one."""
    mine = [r for r in results if r.driver == "policy" and r.file]
    parked = [r for r in mine if r.success]
    return (sorted(parked, key=lambda r: r.range != "short") or mine or [None])[0]


def _fresh_dir(base: Path) -> Path:
    """base, or base-2, base-3, ... : never write into a folder that already holds recordings."""
    p, k = base, 1
    while p.exists() and (not p.is_dir() or any(p.iterdir())):
        k += 1
        p = base.with_name(f"{base.name}-{k}")
    p.mkdir(parents=True, exist_ok=True)
    return p


def draw_paths(scene, results, png: Path) -> None:
    """The lot with each episode's driven rear-axle path (ground truth) and its target slot; for a
    recorded model episode also its predicted trajectories every PLANS_EVERY_S (dots, from the car's
    estimated pose when each was made)."""
    import numpy as np

    from parkpilot.errors import RecordingError
    from parkpilot.recording.plans import recorded_plans
    from parkpilot.recording.reader import EpisodeReader
    from parkpilot.viz.topdown import Overlay, TopDownConfig, TopDownRenderer, save_png
    xs, ys = scene.boundary[:, 0], scene.boundary[:, 1]
    region = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
    r = TopDownRenderer(scene, None, config=TopDownConfig(px_per_m=14.0, region=region, margin_m=3.0))
    overlays = []
    for k, res in enumerate(results):
        if not res.path:
            continue
        colour = _COLOURS[k % len(_COLOURS)]
        overlays.append(Overlay(np.asarray(res.path), colour, 2))
        if res.driver == "policy" and res.file:
            try:
                plans = recorded_plans(EpisodeReader(res.file), PLANS_EVERY_S)
            except RecordingError:
                plans = []                    # a picture only: a damaged recording draws its path alone
            dim = tuple(int(0.6 * c) for c in colour)
            overlays += [Overlay(p.points, dim, 2, dots=True) for p in plans]
        slot = next((s for s in scene.slots if f"{s.row}{s.index}" == res.target), None)
        if slot is not None:
            overlays.append(Overlay(slot.corners(), colour, 2, closed=True))
    save_png(png, r.render(None, overlays))
