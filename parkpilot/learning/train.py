"""Training the ParkingTransformer on recordings.

The memory is fed the way inference feeds it: each of the batch's streams walks whole episodes in order,
the streaming memory is carried from frame to frame and across clips (detached at clip boundaries, i.e.
truncated back-propagation), and reset when a stream starts a new episode. One optimiser step per batch of
clips. Runs on one process (CPU or GPU, whatever is present) or under `torchrun --nproc_per_node N` with
DistributedDataParallel (gloo on CPU, NCCL on GPUs); rank 0 writes logs and checkpoints.

Resumable: a checkpoint (weights, optimiser moments, streaming memory, sampler position, RNG seeds) is
written every `checkpoint_minutes` and at the end, so a kill loses at most that interval; `--resume`
continues from it on the same batch order.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from parkpilot.errors import CheckpointError, ConfigError
from parkpilot.learning import checkpoint as ckpt
from parkpilot.learning.batching import frame_slice, to_device
from parkpilot.learning.data.dataset import ClipBatchSampler, ParkingDataset, collate
from parkpilot.learning.evaluate import evaluate_open_loop
from parkpilot.learning.losses import total_loss
from parkpilot.learning.model.language import train_tokenizer
from parkpilot.learning.model.layers import silence_new_cross_attention
from parkpilot.learning.model.parking_transformer import ParkingTransformer
from parkpilot.learning.run_config import RunConfig
from parkpilot.progress import progress_bar

LAST, BEST = "last", "best"


class ClipObjective(torch.nn.Module):
    """One clip through the model, frame by frame, as ONE module call: DDP needs exactly one forward per
    backward. Returns the clip's mean loss, its parts and the memory after the clip."""

    def __init__(self, model: ParkingTransformer, lambda_reg: float):
        super().__init__()
        self.model, self.lambda_reg = model, lambda_reg

    def forward(self, batch: dict, memory, streams: int, clip_len: int):
        loss = 0.0
        parts_sum: dict[str, float] = {}
        for l in range(clip_len):
            fb = frame_slice(batch, streams, clip_len, l)
            if l == 0:
                memory = self.model.reset_memory(memory, fb["first"])
            out, memory = self.model(fb, memory, answers=fb["answer"] if self.model.has_language else None)
            frame_loss, parts = total_loss(out, fb["target"], fb["valid"], lambda_reg=self.lambda_reg)
            loss = loss + frame_loss / clip_len
            for k, v in parts.items():
                parts_sum[k] = parts_sum.get(k, 0.0) + float(v) / clip_len
        return loss, parts_sum, memory


def _dist_info() -> tuple[int, int, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank() if dist.is_initialized() else 0
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local)
    return rank, world, torch.device("cpu")


def _param_groups(model: torch.nn.Module, weight_decay: float, slow: set[str] = frozenset(),
                  slow_scale: float = 1.0) -> list[dict]:
    """No weight decay on biases, norms and embeddings (AdamW practice). The parameters named in `slow`
    (a warm start's loaded tensors, when train.warm_start_lr_scale is not 1) get groups of their own that
    learn at lr x `slow_scale` ("lr_scale"); the plain run's two groups come first, always, as the
    optimiser states saved by earlier runs have them."""
    groups: dict[tuple[float, bool], dict] = {}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        plain = p.ndim < 2 or "norm" in name.lower() or "embed" in name.lower()
        key = (slow_scale if name in slow else 1.0, plain)
        groups.setdefault(key, {"params": [], "weight_decay": 0.0 if plain else weight_decay,
                                "lr_scale": key[0]})["params"].append(p)
    keys = [(1.0, False), (1.0, True)] + sorted(k for k in groups if k[0] != 1.0)
    return [groups.get(k) or {"params": [], "weight_decay": 0.0 if k[1] else weight_decay, "lr_scale": k[0]}
            for k in keys]


def lr_factor(step: int, elapsed_min: float, *, warmup: int, total_steps: int, planned_minutes: float,
              min_ratio: float) -> float:
    """Linear warm-up, then cosine decay to min_ratio. Progress is the larger of steps/total and (for a
    timed run) minutes/planned, so a run cut by --max-minutes still anneals."""
    if warmup and step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total_steps - warmup) if total_steps else 0.0
    if planned_minutes > 0:
        progress = max(progress, elapsed_min / planned_minutes)
    progress = min(1.0, max(0.0, progress))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _memory_tensors(memory) -> dict[str, torch.Tensor]:
    return {f"memory.{f.name}": getattr(memory, f.name) for f in dataclasses.fields(memory)
            if isinstance(getattr(memory, f.name), torch.Tensor)}


