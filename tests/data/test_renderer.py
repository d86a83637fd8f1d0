"""Renderer: painted lines land where the map says, determinism, shapes, sky, odd cameras."""

from pathlib import Path

import numpy as np
import pytest

from insmapper_ros.data.av2 import load_av2_log
from insmapper_ros.data.builtin_rigs import av2_ring_rig, nuscenes_rig
from insmapper_ros.errors import CalibrationError, ConfigError, InputError
from insmapper_ros.geometry import invert_transform, make_transform, transform_points
from insmapper_ros.render.renderer import Renderer
from insmapper_ros.rig import CameraModel, Rig
from insmapper_ros.vector_map import PaintedLine, VectorMap
from insmapper_ros.world import EgoPose, World
from insmapper_ros.worlds.procedural import generate_world

# base_link <- optical for a camera looking along base +x: optical z = x, x = -y, y = -z.
OPTICAL_IN_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# Deliberately asymmetric about the ego's x axis, so a mirrored image cannot pass.
SOLID_WHITE_Y = (-5.25, 6.0)
SOLID_YELLOW_Y = (0.5,)
DASHED_Y = (-2.6, 3.2)
ASPHALT_Y = (-3.9, -1.3, 1.85, 4.6)  # lane centres, >= 1.3 m from any paint


def yaw(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera(name, yaw_deg=0.0, width=320, height=180, fov_deg=70.0, pitch_up_deg=0.0,
           z=1.5):
    fx = 0.5 * width / np.tan(np.radians(0.5 * fov_deg))
    k = np.array([[fx, 0.0, 0.5 * width], [0.0, fx, 0.5 * height], [0.0, 0.0, 1.0]])
    # Pitch up about base y (a positive angle about -y lifts the optical axis).
    c, s = np.cos(np.radians(pitch_up_deg)), np.sin(np.radians(pitch_up_deg))
    pitch = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    rotation = yaw(yaw_deg) @ pitch @ OPTICAL_IN_BASE
    return CameraModel(name, k, width, height, make_transform(rotation, [1.0, 0.0, z]))


def ring_rig(count, width=160, height=90):
    names = [f'cam_{i}' for i in range(count)]
    return Rig('ring', tuple(camera(n, 360.0 * i / count, width, height)
                             for i, n in enumerate(names)))


def line(y, **kw):
    xs = np.linspace(-120.0, 120.0, 49)
    return PaintedLine(np.stack([xs, np.full_like(xs, y)], axis=1), **kw)


@pytest.fixture(scope='module')
def road_map():
    dividers = ([line(y, color='white') for y in SOLID_WHITE_Y]
                + [line(y, color='yellow') for y in SOLID_YELLOW_Y]
                + [line(y, style='dashed') for y in DASHED_Y])
    road = np.array([[-120.0, -6.5], [120.0, -6.5], [120.0, 7.2], [-120.0, 7.2]])
    crossing = np.array([[40.0, -6.5], [44.0, -6.5], [44.0, 6.5], [40.0, 6.5]])
    return VectorMap('straight', dividers=tuple(dividers), crossings=(crossing,),
                     drivable_areas=(road,))


@pytest.fixture(scope='module')
def front_renderer():
    # 640 px wide: 0.11-0.2 m paint is 3-5 px wide at 10 m, 2-3 px at 17 m.
    # No occluders: parked cars may stand on the edge lines this module checks.
    return Renderer(Rig('front', (camera('cam_front', width=640, height=360),)),
                    max_distance_m=30.0, obstacles=False)


def project(cam, map_from_base, points_map):
    """(N, 3) map points -> (N, 2) integer pixels and a mask of those in view."""
    optical = transform_points(invert_transform(map_from_base @ cam.base_from_optical),
                               points_map)
    uvw = optical @ cam.intrinsics.T
    uv = np.round(uvw[:, :2] / np.maximum(uvw[:, 2:3], 1e-9)).astype(int)
    ok = ((optical[:, 2] > 0.5) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width)
          & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height))
    return uv, ok


