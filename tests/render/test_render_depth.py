"""The renderer's per-pixel depth, and its block-pooled PNG in the bag layout."""

import numpy as np
import pytest

from insmapper_ros import topics
from insmapper_ros.bags import BagWriter
from insmapper_ros.bags.frames import read_frames, read_rig
from insmapper_ros.bags.layout import (
    SceneBagWriter,
    decode_depth_mm,
    depth_block,
    encode_depth,
    pool_depth,
)
from insmapper_ros.errors import DataError, InputError
from insmapper_ros.geometry import make_transform
from insmapper_ros.render.obstacles import Box, draw_boxes
from insmapper_ros.render.renderer import NO_DEPTH, Renderer
from insmapper_ros.rig import CameraModel, Rig
from insmapper_ros.vector_map import VectorMap

# base_link <- optical for a camera looking along base +x: optical z = x, x = -y, y = -z.
OPTICAL_IN_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
ROAD = np.array([[-80.0, -6.0], [80.0, -6.0], [80.0, 6.0], [-80.0, 6.0]])
MAX_DISTANCE_M = 40.0


def _rotation(yaw_deg=0.0, pitch_deg=0.0):
    """Yaw about base z, then the camera pitched down by ``pitch_deg`` about its own x."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p, q = np.cos(np.radians(pitch_deg)), np.sin(np.radians(pitch_deg))
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, p, -q], [0.0, q, p]])  # optical x axis
    return yaw @ OPTICAL_IN_BASE @ pitch


def _camera(name, yaw_deg=0.0, pitch_deg=0.0, width=160, height=90):
    f = 0.5 * width / np.tan(np.radians(35.0))
    k = np.array([[f, 0.0, 0.5 * width - 3.0], [0.0, 1.1 * f, 0.5 * height + 2.0],
                  [0.0, 0.0, 1.0]])
    return CameraModel(name, k, width, height,
                       make_transform(_rotation(yaw_deg, pitch_deg), [1.0, 0.2, 1.5]))


def _plane_depth(camera, map_from_base, normal, offset):
    """(H, W) optical z where each pixel's ray meets ``normal . p = offset``; inf if never."""
    map_from_optical = map_from_base @ camera.base_from_optical
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(camera.intrinsics).T
    dirs = rays @ map_from_optical[:3, :3].T  # (H, W, 3), optical z component 1
    origin = map_from_optical[:3, 3]
    with np.errstate(divide='ignore'):
        t = (offset - origin @ normal) / (dirs @ normal)
    distance = t * np.linalg.norm(dirs, axis=-1)
    return np.where((t > 0) & (distance < MAX_DISTANCE_M), t, np.inf)


@pytest.mark.parametrize('pitch_deg', [0.0, 8.0])
def test_flat_ground_depth_is_the_ray_plane_intersection(pitch_deg):
    cameras = (_camera('front', 0.0, pitch_deg), _camera('left', 70.0, pitch_deg))
    renderer = Renderer(Rig('r', cameras), max_distance_m=MAX_DISTANCE_M, obstacles=False)
    pose = make_transform(np.eye(3), [3.0, -1.0, 0.0])
    images, depths = renderer.render_with_depth(VectorMap('t', drivable_areas=(ROAD,)), pose, 4)
    for camera, depth in zip(cameras, depths, strict=True):
        assert depth.shape == (camera.height, camera.width) and depth.dtype == np.float32
        expected = _plane_depth(camera, pose, np.array([0.0, 0.0, 1.0]), 0.0)
        ground = np.isfinite(expected)
        assert 0.2 < ground.mean() < 0.9  # ground below, sky above the horizon
        # Pixels whose ray lies within a hair of the haze limit may fall either way.
        edge = np.abs(_plane_distance_ratio(camera, pose) - 1.0) < 1e-3
        np.testing.assert_allclose(depth[ground & ~edge], expected[ground & ~edge], rtol=1e-4)
        assert np.all(depth[~ground & ~edge] == NO_DEPTH)


def _plane_distance_ratio(camera, pose):
    """(H, W) distance along the ray to the ground over the haze limit (inf: no hit)."""
    map_from_optical = pose @ camera.base_from_optical
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(camera.intrinsics).T
    dirs = rays @ map_from_optical[:3, :3].T
    with np.errstate(divide='ignore'):
        t = -map_from_optical[2, 3] / dirs[..., 2]
    return np.where(t > 0, t * np.linalg.norm(dirs, axis=-1) / MAX_DISTANCE_M, np.inf)


