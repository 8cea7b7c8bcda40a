"""The checkpoint that ships in models/parkpilot-cpu/: small enough to commit, its provenance complete,
and it plans through the real Planner (what eval and drive load without --model)."""
from __future__ import annotations

import numpy as np

from parkpilot.learning import checkpoint as ckpt
from parkpilot.learning.ship import scheme_of
from parkpilot.paths import SHIPPED_MODEL, shipped_model

MAX_BYTES = 15 * 1024 * 1024


def test_the_shipped_model_is_small_and_says_where_it_came_from():
    assert shipped_model() == str(SHIPPED_MODEL)
    size = sum(f.stat().st_size for f in SHIPPED_MODEL.rglob("*") if f.is_file())
    assert size <= MAX_BYTES
    prov = ckpt.read_provenance(SHIPPED_MODEL)
    assert prov["shipped"]["weights"] == scheme_of(SHIPPED_MODEL / ckpt.MODEL_FILE) == "int8"
    assert len(prov["shipped"]["source_sha256"]) == 64
    assert prov["steps"] > 0 and prov["train_minutes"] > 0 and prov["git_commit"]
    assert prov["data"] and all(len(d["sha256"]) == 64 for d in prov["data"])
    assert prov["figures"]["metrics"]["all"]["l2"] > 0
    assert not (SHIPPED_MODEL / ckpt.STATE_TENSORS).exists()     # no optimiser state in the repository


def test_the_shipped_model_plans_one_step(default_scene):
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.learning.planner import Planner
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
    from parkpilot.types import VehicleParams
    p = VehicleParams()
    ep = sample_episode(default_scene, 1_000_000, EpisodeConfig(distance_class="short"), p)
    veh = SimVehicle(default_scene, ep, p, SimVehicleConfig(render_cameras=True))
    planner = Planner.load(SHIPPED_MODEL)
    planner.reset(veh.cameras, p)
    ekf, ego, bundle = Ekf(p), None, None
    while ego is None or not planner.ready():
        bundle = veh.read()
        ego = ekf.process(bundle) or ego
        if ego is not None:
            planner.observe(ego, bundle)
    res = planner.plan(ego, bundle, ep.target, describe=True)
    assert res.trajectory.points.shape == (30, 2) and np.isfinite(res.trajectory.points).all()
    assert isinstance(res.description, str) and res.description
