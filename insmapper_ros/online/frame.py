"""Turn a synchronised image set into model inputs, naming every camera that is unusable.

ROS-free (the conversions accept rclpy and rosbags messages alike). Bad input never raises past
:meth:`FrameAssembler.assemble` as anything but :class:`FrameFaults`, which lists one
:class:`CameraFault` per bad camera with a kind the diagnostics count:

- ``decode``: the image does not decode (corrupt JPEG or header, unsupported encoding or
  format);
- ``camera_info``: no CameraInfo received yet, or the last one is invalid (implausible K, a
  size over the pixel limit);
- ``transform``: no ``frame_id <- <camera>_optical`` transform;
- ``size``: the image size (from the JPEG / PNG header, before decoding) disagrees with the
  CameraInfo size, or the decoded size with the CameraInfo size (reduced by the decode factor);
- ``calibration``: intrinsics or extrinsics are non-finite or degenerate.

Decoding ahead (:meth:`FrameAssembler.prefetch`, issue 13): the node hands each image the
synchroniser queued to the assembler as it arrives; if it passes the same checks, it starts
decoding on the pool at once, so that when the set's last image arrives only that image is
still decoding. It is bounded as tightly as the set's own decoding (issue 14 item 1): an image
is decoded only after its checks (a JPEG bomb never is), at most one image per camera is
decoded ahead, and the next :meth:`~FrameAssembler.assemble` takes or drops every image
decoded ahead for its cameras, so no decoded image outlives the next set and the decode work
per assembled set is at most twice its own (docs/node.md, "Inference and outputs").

Reduced decoding (``decode_min_size``): a JPEG is decoded at 1/2, 1/4 or 1/8 of its size when
that still covers the given size (twice the network input, :func:`reduced_decode_size`), about
2x faster for a 1600x900 camera at 1/2 (docs/model.md, "Fast path"); its intrinsics are
divided by the factor (:func:`msg_conversions.image.reduced_intrinsics`, which says why exactly
``1 / f``). Raw images and PNGs are decoded at full size.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import CancelledError, Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from insmapper_ros.errors import CalibrationError
from insmapper_ros.online.sync import SyncedSet
from insmapper_ros.rig import CameraModel
from msg_conversions.camera_info import Intrinsics, camera_info_to_intrinsics
from msg_conversions.errors import ConversionError
from msg_conversions.image import (
    DEFAULT_MAX_PIXELS,
    decoded_size_mismatch,
    image_msg_reduction,
    image_msg_size,
    image_msg_to_rgb,
    reduced_intrinsics,
)

if TYPE_CHECKING:  # the model package imports torch; this module does not
    from insmapper_ros.model.config import InputConfig

FAULT_KINDS = ('decode', 'camera_info', 'transform', 'size', 'calibration')

# camera name -> (4, 4) base_from_optical; raises CalibrationError or ConversionError.
ExtrinsicsLookup = Callable[[str], np.ndarray]


def reduced_decode_size(input_config: InputConfig | None) -> tuple[int, int] | None:
    """The ``decode_min_size`` for a model's input: twice its (width, height), or None.

    A letterbox model scales every image into its input by ``min(H / h, W / w)``
    (:func:`~insmapper_ros.model.preprocess.preprocess_frame`). A decoded image that only just
    covers W x H is smoother than the full decode + bilinear resize the models are trained on
    and cost 0.004 mAP on the sample bag (800x450 at 1/2 for a 320x176 input); at least twice
    the input in each direction keeps the training-time look (1600x900 at 1/2 for
    ``small_lite``: the same or better mAP on a 1600x900 bag, 86 % of the decode saving;
    docs/model.md, "Fast path"). MapTR's ``fixed_scale`` presets resize by a fixed
    factor of the image they get (0.2 or 0.5): a reduced image would change their input size,
    so they decode at full size (None), as does a predictor without a config.

    Args:
        input_config: the model's ``config.input`` (an
            :class:`~insmapper_ros.model.config.InputConfig`), or None.
    """
    if input_config is None or input_config.resize != 'letterbox':
        return None
    return 2 * input_config.width, 2 * input_config.height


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
        images: (H, W, 3) uint8 RGB per camera: the CameraInfo size, or that size reduced
            by the camera's JPEG decode factor (``decode_min_size``).
        intrinsics: (3, 3) float64 K in pixels of those images per camera.
        base_from_optical: (4, 4) float64 ``frame_id <- <camera>_optical`` per camera.
    """

    stamp_ns: int
    cameras: tuple[str, ...]
    images: list[np.ndarray]
    intrinsics: list[np.ndarray]
    base_from_optical: list[np.ndarray]