def test_sloped_ground_depth_meets_the_height_function_plane():
    camera = _camera('front', 0.0, 5.0)
    renderer = Renderer(Rig('r', (camera,)), max_distance_m=MAX_DISTANCE_M, obstacles=False)

    def height(xy):  # a plane rising 6 % along x, 0.4 m above the map origin
        return 0.4 + 0.06 * xy[:, 0]

    pose = make_transform(np.eye(3), [2.0, 0.0, 0.52])  # ego on that ground
    _, (depth,) = renderer.render_with_depth(VectorMap('t', drivable_areas=(ROAD,)), pose, 1,
                                             ground_height=height)
    normal = np.array([-0.06, 0.0, 1.0]) / np.hypot(0.06, 1.0)
    expected = _plane_depth(camera, pose, normal, 0.4 / np.hypot(0.06, 1.0))
    sure = np.isfinite(expected) & (expected < 0.9 * MAX_DISTANCE_M / 1.3)
    assert sure.mean() > 0.2
    np.testing.assert_allclose(depth[sure], expected[sure], rtol=1e-3)
    flat = _plane_depth(camera, pose, np.array([0.0, 0.0, 1.0]), 0.52)
    assert np.median(np.abs(depth[sure] - flat[sure])) > 0.05  # the slope is seen


def test_the_images_are_the_same_with_and_without_depth():
    cameras = (_camera('front'), _camera('back', 180.0))
    vector_map = VectorMap('t', drivable_areas=(ROAD,))
    plain = Renderer(Rig('r', cameras)).render(vector_map, np.eye(4), 9)
    images, depths = Renderer(Rig('r', cameras)).render_with_depth(vector_map, np.eye(4), 9)
    assert all(np.array_equal(a, b) for a, b in zip(plain, images, strict=True))
    assert len(depths) == 2


def test_a_box_in_front_of_the_ground_gives_its_face_depth():
    camera = _camera('front', width=200, height=100)
    map_from_optical = camera.base_from_optical  # ego at the map origin
    ground = _plane_depth(camera, np.eye(4), np.array([0.0, 0.0, 1.0]), 0.0)
    depth = np.where(np.isfinite(ground), ground, NO_DEPTH).astype(np.float32)
    before = depth.copy()
    image = np.zeros((100, 200, 3), dtype=np.uint8)
    # A wall 2 m thick whose front face stands at base x = 10 m, 4 m wide, 3 m high; and a
    # wider, taller one behind it at x = 20 m that it partly hides (drawn first: painter).
    near = Box(np.array([11.0, 0.0]), 0.0, 2.0, 4.0, 3.0, 0.0, np.array([200.0, 0.0, 0.0]))
    far = Box(np.array([21.0, 0.0]), 0.0, 2.0, 12.0, 6.0, 0.0, np.array([0.0, 200.0, 0.0]))
    draw_boxes(image, [near, far], camera.intrinsics, map_from_optical,
               np.array([0.0, 0.0, 1.0]), 0.0, np.full(3, 128.0), (100.0, 200.0),
               np.array([0.0, 0.0, 1.0]), depth)
    # The camera looks along base x from x = 1 m: a face at x = X has optical z = X - 1.
    drawn = depth != before
    near_pixels = drawn & np.isclose(depth, 9.0, atol=1e-3)
    far_pixels = drawn & np.isclose(depth, 19.0, atol=1e-3)
    assert np.array_equal(drawn, near_pixels | far_pixels)  # the two front faces, nothing else
    assert near_pixels.sum() > 200 and far_pixels.sum() > 200
    assert near_pixels[50, 100] and not far_pixels[50, 100]  # the near wall hides the far one
    changed = np.any(image > 0, axis=2)
    assert np.all(changed[drawn])  # depth only where a face is drawn
    hit_ground = near_pixels & (before > 0)
    assert hit_ground.any() and np.all(before[hit_ground] > 9.0)  # the wall stands in front


def test_rendered_obstacles_are_nearer_than_the_ground_they_hide():
    camera = _camera('left', yaw_deg=90.0)
    vector_map = VectorMap('t', drivable_areas=(ROAD,))
    ground = _plane_depth(camera, np.eye(4), np.array([0.0, 0.0, 1.0]), 0.0)
    ground[_plane_distance_ratio(camera, np.eye(4)) > 0.999] = np.inf  # not the haze edge
    hidden = 0
    for seed in range(6):
        _, (depth,) = Renderer(Rig('r', (camera,)), max_distance_m=MAX_DISTANCE_M,
                               parked_cars=False).render_with_depth(vector_map, np.eye(4), seed)
        covered = np.isfinite(ground) & ~np.isclose(depth, ground, rtol=1e-4)
        hidden += covered.sum()
        assert np.all(depth[covered] < ground[covered] + 1e-3)  # an object before the ground
        assert np.all(depth[covered] > 0)
    assert hidden > 100  # the scenes do put objects in view


