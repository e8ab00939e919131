"""The graph's processing stages: everything a node does between decoding a message and publishing.

A node (``weedseg_ros/nodes``) only converts messages, calls a stage and publishes what it returns; the
offline runner (``weedseg_ros/tools/runner.py``) feeds the same stages from a recording in timestamp
order.  So waiting for odometry, approximate-time matching, clock-jump handling, the camera pose at the
image stamp and the classified cloud are written once, and offline results equal online ones.

Stages never see ROS messages.  Inputs that a stage may hold for a while (a cloud waiting for odometry, an
image waiting for its cloud) are passed as opaque ``item`` objects with a ``decode`` callable given at
construction, so a node can hold the message and decode it only when it is used.  Inputs a stage refuses
raise :class:`~weedseg_ros.errors.InputRejected` (or another :class:`~weedseg_ros.errors.WeedsegError`);
inputs it discards later are reported through ``on_drop(reason, detail)``, warnings through
``on_warning(reason, text)`` (reason: a short counter name such as ``clock_jump``), and inputs left unused by
design (an image the approximate-time policy passed over for a better one) through ``on_unmatched``.
"""

from __future__ import annotations

import bisect
import dataclasses
from collections import deque
from typing import Any, Callable, Sequence

import numpy as np

from weedseg_ros import graph
from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.core.cloud import drop_fields, require_xyz, visible_mask, with_fields, xyz
from weedseg_ros.core.colour import pack_rgb_float, unpack_rgb
from weedseg_ros.core.colourise import Colouriser, ColouriserConfig
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.features import TEXTURE_GROUPS, FeatureExtractor, features_from_cloud
from weedseg_ros.core.ground import GroundEstimate, PoseCorrector
from weedseg_ros.core.integrator import (
    AUTO_POINT_TIME,
    KNOWN_POINT_TIME_FIELDS,
    IntegratorConfig,
    ScanIntegrator,
    resolve_point_stamps,
)
from weedseg_ros.core.labels import CLASS_COLOURS, NO_LABEL
from weedseg_ros.core.model_file import TrainedModel
from weedseg_ros.core.point_state import (
    N_OBS_FIELD,
    LabelFusion,
    ObservationConfig,
    ObservationTracker,
    SeenPoints,
    lookup_ids,
    pixel_margin,
    point_ids,
)
from weedseg_ros.core.clock import CLOCK_JUMP_AHEAD_NS, CLOCK_JUMP_NS, StreamClock, clock_jump, same_timeline  # noqa: F401 - re-exported
from weedseg_ros.core.odometry import (
    REASON_EMPTY,
    REASON_GAP,
    REASON_NEWER,
    REASON_OLDER,
    PoseAddResult,
    PoseHistory,
)
from weedseg_ros.core.smoothing import SmoothingConfig, smooth_labels
from weedseg_ros.core.sync import DROP_SUPERSEDED, ApproximateTimePolicy
from weedseg_ros.core.transforms import (
    interpolate_transform,
    invert_transform,
    planar_transform,
    rotation_angle,
    yaw_from_rotation,
)
from weedseg_ros.errors import ConfigError, InputRejected, MessageFormatError, PoseUnavailableError, WeedsegError

__all__ = [
    "CLOCK_JUMP_NS",
    "CLOCK_JUMP_AHEAD_NS",
    "OdometryConfig",
    "IntegrationWaitConfig",
    "SyncConfig",
    "ColourisationWaitConfig",
    "IMAGE_TRANSPORTS",
    "ImageInputConfig",
    "image_topic",
    "ClassificationConfig",
    "ExactStampPairs",
    "PoseStage",
    "IntegrationStage",
    "ColouredFrame",
    "ColourisationStage",
    "ClassificationStage",
    "FeatureStage",
    "class_colour_table",
    "draw_overlay",
    "drop_reason",
]


DropCallback = Callable[[str, str], None]
WarningCallback = Callable[[str, str], None]


def _ignore_drop(reason: str, detail: str) -> None:
    """Default ``on_drop``: nothing (callers that care pass their own)."""


def _ignore_warning(reason: str, text: str) -> None:
    """Default ``on_warning``."""


_POSE_REASONS = {
    REASON_EMPTY: "no_odometry",
    REASON_OLDER: "pose_older_than_history",
    REASON_GAP: "pose_gap",
    REASON_NEWER: "pose_newer_than_history",
}


def _pose_reason(err: PoseUnavailableError) -> str:
    return _POSE_REASONS.get(getattr(err, "reason", ""), "pose_unavailable")


def _can_wait(err: PoseUnavailableError) -> bool:
    """Odometry may still arrive for this stamp (newer than the history, or no odometry yet)."""
    return bool(getattr(err, "retry_later", False)) or getattr(err, "reason", "") == REASON_EMPTY


def _process_waiting(waiting: deque, process: Callable[[Any], Any], wait_queue_size: int, on_drop: DropCallback, *,
                     describe: Callable[[Any], str], pose_context: str = "") -> list:
    """Results of ``process`` on the queue's items, in order, until one must keep waiting for odometry.

    The head stays queued (and the rest behind it) while odometry may still arrive for it and waiting is
    allowed; an item whose pose will never come, or that fails otherwise, is dropped and counted by reason.
    """
    results = []
    while waiting:
        queued = waiting[0]
        try:
            result = process(queued)
        except PoseUnavailableError as err:
            if _can_wait(err) and wait_queue_size > 0:
                break
            waiting.popleft()
            on_drop(_pose_reason(err), f"{describe(queued)}: {pose_context}{err}")
            continue
        except WeedsegError as err:
            waiting.popleft()
            on_drop(drop_reason(err), f"{describe(queued)}: {err}")
            continue
        except Exception:
            waiting.popleft()  # a bug: the caller reports it once; the items behind must not stall on it
            raise
        waiting.popleft()
        results.append(result)
    return results


