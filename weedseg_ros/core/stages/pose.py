"""The pose corrector's stage: stamp order and clock jumps around :class:`~weedseg_ros.core.ground.PoseCorrector`."""

from __future__ import annotations

import numpy as np

from weedseg_ros.core.clock import StreamClock
from weedseg_ros.core.cloud import finite_mask, require_xyz
from weedseg_ros.core.ground import GroundEstimate, PoseCorrector
from weedseg_ros.core.stages.reports import DropCallback, WarningCallback, ignore_drop, ignore_warning
from weedseg_ros.errors import MessageFormatError

__all__ = ["PoseStage"]


class PoseStage:
    """:class:`PoseCorrector` over a stream of scans: refuses disorder, resets on a clock jump either way
    (:mod:`weedseg_ros.core.clock`)."""

    def __init__(self, corrector: PoseCorrector, *, on_drop: DropCallback = ignore_drop,
                 on_warning: WarningCallback = ignore_warning) -> None:
        self.corrector = corrector
        self.on_drop = on_drop
        self.on_warning = on_warning
        self.clock = StreamClock("scan")

    @property
    def newest_scan_ns(self) -> int | None:
        """The stamp of the newest scan processed (None before the first, and after a clock jump's reset)."""
        return self.clock.newest_ns

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        return {"imu_samples": self.corrector.imu_samples}

    def process(self, cloud: np.ndarray, stamp_ns: int) -> tuple[np.ndarray, GroundEstimate]:
        """The levelled scan (base_footprint: its returns with finite coordinates, flat, every field) and the
        ground estimate used for it.  The non-finite rows of an organized driver cloud (no return) are not
        passed on: nothing downstream places them, and they were half of a VLP-16 scan's bytes."""
        jump = self.clock.admit(stamp_ns)
        if cloud.size == 0:
            raise MessageFormatError("scan holds no points")
        require_xyz(cloud)
        if jump is not None:
            self.on_warning("clock_jump", f"scan clock jumped {jump} (bag loop / simulator reset / another clock): "
                            "ground estimate reset")
            self.corrector.reset(clear_imu=False)  # the IMU buffer restarts on its own clock jump
        levelled, estimate = self.corrector.process(cloud, stamp_ns)
        levelled = levelled.reshape(-1)
        levelled = levelled[finite_mask(levelled)]
        self.clock.observe(stamp_ns)  # only a scan that was processed: a malformed one does not block its stamp
        if self.corrector.last_range_layout == "unordered":
            self.on_warning("range_smoothing_skipped", "flat 3-D scan without a 'ring' field: its scan lines are "
                            "unknown, ranges not smoothed (organize the cloud or set range_smoothing_window 0)")
        if not estimate.accepted:  # the scan is still levelled and published (with the last good estimate)
            self.on_warning(f"ground_{estimate.reason.replace(' ', '_')}",
                            f"ground estimate of scan {stamp_ns} rejected ({estimate.detail}); using the last good one")
        return levelled, estimate
