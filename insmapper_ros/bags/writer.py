"""Writing rosbag2 (MCAP) bags that record each topic's offered QoS.

Bags are rosbag2 directories (``metadata.yaml`` + ``<name>.mcap``) written with ``rosbags``'
rosbag2 ``Writer`` (version 9) over a chunked, checksummed MCAP storage
(:mod:`insmapper_ros.bags.mcap_storage`), with messages from the shared Jazzy typestore
(``msg_conversions.types.rosbags_types()``). Every topic records the QoS profile its publisher
offers, so a player replays ``/tf_static`` reliable + transient local (:data:`QOS_PROFILES`).

Two ways to fail safely:

- ``atomic=True`` (the default, for tools that produce a finished bag): the bag is written under
  a hidden temporary name next to ``path`` and renamed into place by :meth:`BagWriter.close`; an
  existing bag at ``path`` is replaced only then, and an exception inside the ``with`` block
  discards the partial bag, so nothing half-written ever sits under the final name. Chunks
  end only when they fill (no wall-clock flush), so the same messages give the same bytes
  (``make-sample --check``);
- ``atomic=False`` (the recorder): the bag is written in place and flushed every
  ``flush_period_s``; a killed process leaves a bag ``insmapper bag-recover`` repairs.
"""

from __future__ import annotations

import os
import shutil
import time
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
from rosbags.rosbag2.errors import WriterError

from insmapper_ros.bags.mcap_storage import ChunkedWriter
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
        overwrite: replace an existing directory at ``path`` (atomic: once the new bag is
            complete; in place: at once).
        atomic: write under a temporary name and rename on close (see the module docstring).
        flush_period_s: put the chunk in progress on disk when a write comes this long after
            the last flush (0: only when a chunk fills); None: 1 s in place, 0 when atomic
            (deterministic bytes); :meth:`flush` does it on demand.

    Raises:
        DataError: when ``path`` exists and ``overwrite`` is False, is a file, or its folder
            cannot be created (e.g. a file is in the way).
    """

    def __init__(self, path: str | Path, types: Any | None = None,
                 overwrite: bool = False, atomic: bool = True,
                 flush_period_s: float | None = None) -> None:
        self.path = Path(path)
        self.types = default_types(types)
        self._overwrite = overwrite
        if self.path.exists() and not overwrite:
            raise DataError(f'bag {str(self.path)!r} already exists (pass overwrite)')
        blocker = next((p for p in (self.path, *self.path.parents)
                        if p.exists() and not p.is_dir()), None)
        if blocker is not None:
            raise DataError(f'cannot create bag {str(self.path)!r}: {str(blocker)!r} is a '
                            'file, not a folder')
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise DataError(f'cannot create bag {str(self.path)!r}: {err.strerror} '
                            f'({err.filename})') from err
        if atomic:
            self._write_path = self.path.parent / f'.{self.path.name}.partial-{os.getpid()}'
            shutil.rmtree(self._write_path, ignore_errors=True)
        else:
            if self.path.exists():
                shutil.rmtree(self.path)
            self._write_path = self.path
        self._writer: ChunkedWriter | None = ChunkedWriter(
            self._write_path, file_name=f'{self.path.name}.mcap')
        try:
            self._writer.open()
        except (OSError, WriterError) as err:
            raise DataError(f'cannot create bag {str(self.path)!r}: {err}') from err
        if flush_period_s is None:
            flush_period_s = 0.0 if atomic else 1.0
        self._flush_period_ns = round(flush_period_s * 1e9)
        self._last_flush_ns = time.monotonic_ns()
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
        self._connections[topic] = self._open_writer().add_connection(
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
        self._open_writer().write(self._connection(topic), int(log_time_ns), data)
        self.counts[topic] += 1
        if self._flush_period_ns and (time.monotonic_ns() - self._last_flush_ns
                                      >= self._flush_period_ns):
            self.flush()

    def flush(self) -> None:
        """Put every message written so far on disk as a complete, checksummed chunk."""
        self._open_writer().flush()
        self._last_flush_ns = time.monotonic_ns()

    def _open_writer(self) -> ChunkedWriter:
        if self._writer is None:
            raise DataError(f'bag {str(self.path)!r} is closed')
        return self._writer

    def _connection(self, topic: str) -> Any:
        try:
            return self._connections[topic]
        except KeyError:
            raise DataError(f'topic {topic!r} was not added to bag {str(self.path)!r}') from None

    def close(self) -> None:
        """Finish the bag (MCAP summary and ``metadata.yaml``); an atomic bag moves into place.

        Raises:
            DataError: when an atomic bag's ``path`` appeared meanwhile and ``overwrite`` is
                False (the finished bag is left at its temporary name, which the message gives).
        """
        if self._writer is None:
            return
        self._writer.close()
        self._writer = None
        if self._write_path != self.path:
            self._move_into_place()

    def discard(self) -> None:
        """Abandon an atomic bag (its temporary files are removed); close an in-place one."""
        if self._write_path == self.path:
            self.close()
            return
        if self._writer is not None:
            self._writer.abort()
            self._writer = None
        shutil.rmtree(self._write_path, ignore_errors=True)

    def _move_into_place(self) -> None:
        old = None
        if self.path.exists():
            if not self._overwrite:
                raise DataError(f'bag {str(self.path)!r} appeared while writing; the new bag '
                                f'is at {str(self._write_path)!r}')
            old = self.path.parent / f'.{self.path.name}.old-{os.getpid()}'
            self.path.rename(old)
        self._write_path.rename(self.path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is not None:
            self.discard()
        else:
            self.close()
