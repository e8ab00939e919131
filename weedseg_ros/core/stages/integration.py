"""The scan integrator's stage: levelled scans placed in odom with the odometry pose at their own stamp."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from weedseg_ros.core.clock import StreamClock
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.integrator import (
    AUTO_POINT_TIME,
    KNOWN_POINT_TIME_FIELDS,
    IntegratorConfig,
    ScanIntegrator,
    resolve_point_stamps,
)
from weedseg_ros.core.stages.odometry import OdometryConfig, OdometryInput, OdometryWait
from weedseg_ros.core.stages.reports import DropCallback, WarningCallback, drop_reason, ignore_drop, ignore_warning
from weedseg_ros.errors import WeedsegError

__all__ = ["IntegrationWaitConfig", "WaitingScan", "IntegrationStage"]


@dataclasses.dataclass(frozen=True)
class IntegrationWaitConfig:
    """How the scan integrator waits for odometry, and per-point motion compensation."""

    wait_queue_size: int = param(10, "scans newer than the odometry that may wait for it", min=0, max=1000, advanced=True)
    max_wait: float = param(1.0, "a waiting scan is dropped once a scan this much newer arrived [s]", min=0.0, max=60.0, advanced=True)
    point_time_field: str = param(
        AUTO_POINT_TIME, "per-point time field for motion compensation during the sweep: 'auto' recognises the supported "
        "drivers' fields (velodyne and the line-scan conversion 'time', ouster 't', nebula 'time_stamp', livox and "
        "hesai 'timestamp'), their units and whether they count from the scan stamp, and places a scan with none "
        "of them at its stamp (said once); a field name is read with point_time_unit / point_time_relative and a "
        "scan without it is refused; '' = off")
    point_time_unit: str = param("s", "unit of a named point_time_field (not used by 'auto')", choices=("s", "ns"))
    point_time_relative: bool = param(
        True, "a named point_time_field counts from the scan stamp, else it is absolute (not used by 'auto')")
    point_time_span: float = param(
        1.0, "per-point times further than this from the scan stamp are impossible (a wrong unit): the scan is "
        "dropped as point_time_units [s]; above the sweep period of the lidar", min=0.001, max=60.0, advanced=True)

    def __post_init__(self) -> None:
        validate(self)



class WaitingScan(NamedTuple):
    """A levelled scan queued for odometry: its per-point stamps (None: placed at ``stamp_ns``) and the newest
    stamp a pose is needed at (the last point's, or the scan's)."""

    stamp_ns: int
    cloud: np.ndarray
    times: np.ndarray | None
    needed_ns: int


class IntegrationStage:
    """Places levelled scans in odom with the odometry pose at their own stamp; waits for late odometry.

    A scan newer than the newest odometry waits (``wait_queue_size``, at most ``max_wait`` seconds of stamp
    time behind the newest scan) until odometry catches up; it is then placed, or dropped with its reason --
    never placed with the pose of another time.  ``add_scan`` and ``add_odometry`` return the integrated
    clouds ``(stamp_ns, cloud_odom)`` that became ready, oldest first.  A clock jump of the scans or of the
    odometry (either way, :mod:`weedseg_ros.core.clock`) restarts the integration: the buffer, and what is
    not of the new timeline in the odometry history and the waiting queue.
    """

    def __init__(self, integrator_config: IntegratorConfig, odometry: OdometryConfig, wait: IntegrationWaitConfig,
                 *, on_drop: DropCallback = ignore_drop, on_warning: WarningCallback = ignore_warning) -> None:
        self.integrator_config = integrator_config
        self.wait = wait
        self.on_drop = on_drop
        self.on_warning = on_warning
        self.integrator = ScanIntegrator(integrator_config)
        self.history = odometry.history()
        self.odometry = OdometryInput(self.history, on_drop, on_warning)
        #: the WaitingScans newer than the odometry, oldest first
        self.waiting = OdometryWait(wait.wait_queue_size, "scan", on_drop, stamp_of=lambda queued: queued.stamp_ns,
                                    max_wait_ns=int(round(wait.max_wait * 1e9)), history=self.history,
                                    needed_of=lambda queued: queued.needed_ns)
        self.clock = StreamClock("scan")
        self.reported_no_point_time = False

    @property
    def newest_scan_ns(self) -> int | None:
        """The newest scan's stamp (None before the first, and after a restart without a scan of the new timeline)."""
        return self.clock.newest_ns

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        return {"scans_waiting": len(self.waiting), "odometry_samples": len(self.history),
                "buffered_scans": len(self.integrator)}

    def add_odometry(self, stamp_ns: int, T_odom_base: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """Add an odometry pose, then place the scans that were waiting for it."""
        result = self.odometry.add(stamp_ns, T_odom_base)
        if result.clock_jumped_back or result.clock_jumped_ahead:
            jump = "back" if result.clock_jumped_back else "ahead"
            self.on_warning("clock_jump", f"odometry clock jumped {jump} (bag loop / simulator reset / another "
                            "clock): integration restarted")
            self._restart(stamp_ns)
        return self._place_waiting()

    def _restart(self, new_timeline_ns: int) -> None:
        self.integrator = ScanIntegrator(self.integrator_config)
        self.waiting.keep_timeline(new_timeline_ns)
        self.clock.reset()
        for stamp_ns, *_ in self.waiting:  # the new timeline's scans: not out of order
            self.clock.observe(stamp_ns)

    def add_scan(self, stamp_ns: int, cloud_fp: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """Place a scan now, or queue it until odometry reaches its stamp."""
        jump = self.clock.admit(stamp_ns)
        if jump is not None:
            # The odometry of the old timeline could place this scan with a pose of then: only the new
            # timeline's samples (they may have come first) stay, and the buffer restarts.
            self.on_warning("clock_jump", f"scan clock jumped {jump}: integration restarts")
            self.history.keep_timeline(stamp_ns)
            self._restart(stamp_ns)
        self.clock.observe(stamp_ns)
        try:
            times = self.point_times(cloud_fp, stamp_ns)  # once per scan, before any pose: a wrong unit is refused as such
        except WeedsegError as err:
            self.on_drop(drop_reason(err), f"scan {stamp_ns}: {err}")
            return []
        needed_ns = stamp_ns if times is None or times.size == 0 else max(stamp_ns, int(times.max()))
        self.waiting.push(WaitingScan(stamp_ns, cloud_fp, times, needed_ns))
        return self._place_waiting()

    def _place_waiting(self) -> list[tuple[int, np.ndarray]]:
        """Integrate queued scans in stamp order until one must keep waiting for odometry."""
        return self.waiting.process(
            lambda queued: (queued.stamp_ns, self._integrate(queued.cloud, queued.stamp_ns, queued.times)))

    def point_times(self, cloud: np.ndarray, stamp_ns: int) -> np.ndarray | None:
        """The scan's per-point stamps (int64 ns) per ``point_time_field``, or None: placed at its stamp.

        With ``auto`` and none of the known fields, the first such scan is reported (``no_point_time``, once);
        times in an impossible unit raise :class:`InputRejected` (``point_time_units``, see
        :func:`~weedseg_ros.core.integrator.resolve_point_stamps`).
        """
        wait = self.wait
        if not wait.point_time_field:
            return None
        times, _ = resolve_point_stamps(cloud, stamp_ns, int(round(wait.point_time_span * 1e9)),
                                        field=wait.point_time_field, unit=wait.point_time_unit,
                                        relative=wait.point_time_relative)
        if times is None and not self.reported_no_point_time:
            self.reported_no_point_time = True
            looked_for = ", ".join(f"'{name}'" for name, _ in KNOWN_POINT_TIME_FIELDS)
            self.on_warning("no_point_time",
                            f"scan {stamp_ns} has none of the per-point time fields {looked_for} (fields: "
                            f"{list(cloud.dtype.names or ())}): scans are placed at their header stamp, without motion "
                            "compensation during the sweep; name the field in point_time_field (with point_time_unit "
                            "and point_time_relative), or set it to '' to say so; reported once")
        return times

    def _integrate(self, cloud: np.ndarray, stamp_ns: int, times: np.ndarray | None) -> np.ndarray:
        """Place one scan with the pose at its stamp (per point at ``times``, see :meth:`point_times`)."""
        T_odom_fp = self.history.at(stamp_ns)
        if times is None:
            integrated = self.integrator.add(cloud, stamp_ns, T_odom_fp)
        else:
            integrated = self.integrator.add(cloud, stamp_ns, T_odom_fp, times, self.history)
        if self.integrator.last_report.layout_changed:
            self.on_warning("layout_changed", f"scan {stamp_ns} has other fields than the buffered scans: buffer restarted")
        return integrated
