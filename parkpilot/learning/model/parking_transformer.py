"""ParkingTransformer: cameras + ego state + goal slot + streaming memory -> 30-point trajectory.

One call plans one frame per batch element (stream):

    images (B,N,3,H,W) -> Backbone+FPN -> feats (B,N,P,C) -> Linear -> (B,N,P,W)      P = h*w per camera
    grid, intrinsics, cam2ego -> 3D PE (B,N,P,W)
    feats + PE -> VisualAdapter -> visual tokens (B, N*Q, W_llm)
    ego, past, ego_pose -> ego token (B,W);  goal, ego_pose (+ route points ahead) -> goal token (B,W)
    [prompt][visual][ego][goal][plan] -> Qwen2 -> plan hidden (B,W_llm) -> Linear -> (B,W)
    q0 = MLP([plan hidden, trajectory query + ego token + goal token])                (B,W)
    h = TCA(q0 + PE_now, memory + PE_hist)   ;  memory <- push(q0, ego_pose)
    trajectories = CoarseToFine(h, SCA over all cameras' feats + PE)                  [(B,30,2)] * (1 + layers)

Ablations (ModelConfig): use_tca=False skips TCA; use_sca=False keeps decoder layers without
cross-attention; use_language=False replaces the LLM by an MLP over pooled visual tokens (lm_loss None);
use_3d_pe=False sets the camera PE to zero; use_cameras=False drops backbone, adapter and SCA.

Input scaling (fixed, so checkpoints stay comparable): ego vector / EGO_SCALE, past points / 10 m,
global positions / 100 m, goal position in the ego frame / 20 m, slot size / (2.5 m, 5 m); yaws enter as
(cos, sin). Trajectories come out in metres.
"""
from __future__ import annotations

from dataclasses import replace

import torch
from torch import nn

from parkpilot.errors import ConfigError
from parkpilot.learning.model.adapter import VisualAdapter
from parkpilot.learning.model.backbone import Backbone
from parkpilot.learning.model.config import ModelConfig
from parkpilot.learning.model.decoder import CoarseToFineDecoder, TemporalCrossAttention
from parkpilot.learning.model.language import LanguageModel, load_pretrained_tokenizer, pretrained_language_config
from parkpilot.learning.model.layers import mlp
from parkpilot.learning.model.memory import Memory, relative_pose
from parkpilot.learning.model.position_encoding import CameraPositionEncoding, PosePositionEncoding

# [accel m/s^2, yaw_rate rad/s, v m/s, width m, length m, steering_wheel_angle rad, throttle, brake, gear]
EGO_SCALE = (3.0, 1.0, 5.0, 2.0, 5.0, 8.0, 1.0, 1.0, 1.0)
PAST_SCALE = 10.0
GLOBAL_SCALE = 100.0
GOAL_SCALE = 20.0
SLOT_SCALE = (2.5, 5.0)


def _yaw(a: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.cos(a), torch.sin(a)], dim=-1)


