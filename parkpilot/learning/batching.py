"""Batches of clips: the sampler emits B streams x L frames, stream-major (stream 0's L frames, then
stream 1's, ...); the model runs frame by frame, so the training loop and the evaluator take frame l of
every stream with `frame_slice`."""
from __future__ import annotations

import torch


def to_device(batch: dict, device) -> dict:
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def frame_slice(batch: dict, streams: int, clip_len: int, l: int) -> dict:
    """Frame l of every stream: tensors (B*L, ...) -> (B, ...); lists (answers) likewise."""
    out = {}
    for k, v in batch.items():
        if isinstance(v, torch.Tensor):
            out[k] = v.view(streams, clip_len, *v.shape[1:])[:, l]
        elif isinstance(v, list):
            out[k] = v[l::clip_len][:streams] if len(v) == streams * clip_len else v
        else:
            out[k] = v
    return out
