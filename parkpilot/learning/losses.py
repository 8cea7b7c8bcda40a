"""Training loss (paper eqs. 5-6): total = lambda * L_reg + L_ce.

L_reg: L1 between every decoder stage's trajectory (coarse + each refinement layer) and the target,
averaged over points and stages; each sample is weighted by the length of its ground-truth path (the sum
of segment lengths starting from the origin): 20 below 0.5 m, 5 below 2 m, else 1, so the rare short
final-approach trajectories are not drowned by the long ones. Samples with valid = 0 (padding copies)
count for nothing. The weighted sum is divided by the number of valid samples (the weights scale the loss,
as in eq. 6, rather than only re-balancing the batch).
L_ce: the language model's teacher-forced cross-entropy on the answer tokens (out["lm_loss"]; 0 without).
"""
from __future__ import annotations

import torch

SHORT_PATH_M, MEDIUM_PATH_M = 0.5, 2.0
SHORT_WEIGHT, MEDIUM_WEIGHT = 20.0, 5.0


def path_length(traj: torch.Tensor) -> torch.Tensor:
    """(B, T, 2) ego-frame points -> (B,) length of origin -> p1 -> ... -> pT."""
    pts = torch.cat([torch.zeros_like(traj[:, :1]), traj], dim=1)
    return (pts[:, 1:] - pts[:, :-1]).norm(dim=-1).sum(dim=1)


def sample_weights(target: torch.Tensor) -> torch.Tensor:
    length = path_length(target)
    return torch.where(length < SHORT_PATH_M, SHORT_WEIGHT,
                       torch.where(length < MEDIUM_PATH_M, MEDIUM_WEIGHT, 1.0)).to(target.dtype)


def total_loss(out: dict, target: torch.Tensor, valid: torch.Tensor,
               lambda_reg: float = 1.5) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """out: the model's output dict; target (B, T, 2) metres; valid (B,) 1/0.
    -> (loss, {"l_reg", "l_ce", "l2", "l1_final"}) (parts detached)."""
    target = target.float()
    v = valid.float()
    w = sample_weights(target) * v                                     # (B,)
    n = v.sum().clamp(min=1.0)
    stages = out["trajectories"]
    per_stage = [((traj.float() - target).abs().mean(dim=(1, 2)) * w).sum() / n for traj in stages]
    l_reg = torch.stack(per_stage).mean()
    l_ce = out.get("lm_loss")
    if l_ce is None:
        l_ce = torch.zeros((), device=l_reg.device)
    loss = lambda_reg * l_reg + l_ce
    final = stages[-1].float().detach()
    l2 = ((final - target).norm(dim=-1).mean(dim=1) * v).sum() / n
    l1_final = ((final - target).abs().mean(dim=(1, 2)) * v).sum() / n
    return loss, {"l_reg": l_reg.detach(), "l_ce": l_ce.detach(), "l2": l2, "l1_final": l1_final}
