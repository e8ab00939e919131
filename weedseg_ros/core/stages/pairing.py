"""Exact-stamp pairing of two streams (the outputs of one upstream callback)."""

from __future__ import annotations

from typing import Any

from weedseg_ros.errors import ConfigError

__all__ = ["ExactStampPairs"]


class ExactStampPairs:
    """Pairs items of two streams that carry the same stamp (the outputs of one upstream callback).

    ``add(index, stamp_ns, item)`` returns ``(pair, evicted)``: ``pair`` is ``(item0, item1)`` once both
    stamps are in, else None; ``evicted`` counts, per stream, the unmatched items discarded (older than a
    completed pair, replaced by an equal stamp, or beyond ``capacity`` per stream) -- they can never be paired.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ConfigError(f"pairing capacity={capacity} must be >= 1")
        self.capacity = capacity
        self._pending: tuple[dict[int, Any], dict[int, Any]] = ({}, {})

    def __len__(self) -> int:
        return len(self._pending[0]) + len(self._pending[1])

    def clear(self) -> None:
        """Forget every pending item (nothing is counted as evicted)."""
        for pending in self._pending:
            pending.clear()

    def add(self, index: int, stamp_ns: int, item: Any) -> tuple[tuple[Any, Any] | None, tuple[int, int]]:
        """Add ``item`` on stream ``index`` (0 or 1); see the class docstring."""
        mine, other = self._pending[index], self._pending[1 - index]
        evicted = [0, 0]
        if stamp_ns in other:
            partner = other.pop(stamp_ns)
            for stream, pending in enumerate(self._pending):
                stale = [s for s in pending if s < stamp_ns]
                for s in stale:
                    del pending[s]
                evicted[stream] += len(stale)
            return ((item, partner) if index == 0 else (partner, item)), (evicted[0], evicted[1])
        if stamp_ns in mine:
            evicted[index] += 1
        mine[stamp_ns] = item
        while len(mine) > self.capacity:
            del mine[min(mine)]
            evicted[index] += 1
        return None, (evicted[0], evicted[1])
