"""ParkingTransformer configuration: one frozen dataclass per part, nested in ModelConfig. Every size is a
config value; `ModelConfig.paper()` gives the paper's sizes, `ModelConfig.cpu()` a 2-core-CPU size.
Bad values raise ConfigError naming the field (e.g. "model.decoder.layers")."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from parkpilot.errors import ConfigError
from parkpilot.learning.data.describe import PROMPT

RESNETS = ("resnet18", "resnet34", "resnet50")


def _check(ok: bool, field_name: str, message: str) -> None:
    if not ok:
        raise ConfigError(message, field=field_name)


def _positive(obj, prefix: str, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        _check(v > 0, f"{prefix}.{n}", f"must be > 0, got {v!r}")


def _heads_divide(width: int, heads: int, field_name: str) -> None:
    _check(heads >= 1 and width % heads == 0, field_name, f"{heads} heads must divide width {width}")


@dataclass(frozen=True)
class BackboneConfig:
    """torchvision ResNet + FPN, shared by all cameras. `blocks` () uses the named ResNet's depth;
    e.g. (1, 1, 1, 1) builds a smaller ResNet of that block type. `feature_level` is the ResNet stage
    (1..4, stride 2**(level+1)) whose FPN output the adapter and SCA read; it must be in
    `returned_layers`. `weights`: '' (random init) or a path to a ResNet state dict (.safetensors, or a
    torch file loaded with weights_only=True)."""

    name: str = "resnet18"
    blocks: tuple[int, ...] = ()
    image_scale: float = 1.0          # images are resized by this inside the model (1.0: as recorded)
    returned_layers: tuple[int, ...] = (3, 4)
    fpn_channels: int = 128
    feature_level: int = 3
    weights: str = ""
    norm: str = "batch"               # "batch" | "frozen" (pretrained statistics) | "group" (from scratch)

    def __post_init__(self):
        p = "model.backbone"
        _check(self.name in RESNETS, f"{p}.name", f"expected one of {', '.join(RESNETS)}, got {self.name!r}")
        _check(len(self.blocks) in (0, 4) and all(b >= 1 for b in self.blocks), f"{p}.blocks",
               f"expected () or 4 positive block counts, got {self.blocks!r}")
        _check(0.05 <= self.image_scale <= 4.0, f"{p}.image_scale", f"expected 0.05..4, got {self.image_scale}")
        rl = self.returned_layers
        _check(len(rl) >= 1 and all(1 <= l <= 4 for l in rl) and list(rl) == sorted(set(rl)),
               f"{p}.returned_layers", f"expected increasing ResNet stages in 1..4, got {rl!r}")
        _check(self.feature_level in rl, f"{p}.feature_level",
               f"must be one of returned_layers {rl!r}, got {self.feature_level}")
        _positive(self, p, "fpn_channels")
        _check(self.norm in ("batch", "frozen", "group"), f"{p}.norm",
               f"expected batch, frozen or group, got {self.norm!r}")

    @property
    def stride(self) -> int:
        """Stride of the chosen feature level relative to the (scaled) backbone input."""
        return 2 ** (self.feature_level + 1)


@dataclass(frozen=True)
class PositionEncodingConfig:
    """PETR 3D position encoding: `depth_bins` LID depth candidates per feature pixel in
    [d_min, d_max] (metres along the optical axis); the lifted ego-frame points are normalised to [0, 1]
    inside the box [box_min, box_max] (ego frame x, y, z in metres) before the inverse sigmoid."""

    depth_bins: int = 64
    d_min: float = 0.5
    d_max: float = 30.0
    box_min: tuple[float, ...] = (-30.0, -30.0, -3.0)
    box_max: tuple[float, ...] = (30.0, 30.0, 5.0)

    def __post_init__(self):
        p = "model.position_encoding"
        _check(self.depth_bins >= 2, f"{p}.depth_bins", f"must be >= 2, got {self.depth_bins}")
        _check(0.0 < self.d_min < self.d_max, f"{p}.d_min", f"expected 0 < d_min < d_max, got "
               f"{self.d_min}, {self.d_max}")
        _check(len(self.box_min) == 3 and len(self.box_max) == 3, f"{p}.box_min",
               "box_min and box_max need 3 values (x, y, z)")
        _check(all(a < b for a, b in zip(self.box_min, self.box_max)), f"{p}.box_max",
               f"box_max {self.box_max} must exceed box_min {self.box_min}")


@dataclass(frozen=True)
class AdapterConfig:
    """Q-Former-style visual adapter: `queries` learned queries per camera, `layers` cross-attention
    (+ FFN) layers over that camera's features + 3D PE."""

    queries: int = 8
    layers: int = 2
    heads: int = 4

    def __post_init__(self):
        _positive(self, "model.adapter", "queries", "layers", "heads")