def _discard_waiting(waiting: deque, on_drop: DropCallback, describe: Callable[[Any], str],
                     stamp_of: Callable[[Any], int], new_timeline_ns: int) -> None:
    """After a clock jump to ``new_timeline_ns``, drop the queued items of the old timeline, each counted; those
    of the new one (:func:`~weedseg_ros.core.clock.same_timeline`: they may have arrived first) stay."""
    kept = [item for item in waiting if same_timeline(new_timeline_ns, stamp_of(item))]
    for item in waiting:
        if not same_timeline(new_timeline_ns, stamp_of(item)):
            on_drop("clock_jumped", f"{describe(item)} waiting for odometry discarded after a clock jump")
    waiting.clear()
    waiting.extend(kept)


#: Odometry tilted more than this [rad] or off the datum by more than this [m] is reported as not planar.
_PLANAR_TILT, _PLANAR_Z = 1e-3, 0.01


class _OdometryInput:
    """A stage's odometry intake: planar projection (reported once), then its :class:`PoseHistory`.

    Levelled scans are in base_footprint, so a 6-DoF odometry (an EKF fusing an IMU in 3-D mode) would tilt
    them a second time: only its x, y and yaw are used (``T_odom_footprint``), and the first tilted or lifted
    pose is reported (``odometry_not_planar``, once: it is a property of the odometry source, not of a
    message).  ``planar = False`` keeps full 6-DoF poses (the true-pose oracle of the error budget, which
    bypasses the ground correction).  A glitched stamp the history reveals is counted as a drop; a step
    beyond ``odometry.jump_translation`` / ``jump_rotation`` is reported (``odometry_jump``) by every stage.
    """

    def __init__(self, history: PoseHistory, on_drop: DropCallback, on_warning: WarningCallback) -> None:
        self.history = history
        self.on_drop = on_drop
        self.on_warning = on_warning
        self.planar = True
        self.reported_not_planar = False

    def add(self, stamp_ns: int, T_odom_base: np.ndarray) -> PoseAddResult:
        T = np.asarray(T_odom_base, dtype=np.float64)
        if self.planar:
            tilt = float(np.arccos(np.clip(T[2, 2], -1.0, 1.0)))
            if (tilt > _PLANAR_TILT or abs(float(T[2, 3])) > _PLANAR_Z) and not self.reported_not_planar:
                self.reported_not_planar = True
                self.on_warning("odometry_not_planar",
                                f"odometry {stamp_ns} is tilted {np.degrees(tilt):.2f} deg / z {T[2, 3]:.3f} m: using "
                                "x, y, yaw only (roll, pitch and z come from the pose corrector); reported once")
            T = planar_transform(T[0, 3], T[1, 3], float(yaw_from_rotation(T[:3, :3])))
        result = self.history.add(stamp_ns, T)
        if result.glitch_discarded_ns is not None:
            self.on_drop("odometry_stamp_glitch",
                         f"odometry {result.glitch_discarded_ns} lay far after its neighbours (clock fault): removed")
        if result.odometry_jump:
            self.on_warning("odometry_jump", f"odometry jump of {result.step_translation:.2f} m / {result.step_rotation:.2f} rad")
        return result


def drop_reason(error: BaseException) -> str:
    """The diagnostics counter name for a refused input (the most specific error class wins)."""
    from weedseg_ros import errors

    if isinstance(error, InputRejected):
        return error.reason
    if isinstance(error, PoseUnavailableError):
        return _pose_reason(error)
    for cls, reason in (
        (errors.StampError, "bad_stamp"),
        (errors.PointCloudFormatError, "malformed_cloud"),
        (errors.ImageFormatError, "malformed_image"),
        (errors.CameraInfoError, "bad_camera_info"),
        (errors.LaserScanFormatError, "malformed_scan"),
        (errors.TransformError, "bad_transform"),
        (errors.MessageFormatError, "malformed_message"),
        (errors.EstimationError, "estimation_failed"),
        (errors.ModelFileError, "model_mismatch"),
        (errors.ConfigError, "bad_config"),
    ):
        if isinstance(error, cls):
            return reason
    return "rejected"


# -- configuration -------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class OdometryConfig:
    """The odometry history of a stage (parameters ``odometry.*``, passed to :class:`PoseHistory`)."""

    max_age: float = param(10.0, "how long odometry poses are kept [s]", min=0.1, max=3600.0)
    max_gap: float = param(0.5, "never interpolate between poses further apart than this [s] (0: no limit)", min=0.0, max=3600.0)
    max_extrapolation: float = param(0.0, "extrapolate this far beyond the newest/oldest pose [s]", min=0.0, max=1.0)
    jump_translation: float = param(0.5, "a step between two poses larger than this is reported as a jump [m] (0: off)", min=0.0, max=1000.0)
    jump_rotation: float = param(0.5, "a rotation step larger than this is reported as a jump [rad] (0: off)", min=0.0, max=7.0)

    def __post_init__(self) -> None:
        validate(self)

    def history(self) -> PoseHistory:
        """A new, empty :class:`PoseHistory` with these settings (stamps in int nanoseconds)."""
        return PoseHistory(
            max_age_ns=int(round(self.max_age * 1e9)),
            max_gap_ns=int(round(self.max_gap * 1e9)),
            max_extrapolation_ns=int(round(self.max_extrapolation * 1e9)),
            jump_translation=self.jump_translation,
            jump_rotation=self.jump_rotation,
        )


