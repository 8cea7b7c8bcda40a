"""Fixed-window streaming memory (paper sec. "Memory Token"): a FIFO of the last K ego queries with the
GLOBAL pose of the frame each was made at, and a valid mask, per batch element (stream).

    feats (B, K, W)   oldest first, newest last
    poses (B, K, 3)   global x, y, yaw
    valid (B, K)      bool

Memory is an immutable value: push / reset / detach return a new Memory, so the autograd graph of a clip
stays intact. Every operation costs the same whatever the number of frames before (K is fixed).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(a), torch.cos(a))


def relative_pose(poses: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
    """Global poses (B, ..., 3) re-expressed in the ego frame of the global pose `current` (B, 3):
    (dx, dy) = R(-yaw_c) (p - p_c), dyaw = wrap(yaw - yaw_c)."""
    shape = (current.shape[0],) + (1,) * (poses.dim() - 2)
    xc, yc, yawc = (current[:, i].view(shape) for i in range(3))
    dx, dy = poses[..., 0] - xc, poses[..., 1] - yc
    c, s = torch.cos(yawc), torch.sin(yawc)
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(poses[..., 2] - yawc)], dim=-1)


@dataclass(frozen=True)
class Memory:
    feats: torch.Tensor
    poses: torch.Tensor
    valid: torch.Tensor

    @staticmethod
    def empty(batch: int, size: int, width: int, device=None, dtype=torch.float32) -> "Memory":
        return Memory(torch.zeros(batch, size, width, device=device, dtype=dtype),
                      torch.zeros(batch, size, 3, device=device, dtype=torch.float32),
                      torch.zeros(batch, size, dtype=torch.bool, device=device))

    @property
    def size(self) -> int:
        return self.feats.shape[1]

    @property
    def batch(self) -> int:
        return self.feats.shape[0]

    def push(self, query: torch.Tensor, pose: torch.Tensor, valid: torch.Tensor | None = None) -> "Memory":
        """Enqueue query (B, W) made at global pose (B, 3); the oldest entry drops out."""
        v = torch.ones(self.batch, dtype=torch.bool, device=self.valid.device) if valid is None else valid.bool()
        return Memory(torch.cat([self.feats[:, 1:], query[:, None].to(self.feats.dtype)], dim=1),
                      torch.cat([self.poses[:, 1:], pose[:, None].to(self.poses.dtype)], dim=1),
                      torch.cat([self.valid[:, 1:], v[:, None]], dim=1))

    def relative_poses(self, current_pose: torch.Tensor) -> torch.Tensor:
        """All stored poses in the ego frame of `current_pose` (B, 3) -> (B, K, 3) (dx, dy, dyaw)."""
        return relative_pose(self.poses, current_pose.to(self.poses.dtype))

    def reset(self, mask: torch.Tensor) -> "Memory":
        """Clear the streams where mask (B,) is True (a new episode starts there)."""
        keep = ~mask.to(self.valid.device).bool()
        k3 = keep[:, None, None]
        return Memory(self.feats * k3.to(self.feats.dtype), self.poses * k3.to(self.poses.dtype),
                      self.valid & keep[:, None])

    def detach(self) -> "Memory":
        """Cut the autograd graph (truncated back-propagation at a clip boundary)."""
        return Memory(self.feats.detach(), self.poses.detach(), self.valid)

    def to(self, device) -> "Memory":
        return Memory(self.feats.to(device), self.poses.to(device), self.valid.to(device))

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"feats": self.feats.detach(), "poses": self.poses.detach(), "valid": self.valid}

    @staticmethod
    def from_state_dict(state: dict[str, torch.Tensor]) -> "Memory":
        return Memory(state["feats"], state["poses"], state["valid"].bool())
