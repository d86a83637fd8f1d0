"""Images: ``sensor_msgs/CompressedImage`` and ``sensor_msgs/Image`` <-> RGB uint8 arrays.

Readers return (H, W, 3) ``uint8`` RGB. The message buffer is viewed, not copied
(``np.frombuffer``); the one copy is the colour conversion or decode that produces the result.

A compressed image's size is read from its header (:func:`encoded_image_size`: the JPEG frame
header, the PNG ``IHDR`` chunk) before decoding, so a small file claiming a huge size (a
"JPEG bomb": 42 kB saying 30000 x 30000 would take 2.7 GB) is refused without allocating it.

Reduced decoding: given a ``min_size`` (e.g. the network input), a JPEG is decoded at 1/2, 1/4
or 1/8 of its size (libjpeg's DCT scaling, ``cv2.IMREAD_REDUCED_COLOR_*``) when the result still
covers ``min_size``: about 2x faster for a 1600x900 frame at 1/2, and closer to an area-averaged
downscale than full decode + bilinear resize (``benchmarks/image_decode.py``).
:func:`image_msg_reduction` says which factor a message will be decoded at,
:func:`reduced_size` the decoded size and :func:`reduced_intrinsics` its intrinsics.

Pixel-centre convention of the reduction (measured; ``tests/node/test_frame.py`` holds the
tests): libjpeg's DCT scaling keeps pixel areas, as ``cv2.INTER_AREA`` does: reduced pixel ``j``
covers full pixels ``f j .. f j + f - 1``, so a point at continuous position ``u`` (origin at the
image's top-left corner) moves to ``u / f`` exactly, also for sizes that are not a multiple of
``f`` (the last pixel is partial). A Gaussian blob's centroid lands within 0.013 reduced pixels
of ``u / f`` at 1/2, 1/4 and 1/8, where the pixel-centre alternative (``u / f`` with the origin
at the first pixel's centre) would be off by ``(f - 1) / (2 f)``, 0.25-0.44 pixels. The
intrinsics are therefore divided by exactly ``f`` (``fx, cx`` and ``fy, cy``; not scaled by the
decoded / full size ratio, which differs from ``1 / f`` when the size is not a multiple of
``f``): the convention in which :func:`insmapper_ros.model.preprocess.preprocess_frame` scales K
for its (half-pixel-centred, ``cv2.resize``) letterbox resize, so a 3D point still projects
onto its pixels in the network input after reduced decoding + that resize.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from msg_conversions.errors import ConversionError
from msg_conversions.time import make_header
from msg_conversions.types import MessageTypes

# encoding -> (channels, OpenCV conversion to RGB or None when the layout already is RGB)
RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {
    'rgb8': (3, None),
    'bgr8': (3, cv2.COLOR_BGR2RGB),
    'rgba8': (4, cv2.COLOR_RGBA2RGB),
    'bgra8': (4, cv2.COLOR_BGRA2RGB),
    'mono8': (1, cv2.COLOR_GRAY2RGB),
}
COMPRESSED_FORMATS = ('jpeg', 'png')
# Largest image decoded by default: 4096 x 4096 (48 MiB as RGB; a 4K camera is 8.3 Mpx).
DEFAULT_MAX_PIXELS = 4096 * 4096
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
# JPEG start-of-frame markers (ITU T.81 table B.1): SOF0-SOF15 without DHT (C4), JPG (C8) and
# DAC (CC). The frame header after the length is: precision (1 byte), height, width (2 each).
JPEG_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Markers without a length field: TEM and RST0-7 (T.81 table B.1).
JPEG_STANDALONE_MARKERS = frozenset([0x01, *range(0xD0, 0xD8)])
# JPEG decode reduction factor -> OpenCV flag (libjpeg scales by 1/2, 1/4, 1/8 while decoding)
JPEG_REDUCTIONS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2,
                   4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def _buffer(data: Any) -> np.ndarray:
    """Zero-copy uint8 view of a message's ``data`` (array.array, bytes, list or ndarray)."""
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1) if data.dtype == np.uint8 else data.astype(np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)


def _is_compressed(msg: Any) -> bool:
    """A ``CompressedImage`` (``format``, no ``encoding``) rather than an ``Image``."""
    return hasattr(msg, 'format') and not hasattr(msg, 'encoding')


def compressed_format(fmt: str) -> str:
    """Normalise a CompressedImage ``format`` (``'jpeg'``, ``'rgb8; jpeg compressed bgr8'``).

    Raises:
        ConversionError: for a format other than JPEG or PNG.
    """
    text = fmt.lower()
    if 'jpeg' in text or 'jpg' in text:
        return 'jpeg'
    if 'png' in text:
        return 'png'
    raise ConversionError(f'unsupported CompressedImage format {fmt!r}; expected jpeg or png')


