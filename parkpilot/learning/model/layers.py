"""Small building blocks shared by the adapter, the temporal/sensor cross-attention and the decoder."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def mlp(dims: list[int], *, act=nn.GELU, final_act: bool = False) -> nn.Sequential:
    """Linear layers of the given widths with an activation between them."""
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or final_act:
            layers.append(act())
    return nn.Sequential(*layers)


class CrossAttention(nn.Module):
    """Multi-head attention with separate query / key / value inputs (positional terms are added by the
    caller, DETR style: Q = x + pe_q, K = mem + pe_k, V = mem). `valid` (B, S) masks keys; a row whose
    keys are all invalid gets a zero output (instead of NaN)."""

    def __init__(self, width: int, heads: int, dropout: float = 0.0, kv_width: int | None = None):
        super().__init__()
        kv_width = kv_width or width
        self.heads = heads
        self.q = nn.Linear(width, width)
        self.k = nn.Linear(kv_width, width)
        self.v = nn.Linear(kv_width, width)
        self.o = nn.Linear(width, width)
        self.dropout = dropout

    def forward(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
                valid: torch.Tensor | None = None) -> torch.Tensor:
        # q (B, T, W); k, v (B, S, Wkv); valid (B, S) bool
        B, T, W = q.shape
        S = k.shape[1]
        h = self.heads
        q = self.q(q).view(B, T, h, W // h).transpose(1, 2)         # (B, h, T, W/h)
        k = self.k(k).view(B, S, h, W // h).transpose(1, 2)         # (B, h, S, W/h)
        v = self.v(v).view(B, S, h, W // h).transpose(1, 2)
        mask = None
        any_valid = None
        if valid is not None:
            any_valid = valid.any(dim=1)                              # (B,)
            keep = valid | ~any_valid[:, None]                        # all-invalid rows: attend all, zeroed below
            mask = keep[:, None, None, :]                             # (B, 1, 1, S) True = attend
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask,
                                           dropout_p=self.dropout if self.training else 0.0)
        y = self.o(y.transpose(1, 2).reshape(B, T, W))               # (B, T, W)
        if any_valid is not None:
            y = y * any_valid[:, None, None].to(y.dtype)
        return y


class FeedForward(nn.Module):
    def __init__(self, width: int, hidden: int, dropout: float = 0.0):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(hidden, width), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class CrossAttentionBlock(nn.Module):
    """Pre-norm block: x += CA(LN(x) + pe_q, LN(mem) + pe_k, LN(mem)); x += FFN(LN(x)).
    With `cross=False` it is the FFN alone (the no-SCA ablation)."""

    def __init__(self, width: int, heads: int, ffn: int, dropout: float, cross: bool = True):
        super().__init__()
        self.cross = cross
        if cross:
            self.ln_q = nn.LayerNorm(width)
            self.ln_kv = nn.LayerNorm(width)
            self.attn = CrossAttention(width, heads, dropout)
            self.drop = nn.Dropout(dropout)
        self.ln_f = nn.LayerNorm(width)
        self.ffn = FeedForward(width, ffn, dropout)

    def forward(self, x: torch.Tensor, mem: torch.Tensor | None = None, pe_q: torch.Tensor | float = 0.0,
                pe_k: torch.Tensor | float = 0.0, valid: torch.Tensor | None = None) -> torch.Tensor:
        # x (B, T, W); mem (B, S, W); pe_q broadcastable to x, pe_k to mem
        if self.cross:
            m = self.ln_kv(mem)
            x = x + self.drop(self.attn(self.ln_q(x) + pe_q, m + pe_k, m, valid))
        return x + self.ffn(self.ln_f(x))


def silence_new_cross_attention(model: nn.Module, fresh: set[str]) -> list[str]:
    """After a warm start: zero the output projection of every cross-attention that is new (its tensors
    in `fresh`) inside a block that was loaded (its feed-forward not in `fresh`), e.g. the sensor
    cross-attention a camera model adds to a no-cameras model's decoder. Such a branch adds straight
    onto a trained residual stream; started at zero it leaves the parent's plans as they were and grows
    from there (a zero-initialised residual, as ControlNet does), instead of shifting every plan by a
    random amount on the first step. Its input projections still learn: the output's gradient is not
    zero. -> the names of the blocks silenced."""
    silenced = []
    for name, block in model.named_modules():
        if not (isinstance(block, CrossAttentionBlock) and block.cross):
            continue
        prefix = f"{name}." if name else ""
        new = f"{prefix}attn.o.weight" in fresh and f"{prefix}attn.o.bias" in fresh
        trained = not any(f"{prefix}ffn.{k}" in fresh for k, _ in block.ffn.named_parameters())
        if new and trained:
            with torch.no_grad():
                block.attn.o.weight.zero_()
                block.attn.o.bias.zero_()
            silenced.append(name)
    return silenced