def samples(ys, xs, z=0.0):
    return np.array([[x, y, z] for y in ys for x in xs])


def pixel_values(image, cam, pose, points):
    uv, ok = project(cam, pose, points)
    assert ok.all(), 'test points should be in view'
    return image[uv[:, 1], uv[:, 0]].astype(float)


def road_reference(image, cam, pose, points, ground=None):
    """Per point: brightness of the road 0.4 m to either side (same lighting, shadow, haze)."""
    sides = []
    for dy in (-0.4, 0.4):
        beside = points + [0.0, dy, 0.0]
        if ground is not None:
            beside[:, 2] = ground(beside[:, :2])
        sides.append(pixel_values(image, cam, pose, beside).mean(axis=1))
    return 0.5 * (sides[0] + sides[1])


def brighter(values, reference):
    """Paint criterion: clearly brighter than the road beside it, in dark frames too."""
    return values > 1.15 * reference + 8.0


def paint_and_asphalt(image, cam, pose, ground=None):
    xs = np.arange(11.0, 18.0, 0.5)
    sets = {}
    for name, ys in (('white', SOLID_WHITE_Y), ('yellow', SOLID_YELLOW_Y),
                     ('asphalt', ASPHALT_Y)):
        points = samples(ys, xs)
        if ground is not None:
            points[:, 2] = ground(points[:, :2])
        sets[name] = (pixel_values(image, cam, pose, points),
                      road_reference(image, cam, pose, points, ground))
    return sets


@pytest.mark.parametrize('seed', range(8))
def test_projected_dividers_land_on_paint_and_lanes_on_asphalt(road_map, front_renderer, seed):
    pose = np.eye(4)
    cam = front_renderer.rig.cameras[0]
    (image,) = front_renderer.render(road_map, pose, seed=seed)
    sets = paint_and_asphalt(image, cam, pose)
    white, white_ref = sets['white']
    yellow, yellow_ref = sets['yellow']
    asphalt, asphalt_ref = sets['asphalt']
    assert np.mean(brighter(white.mean(axis=1), white_ref)) > 0.9
    assert np.mean(white[:, 2] > white_ref + 8) > 0.9  # white, not yellow: blue is bright too
    assert np.mean(brighter(yellow[:, 0], yellow_ref)) > 0.9
    assert np.mean(yellow[:, 0] - yellow[:, 2] > 20) > 0.9  # yellow: red well above blue
    assert np.mean(brighter(asphalt.mean(axis=1), asphalt_ref)) < 0.05


def test_sloped_ground_height_keeps_paint_registered(road_map):
    slope = 0.04  # 4 % grade uphill along +x

    def ground(xy):
        return 2.0 + slope * xy[:, 0]

    renderer = Renderer(Rig('front', (camera('cam_front', width=640, height=360),)),
                        max_distance_m=30.0, obstacles=False)
    cam = renderer.rig.cameras[0]
    pose = make_transform(np.eye(3), [0.0, 0.0, 2.0])  # base_link on the ground at x = 0
    (image,) = renderer.render(road_map, pose, seed=5, ground_height=ground)
    sets = paint_and_asphalt(image, cam, pose, ground)
    white, white_ref = sets['white']
    asphalt, asphalt_ref = sets['asphalt']
    assert np.mean(brighter(white.mean(axis=1), white_ref)) > 0.9
    assert np.mean(brighter(asphalt.mean(axis=1), asphalt_ref)) < 0.05
    # Rendered as flat ground at the ego's height instead, the far paint would be elsewhere:
    # the same points projected without their slope height miss it.
    far = samples(SOLID_WHITE_Y, np.arange(14.0, 18.0, 0.5), z=2.0)
    flat_values = pixel_values(image, cam, pose, far).mean(axis=1)
    assert np.mean(brighter(flat_values, road_reference(image, cam, pose, far))) < 0.3


