"""Checkpoints: a folder per checkpoint, nothing pickled.

    CKPT/model.safetensors     the model's weights (safetensors: loading never runs code)
    CKPT/config.toml           the resolved RunConfig (model, data, train) the weights belong to
    CKPT/tokenizer/            the language model's tokenizer (save_pretrained), when it has one
    CKPT/provenance.json       format version, data files and their sha256, git commit, seed, steps, figures
    CKPT/train_state.safetensors + train_state.json   optimiser moments, streaming memory, progress
                                (only in training checkpoints, for --resume; a shipped model may drop them)

A damaged file, another format version or weights of another config raise CheckpointError with one line
naming the file and the defect (exit 2 at the CLI).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import tomllib
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from parkpilot.config import from_dict, to_dict
from parkpilot.errors import CheckpointError, ConfigError

FORMAT = "parkpilot-checkpoint"
FORMAT_VERSION = 1
MODEL_FILE, CONFIG_FILE, TOKENIZER_DIR, PROVENANCE_FILE = ("model.safetensors", "config.toml", "tokenizer",
                                                           "provenance.json")
STATE_TENSORS, STATE_JSON = "train_state.safetensors", "train_state.json"
# shipped models (learning/ship.py): int8 tensors carry a float32 NAME.__scale__ per row
SCHEME_KEY, SCALE_SUFFIX = "parkpilot.weights", ".__scale__"


def git_commit(path: Path | None = None) -> str:
    """The commit the code was at (with '+dirty' when the work tree had changes); '' outside git."""
    cwd = str(path or Path(__file__).resolve().parent)
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True,
                              timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return f"{head}+dirty" if head and dirty else head


def save_checkpoint(folder: str | Path, *, model: torch.nn.Module, run_config: Any, tokenizer=None,
                    provenance: dict | None = None, train_state: dict | None = None,
                    state_tensors: dict[str, torch.Tensor] | None = None) -> Path:
    """Write a checkpoint folder atomically: into FOLDER.tmp, then swapped into place, so a kill during
    the save leaves the previous checkpoint intact."""
    folder = Path(folder)
    tmp = folder.with_name(folder.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    weights = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    save_file(_untie(weights), str(tmp / MODEL_FILE))
    import tomli_w
    (tmp / CONFIG_FILE).write_text(tomli_w.dumps(to_dict(run_config)))
    if tokenizer is not None:
        tokenizer.save_pretrained(str(tmp / TOKENIZER_DIR))
    prov = {"format": FORMAT, "format_version": FORMAT_VERSION, **(provenance or {})}
    (tmp / PROVENANCE_FILE).write_text(json.dumps(prov, indent=2, sort_keys=True))
    if train_state is not None:
        (tmp / STATE_JSON).write_text(json.dumps(train_state, indent=2, sort_keys=True))
        save_file({k: v.detach().to("cpu").contiguous() for k, v in (state_tensors or {}).items()},
                  str(tmp / STATE_TENSORS))
    old = folder.with_name(folder.name + ".old")
    if old.exists():
        shutil.rmtree(old)
    if folder.exists():
        folder.rename(old)
    tmp.rename(folder)
    if old.exists():
        shutil.rmtree(old)
    return folder


def _untie(weights: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """safetensors refuses tensors that share memory (tied embeddings): store each one on its own."""
    seen: dict[int, str] = {}
    out = {}
    for k, v in weights.items():
        ptr = v.untyped_storage().data_ptr() if v.numel() else -1
        out[k] = v.clone() if ptr in seen else v
        seen.setdefault(ptr, k)
    return out


def read_provenance(folder: str | Path) -> dict:
    folder = Path(folder)
    path = folder / PROVENANCE_FILE
    if not folder.is_dir():
        raise CheckpointError("not a checkpoint folder (expected a directory with model.safetensors, "
                              "config.toml, provenance.json)", source=str(folder))
    try:
        prov = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError("missing provenance.json", source=str(folder)) from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise CheckpointError("provenance.json is not valid JSON", source=str(path)) from None
    if not isinstance(prov, dict) or prov.get("format") != FORMAT:
        raise CheckpointError(f"not a parkpilot checkpoint (format {prov.get('format')!r})"
                              if isinstance(prov, dict) else "not a parkpilot checkpoint", source=str(path))
    version = prov.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint format version {version!r}; this parkpilot reads version "
                              f"{FORMAT_VERSION}", source=str(path))
    return prov


def read_run_config(folder: str | Path, cls):
    path = Path(folder) / CONFIG_FILE
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError("missing config.toml", source=str(folder)) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"config.toml is not valid TOML ({exc})", source=str(path)) from None
    try:
        return from_dict(cls, data, source=str(path))
    except ConfigError as exc:
        raise CheckpointError(f"config does not match this parkpilot: {exc.message}", source=str(path),
                              field=exc.field) from None


def load_tokenizer(folder: str | Path):
    path = Path(folder) / TOKENIZER_DIR
    if not path.is_dir():
        return None
    from transformers import AutoTokenizer
    try:
        return AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"tokenizer cannot be loaded ({str(exc).splitlines()[0][:120]})",
                              source=str(path)) from None


def load_weights(folder: str | Path, model: torch.nn.Module, *, map_location: str = "cpu") -> None:
    """Load model.safetensors into `model` strictly; any missing, unexpected or mis-shaped tensor is a
    one-line CheckpointError (a checkpoint of another config)."""
    path = Path(folder) / MODEL_FILE
    state = dequantize(load_tensors(path, map_location))
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        what = f"missing {missing[0]!r}" if missing else f"unexpected {unexpected[0]!r}"
        raise CheckpointError(f"weights do not match the config ({len(missing)} missing, {len(unexpected)} "
                              f"unexpected tensors; first {what})", source=str(path))
    for k, v in own.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(f"weights do not match the config: {k} has shape {tuple(state[k].shape)}, "
                                  f"the model expects {tuple(v.shape)}", source=str(path))
        if not torch.isfinite(state[k]).all() and state[k].is_floating_point():
            raise CheckpointError(f"tensor {k} holds NaN or inf", source=str(path))
    model.load_state_dict(state, strict=True)


def load_matching_weights(folder: str | Path, model: torch.nn.Module, *, map_location: str = "cpu"
                          ) -> tuple[list[str], list[str]]:
    """A warm start across configs: load each tensor of the checkpoint whose name and shape `model` has
    (e.g. everything but the vision of a no-cameras model into a camera model); the rest of `model` keeps
    its fresh initialisation. -> (names loaded, names left fresh). One-line CheckpointError when no tensor
    fits or one that fits holds NaN or inf."""
    path = Path(folder) / MODEL_FILE
    state = dequantize(load_tensors(path, map_location))
    own = model.state_dict()
    take = {k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    if not take:
        raise CheckpointError("no tensor of this checkpoint fits the model (another architecture?)", source=str(path))
    bad = next((k for k, v in take.items() if v.is_floating_point() and not torch.isfinite(v).all()), None)
    if bad is not None:
        raise CheckpointError(f"tensor {bad} holds NaN or inf", source=str(path))
    model.load_state_dict(take, strict=False)
    return sorted(take), sorted(k for k in own if k not in take)


def load_train_state(folder: str | Path) -> tuple[dict, dict[str, torch.Tensor]]:
    folder = Path(folder)
    try:
        state = json.loads((folder / STATE_JSON).read_text())
    except FileNotFoundError:
        raise CheckpointError("no training state here (a shipped model cannot be resumed)",
                              source=str(folder)) from None
    except json.JSONDecodeError:
        raise CheckpointError("train_state.json is not valid JSON", source=str(folder)) from None
    return state, load_tensors(folder / STATE_TENSORS, "cpu")


def load_tensors(path: Path, map_location: str = "cpu") -> dict[str, torch.Tensor]:
    try:
        return load_file(str(path), device=map_location)
    except FileNotFoundError:
        raise CheckpointError(f"missing {path.name}", source=str(path.parent)) from None
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"damaged or not a safetensors file ({str(exc).splitlines()[0][:100]})",
                              source=str(path)) from None


def dequantize(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Float32 weights from a shipped file's tensors (any scheme; a plain checkpoint passes through)."""
    out = {}
    for name, t in tensors.items():
        if name.endswith(SCALE_SUFFIX):
            continue
        scale = tensors.get(name + SCALE_SUFFIX)
        if scale is not None:
            t = (t.float().reshape(t.shape[0], -1) * scale.float()[:, None]).reshape(t.shape)
        elif t.dtype == torch.float16:
            t = t.float()
        out[name] = t
    return out
