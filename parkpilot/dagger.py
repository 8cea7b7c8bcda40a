"""DAgger rounds (issue 13): run the policy, let the expert label the states it reaches, aggregate, fine-tune.

    parkpilot dagger --model models/parkpilot-cpu --data runs/p1/data --rounds 3 --episodes 20 --out runs/dagger

Round 0 evaluates the starting policy (the baseline row). Round r = 1..R, each step resumable after a kill
(marked done in OUT/dagger.json only when it finished):

    rollout  OUT/round_r/rollouts: `episodes` closed-loop episodes of the policy of round r-1 through the
             same episode runner, loop and supervisor as `eval`, with the expert labelling every tick
             (drivers/dagger.py); the expert drives a segment with probability beta_r = beta x beta_decay^(r-1)
             (beta_1 = 1 would be the expert's own drive; the classic schedule starts high and decays);
             seeds from `seed`, a block per round, away from the training and evaluation seeds
    train    OUT/round_r/train: the policy of round r-1 fine-tuned (train --init-from, the train section of
             `train_config`) on the aggregate: `data` plus every round's rollouts so far, with the expert's
             plans as labels (label_source expert_plan; unlabelled frames get no loss)
    eval     OUT/round_r/eval_<range>: closed-loop TSR / CR of the new policy on the held-out seeds
             (`eval_seed`), the same seeds every round

then OUT/dagger.md (the per-round table) and OUT/dagger.png (TSR and CR per round). The rollouts keep every
episode (failures are what DAgger learns from) and report how many ticks the expert could not label.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from parkpilot.config import to_dict
from parkpilot.errors import ConfigError
from parkpilot.pipeline import FIGURES, evaluate, minutes_left, resolve, run_train, trained_checkpoint
from parkpilot.run_state import RunState

STATE_FILE = "dagger.json"
RANGES = ("short", "long", "mixed")


@dataclass(frozen=True)
class DaggerRunConfig:
    model: str                            # the policy of round 0 (a checkpoint or shipped folder)
    data: tuple[str, ...] = ()            # earlier demonstrations, aggregated with the rollouts
    rounds: int = 3
    episodes: int = 20                    # rollouts per round
    beta: float = 0.5                     # round 1's probability that the expert drives a segment
    beta_decay: float = 0.5               # beta_r = beta x beta_decay^(r-1)
    range: str = "mixed"                  # rollouts' start distance class
    seed: int = 2_000_000                 # rollout seeds: round r uses seed + (r-1) x episodes, ...
    scene: str = "scenes/default.toml"
    workers: int = 2
    train_config: str = "configs/cpu_finetune.toml"
    train_minutes: float = 30.0           # per round, over all its attempts
    train_processes: int = 1
    max_steps: int = 0                    # >0: cap each round's training steps (tests)
    eval_episodes: int = 10               # per evaluation range and round
    eval_ranges: tuple[str, ...] = ("short", "long")
    eval_seed: int = 1_000_000
    planner_latency_s: float = 0.05
    timeout_s: float = 0.0                # >0: judge time-out of short episodes (long: x2.5), rollouts and evals
    hide_past: bool = False               # the policy plans without its past track (eval --hide-past)

    def __post_init__(self):
        if not self.model:
            raise ConfigError("give the policy to start from", field="--model")
        for name in ("rounds", "episodes", "workers", "train_processes", "eval_episodes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"must be an integer >= 1, got {v!r}", field=f"--{name.replace('_', '-')}")
        for name in ("beta", "beta_decay"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"must be in [0, 1], got {v!r}", field=f"--{name.replace('_', '-')}")
        if self.range not in RANGES:
            raise ConfigError(f"expected one of {', '.join(RANGES)}, got {self.range!r}", field="--range")
        bad = [r for r in self.eval_ranges if r not in ("short", "long")]
        if bad or not self.eval_ranges:
            raise ConfigError(f"expected short and/or long, got {', '.join(self.eval_ranges) or 'none'}",
                              field="--eval-ranges")
        if not 0.0 < self.train_minutes < 10_000.0:
            raise ConfigError(f"expected 0 < minutes < 10000, got {self.train_minutes}", field="--train-minutes")

    def beta_of(self, r: int) -> float:
        return self.beta * self.beta_decay ** (r - 1)


class Dagger:
    def __init__(self, config: DaggerRunConfig, out: str | Path, *, progress: bool = True, log=print):
        self.config, self.out, self.progress, self.log = config, Path(out), progress, log
        self.state_path = self.out / STATE_FILE
        self.state = self._load_state()

    # --- bookkeeping ----------------------------------------------------------------------------------
    def _load_state(self) -> dict:
        # --rounds may grow (a finished run given more goes on with the next round) and --train-minutes
        # change (the budget of the rounds still to train; each round records what it spent)
        options = {k: v for k, v in to_dict(self.config).items() if k not in ("rounds", "train_minutes")}
        self._file = RunState(self.state_path, options, empty={"rounds": {}},
                              owns=lambda name: name.startswith("round_") or name in (
                                  STATE_FILE, STATE_FILE + ".tmp", "dagger.md", "dagger.png"),
                              hint="give the same options or another --out")
        return self._file.load()

    def _save(self) -> None:
        self._file.save(self.state)

    def _step(self, r: int, name: str, fn) -> dict:
        entry = self.state["rounds"].setdefault(str(r), {})
        if entry.get(name, {}).get("done"):
            self.log(f"round {r}: {name} done earlier")
            return entry[name]
        self.log(f"round {r}: {name} ...")
        t0 = time.monotonic()
        info = dict(fn() or {}, done=True, wall_s=round(time.monotonic() - t0, 1))
        entry[name] = info
        self._save()
        self.log(f"round {r}: {name} done in {info['wall_s']:.0f} s")
        return info

    def policy(self, r: int) -> Path:
        """The policy after round r (round 0: the one given)."""
        return Path(self.config.model) if r == 0 else trained_checkpoint(self.out / f"round_{r}" / "train")

    # --- the rounds ---------------------------------------------------------------------------------
    def run(self) -> dict:
        self._save()
        self._step(0, "eval", lambda: self._eval(0))
        for r in range(1, self.config.rounds + 1):
            self._step(r, "rollout", lambda: self._rollout(r))
            self._step(r, "train", lambda: self._train(r))
            self._step(r, "eval", lambda: self._eval(r))
        self.write_report()
        return self.state

    def _rollout(self, r: int) -> dict:
        from parkpilot.collection import CollectConfig, collect
        from parkpilot.drivers.dagger import DaggerConfig
        from parkpilot.drivers.policy import PolicyConfig
        from parkpilot.evaluation.outcome import JudgeConfig
        from parkpilot.recording import EpisodeReader
        c = self.config
        out = self.out / f"round_{r}" / "rollouts"
        config = CollectConfig(
            scene=str(resolve(c.scene)), episodes=c.episodes, range=c.range, seed=c.seed + (r - 1) * c.episodes,
            workers=c.workers, out=str(out), keep_all=True, driver="dagger",
            judge=JudgeConfig(timeout_s=c.timeout_s) if c.timeout_s > 0 else JudgeConfig(),
            policy=PolicyConfig(checkpoint=str(self.policy(r - 1)), planner_latency_s=c.planner_latency_s,
                                hide_past=c.hide_past),
            dagger=DaggerConfig(beta=c.beta_of(r)))
        results, _ = collect(config, progress=self.progress, log=True, resume=(out / "collect_config.toml").exists())
        labelled = unlabelled = 0
        for res in results:
            if res.file:
                d = (EpisodeReader(res.file).outcome or {}).get("dagger") or {}
                labelled += int(d.get("labelled_ticks", 0))
                unlabelled += int(d.get("unlabelled_ticks", 0))
        return {"beta": c.beta_of(r), "episodes": len(results), "parked": sum(x.success for x in results),
                "collisions": sum(x.outcome == "collision" for x in results), "labelled_ticks": labelled,
                "unlabelled_ticks": unlabelled, "folder": str(out)}

    def _train(self, r: int) -> dict:
        c = self.config
        train_dir = self.out / f"round_{r}" / "train"
        data = [str(resolve(d)) for d in c.data] + [str(self.out / f"round_{k}" / "rollouts") for k in range(1, r + 1)]
        remaining = minutes_left(train_dir, c.train_minutes)
        if remaining > 0.05:
            args = ["train", "--data", *data, "--out", str(train_dir), "--max-minutes", f"{remaining:.2f}"]
            if (train_dir / "last").exists():
                args += ["--resume"]
            else:
                # the schedule anneals over the round's budget, whatever the config planned
                args += ["--config", str(resolve(c.train_config)), "--init-from", str(self.policy(r - 1)),
                         "--label-source", "expert_plan", "--planned-minutes", f"{c.train_minutes:g}"]
                args += ["--max-steps", str(c.max_steps)] if c.max_steps else []
            if not self.progress:
                args.append("--quiet")
            run_train(args, c.train_processes)
        prov = json.loads((self.policy(r) / "provenance.json").read_text())
        return {"data": data, "steps": prov.get("steps"), "train_minutes": prov.get("train_minutes"),
                "figures": prov.get("figures"), "checkpoint": str(self.policy(r))}

    def _eval(self, r: int) -> dict:
        c = self.config
        return {rng: evaluate(self.out / f"round_{r}" / f"eval_{rng}", rng, c.eval_episodes, seed=c.eval_seed,
                              workers=c.workers, scene=c.scene, model=self.policy(r),
                              planner_latency_s=c.planner_latency_s, timeout_s=c.timeout_s, hide_past=c.hide_past,
                              progress=self.progress)
                for rng in c.eval_ranges}

    # --- the report -----------------------------------------------------------------------------------
    def rows(self) -> list[dict]:
        rows = []
        for r in range(0, self.config.rounds + 1):
            entry = self.state["rounds"].get(str(r), {})
            if not entry.get("eval", {}).get("done"):
                break
            roll = entry.get("rollout", {})
            row = {"round": r, "beta": roll.get("beta"), "rollouts": roll.get("episodes", 0),
                   "labelled_ticks": roll.get("labelled_ticks", 0), "unlabelled_ticks": roll.get("unlabelled_ticks", 0)}
            for rng in self.config.eval_ranges:
                figs = entry["eval"].get(rng, {})
                row.update({f"{rng}_{k}": figs.get(k) for k in FIGURES})
            rows.append(row)
        return rows

    def write_report(self) -> Path:
        rows = self.rows()
        c = self.config
        head = ["round", "beta", "rollouts", "unlabelled ticks"] + [f"{rng} {k}" for rng in c.eval_ranges
                                                                   for k in ("TSR", "NTR", "CR", "other", "APE")]
        lines = [f"# DAgger: {c.rounds} round(s) from {c.model}", "",
                 f"Rollouts: {c.episodes} per round ({c.range} range, seeds from {c.seed}); evaluation: "
                 f"{c.eval_episodes} episodes per range on seeds from {c.eval_seed}, the same every round "
                 f"(NTR: parked in another slot; other: stopped outside any slot, or a time-out).", "",
                 "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for row in rows:
            cells = [str(row["round"]), "–" if row["beta"] is None else f"{row['beta']:.3g}", str(row["rollouts"]),
                     f"{row['unlabelled_ticks']} of {row['labelled_ticks'] + row['unlabelled_ticks']}"]
            for rng in c.eval_ranges:
                cells += [_pct(row.get(f"{rng}_{k}")) for k in ("tsr", "ntr", "cr", "other_rate")]
                cells.append("–" if row.get(f"{rng}_ape_m") is None else f"{row[f'{rng}_ape_m']:.3f} m")
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", "![TSR and CR per round](dagger.png)", ""]
        path = self.out / "dagger.md"
        path.write_text("\n".join(lines))
        self._plot(rows)
        return path

    def _plot(self, rows: list[dict]) -> None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 3.5))
        x = [row["round"] for row in rows]
        for rng in self.config.eval_ranges:
            ax.plot(x, [100 * (row.get(f"{rng}_tsr") or 0) for row in rows], marker="o", label=f"TSR {rng}")
            ax.plot(x, [100 * (row.get(f"{rng}_cr") or 0) for row in rows], marker="x", ls="--", label=f"CR {rng}")
        ax.set_xlabel("DAgger round (0: the starting policy)")
        ax.set_ylabel("%")
        ax.set_xticks(x)
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(self.out / "dagger.png", dpi=100)
        plt.close(fig)


def _pct(v) -> str:
    return "–" if v is None else f"{100 * v:.0f} %"