def test_constant_ground_height_equals_shifted_flat_ground(road_map, front_renderer):
    flat_pose = np.eye(4)
    high_pose = make_transform(np.eye(3), [0.0, 0.0, 100.0])
    (flat,) = front_renderer.render(road_map, flat_pose, seed=3)
    (high,) = front_renderer.render(road_map, high_pose, seed=3,
                                    ground_height=lambda xy: np.full(len(xy), 100.0))
    assert np.mean(np.abs(flat.astype(int) - high.astype(int))) < 1.0


def test_same_seed_same_image_different_seed_different(road_map):
    rig = ring_rig(6)
    pose = make_transform(yaw(30.0), [3.0, -1.0, 0.0])
    first = Renderer(rig, max_distance_m=30.0).render(road_map, pose, seed=11)
    again = Renderer(rig, max_distance_m=30.0).render(road_map, pose, seed=11)
    other = Renderer(rig, max_distance_m=30.0).render(road_map, pose, seed=12)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert all(not np.array_equal(a, b) for a, b in zip(first, other, strict=True))


def test_same_scene_seed_keeps_materials_across_frame_seeds(road_map, front_renderer):
    pose = np.eye(4)
    (a,) = front_renderer.render(road_map, pose, seed=1, scene_seed=9)
    (b,) = front_renderer.render(road_map, pose, seed=2, scene_seed=9)
    (c,) = front_renderer.render(road_map, pose, seed=1, scene_seed=10)
    assert not np.array_equal(a, b)  # lighting differs per frame
    assert not np.array_equal(a, c)  # the materials differ per scene


def test_image_shape_and_dtype_per_camera(road_map):
    rig = Rig('mixed', (camera('wide', 0.0, 240, 100, fov_deg=100.0),
                        camera('tall', 90.0, 96, 128), camera('tiny', 200.0, 33, 17)))
    images = Renderer(rig, max_distance_m=25.0).render(road_map, np.eye(4), seed=0)
    assert [im.shape for im in images] == [(100, 240, 3), (128, 96, 3), (17, 33, 3)]
    assert all(im.dtype == np.uint8 for im in images)


@pytest.mark.parametrize('seed', range(4))
def test_sky_above_horizon_ground_below(road_map, seed):
    cam = camera('cam_front', width=160, height=160, fov_deg=90.0)  # rows span +-45 degrees
    # Without roadside objects, which may stand in front of the sky.
    (image,) = Renderer(Rig('front', (cam,)), max_distance_m=30.0, obstacles=False).render(
        road_map, np.eye(4), seed=seed)
    above = image[:60].reshape(-1, 3).astype(float)  # > 14 degrees above the horizon row 80
    below = image[-40:].reshape(-1, 3).astype(float)  # the road just ahead
    blue_above, blue_below = above[:, 2] - above[:, 0], below[:, 2] - below[:, 0]
    assert np.mean(blue_above > 10) > 0.95  # blue sky
    assert np.median(blue_below) < np.median(blue_above) - 20  # grey road, not sky


def test_camera_looking_at_nothing_renders(road_map):
    up = CameraModel('up', camera('x').intrinsics, 320, 180,
                     make_transform(np.eye(3), [0.0, 0.0, 1.5]))  # optical z = base z
    images = Renderer(Rig('odd', (up, camera('front'))), max_distance_m=30.0).render(
        VectorMap('empty'), np.eye(4), seed=4)
    assert [im.shape for im in images] == [(180, 320, 3)] * 2
    sky = images[0].reshape(-1, 3).astype(float).mean(axis=0)
    assert sky[2] > sky[0]  # straight up: all sky


def test_camera_under_the_ground_renders_sky_only(road_map, front_renderer):
    below = make_transform(np.eye(3), [0.0, 0.0, -10.0])
    (image,) = front_renderer.render(road_map, below, seed=0)
    assert image.shape == (360, 640, 3)
    pixels = image.reshape(-1, 3).astype(float)
    assert np.mean(pixels[:, 2] >= pixels[:, 0]) > 0.5


