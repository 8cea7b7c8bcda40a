"""What a trained checkpoint's plans depend on (the "copycat" probe of behaviour cloning): validation
frames streamed as the planner sees them, each planned three times from the same memory: as recorded,
with another stream's target slot as the goal, and with the past trajectory hidden (zeros).

    .venv/bin/python benchmarks/goal_sensitivity.py --model runs/cpu_v2/best --data DATA [--episodes 8]

Figures: `l2_true` (open-loop L2 against the labels), `d_goal_swap_m` (mean distance between the plans for
the real goal and for another slot's), `l2_goal_swap`, `d_past_hidden_m`, `l2_past_hidden`. A planner that
seeks its goal moves metres when the goal does; one that extrapolates its own past barely moves with the
goal and falls apart without the past. Last line: JSON (also benchmarks/results/goal_sensitivity.json).
"""
from __future__ import annotations

import argparse

import numpy as np
import torch
from _common import emit

from parkpilot.learning import checkpoint as ckpt
from parkpilot.learning.batching import frame_slice
from parkpilot.learning.data.dataset import ClipBatchSampler, ParkingDataset, collate
from parkpilot.learning.planner import Planner
from parkpilot.learning.run_config import RunConfig


def _l2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a - b, axis=-1).mean(-1)


def probe(model_dir: str, data: list[str], episodes: int, streams: int = 4, clip_len: int = 16,
          frame_stride: int = 5) -> dict:
    model = Planner.load(model_dir).model.eval()
    cfg = ckpt.read_run_config(model_dir, RunConfig)
    ds = ParkingDataset(data, cfg.data, split="val", progress=False, images=cfg.model.use_cameras)
    n_eps = min(episodes, len(ds.episodes()))
    sampler = ClipBatchSampler(ds, streams=streams, clip_len=clip_len, frame_stride=frame_stride, shuffle=False,
                               seed=0, drop_last=True, episodes=list(range(n_eps)), random_offset=False)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, collate_fn=collate)
    memory = model.new_memory(streams, "cpu")
    got: dict[str, list] = {k: [] for k in ("l2_true", "l2_goal_swap", "d_goal_swap_m", "l2_past_hidden",
                                            "d_past_hidden_m")}
    with torch.no_grad():
        for batch in loader:
            for k in range(clip_len):
                fb = frame_slice(batch, streams, clip_len, k)
                if k == 0:
                    memory = model.reset_memory(memory, fb["first"])
                out, next_memory = model(fb, memory, answers=None)
                swap = dict(fb, goal=fb["goal"].roll(1, 0))        # the slot another stream is driving to
                hidden = dict(fb, past=torch.zeros_like(fb["past"]))
                p = out["trajectory"].numpy()
                pg = model(swap, memory, answers=None)[0]["trajectory"].numpy()
                pq = model(hidden, memory, answers=None)[0]["trajectory"].numpy()
                t, v = fb["target"].numpy(), fb["valid"].numpy() > 0.5
                for key, val in (("l2_true", _l2(p, t)), ("l2_goal_swap", _l2(pg, t)), ("d_goal_swap_m", _l2(p, pg)),
                                 ("l2_past_hidden", _l2(pq, t)), ("d_past_hidden_m", _l2(p, pq))):
                    got[key].extend(val[v].tolist())
                memory = next_memory
    return {k: round(float(np.mean(v)), 3) for k, v in got.items()} | {"frames": len(got["l2_true"]),
                                                                        "episodes": n_eps, "model": model_dir}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="checkpoint folder")
    ap.add_argument("--data", nargs="+", required=True, help="the recordings it was trained on (val split used)")
    ap.add_argument("--episodes", type=int, default=8, help="validation episodes to stream")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    emit("goal_sensitivity", probe(a.model, a.data, a.episodes))


if __name__ == "__main__":
    main()
