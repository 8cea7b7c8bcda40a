"""From nothing to a shipped checkpoint and its report, in stages that each resume after a kill.

    parkpilot pipeline --config configs/pipeline.toml --out runs/policy       (= `make policy`)

Stages, in order, each writing into its own part of OUT and marked done in OUT/pipeline.json only when it
finished (so a kill at any point re-enters the unfinished stage, never a finished one):

    collect  expert demonstrations into OUT/data (collect's own --resume continues a killed collection)
    pretrain OUT/pretrain, when `pretrain_config` is given: a first model (the no-cameras one, about ten
             times the samples per second of the camera model) whose best checkpoint is the warm start
             of the train stage (`train --warm-start`); resumed and budgeted as the train stage is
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
from parkpilot.run_state import RunState

STAGES = ("collect", "pretrain", "train", "ship", "eval", "report")
STATE_FILE = "pipeline.json"
REPO = Path(__file__).resolve().parents[1]
RANGES = ("short", "long")


@dataclass(frozen=True)
class PipelineConfig:
    scene: str = "scenes/default.toml"
    episodes: int = 200                 # expert demonstrations
    range: str = "mixed"                # of the demonstrations: short | long | mixed (short and long alternate)
    perturb: float = 0.0                # collect --perturb SIGMA: DART-style bursts on the expert's commands
    seed: int = 0
    workers: int = 2                    # collect / eval worker processes
    # The pretrain stage (skipped when empty): this config is trained first, for `pretrain_minutes`; the
    # train stage then starts from its best checkpoint (`train --warm-start`: the tensors the two models
    # share are loaded, the rest, e.g. the vision, starts new)
    pretrain_config: str = ""
    pretrain_minutes: float = 0.0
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
        if self.pretrain_config and not 0.0 < self.pretrain_minutes < 10_000.0:
            raise ConfigError(f"expected 0 < pretrain_minutes < 10000 with a pretrain_config, got "
                              f"{self.pretrain_minutes}", field="pipeline.pretrain_minutes")
        if not self.pretrain_config and self.pretrain_minutes != 0.0:
            raise ConfigError("is only used with a pretrain_config; give one, or leave pretrain_minutes out",
                              field="pipeline.pretrain_minutes")
        if not 0.0 <= self.eval_timeout_s < 1e6:
            raise ConfigError(f"expected 0 <= eval_timeout_s < 1e6, got {self.eval_timeout_s}",
                              field="pipeline.eval_timeout_s")
        if not 0.0 <= self.planner_latency_s < 10.0:
            raise ConfigError(f"expected 0 <= planner_latency_s < 10, got {self.planner_latency_s}",
                              field="pipeline.planner_latency_s")
        from parkpilot.collection import CollectConfig
        try:                            # the collect stage's own checks, at load time rather than at that stage
            CollectConfig(range=self.range, perturb=self.perturb)
        except ConfigError as exc:
            raise ConfigError(exc.message, field=f"pipeline.{exc.field}") from None
        from parkpilot.learning.ship import SCHEMES
        if self.weights not in SCHEMES:
            raise ConfigError(f"expected one of {', '.join(SCHEMES)}, got {self.weights!r}", field="pipeline.weights")


@dataclass(frozen=True)
class PipelineFile:
    # a factory, not a default instance: validating one imports torch (ship.SCHEMES), which would cost
    # every `parkpilot` command 4 s of start-up
    pipeline: PipelineConfig = dataclasses.field(default_factory=PipelineConfig)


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
    return name in ("data", "pretrain", "train", "model", "model.tmp", "report.md", STATE_FILE,
                    STATE_FILE + ".tmp") or name.startswith(("eval_", "expert_"))


class Pipeline:
    def __init__(self, config: PipelineConfig, out: str | Path, *, progress: bool = True, log=print):
        self.config, self.out, self.progress, self.log = config, Path(out), progress, log
        self.state_path = self.out / STATE_FILE
        self.state = self._load_state()

    # --- bookkeeping ----------------------------------------------------------------------------------

    def _load_state(self) -> dict:
        self._file = RunState(self.state_path, to_dict(self.config), empty={"stages": {}}, owns=_ours,
                              hint="give the same --config or another --out")
        return self._file.load()

    def _save(self) -> None:
        self._file.save(self.state)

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
        config = CollectConfig(scene=str(resolve(c.scene)), episodes=c.episodes, range=c.range, seed=c.seed,
                               workers=c.workers, out=str(data), perturb=c.perturb)
        resume = (data / "collect_config.toml").exists()
        results, _ = collect(config, progress=self.progress, log=True, resume=resume)
        summary = json.loads((data / "summary.json").read_text())
        return {"episodes": summary["episodes"], "kept": summary["kept"], "tsr": summary["tsr"]}

    def _pretrain(self) -> dict:
        c = self.config
        if not c.pretrain_config:
            return {"skipped": True}
        return self._train_run(self.out / "pretrain", c.pretrain_config, c.pretrain_minutes)

    def _train(self) -> dict:
        c = self.config
        warm = trained_checkpoint(self.out / "pretrain") if c.pretrain_config else None
        return self._train_run(self.out / "train", c.train_config, c.train_minutes, warm_start=warm)

    def _train_run(self, train_dir: Path, config: str, minutes: float, warm_start: Path | None = None) -> dict:
        """`train` into `train_dir` for what is left of `minutes`: a new run from `config` (and
        `warm_start`), or `--resume` of the one a kill left there."""
        c = self.config
        last = train_dir / "last"
        remaining = minutes_left(train_dir, minutes)
        if remaining > 0.05:
            args = ["train", "--data", str(self.out / "data"), "--out", str(train_dir),
                    "--max-minutes", f"{remaining:.2f}"]
            if last.exists():
                args += ["--resume"]
            else:
                args += ["--config", str(resolve(config))]
                args += ["--warm-start", str(warm_start)] if warm_start is not None else []
                args += ["--max-steps", str(c.max_steps)] if c.max_steps else []
            if not self.progress:
                args.append("--quiet")
            run_train(args, c.train_processes)
        prov = json.loads((trained_checkpoint(train_dir) / "provenance.json").read_text())
        return {"steps": prov.get("steps"), "train_minutes": prov.get("train_minutes"),
                "figures": prov.get("figures")}

    def _trained(self) -> Path:
        return trained_checkpoint(self.out / "train")

    def _ship(self) -> dict:
        from parkpilot.learning.ship import ship
        model = ship(self._trained(), self.out / "model", weights=self.config.weights)
        size = sum(f.stat().st_size for f in model.rglob("*") if f.is_file())
        return {"bytes": size}

    def _eval(self) -> dict:
        c = self.config
        figures = {}
        for who in ("model", "expert"):
            episodes = c.eval_episodes if who == "model" else c.expert_eval_episodes
            if episodes == 0:
                continue
            for rng in RANGES:
                name = f"{'eval' if who == 'model' else 'expert'}_{rng}"
                figures[name] = evaluate(self.out / name, rng, episodes, seed=c.eval_seed, workers=c.workers,
                                         scene=c.scene, model=self.out / "model" if who == "model" else None,
                                         planner_latency_s=c.planner_latency_s, timeout_s=c.eval_timeout_s,
                                         progress=self.progress)
        from parkpilot.learning.ship import add_figures
        add_figures(self.out / "model", {k: v for k, v in figures.items() if k.startswith("eval_")})
        return {"figures": figures}

    def _report(self) -> dict:
        from parkpilot.pipeline_report import write_report
        path = write_report(self.out, self.config, self.state)
        return {"report": str(path)}


# --- the stages' sub-commands, shared with `parkpilot dagger` (parkpilot/dagger.py) ------------------------

FIGURES = ("episodes", "tsr", "tfr", "ntr", "cr", "other_rate", "ape_m", "aoe_deg", "aot_s")


def minutes_left(train_dir: Path, minutes: float) -> float:
    """What is left of a wall-time budget of `minutes` for the run in `train_dir`, over all its attempts."""
    state = train_dir / "last" / "train_state.json"
    spent = json.loads(state.read_text()).get("progress", {}).get("elapsed_s", 0.0) / 60 if state.exists() else 0.0
    return minutes - spent


def trained_checkpoint(train_dir: Path) -> Path:
    """A run's result: its best validation L2, or its last checkpoint when it had no validation split."""
    best = train_dir / "best"
    return best if (best / "provenance.json").exists() else train_dir / "last"


