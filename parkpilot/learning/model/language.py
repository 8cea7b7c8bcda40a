"""The language model: a Qwen2 decoder (transformers) that reads the scene and writes its description.

Input embeddings, one sequence per batch element (all sequences have the same prefix length, answers are
right-padded, so no attention mask is needed: causal attention alone keeps pads out of real positions):

    [prompt tokens P][visual tokens N*Q][ego token][goal token][plan token][answer tokens A-1 (training)]
                                                                     ^ hidden state -> initial query

Causal attention: the plan token never sees the answer, so training (teacher forcing) and inference give
the plan token the same hidden state. Cross-entropy covers the answer tokens (+ EOS) only: the logits at
the plan token predict answer token 0, those at answer token j predict token j+1.

From scratch: a small Qwen2 with random init and a byte-level BPE tokenizer from `train_tokenizer`.
`LanguageConfig.pretrained`: a local folder with a Qwen2 checkpoint and its tokenizer (save_pretrained
layout), loaded with local_files_only=True (nothing is downloaded).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from parkpilot.errors import CheckpointError, ConfigError
from parkpilot.learning.model.config import LanguageConfig

PAD_TOKEN = "<|pad|>"
EOS_TOKEN = "<|endoftext|>"


def train_tokenizer(texts: list[str], vocab_size: int):
    """A byte-level BPE tokenizer trained on `texts` (every byte is in the alphabet, so any text encodes),
    wrapped as a transformers fast tokenizer with pad and eos tokens. save_pretrained/from_pretrained
    round-trip it (the reloaded class may be TokenizersBackend: rely on behaviour, not class names)."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    if vocab_size < 258:
        raise ConfigError(f"must be >= 258 (256 bytes + pad + eos), got {vocab_size}", field="vocab_size")
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=[PAD_TOKEN, EOS_TOKEN],
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(list(texts), trainer=trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token=PAD_TOKEN, eos_token=EOS_TOKEN)


def load_pretrained_tokenizer(folder: str | Path):
    from transformers import AutoTokenizer
    if not Path(folder).is_dir():
        raise ConfigError("not a folder with a Qwen2 checkpoint", source=str(folder),
                          field="model.language.pretrained")
    try:
        return AutoTokenizer.from_pretrained(str(folder), local_files_only=True)
    except Exception as exc:  # noqa: BLE001
        raise _fail("tokenizer", folder, exc) from None


def _fail(what: str, folder, exc: Exception):
    first = (str(exc).splitlines() or [type(exc).__name__])[0][:160]
    return CheckpointError(f"cannot load the {what} ({first})", source=str(folder))


def pretrained_language_config(cfg: LanguageConfig) -> LanguageConfig:
    """`cfg` with the sizes of the Qwen2 model in the folder cfg.pretrained (its config.json)."""
    from transformers import AutoConfig
    folder = Path(cfg.pretrained)
    if not folder.is_dir():
        raise ConfigError("not a folder with a Qwen2 checkpoint", source=str(folder),
                          field="model.language.pretrained")
    try:
        c = AutoConfig.from_pretrained(str(folder), local_files_only=True)
    except Exception as exc:  # noqa: BLE001
        raise _fail("Qwen2 config", folder, exc) from None
    if getattr(c, "model_type", "") != "qwen2":
        raise CheckpointError(f"expected a Qwen2 model, found model_type {getattr(c, 'model_type', None)!r}",
                              source=str(folder))
    rope = (getattr(c, "rope_parameters", None) or {}).get("rope_theta") or getattr(c, "rope_theta", cfg.rope_theta)
    return replace(cfg, hidden=c.hidden_size, layers=c.num_hidden_layers, heads=c.num_attention_heads,
                   kv_heads=c.num_key_value_heads, intermediate=c.intermediate_size, rope_theta=float(rope),
                   rms_norm_eps=float(c.rms_norm_eps), tie_embeddings=bool(c.tie_word_embeddings))


def _build_lm(cfg: LanguageConfig, tokenizer, load_pretrained: bool) -> nn.Module:
    """A Qwen2ForCausalLM: the pretrained folder's weights (load_pretrained and cfg.pretrained), else
    random init of cfg's sizes (a checkpoint's weights are loaded over it afterwards). The vocabulary is
    len(tokenizer) either way (a pretrained embedding is resized to it), so both builds match."""
    from transformers import Qwen2Config, Qwen2ForCausalLM
    if cfg.pretrained and load_pretrained:
        folder = Path(cfg.pretrained)
        try:
            lm = Qwen2ForCausalLM.from_pretrained(str(folder), local_files_only=True, dtype=torch.float32,
                                                  attn_implementation="sdpa")
        except Exception as exc:  # noqa: BLE001
            raise _fail("Qwen2 model", folder, exc) from None
        if lm.config.vocab_size != len(tokenizer):
            lm.resize_token_embeddings(len(tokenizer))
        return lm
    config = Qwen2Config(
        vocab_size=len(tokenizer), hidden_size=cfg.hidden, intermediate_size=cfg.intermediate,
        num_hidden_layers=cfg.layers, num_attention_heads=cfg.heads, num_key_value_heads=cfg.kv_heads,
        max_position_embeddings=32768, rope_parameters={"rope_type": "default", "rope_theta": cfg.rope_theta},
        rms_norm_eps=cfg.rms_norm_eps, tie_word_embeddings=cfg.tie_embeddings,
        pad_token_id=tokenizer.pad_token_id, eos_token_id=tokenizer.eos_token_id, attn_implementation="sdpa")
    return Qwen2ForCausalLM(config)


