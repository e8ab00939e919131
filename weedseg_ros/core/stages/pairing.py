"""Exact-stamp pairing of two streams (the outputs of one upstream callback)."""

from __future__ import annotations

from typing import Any

from weedseg_ros.errors import ConfigError

__all__ = ["ExactStampPairs"]


class ExactStampPairs:
    """Pairs items of two streams that carry the same stamp (the outputs of one upstream callback).

    ``add(index, stamp_ns, item)`` returns ``(pair, evicted)``: ``pair`` is ``(item0, item1)`` once both
    stamps are in, else None; ``evicted`` holds, per stream, the unmatched ``(stamp_ns, item)`` discarded, oldest
    first (older than a completed pair, replaced by an equal stamp, or beyond ``capacity`` per stream) -- they
    can never be paired.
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

    def add(self, index: int, stamp_ns: int, item: Any) -> tuple[tuple[Any, Any] | None, tuple[list, list]]:
        """Add ``item`` on stream ``index`` (0 or 1); see the class docstring."""
        mine, other = self._pending[index], self._pending[1 - index]
        evicted: tuple[list, list] = ([], [])
        if stamp_ns in other:
            partner = other.pop(stamp_ns)
            for stream, pending in enumerate(self._pending):
                for s in sorted(s for s in pending if s < stamp_ns):
                    evicted[stream].append((s, pending.pop(s)))
            return ((item, partner) if index == 0 else (partner, item)), evicted
        if stamp_ns in mine:
            evicted[index].append((stamp_ns, mine[stamp_ns]))
        mine[stamp_ns] = item
        while len(mine) > self.capacity:
            oldest = min(mine)
            evicted[index].append((oldest, mine.pop(oldest)))
        return None, evicted
