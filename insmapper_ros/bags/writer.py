"""Writing rosbag2 (MCAP) bags that record each topic's offered QoS.

Bags are rosbag2 directories (``metadata.yaml`` + ``<name>.mcap``) written with ``rosbags``
(``Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)``) and messages from the shared
Jazzy typestore (``msg_conversions.types.rosbags_types()``). Every topic records the QoS profile
its publisher offers, so a player replays ``/tf_static`` reliable + transient local
(:data:`QOS_PROFILES`).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer

from insmapper_ros.bags.reader import default_types
from insmapper_ros.errors import ConfigError, DataError

__all__ = ['QOS_PROFILES', 'BagWriter']

_DEFAULT_TIME = QosTime(sec=0, nsec=0)  # 0 = "unspecified": the rmw default (infinite)


def _qos(depth: int, reliability: QosReliability, durability: QosDurability) -> Qos:
    return Qos(history=QosHistory.KEEP_LAST, depth=depth, reliability=reliability,
               durability=durability, deadline=_DEFAULT_TIME, lifespan=_DEFAULT_TIME,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=_DEFAULT_TIME,
               avoid_ros_namespace_conventions=False)


# The offered QoS profiles a topic can be recorded with (REP-2003 sensor data, rclpy defaults,
# and the latched /tf_static profile of tf2_ros' StaticTransformBroadcaster).
QOS_PROFILES: dict[str, Qos] = {
    'sensor': _qos(5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE),
    'reliable': _qos(10, QosReliability.RELIABLE, QosDurability.VOLATILE),
    'latched': _qos(1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL),
}


class BagWriter:
    """Writes one rosbag2 MCAP bag; use as a context manager or call :meth:`close`.

    Args:
        path: bag directory to create.
        types: a ``msg_conversions`` rosbags types object (default: the shared Jazzy store
            with ``insmapper_msgs``).
        overwrite: remove an existing directory at ``path`` first.

    Raises:
        DataError: when ``path`` exists and ``overwrite`` is False.
    """

    def __init__(self, path: str | Path, types: Any | None = None,
                 overwrite: bool = False) -> None:
        self.path = Path(path)
        self.types = default_types(types)
        if self.path.exists():
            if not overwrite:
                raise DataError(f'bag {str(self.path)!r} already exists (pass overwrite)')
            shutil.rmtree(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, qos: str = 'reliable') -> None:
        """Declare a topic with its message type and offered QoS profile name.

        ``qos`` is a key of :data:`QOS_PROFILES`: ``sensor``, ``reliable`` or ``latched``.

        Raises:
            ConfigError: for an unknown QoS name.
            DataError: when the topic was already added.
        """
        if qos not in QOS_PROFILES:
            raise ConfigError(f'unknown QoS profile {qos!r}; known: {sorted(QOS_PROFILES)}')
        if topic in self._connections:
            raise DataError(f'topic {topic!r} added twice to bag {str(self.path)!r}')
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self.types.typestore,
            offered_qos_profiles=[QOS_PROFILES[qos]])
        self.counts[topic] = 0

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialise ``msg`` (a typestore instance of the topic's type) and write it."""
        conn = self._connection(topic)
        self.write_serialized(topic, log_time_ns,
                              self.types.typestore.serialize_cdr(msg, conn.msgtype))

    def write_serialized(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Write already serialised CDR bytes at bag log time ``log_time_ns``."""
        self._writer.write(self._connection(topic), int(log_time_ns), data)
        self.counts[topic] += 1

    def _connection(self, topic: str) -> Any:
        try:
            return self._connections[topic]
        except KeyError:
            raise DataError(f'topic {topic!r} was not added to bag {str(self.path)!r}') from None

    def close(self) -> None:
        """Finish the bag (writes the MCAP summary and ``metadata.yaml``)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
