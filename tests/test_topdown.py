import numpy as np

from parkpilot.episode import sample_episode
from parkpilot.geometry import Pose2
from parkpilot.viz.topdown import Overlay, TopDownConfig, TopDownRenderer, save_png


def test_topdown_draws_ego_target_and_overlay(tmp_path, compact_scene):
    e = sample_episode(compact_scene, 2)
    r = TopDownRenderer(compact_scene, e, config=TopDownConfig(px_per_m=10))
    empty = r.render(None)
    with_ego = r.render(e.start, [Overlay(np.array([[e.start.x, e.start.y], [e.target.x, e.target.y]]),
                                          (0, 0, 255), 3)])
    assert (with_ego != empty).any()
    # the overlay line is drawn in pure red somewhere between start and target
    assert ((with_ego[..., 2] > 200) & (with_ego[..., 1] < 50) & (with_ego[..., 0] < 50)).sum() > 20
    crop = r.render(e.start, center=e.start.xy, view_m=(20.0, 15.0))
    assert crop.shape == (150, 200, 3)
    out = tmp_path / "view.png"
    save_png(out, with_ego)
    assert out.stat().st_size > 1000


def test_crop_outside_the_scene_is_ground(compact_scene):
    r = TopDownRenderer(compact_scene)
    crop = r.render(Pose2(1000.0, 1000.0, 0.0), center=(1000.0, 1000.0), view_m=(10.0, 10.0))
    assert crop.shape == (80, 80, 3) and len(np.unique(crop.reshape(-1, 3), axis=0)) == 1
