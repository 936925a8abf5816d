"""rosbag2-compatible recordings: a folder with ``metadata.yaml`` and ``<name>_0.mcap``.

The layout and every field follow what rosbag2 (Jazzy) writes with its MCAP
storage plugin (``design/ROSBAG2_MCAP.md``): MCAP profile ``ros2``, one schema per
type (encoding ``ros2msg``, the full definition text), channels in ``cdr`` with the
``offered_qos_profiles`` and ``topic_type_hash`` metadata, a ``rosbag2`` metadata
record, chunked and indexed with statistics; ``metadata.yaml`` at version 9.

Chunks are kept small and are closed on a timer too, and each closed chunk is handed
to the operating system at once, so a writer killed without warning leaves a file
that is readable up to its last whole chunk (:mod:`.reindex` recovers it).

No rclpy here: the recorder converts its QoS profiles to :class:`QosProfile`.
"""

from __future__ import annotations

import os
import re
import struct
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml
from mcap import __version__ as mcap_version
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from ..core.errors import RecordingError
from .msgdefs import definition_text

__all__ = [
    "INFINITE_DURATION_NS",
    "METADATA_VERSION",
    "BagReader",
    "BagWriter",
    "QosProfile",
    "RecordedMessage",
    "TopicInfo",
    "bag_file_name",
    "custom_data_from_metadata",
    "metadata_yaml_text",
    "parse_qos_profiles",
    "qos_profiles_yaml",
    "resolve_mcap",
]

METADATA_VERSION = 9
#: rmw's infinite duration, ``{sec: 9223372036, nsec: 854775807}``.
INFINITE_DURATION_NS = 9223372036854775807
_MCAP_FILE = re.compile(r".+_(\d+)\.mcap$")
_NS = 1_000_000_000


@dataclass(frozen=True)
class QosProfile:
    """One publisher's offered QoS, in rosbag2's serialized vocabulary (version 9: string enums).

    Durations are integer nanoseconds; :data:`INFINITE_DURATION_NS` is rmw's infinite.
    """

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = INFINITE_DURATION_NS
    lifespan_ns: int = INFINITE_DURATION_NS
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = INFINITE_DURATION_NS
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The map rosbag2 writes, keys in its order."""

        def duration(ns: int) -> dict[str, int]:
            return {"sec": ns // _NS, "nsec": ns % _NS}

        return {
            "history": self.history,
            "depth": int(self.depth),
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": duration(self.deadline_ns),
            "lifespan": duration(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": duration(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": bool(self.avoid_ros_namespace_conventions),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QosProfile:
        """Read a serialized profile (version 9 strings, or the integers of version 8)."""
        history_names = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
        reliability_names = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown"}
        durability_names = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown"}
        liveliness_names = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown"}

        def enum(value: Any, names: Mapping[int, str]) -> str:
            if isinstance(value, bool):
                return "unknown"
            if isinstance(value, int):
                return names.get(value, "unknown")
            return str(value).lower()

        def duration(value: Any) -> int:
            if not isinstance(value, Mapping):
                return INFINITE_DURATION_NS
            return int(value.get("sec", 0)) * _NS + int(value.get("nsec", 0))

        return cls(
            history=enum(data.get("history"), history_names),
            depth=int(data.get("depth", 0)),
            reliability=enum(data.get("reliability"), reliability_names),
            durability=enum(data.get("durability"), durability_names),
            deadline_ns=duration(data.get("deadline")),
            lifespan_ns=duration(data.get("lifespan")),
            liveliness=enum(data.get("liveliness"), liveliness_names),
            liveliness_lease_duration_ns=duration(data.get("liveliness_lease_duration")),
            avoid_ros_namespace_conventions=bool(data.get("avoid_ros_namespace_conventions", False)),
        )


class _Dumper(yaml.SafeDumper):  # type: ignore[misc]
    """Block-style YAML as yaml-cpp emits it: ``~`` for null, sequences indented under their key."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


_Dumper.add_representer(type(None), lambda dumper, _: dumper.represent_scalar("tag:yaml.org,2002:null", "~"))


def _dump(data: Any) -> str:
    text: str = yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False, allow_unicode=True)
    return text


def qos_profiles_yaml(profiles: Sequence[QosProfile]) -> str:
    """The ``offered_qos_profiles`` channel metadata: a YAML sequence, no trailing newline; ``""`` if none."""
    if not profiles:
        return ""
    return _dump([p.to_dict() for p in profiles]).rstrip("\n")