@dataclass(frozen=True)
class LanguageConfig:
    """A Qwen2 decoder. From scratch (random init, the tokenizer passed to the model) with these sizes,
    or `pretrained` = a local folder holding a Qwen2 checkpoint + tokenizer (save_pretrained layout). When
    the model loads that folder, the folder's own sizes replace hidden .. tie_embeddings in the model's
    resolved config (`ParkingTransformer.cfg`); the vocabulary is always the tokenizer's length."""

    hidden: int = 128
    layers: int = 2
    heads: int = 4
    kv_heads: int = 2
    intermediate: int = 512
    max_answer_tokens: int = 64
    rope_theta: float = 1_000_000.0
    rms_norm_eps: float = 1e-6
    tie_embeddings: bool = True
    pretrained: str = ""
    prompt: str = PROMPT

    def __post_init__(self):
        p = "model.language"
        _positive(self, p, "hidden", "layers", "heads", "kv_heads", "intermediate", "max_answer_tokens",
                  "rope_theta", "rms_norm_eps")
        _heads_divide(self.hidden, self.heads, f"{p}.heads")
        _check(self.heads % self.kv_heads == 0, f"{p}.kv_heads",
               f"{self.kv_heads} kv heads must divide {self.heads} heads")
        _check((self.hidden // self.heads) % 2 == 0, f"{p}.heads", "head size (hidden/heads) must be even (RoPE)")


@dataclass(frozen=True)
class MemoryConfig:
    """Fixed-window FIFO of the last K ego queries (paper: K = 10)."""

    size: int = 10

    def __post_init__(self):
        _positive(self, "model.memory", "size")


@dataclass(frozen=True)
class DecoderConfig:
    """Coarse-to-fine decoder: `layers` refinement layers (SCA + FFN), each with its residual head."""

    layers: int = 12
    heads: int = 4
    ffn: int = 512

    def __post_init__(self):
        _positive(self, "model.decoder", "layers", "heads", "ffn")


@dataclass(frozen=True)
class ModelConfig:
    width: int = 128                  # the model's working width (memory, TCA, SCA, decoder)
    horizon: int = 30                 # predicted trajectory points
    ego_dim: int = 9
    past_count: int = 10
    cameras: int = 4
    dropout: float = 0.1
    tca_heads: int = 4
    # Training only: the share of samples whose past trajectory is hidden (zeros: the track of a car that
    # stood still). With the past in view a behaviour-cloned planner can extrapolate its own motion and
    # ignore the goal (the "copycat" shortcut): low open-loop error, no goal-seeking in closed loop.
    past_dropout: float = 0.0
    # route guidance (navigation.py): the next `route_points` points of the route to the slot join the goal
    # token; 0: none (the model sees the goal slot alone). Must equal data.route_points.
    route_points: int = 0
    # ablation switches
    use_tca: bool = True
    use_sca: bool = True
    use_language: bool = True
    use_3d_pe: bool = True
    use_cameras: bool = True
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    position_encoding: PositionEncodingConfig = field(default_factory=PositionEncodingConfig)
    adapter: AdapterConfig = field(default_factory=AdapterConfig)
    language: LanguageConfig = field(default_factory=LanguageConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)

    def __post_init__(self):
        _positive(self, "model", "width", "horizon", "ego_dim", "past_count", "cameras")
        _check(0.0 <= self.dropout < 1.0, "model.dropout", f"expected 0 <= dropout < 1, got {self.dropout}")
        _check(self.route_points >= 0, "model.route_points", f"must be >= 0, got {self.route_points}")
        _check(0.0 <= self.past_dropout <= 1.0, "model.past_dropout",
               f"expected 0 <= past_dropout <= 1, got {self.past_dropout}")
        _heads_divide(self.width, self.tca_heads, "model.tca_heads")
        _heads_divide(self.width, self.adapter.heads, "model.adapter.heads")
        _heads_divide(self.width, self.decoder.heads, "model.decoder.heads")

    @staticmethod
    def paper() -> "ModelConfig":
        """The paper's sizes: ResNet-50 + FPN, width 896, Qwen2.5-0.5B's shape (24 layers, 14 heads,
        2 kv heads, intermediate 4864), 8 queries per camera, K = 10, D = 64, 12 decoder layers, dropout
        0.1. Point `language.pretrained` at a local Qwen2.5-0.5B folder to use its weights."""
        return ModelConfig(
            width=896, dropout=0.1, tca_heads=8,
            backbone=BackboneConfig(name="resnet50", returned_layers=(2, 3, 4), fpn_channels=256,
                                    feature_level=3),
            adapter=AdapterConfig(queries=8, layers=2, heads=8),
            language=LanguageConfig(hidden=896, layers=24, heads=14, kv_heads=2, intermediate=4864,
                                    max_answer_tokens=64, rope_theta=1_000_000.0),
            memory=MemoryConfig(size=10),
            decoder=DecoderConfig(layers=12, heads=8, ffn=3584),
        )

    @staticmethod
    def cpu() -> "ModelConfig":
        """A size that trains on a 2-core CPU (4 cameras 160x120): width 128, a 2-layer Qwen2, a
        ResNet-18-style backbone with one block per stage at half resolution, 12 decoder layers."""
        return ModelConfig(
            width=128,
            backbone=BackboneConfig(name="resnet18", blocks=(1, 1, 1, 1), image_scale=0.5,
                                    returned_layers=(3, 4), fpn_channels=128, feature_level=3),
            language=LanguageConfig(hidden=128, layers=2, heads=4, kv_heads=2, intermediate=512),
            decoder=DecoderConfig(layers=12, heads=4, ffn=512),
        )

    def replace(self, **changes) -> "ModelConfig":
        return replace(self, **changes)