@dataclasses.dataclass(frozen=True)
class IntegrationWaitConfig:
    """How the scan integrator waits for odometry, and per-point motion compensation."""

    wait_queue_size: int = param(10, "scans newer than the odometry that may wait for it", min=0, max=1000)
    max_wait: float = param(1.0, "a waiting scan is dropped once a scan this much newer arrived [s]", min=0.0, max=60.0)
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
        "dropped as point_time_units [s]; above the sweep period of the lidar", min=0.001, max=60.0)

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass(frozen=True)
class SyncConfig:
    """Approximate-time matching of cloud, image and camera info (parameters ``sync.*``)."""

    queue_size: int = param(10, "messages kept per input while looking for the best set", min=1, max=1000)
    max_interval: float = param(0.2, "largest stamp spread of a matched set [s] (0: no limit)", min=0.0, max=60.0)
    age_penalty: float = param(0.1, "penalty per second of lateness of a later candidate set", min=0.0, max=100.0)
    lower_bounds: tuple[float, ...] = param(
        (0.04, 0.01, 0.01), "least time between two messages of the cloud, image, camera info inputs [s] (1 / the "
        "highest rate each can have: the defaults hold for lidars up to 25 Hz and cameras up to 100 Hz); with them a "
        "set is sent as soon as no later message can beat it, with 0 it waits for the next message of every input "
        "(one sensor period of latency)", min=0.0, max=60.0
    )

    def __post_init__(self) -> None:
        validate(self)
        if len(self.lower_bounds) != 3:
            raise ConfigError("SyncConfig.lower_bounds needs 3 values (cloud, image, camera info)")


IMAGE_TRANSPORTS = ("raw", "compressed")


@dataclasses.dataclass(frozen=True)
class ImageInputConfig:
    """How camera images arrive: raw sensor_msgs/Image, or CompressedImage (JPEG/PNG) on ``<image>/compressed``."""

    image_transport: str = param(
        "raw", "camera images as raw Image on the image topic, or 'compressed' (CompressedImage, JPEG or PNG) on "
        "<image topic>/compressed, as image_transport publishes and many bags record them",
        choices=IMAGE_TRANSPORTS)

    def __post_init__(self) -> None:
        validate(self)


def image_topic(base_topic: str, config: ImageInputConfig) -> str:
    """The topic the images come on: ``base_topic`` itself (raw) or image_transport's ``<base_topic>/compressed``."""
    return base_topic if config.image_transport == "raw" else f"{base_topic}/{config.image_transport}"


@dataclasses.dataclass(frozen=True)
class ColourisationWaitConfig:
    """How many matched sets may wait for odometry at their image stamp, and the ground correction's timing."""

    wait_queue_size: int = param(5, "matched sets whose image is newer than the odometry that may wait", min=0, max=100)
    ground_time_offset: float = param(
        0.05, "a scan's ground correction is taken to hold this long after the scan stamp [s]: a plane fit over a "
        "whole 3-D lidar sweep describes the middle of the sweep (half the sweep period, 0.05 for a 10 Hz VLP-16; "
        "about 0 for a line scan); the camera's correction is interpolated between the two nearest ones",
        min=0.0, max=1.0)
    ground_history_size: int = param(
        20, "ground corrections kept to interpolate the one at an image stamp (the set waits for its next cloud, "
        "so the newest correction is usually of a scan after the image)", min=1, max=1000)

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass(frozen=True)
class ClassificationConfig:
    """What the classified cloud holds."""

    colour_mode: str = param("class", "rgb of the classified cloud: 'class' colours or the 'original' colour", choices=("class", "original"))
    unknown_below: float = param(0.0, "predictions less confident than this become UNKNOWN", min=0.0, max=1.0)
    keep_features: bool = param(False, f"keep the feature fields in {graph.absolute('classified')}")
    overlay_radius: int = param(1, "half-width of the square drawn per point in the overlay [px]", min=0, max=20)

    def __post_init__(self) -> None:
        validate(self)


# -- exact-stamp pairing ----------------------------------------------------------------------------------------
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


