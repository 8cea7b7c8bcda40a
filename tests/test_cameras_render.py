"""Surround renderer: projection consistency with project_points, objects in the right camera, near-plane
clipping, determinism, per-episode variation, and a PNG mosaic for eyeballing."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.geometry import Pose2, rect_corners
from parkpilot.scene import parse_scene
from parkpilot.sim.cameras import (MeshConfig, RendererConfig, SurroundRenderer, default_rig, mosaic,
                                   pixel_rays, project_points)
from parkpilot.sim.world import Obstacle, World

NAMES = ("front", "rear", "left", "right")
# No cast shadows or stains: a test object then changes exactly the pixels it covers.
PLAIN = RendererConfig(mesh=MeshConfig(shadows=False, stains=False))

# A lot without slot paint, so every visible bit of ground inside it must be bare asphalt.
PLAIN_LOT = """
[scene]
name = "plain"
schema_version = 1
[lot]
boundary = [[0.0, 0.0], [60.0, 0.0], [60.0, 40.0], [0.0, 40.0]]
[[lot.rows]]
name = "A"
first_center = [10.0, 2.5]
heading_deg = -90.0
along_deg = 0.0
count = 2
slot_width = 2.5
slot_length = 5.0
markings = "none"
[[lot.aisles]]
name = "main"
points = [[4.0, 8.75], [54.0, 8.75]]
width = 6.5
[[lot.entrances]]
name = "gate"
position = [0.0, 8.75]
width = 6.0
road = "access"
[[roads]]
name = "access"
points = [[4.0, 8.75], [-40.0, 8.75]]
width = 6.0
"""


@pytest.fixture(scope="module")
def episode(default_scene):
    return sample_episode(default_scene, 0)


@pytest.fixture(scope="module")
def obstacles(default_scene, episode):
    return World(default_scene, episode).obstacles


def _diff(a: dict, b: dict) -> dict:
    return {n: np.any(a[n] != b[n], axis=2) for n in NAMES}


def _box(name: str, pose: Pose2, length: float, width: float, height: float, kind: str = "pillar",
         color=(255, 0, 255)) -> Obstacle:
    return Obstacle(kind, name, rect_corners(pose.x, pose.y, pose.yaw, length, width), True, height, color)


def test_marker_lands_on_the_projected_pixel_in_one_camera(default_scene, episode):
    pose = Pose2(28.0, 8.75, 0.4)
    rig = default_rig()
    empty = SurroundRenderer(default_scene, episode, [], rig, PLAIN).render(pose)
    targets = {"front": (8.0, 0.3), "rear": (-5.0, -0.4), "left": (2.5, 5.0), "right": (1.5, -5.0)}
    for want, (ex, ey) in targets.items():
        w = pose.compose(Pose2(ex, ey, 0.0))
        marker = _box("marker", Pose2(w.x, w.y, 0.0), 0.2, 0.2, 0.3)
        views = SurroundRenderer(default_scene, episode, [marker], rig, PLAIN).render(pose)
        changed = _diff(views, empty)
        assert [n for n in NAMES if changed[n].any()] == [want]
        cam = next(c for c in rig if c.name == want)
        # The marker's corners, in the ego frame, bound the changed pixels (2 px: edge pixels are
        # filled inclusively and anti-aliasing spreads one more).
        corners_w = np.array([(*xy, z) for xy in marker.points for z in (0.0, 0.3)])
        corners_e = np.column_stack([pose.inverse_transform_points(corners_w[:, :2]), corners_w[:, 2]])
        uv, ok = project_points(cam, corners_e)
        assert ok.all()
        vs, us = np.nonzero(changed[want])
        assert us.min() >= uv[:, 0].min() - 2.0 and us.max() <= uv[:, 0].max() + 2.0
        assert vs.min() >= uv[:, 1].min() - 2.0 and vs.max() <= uv[:, 1].max() + 2.0
        # And its centre is drawn where project_points says.
        (cu, cv), = project_points(cam, np.array([[ex, ey, 0.15]]))[0]
        assert changed[want][int(round(cv)), int(round(cu))]
        assert abs(us.mean() - cu) < 1.5 and abs(vs.mean() - cv) < 1.5


def test_car_ahead_in_front_camera_and_behind_in_rear(default_scene, episode, obstacles):
    pose = Pose2(20.0, 8.75, 0.0)                     # south aisle, heading east, rows on both sides
    base = SurroundRenderer(default_scene, episode, obstacles, None, PLAIN).render(pose)
    for where, dx in (("front", 10.0), ("rear", -7.0)):
        c = pose.compose(Pose2(dx, 0.0, 0.0))
        car = _box("extra", c, 4.5, 1.8, 1.5, kind="parked_car", color=(40, 40, 200))
        views = SurroundRenderer(default_scene, episode, obstacles + [car], None, PLAIN).render(pose)
        changed = _diff(views, base)
        assert [n for n in NAMES if changed[n].any()] == [where]
        assert changed[where].sum() > 150                 # a car, not a speck
        cam = next(cal for cal in default_rig() if cal.name == where)
        (u, v), = project_points(cam, np.array([[dx, 0.0, 0.75]]))[0]
        assert changed[where][int(round(v)), int(round(u))]


def test_ground_behind_the_camera_is_clipped_not_mirrored():
    scene = parse_scene(PLAIN_LOT, "plain.toml")
    episode = sample_episode(scene, 3, EpisodeConfig(occupancy=0.0))
    rig = default_rig()
    r = SurroundRenderer(scene, episode, [], rig, PLAIN)
    lot_color = np.array(r.appearance.flat(r.appearance.lot_asphalt))
    bg = {cam.cal.name: cam.background for cam in r._cams}
    for pose in (Pose2(30.0, 20.0, 0.0), Pose2(30.0, 20.0, 2.2), Pose2(25.0, 15.0, -1.0)):
        views = r.render(pose)
        for cal in rig:
            img = views[cal.name]
            assert img.shape == (cal.height, cal.width, 3) and img.dtype == np.uint8
            rays = pixel_rays(cal)
            up = rays[..., 2] > math.sin(math.radians(2.0))
            # Nothing stands on this ground: every pixel looking up is untouched sky.
            np.testing.assert_array_equal(img[up], bg[cal.name][up])
            # Every pixel that sees the lot within 8 m is bare asphalt, including those just in
            # front of the bumper where the lot polygon passes behind the camera.
            down = rays[..., 2] < -0.05
            t = cal.z / np.maximum(-rays[..., 2], 1e-9)
            near = down & (t * np.linalg.norm(rays[..., :2], axis=-1) < 8.0)
            assert near.sum() > 0.25 * cal.width * cal.height
            assert (img[near] == lot_color).all()


def test_camera_against_or_inside_a_wall(default_scene, episode, obstacles):
    r = SurroundRenderer(default_scene, episode, obstacles, None, PLAIN)
    # Front camera 0.3 m from the south wall (y = 0), facing it: the image centre is the wall.
    views = r.render(Pose2(30.0, 0.3 + r.rig[0].x, -0.5 * math.pi))
    wall = r.appearance.shade(r.appearance.wall, (0.0, 1.0, 0.0))
    assert tuple(int(c) for c in views["front"][60, 80]) == wall
    # Cameras sitting exactly in wall planes and lot corners: no exception, sane images.
    for pose in (Pose2(30.0, 0.0, 0.0), Pose2(0.0, 0.0, 0.7), Pose2(-0.9, 17.0, math.pi)):
        for img in r.render(pose).values():
            assert img.shape == (120, 160, 3) and img.dtype == np.uint8


def test_render_is_deterministic_for_a_seed(default_scene, episode, obstacles):
    pose = episode.start
    a = SurroundRenderer(default_scene, episode, obstacles).render(pose)
    b = SurroundRenderer(default_scene, episode, World(default_scene, episode).obstacles).render(pose)
    r = SurroundRenderer(default_scene, episode, obstacles)
    c1, c2 = r.render(pose), r.render(pose)
    for n in NAMES:
        assert np.array_equal(a[n], b[n]) and np.array_equal(c1[n], c2[n]) and np.array_equal(a[n], c1[n])


def test_a_mesh_does_not_depend_on_what_was_built_before(default_scene, compact_scene, episode, obstacles):
    """The lot's ground, paint and walls are kept per scene between episodes and only coloured afresh
    (render_mesh._static_flats, _wall_pieces): a mesh built on warm caches, after other scenes and other
    looks of the same lot, equals one built on cold caches, face for face and colour for colour."""
    import dataclasses

    from parkpilot.sim import render_mesh

    def cold_caches():
        render_mesh._STATIC_FLATS.clear()
        render_mesh._WALL_PIECES.clear()

    cold_caches()
    cold = SurroundRenderer(default_scene, episode, obstacles).mesh
    cold_caches()
    for scene, seed in ((compact_scene, 1), (default_scene, 5)):
        ep = sample_episode(scene, seed)
        SurroundRenderer(scene, ep, World(scene, ep).obstacles)
    warm = SurroundRenderer(default_scene, episode, obstacles).mesh
    for f in dataclasses.fields(cold):
        a, b = getattr(cold, f.name), getattr(warm, f.name)
        assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), f.name
    # Shades are kept per (base colour, normal) within a mesh: two cars parked alike keep their own paint.
    app = render_mesh.Appearance()
    builder = render_mesh.MeshBuilder(app)
    paints = ((200.0, 40.0, 40.0), (40.0, 200.0, 40.0))
    for x, paint in zip((0.0, 10.0), paints):
        builder.car(x, 0.0, 0.3, 4.5, 1.8, 1.5, paint, True)
    m = builder.build()
    for obj, paint in enumerate(paints):
        tops = {c for c, o, t, nz in zip(m.colors, m.obj, m.tier, m.normal[2])
                if o == obj and t == render_mesh.BODY and nz == 1.0}
        assert tops == {app.shade(paint, (0.0, 0.0, 1.0))}


def test_appearance_varies_between_episodes(default_scene):
    pose = Pose2(30.0, 25.25, math.pi)
    views = []
    for seed in (1, 2):
        ep = sample_episode(default_scene, seed)
        r = SurroundRenderer(default_scene, ep, [])        # no cars: only the look can differ
        views.append(r.render(pose))
    for n in NAMES:
        assert np.mean(np.any(views[0][n] != views[1][n], axis=2)) > 0.5
    fixed = RendererConfig(appearance_variation=False, mesh=MeshConfig(stains=False))
    same = [SurroundRenderer(default_scene, sample_episode(default_scene, s), [], None, fixed).render(pose)
            for s in (1, 2)]
    assert all(np.array_equal(same[0][n], same[1][n]) for n in NAMES)


def test_other_resolutions_scenes_and_mosaic(compact_scene, default_scene, episode, obstacles, tmp_path):
    ep = sample_episode(compact_scene, 4)
    small = SurroundRenderer(compact_scene, ep, None, default_rig(64, 48)).render(ep.start)
    assert all(img.shape == (48, 64, 3) for img in small.values())
    r = SurroundRenderer(default_scene, episode, obstacles, default_rig(), RendererConfig(antialias=False))
    views = r.render(episode.start)
    out = tmp_path / "cameras.png"
    grid = mosaic(views, scale=2)
    assert cv2.imwrite(str(out), grid)
    back = cv2.imread(str(out))
    assert back.shape == (2 * 240 + 2, 2 * 320 + 2, 3)
    # Something other than sky and bare ground in every view of an occupied lot.
    for n in NAMES:
        assert len(np.unique(views[n].reshape(-1, 3), axis=0)) > 8
