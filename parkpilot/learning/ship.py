"""A checkpoint small enough to ship in the repository: weight-only int8 (or fp16), no training state.

    parkpilot ship runs/cpu/best --out models/parkpilot-cpu            # int8 (default), about 1/4 the size
    parkpilot ship runs/cpu/best --out models/parkpilot-cpu --weights fp16

int8 is symmetric and per output row (per output channel for convolutions, per row for linear layers and
embeddings): w ~= q * scale[row], q in [-127, 127]; the common weight-only scheme of deployed models, because
a row's weights share a range far better than a whole tensor's do. Small tensors (biases, norms, position
tables under MIN_QUANT_NUMEL values) stay float16 — they are a few kB and some are sensitive. The file stays
a plain safetensors file (int8 tensors plus a float32 `NAME.__scale__` per quantised one, and the scheme in
its metadata); `checkpoint.load_weights` dequantises to float32 on load, so the model that runs is the model
the figures are measured on: evaluate the shipped folder, not its source.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from parkpilot.errors import CheckpointError
from parkpilot.learning import checkpoint as ckpt

SCHEME_KEY, SCALE_SUFFIX = ckpt.SCHEME_KEY, ckpt.SCALE_SUFFIX
SCHEMES = ("int8", "fp16", "fp32")
MIN_QUANT_NUMEL = 4096


def quantize(state: dict[str, torch.Tensor], scheme: str) -> dict[str, torch.Tensor]:
    if scheme not in SCHEMES:
        raise ValueError(f"weights: expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    out: dict[str, torch.Tensor] = {}
    for name, w in state.items():
        w = w.detach().to("cpu")
        if not w.is_floating_point() or scheme == "fp32":
            out[name] = w.contiguous()
        elif scheme == "int8" and w.dim() >= 2 and w.numel() >= MIN_QUANT_NUMEL:
            rows = w.float().reshape(w.shape[0], -1)
            scale = rows.abs().amax(dim=1).clamp_min(1e-12) / 127.0
            out[name] = torch.round(rows / scale[:, None]).clamp(-127, 127).to(torch.int8).reshape(w.shape)
            out[name + SCALE_SUFFIX] = scale.contiguous()
        else:
            out[name] = w.to(torch.float16).contiguous()
    return out


def scheme_of(path: Path) -> str:
    """The weight scheme recorded in a safetensors file's metadata ('fp32' for a training checkpoint)."""
    with safe_open(str(path), framework="pt") as f:
        return (f.metadata() or {}).get(SCHEME_KEY, "fp32")


def ship(source: str | Path, out: str | Path, *, weights: str = "int8", figures: dict | None = None) -> Path:
    """Write OUT: the source checkpoint's config, tokenizer and provenance, its weights in `weights`,
    provenance extended with where it came from (the source's sha256) and, when given, the figures the
    shipped file reached. No optimiser state: a shipped model is for driving, or for `--init-from`."""
    source, out = Path(source), Path(out)
    prov = ckpt.read_provenance(source)
    src_file = source / ckpt.MODEL_FILE
    tensors = ckpt.load_tensors(src_file)
    packed = quantize(ckpt.dequantize(tensors), weights)
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    save_file(packed, str(tmp / ckpt.MODEL_FILE), metadata={SCHEME_KEY: weights})
    shutil.copy2(source / ckpt.CONFIG_FILE, tmp / ckpt.CONFIG_FILE)
    if (source / ckpt.TOKENIZER_DIR).is_dir():
        shutil.copytree(source / ckpt.TOKENIZER_DIR, tmp / ckpt.TOKENIZER_DIR)
    prov = {**prov, "shipped": {"from": str(source), "weights": weights,
                                "source_sha256": hashlib.sha256(src_file.read_bytes()).hexdigest()}}
    if figures is not None:
        prov["figures_shipped"] = figures
    (tmp / ckpt.PROVENANCE_FILE).write_text(json.dumps(prov, indent=2, sort_keys=True))
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out


def add_figures(folder: str | Path, figures: dict) -> None:
    """Record closed-loop figures measured on exactly this shipped folder in its provenance."""
    path = Path(folder) / ckpt.PROVENANCE_FILE
    prov = ckpt.read_provenance(folder)
    if "shipped" not in prov:
        raise CheckpointError("not a shipped model (no 'shipped' entry in provenance.json)", source=str(path))
    prov.setdefault("figures_shipped", {}).update(figures)
    path.write_text(json.dumps(prov, indent=2, sort_keys=True))