@pytest.mark.parametrize('count', [6, 7])
def test_six_and_seven_camera_rigs(road_map, count):
    images = Renderer(ring_rig(count), max_distance_m=30.0).render(road_map, np.eye(4), seed=1)
    assert len(images) == count
    assert all(im.shape == (90, 160, 3) for im in images)


def test_render_camera_matches_full_rig_render(road_map):
    renderer = Renderer(ring_rig(6), max_distance_m=30.0)
    pose = make_transform(yaw(-20.0), [1.0, 2.0, 0.0])
    frame = renderer.render(road_map, pose, seed=7)
    # One camera alone with the same seed gets the same light but its own noise draw order,
    # so compare up to sensor noise and exposure jitter.
    single = renderer.render_camera(road_map, pose, 'cam_0', seed=7)
    assert np.mean(np.abs(single.astype(int) - frame[0].astype(int))) < 25
    with pytest.raises(CalibrationError, match='cam_9'):
        renderer.render_camera(road_map, pose, 'cam_9', seed=7)


def test_render_fn_checks_camera_and_renders(road_map):
    rig = ring_rig(6)
    render = Renderer(rig, max_distance_m=30.0).render_fn(road_map, scene_seed=3)
    image = render(np.eye(4), rig.cameras[2], 5)
    assert image.shape == (90, 160, 3) and image.dtype == np.uint8
    resized = camera('cam_2', width=100, height=50)
    with pytest.raises(CalibrationError, match='cam_2'):
        render(np.eye(4), resized, 5)


def test_render_world_frame(road_map):
    rig = ring_rig(6)
    poses = tuple(EgoPose(i * 500_000_000, make_transform(np.eye(3), [2.0 * i, -1.75, 0.0]))
                  for i in range(3))
    world = World('drive', road_map, poses, rig)
    renderer = Renderer(rig, max_distance_m=30.0)
    first = renderer.render_world_frame(world, 0, seed=4)
    second = renderer.render_world_frame(world, 1, seed=4)
    assert len(first) == 6 and not np.array_equal(first[0], second[0])
    assert all(np.array_equal(a, b) for a, b in
               zip(first, Renderer(rig, max_distance_m=30.0).render_world_frame(world, 0, 4),
                   strict=True))
    with pytest.raises(IndexError, match='pose_index 3'):
        renderer.render_world_frame(world, 3, seed=4)
    with pytest.raises(CalibrationError):
        Renderer(ring_rig(7), max_distance_m=30.0).render_world_frame(world, 0, seed=4)


def test_invalid_settings_and_pose_are_rejected(road_map, front_renderer):
    with pytest.raises(ConfigError, match='texture_resolution_m'):
        Renderer(ring_rig(1), texture_resolution_m=0.0)
    with pytest.raises(ConfigError, match='max_distance_m'):
        Renderer(ring_rig(1), max_distance_m=-1.0)
    with pytest.raises(ConfigError, match='no cameras'):
        Renderer(Rig('none', ()))
    skewed = camera('skewed')
    k = skewed.intrinsics.copy()
    k[0, 1] = 2.0
    with pytest.raises(CalibrationError, match='skewed'):
        Renderer(Rig('skew', (CameraModel('skewed', k, 320, 180, skewed.base_from_optical),)))
    with pytest.raises(InputError, match='map_from_base'):
        front_renderer.render(road_map, np.full((4, 4), np.nan), seed=0)


def test_reused_ground_texture_matches_a_fresh_one(road_map):
    rig = ring_rig(6)
    first = make_transform(np.eye(3), [0.0, -1.75, 0.0])
    moved = make_transform(yaw(5.0), [3.0, -1.2, 0.0])  # within the reuse margin
    warm = Renderer(rig, max_distance_m=30.0)
    warm.render(road_map, first, seed=2, scene_seed=6)
    reused = warm.render(road_map, moved, seed=2, scene_seed=6)
    fresh = Renderer(rig, max_distance_m=30.0).render(road_map, moved, seed=2, scene_seed=6)
    for a, b in zip(reused, fresh, strict=True):
        diff = np.abs(a.astype(int) - b.astype(int))
        assert np.mean(diff) < 0.2 and np.mean(diff > 2) < 0.005


