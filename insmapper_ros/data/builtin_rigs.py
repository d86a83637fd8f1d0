"""Built-in camera rigs: the nuScenes 6-camera rig and the Argoverse 2 ring rig.

nuScenes: the public ``calibrated_sensor`` values of vehicle n015 (``v1.0-mini``,
singapore-hollandvillage), 1600x900, ego frame at the rear axle, z up (``base_link``). The
horizontal field of view is about 64 degrees for the five 1266 px cameras and about 89 degrees
for CAM_BACK (fx 809 px); the nuScenes site quotes 70 and 110 degrees.

Argoverse 2: the 7 ring cameras of log ``7fab2350-7eaf-3b7e-a39d-6937a4c1bede``
(``calibration/intrinsics.feather`` and ``egovehicle_SE3_sensor.feather``), copied here as
constants so the rig works without the shared data folder; a test checks the copy against the
files. AV2 images are rectified by the user before inference; the radial distortion
(k1, k2, k3) of the raw images is not part of a :class:`CameraModel` and is ignored here.
"""

from __future__ import annotations

import numpy as np

from insmapper_ros.errors import CalibrationError
from insmapper_ros.geometry import make_transform, quaternion_to_rotation
from insmapper_ros.rig import AV2_RING_CAMERAS, NUSCENES_CAMERAS, CameraModel, Rig

NUSCENES_SIZE = (1600, 900)

# channel: (translation ego <- camera m, rotation (w, x, y, z), fx = fy, cx, cy) at 1600x900.
NUSCENES_CALIBRATION: dict[str, tuple[tuple[float, ...], tuple[float, ...], float, float,
                                      float]] = {
    'CAM_FRONT': (
        (1.70079118954, 0.0159456324149, 1.51095763913),
        (0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755),
        1266.417203046554, 816.2670197447984, 491.50706579294757),
    'CAM_FRONT_RIGHT': (
        (1.5508477543, -0.493404796419, 1.49574800619),
        (0.2060347966337182, -0.2026940577919598, 0.6824507824531167, -0.6713610884174485),
        1260.8474446004698, 807.968244525554, 495.3344268742088),
    'CAM_FRONT_LEFT': (
        (1.52387798135, 0.494631336551, 1.50932822144),
        (0.6757265034669446, -0.6736266522251881, 0.21214015046209478, -0.21122827103904068),
        1272.5979470598488, 826.6154927353808, 479.75165386361925),
    'CAM_BACK': (
        (0.0283260309358, 0.00345136761476, 1.57910346144),
        (0.5037872666382278, -0.49740249788611096, -0.4941850223835201, 0.5045496097725578),
        809.2209905677063, 829.2196003259838, 481.77842384512485),
    'CAM_BACK_LEFT': (
        (1.03569100218, 0.484795032713, 1.59097014818),
        (0.6924185592174665, -0.7031619420114925, -0.11648342771943819, 0.11203317912370753),
        1256.7414812095406, 792.1125740759628, 492.7757465151356),
    'CAM_BACK_RIGHT': (
        (1.0148780988, -0.480568219723, 1.56239545128),
        (0.12280980120078765, -0.132400842670559, -0.7004305821388234, 0.690496031265798),
        1259.5137405846733, 807.2529053838625, 501.19579884916527),
}

