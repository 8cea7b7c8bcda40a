"""Position encodings.

CameraPositionEncoding: PETR's 3D position embedding. Every feature pixel (u, v) is lifted at D depth
candidates through K^-1 and cam2ego into the ego frame, normalised to [0, 1] inside the configured box,
passed through the inverse sigmoid and an MLP:

    grid (h, w, 2), K (B, N, 3, 3), cam2ego (B, N, 4, 4)
      -> points (B, N, h*w, D, 3) ego frame -> (B, N, h*w, 3D) -> MLP -> (B, N, h*w, W)

The same embedding is added to the keys of the visual adapter and of the sensor cross-attention.

PosePositionEncoding: paper eq. 1, PE = MLP(pose re-expressed in the current ego frame), for the memory
(temporal cross-attention) and the current ego query.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from parkpilot.learning.model.config import PositionEncodingConfig
from parkpilot.learning.model.layers import mlp

POSE_POSITION_SCALE = 10.0     # metres: relative memory positions enter the pose MLP as dx/10, dy/10


def lid_depths(d_min: float, d_max: float, n: int) -> torch.Tensor:
    """Linear-increasing / logarithmic depth candidates (paper eq. 4, LID of ref. 38).

    Eq. 4 as printed, d_min + (d_max - d_min)/(N-1) * (exp(i/(N-1) * ln(d_max/d_min + 1)) - 1)/(d_max/d_min),
    ends at d_min + (d_max - d_min)/(N-1) rather than d_max: the 1/(N-1) factor is a typo. We implement the
    intended curve of the same shape,

        d_i = d_min + (d_max - d_min) * (exp(i/(N-1) * ln(d_max/d_min + 1)) - 1) / (d_max/d_min),

    so d_0 = d_min, d_{N-1} = d_max and the gaps grow with depth (dense near the car, sparse far away)."""
    r = d_max / d_min
    i = torch.arange(n, dtype=torch.float64)
    d = d_min + (d_max - d_min) * (torch.exp(i / (n - 1) * math.log(r + 1.0)) - 1.0) / r
    return d.float()


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(0.0, 1.0)
    return torch.log(x.clamp(min=eps) / (1.0 - x).clamp(min=eps))


def lift_pixels(grid: torch.Tensor, intrinsics: torch.Tensor, cam2ego: torch.Tensor,
                depths: torch.Tensor) -> torch.Tensor:
    """Ego-frame points of every pixel at every depth (depth = distance along the optical axis, z_cam).

    grid (h, w, 2) pixel (u, v); intrinsics (B, N, 3, 3); cam2ego (B, N, 4, 4); depths (D,)
    -> (B, N, h*w, D, 3)"""
    uv1 = torch.cat([grid.reshape(-1, 2), torch.ones_like(grid.reshape(-1, 2)[:, :1])], dim=-1)   # (P, 3)
    rays = torch.einsum("bnij,pj->bnpi", torch.linalg.inv(intrinsics.float()), uv1)             # (B,N,P,3), z=1
    pts_cam = rays[:, :, :, None, :] * depths[None, None, None, :, None]                        # (B,N,P,D,3)
    R = cam2ego[..., :3, :3].float()
    t = cam2ego[..., :3, 3].float()
    return torch.einsum("bnij,bnpdj->bnpdi", R, pts_cam) + t[:, :, None, None, :]


class CameraPositionEncoding(nn.Module):
    def __init__(self, cfg: PositionEncodingConfig, width: int):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("depths", lid_depths(cfg.d_min, cfg.d_max, cfg.depth_bins), persistent=False)
        self.register_buffer("box_min", torch.tensor(cfg.box_min, dtype=torch.float32), persistent=False)
        self.register_buffer("box_max", torch.tensor(cfg.box_max, dtype=torch.float32), persistent=False)
        d3 = 3 * cfg.depth_bins
        self.mlp = nn.Sequential(nn.Linear(d3, 4 * width), nn.ReLU(), nn.Linear(4 * width, width))

    def forward(self, grid: torch.Tensor, intrinsics: torch.Tensor, cam2ego: torch.Tensor) -> torch.Tensor:
        # -> (B, N, h*w, W)
        pts = lift_pixels(grid, intrinsics, cam2ego, self.depths)                 # (B, N, P, D, 3)
        norm = (pts - self.box_min) / (self.box_max - self.box_min)               # [0, 1] inside the box
        x = inverse_sigmoid(norm).flatten(-2)                                     # (B, N, P, 3D)
        return self.mlp(x)


def pose_features(rel: torch.Tensor) -> torch.Tensor:
    """(..., 3) relative (dx, dy, dyaw) -> (..., 4) (dx/10 m, dy/10 m, cos dyaw, sin dyaw)."""
    return torch.stack([rel[..., 0] / POSE_POSITION_SCALE, rel[..., 1] / POSE_POSITION_SCALE,
                        torch.cos(rel[..., 2]), torch.sin(rel[..., 2])], dim=-1)


class PosePositionEncoding(nn.Module):
    """Paper eq. 1: PE = MLP(T_hist->t Pose_hist), the pose re-expressed in the current ego frame."""

    def __init__(self, width: int):
        super().__init__()
        self.mlp = mlp([4, width, width])

    def forward(self, rel: torch.Tensor) -> torch.Tensor:
        # rel (..., 3) -> (..., W)
        return self.mlp(pose_features(rel))