AV2_LOG = (Path(__file__).resolve().parents[3] / 'shared' / 'data' / 'av2'
           / '7fab2350-7eaf-3b7e-a39d-6937a4c1bede')


def densify(points, step=0.5):
    """Points every ``step`` metres along a polyline, with unit left normals."""
    seg = np.diff(points, axis=0)
    length = np.linalg.norm(seg, axis=1)
    out, normals = [], []
    for p, d, n in zip(points[:-1], seg, length, strict=True):
        if n < 1e-6:
            continue
        t = np.arange(0.0, n, step)[:, None] / n
        out.append(p + t * d)
        normals.append(np.repeat([[-d[1] / n, d[0] / n]], len(t), axis=0))
    return np.concatenate(out), np.concatenate(normals)


@pytest.mark.skipif(not AV2_LOG.is_dir(), reason=f'real AV2 log not present at {AV2_LOG}')
def test_real_av2_map_solid_paint_registers_with_ground_height():
    """Real geometry and ground height (AV2 log 7fab2350): solid dividers are painted."""
    world = load_av2_log(AV2_LOG)
    front = av2_ring_rig(0.5).camera('ring_front_center')
    renderer = Renderer(Rig('front', (front,)), obstacles=False)
    ground = world.ground_height
    hits, total = 0, 0
    for index in range(0, len(world.poses), 4):
        pose = world.poses[index].map_from_base
        (image,) = renderer.render(world.vector_map, pose, seed=index, ground_height=ground)
        base_from_map = invert_transform(pose)
        for line in world.vector_map.dividers:
            if line.style != 'solid' or line.double:
                continue
            pts, normals = densify(line.points)
            local = transform_points(base_from_map, np.column_stack([pts, ground(pts)]))
            keep = (local[:, 0] > 6.0) & (local[:, 0] < 20.0) & (np.abs(local[:, 1]) < 8.0)
            if not keep.any():
                continue
            on = np.column_stack([pts[keep], ground(pts[keep])])
            uv, ok = project(front, pose, on)
            if not ok.any():
                continue
            beside = []
            for side in (-0.6, 0.6):
                xy = pts[keep] + side * normals[keep]
                buv, bok = project(front, pose, np.column_stack([xy, ground(xy)]))
                ok &= bok
                beside.append(buv)
            value = image[uv[ok, 1], uv[ok, 0]].astype(float)
            refs = [image[b[ok, 1], b[ok, 0]].astype(float) for b in beside]
            if line.color == 'yellow':  # yellow on light concrete: a colour, not a brightness
                painted = (value[:, 0] - value[:, 2]
                           > np.maximum(*[r[:, 0] - r[:, 2] for r in refs]) + 30)
            else:
                painted = brighter(value.mean(axis=1),
                                   np.maximum(*[r.mean(axis=1) for r in refs]))
            hits += int(np.sum(painted))
            total += int(ok.sum())
    assert total > 50, 'the drive should see solid paint ahead'
    assert hits / total > 0.9, (hits, total)


@pytest.mark.parametrize('rig', [nuscenes_rig(160, 90), av2_ring_rig(0.08)],
                         ids=['nuscenes', 'av2_ring'])
def test_built_in_rigs_render_a_procedural_world(rig):
    world = generate_world(4, rig, num_poses=2)
    images = Renderer(rig).render_world_frame(world, 1, seed=4)
    assert [im.shape for im in images] == [(c.height, c.width, 3) for c in rig.cameras]
    # Every camera sees something: neither constant nor saturated.
    assert all(8.0 < im.std() and 10.0 < im.mean() < 245.0 for im in images)
