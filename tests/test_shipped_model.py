"""The checkpoints that ship in models/: parkpilot-cpu/ (what eval and drive load without --model) and its
no-cameras ablation parkpilot-cpu-no-cameras/: small enough to commit, their provenance complete, and they
plan through the real Planner."""
from __future__ import annotations

import numpy as np
import pytest

from parkpilot.learning import checkpoint as ckpt
from parkpilot.learning.ship import scheme_of
from parkpilot.paths import SHIPPED_MODEL, shipped_model

MAX_BYTES = 15 * 1024 * 1024
NO_CAMERAS = SHIPPED_MODEL.parent / "parkpilot-cpu-no-cameras"
FOLDERS = pytest.mark.parametrize("folder", [SHIPPED_MODEL, NO_CAMERAS], ids=lambda f: f.name)


def test_the_default_planner_is_the_camera_model():
    from parkpilot.commands.eval import check_ablation
    assert shipped_model() == str(SHIPPED_MODEL)
    assert check_ablation(str(SHIPPED_MODEL), None)["use_cameras"]
    assert not check_ablation(str(NO_CAMERAS), "no-cameras")["use_cameras"]
    assert set(ckpt.read_provenance(NO_CAMERAS)["figures_shipped"]) == {"eval_short"}   # measured on this file


@FOLDERS
def test_the_shipped_model_is_small_and_says_where_it_came_from(folder):
    size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    assert size <= MAX_BYTES
    prov = ckpt.read_provenance(folder)
    assert prov["shipped"]["weights"] == scheme_of(folder / ckpt.MODEL_FILE) == "int8"
    assert len(prov["shipped"]["source_sha256"]) == 64
    assert prov["steps"] > 0 and prov["train_minutes"] > 0 and prov["git_commit"]
    assert prov["data"] and all(len(d["sha256"]) == 64 for d in prov["data"])
    assert prov["figures"]["metrics"]["all"]["l2"] > 0
    assert not (folder / ckpt.STATE_TENSORS).exists()     # no optimiser state in the repository


@FOLDERS
def test_the_shipped_model_plans_one_step(default_scene, folder):
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.learning.planner import Planner
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
    from parkpilot.types import VehicleParams
    p = VehicleParams()
    ep = sample_episode(default_scene, 1_000_000, EpisodeConfig(distance_class="short"), p)
    veh = SimVehicle(default_scene, ep, p, SimVehicleConfig(render_cameras=True))
    planner = Planner.load(folder)
    planner.reset(veh.cameras, p, scene=default_scene)      # the map: for a model with route guidance
    ekf, ego, bundle = Ekf(p), None, None
    while ego is None or not planner.ready():
        bundle = veh.read()
        ego = ekf.process(bundle) or ego
        if ego is not None:
            planner.observe(ego, bundle)
    res = planner.plan(ego, bundle, ep.target, describe=True)
    assert res.trajectory.points.shape == (30, 2) and np.isfinite(res.trajectory.points).all()
    assert isinstance(res.description, str) and res.description