def _memory_from(memory, tensors: dict[str, torch.Tensor], device):
    values = {name[len("memory."):]: t.to(device) for name, t in tensors.items() if name.startswith("memory.")}
    return dataclasses.replace(memory, **values) if values else memory


def _detach(memory):
    """Truncate back-propagation at the clip boundary: the memory's values carry on, its graph does not."""
    return dataclasses.replace(memory, **{k[len("memory."):]: v.detach()
                                          for k, v in _memory_tensors(memory).items()})


def train(run: RunConfig, data: list[str], out: str | Path, *, resume: bool = False,
          max_minutes: float | None = None, llm: str | None = None, init_from: str | Path | None = None,
          label_source: str | None = None, warm_start: str | Path | None = None, progress: bool = True,
          log=print) -> dict:
    """Train; returns the figures of the last validation (also in provenance.json).

    `init_from`: a new run that starts from a checkpoint's weights (fine-tuning, a warm restart of the
    schedule, DAgger rounds): the model and data sections come from that checkpoint (the weights and
    labels must fit), the train section from `run`; the optimizer and schedule start afresh.
    `label_source`: overrides data.label_source (of `run`, or of the `init_from` checkpoint).
    `warm_start`: a new run of `run`'s own model that starts from the checkpoint's tensors it has by name
    and shape (checkpoint.load_matching_weights: a camera model from a no-cameras one), the rest fresh;
    the checkpoint's tokenizer, so the language model's embeddings fit."""
    rank, world, device = _dist_info()
    out = Path(out)
    last_dir = out / LAST
    init_dir = Path(init_from) if init_from else None
    warm_dir = Path(warm_start) if warm_start else None
    if warm_dir is not None and (resume or init_dir is not None or llm):
        raise ConfigError("--warm-start starts a new run of --config's model; drop --resume/--init-from/--llm",
                          field="--warm-start")
    if warm_dir is not None:
        ckpt.read_provenance(warm_dir)                       # a parkpilot checkpoint, or one line why not
    if resume and init_dir is not None:
        raise ConfigError("--resume continues a run; --init-from starts a new one: give one", field="--init-from")
    if resume:
        if not (last_dir / ckpt.MODEL_FILE).exists():
            raise CheckpointError("nothing to resume: no checkpoint here", source=str(last_dir))
        cfg = ckpt.read_run_config(last_dir, RunConfig)
    else:
        if last_dir.exists():
            raise ConfigError("a run is already here; pass --resume to continue it or choose another --out",
                              source=str(out))
        cfg = run
        if init_dir is not None:
            if llm:
                raise ConfigError("--init-from takes the language model from the checkpoint; drop --llm",
                                  field="--llm")
            ckpt.read_provenance(init_dir)                   # a parkpilot checkpoint, or one line why not
            base = ckpt.read_run_config(init_dir, RunConfig)
            cfg = dataclasses.replace(cfg, model=base.model, data=base.data)
        if llm:
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(
                cfg.model, language=dataclasses.replace(cfg.model.language, pretrained=str(llm))))
        if label_source:
            cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, label_source=label_source))
    tc = cfg.train
    torch.manual_seed(tc.seed + rank)
    np.random.seed(tc.seed + rank)
    threads = tc.threads or max(1, (os.cpu_count() or 1) // world)
    torch.set_num_threads(threads)

    images = cfg.model.use_cameras             # a model without cameras decodes no JPEG
    train_set = ParkingDataset(data, cfg.data, split="train", progress=progress and rank == 0, images=images)
    val_set = ParkingDataset(data, cfg.data, split="val", progress=False, images=images)
    if len(train_set) == 0:
        raise ConfigError("no training frames in the given recordings", field="--data")

    weights_dir = last_dir if resume else init_dir        # None: a fresh model
    tokenizer = None
    if cfg.model.use_language:
        # a warm start keeps its checkpoint's tokenizer (the embeddings it loads are that vocabulary's)
        warm_tokenizer = ckpt.load_tokenizer(warm_dir) if warm_dir is not None else None
        if weights_dir is not None:
            tokenizer = ckpt.load_tokenizer(weights_dir)
        elif warm_tokenizer is not None:
            tokenizer = warm_tokenizer
        elif cfg.model.language.pretrained:
            tokenizer = None                 # the model loads the pretrained folder's own tokenizer
        else:
            tokenizer = train_tokenizer([cfg.model.language.prompt] + train_set.answer_texts(), tc.tokenizer_vocab)
    # from a checkpoint: the weights come from it, not from a pretrained folder or backbone file
    model = ParkingTransformer(cfg.model, tokenizer, load_pretrained=weights_dir is None).to(device)
    tokenizer = getattr(model, "tokenizer", tokenizer)
    # with --llm the model reads the pretrained folder's real sizes into model.cfg: the checkpoint keeps
    # those (and no folder path), so it loads anywhere without the folder
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(
        model.cfg, language=dataclasses.replace(model.cfg.language, pretrained="")))
    objective = ClipObjective(model, tc.lambda_reg)
    if world > 1:
        # some parameters sit out a step by design (TCA over an all-empty memory at episode starts)
        objective = torch.nn.parallel.DistributedDataParallel(
            objective, device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=True)

    sampler = ClipBatchSampler(train_set, streams=tc.batch_streams, clip_len=tc.clip_len,
                               frame_stride=tc.frame_stride, shuffle=True, seed=tc.seed, drop_last=True,
                               rank=rank, world_size=world)
    steps_per_epoch = len(sampler)
    if steps_per_epoch == 0:
        raise ConfigError(f"{len(train_set.episodes())} training episode(s) cannot fill "
                          f"{tc.batch_streams} stream(s) x {world} process(es) for one batch of "
                          f"{tc.clip_len}-frame clips; add recordings or lower train.batch_streams",
                          field="train.batch_streams")
    total_steps = tc.max_steps or tc.epochs * steps_per_epoch
    memory = model.new_memory(tc.batch_streams, device)
    state = {"step": 0, "epoch": 0, "batch_in_epoch": 0, "elapsed_s": 0.0, "best_val_l2": None,
             "samples": 0}
    if init_dir is not None:
        ckpt.load_weights(init_dir, model, map_location=str(device))
        parent = ckpt.read_provenance(init_dir)
        state["init_from"] = {"path": str(init_dir), "git_commit": parent.get("git_commit"),
                              "steps": parent.get("steps"), "samples": parent.get("samples"),
                              "train_minutes": parent.get("train_minutes")}
        log(f"starting from the weights of {init_dir} ({parent.get('steps')} steps)")
    if warm_dir is not None:
        loaded, fresh = ckpt.load_matching_weights(warm_dir, model, map_location=str(device))
        fresh_parts = sorted({k.split(".")[0] for k in fresh})
        silenced = silence_new_cross_attention(model, set(fresh))
        state["warm_start"] = {"path": str(warm_dir), "git_commit": ckpt.read_provenance(warm_dir).get("git_commit"),
                               "tensors_loaded": len(loaded), "tensors_fresh": len(fresh), "fresh": fresh_parts,
                               "silenced": silenced}
        log(f"warm start from {warm_dir}: {len(loaded)} tensors loaded, {len(fresh)} fresh "
            f"({', '.join(fresh_parts) or 'none'}); {len(silenced)} new cross-attention branch(es) start at zero")
        if tc.warm_start_lr_scale != 1.0:
            # the loaded parts were trained; at the fresh parts' learning rate the first steps, through
            # still-random image features, undo them (a camera model from a no-cameras one: train L2 from
            # 0.2 m to 0.5-0.7 m at lr 3e-4); kept in the state so that --resume builds the same groups
            state["slow_params"] = loaded
    saved = None
    if resume:
        ckpt.load_weights(last_dir, model, map_location=str(device))
        saved, tensors = ckpt.load_train_state(last_dir)
        state.update(saved.get("progress", {}))
    optimizer = torch.optim.AdamW(_param_groups(model, tc.weight_decay, set(state.get("slow_params", ())),
                                                tc.warm_start_lr_scale), lr=tc.lr)
    if saved is not None:
        _load_optimizer(optimizer, saved.get("optimizer", {}), tensors, device)
        if saved.get("world_size", 1) == world:
            memory = _memory_from(memory, {k[len(f"rank{rank}."):]: v for k, v in tensors.items()
                                           if k.startswith(f"rank{rank}.")}, device)
        log(f"resuming at step {state['step']} (epoch {state['epoch']}, batch {state['batch_in_epoch']})")

    data_files = [{"path": str(e["path"]), "sha256": e["sha256"], "split": split}
                  for split, ds in (("train", train_set), ("val", val_set)) for e in ds.episodes()]
    logger = _RunLog(out, enabled=rank == 0)
    logger.write_config(cfg)
    started = time.monotonic()
    base_elapsed = state["elapsed_s"]
    last_ckpt = last_val = time.monotonic()
    figures: dict = {}
    val_episodes = list(range(min(len(val_set.episodes()), tc.val_episodes)) if tc.val_episodes
                        else range(len(val_set.episodes())))

    def elapsed_min() -> float:
        return (base_elapsed + time.monotonic() - started) / 60.0

    def save(folder: str) -> None:
        if rank != 0:
            return
        state["elapsed_s"] = base_elapsed + time.monotonic() - started
        opt_json, opt_tensors = _optimizer_state(optimizer)
        mem_tensors = {f"rank{rank}.{k}": v for k, v in _memory_tensors(memory).items()}
        ckpt.save_checkpoint(out / folder, model=model, run_config=cfg, tokenizer=tokenizer,
                             provenance=_provenance(cfg, data_files, state, figures, world),
                             train_state={"progress": state, "optimizer": opt_json, "world_size": world},
                             state_tensors={**opt_tensors, **mem_tensors})

    def validate() -> None:
        nonlocal figures
        if rank != 0 or not len(val_set):
            return
        res = evaluate_open_loop(model, val_set, frame_stride=tc.frame_stride, episodes=val_episodes,
                                 describe_every=tc.describe_every, device=device)
        figures = {"step": state["step"], **res.to_dict()}
        logger.validation(state["step"], elapsed_min(), res)
        l2 = res.metrics["all"].get("l2")
        if l2 is not None and (state["best_val_l2"] is None or l2 < state["best_val_l2"]):
            state["best_val_l2"] = l2
            save(BEST)
        log(f"step {state['step']}: val L2 {l2 if l2 is None else round(l2, 3)} m "
            f"(short {res.metrics['short'].get('l2', float('nan')):.3f}, "
            f"long {res.metrics['long'].get('l2', float('nan')):.3f}), "
            f"description {res.description}")

    bar = progress_bar(total_steps, progress and rank == 0, unit="step", initial=state["step"])
    stop_reason = "done"
    window_t, window_n = time.monotonic(), 0
    try:
        while state["epoch"] < tc.epochs and (not tc.max_steps or state["step"] < tc.max_steps):
            sampler.set_epoch(state["epoch"])
            batches = list(sampler)[state["batch_in_epoch"]:]
            loader = torch.utils.data.DataLoader(train_set, batch_sampler=batches, collate_fn=collate,
                                                 num_workers=tc.workers, persistent_workers=False,
                                                 worker_init_fn=_worker_init, prefetch_factor=4 if tc.workers else None)
            for batch in loader:
                batch = to_device(batch, device)
                for g in optimizer.param_groups:
                    g["lr"] = tc.lr * g["lr_scale"] * lr_factor(state["step"], elapsed_min(), warmup=tc.warmup_steps,
                                                total_steps=total_steps, planned_minutes=tc.planned_minutes,
                                                min_ratio=tc.min_lr_ratio)
                memory = _detach(memory)
                loss, parts, memory = objective(batch, memory, tc.batch_streams, tc.clip_len)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"loss is {float(loss)} at step {state['step']}")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if tc.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
                optimizer.step()
                n = int((batch["valid"] > 0.5).sum()) * world
                state["step"] += 1
                state["batch_in_epoch"] += 1
                state["samples"] += n
                window_n += n
                now = time.monotonic()
                rate = window_n / max(1e-9, now - window_t)
                if now - window_t > 30:
                    window_t, window_n = now, 0
                logger.step(state, elapsed_min(), float(loss.detach()), parts, optimizer.param_groups[0]["lr"], rate)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{float(loss.detach()):.3f}", l2=f"{parts.get('l2', float('nan')):.2f}",
                                    sps=f"{rate:.1f}")
                if now - last_val > tc.val_minutes * 60:
                    validate()
                    last_val = time.monotonic()
                if time.monotonic() - last_ckpt > tc.checkpoint_minutes * 60:
                    save(LAST)
                    last_ckpt = time.monotonic()
                if tc.max_steps and state["step"] >= tc.max_steps:
                    stop_reason = "max_steps"
                    break
                timed_out = max_minutes is not None and (time.monotonic() - started) / 60.0 >= max_minutes
                if _any_rank(timed_out, world, device):       # every rank stops at the same step
                    stop_reason = "max_minutes"
                    break
            else:
                state["epoch"] += 1
                state["batch_in_epoch"] = 0
                continue
            break
    finally:
        if bar is not None:
            bar.close()
    validate()
    save(LAST)
    logger.plot()
    if rank == 0:
        log(f"stopped ({stop_reason}) after {state['step']} steps, {state['samples']} samples, "
            f"{elapsed_min():.1f} min; checkpoints in {out}")
    if dist.is_initialized():
        dist.barrier()
    return {"stop_reason": stop_reason, **state, "figures": figures}