class FrameAssembler:
    """Holds the latest CameraInfo per camera and assembles sets into :class:`FrameInputs`.

    An image is decoded only after the cheap checks pass (CameraInfo, transform, the image size
    read from the JPEG / PNG header against the CameraInfo size, calibration): a small file
    whose header claims a huge size is a ``size`` fault and is never decoded. The checked
    cameras of a set decode in parallel on a small thread pool (OpenCV's decoder releases the
    GIL), each either ahead of the set (:meth:`prefetch`: at most one image per camera, taken
    or dropped by the next :meth:`assemble`, so no decoded image outlives the next set) or when
    the set is assembled; pool jobs only decode, so the pool cannot deadlock.

    Args:
        cameras: camera names in model order.
        extrinsics: lookup of ``base_from_optical`` per camera (TF store or calibration file).
        decode_threads: decode threads; 0 or 1 decodes inline on the caller's thread (and
            nothing ahead).
        max_pixels: largest CameraInfo ``width * height`` accepted; an image is decoded only at
            its CameraInfo's size, so this bounds the memory one decoded image takes.
        decode_min_size: (width, height) a reduced JPEG decode must still cover (twice the
            network input of a letterbox model, :func:`reduced_decode_size`); None decodes every
            image at full size.
    """

    def __init__(self, cameras: tuple[str, ...], extrinsics: ExtrinsicsLookup,
                 decode_threads: int = 0, max_pixels: int = DEFAULT_MAX_PIXELS,
                 decode_min_size: tuple[int, int] | None = None) -> None:
        self._cameras = cameras
        self._extrinsics = extrinsics
        self._max_pixels = max_pixels
        self._decode_min_size = decode_min_size
        self._lock = threading.Lock()
        self._intrinsics: dict[str, Intrinsics | str] = {}
        self._pool = (ThreadPoolExecutor(decode_threads, thread_name_prefix='insmapper_decode')
                      if decode_threads > 1 else None)
        # camera -> its image decoding ahead of its set (at most one per camera)
        self._ahead: dict[str, _Ahead] = {}
        self._closed = False

    def close(self) -> None:
        """Stop the decode threads and drop the images decoded ahead."""
        with self._lock:
            ahead, self._ahead, self._closed = self._ahead, {}, True
        for entry in ahead.values():
            entry.future.cancel()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def prefetch(self, camera: str, msg: object) -> bool:
        """Start decoding ``camera``'s image ``msg`` before its set is complete.

        Call it for an image the synchroniser queued (or whose arrival completed a set). It
        does nothing without decode threads, after :meth:`close`, while an image of ``camera``
        decoded ahead waits for the next :meth:`assemble`, or when the image fails a check (the
        set that uses it reports the fault when it is assembled).

        Returns:
            True if the decode was started.
        """
        if self._pool is None:
            return False
        with self._lock:
            if camera in self._ahead:
                return False
        try:
            checked = self._check(camera, msg)
        except _Fault:
            return False
        with self._lock:
            if camera in self._ahead or self._closed:
                return False
            _, future = self._start_decode(checked)
            assert future is not None  # there is a pool
            self._ahead[camera] = _Ahead(msg, future)
        return True

    def set_camera_info(self, camera: str, msg: object) -> str | None:
        """Store a CameraInfo for ``camera``; returns the reason it is invalid, or None.

        An invalid CameraInfo replaces a valid one: sets fail until a good one arrives.
        """
        try:
            value: Intrinsics | str = camera_info_to_intrinsics(msg, self._max_pixels)
        except ConversionError as err:
            value = str(err)
        with self._lock:
            self._intrinsics[camera] = value
        return value if isinstance(value, str) else None

    def assemble(self, synced: SyncedSet) -> FrameInputs:
        """Check, then decode, every camera of ``synced`` (or take its decode ahead).

        Raises:
            FrameFaults: listing each camera that is unusable (all are checked; the cameras
                that pass the checks are decoded, so their decode faults are listed too).
        """
        ahead = self._take_ahead(synced)
        checked = [self._checked(camera, msg)
                   for camera, msg in zip(synced.cameras, synced.messages, strict=True)]
        jobs = [c if isinstance(c, CameraFault)
                else self._start_decode(c, ahead.pop(c.camera, None)) for c in checked]
        for entry in ahead.values():  # cameras that failed a check
            entry.future.cancel()
        results = [job if isinstance(job, CameraFault) else self._decoded(job) for job in jobs]
        faults = [r for r in results if isinstance(r, CameraFault)]
        if faults:
            raise FrameFaults(faults)
        return FrameInputs(synced.stamp_ns, synced.cameras, [r[0] for r in results],
                           [r[1] for r in results], [r[2] for r in results])

    def _checked(self, camera: str, msg: object) -> _Checked | CameraFault:
        try:
            return self._check(camera, msg)
        except _Fault as fault:
            return CameraFault(camera, fault.kind, fault.message)

    def _check(self, camera: str, msg: object) -> _Checked:
        """Every check that needs no decoding; raises :class:`_Fault`."""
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
            width, height = image_msg_size(msg)
        except ConversionError as err:
            raise _Fault('decode', str(err)) from err
        if (width, height) != (info.width, info.height):
            raise _Fault('size', f'image is {width}x{height} but CameraInfo says '
                                 f'{info.width}x{info.height}; not decoded')
        try:
            model = CameraModel(camera, info.matrix, info.width, info.height, base_from_optical)
        except CalibrationError as err:
            raise _Fault('calibration', str(err)) from err
        try:
            factor = image_msg_reduction(msg, self._decode_min_size)
        except ConversionError as err:
            raise _Fault('decode', str(err)) from err
        return _Checked(camera, msg, model, factor)

    def _take_ahead(self, synced: SyncedSet) -> dict[str, _Ahead]:
        """Remove every image decoded ahead for the set's cameras; return the set's own.

        The others (older images of a set that never formed or was dropped, or an image that
        arrived after this set formed) are cancelled or left to finish unreferenced.
        """
        with self._lock:
            entries = {c: self._ahead.pop(c) for c in synced.cameras if c in self._ahead}
        own = dict(zip(synced.cameras, synced.messages, strict=True))
        for camera, entry in list(entries.items()):
            if entry.msg is not own[camera]:
                entry.future.cancel()
                del entries[camera]
        return entries

    def _start_decode(self, checked: _Checked,
                      ahead: _Ahead | None = None) -> tuple[_Checked, Future | None]:
        """The decode of a checked camera: its decode ahead if there is one.

        A decode ahead always fits: the set's checks passed for the same message with the
        current CameraInfo, whose size the image header must equal, so the pixel limit and the
        decode factor are those the decode ahead was started with.
        """
        if ahead is not None:
            return checked, ahead.future
        if self._pool is None:
            return checked, None
        return checked, self._pool.submit(image_msg_to_rgb, checked.msg, _pixels(checked.model),
                                          self._decode_min_size)

    def _decoded(self, job: tuple[_Checked, Future | None]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | CameraFault:
        checked, future = job
        model = checked.model
        try:
            rgb = (future.result() if future is not None
                   else image_msg_to_rgb(checked.msg, _pixels(model), self._decode_min_size))
        except ConversionError as err:
            return CameraFault(checked.camera, 'decode', str(err))
        except CancelledError:  # close() ran while this set was being assembled (shutdown)
            return CameraFault(checked.camera, 'decode', 'decode cancelled: the frame '
                               'assembler was closed')
        mismatch = decoded_size_mismatch(rgb, model.width, model.height, checked.factor)
        if mismatch is not None:  # decoder and header disagree
            return CameraFault(checked.camera, 'size', mismatch)
        return (rgb, reduced_intrinsics(model.intrinsics, checked.factor),
                model.base_from_optical)


@dataclass(frozen=True)
class _Checked:
    """A camera of a set that passed every check but decoding; decoded at 1 / ``factor``."""

    camera: str
    msg: object
    model: CameraModel
    factor: int


@dataclass(frozen=True)
class _Ahead:
    """An image decoding ahead of its set: the message and the pool job."""

    msg: object
    future: Future


def _pixels(model: CameraModel) -> int:
    """The pixel limit an image of ``model`` is decoded with: its CameraInfo size."""
    return model.width * model.height


class _Fault(Exception):
    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message
