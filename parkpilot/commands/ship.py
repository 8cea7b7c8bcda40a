"""`parkpilot ship CKPT --out DIR`: a checkpoint in the shipped format (int8 / fp16 weights, no optimiser
state), small enough to commit; see parkpilot/learning/ship.py."""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("ship", help="write a checkpoint in the shipped format (int8 or fp16 weights)",
                       description="Copies a training checkpoint's config, tokenizer and provenance and writes "
                                   "its weights as int8 (per-row scales) or fp16; every command that takes a "
                                   "checkpoint loads the result.")
    p.add_argument("checkpoint", help="a checkpoint folder (e.g. runs/cpu/best)")
    p.add_argument("--out", required=True, help="the folder to write (replaced if it is a checkpoint)")
    p.add_argument("--weights", choices=("int8", "fp16", "fp32"), default="int8", help="weight format (default int8)")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from parkpilot.errors import ConfigError
    from parkpilot.learning import checkpoint as ckpt
    from parkpilot.learning.ship import ship
    out = Path(args.out)
    if out.exists() and not (out / ckpt.PROVENANCE_FILE).is_file():
        raise ConfigError("exists and is not a checkpoint folder; nothing is overwritten", source=str(out),
                          field="--out")
    if out.resolve() == Path(args.checkpoint).resolve():
        raise ConfigError("is the source checkpoint itself", source=str(out), field="--out")
    folder = ship(args.checkpoint, out, weights=args.weights)
    size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    print(f"wrote {folder} ({args.weights} weights, {size / 1e6:.1f} MB)")
    return 0