def run_train(args: list[str], processes: int) -> None:
    """`parkpilot train ARGS`: in this process (processes = 1) or under torchrun with that many
    DistributedDataParallel processes. Raises ConfigError (one line) when it fails."""
    if processes > 1:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(processes),
               "-m", "parkpilot", *args]
        code = subprocess.run(cmd).returncode
        if code != 0:
            raise ConfigError(f"training exited with code {code} (its output is above); run the same command "
                              f"again to resume it", field="train")
        return
    from parkpilot.cli import main
    code = main(args)
    if code != 0:
        raise ConfigError(f"training exited with code {code}", field="train")


def evaluate(folder: Path, rng: str, episodes: int, *, seed: int, workers: int, scene: str,
             model: Path | None, planner_latency_s: float, timeout_s: float = 0.0, hide_past: bool = False,
             progress: bool = True) -> dict:
    """`parkpilot eval` into `folder` (the model, or the expert without cameras when `model` is None);
    its summary's figures. A folder without a summary (cut short) is evaluated again from scratch."""
    from parkpilot.cli import main
    summary_file = folder / "summary.json"
    if not summary_file.exists():
        if folder.exists():
            shutil.rmtree(folder)          # cut short: evaluations are rerun, not resumed
        args = ["eval", "--range", rng, "--episodes", str(episodes), "--seed", str(seed), "--workers", str(workers),
                "--scene", str(resolve(scene)), "--out", str(folder)]
        if model is not None:
            args += ["--model", str(model), "--planner-latency", str(planner_latency_s)]
            args += ["--hide-past"] if hide_past else []
            from parkpilot.commands.eval import check_ablation
            if not check_ablation(str(model), None)["use_cameras"]:
                args.append("--no-cameras")          # a model that sees none: rendering them is wasted time
        else:
            args += ["--expert", "--no-cameras", "--no-record"]
        if timeout_s > 0:
            args += ["--timeout", str(timeout_s)]
        if not progress:
            args.append("--quiet")
        code = main(args)
        if code != 0:
            raise ConfigError(f"evaluation {folder.name} exited with code {code}", field="eval")
    s = json.loads(summary_file.read_text())
    return {k: s.get(k) for k in FIGURES}
