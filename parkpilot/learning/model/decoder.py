"""Temporal cross-attention over the memory and the coarse-to-fine trajectory decoder with sensor
cross-attention.

TCA (paper eq. 2):  Q = H_ego + PE_t, K = H_hist + PE_hist, V = H_hist, keys masked by the memory's valid.
SCA (paper eq. 3):  Q = H_ego + PE_t, K = F_img + PE_3d, V = F_img over all cameras' feature tokens.

Coarse-to-fine (paper fig. 6): a coarse trajectory from the (TCA-fused) ego query by an MLP head, then
`layers` decoder layers; layer l is conditioned on an embedding of the running trajectory, runs SCA + FFN,
and its own MLP head outputs a residual added to the running trajectory:

    traj_0 = head_0(q) ;  q_l = layer_l(q_{l-1} + emb(traj_{l-1})) ;  traj_l = traj_{l-1} + head_l(q_l)

All stage trajectories (1 + layers) are returned, each (B, horizon, 2) in metres (the heads work in units
of TRAJ_SCALE metres).
"""
from __future__ import annotations

import torch
from torch import nn

from parkpilot.learning.model.config import DecoderConfig
from parkpilot.learning.model.layers import CrossAttentionBlock, mlp

TRAJ_SCALE = 10.0     # metres per head output unit (a 6 s parking manoeuvre rarely exceeds ~20 m)


class TemporalCrossAttention(nn.Module):
    def __init__(self, width: int, heads: int, dropout: float):
        super().__init__()
        self.block = CrossAttentionBlock(width, heads, 4 * width, dropout)

    def forward(self, query: torch.Tensor, pe_now: torch.Tensor, hist: torch.Tensor, pe_hist: torch.Tensor,
                valid: torch.Tensor) -> torch.Tensor:
        # query, pe_now (B, W); hist, pe_hist (B, K, W); valid (B, K) -> (B, W)
        return self.block(query[:, None], hist, pe_q=pe_now[:, None], pe_k=pe_hist, valid=valid)[:, 0]


class CoarseToFineDecoder(nn.Module):
    def __init__(self, cfg: DecoderConfig, width: int, horizon: int, dropout: float, use_sca: bool):
        super().__init__()
        self.horizon = horizon
        self.coarse_head = mlp([width, width, horizon * 2])
        self.traj_embed = mlp([horizon * 2, width, width])
        self.layers = nn.ModuleList(CrossAttentionBlock(width, cfg.heads, cfg.ffn, dropout, cross=use_sca)
                                    for _ in range(cfg.layers))
        self.norms = nn.ModuleList(nn.LayerNorm(width) for _ in range(cfg.layers))
        self.heads = nn.ModuleList(mlp([width, width, horizon * 2]) for _ in range(cfg.layers))
        for head in self.heads:                 # refinements start near zero: the coarse plan is the baseline
            with torch.no_grad():
                head[-1].weight.mul_(0.01)
                head[-1].bias.zero_()

    def forward(self, query: torch.Tensor, pe_now: torch.Tensor, feats: torch.Tensor | None = None,
                pe_feats: torch.Tensor | None = None) -> list[torch.Tensor]:
        # query, pe_now (B, W); feats, pe_feats (B, S, W) all cameras' tokens (None without SCA)
        B = query.shape[0]
        traj = self.coarse_head(query).view(B, self.horizon, 2)             # (B, T, 2) head units
        out = [traj * TRAJ_SCALE]
        q = query[:, None]                                                   # (B, 1, W)
        for layer, norm, head in zip(self.layers, self.norms, self.heads):
            # condition on the running trajectory (detached: each layer refines, DETR-style)
            q = q + self.traj_embed(traj.detach().flatten(1))[:, None]
            q = layer(q, feats, pe_q=pe_now[:, None], pe_k=pe_feats)
            traj = traj + head(norm(q[:, 0])).view(B, self.horizon, 2)
            out.append(traj * TRAJ_SCALE)
        return out
