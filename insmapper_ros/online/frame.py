"""Turn a synchronised image set into model inputs, naming every camera that is unusable.

ROS-free (the conversions accept rclpy and rosbags messages alike). Bad input never raises past
:meth:`FrameAssembler.assemble` as anything but :class:`FrameFaults`, which lists one
:class:`CameraFault` per bad camera with a kind the diagnostics count:

- ``decode``: the image does not decode (corrupt JPEG, unsupported encoding or format);
- ``camera_info``: no CameraInfo received yet, or the last one is invalid;
- ``transform``: no ``frame_id <- <camera>_optical`` transform;
- ``size``: the image size disagrees with the CameraInfo size;
- ``calibration``: intrinsics or extrinsics are non-finite or degenerate.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from insmapper_ros.errors import CalibrationError
from insmapper_ros.online.sync import SyncedSet
from insmapper_ros.rig import CameraModel
from msg_conversions.camera_info import Intrinsics, camera_info_to_intrinsics
from msg_conversions.errors import ConversionError
from msg_conversions.image import image_msg_to_rgb

FAULT_KINDS = ('decode', 'camera_info', 'transform', 'size', 'calibration')

# camera name -> (4, 4) base_from_optical; raises CalibrationError or ConversionError.
ExtrinsicsLookup = Callable[[str], np.ndarray]


@dataclass(frozen=True)
class CameraFault:
    """Why one camera of a set is unusable.

    Attributes:
        camera: camera name.
        kind: one of :data:`FAULT_KINDS`.
        message: the underlying error, naming the bad value.
    """

    camera: str
    kind: str
    message: str

    def __str__(self) -> str:
        return f'{self.camera}: {self.kind}: {self.message}'


class FrameFaults(Exception):
    """A set was skipped; ``faults`` names each bad camera."""

    def __init__(self, faults: list[CameraFault]) -> None:
        super().__init__('; '.join(str(f) for f in faults))
        self.faults = faults


@dataclass(frozen=True)
class FrameInputs:
    """Model inputs of one set, in camera order.

    Attributes:
        stamp_ns: the set stamp.
        cameras: camera names.
        images: (H, W, 3) uint8 RGB per camera.
        intrinsics: (3, 3) float64 K in pixels per camera.
        base_from_optical: (4, 4) float64 ``frame_id <- <camera>_optical`` per camera.
    """

    stamp_ns: int
    cameras: tuple[str, ...]
    images: list[np.ndarray]
    intrinsics: list[np.ndarray]
    base_from_optical: list[np.ndarray]


class FrameAssembler:
    """Holds the latest CameraInfo per camera and assembles sets into :class:`FrameInputs`.

    Decoding runs on a small thread pool (OpenCV's decoder releases the GIL): the cameras of a
    set decode in parallel, and :meth:`prefetch` starts an image's decode when it arrives, so
    only the set's last image is still decoding when the set completes. Pool jobs only decode
    (they never wait on each other), so the pool cannot deadlock.

    Args:
        cameras: camera names in model order.
        extrinsics: lookup of ``base_from_optical`` per camera (TF store or calibration file).
        decode_threads: decode threads; 0 or 1 decodes inline on the caller's thread.
        prefetch_limit: decoded-ahead images kept (oldest dropped first).
    """

    def __init__(self, cameras: tuple[str, ...], extrinsics: ExtrinsicsLookup,
                 decode_threads: int = 0, prefetch_limit: int = 32) -> None:
        self._cameras = cameras
        self._extrinsics = extrinsics
        self._lock = threading.Lock()
        self._intrinsics: dict[str, Intrinsics | str] = {}
        self._pool = (ThreadPoolExecutor(decode_threads, thread_name_prefix='insmapper_decode')
                      if decode_threads > 1 else None)
        # id(msg) -> (msg, future); the message is held so its id stays unique while queued.
        self._prefetched: dict[int, tuple[object, Future]] = {}
        self._prefetch_limit = prefetch_limit

    def close(self) -> None:
        """Stop the decode threads."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def prefetch(self, msg: object) -> None:
        """Start decoding an image that just arrived (no-op without decode threads)."""
        if self._pool is None:
            return
        with self._lock:
            if id(msg) in self._prefetched:
                return
            self._prefetched[id(msg)] = (msg, self._pool.submit(image_msg_to_rgb, msg))
            while len(self._prefetched) > self._prefetch_limit:
                oldest = next(iter(self._prefetched))
                self._prefetched.pop(oldest)[1].cancel()

    def set_camera_info(self, camera: str, msg: object) -> str | None:
        """Store a CameraInfo for ``camera``; returns the reason it is invalid, or None.

        An invalid CameraInfo replaces a valid one: sets fail until a good one arrives.
        """
        try:
            value: Intrinsics | str = camera_info_to_intrinsics(msg)
        except ConversionError as err:
            value = str(err)
        with self._lock:
            self._intrinsics[camera] = value
        return value if isinstance(value, str) else None

    def has_camera_info(self, camera: str) -> bool:
        """True once a valid CameraInfo was received for ``camera``."""
        with self._lock:
            return isinstance(self._intrinsics.get(camera), Intrinsics)

    def assemble(self, synced: SyncedSet) -> FrameInputs:
        """Decode and check every camera of ``synced``.

        Raises:
            FrameFaults: listing each camera that is unusable (all are checked).
        """
        decoding = [self._decode_job(msg) for msg in synced.messages]
        results = [self._checked(camera, job)
                   for camera, job in zip(synced.cameras, decoding, strict=True)]
        faults = [r for r in results if isinstance(r, CameraFault)]
        if faults:
            raise FrameFaults(faults)
        return FrameInputs(synced.stamp_ns, synced.cameras, [r[0] for r in results],
                           [r[1] for r in results], [r[2] for r in results])

    def _decode_job(self, msg: object) -> Future | object:
        """The prefetched decode of ``msg``, a new pool job, or ``msg`` itself (inline)."""
        with self._lock:
            entry = self._prefetched.pop(id(msg), None)
        if entry is not None and entry[0] is msg and not entry[1].cancelled():
            return entry[1]
        return msg if self._pool is None else self._pool.submit(image_msg_to_rgb, msg)

    def _checked(self, camera: str,
                 job: Future | object) -> tuple[np.ndarray, np.ndarray, np.ndarray] | CameraFault:
        try:
            return self._camera_inputs(camera, job)
        except _Fault as fault:
            return CameraFault(camera, fault.kind, fault.message)

    def _camera_inputs(self, camera: str,
                       job: Future | object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self._lock:
            info = self._intrinsics.get(camera)
        if info is None:
            raise _Fault('camera_info', 'no CameraInfo received')
        if isinstance(info, str):
            raise _Fault('camera_info', info)
        try:
            base_from_optical = np.asarray(self._extrinsics(camera), dtype=np.float64)
        except (ConversionError, CalibrationError) as err:
            raise _Fault('transform', str(err)) from err
        try:
            rgb = job.result() if isinstance(job, Future) else image_msg_to_rgb(job)
        except ConversionError as err:
            raise _Fault('decode', str(err)) from err
        height, width = rgb.shape[:2]
        if (width, height) != (info.width, info.height):
            raise _Fault('size', f'image is {width}x{height} but CameraInfo says '
                                 f'{info.width}x{info.height}')
        try:
            model = CameraModel(camera, info.matrix, info.width, info.height, base_from_optical)
        except CalibrationError as err:
            raise _Fault('calibration', str(err)) from err
        return rgb, model.intrinsics, model.base_from_optical


class _Fault(Exception):
    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message
