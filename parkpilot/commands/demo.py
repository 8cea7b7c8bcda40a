"""`parkpilot demo --out DIR` (what `make demo` runs): a few expert episodes on the default scene,
headless, short and long range, in two worker processes; prints the collection summary and draws the
driven paths (ground truth) over the lot into DIR/demo_paths.png.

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


def register(sub) -> None:
    p = sub.add_parser("demo", help="collect a few expert episodes and plot their paths")
    p.add_argument("--out", default="demo_out", help="output folder (recordings, summary, demo_paths.png)")
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene file (default: the default lot)")
    p.add_argument("--short", type=_int_in(0, 1000), default=3, help="short-range episodes")
    p.add_argument("--long", type=_int_in(0, 1000), default=1, help="long-range episodes")
    p.add_argument("--seed", type=_int_in(0, 2**63 - 1), default=0,
                   help="first seed (default 0): short episodes use seed, seed+1, ..., long ones seed+1000, ...")
    p.add_argument("--workers", type=_int_in(1, 256), default=2, help="parallel episode workers (default 2)")
    p.add_argument("--no-cameras", action="store_true", help="record no camera images (smaller, faster)")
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


def run(args) -> int:
    missing = missing_parts()
    if missing:
        print("parkpilot demo: cannot run the expert yet, missing: " + "; ".join(missing), file=sys.stderr)
        return 1
    from parkpilot.commands.collect import plural, print_summary
    from parkpilot.collection import CollectConfig, collect, summarize, write_resolved_config
    from parkpilot.scene import load_scene

    from parkpilot.paths import output_dir
    scene = load_scene(args.scene)
    out = Path(args.out)
    output_dir(out, field="--out")
    if args.short <= 0 and args.long <= 0:
        raise ConfigError("nothing to run: --short and --long are both 0", field="short")
    run_dir = _fresh_dir(out / "recordings")
    output_dir(run_dir, field="--out")
    results = []
    wall = 0.0
    configs = []
    # Short episodes use seeds seed.., long ones seed+1000.. (so the two sets never collide).
    if args.short:
        configs.append(CollectConfig(scene=args.scene, episodes=args.short, range="short", seed=args.seed,
                                     workers=args.workers, out=str(run_dir), keep_all=True,
                                     cameras=not args.no_cameras, keep_paths=True))
    if args.long:
        configs.append(CollectConfig(scene=args.scene, episodes=args.long, range="long", seed=args.seed + 1000,
                                     workers=args.workers, out=str(run_dir), keep_all=True,
                                     cameras=not args.no_cameras, keep_paths=True))
    if len(configs) == 2 and args.workers > 1:
        # One pool for both sets: run them together so the long one overlaps the short ones.
        results, wall = _collect_both(configs)
    else:
        for c in configs:
            r, w = collect(c)
            results += r
            wall += w
    summary = summarize(results, wall, args.workers)
    summary["out"] = str(run_dir)
    # Everything of this run stays together in run_dir; DIR/demo_paths.png is a copy of the latest plot.
    for c in configs:
        write_resolved_config(c, run_dir / f"collect_config_{c.range}.toml")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print_summary(summary)
    png = run_dir / "demo_paths.png"
    draw_paths(scene, results, png)
    shutil.copyfile(png, out / "demo_paths.png")
    print(f"wrote {out / 'demo_paths.png'} and {plural(sum(r.kept for r in results), 'recording')}, summary and "
          f"configs in {run_dir}")
    if args.json:
        print(json.dumps(summary))
    return 0


def _fresh_dir(base: Path) -> Path:
    """base, or base-2, base-3, ... : never write into a folder that already holds recordings."""
    p, k = base, 1
    while p.exists() and (not p.is_dir() or any(p.iterdir())):
        k += 1
        p = base.with_name(f"{base.name}-{k}")
    p.mkdir(parents=True, exist_ok=True)
    return p


def _collect_both(configs):
    """One pool for both sets, so the long episode overlaps the short ones (submitted first)."""
    from parkpilot.collection import run_jobs
    jobs = [(c, i) for c in sorted(configs, key=lambda c: c.range != "long") for i in range(c.episodes)]
    results, wall = run_jobs(jobs, configs[0].workers)
    return sorted(results, key=lambda r: (r.range, r.index)), wall


def draw_paths(scene, results, png: Path) -> None:
    """The lot with each episode's driven rear-axle path (ground truth) and its target slot."""
    import numpy as np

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
        slot = next((s for s in scene.slots if f"{s.row}{s.index}" == res.target), None)
        if slot is not None:
            overlays.append(Overlay(slot.corners(), colour, 2, closed=True))
    save_png(png, r.render(None, overlays))