def _jpeg_size(data: memoryview) -> tuple[int, int]:
    """(width, height) from the first frame header of a JPEG, walking the marker segments.

    Segments are skipped by their length, so a thumbnail inside an APP1 (Exif) segment is never
    mistaken for the image's own frame header.
    """
    n, i = len(data), 2
    while i < n:
        if data[i] != 0xFF:
            raise ConversionError(f'JPEG header: no marker at byte {i} (corrupt header)')
        while i < n and data[i] == 0xFF:  # fill bytes (T.81 B.1.1.2)
            i += 1
        if i >= n:
            break
        marker = data[i]
        i += 1
        if marker in JPEG_STANDALONE_MARKERS:
            continue
        if marker in (0xD9, 0xDA):  # EOI or SOS before any frame header
            raise ConversionError('JPEG header: no frame header before the image data')
        if i + 2 > n:
            break
        length = data[i] << 8 | data[i + 1]
        if length < 2:
            raise ConversionError(f'JPEG header: segment length {length} at byte {i}')
        if marker in JPEG_SOF_MARKERS:
            if i + 7 > n:
                break
            height = data[i + 3] << 8 | data[i + 4]
            width = data[i + 5] << 8 | data[i + 6]
            return width, height
        i += length
    raise ConversionError(f'JPEG header: no frame header in {n} bytes (truncated)')


def encoded_image_size(data: Any) -> tuple[int, int]:
    """(width, height) of a JPEG or PNG from its header alone, without decoding.

    Args:
        data: the encoded bytes (bytes, array.array, list or uint8 ndarray).

    Returns:
        (width, height) in pixels, both >= 1.

    Raises:
        ConversionError: for data that is neither JPEG nor PNG, a header that cannot be read,
            or a zero size (a JPEG height defined later by a DNL marker is not supported).
    """
    view = memoryview(_buffer(data))
    if bytes(view[:2]) == b'\xff\xd8':
        width, height = _jpeg_size(view)
    elif bytes(view[:8]) == PNG_SIGNATURE:
        if len(view) < 24 or bytes(view[12:16]) != b'IHDR':
            raise ConversionError('PNG header: no IHDR chunk first (corrupt or truncated)')
        width = int.from_bytes(view[16:20], 'big')
        height = int.from_bytes(view[20:24], 'big')
    else:
        raise ConversionError(f'not a JPEG or PNG: starts with {bytes(view[:8])!r}')
    if width == 0 or height == 0:
        raise ConversionError(f'encoded image header gives zero size {width}x{height}')
    return width, height


def image_msg_size(msg: Any) -> tuple[int, int]:
    """(width, height) of either image message without decoding it (header or fields).

    Raises:
        ConversionError: for an unreadable compressed header or a non-image message.
    """
    if _is_compressed(msg):
        return encoded_image_size(msg.data)
    if hasattr(msg, 'encoding'):
        return int(msg.width), int(msg.height)
    raise ConversionError(f'not an image message: {type(msg).__name__}')


