"""Training throughput of a run config on real recordings, and the dataset's random-access rate.

    .venv/bin/python benchmarks/train_speed.py --data recordings/expert [--config configs/cpu.toml] [--steps 30]

Figures: `train_samples_per_s` (optimiser steps on batches from the DataLoader, as `parkpilot train` runs
them, after a warm-up), `compute_samples_per_s` (the same steps on one batch held in memory: the model
alone), `random_access_samples_per_s` (dataset[i] for random i: JPEG decoding included) with 0 workers and
`loader_samples_per_s` through a DataLoader with the config's workers. The loader is not what limits
training when loader_samples_per_s >> train_samples_per_s. Last line: JSON (benchmarks/results/train_speed.json).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _common import ROOT, emit

from parkpilot.learning.data import describe
from parkpilot.learning.data.dataset import ClipBatchSampler, ParkingDataset, collate
from parkpilot.learning.model.language import train_tokenizer
from parkpilot.learning.model.parking_transformer import ParkingTransformer
from parkpilot.learning.run_config import load_run_config
from parkpilot.learning.train import ClipObjective, _detach, _param_groups, _worker_init
from parkpilot.learning.batching import to_device


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", nargs="+", required=True)
    ap.add_argument("--config", default=str(ROOT / "configs" / "cpu.toml"))
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--random-samples", type=int, default=400)
    args = ap.parse_args()
    run = load_run_config(args.config)
    tc = run.train
    torch.set_num_threads(tc.threads or torch.get_num_threads())
    torch.manual_seed(0)
    t0 = time.perf_counter()
    ds = ParkingDataset(args.data, run.data, split="train", images=run.model.use_cameras)
    index_s = time.perf_counter() - t0
    print(f"dataset: {len(ds)} frames in {len(ds.episodes())} episodes (opened in {index_s:.1f} s)")

    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(ds), args.random_samples)
    t0 = time.perf_counter()
    for i in idx:
        ds[int(i)]
    random_rate = len(idx) / (time.perf_counter() - t0)

    sampler = ClipBatchSampler(ds, streams=tc.batch_streams, clip_len=tc.clip_len, frame_stride=tc.frame_stride,
                               shuffle=True, seed=0, drop_last=True)
    batches = list(sampler)[: args.steps + args.warmup]
    if len(batches) <= args.warmup:
        # too few training episodes for this many streams: say so instead of timing nothing
        raise SystemExit(f"train_speed: the data gives {len(batches)} batches of {tc.batch_streams} streams, "
                         f"fewer than --warmup {args.warmup} + 1; give more episodes (--data) or fewer streams")
    loader_kw = dict(batch_sampler=batches, collate_fn=collate, num_workers=tc.workers,
                     worker_init_fn=_worker_init)
    t0 = time.perf_counter()
    n = 0
    for b in torch.utils.data.DataLoader(ds, **loader_kw):
        n += len(b["valid"])
    loader_rate = n / (time.perf_counter() - t0)

    tok = train_tokenizer([describe.PROMPT] + ds.answer_texts(), tc.tokenizer_vocab) if run.model.use_language else None
    model = ParkingTransformer(run.model, tok)
    objective = ClipObjective(model, tc.lambda_reg)
    opt = torch.optim.AdamW(_param_groups(model, tc.weight_decay), lr=tc.lr)
    memory = model.new_memory(tc.batch_streams, "cpu")

    def step(batch):
        nonlocal memory
        memory = _detach(memory)
        loss, _, memory = objective(batch, memory, tc.batch_streams, tc.clip_len)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        opt.step()
        return int((batch["valid"] > 0.5).sum())

    count, t_start = 0, None
    for k, b in enumerate(torch.utils.data.DataLoader(ds, **loader_kw)):
        if k == args.warmup:
            t_start, count = time.perf_counter(), 0
        count += step(to_device(b, "cpu"))
    train_rate = count / (time.perf_counter() - t_start)
    held = next(iter(torch.utils.data.DataLoader(ds, **{**loader_kw, "batch_sampler": batches[:1]})))
    t0, count = time.perf_counter(), 0
    for _ in range(max(5, args.steps // 3)):
        count += step(held)
    compute_rate = count / (time.perf_counter() - t0)
    print(f"training: {train_rate:.1f} samples/s from the loader, {compute_rate:.1f} samples/s model alone "
          f"(batch {tc.batch_streams} streams x {tc.clip_len} frames, {torch.get_num_threads()} threads)")
    print(f"dataset: random access {random_rate:.0f} samples/s (0 workers), DataLoader {loader_rate:.0f} "
          f"samples/s ({tc.workers} workers)")
    emit("train_speed", {"train_samples_per_s": train_rate, "compute_samples_per_s": compute_rate,
                         "random_access_samples_per_s": random_rate, "loader_samples_per_s": loader_rate,
                         "batch": tc.batch_streams * tc.clip_len, "workers": tc.workers,
                         "threads": torch.get_num_threads(), "frames": len(ds), "open_s": index_s})


if __name__ == "__main__":
    main()