class LanguageModel(nn.Module):
    """Wraps Qwen2ForCausalLM. `hidden` is its width (W_llm); context tokens arrive at that width."""

    def __init__(self, cfg: LanguageConfig, tokenizer, load_pretrained: bool = True):
        super().__init__()
        if tokenizer is None:
            raise ConfigError("the language model needs a tokenizer (train_tokenizer, or a pretrained folder)",
                              field="model.language")
        if tokenizer.eos_token_id is None:
            raise ConfigError("the tokenizer has no eos token", field="model.language")
        self.cfg = cfg
        self.tokenizer = tokenizer
        self.lm = _build_lm(cfg, tokenizer, load_pretrained)
        self.hidden = self.lm.config.hidden_size
        self.eos_id = int(tokenizer.eos_token_id)
        self.pad_id = int(tokenizer.pad_token_id if tokenizer.pad_token_id is not None else self.eos_id)
        self.plan_token = nn.Parameter(torch.randn(self.hidden) * 0.02)
        prompt = tokenizer(cfg.prompt, add_special_tokens=False)["input_ids"]
        self.register_buffer("prompt_ids", torch.tensor(prompt, dtype=torch.long), persistent=False)

    def _embed(self, ids: torch.Tensor) -> torch.Tensor:
        return self.lm.get_input_embeddings()(ids)

    def _prefix(self, context: torch.Tensor) -> torch.Tensor:
        # context (B, T, H) -> [prompt][context][plan] (B, P+T+1, H)
        B = context.shape[0]
        prompt = self._embed(self.prompt_ids.to(context.device))[None].expand(B, -1, -1)
        plan = self.plan_token.to(context.dtype)[None, None].expand(B, 1, -1)
        return torch.cat([prompt.to(context.dtype), context, plan], dim=1)

    def encode_answers(self, answers: list[str], device) -> tuple[torch.Tensor, torch.Tensor]:
        """Answer ids + EOS, truncated to max_answer_tokens, right-padded -> ids (B, A), mask (B, A)."""
        seqs = [self.tokenizer(a, add_special_tokens=False)["input_ids"][: self.cfg.max_answer_tokens - 1]
                + [self.eos_id] for a in answers]
        A = max(len(s) for s in seqs)
        ids = torch.full((len(seqs), A), self.pad_id, dtype=torch.long)
        mask = torch.zeros(len(seqs), A, dtype=torch.bool)
        for i, s in enumerate(seqs):
            ids[i, : len(s)] = torch.tensor(s)
            mask[i, : len(s)] = True
        return ids.to(device), mask.to(device)

    def forward(self, context: torch.Tensor, answers: list[str] | None = None,
                weight: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """context (B, T, H) -> plan hidden state (B, H) and the answer cross-entropy (None without
        answers). `weight` (B,) weighs each sample's tokens (0 drops a padding sample)."""
        x = self._prefix(context)                                          # (B, L0, H)
        plan_at = x.shape[1] - 1
        if answers is not None:
            if len(answers) != x.shape[0]:
                raise ValueError(f"{len(answers)} answers for a batch of {x.shape[0]}")
            ids, mask = self.encode_answers(answers, x.device)             # (B, A)
            x = torch.cat([x, self._embed(ids[:, :-1]).to(x.dtype)], dim=1)  # teacher forcing
        h = self.lm.model(inputs_embeds=x, use_cache=False).last_hidden_state   # (B, L, H), final norm applied
        plan = h[:, plan_at]                                                # (B, H)
        if answers is None:
            return plan, None
        logits = self.lm.lm_head(h[:, plan_at:])                           # (B, A, V)
        ce = F.cross_entropy(logits.float().flatten(0, 1), ids.flatten(), reduction="none").view(ids.shape)
        w = mask.float()
        if weight is not None:
            w = w * weight.float()[:, None]
        return plan, (ce * w).sum() / w.sum().clamp(min=1.0)

    @torch.no_grad()
    def generate_ids(self, context: torch.Tensor, max_tokens: int | None = None) -> list[list[int]]:
        """Greedy decoding with the KV cache, all batch elements together, until EOS or max tokens.
        -> the answer token ids per batch element (without EOS)."""
        from transformers import DynamicCache
        max_tokens = max_tokens or self.cfg.max_answer_tokens
        x = self._prefix(context)                                                # (B, L0, H)
        B = x.shape[0]
        cache = DynamicCache(config=self.lm.config)
        out = self.lm.model(inputs_embeds=x, cache=cache, use_cache=True)
        pos = x.shape[1]
        done = torch.zeros(B, dtype=torch.bool, device=x.device)
        tokens: list[torch.Tensor] = []
        for _ in range(max_tokens):
            nxt = self.lm.lm_head(out.last_hidden_state[:, -1]).argmax(-1)        # (B,)
            nxt = torch.where(done, torch.full_like(nxt, self.eos_id), nxt)
            tokens.append(nxt)
            done = done | (nxt == self.eos_id)
            if bool(done.all()) or len(tokens) == max_tokens:
                break
            pos_ids = torch.full((B, 1), pos, dtype=torch.long, device=x.device)
            out = self.lm.model(inputs_embeds=self._embed(nxt[:, None]).to(x.dtype), cache=cache,
                                use_cache=True, position_ids=pos_ids)
            pos += 1
        rows = torch.stack(tokens, dim=1).tolist()
        return [row[: row.index(self.eos_id)] if self.eos_id in row else row for row in rows]

    def generate(self, context: torch.Tensor, max_tokens: int | None = None) -> list[str]:
        return [self.tokenizer.decode(row, skip_special_tokens=True)
                for row in self.generate_ids(context, max_tokens)]
