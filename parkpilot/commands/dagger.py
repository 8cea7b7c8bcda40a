"""`parkpilot dagger`: DAgger rounds from a trained policy (parkpilot/dagger.py).

    parkpilot dagger --model models/parkpilot-cpu --data runs/p1/data --rounds 3 --episodes 20 --out runs/dagger
    parkpilot dagger ... (the same options again after a kill: finished steps are kept)
"""
from __future__ import annotations

from parkpilot.commands.drive import _int_in


def register(sub) -> None:
    p = sub.add_parser("dagger", help="DAgger: roll out the policy, let the expert label, aggregate, fine-tune",
                       description="Each round runs the current policy in closed loop with the expert labelling "
                                   "every state it reaches (mixed by beta), fine-tunes the policy on the earlier "
                                   "data plus all rollouts so far, and evaluates it on held-out seeds; writes "
                                   "OUT/dagger.md (a table per round) and OUT/dagger.png. Run it again with the "
                                   "same options to resume.")
    p.add_argument("--model", required=True, metavar="CKPT", help="the policy to start from")
    p.add_argument("--data", nargs="*", default=[], metavar="DIR",
                   help="earlier demonstrations to aggregate with (recordings with /planning/expert_plan)")
    p.add_argument("--out", required=True, help="run folder (round_R/{rollouts,train,eval_*}, dagger.md)")
    p.add_argument("--rounds", type=_int_in(1, 100), default=3,
                   help="DAgger rounds (default 3); a finished run given more goes on with the next round")
    p.add_argument("--episodes", type=_int_in(1, 100_000), default=20, help="rollouts per round (default 20)")
    p.add_argument("--beta", type=float, default=0.5,
                   help="round 1's probability that the expert drives a 2 s segment (default 0.5)")
    p.add_argument("--beta-decay", type=float, default=0.5, help="beta_r = beta x decay^(r-1) (default 0.5)")
    p.add_argument("--range", choices=("short", "long", "mixed"), default="mixed", help="rollout start distance")
    p.add_argument("--seed", type=_int_in(0, 2**63 - 1), default=2_000_000, help="first rollout seed")
    p.add_argument("--scene", default="scenes/default.toml", help="scene file")
    p.add_argument("--workers", type=_int_in(1, 256), default=2, help="rollout / evaluation worker processes")
    p.add_argument("--train-config", default="configs/cpu_finetune.toml",
                   help="its [train] section fine-tunes each round (default configs/cpu_finetune.toml)")
    p.add_argument("--train-minutes", type=float, default=30.0,
                   help="training wall time per round (default 30; may change when a run resumes)")
    p.add_argument("--train-processes", type=_int_in(1, 64), default=1, help="DDP processes (torchrun; default 1)")
    p.add_argument("--max-steps", type=_int_in(0, 10**9), default=0, help="cap each round's training steps")
    p.add_argument("--eval-episodes", type=_int_in(1, 100_000), default=10, help="per range and round (default 10)")
    p.add_argument("--eval-ranges", default="short,long", help="comma-separated: short, long (default both)")
    p.add_argument("--eval-seed", type=_int_in(0, 2**63 - 1), default=1_000_000, help="held-out evaluation seeds")
    p.add_argument("--planner-latency", type=float, default=0.05, metavar="S", help="plans applied S s late")
    p.add_argument("--timeout", type=float, default=0.0, metavar="S",
                   help="judge time-out of short episodes, s (long: x2.5; default: eval's)")
    p.add_argument("--hide-past", action="store_true", help="the policy plans without its past track")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    from parkpilot.dagger import Dagger, DaggerRunConfig
    config = DaggerRunConfig(
        model=args.model, data=tuple(args.data), rounds=args.rounds, episodes=args.episodes, beta=args.beta,
        beta_decay=args.beta_decay, range=args.range, seed=args.seed, scene=args.scene, workers=args.workers,
        train_config=args.train_config, train_minutes=args.train_minutes, train_processes=args.train_processes,
        max_steps=args.max_steps, eval_episodes=args.eval_episodes,
        eval_ranges=tuple(r.strip() for r in args.eval_ranges.split(",") if r.strip()), eval_seed=args.eval_seed,
        planner_latency_s=args.planner_latency, timeout_s=args.timeout, hide_past=args.hide_past)
    run = Dagger(config, args.out, progress=not args.quiet)
    run.run()
    print(f"report: {run.out / 'dagger.md'}")
    return 0
