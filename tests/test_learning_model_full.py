"""The whole ParkingTransformer: language model (tokenizer, causality, generation, pretrained folder),
forward/backward of every ablation, gradient flow, streaming-window independence. Tiny sizes."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from parkpilot.camera_geometry import camera_to_ego
from parkpilot.errors import ConfigError
from parkpilot.learning.losses import total_loss
from parkpilot.learning.model import (AdapterConfig, BackboneConfig, DecoderConfig, LanguageConfig, MemoryConfig,
                                      ModelConfig, ParkingTransformer, PositionEncodingConfig, train_tokenizer)
from parkpilot.learning.model.synthetic import synthetic_batch
from parkpilot.sim.camera_rig import default_rig

H, W = 48, 64
TEXTS = ["lot: inside. congestion: low. manoeuvre: reverse right. slot: 12 left.",
         "lot: outside. congestion: high. manoeuvre: forward. slot: 3 right.",
         "lot: inside. congestion: medium. manoeuvre: turn left. slot: 7 left."]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tokenizer():
    return train_tokenizer(TEXTS * 5, vocab_size=300)


def tiny(**changes) -> ModelConfig:
    cfg = ModelConfig(
        width=32, dropout=0.0, tca_heads=2,
        backbone=BackboneConfig(blocks=(1, 1, 1, 1), image_scale=0.5, returned_layers=(2, 3), fpn_channels=16,
                                feature_level=2),
        position_encoding=PositionEncodingConfig(depth_bins=8),
        adapter=AdapterConfig(queries=2, layers=2, heads=2),
        language=LanguageConfig(hidden=32, layers=2, heads=2, kv_heads=1, intermediate=64, max_answer_tokens=24),
        memory=MemoryConfig(size=3),
        decoder=DecoderConfig(layers=2, heads=2, ffn=64))
    return cfg.replace(**changes)


def batch(b=2, seed=0):
    rig = default_rig(W, H)
    return synthetic_batch(b, np.stack([c.K for c in rig]), np.stack([camera_to_ego(c) for c in rig]), H, W,
                           seed=seed)


# -- language --------------------------------------------------------------------------------------------

def test_tokenizer_round_trip(tokenizer, tmp_path):
    from transformers import AutoTokenizer
    assert tokenizer.pad_token_id is not None and tokenizer.eos_token_id is not None
    ids = tokenizer(TEXTS[0], add_special_tokens=False)["input_ids"]
    assert tokenizer.decode(ids) == TEXTS[0]
    tokenizer.save_pretrained(str(tmp_path / "tok"))
    again = AutoTokenizer.from_pretrained(str(tmp_path / "tok"), local_files_only=True)
    assert again(TEXTS[1], add_special_tokens=False)["input_ids"] == \
        tokenizer(TEXTS[1], add_special_tokens=False)["input_ids"]
    assert (again.pad_token_id, again.eos_token_id, len(again)) == \
        (tokenizer.pad_token_id, tokenizer.eos_token_id, len(tokenizer))
    unseen = "naïve ✓ unseen"                                    # bytes never seen in training still encode
    assert tokenizer.decode(tokenizer(unseen, add_special_tokens=False)["input_ids"]) == unseen


def test_plan_token_never_sees_the_answer(tokenizer):
    model = ParkingTransformer(tiny(), tokenizer).eval()
    b = batch()
    ctx = model._llm_context(model._perceive(b)[2], *model._tokens(b))
    plan0, none = model.language(ctx)
    plan1, ce1 = model.language(ctx, answers=TEXTS[:2])
    plan2, ce2 = model.language(ctx, answers=["x", TEXTS[2] * 3])
    assert none is None and torch.isfinite(ce1) and ce1.item() > 0
    assert torch.allclose(plan0, plan1, atol=1e-5) and torch.allclose(plan0, plan2, atol=1e-5)
    # padded (invalid) samples carry no weight
    _, ce_w = model.language(ctx, answers=[TEXTS[0], "garbage " * 9], weight=torch.tensor([1.0, 0.0]))
    _, ce_0 = model.language(ctx[:1], answers=[TEXTS[0]])
    assert ce_w.item() == pytest.approx(ce_0.item(), rel=1e-5)


def test_describe_generates_and_memorises(tokenizer):
    """A few steps of teacher forcing on one answer, then greedy decoding (KV cache) reproduces it."""
    model = ParkingTransformer(tiny(language=LanguageConfig(hidden=32, layers=2, heads=2, kv_heads=1,
                                                            intermediate=64, max_answer_tokens=40)), tokenizer)
    b = batch(1)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    for _ in range(400):            # until memorised (the count depends on numerics, the goal does not)
        out, _ = model(b, model.new_memory(1), answers=[TEXTS[0]])
        if out["lm_loss"].item() < 1e-3:
            break
        opt.zero_grad()
        out["lm_loss"].backward()
        opt.step()
    model.eval()
    texts = model.describe(b, model.new_memory(1))
    assert texts == [TEXTS[0]]
    texts2 = model.describe(batch(2), None)
    assert len(texts2) == 2 and all(isinstance(t, str) for t in texts2)


def test_kv_cache_generation_matches_full_recompute(tokenizer):
    model = ParkingTransformer(tiny(), tokenizer).eval()
    b = batch(2)
    ctx = model._llm_context(model._perceive(b)[2], *model._tokens(b))
    lang = model.language
    got = lang.generate_ids(ctx, max_tokens=6)
    x = lang._prefix(ctx)
    want = [[], []]
    with torch.no_grad():
        for _ in range(6):
            nxt = lang.lm.lm_head(lang.lm.model(inputs_embeds=x).last_hidden_state[:, -1]).argmax(-1)
            for i in range(2):
                want[i].append(int(nxt[i]))
            x = torch.cat([x, lang._embed(nxt[:, None])], dim=1)
    for g, w in zip(got, want):
        w = w[: w.index(lang.eos_id)] if lang.eos_id in w else w
        assert g == w


def test_pretrained_qwen2_folder_loads(tokenizer, tmp_path):
    import shutil
    from transformers import Qwen2Config, Qwen2ForCausalLM
    cfg = Qwen2Config(vocab_size=len(tokenizer) + 20, hidden_size=48, intermediate_size=96, num_hidden_layers=1,
                      num_attention_heads=4, num_key_value_heads=2, tie_word_embeddings=True,
                      eos_token_id=tokenizer.eos_token_id, pad_token_id=tokenizer.pad_token_id)
    lm = Qwen2ForCausalLM(cfg)
    lm.save_pretrained(str(tmp_path / "qwen"))
    tokenizer.save_pretrained(str(tmp_path / "qwen"))
    mcfg = tiny(language=LanguageConfig(pretrained=str(tmp_path / "qwen"), max_answer_tokens=8))
    model = ParkingTransformer(mcfg, None)                     # tokenizer from the folder
    assert model.language.hidden == 48                         # its own width, bridged to 32 by Linear layers
    assert (model.cfg.language.hidden, model.cfg.language.layers, model.cfg.language.heads) == (48, 1, 4)
    assert model.language.lm.get_input_embeddings().weight.shape[0] == len(tokenizer)   # resized
    assert torch.equal(model.language.lm.model.layers[0].mlp.up_proj.weight, lm.model.layers[0].mlp.up_proj.weight)
    b = batch()
    out, _ = model(b, model.new_memory(2), answers=TEXTS[:2])
    loss, _ = total_loss(out, b["target"], b["valid"])
    loss.backward()
    assert model.language.lm.model.layers[0].mlp.up_proj.weight.grad.abs().sum() > 0
    # a checkpoint rebuilds from the resolved config alone, without the folder
    shutil.rmtree(tmp_path / "qwen")
    again = ParkingTransformer(model.cfg, model.tokenizer, load_pretrained=False)
    again.load_state_dict(model.state_dict(), strict=True)
    model.eval(), again.eval()
    with torch.no_grad():
        assert torch.allclose(model(b, None)[0]["trajectory"], again(b, None)[0]["trajectory"], atol=1e-6)
    with pytest.raises(ConfigError):
        ParkingTransformer(tiny(language=LanguageConfig(pretrained=str(tmp_path / "nothing"))), tokenizer)
    with pytest.raises(ConfigError):
        ParkingTransformer(tiny(), None)                        # a scratch LLM needs a tokenizer


# -- the whole model -------------------------------------------------------------------------------------

def test_shapes_and_gradient_flow(tokenizer):
    cfg = tiny()
    model = ParkingTransformer(cfg, tokenizer)
    mem = model.new_memory(2)
    assert mem.feats.shape == (2, 3, 32)
    total = 0.0
    # 3 frames: the third attends over two remembered queries (over a single key the softmax is
    # constant, so the key projection gets no gradient by construction)
    for step in range(3):
        b = batch(seed=step)
        out, mem = model(b, mem, answers=TEXTS[:2])
        assert len(out["trajectories"]) == 1 + cfg.decoder.layers
        assert all(t.shape == (2, 30, 2) for t in out["trajectories"])
        assert out["trajectory"] is out["trajectories"][-1]
        loss, parts = total_loss(out, b["target"], b["valid"])
        assert torch.isfinite(loss) and parts["l_ce"] > 0
        total = total + loss
    total.backward()                                            # through the clip (memory not detached)
    for name in ("backbone.body.conv1.weight", "backbone.fpn.layer_blocks.0.0.weight", "camera_pe.mlp.0.weight",
                 "adapter.queries", "adapter.blocks.0.attn.k.weight",
                 "language.lm.model.layers.0.self_attn.q_proj.weight",
                 "language.plan_token", "to_llm.weight", "plan_proj.weight", "ego_token.0.weight",
                 "goal_token.0.weight", "traj_query", "tca.block.attn.k.weight", "pose_pe.mlp.0.weight",
                 "decoder.layers.1.attn.k.weight", "decoder.heads.1.2.weight", "decoder.coarse_head.0.weight"):
        p = dict(model.named_parameters())[name]
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert mem.detach().feats.grad_fn is None


@pytest.mark.parametrize("switch", ["use_tca", "use_sca", "use_language", "use_3d_pe", "use_cameras"])
def test_every_ablation_trains(switch, tokenizer):
    cfg = tiny(**{switch: False})
    model = ParkingTransformer(cfg, tokenizer if cfg.use_language else None)
    mem = model.new_memory(2)
    b = batch()
    for _ in range(2):
        out, mem = model(b, mem, answers=TEXTS[:2] if cfg.use_language else None)
    assert (out["lm_loss"] is None) == (not cfg.use_language)
    loss, _ = total_loss(out, b["target"], b["valid"])
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    names = {n.split(".")[0] for n, _ in model.named_parameters()}
    assert ("backbone" in names) == cfg.use_cameras and ("tca" in names) == cfg.use_tca
    assert ("camera_pe" in names) == (cfg.use_cameras and cfg.use_3d_pe)
    if not cfg.use_sca:
        assert not any(".attn." in n for n, _ in model.decoder.named_parameters())


def test_output_depends_on_the_past_only_through_the_window(tokenizer):
    """K = 3: frames [a, b, c, d, e, x] and [c, d, e, x] leave the same memory before x, hence the same
    plan; a different window changes it. Memory shapes never grow."""
    model = ParkingTransformer(tiny(), tokenizer).eval()
    frames = {k: batch(seed=i) for i, k in enumerate("abcdex")}

    def run(seq):
        mem = model.new_memory(2)
        with torch.no_grad():
            for k in seq:
                out, mem = model(frames[k], mem)
                assert mem.feats.shape == (2, 3, 32)
        return out["trajectory"]

    long, short = run("abcdex"), run("cdex")
    assert torch.allclose(long, short, atol=1e-5)
    assert not torch.allclose(run("dx"), short, atol=1e-4)
    # a reset stream behaves like a fresh one
    mem = model.new_memory(2)
    with torch.no_grad():
        for k in "abc":
            _, mem = model(frames[k], mem)
        mem = model.reset_memory(mem, torch.tensor([True, True]))
        out, _ = model(frames["x"], mem)
    assert torch.allclose(out["trajectory"], run("x"), atol=1e-5)


def test_past_dropout_hides_the_past_in_training_only(tokenizer):
    b, other = batch(seed=0), batch(seed=0)
    other["past"] = other["past"] + 1.0
    model = ParkingTransformer(tiny(past_dropout=1.0), tokenizer)

    def plan(x):
        out, _ = model(x, model.new_memory(2))
        return out["trajectory"]

    with torch.no_grad():
        model.train()                                  # every sample's past hidden: the past cannot matter
        assert torch.allclose(plan(b), plan(other))
        model.eval()                                   # inference always sees it
        assert not torch.allclose(plan(b), plan(other))
    with pytest.raises(ConfigError, match="past_dropout"):
        tiny(past_dropout=1.5)


def _route_batch(b=2, seed=0, points=4):
    rig = default_rig(W, H)
    return synthetic_batch(b, np.stack([c.K for c in rig]), np.stack([camera_to_ego(c) for c in rig]), H, W,
                           seed=seed, route_points=points)


def test_the_route_token_starts_at_zero_so_a_warm_start_begins_where_its_checkpoint_was(tokenizer):
    torch.manual_seed(0)
    plain = ParkingTransformer(tiny(), tokenizer).eval()
    routed = ParkingTransformer(tiny(route_points=4), tokenizer).eval()
    missing, unexpected = routed.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("route_token.") for k in missing)
    b = _route_batch()
    with torch.no_grad():
        a, _ = plain(b, None)
        r, _ = routed(b, None)
    assert torch.equal(a["trajectory"], r["trajectory"])
    # trained (non-zero) it reads the route: another route, another plan; and it has gradients
    with torch.no_grad():
        for p in routed.route_token.parameters():
            p.normal_(0.0, 0.2)
        moved = dict(b, route=b["route"] + torch.tensor([0.0, 6.0]))
        r1, _ = routed(b, None)
        r2, _ = routed(moved, None)
    assert not torch.allclose(r1["trajectory"], r2["trajectory"], atol=1e-4)
    routed.train()
    out, _ = routed(b, None)
    out["trajectory"].square().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in routed.route_token.parameters())


def test_route_points_must_agree_between_model_and_data():
    from parkpilot.learning.data.dataset import DatasetConfig
    from parkpilot.learning.run_config import RunConfig
    with pytest.raises(ConfigError, match="route_points"):
        RunConfig(model=tiny(route_points=4), data=DatasetConfig(route_points=0))
    with pytest.raises(ConfigError, match="route_points"):
        tiny(route_points=-2)
    RunConfig(model=tiny(route_points=4), data=DatasetConfig(route_points=4))
