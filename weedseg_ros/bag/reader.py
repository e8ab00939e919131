"""Reading a rosbag2 recording (a directory, or one .db3/.mcap file): :class:`BagReader`, :class:`BagMessage`."""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader

from weedseg_ros.bag.qos import replay_qos, to_rclpy_qos
from weedseg_ros.bag.storage import STORAGE_ERRORS, OpenedInWith
from weedseg_ros.bag.types import message_class
from weedseg_ros.errors import BagError

__all__ = ["BagMessage", "BagReader"]


@dataclass(frozen=True)
class BagMessage:
    """One stored message: receive stamp, type, raw CDR exactly as stored, and the topic's replay QoS."""

    topic: str
    stamp_ns: int
    msgtype: str
    raw: bytes
    qos: QoSProfile


class BagReader(OpenedInWith):
    """Read a rosbag2 directory (or a single .db3/.mcap file) as a context manager.

    ``topics`` {name: msgtype}, ``qos`` {name: profile to republish with}, ``offered_qos`` {name: the
    recorded offered profiles}, ``message_count``, ``message_counts``, ``start_ns``, ``end_ns``,
    ``duration_ns`` (last minus first stamp); ``messages()`` yields :class:`BagMessage` in stamp order.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._reader: Reader | None = None
        self._connections: dict[str, Any] = {}
        self.topics: dict[str, str] = {}
        self.offered_qos: dict[str, tuple[QoSProfile, ...]] = {}
        self.qos: dict[str, QoSProfile] = {}
        self.message_counts: dict[str, int] = {}

    def open(self) -> None:
        """Open and validate the recording (metadata and storage files)."""
        path = self.path
        if not path.exists():
            raise BagError(f"recording {path} does not exist")
        if path.is_dir() and not (path / "metadata.yaml").is_file():
            storage_files = sorted(p.name for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
            hint = ""
            if storage_files:  # a recording killed before it wrote its metadata
                hint = (f"; it holds {storage_files}: pass one of them ({path / storage_files[0]}) to read it "
                        "without metadata (a split recording then reads only that part; an .mcap left by a "
                        "killed recorder may first need `mcap recover`)")
            raise BagError(f"{path} is not a rosbag2 directory (no metadata.yaml){hint}")
        if path.is_file() and path.suffix not in (".db3", ".mcap"):
            raise BagError(f"{path} is neither a rosbag2 directory nor a .db3/.mcap file")
        try:
            reader = Reader(path)
            reader.open()
        except (*STORAGE_ERRORS, TypeError, AttributeError) as err:
            raise BagError(f"recording {path} is corrupt or unreadable: {err}") from err
        try:
            self._load_topics(reader)
        except BaseException:
            reader.close()
            raise
        self._reader = reader

    def _load_topics(self, reader: Reader) -> None:
        by_topic: dict[str, list[Any]] = {}
        for connection in reader.connections:
            by_topic.setdefault(connection.topic, []).append(connection)
        for topic, connections in by_topic.items():
            msgtypes = {c.msgtype for c in connections}
            if len(msgtypes) != 1:
                raise BagError(f"topic {topic} in {self.path} holds several types {sorted(msgtypes)}")
            profiles = tuple(
                to_rclpy_qos(q) for c in connections for q in getattr(c.ext, "offered_qos_profiles", [])
            )
            self._connections[topic] = connections
            self.topics[topic] = msgtypes.pop()
            self.offered_qos[topic] = profiles
            self.qos[topic] = replay_qos(profiles)
            self.message_counts[topic] = sum(c.msgcount for c in connections)

    def close(self) -> None:
        """Close the storage files. Idempotent."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()

    def _require_open(self) -> Reader:
        if self._reader is None:
            raise BagError(f"recording {self.path} is not open (use 'with BagReader(...)')")
        return self._reader

    @property
    def message_count(self) -> int:
        """Total number of messages in the recording."""
        return int(self._require_open().message_count)

    @property
    def start_ns(self) -> int:
        """Stamp of the first message (0 for an empty recording)."""
        reader = self._require_open()
        return int(reader.start_time) if reader.message_count else 0

    @property
    def end_ns(self) -> int:
        """Stamp of the last message (0 for an empty recording)."""
        reader = self._require_open()
        return int(reader.end_time) - 1 if reader.message_count else 0

    @property
    def duration_ns(self) -> int:
        """Last minus first message stamp."""
        return self.end_ns - self.start_ns

    @property
    def storage(self) -> str:
        """Storage plugin of the recording ('sqlite3' or 'mcap')."""
        self._require_open()
        files = [self.path] if self.path.is_file() else list(self.path.iterdir())
        return "mcap" if any(f.suffix == ".mcap" for f in files) else "sqlite3"

    def select_topics(self, topics: Iterable[str] | None) -> list[str]:
        """Validate a topic filter: None means all; empty or naming absent topics raises BagError."""
        self._require_open()
        if topics is None:
            return list(self.topics)
        wanted = list(dict.fromkeys(topics))
        if not wanted:
            raise BagError("the topic list is empty; give at least one topic (or none to use all)")
        if missing := [t for t in wanted if t not in self.topics]:
            raise BagError(
                f"topics {missing} are not in {self.path}; it holds {sorted(self.topics)}"
            )
        return wanted

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        *,
        stop_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Messages of ``topics`` (all if None) with stamp in [start_ns, stop_ns), in stamp order.

        Each call reads through its own storage handle, so iterations may run in any thread (sqlite3
        handles are bound to their thread) and several may run at once.  Split recordings (several
        storage files) are merged by stamp.
        """
        self._require_open()
        selected = set(self.select_topics(topics))
        return self._iterate(selected, start_ns, stop_ns)

    def _iterate(self, selected: set[str], start_ns: int | None, stop_ns: int | None) -> Iterator[BagMessage]:
        try:
            with Reader(self.path) as reader:
                connections = [c for c in reader.connections if c.topic in selected]
                storages = getattr(reader.storage, "storages", None)
                if storages and reader.compression_mode != "message":
                    # Read each storage file ourselves: rosbags reads split files one after the other (merge
                    # them by stamp instead) and matches metadata.yaml to the file by QoS too (a topic whose
                    # QoS a user edited in metadata.yaml would yield nothing); map by topic and type.
                    streams = [self._file_stream(s, connections, start_ns, stop_ns) for s in storages]
                    source: Iterable[tuple[Any, int, bytes]] = heapq.merge(*streams, key=lambda item: item[1])
                else:
                    source = reader.messages(connections, start=start_ns, stop=stop_ns)
                for connection, stamp, raw in source:
                    topic = connection.topic
                    yield BagMessage(topic, int(stamp), connection.msgtype, bytes(raw), self.qos[topic])
        except (*STORAGE_ERRORS, TypeError, AttributeError) as err:
            raise BagError(f"recording {self.path} is corrupt or unreadable: {err}") from err

    @staticmethod
    def _file_stream(
        storage: Any, connections: list[Any], start_ns: int | None, stop_ns: int | None
    ) -> Iterator[tuple[Any, int, bytes]]:
        """Messages of one storage file of a split recording, mapped to the directory's connections."""
        wanted = {(c.topic, c.msgtype): c for c in connections}
        local = [c for c in storage.connections if (c.topic, c.msgtype) in wanted]
        if not local:
            return
        for connection, stamp, raw in storage.messages(local, start_ns, stop_ns):
            yield wanted[(connection.topic, connection.msgtype)], stamp, raw

    def decode(self, message: BagMessage) -> Any:
        """The rclpy message of ``message``, deserialised from the stored CDR (no re-encoding)."""
        cls = message_class(message.msgtype)
        try:
            return deserialize_message(message.raw, cls)
        except Exception as err:  # the C extension raises plain RuntimeError/ValueError on bad CDR
            raise BagError(
                f"message on {message.topic} at {message.stamp_ns} ns cannot be deserialised as "
                f"{message.msgtype}: {err}"
            ) from err