def parse_qos_profiles(value: Any) -> tuple[QosProfile, ...]:
    """Profiles from channel metadata (YAML text) or metadata.yaml (a sequence, or text before v9)."""
    if isinstance(value, str):
        if not value.strip():
            return ()
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise RecordingError(f"offered_qos_profiles is not valid YAML: {exc}") from None
    if not value:
        return ()
    if not isinstance(value, list) or not all(isinstance(item, Mapping) for item in value):
        raise RecordingError("offered_qos_profiles is not a sequence of maps")
    return tuple(QosProfile.from_dict(item) for item in value)


@dataclass(frozen=True)
class TopicInfo:
    """A recorded topic: full name, ``pkg/msg/Type``, offered QoS and type hash, message count."""

    name: str
    type: str
    offered_qos_profiles: tuple[QosProfile, ...] = ()
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0

    @property
    def transient_local(self) -> bool:
        """Whether every recorded publisher offered transient local durability."""
        profiles = self.offered_qos_profiles
        return bool(profiles) and all(p.durability == "transient_local" for p in profiles)

    @property
    def best_effort(self) -> bool:
        """Whether any recorded publisher offered only best effort."""
        return any(p.reliability == "best_effort" for p in self.offered_qos_profiles)


@dataclass(frozen=True)
class RecordedMessage:
    """One serialized message: its topic, receive time (MCAP log time), send time and CDR bytes."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes


def bag_file_name(folder: Path) -> str:
    """``<bag>_0.mcap`` for the folder ``<bag>``, as rosbag2 names the first file."""
    return f"{folder.resolve().name}_0.mcap"


def metadata_yaml_text(
    topics: Sequence[TopicInfo],
    *,
    files: Sequence[tuple[str, int, int, int]],
    custom_data: Mapping[str, str] | None = None,
    ros_distro: str | None = None,
    wrapped: bool = True,
) -> str:
    """rosbag2's ``metadata.yaml`` (version 9) for ``topics`` and ``files``.

    Parameters
    ----------
    topics : sequence of TopicInfo
        With their message counts.
    files : sequence of (path, starting_time_ns, duration_ns, message_count)
        The relative file paths of the bag.
    wrapped : bool
        Whether to put it under ``rosbag2_bagfile_information`` (the file) or not
        (the MCAP ``rosbag2`` metadata record).
    """
    message_count = sum(count for *_, count in files)
    starts = [start for _, start, _, count in files if count]
    ends = [start + duration for _, start, duration, count in files if count]
    start_ns = min(starts) if starts else 0
    duration_ns = max(ends) - start_ns if ends else 0
    body: dict[str, Any] = {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration_ns},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": message_count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": [p.to_dict() for p in t.offered_qos_profiles],
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [path for path, *_ in files],
        "files": [
            {
                "path": path,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": count,
            }
            for path, start, duration, count in files
        ],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro if ros_distro is not None else os.environ.get("ROS_DISTRO", "jazzy"),
    }
    return _dump({"rosbag2_bagfile_information": body} if wrapped else body)


class BagWriter:
    """Writes a rosbag2 folder: ``<folder>/<folder>_0.mcap``, then ``metadata.yaml`` on :meth:`close`.

    Parameters
    ----------
    folder : path
        The bag folder; created if missing, refused if it holds a recording already (other
        files, such as logs and figures of the same run, may share it).
    chunk_size : int
        Bytes of messages after which a chunk is closed and flushed to the OS.
    flush_period : float
        Seconds after which a chunk in progress is closed and flushed anyway (bounds
        what a crash loses on slow topics).
    custom_data : mapping, optional
        The ``custom_data`` string map of the metadata.
    mcap_path : path, optional
        Write the MCAP here instead of ``<folder>/<folder>_0.mcap`` (used by recovery).
    write_metadata_yaml : bool
        Whether :meth:`close` writes ``metadata.yaml``.
    """

    def __init__(
        self,
        folder: str | os.PathLike[str],
        *,
        chunk_size: int = 64 * 1024,
        flush_period: float = 1.0,
        custom_data: Mapping[str, str] | None = None,
        mcap_path: str | os.PathLike[str] | None = None,
        write_metadata_yaml: bool = True,
        library: str | None = None,
    ) -> None:
        if chunk_size <= 0:
            raise RecordingError(f"chunk_size: expected a positive number of bytes, got {chunk_size}")
        if flush_period <= 0:
            raise RecordingError(f"flush_period: expected a positive number of seconds, got {flush_period}")
        self.folder = Path(folder)
        if mcap_path is None:
            if self.folder.exists() and not self.folder.is_dir():
                raise RecordingError(f"{self.folder}: exists and is not a folder")
            if self.folder.is_dir() and any(
                c.name == "metadata.yaml" or _MCAP_FILE.match(c.name) for c in self.folder.iterdir()
            ):
                raise RecordingError(f"{self.folder}: holds a recording already (metadata.yaml or *_N.mcap)")
            self.folder.mkdir(parents=True, exist_ok=True)
            self.mcap_path = self.folder / bag_file_name(self.folder)
        else:
            self.mcap_path = Path(mcap_path)
        self.file_name = bag_file_name(self.folder)
        self._chunk_size = chunk_size
        self._flush_period = flush_period
        self._custom_data = dict(custom_data or {})
        self._write_metadata_yaml = write_metadata_yaml
        self._stream: IO[bytes] = open(self.mcap_path, "wb")
        # The writer's own chunk limit is out of reach: this class closes chunks itself so that
        # each one reaches the OS as soon as it is complete.
        self._writer = Writer(
            self._stream,
            chunk_size=1 << 40,
            compression=CompressionType.NONE,
            index_types=IndexType.ALL,
            repeat_channels=True,
            repeat_schemas=True,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
            enable_data_crcs=False,
        )
        self._writer.start(profile="ros2", library=library or f"ellipsoid_ros (python mcap {mcap_version})")
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, TopicInfo] = {}
        self._channels: dict[str, int] = {}
        self._counts: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._pending_bytes = 0
        self._last_flush = time.monotonic()
        self._closed = False
        self._writer.add_metadata("rosbag2", {"serialized_metadata": self._metadata_text(wrapped=False)})
        self._stream.flush()

    @property
    def message_count(self) -> int:
        return sum(self._counts.values())

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """The topics added so far, with their current message counts."""
        return {
            name: TopicInfo(
                info.name,
                info.type,
                info.offered_qos_profiles,
                info.type_description_hash,
                info.serialization_format,
                self._counts[name],
            )
            for name, info in self._topics.items()
        }

    def add_topic(self, topic: TopicInfo, definition: tuple[str, str] | None = None) -> None:
        """Register a topic (a channel, and its type's schema once per type).

        ``definition`` is ``(encoding, text)``; default: the ``ros2msg`` text built from
        the installed ``.msg`` files (:func:`.msgdefs.definition_text`).
        """
        if topic.name in self._channels:
            raise RecordingError(f"topic {topic.name} is recorded already")
        if topic.type not in self._schemas:
            encoding, text = (
                definition if definition is not None else ("ros2msg", definition_text(topic.type))
            )
            self._schemas[topic.type] = self._writer.register_schema(
                name=topic.type, encoding=encoding, data=text.encode("utf-8")
            )
        self._channels[topic.name] = self._writer.register_channel(
            topic=topic.name,
            message_encoding=topic.serialization_format,
            schema_id=self._schemas[topic.type],
            metadata={
                "offered_qos_profiles": qos_profiles_yaml(topic.offered_qos_profiles),
                "topic_type_hash": topic.type_description_hash,
            },
        )
        self._topics[topic.name] = topic
        self._counts[topic.name] = 0

    def has_topic(self, name: str) -> bool:
        return name in self._channels

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None) -> None:
        """Append one serialized message; ``log_time`` is its receive time (ns since the epoch)."""
        channel = self._channels.get(topic)
        if channel is None:
            raise RecordingError(f"topic {topic} was not added to the recording")
        self._writer.add_message(
            channel_id=channel,
            log_time=log_time,
            data=data,
            publish_time=log_time if publish_time is None else publish_time,
            sequence=0,
        )
        self._counts[topic] += 1
        self._start_ns = log_time if self._start_ns is None else min(self._start_ns, log_time)
        self._end_ns = max(self._end_ns, log_time)
        self._pending_bytes += len(data) + 31
        if self._pending_bytes >= self._chunk_size:
            self.flush()
        else:
            self.flush_if_due()

    def flush_if_due(self) -> None:
        """Close the chunk in progress if it is older than ``flush_period``."""
        if self._pending_bytes and time.monotonic() - self._last_flush >= self._flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress (with its message indexes) and hand it to the OS."""
        if self._closed:
            return
        self._writer.flush()  # type: ignore[no-untyped-call]
        self._pending_bytes = 0
        self._last_flush = time.monotonic()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record other than ``rosbag2`` (copied by recovery)."""
        self._writer.add_metadata(name, dict(data))

    def _files(self) -> list[tuple[str, int, int, int]]:
        start = self._start_ns or 0
        return [
            (
                self.file_name,
                start,
                self._end_ns - start if self._start_ns is not None else 0,
                self.message_count,
            )
        ]

    def _metadata_text(self, wrapped: bool) -> str:
        return metadata_yaml_text(
            list(self.topics.values()), files=self._files(), custom_data=self._custom_data, wrapped=wrapped
        )

    def close(self) -> None:
        """Write the summary and footer, close the file, then write ``metadata.yaml``."""
        if self._closed:
            return
        self._writer.flush()  # type: ignore[no-untyped-call]
        self._writer.add_metadata("rosbag2", {"serialized_metadata": self._metadata_text(wrapped=False)})
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._closed = True
        if self._write_metadata_yaml:
            write_metadata_yaml(self.folder, self._metadata_text(wrapped=True))

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_metadata_yaml(folder: Path, text: str) -> Path:
    """Write ``metadata.yaml`` atomically (a crash never leaves half a file)."""
    path = folder / "metadata.yaml"
    tmp = folder / ".metadata.yaml.tmp"
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def resolve_mcap(path: str | os.PathLike[str]) -> tuple[Path, Path | None]:
    """``(mcap_file, folder_or_None)`` for a bag folder or a ``.mcap`` file.

    Raises
    ------
    RecordingError
        If the path does not exist or the folder holds no ``<name>_<N>.mcap`` file.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such file or folder")
    if p.is_file():
        return p, None
    candidates = sorted(
        (c for c in p.iterdir() if c.is_file() and _MCAP_FILE.match(c.name)),
        key=lambda c: int(_MCAP_FILE.match(c.name).group(1)),  # type: ignore[union-attr]
    )
    if not candidates:
        raise RecordingError(f"{p}: not a recording (no <name>_0.mcap file in it)")
    if len(candidates) > 1:
        raise RecordingError(f"{p}: split recordings ({len(candidates)} files) are not supported")
    return candidates[0], p


def custom_data_from_metadata(records: Iterable[Metadata]) -> dict[str, str]:
    """``custom_data`` of the last ``rosbag2`` metadata record (rosbag2 writes one at open and at close)."""
    found: dict[str, str] = {}
    for record in records:
        if record.name != "rosbag2":
            continue
        try:
            body = yaml.safe_load(record.metadata.get("serialized_metadata", "")) or {}
        except yaml.YAMLError:
            continue
        data = body.get("custom_data") if isinstance(body, dict) else None
        found = {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}
    return found


def _recorded(channel: Channel, message: Message) -> RecordedMessage:
    return RecordedMessage(channel.topic, message.log_time, message.publish_time, bytes(message.data))


@dataclass
class _Summary:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    message_count: int = 0


class BagReader:
    """Reads a recording written by :class:`BagWriter` or by rosbag2 (a folder or a ``.mcap``).

    Topic information comes from the MCAP summary (channels, schemas, statistics), so a
    folder whose ``metadata.yaml`` is missing still reads; a file without a summary
    (cut short by a crash) is refused with a hint to run ``ellipsoid reindex``.

    Raises
    ------
    RecordingError
        If the path is not a recording, or the file is truncated or not MCAP.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.mcap_path, self.folder = resolve_mcap(path)
        self._stream: IO[bytes] = open(self.mcap_path, "rb")
        try:
            if self._stream.read(8) != b"\x89MCAP0\r\n":
                raise RecordingError(f"{self.mcap_path}: not an MCAP file")
            self._stream.seek(0)
            self._reader = SeekingReader(self._stream, validate_crcs=False)
            self._summary = self._read_summary()
        except BaseException:
            self._stream.close()
            raise

    def _read_summary(self) -> _Summary:
        name = self.mcap_path
        try:
            header = self._reader.get_header()
        except (McapError, EOFError, ValueError, OSError, struct.error) as exc:
            raise RecordingError(f"{name}: truncated or corrupt MCAP header ({exc})") from None
        if header.profile != "ros2":
            raise RecordingError(f"{name}: MCAP profile is {header.profile!r}, not 'ros2'")
        try:
            summary = self._reader.get_summary()
        except (McapError, EOFError, ValueError, OSError, IndexError, struct.error):
            summary = None
            truncated = True
        else:
            truncated = False
        if truncated:
            hint = f"ellipsoid reindex {self.folder}" if self.folder else "ellipsoid reindex <its folder>"
            raise RecordingError(
                f"{name}: truncated (no MCAP summary or footer; the recorder was probably killed): "
                f"`{hint}` recovers it up to its last whole chunk"
            )
        if summary is None or summary.statistics is None:
            raise RecordingError(f"{name}: MCAP file has no summary statistics (not indexed)")
        stats = summary.statistics
        return _Summary(
            schemas=dict(summary.schemas),
            channels=dict(summary.channels),
            counts=dict(stats.channel_message_counts),
            start_ns=int(stats.message_start_time),
            end_ns=int(stats.message_end_time),
            message_count=int(stats.message_count),
        )

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topics by name, in channel order, with counts from the summary statistics."""
        result: dict[str, TopicInfo] = {}
        for channel_id, channel in sorted(self._summary.channels.items()):
            schema = self._summary.schemas.get(channel.schema_id)
            result[channel.topic] = TopicInfo(
                name=channel.topic,
                type=schema.name if schema else "",
                offered_qos_profiles=parse_qos_profiles(channel.metadata.get("offered_qos_profiles", "")),
                type_description_hash=channel.metadata.get("topic_type_hash", ""),
                serialization_format=channel.message_encoding,
                message_count=self._summary.counts.get(channel_id, 0),
            )
        return result

    @property
    def message_count(self) -> int:
        return self._summary.message_count

    @property
    def start_ns(self) -> int:
        return self._summary.start_ns

    @property
    def end_ns(self) -> int:
        return self._summary.end_ns

    @property
    def duration_ns(self) -> int:
        return self._summary.end_ns - self._summary.start_ns if self._summary.message_count else 0

    def custom_data(self) -> dict[str, str]:
        """The ``custom_data`` map stored in the file's ``rosbag2`` metadata record."""
        try:
            return custom_data_from_metadata(self._reader.iter_metadata())
        except (McapError, EOFError, ValueError):
            return {}

    def definition(self, type_name: str) -> tuple[str, str]:
        """``(encoding, text)`` of the schema recorded for ``type_name``."""
        for schema in self._summary.schemas.values():
            if schema.name == type_name:
                return schema.encoding, schema.data.decode("utf-8")
        raise RecordingError(f"{self.mcap_path}: no schema for {type_name}")

    def check_topics(self, topics: Iterable[str]) -> list[str]:
        """The names as recorded (a relative name matches ``/name``); an unknown one is refused."""
        known = self.topics
        result = []
        for topic in topics:
            name = topic if topic.startswith("/") else "/" + topic
            if name not in known:
                listing = ", ".join(known) or "none"
                raise RecordingError(f"topic {topic} is not in {self.mcap_path.name} (recorded: {listing})")
            result.append(name)
        return result

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None
    ) -> Iterator[RecordedMessage]:
        """Serialized messages in log-time (receive-time) order, optionally filtered."""
        names = None if topics is None else self.check_topics(topics)
        try:
            for _schema, channel, message in self._reader.iter_messages(
                topics=names, start_time=start_ns, log_time_order=True
            ):
                yield RecordedMessage(
                    channel.topic, message.log_time, message.publish_time, bytes(message.data)
                )
        except (McapError, EOFError, ValueError, struct.error) as exc:
            raise RecordingError(f"{self.mcap_path}: corrupt data ({exc})") from None

    def decoded(self, topics: Iterable[str] | None = None) -> Iterator[tuple[RecordedMessage, Any]]:
        """Messages decoded with the recorded schemas (mcap_ros2's dynamic decoder, no rclpy)."""
        from mcap_ros2.decoder import DecoderFactory

        factory = DecoderFactory()
        decoders: dict[int, Any] = {}
        names = None if topics is None else self.check_topics(topics)
        try:
            for schema, channel, message in self._reader.iter_messages(topics=names, log_time_order=True):
                decoder = decoders.get(channel.id)
                if decoder is None:
                    decoder = factory.decoder_for(channel.message_encoding, schema)
                    if decoder is None:
                        raise RecordingError(f"{channel.topic}: no decoder for {channel.message_encoding}")
                    decoders[channel.id] = decoder
                yield (
                    RecordedMessage(
                        channel.topic, message.log_time, message.publish_time, bytes(message.data)
                    ),
                    decoder(message.data),
                )
        except (McapError, EOFError, struct.error) as exc:
            raise RecordingError(f"{self.mcap_path}: corrupt data ({exc})") from None

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
