"""Open-loop evaluation: stream whole episodes through the model exactly as the planner does (memory
carried from frame to frame, reset per episode), and score every frame's predicted trajectory against its
label with the paper's metrics (L2, Hausdorff, Fourier descriptor difference), split by episode range
(short / long) and for frames near parked cars; the scene description is generated for every n-th frame
and scored per field. Used for validation during training and by `parkpilot evaluate-open-loop`."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from parkpilot.evaluation.trajectory_metrics import trajectory_metrics
from parkpilot.learning.data import describe
from parkpilot.learning.data.dataset import ClipBatchSampler, collate
from parkpilot.learning.batching import frame_slice, to_device

SPLITS = ("all", "short", "long", "near_parked")


@dataclass
class OpenLoopResult:
    metrics: dict                                   # split -> {"l2", "hausdorff", "fourier", "samples"}
    description: dict                               # field -> accuracy, plus "samples"
    examples: list = field(default_factory=list)    # a few (pred, true, meta) for plots

    def to_dict(self) -> dict:
        return {"metrics": self.metrics, "description": self.description}


@torch.no_grad()
def evaluate_open_loop(model, dataset, *, frame_stride: int = 1, episodes: list[int] | None = None,
                       describe_every: int = 25, streams: int = 8, clip_len: int = 16, device="cpu",
                       keep_examples: int = 6, progress=None, workers: int = 0) -> OpenLoopResult:
    """`episodes`: indices into dataset.episodes() (None: all). Every frame the stream feeds (every
    `frame_stride`-th, from frame 0) is scored."""
    was_training = model.training
    model.eval()
    sampler = ClipBatchSampler(dataset, streams=streams, clip_len=clip_len, frame_stride=frame_stride,
                               shuffle=False, seed=0, drop_last=False, episodes=episodes, random_offset=False)
    loader = torch.utils.data.DataLoader(dataset, batch_sampler=sampler, collate_fn=collate,
                                         num_workers=workers)
    per: dict[str, list] = {k: [] for k in ("l2", "hausdorff", "fourier", "long", "near")}
    texts: list[str] = []
    truths: list[str] = []
    examples: list = []
    memory = model.new_memory(streams, device)
    frame_counter = 0
    try:
        for batch in loader:
            batch = to_device(batch, device)
            n_streams = len(batch["valid"]) // clip_len
            if n_streams != streams:           # the last batch may hold fewer streams
                memory = model.new_memory(n_streams, device) if frame_counter == 0 else memory
            for l in range(clip_len):
                fb = frame_slice(batch, n_streams, clip_len, l)
                if l == 0:
                    memory = model.reset_memory(memory, fb["first"])
                out, memory = model(fb, memory, answers=None)
                valid = fb["valid"].cpu().numpy() > 0.5
                if not valid.any():
                    continue
                pred = out["trajectory"].float().cpu().numpy()[valid]
                true = fb["target"].float().cpu().numpy()[valid]
                m = trajectory_metrics(pred, true)
                for k in ("l2", "hausdorff", "fourier"):
                    per[k].append(m[k])
                per["long"].append(fb["range_long"].cpu().numpy()[valid])
                per["near"].append(fb["near_parked"].cpu().numpy()[valid])
                if len(examples) < keep_examples and frame_counter % 37 == 0:
                    examples.append((pred[0], true[0], {"episode": int(fb["episode"][valid][0]),
                                                        "frame": int(fb["frame"][valid][0])}))
                if describe_every and frame_counter % describe_every == 0 and model.has_language:
                    answers = [a for a, v in zip(fb["answer"], valid) if v]
                    generated = model.describe(fb, memory)
                    texts.extend(g for g, v in zip(generated, valid) if v)
                    truths.extend(answers)
                frame_counter += 1
            if progress is not None:
                progress.update(int((batch["valid"] > 0.5).sum()))
    finally:
        model.train(was_training)
    return OpenLoopResult(_summarise(per), _describe_scores(texts, truths), examples)


def _summarise(per: dict[str, list]) -> dict:
    if not per["l2"]:
        return {s: {"samples": 0} for s in SPLITS}
    cat = {k: np.concatenate(v) for k, v in per.items()}
    masks = {"all": np.ones_like(cat["long"], dtype=bool), "short": ~cat["long"].astype(bool),
             "long": cat["long"].astype(bool), "near_parked": cat["near"].astype(bool)}
    out = {}
    for split, mask in masks.items():
        n = int(mask.sum())
        out[split] = {"samples": n, **({k: float(cat[k][mask].mean()) for k in ("l2", "hausdorff", "fourier")}
                                       if n else {})}
    return out


def _describe_scores(texts: list[str], truths: list[str]) -> dict:
    if not texts:
        return {"samples": 0}
    scores = describe.field_accuracy(texts, [describe.parse_answer(t) for t in truths])
    # per field, plus "all" (every field right); the count is "samples"
    return {"samples": len(texts), **{k: float(v) for k, v in scores.items() if k != "n"}}
