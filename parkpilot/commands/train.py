"""`parkpilot train`: train the ParkingTransformer on recordings.

    parkpilot train --config configs/cpu.toml --data recordings/expert --out runs/cpu --max-minutes 90
    parkpilot train --out runs/cpu --resume                     # continue after a kill
    parkpilot train --init-from runs/cpu/best --data ... --out runs/cpu_ft   # fine-tune: a new run
    parkpilot train --config configs/cpu.toml --warm-start runs/blind/best --data ... --out runs/cpu_ws
    torchrun --nproc_per_node 2 -m parkpilot train ...          # DistributedDataParallel (gloo on CPU)

Writes into --out: config.toml (resolved), train_log.csv / val_log.csv, curves.png (tensorboard/ when
TensorBoard is installed), and the checkpoints last/ (every few minutes and at the end) and best/ (best
validation L2), each with model.safetensors, config.toml, tokenizer/ and provenance.json.
"""
from __future__ import annotations

import json

from parkpilot.errors import ConfigError


def register(sub) -> None:
    p = sub.add_parser("train", help="train the ParkingTransformer on recordings")
    p.add_argument("--config", default=None, help="run config TOML (default: configs/cpu.toml)")
    p.add_argument("--data", nargs="+", default=None, metavar="DIR",
                   help="recording folders or .mcap files (split by episode into train / validation)")
    p.add_argument("--out", required=True, help="run folder (checkpoints, logs, curves)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--init-from", default=None, metavar="CKPT",
                   help="start a new run from this checkpoint's weights (fine-tuning: its model and data "
                        "config, the train config of --config, a fresh optimizer and schedule)")
    p.add_argument("--warm-start", default=None, metavar="CKPT",
                   help="start a new run of --config's model from the tensors of CKPT that fit it by name and "
                        "shape, the rest fresh (a camera model from a no-cameras one), with CKPT's tokenizer")
    p.add_argument("--max-minutes", type=float, default=None, help="stop (and checkpoint) after M minutes")
    p.add_argument("--seed", type=int, default=None, help="override train.seed")
    p.add_argument("--llm", default=None, metavar="PATH",
                   help="local pretrained Qwen2 folder (weights + tokenizer), e.g. Qwen2.5-0.5B")
    p.add_argument("--max-steps", type=int, default=None, help="override train.max_steps")
    p.add_argument("--planned-minutes", type=float, default=None, metavar="M",
                   help="override train.planned_minutes: the cosine schedule anneals over M minutes of wall time")
    p.add_argument("--label-source", choices=("ekf_smoothed", "ground_truth", "expert_plan"), default=None,
                   help="override data.label_source (also over an --init-from checkpoint's): expert_plan for "
                        "perturbed demonstrations and DAgger rollouts")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the final figures as one JSON object (last line)")
    p.set_defaults(func=run)


def run(args) -> int:
    import dataclasses

    from parkpilot.learning.run_config import DEFAULT_CONFIG, load_run_config
    from parkpilot.learning.train import train

    if args.max_minutes is not None and not args.max_minutes > 0:
        raise ConfigError(f"expected a positive number of minutes, got {args.max_minutes}", field="--max-minutes")
    if args.resume:
        if args.config or args.llm or args.label_source or args.planned_minutes is not None:
            raise ConfigError("--resume continues with the run's own config; drop --config/--llm/--label-source/"
                              "--planned-minutes", field="--resume")
        cfg = None
    else:
        cfg = load_run_config(args.config or DEFAULT_CONFIG)
        tc = cfg.train
        if args.seed is not None:
            tc = dataclasses.replace(tc, seed=args.seed)
        if args.max_steps is not None:
            tc = dataclasses.replace(tc, max_steps=args.max_steps)
        if args.planned_minutes is not None:
            tc = dataclasses.replace(tc, planned_minutes=args.planned_minutes)
        cfg = dataclasses.replace(cfg, train=tc)
    if not args.data:
        raise ConfigError("give the recordings to train on", field="--data")
    result = train(cfg, args.data, args.out, resume=args.resume, max_minutes=args.max_minutes, llm=args.llm,
                   init_from=args.init_from, label_source=args.label_source, warm_start=args.warm_start,
                   progress=not args.quiet)
    if args.json:
        print(json.dumps(result, default=str))
    return 0