# -- stage 1: pose correction -------------------------------------------------------------------------------
class PoseStage:
    """:class:`PoseCorrector` over a stream of scans: refuses disorder, resets on a clock jump either way
    (:mod:`weedseg_ros.core.clock`)."""

    def __init__(self, corrector: PoseCorrector, *, on_drop: DropCallback = _ignore_drop,
                 on_warning: WarningCallback = _ignore_warning) -> None:
        self.corrector = corrector
        self.on_drop = on_drop
        self.on_warning = on_warning
        self.newest_scan_ns: int | None = None

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        return {"imu_samples": len(self.corrector._imu)}

    def process(self, cloud: np.ndarray, stamp_ns: int) -> tuple[np.ndarray, GroundEstimate]:
        """The levelled scan (base_footprint) and the ground estimate used for it."""
        jump = clock_jump(self.newest_scan_ns, stamp_ns)
        if jump is None and self.newest_scan_ns is not None and stamp_ns <= self.newest_scan_ns:
            raise InputRejected("out_of_order", f"scan stamp {stamp_ns} is not newer than the previous {self.newest_scan_ns}")
        if cloud.size == 0:
            raise MessageFormatError("scan holds no points")
        require_xyz(cloud)
        if jump is not None:
            self.on_warning("clock_jump", f"scan clock jumped {jump} (bag loop / simulator reset / another clock): "
                            "ground estimate reset")
            self.corrector.reset(clear_imu=False)  # the IMU buffer restarts on its own clock jump
        levelled, estimate = self.corrector.process(cloud, stamp_ns)
        self.newest_scan_ns = stamp_ns  # only a scan that was processed: a malformed one does not block its stamp
        if self.corrector.last_range_layout == "unordered":
            self.on_warning("range_smoothing_skipped", "flat 3-D scan without a 'ring' field: its scan lines are "
                            "unknown, ranges not smoothed (organize the cloud or set range_smoothing_window 0)")
        if not estimate.accepted:  # the scan is still levelled and published (with the last good estimate)
            self.on_warning(f"ground_{estimate.reason.replace(' ', '_')}",
                            f"ground estimate of scan {stamp_ns} rejected ({estimate.detail}); using the last good one")
        return levelled, estimate


