"""Crash-tolerant MCAP storage for rosbags' rosbag2 ``Writer``: chunks on disk as they fill.

rosbags' own MCAP storage writes chunk CRCs as 0 and keeps small bags in memory until
``close()``, so ``kill -9`` of a recorder left a 0-byte file. This storage plugs into the same
``Writer`` (which keeps writing ``metadata.yaml`` and the rosbag2 metadata record) but writes
through ``mcap``'s chunked :class:`mcap.writer.Writer`, like rosbag2's own MCAP storage:

- the header is on disk at open; a chunk (with its uncompressed-data CRC) goes to the file when
  it reaches ``chunk_size`` bytes or when :meth:`ChunkedMcapStorage.flush` is called (the
  :class:`~insmapper_ros.bags.writer.BagWriter` does so every ``flush_period_s``), so a crash
  loses only the unflushed tail; ``insmapper bag-recover`` rebuilds the summary and
  ``metadata.yaml`` (:mod:`insmapper_ros.bags.recover`);
- chunks are uncompressed, as rosbags wrote them; the data section and summary carry CRCs too.

The file format is unchanged: profile ``ros2``, schemas ``ros2msg`` / ``ros2idl``, each channel's
``offered_qos_profiles`` metadata, so rosbags, ``mcap`` and rosbag2 read the bags.
"""

from __future__ import annotations

from importlib.metadata import version as package_version
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import StoragePlugin, Writer

DEFAULT_CHUNK_SIZE = 1 << 20


class ChunkedMcapStorage:
    """rosbags ``StorageWriter`` writing ``path / file_name`` through ``mcap``'s Writer.

    Args:
        path: bag directory (exists).
        file_name: MCAP file name inside it (rosbags' convention: ``<dir name>.mcap``).
        chunk_size: uncompressed bytes after which a chunk is written out.
    """

    def __init__(self, path: Path, file_name: str | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE) -> None:
        self.path = path / (file_name or f'{path.name}.mcap')
        self._file = self.path.open('xb')
        self._mcap = McapFileWriter(self._file, chunk_size=chunk_size,
                                    compression=CompressionType.NONE, enable_crcs=True,
                                    enable_data_crcs=True)
        self._mcap.start(profile='ros2',
                         library=f'insmapper_ros (mcap {package_version("mcap")})')
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self._channels: dict[int, int] = {}  # rosbags connection id -> mcap channel id

    def add_msgtype(self, connection: Any) -> None:
        """Register the connection's message type as an MCAP schema."""
        encoding = ('ros2idl' if connection.msgdef.format == MessageDefinitionFormat.IDL
                    else 'ros2msg')
        self._schemas[connection.msgtype] = self._mcap.register_schema(
            connection.msgtype, encoding, connection.msgdef.data.encode())

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        """Register a channel with its serialised offered QoS profiles."""
        self._channels[connection.id] = self._mcap.register_channel(
            connection.topic, connection.ext.serialization_format,
            self._schemas[connection.msgtype], {'offered_qos_profiles': offered_qos_profiles})

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        """Add one message (log time = publish time = ``timestamp``)."""
        self._mcap.add_message(self._channels[connection.id], log_time=timestamp,
                               data=bytes(data), publish_time=timestamp)

    def flush(self) -> None:
        """Write the chunk in progress and flush the file (no fsync: survives a killed process)."""
        self._mcap.flush()

    def close(self, version: int, metadata: str) -> None:
        """Write the rosbag2 metadata record, the summary and the footer; close the file."""
        del version  # rosbags passes the bag version; the YAML in the record names it too
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': metadata})
        self._mcap.finish()
        self._file.close()

    def abort(self) -> None:
        """Close without a summary (what a crash leaves; ``bag-recover`` repairs it)."""
        self._file.close()


class ChunkedWriter(Writer):
    """rosbags' rosbag2 ``Writer`` (version 9, MCAP) over :class:`ChunkedMcapStorage`.

    Args:
        path: bag directory to create.
        file_name: MCAP file name (default ``<dir name>.mcap``).
        chunk_size: see :class:`ChunkedMcapStorage`.
    """

    def __init__(self, path: Path, file_name: str | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE) -> None:
        super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._file_name = file_name
        self._chunk_size = chunk_size

    def open(self) -> None:
        """Create the directory and the MCAP file (header written at once)."""
        self.path.mkdir(mode=0o755, parents=True)
        self.storage = ChunkedMcapStorage(self.path, self._file_name, self._chunk_size)

    def flush(self) -> None:
        """Put everything written so far on disk as a complete chunk."""
        if isinstance(self.storage, ChunkedMcapStorage):
            self.storage.flush()
