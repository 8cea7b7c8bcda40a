"""`parkpilot evaluate-open-loop`: the paper's open-loop metrics of a checkpoint on recordings.

    parkpilot evaluate-open-loop --model runs/cpu/best --data recordings/expert --split val --json

Streams every episode through the model as the planner does (memory carried, reset per episode) and
reports L2, Hausdorff and Fourier-descriptor difference (paper eq. 7-9) over all frames, short- and
long-range episodes and frames near parked cars, the scene-description accuracy per field, and writes a
PNG of predicted against true trajectories for a few frames (--png).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("evaluate-open-loop", help="open-loop trajectory metrics of a checkpoint on recordings")
    p.add_argument("--model", required=True, metavar="CKPT", help="checkpoint folder (e.g. runs/NAME/best)")
    p.add_argument("--data", nargs="+", required=True, metavar="DIR", help="recording folders or .mcap files")
    p.add_argument("--split", choices=("val", "train", "all"), default="val",
                   help="which episodes: the checkpoint's validation split (default), its training split, or all")
    p.add_argument("--describe-every", type=int, default=10,
                   help="generate and score the scene description for every n-th frame")
    p.add_argument("--png", default=None, help="predicted vs true trajectories (default: next to --model)")
    p.add_argument("--label-source", choices=("ekf_smoothed", "ground_truth"), default=None,
                   help="score against this label source instead of the checkpoint's")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object (last line)")
    p.set_defaults(func=run)


def run(args) -> int:
    import dataclasses

    import torch

    from parkpilot.errors import ConfigError
    from parkpilot.learning.data.dataset import ParkingDataset
    from parkpilot.learning.evaluate import evaluate_open_loop
    from parkpilot.learning.planner import Planner
    from parkpilot.learning.plots import plot_trajectories

    if args.describe_every < 1:
        raise ConfigError(f"expected >= 1, got {args.describe_every}", field="--describe-every")
    planner = Planner.load(args.model)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    data_cfg = planner.run.data
    if args.label_source:
        data_cfg = dataclasses.replace(data_cfg, label_source=args.label_source)
    dataset = ParkingDataset(args.data, data_cfg, split=args.split, images=planner.run.model.use_cameras)
    if len(dataset) == 0:
        raise ConfigError(f"no {args.split} frames in the given recordings", field="--data")
    res = evaluate_open_loop(planner.model, dataset, frame_stride=planner.run.train.frame_stride,
                             describe_every=args.describe_every, device=planner.device)
    png = Path(args.png) if args.png else Path(args.model).parent / f"open_loop_{Path(args.model).name}.png"
    png.parent.mkdir(parents=True, exist_ok=True)
    plot_trajectories(res.examples, png, title=f"{args.model}: predicted (red) vs true (green)")
    m, d = res.metrics, res.description
    for split in ("all", "short", "long", "near_parked"):
        s = m[split]
        if s.get("samples"):
            print(f"{split:12s} {s['samples']:6d} frames  L2 {s['l2']:.3f} m  Hausdorff {s['hausdorff']:.3f} m  "
                  f"Fourier {s['fourier']:.3f}")
    if d.get("samples"):
        print("description accuracy: " + ", ".join(f"{k} {100 * v:.1f}%" for k, v in d.items() if k != "samples")
              + f" ({d['samples']} frames)")
    print(f"trajectories: {png}")
    if args.json:
        print(json.dumps({**res.to_dict(), "model": args.model, "split": args.split, "png": str(png)}))
    sys.stdout.flush()
    return 0
