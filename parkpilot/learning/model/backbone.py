"""Image backbone: a torchvision ResNet + FeaturePyramidNetwork shared by all cameras.

    images uint8 (B, N, 3, H, W) RGB
      -> float, ImageNet mean/std, resize by image_scale       (B*N, 3, H', W')
      -> ResNet stages (IntermediateLayerGetter) -> FPN
      -> the `feature_level` output                            (B, N, C, h, w)
    plus the feature pixels' centres in ORIGINAL image pixels   (h, w, 2) as (u, v)

so the 3D position encoding can use the recording's intrinsics unchanged whatever the scale and stride.
"""
from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models import resnet as tv_resnet
from torchvision.models._utils import IntermediateLayerGetter
from torchvision.ops import FeaturePyramidNetwork
from torchvision.ops.misc import FrozenBatchNorm2d

from parkpilot.errors import CheckpointError
from parkpilot.learning.model.config import BackboneConfig

_DEPTHS = {"resnet18": (tv_resnet.BasicBlock, (2, 2, 2, 2)),
           "resnet34": (tv_resnet.BasicBlock, (3, 4, 6, 3)),
           "resnet50": (tv_resnet.Bottleneck, (3, 4, 6, 3))}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
GROUPS = 8                       # GroupNorm groups (every ResNet width is a multiple of 8)


def build_resnet(cfg: BackboneConfig) -> tv_resnet.ResNet:
    block, depth = _DEPTHS[cfg.name]
    # batch statistics of a few images (batch 1 at inference, a handful of clips in training) are noisy
    # and differ between training and evaluation: from scratch, GroupNorm is batch-independent; frozen
    # batch norm keeps pretrained ImageNet statistics
    norm = {"batch": None, "frozen": FrozenBatchNorm2d,
            "group": lambda c: torch.nn.GroupNorm(GROUPS, c)}[cfg.norm]
    return tv_resnet.ResNet(block, list(cfg.blocks or depth), norm_layer=norm)


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict from a .safetensors file or a torch file (weights_only=True: no code runs)."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError("backbone weights file not found", source=str(p))
    try:
        if p.suffix == ".safetensors":
            from safetensors.torch import load_file
            state = load_file(str(p), device="cpu")
        else:
            state = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any reader failure is a damaged file
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:160]
        raise CheckpointError(f"cannot read backbone weights ({first})", source=str(p)) from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError("expected a ResNet state dict (name -> tensor)", source=str(p))
    return {k.removeprefix("module."): v for k, v in state.items()}


class Backbone(nn.Module):
    def __init__(self, cfg: BackboneConfig, load_weights: bool = True):
        super().__init__()
        self.cfg = cfg
        resnet = build_resnet(cfg)
        expansion = 4 if cfg.name == "resnet50" else 1
        return_layers = {f"layer{l}": str(l) for l in cfg.returned_layers}
        self.body = IntermediateLayerGetter(resnet, return_layers=return_layers)   # drops avgpool/fc
        in_channels = [64 * expansion * 2 ** (l - 1) for l in cfg.returned_layers]
        self.fpn = FeaturePyramidNetwork(in_channels, cfg.fpn_channels)
        self.out_channels = cfg.fpn_channels
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1) * 255.0, persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1) * 255.0, persistent=False)
        if cfg.weights and load_weights:
            self.load_backbone_weights(cfg.weights)

    def load_backbone_weights(self, path: str | Path) -> None:
        """Load a torchvision ResNet state dict (e.g. resnet18().state_dict() saved to a file) into the
        ResNet stages. Strict: every stage tensor must be present with the same shape; only the
        classifier (fc.*) and stages this backbone does not build may be extra."""
        state = read_state_dict(path)
        own = self.body.state_dict()
        built = {name.split(".")[0] for name in own}
        skippable = {"fc"} | {f"layer{l}" for l in range(1, 5)} - built      # classifier, unbuilt stages
        missing = [k for k in own if k not in state]
        wrong = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
        extra = [k for k in state if k not in own and k.split(".")[0] not in skippable
                 and not (self.cfg.norm != "batch" and k.endswith("num_batches_tracked"))]
        what = f"{self.cfg.name}, blocks {self.cfg.blocks or 'default'}"
        if missing or extra:
            keys, problem = (missing, "missing") if missing else (extra, "unexpected")
            raise CheckpointError(f"not weights for this backbone ({what}): {len(keys)} {problem} tensor(s), "
                                  f"e.g. {keys[0]}", source=str(path))
        if wrong:
            k = wrong[0]
            raise CheckpointError(f"not weights for this backbone ({what}): {len(wrong)} mis-shaped tensor(s), "
                                  f"e.g. {k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}", source=str(path))
        self.body.load_state_dict({k: state[k] for k in own}, strict=True)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # images uint8 (B, N, 3, H, W)
        B, N, _, H, W = images.shape
        x = images.reshape(B * N, 3, H, W).to(self.mean.dtype)
        x = (x - self.mean) / self.std
        if self.cfg.image_scale != 1.0:
            size = (max(1, round(H * self.cfg.image_scale)), max(1, round(W * self.cfg.image_scale)))
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        Hs, Ws = x.shape[-2:]
        feats = self.fpn(OrderedDict(self.body(x)))[str(self.cfg.feature_level)]   # (B*N, C, h, w)
        h, w = feats.shape[-2:]
        grid = feature_grid(h, w, self.cfg.stride, (Hs, Ws), (H, W), device=feats.device)
        return feats.view(B, N, *feats.shape[1:]), grid


def feature_grid(h: int, w: int, stride: int, scaled_hw: tuple[int, int], orig_hw: tuple[int, int],
                 device=None) -> torch.Tensor:
    """(h, w, 2) centres (u, v) of a stride-`stride` feature map in original image pixels (integer pixels
    are pixel centres). Feature pixel j of a ResNet stage is centred on scaled-input pixel j*stride (every
    strided conv/pool is padded symmetrically); the bilinear resize (align_corners=False) maps scaled
    pixel u' to original pixel (u' + 0.5) * W / W' - 0.5."""
    (Hs, Ws), (H, W) = scaled_hw, orig_hw
    us = (torch.arange(w, device=device, dtype=torch.float32) * stride + 0.5) * (W / Ws) - 0.5
    vs = (torch.arange(h, device=device, dtype=torch.float32) * stride + 0.5) * (H / Hs) - 0.5
    v, u = torch.meshgrid(vs, us, indexing="ij")
    return torch.stack([u, v], dim=-1)
