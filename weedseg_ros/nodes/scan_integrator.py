"""scan_integrator node: levelled scans + odometry -> integrated cloud in the odom frame.

Subscribes ``/weedseg/levelled`` (PointCloud2 in base_footprint) and ``/odom`` (nav_msgs/Odometry), places
each scan in odom with the odometry pose interpolated at the scan's own stamp (``core.odometry.PoseHistory``)
and hands it to ``core.integrator.ScanIntegrator``; publishes ``/weedseg/integrated`` (PointCloud2, odom).

A scan newer than the newest odometry waits in a bounded queue (``wait_queue_size``, at most
``max_wait`` seconds of stamp time behind the newest scan) until odometry catches up; it is then placed, or
dropped with its reason (``pose_older_than_history``, ``pose_gap``, ``odometry_wait_overflow``,
``odometry_wait_timeout``...) -- a scan is never placed with a pose of another time.
"""

from __future__ import annotations

import dataclasses
import sys
from collections import deque
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2

from weedseg_ros.core.config import param, validate
from weedseg_ros.core.integrator import IntegratorConfig, ScanIntegrator, point_stamps
from weedseg_ros.core.odometry import REASON_EMPTY, REASON_GAP, REASON_NEWER, REASON_OLDER, PoseHistory
from weedseg_ros.errors import PoseUnavailableError, WeedsegError
from weedseg_ros.msgs.geometry import odometry_to_matrix
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.nodes.base import (
    InputRejected,
    OdometryConfig,
    WeedsegNode,
    declare_config,
    drop_reason,
    header_stamp_ns,
    require_frame,
    run_node,
)

_CLOCK_JUMP_NS = 1_000_000_000
_POSE_REASONS = {
    REASON_EMPTY: "no_odometry",
    REASON_OLDER: "pose_older_than_history",
    REASON_GAP: "pose_gap",
    REASON_NEWER: "pose_newer_than_history",
}


@dataclasses.dataclass(frozen=True)
class ScanIntegratorNodeConfig:
    """Parameters of the node itself (the integration is configured by ``IntegratorConfig``)."""

    wait_queue_size: int = param(10, "scans newer than the odometry that may wait for it", min=0, max=1000)
    max_wait: float = param(1.0, "a waiting scan is dropped once a scan this much newer arrived [s]", min=0.0, max=60.0)
    point_time_field: str = param("", "per-point time field for motion compensation ('' = off; velodyne 'time', ouster 't')")
    point_time_unit: str = param("s", "unit of the per-point time field", choices=("s", "ns"))
    point_time_relative: bool = param(True, "the per-point time counts from the scan stamp (else it is absolute)")

    def __post_init__(self) -> None:
        validate(self)


