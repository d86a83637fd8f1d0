"""Roadside boxes: never on the road, anchored to the world, drawn where they project."""

import numpy as np
import shapely
import shapely.ops

from insmapper_ros.geometry import make_transform
from insmapper_ros.render.appearance import sample_scene_appearance
from insmapper_ros.render.obstacles import Box, _footprint, draw_boxes, place_boxes
from insmapper_ros.render.renderer import Renderer
from insmapper_ros.render.texture import rasterise_ground
from insmapper_ros.rig import CameraModel, Rig
from insmapper_ros.vector_map import VectorMap

# base_link <- optical for a camera looking along base +x: optical z = x, x = -y, y = -z.
OPTICAL_IN_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera(name, yaw_deg=0.0, width=200, height=100):
    f = 0.5 * width / np.tan(np.radians(35.0))
    k = np.array([[f, 0.0, 0.5 * width], [0.0, f, 0.5 * height], [0.0, 0.0, 1.0]])
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return CameraModel(name, k, width, height,
                       make_transform(yaw @ OPTICAL_IN_BASE, [1.0, 0.0, 1.5]))

ROAD = np.array([[-80.0, -6.0], [80.0, -6.0], [80.0, 6.0], [-80.0, 6.0]])
SIDE = np.array([[20.0, 6.0], [30.0, 6.0], [30.0, 60.0], [20.0, 60.0]])  # a side street


def texture_at(center, seed):
    style = sample_scene_appearance(np.random.default_rng(seed))
    vm = VectorMap('t', drivable_areas=(ROAD, SIDE))
    return rasterise_ground(vm, np.asarray(center, float), 45.0, 0.05, style, seed)


def test_boxes_stay_off_the_road_and_parked_cars_along_its_edge():
    road = shapely.union(shapely.Polygon(ROAD), shapely.Polygon(SIDE))
    edge = road.boundary
    total, cars = 0, 0
    for seed in range(8):
        boxes = place_boxes(texture_at([0.0, 0.0], seed), seed, np.zeros(2), 40.0)
        total += len(boxes)
        for box in boxes:
            foot = shapely.Polygon(_footprint(box.center_xy, box.yaw, box.length_m,
                                              box.width_m))
            if road.contains(shapely.Point(box.center_xy)):  # a parked car (or its parts)
                cars += 1
                assert edge.distance(shapely.Point(box.center_xy)) < 2.4, (seed, box)
                assert road.buffer(0.6).contains(foot), (seed, box)
                # Parked along the edge: the long side parallel to the nearest edge.
                p0, _ = shapely.ops.nearest_points(edge, shapely.Point(box.center_xy))
                normal = np.array(box.center_xy) - np.array(p0.coords[0])
                heading = np.array([np.cos(box.yaw), np.sin(box.yaw)])
                assert abs(heading @ normal) / np.linalg.norm(normal) < 0.3, (seed, box)
            else:
                assert not foot.intersects(road), (seed, box)
    assert total > 20 and cars > 0  # the scenes do get objects, some of them parked cars


def test_boxes_are_anchored_to_the_world():
    seed = 5
    a = place_boxes(texture_at([0.0, 0.0], seed), seed, np.zeros(2), 40.0)
    b = place_boxes(texture_at([6.0, 3.0], seed), seed, np.array([6.0, 3.0]), 40.0)

    def keys(boxes, lo, hi):
        return {(round(float(box.center_xy[0]), 6), round(float(box.center_xy[1]), 6),
                 round(box.height_m, 6)) for box in boxes
                if lo <= box.center_xy[0] <= hi and lo <= box.center_xy[1] <= hi}

    # Far from both textures' edges the same objects appear.
    assert keys(a, -20.0, 20.0) == keys(b, -20.0, 20.0)
    assert keys(a, -20.0, 20.0)


def test_draw_boxes_paints_a_box_in_front_and_ignores_one_behind():
    cam = camera('cam_front', width=200, height=100)
    map_from_optical = cam.base_from_optical  # ego at the map origin
    colour = np.array([200.0, 0.0, 0.0])
    ahead = Box(np.array([11.0, 0.0]), 0.0, 2.0, 4.0, 3.0, 0.0, colour)
    behind = Box(np.array([-10.0, 0.0]), 0.0, 2.0, 4.0, 3.0, 0.0, np.array([0.0, 0.0, 255.0]))
    around = Box(np.array([1.0, 0.0]), 0.0, 1.0, 1.0, 3.0, 0.0, np.array([0.0, 255.0, 0.0]))
    image = np.zeros((100, 200, 3), dtype=np.uint8)
    draw_boxes(image, [behind, ahead], cam.intrinsics, map_from_optical,
               np.array([0.0, 0.0, 1.0]), 0.0, np.full(3, 128.0), (100.0, 200.0),
               np.array([0.0, 0.0, 1.0]))
    # The front face (x = 10 m, 1.5 m below to 1.5 m above the camera) covers the centre.
    centre = image[50, 100].astype(float)
    assert centre[0] > 80 and centre[2] < 40
    assert np.all(image[:, :, 2] == 0)  # nothing from the box behind the camera
    # A box around the camera (crossing the near plane) is clipped, not a crash.
    draw_boxes(image, [around], cam.intrinsics, map_from_optical, np.array([0.0, 0.0, 1.0]),
               0.0, np.full(3, 128.0), (100.0, 200.0), np.array([0.0, 0.0, 1.0]))


def test_renderer_draws_roadside_objects_over_the_sky():
    cam = camera('cam_left', yaw_deg=90.0, width=160, height=90)
    vm = VectorMap('t', drivable_areas=(ROAD,))
    with_objects = Renderer(Rig('r', (cam,)), max_distance_m=40.0, parked_cars=False)
    without = Renderer(Rig('r', (cam,)), max_distance_m=40.0, obstacles=False)
    changed = 0
    for seed in range(6):
        (a,) = with_objects.render(vm, np.eye(4), seed=seed)
        (b,) = without.render(vm, np.eye(4), seed=seed)
        changed += np.mean(np.any(a != b, axis=2)) > 0.01
    assert changed >= 3  # most scenes show some object beside the road
