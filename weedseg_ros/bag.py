"""rosbag2 recordings (sqlite3 and mcap) read and written with ``rosbags``, (de)serialised with rclpy.

Messages are stored as the raw CDR bytes that rclpy produces (``serialize_message``) and are handed back
unchanged (``BagMessage.raw``), so a recording round-trips bit-exactly and replay can publish the stored
bytes without re-encoding.  The metadata follows ``ros2 bag record`` for Jazzy (rosbag2 metadata version 9):
each topic carries its offered QoS profiles as the ROS graph reports them (history ``unknown``, depth 0,
infinite deadline/lifespan/lease), which is what replay needs to offer the same reliability/durability.
Recordings made by ``ros2 bag record`` with metadata versions 4-9 are read as well.

Every failure on bad input (missing or foreign directory, corrupt metadata/storage, unknown message type,
absent topics) raises :class:`weedseg_ros.errors.BagError` with a message saying what and where.
"""

from __future__ import annotations

import heapq
from abc import ABC, abstractmethod
import importlib
import re
import sqlite3
import struct
import threading
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message, serialize_message
from weedseg_ros.errors import BagError, MissingDependencyError

try:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
    from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
except ModuleNotFoundError as err:  # not on the robot unless installed: it has no rosdep key
    raise MissingDependencyError(
        f"the bag tools need rosbags ({err}): python3 -m pip install --user --break-system-packages rosbags==0.11.9"
    ) from err

__all__ = [
    "BagMessage",
    "BagReader",
    "BagWriter",
    "INFINITE_NS",
    "METADATA_VERSION",
    "QOS_PRESETS",
    "STORAGES",
    "message_class",
    "msgtype_of",
    "offered_qos",
    "replay_qos",
]

METADATA_VERSION = 9
"""rosbag2 metadata version written (the one ``ros2 bag record`` writes on Jazzy)."""

STORAGES = ("sqlite3", "mcap")
INFINITE_NS = 2**63 - 1
"""RMW_DURATION_INFINITE in nanoseconds (written as sec 9223372036, nsec 854775807)."""

_STORAGE_PLUGINS = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
_MSGTYPE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(msg|srv|action)/([A-Za-z][A-Za-z0-9_]*)$")
# Errors the storage plugins raise on damaged files (besides rosbags' own ReaderError).
_STORAGE_ERRORS = (ReaderError, sqlite3.Error, OSError, EOFError, struct.error, ValueError, KeyError)


def offered_qos(reliability: ReliabilityPolicy, durability: DurabilityPolicy) -> QoSProfile:
    """An offered profile as the ROS graph reports it (and ``ros2 bag record`` stores it).

    Graph endpoint info carries no history/depth (history UNKNOWN, depth 0) and reports unset durations
    as infinite; keeping that shape makes our recordings indistinguishable from rosbag2's.
    """
    infinite = Duration(nanoseconds=INFINITE_NS)
    return QoSProfile(
        history=HistoryPolicy.UNKNOWN,
        depth=0,
        reliability=reliability,
        durability=durability,
        deadline=infinite,
        lifespan=infinite,
        liveliness=LivelinessPolicy.AUTOMATIC,
        liveliness_lease_duration=infinite,
    )


QOS_PRESETS: dict[str, QoSProfile] = {
    "sensor": offered_qos(ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE),
    "reliable": offered_qos(ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),
    "latched": offered_qos(ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL),
}
"""Named offered profiles for :meth:`BagWriter.add_topic` (``qos="sensor"`` etc.)."""


# ---------------------------------------------------------------------------------------------------------
# message types
# ---------------------------------------------------------------------------------------------------------
def message_class(msgtype: str) -> type:
    """The rclpy message class for ``"pkg/msg/Type"``, imported from the installed Python package."""
    match = _MSGTYPE_RE.match(msgtype) if isinstance(msgtype, str) else None
    if match is None:
        raise BagError(f"message type {msgtype!r} is not of the form 'package/msg/Type'")
    package, kind, name = match.groups()
    try:
        module = importlib.import_module(f"{package}.{kind}")
    except ImportError as err:
        raise BagError(
            f"unknown message type {msgtype!r}: Python package '{package}.{kind}' is not installed"
        ) from err
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(cls, "_fields_and_field_types"):
        raise BagError(f"unknown message type {msgtype!r}: '{package}.{kind}' has no message '{name}'")
    return cls


