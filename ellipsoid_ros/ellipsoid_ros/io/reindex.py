"""Rebuild ``metadata.yaml`` of a recording from its ``.mcap`` file, as ``ros2 bag reindex`` does.

A recording whose writer was killed has no MCAP summary or footer, which rosbag2,
rosbags and Foxglove need. Such a file is first recovered: its records are read in
order up to the last whole chunk (what the recorder had handed to the OS), and
written again, with the same schemas, channels, QoS metadata and times, into a
complete, indexed file that replaces it. ``ros2 bag reindex`` itself does not
rebuild MCAP indexes (rosbag2#2003), so this goes one step further.
"""

from __future__ import annotations

import itertools
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ..core.errors import RecordingError
from .bag import (
    BagReader,
    BagWriter,
    TopicInfo,
    custom_data_from_metadata,
    metadata_yaml_text,
    parse_qos_profiles,
    resolve_mcap,
)
from .bag import write_metadata_yaml as _write_metadata_yaml

__all__ = ["ReindexResult", "ScanResult", "reindex", "scan_records"]


@dataclass
class ScanResult:
    """What a sequential read of an MCAP file found (filled while :meth:`messages` runs)."""

    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    complete: bool = False
    error: str = ""


@dataclass(frozen=True)
class ReindexResult:
    """What :func:`reindex` did: whether the file was recovered, how many messages it holds."""

    folder: Path
    mcap_path: Path
    recovered: bool
    message_count: int
    topics: dict[str, TopicInfo]


def scan_records(stream: Any, result: ScanResult) -> Iterator[Message]:
    """Yield the messages of an MCAP stream in file order, stopping quietly where the file is cut.

    Schemas, channels, metadata records and whether the footer was reached go into
    ``result``; a chunk is yielded only when it was read whole (and its CRC matched).
    """
    reader = StreamReader(stream, skip_magic=False, emit_chunks=False, validate_crcs=True)
    try:
        for record in reader.records:
            if isinstance(record, Message):
                yield record
            elif isinstance(record, Header):
                result.header = record
            elif isinstance(record, Schema):
                result.schemas[record.id] = record
            elif isinstance(record, Channel):
                result.channels[record.id] = record
            elif isinstance(record, Metadata):
                result.metadata.append(record)
            elif isinstance(record, Footer):
                result.complete = True
    except (McapError, EOFError, struct.error, ValueError, OSError, MemoryError) as exc:
        result.error = f"{type(exc).__name__}: {exc}"


def _recover(mcap_path: Path, folder: Path) -> None:
    tmp = folder / f".{mcap_path.name}.recovering"
    scan = ScanResult()
    with open(mcap_path, "rb") as stream:
        head = stream.read(8)
        if head != b"\x89MCAP0\r\n":
            raise RecordingError(f"{mcap_path}: not an MCAP file")
        stream.seek(0)
        messages = scan_records(stream, scan)
        first = next(messages, None)
        if scan.header is None:
            raise RecordingError(f"{mcap_path}: unreadable MCAP header ({scan.error or 'empty'})")
        if scan.header.profile != "ros2":
            raise RecordingError(f"{mcap_path}: MCAP profile is {scan.header.profile!r}, not 'ros2'")
        writer = BagWriter(
            folder,
            mcap_path=tmp,
            write_metadata_yaml=False,
            custom_data=custom_data_from_metadata(scan.metadata),
            library=scan.header.library,
        )
        try:
            names: dict[int, str] = {}

            def topic_of(channel_id: int) -> str:
                name = names.get(channel_id)
                if name is None:
                    channel = scan.channels[channel_id]
                    schema = scan.schemas.get(channel.schema_id)
                    type_name = schema.name if schema else ""
                    writer.add_topic(
                        TopicInfo(
                            channel.topic,
                            type_name,
                            parse_qos_profiles(channel.metadata.get("offered_qos_profiles", "")),
                            channel.metadata.get("topic_type_hash", ""),
                            channel.message_encoding,
                        ),
                        definition=(schema.encoding, schema.data.decode("utf-8")) if schema else ("", ""),
                    )
                    names[channel_id] = name = channel.topic
                return name

            leading = [first] if first is not None else []
            for message in itertools.chain(leading, messages):
                topic = topic_of(message.channel_id)
                writer.write(topic, message.data, message.log_time, message.publish_time)
            for channel_id in sorted(scan.channels):  # topics that got no message before the cut
                topic_of(channel_id)
            for record in scan.metadata:
                if record.name != "rosbag2":
                    writer.add_metadata(record.name, record.metadata)
        except BaseException:
            writer.close()
            tmp.unlink(missing_ok=True)
            raise
        writer.close()
    os.replace(tmp, mcap_path)


def _has_footer(mcap_path: Path) -> bool:
    size = mcap_path.stat().st_size
    if size < 8 + 37:
        return False
    with open(mcap_path, "rb") as stream:
        stream.seek(-37, os.SEEK_END)
        tail = stream.read()
    return tail[-8:] == b"\x89MCAP0\r\n" and tail[0] == 0x02


def reindex(path: str | os.PathLike[str]) -> ReindexResult:
    """Rebuild ``<folder>/metadata.yaml`` from ``<folder>/<name>_0.mcap``; recover a cut file first.

    Raises
    ------
    RecordingError
        If ``path`` is not a recording folder or its file is not a ros2 MCAP file.
    """
    folder = Path(path)
    if folder.is_file():
        raise RecordingError(f"{folder}: reindex takes the recording folder, not a file")
    mcap_path, _ = resolve_mcap(folder)
    recovered = False
    if not _has_footer(mcap_path):
        _recover(mcap_path, folder)
        recovered = True
    with BagReader(folder) as reader:
        topics = reader.topics
        files = [(mcap_path.name, reader.start_ns, reader.duration_ns, reader.message_count)]
        text = metadata_yaml_text(list(topics.values()), files=files, custom_data=reader.custom_data())
        _write_metadata_yaml(folder, text)
        return ReindexResult(folder, mcap_path, recovered, reader.message_count, topics)
