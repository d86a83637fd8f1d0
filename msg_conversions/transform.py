"""Transforms: ``geometry_msgs/Transform[Stamped]`` <-> 4x4 ``parent_from_child``.

Also a static transform store that composes chains (what ``tf2_ros`` does for ``/tf_static``).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from insmapper_ros.geometry import invert_transform, quaternion_to_rotation, rotation_to_quaternion
from msg_conversions.errors import ConversionError
from msg_conversions.time import make_header
from msg_conversions.types import MessageTypes

# Largest accepted translation: 10,000 km covers every Earth-bound frame (UTM northings, ECEF);
# beyond it a transform is a fault (issue 14: a 1e300 m /tf_static translation was accepted).
MAX_TRANSLATION_M = 1e7


def transform_to_matrix(msg: Any) -> np.ndarray:
    """``Transform`` or ``TransformStamped`` -> (4, 4) float64 ``parent_from_child``.

    The quaternion is normalised.

    Raises:
        ConversionError: for a zero or non-finite quaternion, or a non-finite translation or
            one longer than :data:`MAX_TRANSLATION_M`.
    """
    transform = msg.transform if hasattr(msg, 'transform') else msg
    t, q = transform.translation, transform.rotation
    translation = np.array([t.x, t.y, t.z], dtype=np.float64)
    quat = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
    name = _describe(msg)
    if not np.all(np.isfinite(translation)):
        raise ConversionError(f'transform {name}: non-finite translation {translation.tolist()}')
    if np.abs(translation).max() > MAX_TRANSLATION_M:
        raise ConversionError(f'transform {name}: translation {translation.tolist()} m is over '
                              f'{MAX_TRANSLATION_M:g} m')
    try:
        rotation = quaternion_to_rotation(quat)
    except ValueError as err:
        raise ConversionError(f'transform {name}: {err}') from err
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def _describe(msg: Any) -> str:
    if hasattr(msg, 'child_frame_id'):
        return f'{msg.header.frame_id!r} -> {msg.child_frame_id!r}'
    return '(unstamped)'


def matrix_to_transform_stamped(parent_from_child: np.ndarray, parent: str, child: str,
                                stamp_ns: int, types: MessageTypes) -> Any:
    """(4, 4) ``parent_from_child`` -> ``TransformStamped`` (header.frame_id = parent)."""
    m = np.asarray(parent_from_child, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ConversionError(f'transform {parent!r} -> {child!r} is not a finite 4x4: {m}')
    w, x, y, z = rotation_to_quaternion(m[:3, :3])
    translation = types.make('geometry_msgs/msg/Vector3', x=float(m[0, 3]), y=float(m[1, 3]),
                             z=float(m[2, 3]))
    rotation = types.make('geometry_msgs/msg/Quaternion', x=float(x), y=float(y), z=float(z),
                          w=float(w))
    transform = types.make('geometry_msgs/msg/Transform', translation=translation,
                           rotation=rotation)
    return types.make('geometry_msgs/msg/TransformStamped',
                      header=make_header(types, stamp_ns, parent), child_frame_id=child,
                      transform=transform)


def transforms_to_tf_message(transforms: list[Any], types: MessageTypes) -> Any:
    """A list of ``TransformStamped`` -> ``tf2_msgs/msg/TFMessage``."""
    return types.make('tf2_msgs/msg/TFMessage', transforms=list(transforms))


class StaticTransformStore:
    """Static transforms by (parent, child) edge; looks up composed chains in either direction.

    A frame has at most one parent (TF's tree rule); re-adding an edge replaces it.
    """

    def __init__(self) -> None:
        self._parent_from_child: dict[tuple[str, str], np.ndarray] = {}

    @property
    def frames(self) -> set[str]:
        """Every frame named by a stored edge."""
        return {f for edge in self._parent_from_child for f in edge}

    def add(self, parent: str, child: str, parent_from_child: np.ndarray) -> None:
        """Store one edge; refuses bad names, non-finite matrices, translations over the bound.

        Raises:
            ConversionError: for an empty name or a self loop, a matrix that is not a finite
                4x4, or a translation longer than :data:`MAX_TRANSLATION_M`.
        """
        if not parent or not child or parent == child:
            raise ConversionError(f'invalid transform edge {parent!r} -> {child!r}')
        m = np.asarray(parent_from_child, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ConversionError(f'transform {parent!r} -> {child!r} is not a finite 4x4')
        if np.abs(m[:3, 3]).max() > MAX_TRANSLATION_M:
            raise ConversionError(f'transform {parent!r} -> {child!r}: translation '
                                  f'{m[:3, 3].tolist()} m is over {MAX_TRANSLATION_M:g} m')
        for edge in [e for e in self._parent_from_child if e[1] == child]:
            del self._parent_from_child[edge]
        self._parent_from_child[(parent, child)] = m.copy()

    def add_tf_message(self, msg: Any) -> int:
        """Store every transform of a ``tf2_msgs/TFMessage``; returns how many were added."""
        for stamped in msg.transforms:
            self.add(stamped.header.frame_id, stamped.child_frame_id,
                     transform_to_matrix(stamped))
        return len(msg.transforms)

    def lookup(self, target: str, source: str) -> np.ndarray:
        """(4, 4) ``target_from_source``, composing edges along the path between the frames.

        Raises:
            ConversionError: when no chain connects the frames; lists the known frames.
        """
        if target == source:
            return np.eye(4)
        # Breadth-first search over edges walked in both directions; each step carries
        # target_from_<frame>.
        neighbours: dict[str, list[tuple[str, np.ndarray]]] = {}
        for (parent, child), m in self._parent_from_child.items():
            neighbours.setdefault(parent, []).append((child, m))
            neighbours.setdefault(child, []).append((parent, invert_transform(m)))
        best: dict[str, np.ndarray] = {target: np.eye(4)}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            for other, frame_from_other in neighbours.get(frame, []):
                if other not in best:
                    best[other] = best[frame] @ frame_from_other
                    if other == source:
                        return best[other]
                    queue.append(other)
        raise ConversionError(f'no transform chain {target!r} <- {source!r}; '
                              f'known frames: {sorted(self.frames)}')
