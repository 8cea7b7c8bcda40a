"""The configuration of a training run: the model, the data and the optimisation, one TOML file
(`configs/cpu.toml`, `configs/paper.toml`), validated like scene files (unknown keys and wrong types name
the field). The resolved RunConfig is written into every checkpoint."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from parkpilot.config import load_toml
from parkpilot.errors import ConfigError
from parkpilot.learning.data.dataset import DatasetConfig
from parkpilot.learning.model.config import ModelConfig

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "cpu.toml"


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping. A step is one batch of `batch_streams` episode streams, each fed a
    clip of `clip_len` consecutive (every `frame_stride`-th) frames with the streaming memory carried
    from frame to frame; gradients are truncated at clip boundaries."""

    epochs: int = 70
    max_steps: int = 0                   # 0: no cap besides epochs / --max-minutes
    lr: float = 1e-5
    min_lr_ratio: float = 0.1            # cosine decay to lr * min_lr_ratio
    weight_decay: float = 0.01
    warmup_steps: int = 500
    batch_streams: int = 6               # the batch size: parallel episode streams
    clip_len: int = 4
    frame_stride: int = 1                # 1: every 10 Hz camera frame; 2: 5 Hz (memory then spans 2x)
    grad_clip: float = 1.0
    lambda_reg: float = 1.5              # total = lambda_reg * L_reg + L_ce (paper eq. 5)
    workers: int = 1                     # DataLoader worker processes (JPEG decoding)
    threads: int = 0                     # torch intra-op threads; 0: one per core
    checkpoint_minutes: float = 5.0      # a kill loses at most this much training
    val_minutes: float = 15.0            # periodic validation (best checkpoint by validation L2)
    val_episodes: int = 8                # episodes of the validation split used periodically (0: all)
    describe_every: int = 25             # generate the description for every n-th validation sample
    planned_minutes: float = 0.0         # >0: the cosine schedule also runs on wall time (a timed run)
    warm_start_lr_scale: float = 1.0     # with --warm-start: the loaded tensors learn at lr x this
    tokenizer_vocab: int = 384
    seed: int = 0

    def __post_init__(self):
        for name in ("epochs", "batch_streams", "clip_len", "frame_stride", "tokenizer_vocab"):
            if getattr(self, name) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)}", field=f"train.{name}")
        for name in ("max_steps", "warmup_steps", "workers", "threads", "val_episodes", "seed"):
            if getattr(self, name) < 0:
                raise ConfigError(f"must be >= 0, got {getattr(self, name)}", field=f"train.{name}")
        if not 0.0 < self.lr < 1.0:
            raise ConfigError(f"expected 0 < lr < 1, got {self.lr}", field="train.lr")
        for name in ("weight_decay", "grad_clip", "lambda_reg", "checkpoint_minutes", "val_minutes",
                     "planned_minutes", "min_lr_ratio", "warm_start_lr_scale"):
            if not getattr(self, name) >= 0.0:
                raise ConfigError(f"must be >= 0, got {getattr(self, name)}", field=f"train.{name}")
        if self.describe_every < 1:
            raise ConfigError("must be >= 1", field="train.describe_every")


@dataclass(frozen=True)
class RunConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DatasetConfig = field(default_factory=DatasetConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self):
        if self.model.route_points != self.data.route_points:
            raise ConfigError(f"model.route_points = {self.model.route_points} but data.route_points = "
                              f"{self.data.route_points}: the model reads the route points the data gives",
                              field="model.route_points")


def load_run_config(path: str | Path) -> RunConfig:
    return load_toml(RunConfig, path)
