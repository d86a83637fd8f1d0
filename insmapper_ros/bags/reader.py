"""Reading rosbag2 bags: topics with QoS, raw and deserialised messages in log-time order.

The low layer of :mod:`insmapper_ros.bags` (which re-exports the public names): one
``rosbags`` :class:`Reader` per call, messages deserialised with the shared Jazzy typestore
(``msg_conversions.types.rosbags_types()``). A missing or malformed bag raises
:class:`DataError` naming the path.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError, WriterError

from insmapper_ros.errors import DataError


def default_types(types: Any | None = None) -> Any:
    """``types`` itself, or the shared rosbags types (Jazzy + ``insmapper_msgs``) when None."""
    if types is not None:
        return types
    from msg_conversions.types import rosbags_types

    return rosbags_types()


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: type, message count and offered QoS profiles."""

    msgtype: str
    count: int
    qos: tuple[Qos, ...]


@dataclass(frozen=True)
class BagMessage:
    """One deserialised message; ``log_time_ns`` is the bag's log time."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any


def open_reader(bag: str | Path) -> Reader:
    """An open rosbags reader of ``bag``; close it when done."""
    path = Path(bag)
    if not path.exists():
        raise DataError(f'bag {str(path)!r} does not exist')
    if path.is_dir() and not (path / 'metadata.yaml').exists() and any(path.glob('*.mcap')):
        raise DataError(f'bag {str(path)!r} has no metadata.yaml (its writer did not finish); '
                        f'repair it with: insmapper bag-recover {path}')
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, WriterError, OSError, KeyError, ValueError) as err:
        hint = (f' (if its writer was killed or it was cut short: insmapper bag-recover {path})'
                if any(path.glob('*.mcap')) else '')
        raise DataError(f'bag {str(path)!r} is not a readable rosbag2 bag: '
                        f'{str(err).rstrip(".")}{hint}') from err
    return reader


def bag_topics(bag: str | Path) -> dict[str, TopicInfo]:
    """Topics of a bag with their type, count and offered QoS."""
    reader = open_reader(bag)
    try:
        return {c.topic: TopicInfo(c.msgtype, c.msgcount,
                                   tuple(c.ext.offered_qos_profiles)) for c in reader.connections}
    finally:
        reader.close()


def raw_messages(reader: Reader, bag: str | Path,
                 topics: Iterable[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log_time_ns, CDR bytes) of an open reader; ``bag`` names errors."""
    wanted = None if topics is None else set(topics)
    conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
    if not conns:
        return  # rosbags reads every connection when given none
    try:
        for conn, log_time, raw in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, int(log_time), bytes(raw)
    except ReaderError as err:
        raise DataError(f'bag {str(bag)!r} is malformed: {str(err).rstrip(".")} (insmapper '
                        f'bag-recover {bag} keeps the intact chunks)') from err


def decoded_messages(reader: Reader, bag: str | Path, topics: Iterable[str] | None,
                     typestore: Any) -> Iterator[BagMessage]:
    """Deserialised messages of an open reader; ``bag`` names errors."""
    for topic, msgtype, log_time, raw in raw_messages(reader, bag, topics):
        try:
            msg = typestore.deserialize_cdr(raw, msgtype)
        except Exception as err:  # rosbags raises assorted errors for truncated CDR
            raise DataError(f'bag {str(bag)!r}: {topic} message at {log_time} does not '
                            f'deserialise as {msgtype}: {err!r}') from err
        yield BagMessage(topic, msgtype, log_time, msg)


def iter_serialized(bag: str | Path,
                    topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log_time_ns, raw CDR bytes) in log-time order, optionally filtered."""
    reader = open_reader(bag)
    try:
        yield from raw_messages(reader, bag, topics)
    finally:
        reader.close()


def iter_messages(bag: str | Path, topics: Iterable[str] | None = None,
                  types: Any | None = None) -> Iterator[BagMessage]:
    """Deserialised messages in log-time order, optionally only ``topics``.

    Raises:
        DataError: when a message does not deserialise as its connection's type.
    """
    reader = open_reader(bag)
    try:
        yield from decoded_messages(reader, bag, topics, default_types(types).typestore)
    finally:
        reader.close()
