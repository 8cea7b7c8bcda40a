"""From nothing to a shipped checkpoint and its report, in stages that each resume after a kill.

    parkpilot pipeline --config configs/pipeline.toml --out runs/policy       (= `make policy`)

Stages, in order, each writing into its own part of OUT and marked done in OUT/pipeline.json only when it
finished (so a kill at any point re-enters the unfinished stage, never a finished one):

    collect  expert demonstrations into OUT/data (collect's own --resume continues a killed collection)
    train    OUT/train (train --resume continues from OUT/train/last; the wall-time budget is the total
             over all attempts); torchrun with `train_processes` processes (DistributedDataParallel)
    ship     OUT/model: OUT/train/best in the shipped format (learning/ship.py)
    eval     closed loop, OUT/eval_{short,long} with the shipped model and OUT/expert_{short,long} for the
             reference row (an interrupted evaluation is run again from scratch: each is minutes)
    report   OUT/report.md: the commands, data, training curves, the per-range metric table, driven paths

Every stage calls the same code as its sub-command (collect, train, ship, eval); nothing is a copy. The
figures in the report are those of the shipped folder, which is the file that would be committed.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from parkpilot.config import load_toml, to_dict
from parkpilot.errors import ConfigError

STAGES = ("collect", "train", "ship", "eval", "report")
STATE_FILE = "pipeline.json"
REPO = Path(__file__).resolve().parents[1]
RANGES = ("short", "long")


@dataclass(frozen=True)
class PipelineConfig:
    scene: str = "scenes/default.toml"
    episodes: int = 200                 # expert demonstrations (mixed range: short and long alternate)
    seed: int = 0
    workers: int = 2                    # collect / eval worker processes
    train_config: str = "configs/cpu.toml"
    train_minutes: float = 85.0         # wall-time budget of the train stage, over all its attempts
    train_processes: int = 2            # DDP processes (torchrun); 1: in this process
    weights: str = "int8"               # the shipped format (learning/ship.py)
    eval_episodes: int = 20             # per range, for the shipped model
    expert_eval_episodes: int = 20      # per range, the reference row (no cameras: fast)
    eval_seed: int = 1_000_000          # away from the training seeds
    planner_latency_s: float = 0.05     # plans applied this long after their observation (reproducible)
    max_steps: int = 0                  # >0: cap the training steps (tests)
    eval_timeout_s: float = 0.0         # >0: judge time-out of short episodes (long: x2.5); 0: eval's default

    def __post_init__(self):
        for name in ("episodes", "workers", "train_processes", "eval_episodes"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ConfigError(f"must be an integer >= 1, got {getattr(self, name)!r}", field=f"pipeline.{name}")
        for name in ("expert_eval_episodes", "seed", "eval_seed", "max_steps"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise ConfigError(f"must be an integer >= 0, got {getattr(self, name)!r}", field=f"pipeline.{name}")
        if not 0.0 < self.train_minutes < 10_000.0:
            raise ConfigError(f"expected 0 < train_minutes < 10000, got {self.train_minutes}",
                              field="pipeline.train_minutes")
        if not 0.0 <= self.eval_timeout_s < 1e6:
            raise ConfigError(f"expected 0 <= eval_timeout_s < 1e6, got {self.eval_timeout_s}",
                              field="pipeline.eval_timeout_s")
        if not 0.0 <= self.planner_latency_s < 10.0:
            raise ConfigError(f"expected 0 <= planner_latency_s < 10, got {self.planner_latency_s}",
                              field="pipeline.planner_latency_s")
        from parkpilot.learning.ship import SCHEMES
        if self.weights not in SCHEMES:
            raise ConfigError(f"expected one of {', '.join(SCHEMES)}, got {self.weights!r}", field="pipeline.weights")


@dataclass(frozen=True)
class PipelineFile:
    pipeline: PipelineConfig = PipelineConfig()


def load_pipeline_config(path: str | Path) -> PipelineConfig:
    return load_toml(PipelineFile, path).pipeline


def resolve(path: str) -> Path:
    """A config's file reference: as given when it exists from here, else relative to the repository
    (so `make policy` works from any folder)."""
    p = Path(path)
    return (p if p.is_absolute() or p.exists() else REPO / p).resolve()


def _ours(name: str) -> bool:
    """What the stages write (a folder may hold them before pipeline.json, e.g. a collection started by
    hand with the same settings: the collect stage resumes it)."""
    return name in ("data", "train", "model", "model.tmp", "report.md", STATE_FILE, STATE_FILE + ".tmp") or \
        name.startswith(("eval_", "expert_"))


class Pipeline:
    def __init__(self, config: PipelineConfig, out: str | Path, *, progress: bool = True, log=print):
        self.config, self.out, self.progress, self.log = config, Path(out), progress, log
        self.state_path = self.out / STATE_FILE
        self.state = self._load_state()

    # --- bookkeeping ----------------------------------------------------------------------------------

    def _load_state(self) -> dict:
        wanted = to_dict(self.config)
        if not self.state_path.exists():
            foreign = sorted(p.name for p in self.out.iterdir() if not _ours(p.name)) if self.out.is_dir() else []
            if foreign:
                raise ConfigError(f"the folder holds {foreign[0]!r}, which is not a pipeline stage's; choose "
                                  f"another --out", source=str(self.out), field="--out")
            return {"config": wanted, "stages": {}}
        try:
            state = json.loads(self.state_path.read_text())
            if not isinstance(state.get("stages"), dict):
                raise ValueError("no stages")
        except (OSError, ValueError, AttributeError) as exc:
            raise ConfigError(f"cannot read it ({exc})", source=str(self.state_path)) from None
        if state.get("config") != wanted:
            diff = sorted(k for k in set(wanted) | set(state.get("config") or {})
                          if wanted.get(k) != (state.get("config") or {}).get(k))
            raise ConfigError(f"this run was started with another configuration (differs in {', '.join(diff)}); "
                              f"give the same --config or another --out", source=str(self.state_path))
        return state

    def _save(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        tmp = self.state_path.with_name(STATE_FILE + ".tmp")
        tmp.write_text(json.dumps(self.state, indent=2, sort_keys=True) + "\n")
        tmp.replace(self.state_path)

    def done(self, stage: str) -> bool:
        return bool(self.state["stages"].get(stage, {}).get("done"))

    def run(self, until: str | None = None) -> dict:
        if until is not None and until not in STAGES:
            raise ConfigError(f"expected one of {', '.join(STAGES)}, got {until!r}", field="--until")
        self._save()
        for n, stage in enumerate(STAGES, 1):
            if self.done(stage):
                self.log(f"[{n}/{len(STAGES)}] {stage}: done earlier")
            else:
                self.log(f"[{n}/{len(STAGES)}] {stage} ...")
                t0 = time.monotonic()
                info = getattr(self, f"_{stage}")() or {}
                entry = self.state["stages"].setdefault(stage, {})
                entry.update(info)
                entry["wall_s"] = round(entry.get("wall_s", 0.0) + time.monotonic() - t0, 1)
                entry["done"] = True
                self._save()
                self.log(f"[{n}/{len(STAGES)}] {stage}: done in {time.monotonic() - t0:.0f} s")
            if stage == until:
                break
        return self.state

    # --- stages ---------------------------------------------------------------------------------------

    def _collect(self) -> dict:
        from parkpilot.collection import CollectConfig, collect
        c = self.config
        data = self.out / "data"
        config = CollectConfig(scene=str(resolve(c.scene)), episodes=c.episodes, range="mixed", seed=c.seed,
                               workers=c.workers, out=str(data))
        resume = (data / "collect_config.toml").exists()
        results, _ = collect(config, progress=self.progress, log=True, resume=resume)
        summary = json.loads((data / "summary.json").read_text())
        return {"episodes": summary["episodes"], "kept": summary["kept"], "tsr": summary["tsr"]}

    def _train(self) -> dict:
        c = self.config
        train_dir, last = self.out / "train", self.out / "train" / "last"
        spent = 0.0
        if (last / "train_state.json").exists():
            spent = json.loads((last / "train_state.json").read_text()).get("progress", {}).get("elapsed_s", 0.0) / 60
        remaining = c.train_minutes - spent
        if remaining > 0.05:
            args = ["train", "--data", str(self.out / "data"), "--out", str(train_dir),
                    "--max-minutes", f"{remaining:.2f}"]
            args += ["--resume"] if last.exists() else ["--config", str(resolve(c.train_config))]
            if c.max_steps and not last.exists():
                args += ["--max-steps", str(c.max_steps)]
            if not self.progress:
                args.append("--quiet")
            if c.train_processes > 1:
                cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
                       "--nproc_per_node", str(c.train_processes), "-m", "parkpilot", *args]
                code = subprocess.run(cmd).returncode
                if code != 0:
                    raise ConfigError(f"training exited with code {code} (its output is above); run "
                                      f"the pipeline again to resume it", field="train")
            else:
                from parkpilot.cli import main
                code = main(args)
                if code != 0:
                    raise ConfigError(f"training exited with code {code}", field="train")
        prov = json.loads((self._trained() / "provenance.json").read_text())
        return {"steps": prov.get("steps"), "train_minutes": prov.get("train_minutes"),
                "figures": prov.get("figures")}

    def _trained(self) -> Path:
        """The checkpoint to ship: best validation L2, or the last one when the run had no validation split."""
        best = self.out / "train" / "best"
        return best if (best / "provenance.json").exists() else self.out / "train" / "last"

    def _ship(self) -> dict:
        from parkpilot.learning.ship import ship
        model = ship(self._trained(), self.out / "model", weights=self.config.weights)
        size = sum(f.stat().st_size for f in model.rglob("*") if f.is_file())
        return {"bytes": size}

    def _eval(self) -> dict:
        from parkpilot.cli import main
        c = self.config
        figures = {}
        for who in ("model", "expert"):
            episodes = c.eval_episodes if who == "model" else c.expert_eval_episodes
            if episodes == 0:
                continue
            for rng in RANGES:
                name = f"{'eval' if who == 'model' else 'expert'}_{rng}"
                folder = self.out / name
                summary_file = folder / "summary.json"
                if not summary_file.exists():
                    if folder.exists():
                        shutil.rmtree(folder)          # cut short: evaluations are rerun, not resumed
                    args = ["eval", "--range", rng, "--episodes", str(episodes), "--seed", str(c.eval_seed),
                            "--workers", str(c.workers), "--scene", str(resolve(c.scene)), "--out", str(folder)]
                    if who == "model":
                        args += ["--model", str(self.out / "model"), "--planner-latency", str(c.planner_latency_s)]
                    else:
                        args += ["--expert", "--no-cameras", "--no-record"]
                    if c.eval_timeout_s > 0:
                        args += ["--timeout", str(c.eval_timeout_s)]
                    if not self.progress:
                        args.append("--quiet")
                    code = main(args)
                    if code != 0:
                        raise ConfigError(f"evaluation {name} exited with code {code}", field="eval")
                s = json.loads(summary_file.read_text())
                figures[name] = {k: s.get(k) for k in ("episodes", "tsr", "tfr", "ntr", "cr", "other_rate",
                                                        "ape_m", "aoe_deg", "aot_s")}
        from parkpilot.learning.ship import add_figures
        add_figures(self.out / "model", {k: v for k, v in figures.items() if k.startswith("eval_")})
        return {"figures": figures}

    def _report(self) -> dict:
        from parkpilot.pipeline_report import write_report
        path = write_report(self.out, self.config, self.state)
        return {"report": str(path)}

