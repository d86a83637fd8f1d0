"""Repair a bag whose writer died (``insmapper bag-recover DIR``), like ``mcap recover``.

A killed recorder leaves ``<dir>/<name>.mcap`` with a header and the chunks flushed so far, but
no summary, no footer and no ``metadata.yaml``; :func:`~insmapper_ros.bags.reader.open_reader`
refuses such a bag and names this command (recovery is explicit, never a side effect of
reading). Recovery reads the file sequentially, keeps every message of every complete chunk
whose CRC matches (the chunk cut off by the crash is dropped; one that fails its checksum is
dropped and counted), rewrites the messages as a finished bag under a temporary name and swaps
it in with a new ``metadata.yaml``; the damaged file is kept as ``<name>.mcap.damaged``. A
complete bag is left untouched.

Schemas and channels are written only in the first chunk that follows their registration
(``mcap``'s chunked writer) and repeated in the summary: a crashed bag whose chunk holding them
fails its CRC loses those channels' messages (counted as ``orphaned``); a finished one does not.
"""

from __future__ import annotations

import argparse
import shutil
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import MCAP0_MAGIC
from rosbags.rosbag2.metadata import parse_qos

from insmapper_ros.bags.mcap_storage import ChunkedWriter
from insmapper_ros.bags.reader import default_types
from insmapper_ros.errors import DataError


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` kept and dropped.

    Attributes:
        messages: messages written to the repaired bag.
        per_topic: messages per topic.
        bad_chunks: chunks dropped for a CRC mismatch.
        truncated: True when the file ended inside a record (the crash's cut).
        orphaned: messages dropped because their channel's record was lost with a bad chunk.
        damaged_file: where the original file was kept; None when the bag was complete and
            left untouched.
    """

    messages: int
    per_topic: dict[str, int]
    bad_chunks: int
    truncated: bool
    orphaned: int
    damaged_file: Path | None


def _damaged_mcap(bag: Path) -> Path:
    files = sorted(p for p in bag.glob('*.mcap'))
    if not bag.is_dir() or len(files) != 1:
        raise DataError(f'{str(bag)!r}: expected a bag directory with one .mcap file, '
                        f'found {[p.name for p in files]}')
    return files[0]


def _records(path: Path) -> tuple[list[object], int, bool]:
    """Schemas, channels and messages in file order; dropped chunks; whether it was cut off.

    Schemas and channels are taken wherever they appear, the summary's repeated copies
    included, so a finished bag whose first chunk (which carries the only in-data copies) fails
    its CRC still has its connections.

    Raises:
        DataError: when the file does not start with the MCAP magic.
    """
    records: list[object] = []
    bad_chunks = 0
    last_chunk_failed = False
    with path.open('rb') as stream:
        if stream.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise DataError(f'{str(path)!r} is not an MCAP file (no MCAP magic at its start)')
        reader = StreamReader(stream, skip_magic=True, emit_chunks=True,
                              record_size_limit=1 << 32)
        try:
            for record in reader.records:
                last_chunk_failed = False
                if isinstance(record, Chunk):
                    try:
                        records.extend(breakup_chunk(record, validate_crc=True))
                    except (McapError, ValueError, struct.error):
                        # CRCValidationError is a ValueError; garbage inside a chunk fails to
                        # parse with McapError or struct.error.
                        bad_chunks += 1
                        last_chunk_failed = True
                elif isinstance(record, Schema | Channel | Message):
                    records.append(record)
        except (McapError, ValueError, struct.error):
            # The file ends inside a record: the crash's cut. A chunk that failed just before
            # the end is that cut (its data came up short), not a checksum failure.
            return records, bad_chunks - last_chunk_failed, True
    return records, bad_chunks, False


def _connection(writer: ChunkedWriter, typestore: object, src: Path, channel: Channel,
                schemas: dict[int, Schema]) -> object:
    """The repaired bag's connection for ``channel``, with its QoS and message definition."""
    schema = schemas.get(channel.schema_id)
    if schema is None:
        raise DataError(f'{str(src)!r}: the schema of {channel.topic} is lost')
    try:
        rihs01 = typestore.hash_rihs01(schema.name)
    except KeyError as err:
        raise DataError(f'{str(src)!r}: message type {schema.name!r} of {channel.topic} is '
                        'not known') from err
    qos = parse_qos(channel.metadata.get('offered_qos_profiles', '') or [])
    return writer.add_connection(channel.topic, schema.name, msgdef=schema.data.decode(),
                                 rihs01=rihs01, serialization_format=channel.message_encoding,
                                 offered_qos_profiles=qos)


def recover_bag(bag: str | Path) -> RecoveryReport:
    """Rebuild ``bag``'s MCAP summary and ``metadata.yaml`` from what reached the disk.

    A bag that is complete (a footer, every chunk's CRC right, ``metadata.yaml`` present) is
    left untouched; its report has ``damaged_file`` None.

    Args:
        bag: bag directory holding exactly one ``.mcap`` file.

    Returns:
        What was kept and dropped.

    Raises:
        DataError: for a directory without exactly one ``.mcap``, a file without an MCAP
            header, a message type the shared typestore does not know, or an earlier
            recovery's ``.damaged`` file still in the way.
    """
    bag = Path(bag)
    src = _damaged_mcap(bag)
    records, bad_chunks, truncated = _records(src)
    channels = {r.id: r for r in records if isinstance(r, Channel)}
    if not truncated and not bad_chunks and (bag / 'metadata.yaml').is_file():
        counts = {channels[cid].topic: 0 for cid in sorted(channels)}
        for record in records:
            if isinstance(record, Message) and record.channel_id in channels:
                counts[channels[record.channel_id].topic] += 1
        return RecoveryReport(sum(counts.values()), counts, 0, False, 0, None)
    damaged = src.with_name(src.name + '.damaged')
    if damaged.exists():
        raise DataError(f'{str(damaged)!r} exists (an earlier recovery kept it); move it away '
                        'first')
    tmp = bag / '.recovering'
    shutil.rmtree(tmp, ignore_errors=True)
    per_topic = _rewrite(records, channels, src, tmp)
    orphaned = sum(isinstance(r, Message) and r.channel_id not in channels for r in records)
    src.rename(damaged)
    (tmp / src.name).rename(src)
    (tmp / 'metadata.yaml').replace(bag / 'metadata.yaml')
    shutil.rmtree(tmp, ignore_errors=True)
    return RecoveryReport(sum(per_topic.values()), per_topic, bad_chunks, truncated, orphaned,
                          damaged)


def _rewrite(records: list[object], channels: dict[int, Channel], src: Path,
             tmp: Path) -> dict[str, int]:
    """Write ``records``' messages as a finished bag at ``tmp``; messages per topic."""
    typestore = default_types().typestore
    schemas = {r.id: r for r in records if isinstance(r, Schema)}
    writer = ChunkedWriter(tmp, file_name=src.name)
    writer.open()
    per_topic = {channels[cid].topic: 0 for cid in sorted(channels)}
    try:
        # Connections first: a channel's record may sit in the summary, after its messages.
        connections = {cid: _connection(writer, typestore, src, channels[cid], schemas)
                       for cid in sorted(channels)}
        for record in records:
            if not isinstance(record, Message) or record.channel_id not in connections:
                continue
            conn = connections[record.channel_id]
            writer.write(conn, record.log_time, record.data)
            per_topic[conn.topic] += 1
        writer.close()
    except BaseException:
        writer.abort()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return per_topic


def main(argv: list[str] | None = None) -> int:
    """``insmapper bag-recover DIR``: repair a bag left by a killed writer; the exit status."""
    parser = argparse.ArgumentParser(prog='insmapper bag-recover',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path, help='bag directory (with one .mcap)')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        report = recover_bag(args.bag)
    except (DataError, OSError) as err:
        print(f'insmapper bag-recover: {err}', file=sys.stderr)
        return 1
    if report.damaged_file is None:
        print(f'{args.bag} is complete ({report.messages} messages, every chunk CRC right): '
              'nothing to repair')
        return 0
    cut = 'cut off mid-record' if report.truncated else 'not cut off'
    print(f'recovered {report.messages} messages {report.per_topic} from {args.bag} (file '
          f'{cut}, {report.bad_chunks} chunks failed their CRC, {report.orphaned} messages '
          f'lost with their channel); original kept as {report.damaged_file}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
