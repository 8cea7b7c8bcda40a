"""The planner the policy driver calls: it holds a trained ParkingTransformer and its streaming memory.

    planner = Planner.load("models/parkpilot-cpu")        # or any training checkpoint folder
    planner.reset(cameras, vehicle_params)                 # per episode
    result = planner.plan(ego, bundle, goal_slot)          # -> PlanResult(trajectory, description, latency_s)

`plan` takes what a real car has: the EKF estimate, the latest sensor bundle (camera frames, kept from the
last bundle that had them), the goal slot, the camera calibrations and, for a model with route guidance,
the map (navigation.py); never ground truth. It builds the
model's inputs with the same feature builders as the dataset, so training and driving see the same
numbers. One forward pass per plan, no text generation; the scene description is generated only when
asked (`describe=True`, e.g. about once a second for the HUD). The memory takes a new entry every
`memory_interval_s` (the spacing of the frames the model was trained on), so a step costs the same after 10
or 10,000 frames.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from parkpilot.camera_geometry import camera_to_ego
from parkpilot.errors import CheckpointError, ConfigError
from parkpilot.learning import checkpoint as ckpt
from parkpilot.learning.data.features import ego_vector, goal_vector, past_points
from parkpilot.learning.model.parking_transformer import ParkingTransformer
from parkpilot.learning.run_config import RunConfig
from parkpilot.navigation import GuideConfig, RouteGuide
from parkpilot.types import CameraCalibration, EgoState, SensorBundle, Slot, Trajectory, VehicleParams

CAMERA_PERIOD_S = 0.1            # recordings carry camera frames at 10 Hz: one dataset frame each


@dataclass(frozen=True)
class PlanResult:
    trajectory: Trajectory          # 30 (x, y) ego-frame points of the ego pose at plan time, dt apart
    description: str | None
    latency_s: float


class Planner:
    def __init__(self, model: ParkingTransformer, run: RunConfig, *, source: str = "", device=None):
        self.model = model.eval()
        self.run, self.source = run, source
        self.device = torch.device(device or "cpu")
        self.model.to(self.device)
        self.step_s = run.data.future_step_s
        self.memory_interval_s = run.train.frame_stride * CAMERA_PERIOD_S
        self.history_s = run.data.past_step_s * run.data.past_count + 1.0
        self._cams: list[CameraCalibration] = []
        self._params = VehicleParams()
        # True: the model sees no past track (zeros, what model.past_dropout trains it for): it must plan
        # from the cameras, the ego state and the goal instead of extrapolating its own motion
        self.hide_past = False
        self._scene = None
        self.reset()

    @staticmethod
    def load(folder: str | Path, *, device=None) -> "Planner":
        folder = Path(folder)
        ckpt.read_provenance(folder)
        run = ckpt.read_run_config(folder, RunConfig)
        tokenizer = ckpt.load_tokenizer(folder) if run.model.use_language else None
        if run.model.use_language and tokenizer is None:
            raise CheckpointError("the model has a language model but the checkpoint has no tokenizer/",
                                  source=str(folder))
        # every weight is in model.safetensors: build from the config alone, read no other folder
        model = ParkingTransformer(run.model, tokenizer, load_pretrained=False)
        ckpt.load_weights(folder, model)
        return Planner(model, run, source=str(folder), device=device)

    # --- per episode ----------------------------------------------------------------------------

    def reset(self, cameras: list[CameraCalibration] | None = None, params: VehicleParams | None = None, *,
              hide_past: bool | None = None, scene=None) -> None:
        """`scene`: the map, for a model with route guidance (model.route_points > 0; kept until replaced)."""
        if scene is not None:
            self._scene = scene
        if hide_past is not None:
            self.hide_past = hide_past
        if cameras is not None:
            self._cams = list(cameras)
        if params is not None:
            self._params = params
        self.memory = self.model.new_memory(1, self.device)
        self._history: deque[tuple[float, float, float, float]] = deque()
        self._frames: dict[str, np.ndarray] = {}
        self._last_push = -np.inf
        self._guide: RouteGuide | None = None          # built at the first plan, for its goal
        self._guide_goal: Slot | None = None

    # --- every planning step --------------------------------------------------------------------

    def observe(self, ego: EgoState, bundle: SensorBundle | None) -> None:
        """Keep the pose history and the latest camera frames (call every tick, or at least per plan)."""
        if bundle is not None:
            for name, frame in bundle.cameras.items():
                self._frames[name] = frame.image
        if not self._history or ego.t > self._history[-1][0]:
            self._history.append((ego.t, ego.x, ego.y, ego.yaw))
        while self._history and self._history[0][0] < ego.t - self.history_s:
            self._history.popleft()

    def ready(self) -> bool:
        """True once a frame of every camera the model needs has arrived."""
        return not self.run.model.use_cameras or all(c.name in self._frames for c in self._cams)

    @torch.no_grad()
    def plan(self, ego: EgoState, bundle: SensorBundle | None, goal: Slot, *, describe: bool = False
             ) -> PlanResult:
        t0 = time.perf_counter()
        self.observe(ego, bundle)
        if not self.ready():
            missing = [c.name for c in self._cams if c.name not in self._frames]
            raise RuntimeError(f"no image yet from camera(s) {', '.join(missing)}")
        batch = self._batch(ego, goal)
        out, memory = self.model(batch, self.memory, answers=None)
        if ego.t - self._last_push >= self.memory_interval_s - 1e-6:
            self.memory, self._last_push = memory, ego.t
        points = out["trajectory"][0].float().cpu().numpy().astype(float)
        text = self.model.describe(batch, self.memory)[0] if describe and self.model.has_language else None
        return PlanResult(Trajectory(points, self.step_s, ego.t), text, time.perf_counter() - t0)

    def _batch(self, ego: EgoState, goal: Slot) -> dict:
        hist = np.array(self._history, dtype=float)
        pose_now = np.array([ego.x, ego.y, ego.yaw])
        past = past_points(hist[:, 0], hist[:, 1:], ego.t, pose_now, step=self.run.data.past_step_s,
                           count=self.run.data.past_count)
        if self.hide_past:
            past = np.zeros_like(past)
        d = self.device
        batch = {
            "ego": torch.as_tensor(ego_vector(ego, self._params), device=d)[None],
            "past": torch.as_tensor(past, dtype=torch.float32, device=d)[None],
            "ego_pose": torch.as_tensor(pose_now, dtype=torch.float32, device=d)[None],
            "goal": torch.as_tensor(goal_vector(goal), dtype=torch.float32, device=d)[None],
            "first": torch.tensor([len(self._history) <= 1], device=d),
            "valid": torch.ones(1, device=d),
        }
        if self.run.model.route_points:
            route = self._route(ego, goal)
            batch["route"] = torch.as_tensor(route.points, dtype=torch.float32, device=d)[None]
            batch["route_info"] = torch.tensor([[route.left_m, float(route.ok)]], dtype=torch.float32, device=d)
        if self.run.model.use_cameras:
            imgs = [cv2.cvtColor(self._frames[c.name], cv2.COLOR_BGR2RGB).transpose(2, 0, 1) for c in self._cams]
            batch["images"] = torch.from_numpy(np.stack(imgs)).to(d)[None]
            batch["intrinsics"] = torch.as_tensor(np.stack([c.K for c in self._cams]), dtype=torch.float32,
                                                  device=d)[None]
            batch["cam2ego"] = torch.as_tensor(np.stack([camera_to_ego(c) for c in self._cams]),
                                               dtype=torch.float32, device=d)[None]
        return batch

    def _route(self, ego: EgoState, goal: Slot):
        if self._scene is None:
            raise ConfigError("this model follows a route (model.route_points > 0) and needs the map: "
                              "give the driver the scene", source=self.source, field="scene")
        if self._guide is None or self._guide_goal != goal:
            d = self.run.data
            self._guide = RouteGuide.for_slot(self._scene, goal, self._params,
                                              GuideConfig(points=d.route_points, spacing_m=d.route_spacing_m))
            self._guide_goal = goal
        return self._guide.ahead(ego.x, ego.y, ego.yaw)
