"""Message classes from either backend, behind one small interface.

``rclpy`` classes come from the generated ``<pkg>.msg`` modules; ``rosbags`` classes from a
Jazzy typestore to which this project's ``insmapper_msgs`` definitions are added (``tf2_msgs``
is part of the rosbags Jazzy store). Both backends build messages from keyword fields;
:meth:`MessageTypes.make` fills the fields a caller leaves out with their ROS defaults, which
rclpy does itself and rosbags dataclasses do not.
"""

from __future__ import annotations

import functools
import importlib
import os
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from msg_conversions.errors import ConversionError

INSMAPPER_MSGS = ('MapElement', 'MapElementArray')

_NUMPY_DTYPES = {
    'bool': np.bool_, 'byte': np.uint8, 'char': np.uint8, 'int8': np.int8, 'uint8': np.uint8,
    'int16': np.int16, 'uint16': np.uint16, 'int32': np.int32, 'uint32': np.uint32,
    'int64': np.int64, 'uint64': np.uint64, 'float32': np.float32, 'float64': np.float64,
}


class MessageTypes(Protocol):
    """What a builder needs: a class per message type name, and a constructor with defaults."""

    def msg(self, name: str) -> type:
        """Class of ``name``, e.g. ``'sensor_msgs/msg/CompressedImage'``."""

    def make(self, msgtype: str, /, **fields: Any) -> Any:
        """Instance of ``msgtype`` with ``fields`` set and every other field at its default.

        ``msgtype`` is positional-only, so that a message field called ``name`` (e.g.
        ``diagnostic_msgs/msg/DiagnosticStatus.name``) can be given as a keyword.
        """


class RclpyTypes:
    """Message classes of the running ROS 2 installation (``rclpy``)."""

    backend = 'rclpy'

    def __init__(self) -> None:
        # name -> class: the node builds about 1,000 messages per output, so the import
        # machinery is asked once per type instead
        self._classes: dict[str, type] = {}

    def msg(self, name: str) -> type:
        """Import ``<pkg>.msg.<Name>``; raises :class:`ConversionError` when missing."""
        cls = self._classes.get(name)
        if cls is not None:
            return cls
        pkg, kind, cls_name = _split(name)
        try:
            cls = getattr(importlib.import_module(f'{pkg}.{kind}'), cls_name)
        except (ImportError, AttributeError) as err:
            raise ConversionError(f'message type {name!r} is not importable: {err}') from err
        self._classes[name] = cls
        return cls

    def make(self, msgtype: str, /, **fields: Any) -> Any:
        """Construct; rclpy fills defaults itself."""
        return self.msg(msgtype)(**fields)


class RosbagsTypes:
    """Message classes of a rosbags typestore (Jazzy plus ``insmapper_msgs``)."""

    backend = 'rosbags'

    def __init__(self, typestore: Any) -> None:
        self.typestore = typestore

    def msg(self, name: str) -> type:
        """Class from the typestore; raises :class:`ConversionError` listing nothing huge."""
        try:
            return self.typestore.types[name]
        except KeyError as err:
            raise ConversionError(f'message type {name!r} is not in the rosbags typestore'
                                  ) from err

    def make(self, msgtype: str, /, **fields: Any) -> Any:
        """Construct with defaults for every field not given."""
        cls = self.msg(msgtype)
        _, fielddefs = self.typestore.fielddefs[msgtype]
        values = {}
        for field_name, desc in fielddefs:
            values[field_name] = (fields.pop(field_name) if field_name in fields
                                  else self._default(desc))
        if fields:
            raise ConversionError(f'{msgtype} has no fields {sorted(fields)}')
        return cls(**values)

    def _default(self, desc: tuple) -> Any:
        """Default value of one field description (rosbags ``fielddefs`` format)."""
        nodetype, detail = desc
        kind = int(nodetype)
        if kind == 1:  # BASE
            base = detail[0]
            return '' if base in ('string', 'wstring') else (
                False if base == 'bool' else (0.0 if base.startswith('float') else 0))
        if kind == 2:  # NAME: a nested message
            return self.make(detail)
        sub, length = detail
        sub_kind, sub_detail = sub
        if int(sub_kind) == 1 and sub_detail[0] in _NUMPY_DTYPES:
            return np.zeros(length if kind == 3 else 0, dtype=_NUMPY_DTYPES[sub_detail[0]])
        if kind == 3:  # ARRAY of strings or messages
            return [self._default(sub) for _ in range(length)]
        return []  # SEQUENCE of strings or messages


def _split(name: str) -> tuple[str, str, str]:
    parts = name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ConversionError(f'bad message type name {name!r}; expected pkg/msg/Name')
    return parts[0], parts[1], parts[2]


def _insmapper_msg_dir() -> Path:
    """Where the ``insmapper_msgs`` .msg files are: the source tree, else the ament prefixes."""
    candidates = [Path(__file__).resolve().parent.parent / 'insmapper_msgs' / 'msg']
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / 'insmapper_msgs' / 'msg')
    for path in candidates:
        if all((path / f'{n}.msg').is_file() for n in INSMAPPER_MSGS):
            return path
    raise ConversionError(f'insmapper_msgs .msg files not found in {[str(c) for c in candidates]}')


@functools.cache
def rosbags_types() -> RosbagsTypes:
    """The shared rosbags typestore: ROS 2 Jazzy plus ``insmapper_msgs``."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    folder = _insmapper_msg_dir()
    add: dict = {}
    for name in INSMAPPER_MSGS:
        add.update(get_types_from_msg((folder / f'{name}.msg').read_text(),
                                      f'insmapper_msgs/msg/{name}'))
    typestore.register(add)
    return RosbagsTypes(typestore)


@functools.cache
def rclpy_types() -> RclpyTypes:
    """The rclpy backend (imports message modules lazily)."""
    return RclpyTypes()
