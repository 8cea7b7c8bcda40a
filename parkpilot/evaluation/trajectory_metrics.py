"""Open-loop trajectory metrics as the ParkingTransformer paper defines them (section Quantitative
Experiments, eq. 7-9), vectorised over a batch of predictions.

- L2: the mean Euclidean distance between corresponding points of the predicted and the true trajectory.
- Hausdorff: the larger of the two directed Hausdorff distances (the maximum over one trajectory's points
  of the distance to the nearest point of the other).
- Fourier descriptor difference: each trajectory is read as a complex signal z(n) = x(n) + j*y(n); the
  descriptors are the magnitudes |DFT(z)|(k); the difference is the Euclidean norm of the descriptor
  difference over the first K coefficients (all N by default).

Inputs are (B, N, 2) or (N, 2) arrays in metres; each function returns (B,) (or a float for one pair).
"""
from __future__ import annotations

import numpy as np


def _pair(pred, true) -> tuple[np.ndarray, np.ndarray, bool]:
    p, g = np.asarray(pred, dtype=float), np.asarray(true, dtype=float)
    single = p.ndim == 2
    if single:
        p, g = p[None], g[None]
    if p.shape != g.shape or p.ndim != 3 or p.shape[-1] != 2:
        raise ValueError(f"expected matching (B, N, 2) trajectories, got {p.shape} and {g.shape}")
    return p, g, single


def _out(values: np.ndarray, single: bool):
    return float(values[0]) if single else values


def l2_distance(pred, true):
    p, g, single = _pair(pred, true)
    return _out(np.linalg.norm(p - g, axis=-1).mean(axis=-1), single)


def hausdorff_distance(pred, true):
    p, g, single = _pair(pred, true)
    d = np.linalg.norm(p[:, :, None, :] - g[:, None, :, :], axis=-1)     # (B, N, N) all point pairs
    return _out(np.maximum(d.min(axis=2).max(axis=1), d.min(axis=1).max(axis=1)), single)


def fourier_difference(pred, true, k: int | None = None):
    p, g, single = _pair(pred, true)
    fp = np.abs(np.fft.fft(p[..., 0] + 1j * p[..., 1], axis=-1))
    fg = np.abs(np.fft.fft(g[..., 0] + 1j * g[..., 1], axis=-1))
    k = fp.shape[-1] if k is None else int(k)
    return _out(np.sqrt(((fp[:, :k] - fg[:, :k]) ** 2).sum(axis=-1)), single)


def trajectory_metrics(pred, true) -> dict[str, np.ndarray]:
    """All three per sample: {'l2': (B,), 'hausdorff': (B,), 'fourier': (B,)}."""
    p, g, _ = _pair(pred, true)
    return {"l2": l2_distance(p, g), "hausdorff": hausdorff_distance(p, g), "fourier": fourier_difference(p, g)}
