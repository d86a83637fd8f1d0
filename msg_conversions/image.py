"""Images: ``sensor_msgs/CompressedImage`` and ``sensor_msgs/Image`` <-> RGB uint8 arrays.

Readers return (H, W, 3) ``uint8`` RGB. The message buffer is viewed, not copied
(``np.frombuffer``); the one copy is the colour conversion or decode that produces the result.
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


def _buffer(data: Any) -> np.ndarray:
    """Zero-copy uint8 view of a message's ``data`` (array.array, bytes, list or ndarray)."""
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1) if data.dtype == np.uint8 else data.astype(np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)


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


def compressed_to_rgb(msg: Any) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (JPEG or PNG) -> (H, W, 3) uint8 RGB."""
    compressed_format(msg.format)
    buf = _buffer(msg.data)
    if buf.size == 0:
        raise ConversionError('CompressedImage has empty data')
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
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


def image_msg_to_rgb(msg: Any) -> np.ndarray:
    """Either image message -> (H, W, 3) uint8 RGB; dispatches on the fields present."""
    if hasattr(msg, 'format') and not hasattr(msg, 'encoding'):
        return compressed_to_rgb(msg)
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
                              fmt: str = 'jpeg') -> Any:
    """Already-encoded bytes -> ``CompressedImage``, the bytes passed through unchanged."""
    fmt = compressed_format(fmt)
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