class ScanIntegratorNode(WeedsegNode):
    """Places levelled scans in odom at their own stamps and publishes the integrated cloud."""

    def __init__(self, *, node_name: str = "scan_integrator", **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = declare_config(self, ScanIntegratorNodeConfig)
        self.integrator_config = declare_config(self, IntegratorConfig)
        self.odometry_config = declare_config(self, OdometryConfig, "odometry.")
        self.integrator = ScanIntegrator(self.integrator_config)
        self.history = PoseHistory(**self.odometry_config.history_kwargs())
        self.waiting: deque[tuple[int, np.ndarray]] = deque()
        self.newest_scan_ns: int | None = None
        self.pub_integrated = self.create_publisher(PointCloud2, "/weedseg/integrated", self.output_qos())
        self.create_subscription(PointCloud2, "/weedseg/levelled", self.guarded("/weedseg/levelled", self.on_scan), self.output_qos())
        self.create_subscription(Odometry, "/odom", self.guarded("/odom", self.on_odometry), self.sensor_qos())
        self.diagnostics.expect_input("/weedseg/levelled")
        self.diagnostics.expect_input("/odom")

    def on_odometry(self, msg: Odometry) -> None:
        """Add an odometry pose, then place the scans that were waiting for it."""
        require_frame(msg.header.frame_id, self.frames.odom_frame, "odometry")
        require_frame(msg.child_frame_id or "", self.frames.base_frame, "odometry child frame")
        header_stamp_ns(msg, "odometry")
        stamp_ns, T_odom_base = odometry_to_matrix(msg)
        result = self.history.add(stamp_ns, T_odom_base)
        if result.clock_jumped_back:
            self.diagnostics.event("clock_jumped_back", "odometry clock jumped back (bag loop / simulator reset): integration restarted")
            self.integrator = ScanIntegrator(self.integrator_config)
            self.newest_scan_ns = None
            for _ in range(len(self.waiting)):
                self.diagnostics.drop("clock_jumped_back", "scan waiting for odometry discarded after a clock jump")
            self.waiting.clear()
        if result.odometry_jump:
            self.diagnostics.event(
                "odometry_jump", f"odometry jump of {result.step_translation:.2f} m / {result.step_rotation:.2f} rad"
            )
        self._place_waiting()

    def on_scan(self, msg: PointCloud2) -> None:
        """Place a scan now, or queue it until odometry reaches its stamp."""
        require_frame(msg.header.frame_id, self.frames.footprint_frame, "levelled scan")
        stamp_ns = header_stamp_ns(msg, "levelled scan")
        cloud = np.array(cloud_to_array(msg), copy=True)
        if self.newest_scan_ns is not None and stamp_ns <= self.newest_scan_ns:
            if self.newest_scan_ns - stamp_ns > _CLOCK_JUMP_NS:
                # A bag loop or simulator reset: the integrator clears its buffer on the older stamp.
                self.diagnostics.event("clock_jumped_back", "scan clock jumped back: integration restarts")
                self.waiting.clear()
            else:
                raise InputRejected("out_of_order", f"scan stamp {stamp_ns} is not newer than the previous {self.newest_scan_ns}")
        self.newest_scan_ns = stamp_ns
        self.waiting.append((stamp_ns, cloud))
        max_wait_ns = int(round(self.config.max_wait * 1e9))
        while self.waiting and stamp_ns - self.waiting[0][0] > max_wait_ns:
            old_stamp, _ = self.waiting.popleft()
            self.diagnostics.drop("odometry_wait_timeout", f"scan {old_stamp} waited {self.config.max_wait} s for odometry")
        while len(self.waiting) > max(self.config.wait_queue_size, 1):
            old_stamp, _ = self.waiting.popleft()
            self.diagnostics.drop("odometry_wait_overflow", f"scan {old_stamp} dropped: more than {self.config.wait_queue_size} scans wait for odometry")
        self._place_waiting()

    def _place_waiting(self) -> None:
        """Integrate queued scans in stamp order until one must keep waiting for odometry."""
        while self.waiting:
            stamp_ns, cloud = self.waiting[0]
            try:
                integrated = self._integrate(cloud, stamp_ns)
            except PoseUnavailableError as err:
                if _can_wait(err) and self.config.wait_queue_size > 0:
                    return
                self.waiting.popleft()
                reason = _POSE_REASONS.get(getattr(err, "reason", ""), "pose_unavailable")
                self.diagnostics.drop(reason, f"scan {stamp_ns}: {err}")
                continue
            except WeedsegError as err:
                self.waiting.popleft()
                self.diagnostics.drop(drop_reason(err), f"scan {stamp_ns}: {err}")
                continue
            self.waiting.popleft()
            self.publish(self.pub_integrated, array_to_cloud(integrated, self.frames.odom_frame, stamp_ns))

    def _integrate(self, cloud: np.ndarray, stamp_ns: int) -> np.ndarray:
        """Place one scan with the pose at its stamp (per point with ``point_time_field``); the integrated cloud."""
        T_odom_fp = self.history.at(stamp_ns)
        if not self.config.point_time_field:
            return self.integrator.add(cloud, stamp_ns, T_odom_fp)
        times = point_stamps(
            cloud, self.config.point_time_field, stamp_ns,
            unit=self.config.point_time_unit, relative=self.config.point_time_relative,
        )
        return self.integrator.add(cloud, stamp_ns, T_odom_fp, times, self.history)


def _can_wait(err: PoseUnavailableError) -> bool:
    """Odometry may still arrive for this stamp (newer than the history, or no odometry yet)."""
    return bool(getattr(err, "retry_later", False)) or getattr(err, "reason", "") == REASON_EMPTY


def main(args: list[str] | None = None) -> int:
    """Console script ``scan_integrator``."""
    return run_node(ScanIntegratorNode, args)


if __name__ == "__main__":
    sys.exit(main())