def test_pool_depth_keeps_the_nearest_valid_depth_per_block():
    depth = np.array([[0.0, 5.0, 7.0, 0.0, 2.0],
                      [3.0, 0.0, 0.0, 0.0, 9.0],
                      [0.0, 0.0, 4.0, 1.0, 0.0]], dtype=np.float32)
    pooled = pool_depth(depth, 2)
    assert pooled.tolist() == [[3.0, 7.0, 2.0], [0.0, 1.0, 0.0]]  # cut blocks at the edges
    assert pool_depth(depth, 1).tolist() == depth.tolist()
    with pytest.raises(InputError, match='block 0'):
        pool_depth(depth, 0)


def test_the_depth_png_round_trips_to_the_millimetre():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.1, 60.0, (37, 53)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    data = encode_depth(depth, 4)
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    millimetres = decode_depth_mm(data)
    assert millimetres.shape == (10, 14) and millimetres.dtype == np.uint16
    assert np.all(np.abs(millimetres / 1000.0 - pool_depth(depth, 4)) <= 0.0005 + 1e-6)
    far = decode_depth_mm(encode_depth(np.array([[70.0, 65.5]], np.float32), 1))
    assert far.tolist() == [[0, 65500]]  # beyond 65.535 m: dropped
    assert depth_block((37, 53), millimetres.shape) == 4
    assert depth_block((396, 704), (50, 88)) == 8
    with pytest.raises(DataError, match='no block pooling'):
        depth_block((396, 704), (50, 80))
    with pytest.raises(DataError, match='does not decode as a PNG'):
        decode_depth_mm(b'not a png')
    import cv2

    ok, eight_bit = cv2.imencode('.png', np.zeros((2, 3), np.uint8))
    assert ok
    with pytest.raises(DataError, match=r'is uint8 of shape \(2, 3\), not a one-channel 16-bit'):
        decode_depth_mm(eight_bit.tobytes())


def test_a_bag_with_depth_reads_as_before_and_carries_the_depth(tmp_path):
    cameras = (_camera('cam_a'), _camera('cam_b', 180.0))
    rig = Rig('r', cameras)
    vector_map = VectorMap('t', drivable_areas=(ROAD,))
    renderer = Renderer(rig)
    stamps = [1_000_000_000, 1_500_000_000]
    rendered = []
    with BagWriter(tmp_path / 'bag', atomic=True) as writer:
        layout = SceneBagWriter(writer, rig.camera_names, ground_truth=True, depth=True)
        layout.static_tf(rig, stamps[0])
        for i, stamp in enumerate(stamps):
            pose = make_transform(np.eye(3), [2.0 * i, 0.0, 0.0])
            images, depths = renderer.render_with_depth(vector_map, pose, i)
            rendered.append(depths)
            layout.pose(stamp, pose)
            layout.ground_truth(stamp, [])
            for camera, rgb, depth in zip(cameras, images, depths, strict=True):
                from msg_conversions.image import encode_rgb

                layout.camera_info(camera, stamp)
                layout.image(camera.name, stamp, encode_rgb(rgb, 'jpeg'))
                layout.depth(camera.name, stamp, depth, 8)
    bag = tmp_path / 'bag'
    assert read_rig(bag).camera_names == ('cam_a', 'cam_b')  # no extra camera from the topic
    frames = list(read_frames(bag))
    assert [f.stamp_ns for f in frames] == stamps
    assert set(frames[0].images) == {'cam_a', 'cam_b'}
    assert topics.image_cameras([topics.depth_topic('cam_a')]) == {}  # replay ignores it
    from insmapper_ros.bags.reader import iter_messages

    messages = list(iter_messages(bag, [topics.depth_topic('cam_b')]))
    assert len(messages) == 2
    msg = messages[1].msg
    assert msg.header.frame_id == 'cam_b_optical' and msg.format == '16UC1; png compressed'
    stored = decode_depth_mm(bytes(msg.data)) / 1000.0
    expected = pool_depth(rendered[1][1], 8)
    assert stored.shape == (12, 20)
    assert np.all(np.abs(stored - expected) <= 0.0005 + 1e-6)
    assert 0 < (stored > 0).mean() < 1  # ground and sky
