"""What the reader and the writer share: the storage plugins, the errors a damaged file raises, the
context-manager base."""

from __future__ import annotations

import sqlite3
import struct
from abc import ABC, abstractmethod
from types import TracebackType
from typing import Self

from rosbags.rosbag2 import ReaderError, StoragePlugin

__all__ = ["METADATA_VERSION", "STORAGES", "STORAGE_PLUGINS", "STORAGE_ERRORS", "OpenedInWith"]

METADATA_VERSION = 9
"""rosbag2 metadata version written (the one ``ros2 bag record`` writes on Jazzy)."""

STORAGES = ("sqlite3", "mcap")
STORAGE_PLUGINS = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
# Errors the storage plugins raise on damaged files (besides rosbags' own ReaderError).
STORAGE_ERRORS = (ReaderError, sqlite3.Error, OSError, EOFError, struct.error, ValueError, KeyError)


class OpenedInWith(ABC):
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
