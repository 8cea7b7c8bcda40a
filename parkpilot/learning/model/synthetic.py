"""Random frame batches with the dataset's keys and shapes, for model tests and speed benchmarks (no
recording needed). Calibrations come from the caller (e.g. sim.camera_rig.default_rig in tests), since
`learning` never imports the simulator."""
from __future__ import annotations

import numpy as np
import torch


def synthetic_batch(batch: int, intrinsics: np.ndarray, cam2ego: np.ndarray, height: int, width: int, *,
                    seed: int = 0, horizon: int = 30, past_count: int = 10, ego_dim: int = 9,
                    route_points: int = 0, device=None) -> dict:
    """intrinsics (N, 3, 3), cam2ego (N, 4, 4) for images of height x width; route_points > 0 adds the
    route guidance keys (a route straight ahead of each car)."""
    g = torch.Generator().manual_seed(seed)
    n = len(intrinsics)
    K = torch.as_tensor(np.asarray(intrinsics), dtype=torch.float32)
    T = torch.as_tensor(np.asarray(cam2ego), dtype=torch.float32)
    steps = torch.linspace(0.2, 6.0, horizon)
    speed = torch.rand(batch, 1, generator=g) * 3.0
    target = torch.stack([steps[None] * speed, 0.02 * (steps[None] * speed) ** 2], dim=-1)
    out = {
        "images": torch.randint(0, 256, (batch, n, 3, height, width), dtype=torch.uint8, generator=g),
        "intrinsics": K[None].repeat(batch, 1, 1, 1),
        "cam2ego": T[None].repeat(batch, 1, 1, 1),
        "ego": torch.randn(batch, ego_dim, generator=g),
        "past": -torch.linspace(0.2, 2.0, past_count)[None, :, None] * speed[:, :, None]
                * torch.tensor([1.0, 0.0]),
        "ego_pose": torch.cat([torch.randn(batch, 2, generator=g) * 30.0,
                               (torch.rand(batch, 1, generator=g) * 2 - 1) * np.pi], dim=1),
        "goal": torch.cat([torch.randn(batch, 2, generator=g) * 30.0,
                           (torch.rand(batch, 1, generator=g) * 2 - 1) * np.pi,
                           torch.full((batch, 1), 2.5), torch.full((batch, 1), 5.0)], dim=1),
        "target": target,
        "valid": torch.ones(batch),
        "first": torch.zeros(batch, dtype=torch.bool),
    }
    if route_points:
        pose = out["ego_pose"]
        ahead = torch.arange(1, route_points + 1, dtype=torch.float32)[None] * 3.0          # (1, K)
        out["route"] = torch.stack([pose[:, :1] + ahead * torch.cos(pose[:, 2:3]),
                                    pose[:, 1:2] + ahead * torch.sin(pose[:, 2:3])], dim=-1)
        out["route_info"] = torch.cat([torch.rand(batch, 1, generator=g) * 200.0, torch.ones(batch, 1)], dim=1)
    if device is not None:
        out = {k: v.to(device) for k, v in out.items()}
    return out
