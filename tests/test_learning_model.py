"""ParkingTransformer parts: config, backbone (+ weights), 3D position encoding, adapter, memory, decoder,
loss. Tiny sizes, seeded, one thread."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from parkpilot.camera_geometry import camera_to_ego, pixel_rays
from parkpilot.config import from_dict, to_dict
from parkpilot.errors import CheckpointError, ConfigError
from parkpilot.learning.losses import path_length, sample_weights, total_loss
from parkpilot.learning.model.adapter import VisualAdapter
from parkpilot.learning.model.backbone import Backbone, feature_grid
from parkpilot.learning.model.config import (AdapterConfig, BackboneConfig, DecoderConfig, LanguageConfig,
                                             ModelConfig, PositionEncodingConfig)
from parkpilot.learning.model.decoder import CoarseToFineDecoder, TemporalCrossAttention
from parkpilot.learning.model.layers import silence_new_cross_attention
from parkpilot.learning.model.memory import Memory
from parkpilot.learning.model.position_encoding import (CameraPositionEncoding, PosePositionEncoding,
                                                        lid_depths, lift_pixels)
from parkpilot.sim.camera_rig import default_rig


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    torch.set_num_threads(1)


def rig_tensors(w=64, h=48):
    rig = default_rig(w, h)
    K = torch.tensor(np.stack([c.K for c in rig]), dtype=torch.float32)
    T = torch.tensor(np.stack([camera_to_ego(c) for c in rig]), dtype=torch.float32)
    return rig, K, T


# -- config ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make, field", [
    (lambda: BackboneConfig(name="resnet101"), "model.backbone.name"),
    (lambda: BackboneConfig(returned_layers=(3, 4), feature_level=2), "model.backbone.feature_level"),
    (lambda: BackboneConfig(blocks=(1, 1)), "model.backbone.blocks"),
    (lambda: PositionEncodingConfig(d_min=5.0, d_max=2.0), "model.position_encoding.d_min"),
    (lambda: PositionEncodingConfig(depth_bins=1), "model.position_encoding.depth_bins"),
    (lambda: LanguageConfig(heads=4, kv_heads=3), "model.language.kv_heads"),
    (lambda: DecoderConfig(layers=0), "model.decoder.layers"),
    (lambda: ModelConfig(width=30), "model.tca_heads"),
    (lambda: ModelConfig(dropout=1.0), "model.dropout"),
    (lambda: AdapterConfig(queries=0), "model.adapter.queries"),
])
def test_config_errors_name_the_field(make, field):
    with pytest.raises(ConfigError) as e:
        make()
    assert e.value.field == field


def test_config_sizes_and_toml_round_trip():
    p = ModelConfig.paper()
    assert (p.width, p.decoder.layers, p.memory.size, p.position_encoding.depth_bins, p.adapter.queries,
            p.dropout, p.backbone.name) == (896, 12, 10, 64, 8, 0.1, "resnet50")
    assert (p.language.layers, p.language.heads, p.language.kv_heads, p.language.intermediate) == (24, 14, 2, 4864)
    for cfg in (p, ModelConfig.cpu(), ModelConfig()):
        assert from_dict(ModelConfig, to_dict(cfg)) == cfg
    with pytest.raises(ConfigError) as e:
        from_dict(ModelConfig, {"backbone": {"feature_level": 1}})
    assert "feature_level" in str(e.value)


# -- backbone --------------------------------------------------------------------------------------------

def test_backbone_shapes_and_pixel_grid():
    cfg = BackboneConfig(blocks=(1, 1, 1, 1), image_scale=0.5, returned_layers=(2, 3, 4), fpn_channels=16,
                         feature_level=2)
    bb = Backbone(cfg)
    imgs = torch.randint(0, 256, (2, 3, 3, 48, 64), dtype=torch.uint8)
    f, grid = bb(imgs)
    assert f.shape == (2, 3, 16, 3, 4)                  # 24x32 scaled, stride 8
    assert grid.shape == (3, 4, 2)
    # scaled pixel j*8 -> original (j*8 + 0.5) * 2 - 0.5
    assert torch.allclose(grid[0, :, 0], torch.tensor([0.5, 16.5, 32.5, 48.5]))
    assert torch.allclose(grid[:, 0, 1], torch.tensor([0.5, 16.5, 32.5]))
    g1 = feature_grid(2, 3, 16, (32, 48), (32, 48))     # unscaled: feature pixel j sits on pixel 16 j
    assert torch.allclose(g1[1, 2], torch.tensor([32.0, 16.0]))


def test_backbone_weights_load_strictly(tmp_path):
    import torchvision
    from safetensors.torch import save_file
    ref = torchvision.models.resnet18(weights=None)
    torch.save(ref.state_dict(), tmp_path / "r18.pt")
    save_file({k: v.contiguous() for k, v in ref.state_dict().items()}, str(tmp_path / "r18.safetensors"))
    for name in ("r18.pt", "r18.safetensors"):
        bb = Backbone(BackboneConfig(name="resnet18", fpn_channels=8, weights=str(tmp_path / name)))
        assert torch.equal(bb.body.layer3[1].conv2.weight, ref.layer3[1].conv2.weight)
        assert torch.equal(bb.body.bn1.running_var, ref.bn1.running_var)
    frozen = Backbone(BackboneConfig(fpn_channels=8, norm="frozen", weights=str(tmp_path / "r18.pt")))
    assert torch.equal(frozen.body.layer1[0].bn1.weight, ref.layer1[0].bn1.weight)
    small = Backbone(BackboneConfig(blocks=(1, 1, 1, 1), fpn_channels=8))
    with pytest.raises(CheckpointError) as e:             # resnet18 has 2 blocks per stage
        small.load_backbone_weights(tmp_path / "r18.pt")
    assert "unexpected" in str(e.value) and "\n" not in str(e.value)
    r34 = Backbone(BackboneConfig(name="resnet34", fpn_channels=8))
    with pytest.raises(CheckpointError):
        r34.load_backbone_weights(tmp_path / "r18.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError) as e:
        small.load_backbone_weights(tmp_path / "bad.pt")
    assert "bad.pt" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(CheckpointError):
        small.load_backbone_weights(tmp_path / "missing.pt")


# -- position encoding -----------------------------------------------------------------------------------

def test_lid_depth_bins():
    d_min, d_max, n = 0.5, 30.0, 64
    d = lid_depths(d_min, d_max, n).double()
    assert d[0].item() == pytest.approx(d_min) and d[-1].item() == pytest.approx(d_max, rel=1e-6)
    gaps = d[1:] - d[:-1]
    assert (gaps > 0).all() and (gaps[1:] > gaps[:-1]).all()
    r = d_max / d_min
    for i in (0, 7, 31, 63):
        want = d_min + (d_max - d_min) * (math.exp(i / (n - 1) * math.log(r + 1)) - 1) / r
        assert d[i].item() == pytest.approx(want, rel=1e-6)


def test_lifted_points_lie_on_the_camera_ray():
    rig, K, T = rig_tensors(64, 48)
    grid = torch.tensor([[[0.0, 0.0], [31.5, 23.5], [63.0, 10.0]]])         # (1, 3, 2) pixels (u, v)
    depths = lid_depths(0.5, 20.0, 8)
    pts = lift_pixels(grid, K[None], T[None], depths)                         # (1, 4, 3, 8, 3)
    for n, cal in enumerate(rig):
        rays = pixel_rays(cal)                                                # (H, W, 3)
        origin = torch.tensor([cal.x, cal.y, cal.z])
        for p, (u, v) in enumerate([(0, 0), (31.5, 23.5), (63, 10)]):
            if float(u).is_integer():
                ray = torch.tensor(rays[int(v), int(u)], dtype=torch.float32)
            else:   # between pixel centres: the centre ray of the image
                ray = torch.tensor(rays[23, 31] + rays[24, 32] + rays[23, 32] + rays[24, 31], dtype=torch.float32)
                ray = ray / ray.norm()
            offs = pts[0, n, p] - origin                                      # (D, 3)
            dirs = offs / offs.norm(dim=-1, keepdim=True)
            assert torch.allclose(dirs, ray.expand_as(dirs), atol=2e-3 if not float(u).is_integer() else 1e-5)
            # the depth is the distance along the optical axis
            axis = torch.tensor(np.asarray(T[n, :3, 2]), dtype=torch.float32)
            assert torch.allclose(offs @ axis, depths, atol=1e-4)
            assert (offs.norm(dim=-1)[1:] > offs.norm(dim=-1)[:-1]).all()


def test_camera_pe_shapes_and_box_normalisation():
    _, K, T = rig_tensors()
    pe = CameraPositionEncoding(PositionEncodingConfig(depth_bins=6), width=16)
    out = pe(feature_grid(3, 4, 16, (48, 64), (48, 64)), K[None].repeat(2, 1, 1, 1), T[None].repeat(2, 1, 1, 1))
    assert out.shape == (2, 4, 12, 16) and torch.isfinite(out).all()
    pose = PosePositionEncoding(16)
    assert pose(torch.zeros(2, 5, 3)).shape == (2, 5, 16)


# -- adapter, TCA, decoder -------------------------------------------------------------------------------

def test_adapter_reads_only_its_camera():
    ad = VisualAdapter(AdapterConfig(queries=3, layers=2, heads=2), width=16, cameras=4, out_width=24,
                       dropout=0.0).eval()
    feats, pe = torch.randn(2, 4, 10, 16), torch.randn(2, 4, 10, 16)
    out = ad(feats, pe)
    assert out.shape == (2, 12, 24)
    feats2 = feats.clone()
    feats2[:, 1] += torch.randn(2, 10, 16)                    # change camera 1 only
    out2 = ad(feats2, pe)
    changed = (out2 - out).abs().amax(dim=(0, 2)) > 1e-6      # per query
    assert changed.tolist() == [False] * 3 + [True] * 3 + [False] * 6


def test_tca_with_empty_memory_is_finite_and_masked():
    tca = TemporalCrossAttention(16, 2, 0.0).eval()
    q, pe_now = torch.randn(2, 16), torch.randn(2, 16)
    hist, pe_hist = torch.randn(2, 4, 16), torch.randn(2, 4, 16)
    valid = torch.tensor([[False] * 4, [False, False, True, True]])
    out = tca(q, pe_now, hist, pe_hist, valid)
    assert torch.isfinite(out).all()
    hist2 = hist.clone()
    hist2[:, :2] = 100.0                                      # invalid entries do not matter
    assert torch.allclose(tca(q, pe_now, hist2, pe_hist, valid), out, atol=1e-6)


def test_decoder_stages():
    dec = CoarseToFineDecoder(DecoderConfig(layers=3, heads=2, ffn=32), width=16, horizon=30, dropout=0.0,
                              use_sca=True)
    trajs = dec(torch.randn(2, 16), torch.randn(2, 16), torch.randn(2, 7, 16), torch.randn(2, 7, 16))
    assert len(trajs) == 4 and all(t.shape == (2, 30, 2) for t in trajs)
    step = [(b - a).abs().max().item() for a, b in zip(trajs, trajs[1:])]
    assert max(step) < 0.05 * trajs[0].abs().max().item()   # refinements start near zero
    no_sca = CoarseToFineDecoder(DecoderConfig(layers=2, heads=2, ffn=32), 16, 30, 0.0, use_sca=False)
    assert len(no_sca(torch.randn(2, 16), torch.randn(2, 16))) == 3



def test_a_silenced_sensor_cross_attention_leaves_a_blind_decoder_as_it_was():
    # a camera decoder warm-started from a blind one: with its new cross-attention silenced it plans as
    # the blind decoder did, whatever the image tokens; the branch still gets a gradient
    blind = CoarseToFineDecoder(DecoderConfig(layers=2, heads=2, ffn=32), 16, 30, 0.0, use_sca=False)
    cam = CoarseToFineDecoder(DecoderConfig(layers=2, heads=2, ffn=32), 16, 30, 0.0, use_sca=True)
    own = {f"decoder.{k}" for k in cam.state_dict()}
    fresh = own - {f"decoder.{k}" for k in blind.state_dict()}
    cam.load_state_dict(blind.state_dict(), strict=False)
    holder = torch.nn.Module()
    holder.decoder = cam
    assert silence_new_cross_attention(holder, fresh) == ["decoder.layers.0", "decoder.layers.1"]
    assert silence_new_cross_attention(holder, set()) == []          # nothing new: nothing touched
    q, pe = torch.randn(2, 16), torch.randn(2, 16)
    feats = torch.randn(2, 7, 16, requires_grad=True)
    out = cam(q, pe, feats, torch.randn(2, 7, 16))[-1]
    assert torch.allclose(out, blind(q, pe)[-1], atol=1e-6)
    out.sum().backward()
    assert cam.layers[0].attn.o.weight.grad.abs().max() > 0

# -- memory ----------------------------------------------------------------------------------------------

def test_memory_fifo_keeps_exactly_k():
    mem = Memory.empty(2, 3, 4)
    for i in range(5):
        mem = mem.push(torch.full((2, 4), float(i)), torch.tensor([[float(i), 0.0, 0.0]] * 2))
        assert mem.feats.shape == (2, 3, 4) and mem.poses.shape == (2, 3, 3) and mem.valid.shape == (2, 3)
        assert int(mem.valid[0].sum()) == min(i + 1, 3)
    assert mem.feats[0, :, 0].tolist() == [2.0, 3.0, 4.0]         # oldest first
    assert mem.poses[1, :, 0].tolist() == [2.0, 3.0, 4.0]
    reset = mem.reset(torch.tensor([True, False]))
    assert not reset.valid[0].any() and reset.valid[1].all()
    assert torch.equal(reset.feats[1], mem.feats[1]) and (reset.feats[0] == 0).all()
    again = Memory.from_state_dict(mem.state_dict())
    assert torch.equal(again.feats, mem.feats) and torch.equal(again.valid, mem.valid)


def test_memory_relative_poses_by_hand():
    mem = Memory.empty(1, 3, 2)
    # stored global poses; the current pose is at (1, 2) facing north (yaw pi/2)
    for pose in ([1.0, 3.0, math.pi / 2], [0.0, 2.0, math.pi], [2.0, 2.0, -math.pi * 0.9]):
        mem = mem.push(torch.zeros(1, 2), torch.tensor([pose]))
    rel = mem.relative_poses(torch.tensor([[1.0, 2.0, math.pi / 2]]))[0]
    # 1 m north = 1 m ahead; 1 m west = 1 m to the left (y +) and turned 90 deg left; 1 m east = right,
    # heading -0.9 pi - 0.5 pi = -1.4 pi = +0.6 pi after wrapping
    want = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, math.pi / 2], [0.0, -1.0, 0.6 * math.pi]])
    assert torch.allclose(rel, want, atol=1e-5)


# -- loss ------------------------------------------------------------------------------------------------

def _straight(length: float, n: int = 30) -> torch.Tensor:
    x = torch.linspace(length / n, length, n)
    return torch.stack([x, torch.zeros(n)], dim=-1)


def test_loss_weights_and_value():
    target = torch.stack([_straight(0.3), _straight(1.0), _straight(5.0), _straight(0.1)])
    assert torch.allclose(path_length(target), torch.tensor([0.3, 1.0, 5.0, 0.1]), atol=1e-5)
    assert sample_weights(target).tolist() == [20.0, 5.0, 1.0, 20.0]
    valid = torch.tensor([1.0, 1.0, 1.0, 0.0])
    pred = target + torch.tensor([0.1, 0.0])                  # L1 per sample: mean(|0.1|, 0) = 0.05
    bad = target + 7.0                                        # a second stage, only for the invalid sample
    bad[:3] = target[:3] + torch.tensor([0.0, 0.2])           # L1 0.1 for the valid ones
    out = {"trajectories": [pred, bad], "lm_loss": torch.tensor(2.0)}
    loss, parts = total_loss(out, target, valid)
    reg0 = (20 * 0.05 + 5 * 0.05 + 1 * 0.05) / 3
    reg1 = (20 * 0.1 + 5 * 0.1 + 1 * 0.1) / 3
    assert parts["l_reg"].item() == pytest.approx((reg0 + reg1) / 2, rel=1e-5)
    assert loss.item() == pytest.approx(1.5 * (reg0 + reg1) / 2 + 2.0, rel=1e-5)
    assert parts["l2"].item() == pytest.approx(0.2, rel=1e-5)
    assert parts["l_ce"].item() == 2.0
    loss_no_lm, parts2 = total_loss({"trajectories": [pred], "lm_loss": None}, target, valid)
    assert parts2["l_ce"].item() == 0.0 and loss_no_lm.item() == pytest.approx(1.5 * reg0, rel=1e-5)


def test_group_norm_backbone_is_batch_independent():
    """norm = "group": a frame's features do not depend on what else is in the batch (batch norm's do in
    training, which is what makes small-batch training and batch-1 inference disagree)."""
    torch.manual_seed(0)
    cfg = BackboneConfig(blocks=(1, 1, 1, 1), norm="group", fpn_channels=8, returned_layers=(3, 4),
                         feature_level=4, image_scale=0.5)
    bb = Backbone(cfg).train()
    x = torch.randint(0, 255, (3, 4, 3, 60, 80), dtype=torch.uint8)
    both, _ = bb(x)
    alone, _ = bb(x[:1])
    assert torch.allclose(both[:1], alone, atol=1e-5)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in bb.modules())