def ego_features(ego: torch.Tensor, past: torch.Tensor, ego_pose: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    # ego (B,E), past (B,P,2), ego_pose (B,3) -> (B, E + 2P + 4)
    return torch.cat([ego / scale, past.flatten(1) / PAST_SCALE, ego_pose[:, :2] / GLOBAL_SCALE,
                      _yaw(ego_pose[:, 2])], dim=-1)


def route_features(route: torch.Tensor, info: torch.Tensor, ego_pose: torch.Tensor) -> torch.Tensor:
    # route (B,K,2) world points ahead, info (B,2) [length left m, ok] -> (B, 2K + 2)
    B, K, _ = route.shape
    poses = torch.cat([route, route.new_zeros(B, K, 1)], dim=-1)
    rel = relative_pose(poses, ego_pose)[..., :2]                        # in the current ego frame
    return torch.cat([rel.flatten(1) / GOAL_SCALE, (info[:, :1] / GLOBAL_SCALE).clamp(max=3.0), info[:, 1:2]],
                     dim=-1)


def goal_features(goal: torch.Tensor, ego_pose: torch.Tensor) -> torch.Tensor:
    # goal (B,5) global x, y, yaw, width, length; ego_pose (B,3) -> (B, 10)
    rel = relative_pose(goal[:, None, :3], ego_pose)[:, 0]               # goal in the current ego frame
    return torch.cat([rel[:, :2] / GOAL_SCALE, _yaw(rel[:, 2]), goal[:, :2] / GLOBAL_SCALE, _yaw(goal[:, 2]),
                      goal[:, 3:4] / SLOT_SCALE[0], goal[:, 4:5] / SLOT_SCALE[1]], dim=-1)


class ParkingTransformer(nn.Module):
    """`tokenizer`: a transformers tokenizer (None without language, or to use the pretrained folder's).
    `load_pretrained`: load the pretrained weights the config names (cfg.language.pretrained's Qwen2,
    cfg.backbone.weights) (training); False builds the same architecture from the config alone (a
    checkpoint's weights are loaded afterwards; those files need not exist). `self.cfg` is the resolved
    config (the pretrained model's sizes filled in): save it with the checkpoint."""

    def __init__(self, cfg: ModelConfig, tokenizer=None, load_pretrained: bool = True):
        super().__init__()
        if cfg.use_language and cfg.language.pretrained and load_pretrained:
            cfg = replace(cfg, language=pretrained_language_config(cfg.language))
        self.cfg = cfg
        W = cfg.width
        scale = torch.ones(cfg.ego_dim)
        scale[: min(len(EGO_SCALE), cfg.ego_dim)] = torch.tensor(EGO_SCALE[: cfg.ego_dim])
        self.register_buffer("ego_scale", scale, persistent=False)

        self.language = None
        self.tokenizer = None
        if cfg.use_language:
            if tokenizer is None and cfg.language.pretrained and load_pretrained:
                tokenizer = load_pretrained_tokenizer(cfg.language.pretrained)
            self.language = LanguageModel(cfg.language, tokenizer, load_pretrained)
            self.tokenizer = tokenizer
            H = self.language.hidden
            self.to_llm = nn.Linear(W, H)              # ego / goal tokens into the LLM
            self.plan_proj = nn.Linear(H, W)           # plan hidden state back to the model width
        visual_width = self.language.hidden if self.language is not None else W

        if cfg.use_cameras:
            self.backbone = Backbone(cfg.backbone, load_weights=load_pretrained)
            self.feat_proj = nn.Linear(self.backbone.out_channels, W)
            self.camera_pe = CameraPositionEncoding(cfg.position_encoding, W) if cfg.use_3d_pe else None
            self.adapter = VisualAdapter(cfg.adapter, W, cfg.cameras, visual_width, cfg.dropout)
            if not cfg.use_language:
                self.pool_proj = nn.Linear(W, W)

        self.ego_token = mlp([cfg.ego_dim + 2 * cfg.past_count + 4, W, W])
        self.goal_token = mlp([10, W, W])
        self.route_token = None
        if cfg.route_points:
            # joins the goal token; its output layer starts at zero, so a model warm-started from one
            # without a route begins exactly where that one was
            self.route_token = mlp([2 * cfg.route_points + 2, W, W])
            nn.init.zeros_(self.route_token[-1].weight)
            nn.init.zeros_(self.route_token[-1].bias)
        self.traj_query = nn.Parameter(torch.randn(W) * 0.02)
        self.fuse = mlp([2 * W, W, W])
        self.pose_pe = PosePositionEncoding(W)
        self.tca = TemporalCrossAttention(W, cfg.tca_heads, cfg.dropout) if cfg.use_tca else None
        self.decoder = CoarseToFineDecoder(cfg.decoder, cfg.width, cfg.horizon, cfg.dropout,
                                           use_sca=cfg.use_sca and cfg.use_cameras)

    # -- streaming memory -------------------------------------------------------------------------------
    @property
    def has_language(self) -> bool:
        return self.language is not None

    def new_memory(self, batch: int, device=None) -> Memory:
        return Memory.empty(batch, self.cfg.memory.size, self.cfg.width, device=device)

    def reset_memory(self, memory: Memory, mask: torch.Tensor) -> Memory:
        return memory.reset(mask)

    # -- parts ------------------------------------------------------------------------------------------
    def _perceive(self, batch: dict) -> tuple[torch.Tensor | None, torch.Tensor | float, torch.Tensor | None]:
        """-> image tokens (B,N,P,W), their 3D PE (B,N,P,W) (0.0 without), visual tokens (B,N*Q,W_vis)."""
        if not self.cfg.use_cameras:
            return None, 0.0, None
        images = batch["images"]
        if images.shape[1] != self.cfg.cameras:
            raise ConfigError(f"the model was built for {self.cfg.cameras} cameras, the batch has "
                              f"{images.shape[1]}", field="model.cameras")
        feats, grid = self.backbone(images)                               # (B,N,C,h,w), (h,w,2)
        feats = self.feat_proj(feats.flatten(3).transpose(2, 3))          # (B,N,P,W)
        pe = self.camera_pe(grid, batch["intrinsics"], batch["cam2ego"]) if self.camera_pe is not None else 0.0
        pe_adapter = pe if torch.is_tensor(pe) else torch.zeros_like(feats)
        return feats, pe, self.adapter(feats, pe_adapter)

    def _tokens(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        ego_pose = batch["ego_pose"].float()
        past = batch["past"].float()
        if self.training and self.cfg.past_dropout > 0.0:           # see ModelConfig.past_dropout
            keep = torch.rand(past.shape[0], 1, 1, device=past.device) >= self.cfg.past_dropout
            past = past * keep.to(past.dtype)
        ego = self.ego_token(ego_features(batch["ego"].float(), past, ego_pose, self.ego_scale))
        goal = self.goal_token(goal_features(batch["goal"].float(), ego_pose))
        if self.route_token is not None:
            goal = goal + self.route_token(route_features(batch["route"].float(), batch["route_info"].float(),
                                                          ego_pose))
        return ego, goal                                                   # (B,W) each

    def _llm_context(self, visual, ego, goal) -> torch.Tensor:
        parts = ([visual] if visual is not None else []) + [self.to_llm(ego)[:, None], self.to_llm(goal)[:, None]]
        return torch.cat(parts, dim=1)                                     # (B, N*Q + 2, W_llm)

    # -- forward ----------------------------------------------------------------------------------------
    def forward(self, batch: dict, memory: Memory | None, answers: list[str] | None = None) -> tuple[dict, Memory]:
        """One frame per batch element -> ({"trajectories", "trajectory", "lm_loss"}, memory with this
        frame's ego query pushed). memory None: a fresh one. answers: teacher-forced descriptions."""
        feats, pe, visual = self._perceive(batch)
        ego, goal = self._tokens(batch)
        B = ego.shape[0]
        if memory is None:
            memory = self.new_memory(B, ego.device)
        lm_loss = None
        if self.language is not None:
            weight = batch.get("valid")
            plan, lm_loss = self.language(self._llm_context(visual, ego, goal), answers, weight)
            ctx = self.plan_proj(plan)
        elif visual is not None:
            ctx = self.pool_proj(visual.mean(dim=1))
        else:
            ctx = ego.new_zeros(B, self.cfg.width)
        q0 = self.fuse(torch.cat([ctx, self.traj_query + ego + goal], dim=-1))      # (B,W) initial ego query

        ego_pose = batch["ego_pose"].float()
        pe_now = self.pose_pe(ego_pose.new_zeros(B, 3))                    # the current pose in its own frame
        h = q0
        if self.tca is not None:
            pe_hist = self.pose_pe(memory.relative_poses(ego_pose))        # (B,K,W)
            h = self.tca(q0, pe_now, memory.feats, pe_hist, memory.valid)
        memory = memory.push(q0, ego_pose)

        if feats is not None and self.cfg.use_sca:
            kv, pe_kv = feats.flatten(1, 2), (pe.flatten(1, 2) if torch.is_tensor(pe) else 0.0)   # (B,N*P,W)
            trajectories = self.decoder(h, pe_now, kv, pe_kv)
        else:
            trajectories = self.decoder(h, pe_now)
        return {"trajectories": trajectories, "trajectory": trajectories[-1], "lm_loss": lm_loss}, memory

    @torch.no_grad()
    def describe(self, batch: dict, memory: Memory | None = None) -> list[str]:
        """Greedy scene description for every batch element (the memory is not used or changed: the
        language model reads the current frame only)."""
        if self.language is None:
            raise RuntimeError("this model has no language model (use_language = false)")
        _, _, visual = self._perceive(batch)
        ego, goal = self._tokens(batch)
        return self.language.generate(self._llm_context(visual, ego, goal))