def msgtype_of(msg_or_class: Any) -> str:
    """``"pkg/msg/Type"`` of an rclpy message instance or class (from its generated module path)."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or parts[1] not in ("msg", "srv", "action") or not hasattr(cls, "_fields_and_field_types"):
        raise BagError(f"{cls.__module__}.{cls.__name__} is not a generated ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


_ROSIDL_TO_MSG = {
    "boolean": "bool",
    "octet": "byte",
    "float": "float32",
    "double": "float64",
    "long double": "float64",
}
_SEQUENCE_RE = re.compile(r"^sequence<(.+?)(?:,\s*(\d+))?>$")
_ARRAY_RE = re.compile(r"^(.+)\[(\d+)\]$")
_STRING_RE = re.compile(r"^(w?string)<(\d+)>$")


def _msg_field_type(rosidl_type: str, nested: set[str]) -> str:
    """One rclpy ``_fields_and_field_types`` entry in ``.msg`` syntax; collects nested type names."""
    if match := _SEQUENCE_RE.match(rosidl_type):
        element, bound = match.groups()
        suffix = f"[<={bound}]" if bound else "[]"
        return _msg_field_type(element, nested) + suffix
    if match := _ARRAY_RE.match(rosidl_type):
        return _msg_field_type(match.group(1), nested) + f"[{match.group(2)}]"
    if match := _STRING_RE.match(rosidl_type):
        return f"{match.group(1)}<={match.group(2)}"
    if "/" in rosidl_type:
        package, name = rosidl_type.split("/", 1)
        nested.add(f"{package}/msg/{name}")
        return rosidl_type
    return _ROSIDL_TO_MSG.get(rosidl_type, rosidl_type)


def _definition_from_rclpy(msgtype: str) -> dict[str, str]:
    """``.msg`` texts of ``msgtype`` and every type it nests, rebuilt from the rclpy classes' field lists.

    Used for types the bundled Jazzy type store does not know, so the recording still carries a
    message definition and a type hash (constants are not part of either field layout or RIHS01 hash).
    """
    texts: dict[str, str] = {}
    pending = [msgtype]
    while pending:
        name = pending.pop()
        if name in texts:
            continue
        cls = message_class(name)
        nested: set[str] = set()
        lines = [
            f"{_msg_field_type(field_type, nested)} {field}"
            for field, field_type in cls._fields_and_field_types.items()
        ]
        texts[name] = "\n".join(lines) + "\n" if lines else "uint8 structure_needs_at_least_one_member\n"
        pending.extend(sorted(nested - texts.keys()))
    return texts


class _TypeCatalogue:
    """Message definitions and RIHS01 hashes for the writer: Jazzy type store, extended on demand."""

    def __init__(self, base: Stores = Stores.ROS2_JAZZY) -> None:
        self._base = base
        self._lock = threading.Lock()
        self._store: Any = None

    def definition(self, msgtype: str) -> tuple[str, str]:
        """(message definition text, RIHS01 hash) of ``msgtype``; BagError for unknown types."""
        message_class(msgtype)  # must be importable: it is what write() serialises with
        with self._lock:
            if self._store is None:
                self._store = get_typestore(self._base)
            store = self._store
            if msgtype not in store.fielddefs:
                try:
                    types: dict[str, Any] = {}
                    for name, text in _definition_from_rclpy(msgtype).items():
                        if name not in store.fielddefs:
                            types.update(get_types_from_msg(text, name))
                    store.register(types)
                except TypesysError as err:
                    raise BagError(f"cannot build a message definition for {msgtype!r}: {err}") from err
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
            return msgdef, store.hash_rihs01(msgtype)


_CATALOGUE = _TypeCatalogue()


# ---------------------------------------------------------------------------------------------------------
# QoS conversion (rclpy QoSProfile <-> rosbags Qos; the enum numbering is the same RMW numbering)
# ---------------------------------------------------------------------------------------------------------
def _qos_time(duration: Duration) -> QosTime:
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


def _to_rosbags_qos(profile: QoSProfile) -> Qos:
    return Qos(
        QosHistory(int(profile.history)),
        int(profile.depth),
        QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)),
        _qos_time(profile.deadline),
        _qos_time(profile.lifespan),
        QosLiveliness(int(profile.liveliness)),
        _qos_time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def _duration(value: QosTime) -> Duration:
    """A stored duration as rclpy Duration; infinite (or larger) stays infinite."""
    total = int(value.sec) * 1_000_000_000 + int(value.nsec)
    return Duration(nanoseconds=min(max(total, 0), INFINITE_NS))


def _enum(policy: type, value: Any, fallback: Any) -> Any:
    try:
        return policy(int(value.value))
    except ValueError:
        return fallback


def _to_rclpy_qos(qos: Qos) -> QoSProfile:
    return QoSProfile(
        history=_enum(HistoryPolicy, qos.history, HistoryPolicy.UNKNOWN),
        depth=max(int(qos.depth), 0),
        reliability=_enum(ReliabilityPolicy, qos.reliability, ReliabilityPolicy.UNKNOWN),
        durability=_enum(DurabilityPolicy, qos.durability, DurabilityPolicy.UNKNOWN),
        deadline=_duration(qos.deadline),
        lifespan=_duration(qos.lifespan),
        liveliness=_enum(LivelinessPolicy, qos.liveliness, LivelinessPolicy.UNKNOWN),
        liveliness_lease_duration=_duration(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def replay_qos(offered: Sequence[QoSProfile], depth: int = 1000) -> QoSProfile:
    """The profile to republish a topic with, from the profiles its publishers offered when recorded.

    Like rosbag2's player: reliable only if every recorded publisher was reliable (a reliable publisher
    also serves best-effort subscribers, so topics without recorded QoS default to reliable), transient
    local only if all were.  History is KEEP_LAST with a large ``depth`` so a burst is never dropped
    from the writer queue, and deadline/lifespan are left unset so late replayed messages are not expired.
    """
    if depth < 1:
        raise BagError(f"replay history depth must be >= 1, got {depth}")
    reliabilities = {p.reliability for p in offered}
    durabilities = {p.durability for p in offered}
    reliable = not offered or reliabilities == {ReliabilityPolicy.RELIABLE}
    latched = bool(offered) and durabilities == {DurabilityPolicy.TRANSIENT_LOCAL}
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _resolve_qos(qos: str | QoSProfile | Sequence[QoSProfile]) -> list[QoSProfile]:
    if isinstance(qos, str):
        try:
            return [QOS_PRESETS[qos]]
        except KeyError as err:
            raise BagError(f"qos must be one of {sorted(QOS_PRESETS)} or a QoSProfile, got {qos!r}") from err
    if isinstance(qos, QoSProfile):
        return [qos]
    profiles = list(qos)
    if not all(isinstance(p, QoSProfile) for p in profiles):
        raise BagError(f"qos must be a preset name, a QoSProfile or a list of QoSProfile, got {qos!r}")
    return profiles


class _OpenedInWith(ABC):
    """``with X(...) as x``: :meth:`open` on entry, :meth:`close` on exit (also when the body raised)."""

    @abstractmethod
    def open(self) -> None:
        """Acquire the underlying storage."""

    @abstractmethod
    def close(self) -> None:
        """Release it (idempotent)."""

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------------------
# writer
# ---------------------------------------------------------------------------------------------------------
class BagWriter(_OpenedInWith):
    """Write a new rosbag2 directory (context manager; metadata.yaml is written when it closes).

    >>> with BagWriter(out_dir, storage="mcap") as bag:
    ...     bag.add_topic("/lidar/points", "sensor_msgs/msg/PointCloud2", qos="sensor")
    ...     bag.write("/lidar/points", stamp_ns, cloud_msg)

    ``write`` serialises with rclpy; ``write_raw`` stores CDR bytes as given (e.g. from a raw
    subscription).  Any thread may call it: the storage (sqlite3 connections are bound to the thread that
    made them) is owned by one internal writer thread, and writes are queued to it in call order, so a
    subscription callback never waits for the disk.  At most ``max_queued_bytes`` wait in the queue (a
    writer faster than the disk then waits, instead of holding the recording in memory).  A storage
    failure during a queued write is raised by the next call (or by ``close``).  The bag is closed and
    valid also when the ``with`` body raised.
    """

    def __init__(self, path: str | Path, storage: str = "sqlite3", *, max_queued_bytes: int = 256 << 20) -> None:
        if storage not in _STORAGE_PLUGINS:
            raise BagError(f"storage must be one of {STORAGES}, got {storage!r}")
        self.path = Path(path)
        self.storage = storage
        self._writer: Writer | None = None
        self._worker: ThreadPoolExecutor | None = None
        self._failure: BaseException | None = None
        self._connections: dict[str, Any] = {}
        self._classes: dict[str, type] = {}
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()
        if max_queued_bytes < 1:
            raise BagError(f"max_queued_bytes must be >= 1, got {max_queued_bytes}")
        self._max_queued = max_queued_bytes
        self._queued = 0
        self._drained = threading.Condition()

    def open(self) -> None:
        """Create the bag directory; refuses to overwrite an existing path."""
        if self.path.exists():
            raise BagError(f"{self.path} exists already; a recording is never overwritten")
        writer = Writer(self.path, version=METADATA_VERSION, storage_plugin=_STORAGE_PLUGINS[self.storage])
        worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bag-writer")
        try:
            worker.submit(writer.open).result()
        except (WriterError, OSError, sqlite3.Error) as err:
            worker.shutdown()
            raise BagError(f"cannot create recording {self.path}: {err}") from err
        self._writer, self._worker = writer, worker

    def close(self) -> None:
        """Flush queued writes, finish the storage file and write metadata.yaml. Idempotent."""
        with self._lock:
            writer, worker = self._writer, self._worker
            self._writer = self._worker = None
        if writer is None or worker is None:
            return
        try:
            worker.submit(writer.close).result()
        except (WriterError, OSError, sqlite3.Error) as err:
            raise BagError(f"cannot finish recording {self.path}: {err}") from err
        finally:
            worker.shutdown()
        if self._failure is not None:
            raise BagError(f"writing to {self.path} failed: {self._failure}") from self._failure

    @property
    def topics(self) -> dict[str, str]:
        """{topic: msgtype} added so far."""
        with self._lock:
            return {name: conn.msgtype for name, conn in self._connections.items()}

    @property
    def message_counts(self) -> dict[str, int]:
        """{topic: messages accepted so far}."""
        with self._lock:
            return dict(self._counts)

    def add_topic(
        self,
        name: str,
        msgtype: str,
        qos: str | QoSProfile | Sequence[QoSProfile] = "reliable",
    ) -> None:
        """Declare a topic with its type and offered QoS (preset name, one profile, or one per publisher)."""
        if not isinstance(name, str) or not name.startswith("/"):
            raise BagError(f"topic name must be an absolute name like '/velodyne_points', got {name!r}")
        profiles = _resolve_qos(qos)
        msgdef, rihs01 = _CATALOGUE.definition(msgtype)
        with self._lock:
            writer, worker = self._require_open()
            if name in self._connections:
                raise BagError(f"topic {name} was already added to {self.path}")
            try:
                connection = worker.submit(
                    writer.add_connection,
                    name,
                    msgtype,
                    msgdef=msgdef,
                    rihs01=rihs01,
                    offered_qos_profiles=[_to_rosbags_qos(p) for p in profiles],
                ).result()
            except (WriterError, sqlite3.Error) as err:
                raise BagError(f"cannot add topic {name} to {self.path}: {err}") from err
            self._connections[name] = connection
            self._classes[name] = message_class(msgtype)
            self._counts[name] = 0

    def write(self, name: str, stamp_ns: int, msg: Any) -> None:
        """Serialise an rclpy message with rclpy and store it at ``stamp_ns`` (int ns, receive time)."""
        cls = self._classes.get(name)
        if cls is None:
            raise BagError(f"topic {name} was not added to {self.path} (call add_topic first)")
        if not isinstance(msg, cls):
            raise BagError(f"topic {name} holds {msgtype_of(cls)}, got {type(msg).__module__}.{type(msg).__name__}")
        self.write_raw(name, stamp_ns, serialize_message(msg))

    def write_raw(self, name: str, stamp_ns: int, cdr: bytes | bytearray | memoryview) -> None:
        """Queue serialised CDR bytes to be stored unchanged (4-byte encapsulation header included)."""
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int) or not 0 <= stamp_ns < 2**63:
            raise BagError(f"stamp_ns must be an int in [0, 2**63), got {stamp_ns!r}")
        if not isinstance(cdr, (bytes, bytearray, memoryview)) or len(cdr) < 4:
            raise BagError(f"serialized message for {name} must be CDR bytes (>= 4 bytes)")
        data = bytes(cdr)
        with self._drained:  # back-pressure: wait while the queue holds too much (one message always fits)
            while self._queued and self._queued + len(data) > self._max_queued:
                self._drained.wait()
            self._queued += len(data)
        try:
            with self._lock:
                writer, worker = self._require_open()
                if self._failure is not None:
                    raise BagError(f"writing to {self.path} failed: {self._failure}") from self._failure
                connection = self._connections.get(name)
                if connection is None:
                    raise BagError(f"topic {name} was not added to {self.path} (call add_topic first)")
                worker.submit(self._store, writer, connection, stamp_ns, data)
                self._counts[name] += 1
        except BaseException:
            self._release(len(data))
            raise

    def _release(self, size: int) -> None:
        with self._drained:
            self._queued -= size
            self._drained.notify_all()

    def flush(self) -> None:
        """Wait until every queued message is in the storage (raises a deferred storage failure)."""
        with self._lock:
            _, worker = self._require_open()
        worker.submit(lambda: None).result()
        if self._failure is not None:
            raise BagError(f"writing to {self.path} failed: {self._failure}") from self._failure

    def _store(self, writer: Writer, connection: Any, stamp_ns: int, data: bytes) -> None:
        """Runs on the writer thread; remembers the first failure instead of losing it in the pool."""
        try:
            if self._failure is None:
                writer.write(connection, stamp_ns, data)
        except (WriterError, OSError, sqlite3.Error) as err:
            self._failure = err
        finally:
            self._release(len(data))

    def _require_open(self) -> tuple[Writer, ThreadPoolExecutor]:
        if self._writer is None or self._worker is None:
            raise BagError(f"recording {self.path} is not open (use 'with BagWriter(...)')")
        return self._writer, self._worker


# ---------------------------------------------------------------------------------------------------------
# reader
# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BagMessage:
    """One stored message: receive stamp, type, raw CDR exactly as stored, and the topic's replay QoS."""

    topic: str
    stamp_ns: int
    msgtype: str
    raw: bytes
    qos: QoSProfile


class BagReader(_OpenedInWith):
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
        except (*_STORAGE_ERRORS, TypeError, AttributeError) as err:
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
                _to_rclpy_qos(q) for c in connections for q in getattr(c.ext, "offered_qos_profiles", [])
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
        except (*_STORAGE_ERRORS, TypeError, AttributeError) as err:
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
