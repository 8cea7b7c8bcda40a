import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from parkpilot.episode import EpisodeConfig, route_distance, sample_episode
from parkpilot.geometry import footprint
from parkpilot.types import VehicleParams


def test_same_seed_same_episode(default_scene):
    a = sample_episode(default_scene, 42)
    b = sample_episode(default_scene, 42)
    assert a == b
    assert a.rng("imu").random() == b.rng("imu").random()


def test_an_episode_does_not_depend_on_the_scene_caches():
    """Sampling keeps scene-only answers between episodes (a slot's access point on the graph, the
    start candidates): an episode drawn on a freshly loaded scene equals one drawn after many others."""
    from parkpilot.scene import load_scene
    from tests.conftest import ROOT
    warm = load_scene(ROOT / "scenes" / "mixed.toml")
    for seed in range(6):
        sample_episode(warm, seed, EpisodeConfig(distance_class="long" if seed % 2 else "short"))
    for seed, dclass in ((3, "long"), (4, "short")):
        cold = load_scene(ROOT / "scenes" / "mixed.toml")
        assert sample_episode(cold, seed, EpisodeConfig(distance_class=dclass)) == \
            sample_episode(warm, seed, EpisodeConfig(distance_class=dclass))
    g = warm.graph
    assert all(g.slot_access(s) == g._slot_access(s) for s in warm.slots)


def test_different_seeds_differ(default_scene):
    eps = [sample_episode(default_scene, s) for s in range(5)]
    assert len({e.occupied for e in eps}) == 5
    assert len({(e.start.x, e.start.y) for e in eps}) == 5


def test_named_streams_are_independent(default_scene):
    e = sample_episode(default_scene, 1)
    assert e.rng("imu").random() != e.rng("gnss").random()


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["short", "long"]), st.floats(0.0, 1.0))
def test_episode_invariants(default_scene, seed, dclass, occ):
    cfg = EpisodeConfig(occupancy=occ, distance_class=dclass)
    e = sample_episode(default_scene, seed, cfg)
    assert e.target.id not in e.occupied
    assert len(e.occupied) == round(occ * (len(default_scene.slots) - 1))
    lo, hi = (cfg.short_min_m, cfg.short_max_m) if dclass == "short" else (cfg.long_min_m, cfg.long_max_m)
    assert lo <= e.route_distance_m <= hi
    p = VehicleParams()
    body = Polygon(footprint(e.start, p.length, p.width, p.rear_overhang))
    assert default_scene.drivable.contains(body)
    for car in e.parked:
        assert not body.intersects(Polygon(car.corners()))


def test_start_faces_along_its_route(default_scene):
    e = sample_episode(default_scene, 3, EpisodeConfig(distance_class="long"))
    loc = default_scene.graph.locate(e.start.xy)
    _, yaw = route_distance(default_scene, loc, e.target)
    assert abs(math.remainder(e.start.yaw - yaw, 2 * math.pi)) < math.radians(15)


def test_bad_episode_config_is_a_clear_error():
    from parkpilot.errors import ConfigError
    with pytest.raises(ConfigError, match="occupancy"):
        EpisodeConfig(occupancy=1.5)
    with pytest.raises(ConfigError, match="distance_class"):
        EpisodeConfig(distance_class="medium")


def test_compact_short_range(compact_scene):
    for seed in range(5):
        e = sample_episode(compact_scene, seed)
        assert e.route_distance_m <= 20.0