def _any_rank(flag: bool, world: int, device) -> bool:
    """True on every rank when it is True on any (clocks differ between processes)."""
    if world == 1:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def _worker_init(_id: int) -> None:
    # each DataLoader worker decodes JPEGs on its own core: no nested thread pools fighting for 2 cores
    import cv2
    cv2.setNumThreads(0)
    torch.set_num_threads(1)


def _provenance(cfg: RunConfig, data_files: list, state: dict, figures: dict, world: int) -> dict:
    import platform
    return {"git_commit": ckpt.git_commit(), "seed": cfg.train.seed, "steps": state["step"],
            "epoch": state["epoch"], "samples": state["samples"], "train_minutes": state["elapsed_s"] / 60,
            "init_from": state.get("init_from"), "warm_start": state.get("warm_start"),
            "world_size": world, "data": data_files, "figures": figures, "torch": torch.__version__,
            "machine": platform.platform(), "cpu_count": os.cpu_count(),
            "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def _optimizer_state(optimizer: torch.optim.Optimizer) -> tuple[dict, dict[str, torch.Tensor]]:
    """AdamW state as JSON scalars + named tensors (safetensors), never a pickle."""
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if isinstance(v, torch.Tensor) and v.ndim > 0:
                tensors[f"opt.{pid}.{k}"] = v
            else:
                scalars[f"{pid}.{k}"] = float(v)
    groups = [{k: v for k, v in g.items() if k != "params"} | {"params": g["params"]} for g in sd["param_groups"]]
    return {"scalars": scalars, "param_groups": json.loads(json.dumps(groups, default=str))}, tensors


def _load_optimizer(optimizer, saved: dict, tensors: dict[str, torch.Tensor], device) -> None:
    if not saved:
        return
    state: dict[int, dict] = {}
    for name, t in tensors.items():
        if name.startswith("opt."):
            _, pid, key = name.split(".", 2)
            state.setdefault(int(pid), {})[key] = t.to(device)
    for name, v in saved.get("scalars", {}).items():
        pid, key = name.split(".", 1)
        state.setdefault(int(pid), {})[key] = torch.tensor(v)
    sd = optimizer.state_dict()
    if len(saved.get("param_groups", [])) != len(sd["param_groups"]):
        raise CheckpointError("optimiser state does not match the model")
    for g, s in zip(sd["param_groups"], saved["param_groups"]):
        for k in ("lr", "weight_decay"):
            if k in s:
                g[k] = s[k]
    optimizer.load_state_dict({"state": state, "param_groups": sd["param_groups"]})


class _RunLog:
    """CSV curves (train_log.csv, val_log.csv), a PNG of them, and TensorBoard when it is installed."""

    def __init__(self, out: Path, enabled: bool):
        self.out, self.enabled = out, enabled
        self.tb = None
        if not enabled:
            return
        out.mkdir(parents=True, exist_ok=True)
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.tb = SummaryWriter(str(out / "tensorboard"))
        except Exception:              # tensorboard is optional: CSV + PNG always exist
            self.tb = None

    def write_config(self, cfg) -> None:
        if self.enabled:
            from parkpilot.config import write_resolved
            write_resolved(cfg, self.out / "config.toml")

    def _append(self, name: str, row: dict) -> None:
        path = self.out / name
        new = not path.exists()
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)

    def step(self, state: dict, minutes: float, loss: float, parts: dict, lr: float, rate: float) -> None:
        if not self.enabled:
            return
        row = {"step": state["step"], "epoch": state["epoch"], "minutes": round(minutes, 3),
               "loss": loss, **{k: parts.get(k) for k in ("l_reg", "l_ce", "l2")}, "lr": lr,
               "samples_per_s": round(rate, 2)}
        self._append("train_log.csv", row)
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("step", "epoch") and v is not None:
                    self.tb.add_scalar(f"train/{k}", v, state["step"])

    def validation(self, step: int, minutes: float, res) -> None:
        if not self.enabled:
            return
        row = {"step": step, "minutes": round(minutes, 3)}
        for split, m in res.metrics.items():
            for k in ("l2", "hausdorff", "fourier"):
                row[f"{split}_{k}"] = m.get(k)
        for k, v in res.description.items():
            row[f"desc_{k}"] = v
        self._append("val_log.csv", row)
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("step",) and isinstance(v, float):
                    self.tb.add_scalar(f"val/{k}", v, step)

    def plot(self) -> None:
        if not self.enabled or not (self.out / "train_log.csv").exists():
            return
        from parkpilot.learning.plots import plot_training_curves
        plot_training_curves(self.out / "train_log.csv", self.out / "val_log.csv", self.out / "curves.png")