# -- stage 2: scan integration ----------------------------------------------------------------------------------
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
                 *, on_drop: DropCallback = _ignore_drop, on_warning: WarningCallback = _ignore_warning) -> None:
        self.integrator_config = integrator_config
        self.wait = wait
        self.on_drop = on_drop
        self.on_warning = on_warning
        self.integrator = ScanIntegrator(integrator_config)
        self.history = odometry.history()
        self.odometry = _OdometryInput(self.history, on_drop, on_warning)
        self.waiting: deque[tuple[int, np.ndarray]] = deque()
        self.newest_scan_ns: int | None = None
        self.reported_no_point_time = False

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
        waiting = [queued[0] for queued in self.waiting if same_timeline(new_timeline_ns, queued[0])]
        self.newest_scan_ns = waiting[-1] if waiting else None  # the new timeline's scans: not out of order
        _discard_waiting(self.waiting, self.on_drop, self._describe, lambda queued: queued[0], new_timeline_ns)

    def add_scan(self, stamp_ns: int, cloud_fp: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """Place a scan now, or queue it until odometry reaches its stamp."""
        jump = clock_jump(self.newest_scan_ns, stamp_ns)
        if jump is not None:
            # The odometry of the old timeline could place this scan with a pose of then: only the new
            # timeline's samples (they may have come first) stay, and the buffer restarts.
            self.on_warning("clock_jump", f"scan clock jumped {jump}: integration restarts")
            self.history.keep_timeline(stamp_ns)
            self._restart(stamp_ns)
        elif self.newest_scan_ns is not None and stamp_ns <= self.newest_scan_ns:
            raise InputRejected("out_of_order", f"scan stamp {stamp_ns} is not newer than the previous {self.newest_scan_ns}")
        self.newest_scan_ns = stamp_ns
        self.waiting.append((stamp_ns, cloud_fp))
        max_wait_ns = int(round(self.wait.max_wait * 1e9))
        while self.waiting and stamp_ns - self.waiting[0][0] > max_wait_ns:
            old_stamp, _ = self.waiting.popleft()
            self.on_drop("odometry_wait_timeout", f"scan {old_stamp} waited {self.wait.max_wait} s for odometry")
        while len(self.waiting) > max(self.wait.wait_queue_size, 1):
            old_stamp, _ = self.waiting.popleft()
            self.on_drop("odometry_wait_overflow",
                         f"scan {old_stamp} dropped: more than {self.wait.wait_queue_size} scans wait for odometry")
        return self._place_waiting()

    def _place_waiting(self) -> list[tuple[int, np.ndarray]]:
        """Integrate queued scans in stamp order until one must keep waiting for odometry."""
        return _process_waiting(
            self.waiting, lambda queued: (queued[0], self._integrate(queued[1], queued[0])),
            self.wait.wait_queue_size, self.on_drop, describe=self._describe,
        )

    @staticmethod
    def _describe(queued: tuple[int, np.ndarray]) -> str:
        return f"scan {queued[0]}"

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

    def _integrate(self, cloud: np.ndarray, stamp_ns: int) -> np.ndarray:
        """Place one scan with the pose at its stamp (per point with ``point_time_field``)."""
        times = self.point_times(cloud, stamp_ns)  # before the pose: a scan in a wrong unit is refused as such
        T_odom_fp = self.history.at(stamp_ns)
        if times is None:
            integrated = self.integrator.add(cloud, stamp_ns, T_odom_fp)
        else:
            integrated = self.integrator.add(cloud, stamp_ns, T_odom_fp, times, self.history)
        if self.integrator.last_report.layout_changed:
            self.on_warning("layout_changed", f"scan {stamp_ns} has other fields than the buffered scans: buffer restarted")
        return integrated


# -- stage 3: colourisation ----------------------------------------------------------------------------------
CLOUD, IMAGE, INFO = 0, 1, 2
#: A CameraInfo R further than this [deg] from identity is a rectification the raw projection would ignore.
_RECTIFICATION_TOLERANCE_DEG = 0.01
_INPUT_NAMES = ("cloud", "image", "camera info")


@dataclasses.dataclass(frozen=True)
class ColouredFrame:
    """A coloured cloud with the image it was coloured from (``image_item``: the caller's opaque image)."""

    stamp_ns: int
    cloud: np.ndarray
    rgb_image: np.ndarray
    image_item: Any
    image_stamp_ns: int
    T_cam_odom: np.ndarray


class ColourisationStage:
    """Approximate-time matching of cloud, image and camera info, then colourisation at the image stamp.

    The camera pose at the image stamp: ``T_cam_odom = inv(T_odom_base(t_img) @ T_base_cam)`` with
    ``T_odom_base(t_img) = T_odom_footprint(t_img) @ T_footprint_base(t_img)`` -- odometry (x, y, yaw)
    interpolated at the image stamp, composed with the ground correction at the image stamp -- and
    ``T_base_cam`` the calibration.  Ground corrections are kept by scan stamp; each is taken to hold at
    ``stamp + ground_time_offset`` (a sweep's plane fit describes the middle of the sweep) and the one at
    the image stamp is interpolated between the two nearest (held beyond the newest / before the oldest).
    Not simply the newest: approximate-time matching completes a set only once the next cloud has arrived,
    so the newest correction is then of a scan that started after the image.  A matched set whose image
    is newer than the odometry waits (``wait_queue_size``) for it.

    With ``drop_invalid`` the coloured cloud keeps the points this image sees and, by ``point_id``, those an
    earlier image saw (:class:`~weedseg_ros.core.point_state.SeenPoints`), with this image's ``visible`` flag:
    what the camera has seen of the buffer, so the classified cloud keeps a point's label after it left the
    image.

    Items are opaque; ``decode_cloud(item) -> structured array`` and ``decode_image(item) -> (rgb, width,
    height)`` turn them into arrays when a set is used.  Camera infos are decoded on arrival
    (``decode_camera(item) -> PinholeCamera``) and images checked on arrival (``check_image(item)``, raising
    like ``decode_image``), so a bad one is refused before matching and cannot take a good cloud down with it.
    """

    def __init__(self, colouriser_config: ColouriserConfig, sync: SyncConfig, odometry: OdometryConfig,
                 wait: ColourisationWaitConfig, T_base_cam: np.ndarray, *,
                 decode_cloud: Callable[[Any], np.ndarray], decode_image: Callable[[Any], tuple[np.ndarray, int, int]],
                 decode_camera: Callable[[Any], PinholeCamera], check_image: Callable[[Any], None] | None = None,
                 on_drop: DropCallback = _ignore_drop, on_warning: WarningCallback = _ignore_warning,
                 on_unmatched: DropCallback = _ignore_drop) -> None:
        self.colouriser = Colouriser(colouriser_config)
        self.seen = SeenPoints()
        self.sync = sync
        self.wait = wait
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        self.decode_cloud = decode_cloud
        self.decode_image = decode_image
        self.decode_camera = decode_camera
        self.check_image = check_image
        self.on_drop = on_drop
        self.on_warning = on_warning
        self.on_unmatched = on_unmatched
        self.history = odometry.history()
        self.odometry = _OdometryInput(self.history, on_drop, on_warning)
        self.grounds: deque[tuple[int, np.ndarray]] = deque(maxlen=max(int(wait.ground_history_size), 1))
        self.policy = self._new_policy()
        self.clocks = [StreamClock(), StreamClock(), StreamClock()]
        self.waiting: deque[tuple[tuple[int, Any], tuple[int, Any], tuple[int, Any]]] = deque()
        self.reported_rectification = False

    def _new_policy(self) -> ApproximateTimePolicy:
        cfg = self.sync
        return ApproximateTimePolicy(
            3,
            cfg.queue_size,
            max_interval_ns=int(round(cfg.max_interval * 1e9)) if cfg.max_interval > 0 else None,
            age_penalty=cfg.age_penalty,
            lower_bounds_ns=[int(round(b * 1e9)) for b in cfg.lower_bounds],
            on_drop=self._on_sync_drop,
        )

    def _on_sync_drop(self, index: int, stamp_ns: int, item: Any, reason: str) -> None:
        # 'superseded' is the policy working as designed (inputs at different rates); the rest lose data.
        report = self.on_unmatched if reason == DROP_SUPERSEDED else self.on_drop
        report(f"sync_{reason}", f"{_INPUT_NAMES[index]} {stamp_ns} not matched ({reason})")

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        queued = self.policy.stats["queued"]
        return {"sets_waiting": len(self.waiting), "odometry_samples": len(self.history), "grounds": len(self.grounds),
                **{f"sync_{name.replace(' ', '_')}": int(n) for name, n in zip(_INPUT_NAMES, queued)},
                "seen_points": len(self.seen)}

    # -- inputs ---------------------------------------------------------------------------------------------
    def add_odometry(self, stamp_ns: int, T_odom_base: np.ndarray) -> list[ColouredFrame]:
        result = self.odometry.add(stamp_ns, T_odom_base)
        if result.clock_jumped_back or result.clock_jumped_ahead:
            self.on_warning("clock_jump", "odometry clock jumped: waiting sets of the old timeline discarded")
            _discard_waiting(self.waiting, self.on_drop, self._describe, self._stamp_of, stamp_ns)
        return self._colourise_waiting()

    @property
    def T_footprint_base(self) -> np.ndarray | None:
        """The newest ground correction (None before the first)."""
        return self.grounds[-1][1] if self.grounds else None

    def add_ground(self, stamp_ns: int, T_footprint_base: np.ndarray) -> None:
        """A scan's pose correction (base_footprint -> base_link) from the pose corrector, by scan stamp.

        Corrections arrive in stamp order; a clock jump either way (:mod:`weedseg_ros.core.clock`) restarts the
        history, another older stamp is ignored (late); an equal one replaces it.
        """
        T = np.asarray(T_footprint_base, dtype=np.float64)
        if self.grounds:
            newest = self.grounds[-1][0]
            if clock_jump(newest, stamp_ns) is not None:
                self.grounds.clear()
            elif stamp_ns == newest:
                self.grounds.pop()
            elif stamp_ns < newest:
                return
        self.grounds.append((int(stamp_ns), T))

    def ground_at(self, stamp_ns: int) -> np.ndarray:
        """``T_footprint_base`` at ``stamp_ns``: interpolated between the corrections around it (see the class)."""
        if not self.grounds:
            raise InputRejected("no_ground_pose", "no ground pose yet: the camera height is unknown")
        offset = int(round(self.wait.ground_time_offset * 1e9))
        query = int(stamp_ns) - offset  # compare with the scan stamps
        stamps = [s for s, _ in self.grounds]
        after = bisect.bisect_right(stamps, query)
        if after == 0:
            return self.grounds[0][1]
        if after == len(stamps):
            return self.grounds[-1][1]
        (s0, T0), (s1, T1) = self.grounds[after - 1], self.grounds[after]
        return interpolate_transform(T0, T1, (query - s0) / (s1 - s0))

    def add_cloud(self, stamp_ns: int, item: Any) -> list[ColouredFrame]:
        return self._add(CLOUD, stamp_ns, item)

    def add_image(self, stamp_ns: int, item: Any) -> list[ColouredFrame]:
        if self.check_image is not None:
            self.check_image(item)
        return self._add(IMAGE, stamp_ns, item)

    def add_camera_info(self, stamp_ns: int, item: Any) -> list[ColouredFrame]:
        camera = self.decode_camera(item)
        self._check_rectification(camera)
        return self._add(INFO, stamp_ns, camera)

    def _check_rectification(self, camera: PinholeCamera) -> None:
        """A camera with a rectification R (stereo, KITTI) while ``rectified`` is false: said once
        (``camera_rectification_ignored``): the raw projection uses K and D only, so an extrinsic of the rectified
        camera (KITTI's) or rectified images land the points off by R."""
        if self.colouriser.config.rectified or self.reported_rectification:
            return
        angle = float(np.degrees(rotation_angle(camera.R)))
        if angle > _RECTIFICATION_TOLERANCE_DEG:
            self.reported_rectification = True
            self.on_warning("camera_rectification_ignored",
                            f"camera info has a rectification R {angle:.2f} deg from identity, but the colouriser's "
                            "parameter rectified is false: points are projected into the raw image with K and D and R "
                            "is not used; if the images are rectified (image_rect) or camera_to_base is the rectified "
                            "camera's pose (KITTI), set rectified: true; reported once")

    def _add(self, index: int, stamp_ns: int, item: Any) -> list[ColouredFrame]:
        jump = self.clocks[index].jump(stamp_ns)
        if jump is not None:
            self.on_warning("clock_jump", f"{_INPUT_NAMES[index]} clock jumped {jump}: synchroniser reset")
            self.policy.reset()
            for clock in self.clocks:  # the new timeline starts here (an old maximum would make every later stamp a jump)
                clock.reset()
            self.history.keep_timeline(stamp_ns)  # the old timeline's odometry must not give a pose of the new one
            self.seen.reset()  # the integrator restarted: its point ids start again
            _discard_waiting(self.waiting, self.on_drop, self._describe, self._stamp_of, stamp_ns)
        self.clocks[index].observe(stamp_ns)
        for matched in self.policy.add(index, stamp_ns, (stamp_ns, item)):
            self.waiting.append(matched)
            while len(self.waiting) > max(self.wait.wait_queue_size, 1):
                (cloud_ns, _), _, _ = self.waiting.popleft()
                self.on_drop("odometry_wait_overflow", f"cloud {cloud_ns} waited too long for odometry")
        return self._colourise_waiting()

    # -- processing -------------------------------------------------------------------------------------------
    def _colourise_waiting(self) -> list[ColouredFrame]:
        """Colour matched sets in order until one must wait for odometry at its image stamp."""
        return _process_waiting(
            self.waiting, lambda matched: self._colourise(*matched), self.wait.wait_queue_size, self.on_drop,
            describe=self._describe, pose_context="no camera pose at the image stamp: ",
        )

    @staticmethod
    def _describe(matched: tuple[tuple[int, Any], ...]) -> str:
        return f"cloud {matched[CLOUD][0]}"

    @staticmethod
    def _stamp_of(matched: tuple[tuple[int, Any], ...]) -> int:
        return matched[IMAGE][0]  # the stamp its camera pose is wanted at

    def camera_pose(self, image_ns: int) -> np.ndarray:
        """``T_cam_odom`` at the image stamp; :class:`PoseUnavailableError` / :class:`InputRejected` if unknown."""
        T_footprint_base = self.ground_at(image_ns)
        T_odom_base = self.history.at(image_ns) @ T_footprint_base
        return invert_transform(T_odom_base @ self.T_base_cam)

    def _colourise(self, cloud_in: tuple[int, Any], image_in: tuple[int, Any], info_in: tuple[int, Any]) -> ColouredFrame:
        (cloud_ns, cloud_item), (image_ns, image_item), (_, camera) = cloud_in, image_in, info_in
        T_cam_odom = self.camera_pose(image_ns)
        rgb, width, height = self.decode_image(image_item)
        if camera.image_size != (width, height):
            raise InputRejected(
                "camera_info_size_mismatch",
                f"camera info describes a {camera.image_size[0]}x{camera.image_size[1]} image, the image is {width}x{height}",
            )
        cloud = self.decode_cloud(cloud_item)
        ids = point_ids(cloud) if self.colouriser.config.drop_invalid else None
        select = None if ids is None else (lambda visible: self.seen.update(ids, visible))
        coloured = self.colouriser.colourise(cloud, rgb, camera, T_cam_odom, select=select)
        return ColouredFrame(cloud_ns, coloured, rgb, image_item, image_ns, T_cam_odom)


# -- stage 4: features --------------------------------------------------------------------------------------
class FeatureStage:
    """Features of the points each coloured frame observes (:class:`ObservationTracker`, by ``point_id``).

    :meth:`process` returns the feature cloud: the observed rows of the coloured buffer, every field kept,
    plus the feature fields.  The k-NN neighbourhoods use the whole buffer, so each frame costs the points its
    image observes, not the buffer.  A frame this stage never sees (skipped while busy) observes nothing: its
    points are observed by the next frame that sees them.  A cloud without ``point_id`` is featured whole
    (every frame independent).  A clock jump of the frames either way (:mod:`weedseg_ros.core.clock`) resets
    the observations (``on_warning`` ``clock_jump``): the integrator restarted, and its point ids with it.
    """

    def __init__(self, extractor: FeatureExtractor, observation: ObservationConfig | None = None, *,
                 on_warning: WarningCallback = _ignore_warning) -> None:
        self.extractor = extractor
        self.observations = ObservationTracker(observation)
        self.on_warning = on_warning
        self.clock = StreamClock()

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        return {"observed_points": len(self.observations)}

    @property
    def needs_image(self) -> bool:
        """Whether :meth:`process` needs the frame's image: texture features or histogram-matched colour.
        Without one, a point's first visible view is the view it is observed by."""
        return bool(set(self.extractor.groups) & set(TEXTURE_GROUPS)) or self.extractor.matching_active

    def process(self, coloured: np.ndarray, rgb_image: np.ndarray | None, stamp_ns: int | None = None) -> np.ndarray:
        """The feature cloud of one coloured frame (flat when ``point_id`` is present); give ``rgb_image``
        exactly when :attr:`needs_image` (the view rule then measures the pixel margin)."""
        flat = coloured.reshape(-1)
        ids = point_ids(flat)
        if ids is None:
            return self.extractor.extract(coloured, rgb_image)
        if stamp_ns is not None and (jump := self.clock.observe(stamp_ns)) is not None:
            self.on_warning("clock_jump", f"coloured frames' clock jumped {jump}: observations reset")
            self.observations.reset()
        visible = visible_mask(flat)
        names = flat.dtype.names or ()
        if rgb_image is not None and "u" in names and "v" in names:
            height, width = np.asarray(rgb_image).shape[:2]
            margin = pixel_margin(flat["u"], flat["v"], visible, width, height)
        else:  # no image to measure a view by: the first visible view is the one
            margin = np.where(visible, np.float32(np.inf), np.float32(np.nan))
        rows = np.flatnonzero(self.observations.select(ids, margin))
        return self.extractor.extract(flat, rgb_image, rows=rows)


# -- stage 5: classification ---------------------------------------------------------------------------------
def class_colour_table() -> np.ndarray:
    """(256, 3) uint8 RGB per class code (unknown codes: the NO_LABEL colour)."""
    table = np.empty((256, 3), np.uint8)
    fallback = CLASS_COLOURS[NO_LABEL]
    table[:] = [(fallback >> 16) & 0xFF, (fallback >> 8) & 0xFF, fallback & 0xFF]
    for code, colour in CLASS_COLOURS.items():
        table[code] = [(colour >> 16) & 0xFF, (colour >> 8) & 0xFF, colour & 0xFF]
    return table


def draw_overlay(image: np.ndarray, u: np.ndarray, v: np.ndarray, visible: np.ndarray, labels: np.ndarray,
                 radius: int, colours: np.ndarray | None = None) -> np.ndarray:
    """``image`` with a (2r+1)-pixel square per visible point in its class colour (pixel centres at integers)."""
    colours_table = class_colour_table() if colours is None else colours
    out = np.array(image, copy=True)
    height, width = out.shape[:2]
    ok = np.asarray(visible, bool) & np.isfinite(u) & np.isfinite(v)
    cols = np.floor(u[ok] + 0.5).astype(np.int64)
    rows = np.floor(v[ok] + 0.5).astype(np.int64)
    point_colours = colours_table[labels[ok]]
    offsets = np.arange(-radius, radius + 1)
    square = offsets.size * offsets.size  # pixels per point (explicit: reshape(0, -1) is ambiguous)
    rows = (rows[:, None, None] + offsets[None, :, None]).repeat(offsets.size, axis=2).reshape(rows.size, square)
    cols = (cols[:, None, None] + offsets[None, None, :]).repeat(offsets.size, axis=1).reshape(cols.size, square)
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    point = np.nonzero(inside)[0]
    out[rows[inside], cols[inside]] = point_colours[point]
    return out


class ClassificationStage:
    """Labels a frame's observations with a trained model, fuses them per point, smooths the labels over the
    plants (``smoothing``) and builds the classified cloud and the overlay.

    :meth:`classify` takes the feature cloud (the rows the colouriser marked ``observed``, with their
    ``point_id`` and feature fields) and the frame's whole coloured buffer.  Each observation is classified
    once and added to :class:`~weedseg_ros.core.point_state.LabelFusion`; the classified cloud is the buffer,
    every point with its fused label, ``confidence`` and ``n_obs``.  A feature cloud without ``point_id``, or
    no buffer, is classified on its own (each frame independent; the classified cloud is the feature cloud).
    A clock jump of the frames either way (:mod:`weedseg_ros.core.clock`) resets the fusion (``on_warning``
    ``clock_jump``): the integrator restarted, and its point ids with it.
    """

    def __init__(self, model: TrainedModel, config: ClassificationConfig, smoothing: SmoothingConfig | None = None,
                 *, on_warning: WarningCallback = _ignore_warning) -> None:
        self.model = model
        self.config = config
        self.smoothing = smoothing if smoothing is not None else SmoothingConfig()
        self.feature_names = tuple(model.feature_names)
        self.colours = class_colour_table()
        self.fusion = LabelFusion()
        self.on_warning = on_warning
        self.clock = StreamClock()

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        return {"fused_points": len(self.fusion)}

    def _predict(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        names = features.dtype.names or ()
        missing = [n for n in self.feature_names if n not in names]
        if missing:
            raise InputRejected("missing_features", f"feature cloud lacks {len(missing)} model feature(s), e.g. {missing[:3]}")
        return self.model.classifier.predict(features_from_cloud(features.reshape(-1), self.feature_names),
                                             unknown_below=self.config.unknown_below)

    def classify(self, features: np.ndarray, buffer: np.ndarray | None = None,
                 stamp_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(classified_cloud, labels)``: x, y, z, ``rgb``, ``label`` UINT8, ``confidence`` FLOAT32, ``n_obs``
        UINT16 (fused path) + pass-through fields.

        The feature fields are dropped unless ``keep_features`` (fused path: the features of this frame's
        observations, NaN for the other points); an organized input stays organized.
        """
        labels, confidence = self._predict(features)
        observation_ids = point_ids(features)
        if buffer is None or observation_ids is None:
            out_shape, base = features.shape, features.reshape(-1)
            n_obs = None
            extra = {}
        else:
            self._check_clock(stamp_ns)
            buffer_ids = point_ids(buffer)
            if buffer_ids is None:
                raise InputRejected("no_point_ids", "the coloured cloud has no point_id field: observations cannot be fused")
            self.fusion.add(observation_ids, labels, confidence)
            labels, confidence, n_obs = self.fusion.fused(buffer_ids)
            out_shape, base = buffer.shape, buffer.reshape(-1)
            extra = self._observed_features(features, observation_ids, buffer_ids) if self.config.keep_features else {}
        flat = base
        names = flat.dtype.names or ()
        labels, confidence = smooth_labels(xyz(flat), labels, confidence, self.smoothing)
        if self.config.colour_mode == "original":
            if "rgb" not in names:
                raise InputRejected("no_rgb_field", "colour_mode 'original' needs an rgb field in the feature cloud")
            rgb = pack_rgb_float(unpack_rgb(flat["rgb"]))  # FLOAT32 0x00RRGGBB from any packed form (bits, not values)
        else:
            rgb = pack_rgb_float(self.colours[labels])
        base = flat if self.config.keep_features else drop_fields(flat, [n for n in self.feature_names if n in names])
        if "rgb" in (base.dtype.names or ()) and base.dtype["rgb"] != np.float32:
            base = drop_fields(base, ["rgb"])
        added = {"rgb": rgb, "label": labels.astype(np.uint8), "confidence": confidence.astype(np.float32)}
        if n_obs is not None:
            added[N_OBS_FIELD] = n_obs
        classified = with_fields(base, {**added, **extra})
        if len(out_shape) == 2:
            classified = classified.reshape(out_shape)
        return classified, labels

    def _check_clock(self, stamp_ns: int | None) -> None:
        if stamp_ns is not None and (jump := self.clock.observe(stamp_ns)) is not None:
            self.on_warning("clock_jump", f"classified frames' clock jumped {jump}: fused labels reset")
            self.fusion.reset()

    def _observed_features(self, features: np.ndarray, observation_ids: np.ndarray,
                           buffer_ids: np.ndarray) -> dict[str, np.ndarray]:
        """The observations' feature columns on the buffer's rows (NaN for points not observed now)."""
        order = np.argsort(observation_ids, kind="stable")
        found, position = lookup_ids(observation_ids[order], buffer_ids)
        flat = features.reshape(-1)
        out = {}
        for name in self.feature_names:
            column = np.full(buffer_ids.size, np.nan, np.float32)
            column[found] = np.asarray(flat[name], np.float32)[order[position[found]]]
            out[name] = column
        return out

    def overlay(self, classified: np.ndarray, rgb_image: np.ndarray) -> np.ndarray:
        """The camera image with the classified points drawn in class colours (needs ``u``, ``v``)."""
        flat = classified.reshape(-1)
        names = flat.dtype.names or ()
        if "u" not in names or "v" not in names:
            raise InputRejected("overlay_no_pixels", "classified cloud has no u, v fields: no overlay")
        visible = np.asarray(flat["visible"]) != 0 if "visible" in names else np.ones(flat.shape[0], bool)
        return draw_overlay(rgb_image, np.asarray(flat["u"], np.float64), np.asarray(flat["v"], np.float64),
                            visible, np.asarray(flat["label"]), self.config.overlay_radius, self.colours)
