"""Synthetic surround-camera frames from a vector map: inverse perspective rendering.

For each frame the local map is rasterised top-down into a ground texture
(:mod:`insmapper_ros.render.texture`); every camera pixel's ray is intersected with the ground and
the texture is sampled there; rays that miss the ground see a sky gradient with a distant skyline.
Photometric randomisation (:mod:`insmapper_ros.render.appearance`) varies per frame.
:meth:`Renderer.render_with_depth` also returns each camera's exact per-pixel depth (the nearest
surface at every pixel), for depth supervision in training.

Method:
    The ground is a plane per camera, so the image -> ground mapping is a homography and the
    texture lookup is one ``cv2.warpPerspective`` per mip level (no per-pixel ray arrays to
    build). A 2x pyramid of the texture is blended per pixel by the ground footprint of the pixel
    (level of detail weighted towards the across-ray footprint, see ``ANISOTROPY``), which
    stops far texture from aliasing into sparkle while lane paint stays sharp. Ground beyond
    ``max_distance_m`` fades into the horizon haze.

Approximations (documented deviations from a full ray caster):
    - Flat ground is the plane z = 0 of the ``map`` frame. With a ``ground_height`` function the
      ground seen by each camera is the least-squares plane through the height at the points its
      rays hit within ``max_distance_m`` (two fixed-point rounds starting from the height under
      the ego), i.e. slopes are kept, curvature within one camera's view is not.
    - Paint, kerbs and crossings are flat texture; the kerb is not raised.
    - Occluders are flat-shaded upright boxes: poles, trees and buildings off the road, cars
      parked along the kerbs; no moving traffic or pedestrians, and objects cast no shadows
      (shadow patches are texture).

Frames: ``map`` is the global frame of the vector map, ``base_link`` the vehicle, camera optical
frames are z forward, x right, y down; a pixel is ``K @ (R p + t)`` in optical coordinates.

Depth: metres along the camera's optical axis (z of the hit point in the optical frame, as a
LiDAR depth map in MapTRv2), float32 (H, W), of the nearest surface at the pixel centre: the
camera's ground plane (the flat plane or the fitted one, as drawn) where the ground is drawn at
all (nearer than ``max_distance_m`` along the ray; farther it is pure haze), or a box face in
front of it (:func:`~insmapper_ros.render.obstacles.draw_boxes`). :data:`NO_DEPTH` (0) marks
pixels that show no surface (sky, the haze beyond ``max_distance_m``, a camera under its ground
plane).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from insmapper_ros.errors import CalibrationError, ConfigError, InputError
from insmapper_ros.render.appearance import (
    FrameLighting,
    SceneAppearance,
    sample_frame_lighting,
    sample_scene_appearance,
)
from insmapper_ros.render.camera_rays import ANISOTROPY, CameraRays, camera_rays
from insmapper_ros.render.ground_plane import FLAT_GROUND, GroundHeight, fit_ground_plane
from insmapper_ros.render.obstacles import Box, draw_boxes, place_boxes
from insmapper_ros.render.sky import (
    CLOUD_RES_M,
    Skyline,
    cloud_shadows,
    render_sky,
    sample_skyline,
)
from insmapper_ros.render.texture import GroundTexture, rasterise_ground
from insmapper_ros.rig import CameraModel, Rig
from insmapper_ros.vector_map import VectorMap
from insmapper_ros.world import World

_PLANE_SAMPLES = (8, 12)  # rays per camera (rows, cols) used to fit the ground plane
_REUSE_MARGIN_M = 4.0  # how far the ego may move before the ground texture is redrawn
_NOISE_SCALE = 32.0  # int8 sensor-noise tile holds N(0, 1) * this
_NOISE_MARGIN = 64  # extra tile pixels for a random offset per camera and frame
NO_DEPTH = 0.0  # depth of a pixel that shows no surface (sky, far haze)


@dataclass(frozen=True)
class _Scene:
    """What one map, scene seed and ego neighbourhood share across cameras and frames."""

    vector_map: VectorMap
    scene_seed: int
    center_xy: np.ndarray
    style: SceneAppearance
    skyline: Skyline
    texture: GroundTexture
    pyramid: tuple[np.ndarray, ...]
    boxes: tuple[Box, ...]
    sun_direction: np.ndarray


def _check_pose(map_from_base: np.ndarray) -> np.ndarray:
    """Validate an ego pose; raises :class:`InputError` naming it."""
    pose = np.asarray(map_from_base, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise InputError(f'map_from_base must be a finite 4x4 matrix, got {pose.tolist()}')
    return pose


class Renderer:
    """Renders one RGB image per rig camera from a vector map and an ego pose.

    Per-camera ray grids are cached at construction, so one renderer serves every frame of a rig;
    the ground texture of the last scene is reused while the ego stays within a few metres.
    Deterministic: the same map, pose and seeds give bit-identical images from a fresh renderer
    or after the same calls. A texture reused from a nearby pose is world-aligned and gives the
    same image up to a few hazy far pixels (under 0.5 % off by more than 2 levels, tested).
    Not thread-safe (the texture cache); use one renderer per process or thread.

    Args:
        rig: the camera rig; images come out in its camera order, each at its camera's size.
        texture_resolution_m: ground texture metres per pixel (0.05 keeps 0.15 m paint 3 px wide).
        max_distance_m: ground range drawn around the ego, metres; beyond it the ground fades into
            the horizon haze (fading starts at ``fade_start`` of this distance).
        mip_levels: texture pyramid levels blended by pixel footprint (1 disables filtering).
        fade_start: fraction of ``max_distance_m`` where the haze starts.
        obstacles: draw roadside poles, trees and buildings (:mod:`.obstacles`) that occlude
            the ground and sky behind them.
        parked_cars: with ``obstacles``, also park cars along the kerbs (on the drivable area,
            so they may hide the boundary and edge lines, as in real streets).

    Raises:
        ConfigError: when a setting is out of range or the rig has no cameras.
        CalibrationError: for a camera with skewed intrinsics.
    """

    def __init__(self, rig: Rig, texture_resolution_m: float = 0.05,
                 max_distance_m: float = 45.0, mip_levels: int = 4,
                 fade_start: float = 0.6, obstacles: bool = True,
                 parked_cars: bool = True) -> None:
        if not rig.cameras:
            raise ConfigError(f'rig {rig.name!r} has no cameras')
        if not 0.005 <= texture_resolution_m <= 1.0:
            raise ConfigError(f'texture_resolution_m must be in [0.005, 1], '
                              f'got {texture_resolution_m}')
        if not 1.0 < max_distance_m <= 500.0:
            raise ConfigError(f'max_distance_m must be in (1, 500], got {max_distance_m}')
        if not 1 <= mip_levels <= 8:
            raise ConfigError(f'mip_levels must be in [1, 8], got {mip_levels}')
        if not 0.0 <= fade_start < 1.0:
            raise ConfigError(f'fade_start must be in [0, 1), got {fade_start}')
        self.rig = rig
        self.texture_resolution_m = float(texture_resolution_m)
        self.max_distance_m = float(max_distance_m)
        self.mip_levels = int(mip_levels)
        self.fade_start = float(fade_start)
        self.obstacles = bool(obstacles)
        self.parked_cars = bool(parked_cars)
        self._rays = tuple(camera_rays(cam) for cam in rig.cameras)
        # One shared sensor-noise tile; each camera reads a random window of it per frame,
        # much cheaper than drawing fresh Gaussian noise for every pixel.
        tile_shape = (max(c.height for c in rig.cameras) + _NOISE_MARGIN,
                      max(c.width for c in rig.cameras) + _NOISE_MARGIN, 3)
        noise = np.random.default_rng(0).standard_normal(tile_shape, dtype=np.float32)
        self._noise = np.clip(noise * _NOISE_SCALE, -127, 127).astype(np.int8)
        self._cache: _Scene | None = None

    def render(self, vector_map: VectorMap, map_from_base: np.ndarray, seed: int,
               ground_height: GroundHeight | None = None,
               scene_seed: int | None = None) -> list[np.ndarray]:
        """Render all cameras of the rig at one ego pose.

        Args:
            vector_map: the map, ``map`` frame.
            map_from_base: (4, 4) ``map <- base_link`` ego pose.
            seed: frame seed (lighting, exposure, blur, noise).
            ground_height: optional (N, 2) map x, y -> (N,) ground z; ``None`` is the plane
                z = 0 of the ``map`` frame.
            scene_seed: seed of the scene's materials, paint wear and dash patterns, which should
                stay fixed along a drive; ``None`` uses ``seed``.

        Returns:
            One (H, W, 3) uint8 RGB image per rig camera, in rig order.

        Raises:
            InputError: when ``map_from_base`` is not a finite 4x4 matrix.
        """
        return self._render_frame(vector_map, map_from_base, seed, ground_height, scene_seed,
                                  False)[0]

    def render_with_depth(self, vector_map: VectorMap, map_from_base: np.ndarray, seed: int,
                          ground_height: GroundHeight | None = None,
                          scene_seed: int | None = None
                          ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """:meth:`render` plus every camera's per-pixel depth.

        Arguments as :meth:`render`; the images are bit-identical to its images.

        Returns:
            (images, depths): one (H, W, 3) uint8 RGB image and one (H, W) float32 depth image
            (metres along the optical axis, :data:`NO_DEPTH` where no surface is shown; module
            docstring) per rig camera, in rig order.

        Raises:
            InputError: when ``map_from_base`` is not a finite 4x4 matrix.
        """
        return self._render_frame(vector_map, map_from_base, seed, ground_height, scene_seed,
                                  True)

    def _render_frame(self, vector_map: VectorMap, map_from_base: np.ndarray, seed: int,
                      ground_height: GroundHeight | None, scene_seed: int | None,
                      with_depth: bool) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
        """Every camera at one pose: images and (with ``with_depth``) depths, else Nones."""
        pose = _check_pose(map_from_base)
        scene = self._scene(vector_map, pose, seed if scene_seed is None else scene_seed)
        frame_rng = np.random.default_rng(np.random.SeedSequence([seed % 2 ** 32, 2]))
        lighting = sample_frame_lighting(frame_rng)
        clouds = cloud_shadows(scene.texture, lighting, seed)
        rendered = [self._render_camera(rays, pose, scene, lighting, clouds, frame_rng,
                                        ground_height, with_depth) for rays in self._rays]
        return [image for image, _ in rendered], [depth for _, depth in rendered]

    def render_camera(self, vector_map: VectorMap, map_from_base: np.ndarray, camera: str,
                      seed: int, ground_height: GroundHeight | None = None,
                      scene_seed: int | None = None) -> np.ndarray:
        """Render one camera of the rig (e.g. at its own timestamp's pose).

        Arguments as :meth:`render`, plus ``camera``, the rig camera's name. The lighting comes
        from ``seed`` alone, so two cameras rendered with the same seed share a frame's light.

        Returns:
            (H, W, 3) uint8 RGB at the camera's size.

        Raises:
            CalibrationError: when the rig has no camera of that name.
            InputError: when ``map_from_base`` is not a finite 4x4 matrix.
        """
        index = self.rig.camera_names.index(self.rig.camera(camera).name)
        pose = _check_pose(map_from_base)
        scene = self._scene(vector_map, pose, seed if scene_seed is None else scene_seed)
        frame_rng = np.random.default_rng(np.random.SeedSequence([seed % 2 ** 32, 2]))
        lighting = sample_frame_lighting(frame_rng)
        clouds = cloud_shadows(scene.texture, lighting, seed)
        return self._render_camera(self._rays[index], pose, scene, lighting, clouds, frame_rng,
                                   ground_height, False)[0]

    def render_fn(self, vector_map: VectorMap, scene_seed: int,
                  ground_height: GroundHeight | None = None
                  ) -> Callable[[np.ndarray, CameraModel, int], np.ndarray]:
        """A ``(map_from_base, camera, seed) -> image`` function over one map and scene.

        The shape the nuScenes writer takes (:data:`insmapper_ros.data.nuscenes_writer.RenderFn`).

        Raises (from the returned function):
            CalibrationError: for a camera whose name, size or intrinsics differ from the rig's.
        """
        def render_one(map_from_base: np.ndarray, camera: CameraModel, seed: int) -> np.ndarray:
            own = self.rig.camera(camera.name)
            if (own.width, own.height) != (camera.width, camera.height) or not np.allclose(
                    own.intrinsics, camera.intrinsics):
                raise CalibrationError(f'camera {camera.name!r} differs from the renderer rig '
                                       f'{self.rig.name!r} (size or intrinsics)')
            return self.render_camera(vector_map, map_from_base, camera.name, seed,
                                      ground_height, scene_seed)
        return render_one

    def _scene(self, vector_map: VectorMap, pose: np.ndarray, scene_seed: int) -> _Scene:
        """Scene appearance and ground texture around the ego, reused while the ego stays near.

        The texture covers ``max_distance_m + _REUSE_MARGIN_M`` around the point it was drawn
        for, so it serves any ego position within the margin of it; since it is anchored to the
        world (texture grid, pyramid and noise), a reused texture gives the same pixels as a
        fresh one up to the blurred far edge, which lies in the haze.
        """
        ego_xy = pose[:2, 3]
        cached = self._cache
        if (cached is not None and cached.vector_map is vector_map
                and cached.scene_seed == scene_seed
                and np.max(np.abs(ego_xy - cached.center_xy)) <= _REUSE_MARGIN_M):
            return cached
        scene_rng = np.random.default_rng(np.random.SeedSequence([scene_seed % 2 ** 32, 1]))
        style = sample_scene_appearance(scene_rng)
        skyline = sample_skyline(scene_rng, style)
        texture = rasterise_ground(vector_map, ego_xy, self.max_distance_m + _REUSE_MARGIN_M,
                                   self.texture_resolution_m, style, scene_seed,
                                   align_px=2 ** (self.mip_levels - 1))
        pyramid = [texture.image]
        for _ in range(self.mip_levels - 1):
            pyramid.append(cv2.pyrDown(pyramid[-1]))
        azimuth, elevation = scene_rng.uniform(-np.pi, np.pi), scene_rng.uniform(0.3, 1.2)
        sun = np.array([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation),
                        np.sin(elevation)])
        boxes = (place_boxes(texture, scene_seed, ego_xy, self.max_distance_m + _REUSE_MARGIN_M,
                             self.parked_cars) if self.obstacles else [])
        self._cache = _Scene(vector_map, scene_seed, ego_xy.copy(), style, skyline, texture,
                             tuple(pyramid), tuple(boxes), sun)
        return self._cache

    def render_world_frame(self, world: World, pose_index: int, seed: int) -> list[np.ndarray]:
        """Render the rig at one pose of a world.

        The scene materials come from ``seed`` (fixed along the drive); the lighting of each
        frame from ``seed`` and ``pose_index``.

        Args:
            world: the world; its rig must have this renderer's camera names in order.
            pose_index: index into ``world.poses``.
            seed: scene seed.

        Returns:
            One (H, W, 3) uint8 RGB image per camera, in rig order.

        Raises:
            CalibrationError: when the world's rig differs from the renderer's.
            IndexError: when ``pose_index`` is out of range.
        """
        return self._world_frame(world, pose_index, seed, False)[0]

    def render_world_frame_with_depth(self, world: World, pose_index: int, seed: int
                                      ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """:meth:`render_world_frame` plus the depths (as :meth:`render_with_depth`).

        Raises:
            CalibrationError: when the world's rig differs from the renderer's.
            IndexError: when ``pose_index`` is out of range.
        """
        return self._world_frame(world, pose_index, seed, True)

    def _world_frame(self, world: World, pose_index: int, seed: int, with_depth: bool
                     ) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
        """Images and (with ``with_depth``) depths of one pose of a world; checks as above."""
        if world.rig.camera_names != self.rig.camera_names:
            raise CalibrationError(f'world {world.name!r} has cameras {world.rig.camera_names}, '
                                   f'renderer has {self.rig.camera_names}')
        if not 0 <= pose_index < len(world.poses):
            raise IndexError(f'pose_index {pose_index} out of range for world {world.name!r} '
                             f'with {len(world.poses)} poses')
        frame_seed = int(np.random.SeedSequence([seed % 2 ** 32, pose_index]).generate_state(1)[0])
        return self._render_frame(world.vector_map, world.poses[pose_index].map_from_base,
                                  frame_seed, world.ground_height, seed, with_depth)

    def _render_camera(self, rays: CameraRays, map_from_base: np.ndarray, scene: _Scene,
                       lighting: FrameLighting, clouds: np.ndarray | None,
                       rng: np.random.Generator, ground_height: GroundHeight | None,
                       with_depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Ground, sky and photometric effects of one camera -> (H, W, 3) uint8 RGB.

        Returns:
            The image and, with ``with_depth``, its (H, W) float32 depth (module docstring),
            else None.
        """
        cam = rays.camera
        map_from_optical = map_from_base @ cam.base_from_optical
        rot, origin = map_from_optical[:3, :3], map_from_optical[:3, 3]
        if ground_height is None:
            plane = FLAT_GROUND
        else:
            rows = np.linspace(0, cam.height - 1, _PLANE_SAMPLES[0]).astype(int)
            cols = np.linspace(0, cam.width - 1, _PLANE_SAMPLES[1]).astype(int)
            a, b = np.meshgrid(rays.ray_a[cols], rays.ray_b[rows])
            dirs = np.stack([a.ravel(), b.ravel(), np.ones(a.size)], axis=1) @ rot.T
            plane = fit_ground_plane(ground_height, map_from_base[:2, 3], origin, dirs,
                                     self.max_distance_m)
        height = float(origin @ plane.normal - plane.offset)  # camera above ground, metres

        # n . d_map per pixel, separable in the optical ray (a, b, 1): (H, W).
        g = (rot.T @ plane.normal).astype(np.float32)
        w = g[0] * rays.ray_a[None, :] + g[1] * rays.ray_b[:, None] + g[2]
        image = np.empty((cam.height, cam.width, 3), dtype=np.uint8)
        depth = (np.full((cam.height, cam.width), NO_DEPTH, dtype=np.float32) if with_depth
                 else None)
        if height > 0:
            # Range along each ray to the ground; inf for rays that miss it.
            down = np.maximum(-w, np.float32(1e-6))
            distance = np.where(w < 0, np.float32(height) * rays.ray_norm / down, np.inf)
            start = self.fade_start * self.max_distance_m
            fog = np.clip((distance - start) / (self.max_distance_m - start), 0.0, 1.0)
            if depth is not None:
                # The ray (a, b, 1) z meets the plane at z = height / -(n . d): the optical z
                # of the hit, drawn wherever the ground is not pure haze.
                depth = np.where(fog < 1.0, np.float32(height) / down,
                                 np.float32(NO_DEPTH)).astype(np.float32)
            ground_rows = np.flatnonzero((fog < 1.0).any(axis=1))
            if len(ground_rows):
                r0, r1 = int(ground_rows[0]), int(ground_rows[-1]) + 1
                image[r0:r1] = self._ground(rays, rot, origin, plane.normal, height,
                                            down[r0:r1], r0, scene.texture, scene.pyramid,
                                            clouds)
        else:
            fog = np.ones(w.shape, dtype=np.float32)  # under the ground plane: sky only
        sky_rows = np.flatnonzero((fog > 0.0).any(axis=1))
        if len(sky_rows):
            r0, r1 = int(sky_rows[0]), int(sky_rows[-1]) + 1
            a, b = rays.ray_a[None, :], rays.ray_b[r0:r1, None]
            r = rot.astype(np.float32)
            dir_x = r[0, 0] * a + r[0, 1] * b + r[0, 2]
            dir_y = r[1, 0] * a + r[1, 1] * b + r[1, 2]
            sky = render_sky(dir_x, dir_y, w[r0:r1] / rays.ray_norm[r0:r1], scene.style,
                             scene.skyline, -abs(height) / self.max_distance_m)
            # Far ground fades into whatever lies behind it (haze or skyline).
            haze = fog[r0:r1].astype(np.float32)
            image[r0:r1] = cv2.blendLinear(sky, image[r0:r1], haze, 1.0 - haze)
        if scene.boxes and height > 0:
            start = self.fade_start * self.max_distance_m
            draw_boxes(image, list(scene.boxes), cam.intrinsics, map_from_optical, plane.normal,
                       plane.offset, scene.style.sky_horizon_rgb, (start, self.max_distance_m),
                       scene.sun_direction, depth)
        return self._photometric(image, rays, lighting, rng), depth

    def _ground(self, rays: CameraRays, rot: np.ndarray, origin: np.ndarray,
                normal: np.ndarray, height: float, down: np.ndarray, row0: int,
                texture: GroundTexture, pyramid: tuple[np.ndarray, ...],
                clouds: np.ndarray | None) -> np.ndarray:
        """Texture on the ground plane for image rows ``row0 .. row0 + h``.

        Args:
            rays: the camera's ray grid.
            rot: (3, 3) rotation ``map <- optical``.
            origin: (3,) camera centre in the ``map`` frame, metres.
            normal: (3,) unit ground-plane normal, ``map`` frame.
            height: camera height above the plane, metres (> 0).
            down: (h, W) float32 ``-(n . d)`` of the rows' rays (clamped > 0).
            row0: first image row of the block.
            texture: the ground texture (level 0 geometry).
            pyramid: texture levels, each half the size of the previous.
            clouds: per-frame cloud-shadow factors (see :func:`.sky.cloud_shadows`), or None.

        Returns:
            (h, W, 3) uint8 RGB.
        """
        cam = rays.camera
        rows = down.shape[0]
        # Homography pixel -> texture. A ray d hits the plane at p_xy = o_xy + t d_xy with
        # t = height / -(n . d), i.e. homogeneous (o_xy (n . d) - height d_xy, n . d).
        ground_from_ray = np.stack([origin[0] * normal - height * np.array([1.0, 0.0, 0.0]),
                                    origin[1] * normal - height * np.array([0.0, 1.0, 0.0]),
                                    normal]) @ rot
        shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, row0], [0.0, 0.0, 1.0]])
        tex_from_pixel = (texture.texture_from_map @ ground_from_ray
                          @ np.linalg.inv(cam.intrinsics) @ shift)
        # Level of detail: log2 of the pixel footprint over the texel size. The footprint is
        # r / f across the ray and r / (f cos i) along it; isotropic mip levels cannot match
        # both, so use across^(1 - a) * along^a = r / (f cos^a i)
        # = height |d|^(1 + a) / (f (-n . d)^(1 + a)) with a = ANISOTROPY: lane paint (thin
        # across the ray) stays sharp, and stripes across the ray alias only mildly.
        lod = (np.float32(np.log2(height / (rays.focal_px * texture.resolution_m)))
               + rays.log_norm[row0:row0 + rows]
               - np.float32(1.0 + ANISOTROPY) * np.log2(down))
        ground = None
        for level, tex in enumerate(pyramid):
            weight = np.clip(lod - (level - 1), 0.0, 1.0) if level else None
            need = np.flatnonzero((weight > 0).any(axis=1)) if level else np.arange(rows)
            if len(need) == 0:
                break
            r0, r1 = int(need[0]), int(need[-1]) + 1
            scale = np.diag([0.5 ** level, 0.5 ** level, 1.0])
            offset = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, r0], [0.0, 0.0, 1.0]])
            warped = cv2.warpPerspective(
                tex, scale @ tex_from_pixel @ offset, (cam.width, r1 - r0),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
            if ground is None:
                ground = warped
            else:
                part = weight[r0:r1]
                ground[r0:r1] = cv2.blendLinear(warped, ground[r0:r1], part, 1.0 - part)
        if clouds is not None:
            scale = np.diag([texture.resolution_m / CLOUD_RES_M] * 2 + [1.0])
            shade = cv2.warpPerspective(clouds, scale @ tex_from_pixel, (cam.width, rows),
                                        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                        borderMode=cv2.BORDER_REPLICATE)
            ground = cv2.multiply(ground, cv2.cvtColor(shade, cv2.COLOR_GRAY2RGB),
                                  scale=1.0 / 128.0)
        return ground

    def _photometric(self, image: np.ndarray, rays: CameraRays, lighting: FrameLighting,
                     rng: np.random.Generator) -> np.ndarray:
        """Exposure, white balance, gamma, vignetting, blur and sensor noise, on uint8 RGB."""
        cam = rays.camera
        exposure = lighting.gain * (1.0 + lighting.exposure_jitter * rng.standard_normal())
        levels = np.arange(256, dtype=np.float64)[:, None] / 255.0
        curve = np.clip(levels * exposure * lighting.tint_rgb[None, :], 0.0, 1.0)
        lut = np.round(255.0 * curve ** lighting.gamma).astype(np.uint8)[None]  # (1, 256, 3)
        out = cv2.LUT(image, lut)
        out = cv2.multiply(out, rays.vignette, scale=1.0 / 255.0)
        sigma = lighting.blur_sigma_px * cam.width / 1600.0
        if sigma > 0.3:
            out = cv2.GaussianBlur(out, (0, 0), sigma)
        dy, dx = rng.integers(0, _NOISE_MARGIN + 1, size=2)
        window = self._noise[dy:dy + cam.height, dx:dx + cam.width]
        return cv2.addWeighted(out, 1.0, window, lighting.noise_sigma / _NOISE_SCALE, 0.0,
                               dtype=cv2.CV_8U)