# sensor: (fx = fy, cx, cy, width, height, (qw, qx, qy, qz), (tx, ty, tz) ego <- camera).
AV2_RING_CALIBRATION: dict[str, tuple] = {
    'ring_front_center': (
        1776.0414843455, 777.9905731522801, 1013.5243245107571, 1550, 2048,
        (0.5016454083000883, -0.49861992463738697, 0.5010700093854159, -0.4986570973931321),
        (1.6350176513238963, 0.0026764466473251165, 1.3979667966613305)),
    'ring_front_left': (
        1687.5277831424328, 1031.4437114166703, 768.2538486428283, 2048, 1550,
        (0.6370443421179737, -0.668888208122973, 0.276861731156097, -0.2647841631041512),
        (1.5457804598205394, 0.20369812501815315, 1.3942547233614708)),
    'ring_front_right': (
        1685.8840901891408, 1028.006768314823, 766.1582232250313, 2048, 1550,
        (0.26402932593622547, -0.27728561086787995, 0.6702610722695515, -0.6357289517171294),
        (1.551259573878562, -0.19923044066844628, 1.3979179552059033)),
    'ring_rear_left': (
        1683.9427194028247, 1029.0437286531248, 765.7692585224911, 2048, 1550,
        (0.6018894923037899, -0.603460038324157, -0.36995572147209965, 0.36972663597602884),
        (1.0901927612282827, 0.1261058854317256, 1.4187160692640517)),
    'ring_rear_right': (
        1689.2447690376894, 1027.0117714777393, 770.8190672087724, 2048, 1550,
        (-0.3683557087809761, 0.3682228463383792, 0.603709017425702, -0.6035407438788373),
        (1.1005214781887618, -0.12716800711051623, 1.4150086218824551)),
    'ring_side_left': (
        1688.195048553132, 1027.7157091799895, 765.5452203336209, 2048, 1550,
        (0.6877336618462229, -0.7214795406285526, -0.059285282990470756, 0.05454299257226344),
        (1.3055450433034086, 0.27568346854280557, 1.4074489240480248)),
    'ring_side_right': (
        1686.7638467077434, 1028.958595729471, 764.8482765186745, 2048, 1550,
        (-0.05608575951139094, 0.05360200623431903, 0.723359075890559, -0.6860997448144425),
        (1.305500263356305, -0.27879623228142614, 1.3959945222788004)),
}


def scaled_intrinsics(intrinsics: np.ndarray, scale_x: float, scale_y: float) -> np.ndarray:
    """K for an image resized by (scale_x, scale_y), pixel-corner convention as MapTR.

    Args:
        intrinsics: (3, 3) K in pixels.
        scale_x: new width / old width.
        scale_y: new height / old height.

    Returns:
        (3, 3) float64 K with fx, cx scaled by scale_x and fy, cy by scale_y.
    """
    out = np.asarray(intrinsics, dtype=np.float64).copy()
    out[0] *= scale_x
    out[1] *= scale_y
    out[2] = [0.0, 0.0, 1.0]
    return out


def nuscenes_rig(width: int = 1600, height: int = 900) -> Rig:
    """The nuScenes rig in model order (:data:`insmapper_ros.rig.NUSCENES_CAMERAS`).

    Args:
        width: image width in pixels; intrinsics scale from 1600 (same field of view).
        height: image height in pixels; intrinsics scale from 900.

    Returns:
        A :class:`Rig` named ``nuscenes`` with cameras ``cam_front`` ... ``cam_back_right``.

    Raises:
        CalibrationError: for a non-positive size.
    """
    if width <= 0 or height <= 0:
        raise CalibrationError(f'nuscenes_rig: invalid image size {width}x{height}')
    cameras = []
    for name in NUSCENES_CAMERAS:
        translation, q_wxyz, f, cx, cy = NUSCENES_CALIBRATION[name.upper()]
        k = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        k = scaled_intrinsics(k, width / NUSCENES_SIZE[0], height / NUSCENES_SIZE[1])
        pose = make_transform(quaternion_to_rotation(q_wxyz), translation)
        cameras.append(CameraModel(name=name, intrinsics=k, width=width, height=height,
                                   base_from_optical=pose))
    return Rig(name='nuscenes', cameras=tuple(cameras))


def av2_ring_rig(scale: float = 1.0) -> Rig:
    """The Argoverse 2 ring rig (7 cameras) from the built-in copy of log 7fab2350.

    Args:
        scale: image scale factor (0.5 gives 1024x775 side cameras); intrinsics scale with it.

    Returns:
        A :class:`Rig` named ``av2_ring``; camera names are the AV2 sensor names
        (``ring_front_center`` ...), base_link = the AV2 egovehicle frame.
    """
    if scale <= 0:
        raise CalibrationError(f'av2_ring_rig: invalid scale {scale}')
    cameras = []
    for name in AV2_RING_CAMERAS:
        f, cx, cy, width, height, q_wxyz, translation = AV2_RING_CALIBRATION[name]
        w, h = int(round(width * scale)), int(round(height * scale))
        k = scaled_intrinsics(np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]),
                              w / width, h / height)
        pose = make_transform(quaternion_to_rotation(q_wxyz), translation)
        cameras.append(CameraModel(name=name, intrinsics=k, width=w, height=h,
                                   base_from_optical=pose))
    return Rig(name='av2_ring', cameras=tuple(cameras))
