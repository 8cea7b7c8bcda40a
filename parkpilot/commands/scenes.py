"""`parkpilot scenes validate FILE [--json]` and `parkpilot scenes show FILE --png OUT`."""
from __future__ import annotations

import json

from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.scene import load_scene
from parkpilot.viz.topdown import TopDownConfig, TopDownRenderer, save_png


def register(sub) -> None:
    p = sub.add_parser("scenes", help="validate and draw scene files")
    ssub = p.add_subparsers(dest="scenes_command", metavar="ACTION", required=True)
    v = ssub.add_parser("validate", help="check a scene file and print a summary")
    v.add_argument("file", help="scene file (.toml)")
    v.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    v.set_defaults(func=_validate)
    s = ssub.add_parser("show", help="draw a scene to a PNG")
    s.add_argument("file", help="scene file (.toml)")
    s.add_argument("--png", required=True, help="output PNG path")
    s.add_argument("--seed", type=int, default=None, help="also draw a sampled episode (parked cars, target)")
    s.add_argument("--px-per-m", type=_px_per_m, default=8.0,
                   help=f"resolution, pixels per metre ({PX_PER_M_MIN:g}..{PX_PER_M_MAX:g}, default 8); the "
                        f"image may hold at most {MAX_PIXELS // 10**6} Mpx")
    s.add_argument("--lot-only", action="store_true", help="crop to the lot instead of the whole road network")
    s.set_defaults(func=_show)


PX_PER_M_MIN, PX_PER_M_MAX = 0.5, 100.0
MAX_PIXELS = 64 * 10**6


def _px_per_m(text: str) -> float:
    """argparse type: a resolution in [PX_PER_M_MIN, PX_PER_M_MAX] (0, negatives, nan, inf refused)."""
    import argparse
    import math
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and PX_PER_M_MIN <= v <= PX_PER_M_MAX):
        raise argparse.ArgumentTypeError(f"expected {PX_PER_M_MIN:g}..{PX_PER_M_MAX:g} pixels per metre, "
                                         f"got {text}")
    return v


def _validate(args) -> int:
    scene = load_scene(args.file)
    summary = scene.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.file}: OK — {summary['slots']} slots in {summary['rows']} rows, "
              f"{summary['aisles']} aisles, {summary['entrances']} entrances, "
              f"{summary['road_length_m']:.0f} m of road, lot {summary['lot_area_m2']:.0f} m2")
    return 0


def _show(args) -> int:
    from parkpilot.errors import ConfigError
    from parkpilot.paths import output_file
    scene = load_scene(args.file)
    episode = sample_episode(scene, args.seed, EpisodeConfig()) if args.seed is not None else None
    region = None
    if args.lot_only:
        xs, ys = scene.boundary[:, 0], scene.boundary[:, 1]
        region = (xs.min(), ys.min(), xs.max(), ys.max())
    xmin, ymin, xmax, ymax = region or scene.bounds()
    margin = TopDownConfig().margin_m
    pixels = (xmax - xmin + 2 * margin) * (ymax - ymin + 2 * margin) * args.px_per_m ** 2
    if pixels > MAX_PIXELS:
        raise ConfigError(f"the image would have {pixels / 1e6:.0f} Mpx (at most {MAX_PIXELS // 10**6}); "
                          f"use a smaller --px-per-m or --lot-only", field="--px-per-m")
    png = output_file(args.png, field="--png", suffixes=(".png",))
    r = TopDownRenderer(scene, episode, config=TopDownConfig(px_per_m=args.px_per_m, region=region))
    img = r.render(episode.start if episode else None)
    save_png(png, img)
    print(f"wrote {args.png} ({img.shape[1]}x{img.shape[0]})")
    return 0