def reduced_size(width: int, height: int, factor: int) -> tuple[int, int]:
    """(width, height) of an image decoded at 1 / ``factor``: libjpeg rounds up.

    Raises:
        ConversionError: for a factor not in :data:`JPEG_REDUCTIONS`.
    """
    if factor not in JPEG_REDUCTIONS:
        raise ConversionError(f'JPEG decode reduction {factor!r} is not one of '
                              f'{sorted(JPEG_REDUCTIONS)}')
    return -(-width // factor), -(-height // factor)


def decoded_size_mismatch(rgb: np.ndarray, width: int, height: int, factor: int) -> str | None:
    """Why ``rgb`` is not the ``width`` x ``height`` image decoded at 1 / ``factor``, or None.

    Args:
        rgb: the decoded (H, W, 3) image.
        width: the CameraInfo width.
        height: the CameraInfo height.
        factor: the decode factor (:func:`image_msg_reduction`).

    Returns:
        None when the sizes agree, else a message naming both sizes.
    """
    expected = reduced_size(width, height, factor)
    got = rgb.shape[1::-1]
    if tuple(got) == expected:
        return None
    at = f' at 1/{factor}: {expected[0]}x{expected[1]}' if factor > 1 else ''
    return f'decoded image is {got[0]}x{got[1]} but CameraInfo says {width}x{height}{at}'


def jpeg_reduction(width: int, height: int, min_size: tuple[int, int] | None) -> int:
    """The largest factor of :data:`JPEG_REDUCTIONS` whose reduced size covers ``min_size``.

    Args:
        width: the full image width.
        height: the full image height.
        min_size: (width, height) the decoded image must keep at least, or None (factor 1).

    Returns:
        1, 2, 4 or 8; 1 when even 1/2 would be smaller than ``min_size`` in either dimension.
    """
    if min_size is None:
        return 1
    min_width, min_height = min_size
    fitting = [1]
    for factor in JPEG_REDUCTIONS:
        reduced_width, reduced_height = reduced_size(width, height, factor)
        if reduced_width >= min_width and reduced_height >= min_height:
            fitting.append(factor)
    return max(fitting)


def reduced_intrinsics(intrinsics: np.ndarray, factor: int) -> np.ndarray:
    """(3, 3) K of an image decoded at 1 / ``factor`` from the full image's K.

    The first two rows (``fx, skew, cx`` and ``fy, cy``) are divided by ``factor``: exact for
    libjpeg's area-preserving DCT scaling in the top-left-corner pixel convention the pipeline
    scales K in (module docstring).

    Args:
        intrinsics: (3, 3) K of the full image, pixels.
        factor: 1, 2, 4 or 8 (:data:`JPEG_REDUCTIONS`).

    Returns:
        A new (3, 3) float64 K.

    Raises:
        ConversionError: for a factor not in :data:`JPEG_REDUCTIONS`.
    """
    if factor not in JPEG_REDUCTIONS:
        raise ConversionError(f'JPEG decode reduction {factor!r} is not one of '
                              f'{sorted(JPEG_REDUCTIONS)}')
    k = np.array(intrinsics, dtype=np.float64)
    k[:2] /= factor
    return k


def image_msg_reduction(msg: Any, min_size: tuple[int, int] | None) -> int:
    """The factor :func:`image_msg_to_rgb` decodes ``msg`` at for this ``min_size``.

    Args:
        msg: a ``CompressedImage`` or ``Image``.
        min_size: as for :func:`compressed_to_rgb`.

    Returns:
        :func:`jpeg_reduction` of the JPEG header's size for a JPEG ``CompressedImage``; 1 for
        a PNG, a raw ``Image`` or ``min_size`` None.

    Raises:
        ConversionError: for an unsupported compressed format or an unreadable JPEG header.
    """
    if min_size is None or not _is_compressed(msg) or compressed_format(msg.format) != 'jpeg':
        return 1
    return jpeg_reduction(*encoded_image_size(msg.data), min_size)


def compressed_to_rgb(msg: Any, max_pixels: int = DEFAULT_MAX_PIXELS,
                      min_size: tuple[int, int] | None = None) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (JPEG or PNG) -> (H, W, 3) uint8 RGB.

    Args:
        msg: the message.
        max_pixels: refuse (without decoding) an image whose header gives more pixels.
        min_size: (width, height): decode a JPEG at the largest reduction
            (:func:`jpeg_reduction`) that keeps at least this size; the result is then
            :func:`reduced_size` of the header's size. None (and any PNG) decodes at full size.

    Raises:
        ConversionError: for another format, empty or corrupt data, or a header size over
            ``max_pixels``.
    """
    fmt = compressed_format(msg.format)
    buf = _buffer(msg.data)
    if buf.size == 0:
        raise ConversionError('CompressedImage has empty data')
    try:
        width, height = encoded_image_size(buf)
    except ConversionError as err:
        raise ConversionError(f'CompressedImage ({msg.format!r}, {buf.size} bytes) could not be '
                              f'decoded: {err}') from err
    if width * height > max_pixels:
        raise ConversionError(f'CompressedImage header says {width}x{height} '
                              f'({width * height} pixels, over the limit of {max_pixels}); '
                              'not decoded')
    factor = jpeg_reduction(width, height, min_size) if fmt == 'jpeg' else 1
    # Camera images are in sensor orientation; ignoring Exif orientation also keeps the decoded
    # size equal to the header's (or its reduced size).
    bgr = cv2.imdecode(buf, JPEG_REDUCTIONS[factor] | cv2.IMREAD_IGNORE_ORIENTATION)
    if bgr is None:
        raise ConversionError(
            f'CompressedImage ({msg.format!r}, {buf.size} bytes) could not be decoded')
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def raw_to_rgb(msg: Any) -> np.ndarray:
    """``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8; rows padded via ``step``) -> RGB."""
    encoding = str(msg.encoding).lower()
    if encoding not in RAW_ENCODINGS:
        if encoding.endswith('16') and msg.is_bigendian:
            raise ConversionError(f'big-endian 16-bit encoding {msg.encoding!r} is not supported')
        raise ConversionError(
            f'unsupported Image encoding {msg.encoding!r}; expected one of {list(RAW_ENCODINGS)}')
    channels, code = RAW_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ConversionError(f'Image has zero size {width}x{height}')
    if step < width * channels:
        raise ConversionError(
            f'Image step {step} is smaller than width {width} x {channels} channels')
    buf = _buffer(msg.data)
    if buf.size != step * height:
        raise ConversionError(
            f'Image data has {buf.size} bytes, expected step {step} x height {height} = '
            f'{step * height} (truncated or mis-sized)')
    # (H * step,) -> (H, step) -> (H, W, C): a strided view that drops row padding.
    view = buf.reshape(height, step)[:, :width * channels].reshape(height, width, channels)
    if code is None:
        return view.copy()  # the one copy: contiguous, and independent of the message
    return cv2.cvtColor(view if channels > 1 else view[..., 0], code)


def image_msg_to_rgb(msg: Any, max_pixels: int = DEFAULT_MAX_PIXELS,
                     min_size: tuple[int, int] | None = None) -> np.ndarray:
    """Either image message -> (H, W, 3) uint8 RGB; dispatches on the fields present.

    ``max_pixels`` bounds a compressed image's decoded size (a raw image is already in memory);
    ``min_size`` allows a reduced JPEG decode (:func:`compressed_to_rgb`; raw images are
    returned at full size).
    """
    if _is_compressed(msg):
        return compressed_to_rgb(msg, max_pixels, min_size)
    if hasattr(msg, 'encoding'):
        return raw_to_rgb(msg)
    raise ConversionError(f'not an image message: {type(msg).__name__}')


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3 or min(rgb.shape[:2]) == 0:
        raise ConversionError(
            f'expected an (H, W, 3) uint8 RGB array, got {rgb.shape} {rgb.dtype}')
    return rgb


def encode_rgb(rgb: np.ndarray, fmt: str = 'jpeg', quality: int = 90) -> bytes:
    """RGB array -> JPEG (``quality`` 1-100) or PNG bytes."""
    rgb = _check_rgb(rgb)
    fmt = compressed_format(fmt)
    if not 1 <= int(quality) <= 100:
        raise ConversionError(f'JPEG quality {quality} outside 1..100')
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == 'jpeg' else []
    ok, encoded = cv2.imencode('.jpg' if fmt == 'jpeg' else '.png', bgr, params)
    if not ok:
        raise ConversionError(f'OpenCV could not encode a {rgb.shape} image as {fmt}')
    return encoded.tobytes()


def encoded_to_compressed_msg(data: bytes, types: MessageTypes, stamp_ns: int, frame_id: str,
                              fmt: str = 'jpeg', *, format_text: str | None = None) -> Any:
    """Already-encoded bytes -> ``CompressedImage``, the bytes passed through unchanged.

    The message's ``format`` is ``fmt`` normalised (``jpeg`` or ``png``), or ``format_text`` as
    given when set (e.g. image_transport's ``'16UC1; png compressed'`` for a 16-bit PNG).
    """
    fmt = compressed_format(fmt) if format_text is None else format_text
    payload = np.frombuffer(data, dtype=np.uint8) if types.backend == 'rosbags' else bytes(data)
    return types.make('sensor_msgs/msg/CompressedImage',
                      header=make_header(types, stamp_ns, frame_id), format=fmt, data=payload)


def rgb_to_compressed_msg(rgb: np.ndarray, types: MessageTypes, stamp_ns: int, frame_id: str,
                          fmt: str = 'jpeg', quality: int = 90) -> Any:
    """RGB array -> ``CompressedImage`` (JPEG with ``quality``, or PNG)."""
    return encoded_to_compressed_msg(encode_rgb(rgb, fmt, quality), types, stamp_ns, frame_id, fmt)


def rgb_to_image_msg(rgb: np.ndarray, types: MessageTypes, stamp_ns: int, frame_id: str,
                     encoding: str = 'rgb8') -> Any:
    """RGB array -> raw ``sensor_msgs/Image`` in ``encoding`` (rows unpadded)."""
    rgb = _check_rgb(rgb)
    conversions = {'rgb8': None, 'bgr8': cv2.COLOR_RGB2BGR, 'rgba8': cv2.COLOR_RGB2RGBA,
                   'bgra8': cv2.COLOR_RGB2BGRA, 'mono8': cv2.COLOR_RGB2GRAY}
    if encoding not in conversions:
        raise ConversionError(f'unsupported Image encoding {encoding!r}')
    code = conversions[encoding]
    pixels = np.ascontiguousarray(rgb if code is None else cv2.cvtColor(rgb, code))
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    height, width = pixels.shape[:2]
    payload = pixels.reshape(-1) if types.backend == 'rosbags' else pixels.tobytes()
    return types.make('sensor_msgs/msg/Image', header=make_header(types, stamp_ns, frame_id),
                      height=height, width=width, encoding=encoding, is_bigendian=0,
                      step=width * channels, data=payload)
