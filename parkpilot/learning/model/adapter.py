"""Q-Former-style visual adapter (paper fig. 5): `queries` learned queries per camera attend, through
`layers` cross-attention (+ FFN) layers, to THAT camera's image features with the 3D position encoding on
the keys; the result is projected to the language model's width.

    feats (B, N, P, W), pe (B, N, P, W) -> tokens (B, N*Q, W_out)
"""
from __future__ import annotations

import torch
from torch import nn

from parkpilot.learning.model.config import AdapterConfig
from parkpilot.learning.model.layers import CrossAttentionBlock


class VisualAdapter(nn.Module):
    def __init__(self, cfg: AdapterConfig, width: int, cameras: int, out_width: int, dropout: float):
        super().__init__()
        self.cfg = cfg
        self.queries = nn.Parameter(torch.randn(cameras, cfg.queries, width) * 0.02)     # (N, Q, W)
        self.blocks = nn.ModuleList(CrossAttentionBlock(width, cfg.heads, 4 * width, dropout)
                                    for _ in range(cfg.layers))
        self.ln = nn.LayerNorm(width)
        self.proj = nn.Linear(width, out_width)

    def forward(self, feats: torch.Tensor, pe: torch.Tensor) -> torch.Tensor:
        B, N, P, W = feats.shape
        q = self.queries[None].expand(B, -1, -1, -1).reshape(B * N, -1, W)   # (B*N, Q, W): one stream per camera
        mem = feats.reshape(B * N, P, W)
        pe = pe.reshape(B * N, P, W)
        for block in self.blocks:
            q = block(q, mem, pe_k=pe)
        return self.proj(self.ln(q)).reshape(B, N * self.cfg.queries, -1)   # (B, N*Q, W_out)
