"""Plots of a training run and of open-loop predictions (matplotlib, headless)."""
from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _read(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _col(rows: list[dict], key: str) -> list[float]:
    return [float(r[key]) if r.get(key) not in (None, "") else float("nan") for r in rows]


def plot_training_curves(train_csv: Path, val_csv: Path, out_png: Path) -> Path:
    train, val = _read(Path(train_csv)), _read(Path(val_csv))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    steps = _col(train, "step")
    for key in ("loss", "l_reg", "l_ce"):
        axes[0].plot(steps, _col(train, key), label=key, lw=0.8)
    axes[0].set_yscale("log")
    axes[0].set_title("training loss")
    axes[1].plot(steps, _col(train, "l2"), lw=0.8, label="train L2 (final stage)")
    if val:
        vs = _col(val, "step")
        for split in ("all", "short", "long", "near_parked"):
            axes[1].plot(vs, _col(val, f"{split}_l2"), marker="o", label=f"val L2 {split}")
    axes[1].set_yscale("log")
    axes[1].set_ylabel("m")
    axes[1].set_title("L2")
    if val:
        for key in [k for k in val[0] if k.startswith("desc_") and k != "desc_samples"]:
            axes[2].plot(_col(val, "step"), _col(val, key), marker="o", label=key[5:])
    axes[2].set_title("scene-description accuracy (val)")
    axes[2].set_ylim(0, 1.02)
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)


def plot_trajectories(examples: list, out_png: Path, title: str = "predicted vs true") -> Path:
    """examples: (pred (30,2), true (30,2), meta dict) in the ego frame (x forward, y left)."""
    n = max(1, len(examples))
    cols = min(3, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4 * rows), squeeze=False)
    for ax, (pred, true, meta) in zip(axes.flat, examples):
        # plotted with x forward pointing up, y left pointing left, as a driver sees it
        ax.plot(-true[:, 1], true[:, 0], "g.-", label="true")
        ax.plot(-pred[:, 1], pred[:, 0], "r.-", label="predicted")
        ax.plot([0], [0], "ks", label="ego (rear axle)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_title(f"episode {meta.get('episode')} frame {meta.get('frame')}", fontsize=9)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(examples):]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)
