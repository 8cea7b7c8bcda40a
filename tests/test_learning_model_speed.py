"""Speed figures of the expected CPU configuration (ModelConfig.cpu(), 4 cameras 160x120), printed, never
asserted: a training forward+backward at batch 8 and a batch-1 planning step. Run with -s to see them;
the thread count is PARKPILOT_BENCH_THREADS (default 2). Marked slow (a measurement, not a check; ~10 s
on an idle machine, much longer beside a training run): `pytest -m slow -s tests/test_learning_model_speed.py`."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest
import torch

from parkpilot.camera_geometry import camera_to_ego
from parkpilot.learning.losses import total_loss
from parkpilot.learning.model import ModelConfig, ParkingTransformer, train_tokenizer
from parkpilot.learning.model.synthetic import synthetic_batch
from parkpilot.sim.camera_rig import default_rig

ANSWER = "lot: inside. congestion: medium. manoeuvre: reverse right. slot: 12 on the left, 4 m ahead."


@pytest.mark.slow
def test_cpu_config_speed_figures():
    torch.manual_seed(0)
    threads = int(os.environ.get("PARKPILOT_BENCH_THREADS", "2"))
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        rig = default_rig(160, 120)
        K, T = np.stack([c.K for c in rig]), np.stack([camera_to_ego(c) for c in rig])
        tok = train_tokenizer([ANSWER] * 10, vocab_size=384)
        model = ParkingTransformer(ModelConfig.cpu(), tok)
        params = sum(p.numel() for p in model.parameters()) / 1e6

        b8 = synthetic_batch(8, K, T, 120, 160)
        train_ms, train_cpu = [], []
        for _ in range(3):
            t, c = time.perf_counter(), time.process_time()
            out, _ = model(b8, model.new_memory(8), answers=[ANSWER] * 8)
            loss, _ = total_loss(out, b8["target"], b8["valid"])
            loss.backward()
            train_ms.append(1000 * (time.perf_counter() - t))
            train_cpu.append(1000 * (time.process_time() - c))
            model.zero_grad(set_to_none=True)

        model.eval()
        b1 = synthetic_batch(1, K, T, 120, 160)
        mem = model.new_memory(1)
        step_ms, step_cpu = [], []
        with torch.inference_mode():
            for _ in range(20):
                t, c = time.perf_counter(), time.process_time()
                out, mem = model(b1, mem)
                step_ms.append(1000 * (time.perf_counter() - t))
                step_cpu.append(1000 * (time.process_time() - c))
        assert torch.isfinite(out["trajectory"]).all()
        print(f"\n[speed] ModelConfig.cpu(): {params:.2f} M parameters, {threads} threads")
        # wall time suffers from other processes on the machine; CPU time (all threads) does much less
        print(f"[speed] train fwd+bwd batch 8: wall {min(train_ms):.0f} ms (best of 3), "
              f"CPU {min(train_cpu):.0f} ms")
        print(f"[speed] planning step batch 1: wall median {np.median(step_ms[5:]):.1f} ms, best {min(step_ms):.1f} "
              f"ms, CPU median {np.median(step_cpu[5:]):.1f} ms; wall steps 5-9 {np.median(step_ms[5:10]):.1f} ms "
              f"vs 15-19 {np.median(step_ms[15:]):.1f} ms (constant cost per step)")
    finally:
        torch.set_num_threads(old)
