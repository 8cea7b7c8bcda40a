"""`parkpilot pipeline`: from nothing to a shipped checkpoint and its report (= `make policy`).

    parkpilot pipeline --config configs/pipeline.toml --out runs/policy
    parkpilot pipeline --config configs/pipeline.toml --out runs/policy       # again after a kill: resumes

See parkpilot/pipeline.py for the stages.
"""
from __future__ import annotations

from parkpilot.pipeline import STAGES


def register(sub) -> None:
    p = sub.add_parser("pipeline", help="collect, train, ship, evaluate and report: the whole way to a checkpoint",
                       description="Runs the stages collect -> pretrain -> train -> ship -> eval -> report "
                                   "into --out; run it again with the same options to resume after a kill "
                                   "(finished stages are kept).")
    p.add_argument("--config", default="configs/pipeline.toml",
                   help="pipeline TOML with a [pipeline] table (default: configs/pipeline.toml)")
    p.add_argument("--out", required=True, help="run folder (data/, pretrain/, train/, model/, eval_*/, report.md)")
    p.add_argument("--until", choices=STAGES, default=None, help="stop after this stage")
    p.add_argument("--quiet", action="store_true", help="no progress bars (stage lines still print)")
    p.set_defaults(func=run)


def run(args) -> int:
    from parkpilot.pipeline import Pipeline, load_pipeline_config, resolve
    config = load_pipeline_config(resolve(args.config))
    state = Pipeline(config, args.out, progress=not args.quiet).run(until=args.until)
    if state["stages"].get("report", {}).get("done"):
        print(f"report: {state['stages']['report']['report']}")
    return 0
