"""Writing a rosbag2 recording: :class:`BagWriter`."""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Writer, WriterError

from weedseg_ros.bag.qos import resolve_qos, to_rosbags_qos
from weedseg_ros.bag.storage import METADATA_VERSION, STORAGE_PLUGINS, STORAGES, OpenedInWith
from weedseg_ros.bag.types import CATALOGUE, message_class, msgtype_of
from weedseg_ros.errors import BagError

__all__ = ["BagWriter", "STORAGES", "METADATA_VERSION"]


class BagWriter(OpenedInWith):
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
        if storage not in STORAGE_PLUGINS:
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
        writer = Writer(self.path, version=METADATA_VERSION, storage_plugin=STORAGE_PLUGINS[self.storage])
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
        profiles = resolve_qos(qos)
        msgdef, rihs01 = CATALOGUE.definition(msgtype)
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
                    offered_qos_profiles=[to_rosbags_qos(p) for p in profiles],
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
