"""Scan integrator: accumulate levelled scans in the odom frame around the robot (paper 000, section 2.2).

A line scanner sees one slice per scan, and a 3-D lidar's single scan is sparse on the ground, so consecutive
scans (already levelled into ``base_footprint`` by the pose corrector) are placed in ``odom`` with the
odometry pose and kept in a ring buffer.  :meth:`ScanIntegrator.integrated` returns the buffered points that
fall in a crop window around the *current* pose, concatenated, with every input field preserved plus a
per-point float32 field ``age`` (seconds from the point's stamp to the query stamp; negative for points
stamped after it, e.g. later in the current sweep) and a UINT32 ``point_id`` (given when the point is added,
counting up over every point the integrator takes; unique while the point lives in the buffer, so downstream
stages keep per-point state by it: ``core/point_state.py``).  Each scan is transformed to odom once, when added;
queries only evaluate vectorised crop masks (and skip whole scans whose bounding box misses the window).
Non-finite points are dropped when a scan is added; the output is always flat (N,).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from weedseg_ros.core import cloud as cloudlib
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.odometry import PoseHistory
from weedseg_ros.core.point_state import POINT_ID_FIELD
from weedseg_ros.core.transforms import check_transform, interpolate_points, invert_transform, rotation_angle
from weedseg_ros.errors import ConfigError, InputRejected, PointCloudFormatError, StampError

__all__ = ["IntegratorConfig", "ScanIntegrator", "AddReport", "voxel_representatives",
           "AUTO_POINT_TIME", "PointTimeFormat", "KNOWN_POINT_TIME_FIELDS", "resolve_point_stamps"]

AGE_FIELD = "age"
#: Fields the integrator writes itself (an input field of the same name is replaced).
_GENERATED_FIELDS = (AGE_FIELD, POINT_ID_FIELD)
# Voxel indices are packed into one int64 key, 21 bits per axis (+-2^20 voxels around the origin).
_VOXEL_BITS = 21
_VOXEL_LIMIT = 1 << (_VOXEL_BITS - 1)


@dataclasses.dataclass(frozen=True)
class IntegratorConfig:
    """Parameters of the scan integrator (the crop window is in base_footprint of the query pose)."""

    max_scans: int = param(10, "scans kept in the ring buffer (oldest evicted first)", min=1, max=100000)
    decay_time: float = param(0.0, "scans older than this w.r.t. the newest stamp are evicted (s, 0 = off)",
                              min=0.0, max=1e6)
    voxel_size: float = param(0.0, "edge of the downsampling voxel (m, 0 = off); newest point per voxel is kept",
                              min=0.0, max=100.0)
    min_move_distance: float = param(0.0, "add a scan only if moved this far since the last added one (m, 0 = off)",
                                     min=0.0, max=1000.0)
    min_move_angle: float = param(0.0, "or turned this much since the last added one (rad, 0 = off)", min=0.0,
                                  max=math.pi)
    x_min: float = param(-2.0, "crop window, base_footprint x minimum (m)", min=-1e4, max=1e4)
    x_max: float = param(6.0, "crop window, base_footprint x maximum (m)", min=-1e4, max=1e4)
    y_min: float = param(-3.0, "crop window, base_footprint y minimum (m)", min=-1e4, max=1e4)
    y_max: float = param(3.0, "crop window, base_footprint y maximum (m)", min=-1e4, max=1e4)
    crop_z: bool = param(False, "also crop by base_footprint z in [z_min, z_max]")
    z_min: float = param(-1.0, "crop window, base_footprint z minimum (m), used if crop_z", min=-1e4, max=1e4)
    z_max: float = param(3.0, "crop window, base_footprint z maximum (m), used if crop_z", min=-1e4, max=1e4)

    def __post_init__(self) -> None:
        validate(self)
        for low, high in (("x_min", "x_max"), ("y_min", "y_max"), ("z_min", "z_max")):
            if getattr(self, low) >= getattr(self, high):
                raise ConfigError(
                    f"IntegratorConfig.{low}={getattr(self, low)} must be below {high}={getattr(self, high)}")


@dataclasses.dataclass(frozen=True)
class AddReport:
    """What :meth:`ScanIntegrator.insert` did: ``added`` or skipped (``reason`` 'not moved', or 'empty': no
    finite point, so it takes no buffer slot), whether the buffer was ``cleared`` first (a backward clock jump,
    or ``layout_changed``: the scan's fields differ from the buffered scans'), how many scans were ``evicted``,
    and the buffer size."""

    added: bool
    reason: str
    cleared: bool
    evicted: int
    scans: int
    points: int
    layout_changed: bool = False


@dataclasses.dataclass(frozen=True, eq=False)
class _Scan:
    stamp_ns: int
    pose: np.ndarray  # T_odom_fp at stamp_ns
    points: np.ndarray  # (3, N) float64 in odom, one contiguous row per axis (fast crop masks)
    extras: np.ndarray  # (N,) void: the packed bytes of every field other than x, y, z, age
    point_stamps: np.ndarray | None  # (N,) int64 ns, or None = all at stamp_ns
    voxel_keys: np.ndarray | None  # (N,) int64 packed voxel index (only when voxel_size > 0)
    voxel_order: np.ndarray | None  # (N,) stable argsort of voxel_keys
    ids: np.ndarray  # (N,) uint32 point ids
    lower: np.ndarray  # (3,) bounding box in odom
    upper: np.ndarray

    @property
    def size(self) -> int:
        return self.points.shape[1]


def _as_stamp(value: object, what: str = "stamp_ns") -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < 0:
        raise StampError(f"{what}={value!r} must be a non-negative integer (ns)")
    return int(value)


#: ``point_time_field`` value that recognises the field of the known drivers (:data:`KNOWN_POINT_TIME_FIELDS`).
AUTO_POINT_TIME = "auto"


@dataclasses.dataclass(frozen=True)
class PointTimeFormat:
    """How a cloud's per-point time field reads: ``unit`` 's' or 'ns', ``relative`` to the scan stamp or absolute."""

    field: str
    unit: str
    relative: bool

    def describe(self) -> str:
        return f"{self.field!r} [{self.unit}, {'from the scan stamp' if self.relative else 'absolute'}]"


#: The per-point time fields of the supported drivers, in the order ``auto`` looks for them, with the drivers
#: that write them (README "Supported lidar drivers").  The unit, and relative or absolute, are read from the
#: field's type and magnitude (:func:`resolve_point_stamps`), so one name serves drivers that disagree on them.
KNOWN_POINT_TIME_FIELDS: tuple[tuple[str, str], ...] = (
    ("time", "velodyne_pointcloud: FLOAT32 s from the scan stamp; the line-scan conversion"),
    ("t", "ouster-ros: UINT32 ns from the scan start"),
    ("time_stamp", "nebula (Autoware PointXYZIRCAEDT): UINT32 ns from the cloud stamp"),
    ("timestamp", "livox_ros_driver2: FLOAT64 absolute ns; Hesai ROS 2.0: FLOAT64 absolute s"),
)

# Readings a field's type allows, most likely first: an integer field holds ns from the scan stamp (a
# UINT32 cannot hold absolute ns); a float field seconds from the scan stamp, or absolute seconds or ns.
_INTEGER_READINGS = (("ns", True),)
_FLOAT_READINGS = (("s", True), ("s", False), ("ns", False))


def _stamps(values: np.ndarray, unit: str, relative: bool, stamp_ns: int) -> np.ndarray:
    """``values`` read as ``unit`` from ``stamp_ns`` (``relative``) or from the epoch, as float64 ns."""
    scaled = values * 1e9 if unit == "s" else values
    return scaled + float(stamp_ns) if relative else scaled


def resolve_point_stamps(cloud: np.ndarray, stamp_ns: int, span_ns: int, *, field: str = AUTO_POINT_TIME,
                         unit: str = "s", relative: bool = True) -> tuple[np.ndarray | None, PointTimeFormat | None]:
    """Per-point absolute stamps (int64 ns, one per point of the flattened ``cloud``) and how they were read.

    ``field`` ``auto`` takes the first of :data:`KNOWN_POINT_TIME_FIELDS` the cloud has and reads it the way its
    type allows (integers: ns from the stamp; floats: s from the stamp, absolute s or absolute ns) that puts every
    point within ``span_ns`` of the scan stamp ``stamp_ns`` (relative times beyond a sweep, or absolute ones far
    from the header, fit none; of several, the one nearest the stamp); a cloud with none of the fields gives
    ``(None, None)``: the caller places it at its stamp.  A named ``field`` is read with ``unit`` and
    ``relative`` as given (:class:`PointCloudFormatError` if the cloud lacks it).  Times that fit no reading, or
    the given one, raise :class:`InputRejected` ``point_time_units``; non-finite ones ``point_time_invalid``.
    """
    stamp = _as_stamp(stamp_ns)
    names = cloud.dtype.names or ()
    if field == AUTO_POINT_TIME:
        field = next((name for name, _ in KNOWN_POINT_TIME_FIELDS if name in names), "")
        if not field:
            return None, None
        readings = _INTEGER_READINGS if cloud.dtype[field].kind in "iu" else _FLOAT_READINGS
    else:
        if field not in names:
            raise PointCloudFormatError(f"cloud has no time field {field!r} (fields: {list(names)})")
        if unit not in ("s", "ns"):
            raise ConfigError(f"point time unit must be 's' or 'ns', got {unit!r}")
        readings = ((unit, relative),)
    if cloud.dtype[field].shape != () or cloud.dtype[field].kind not in "iuf":
        raise InputRejected("point_time_invalid", f"time field {field!r} is {cloud.dtype[field]}, not one number per point")
    values = cloud[field].reshape(-1).astype(np.float64)
    if values.size == 0:
        return np.zeros(0, np.int64), PointTimeFormat(field, *readings[0])
    if not np.all(np.isfinite(values)):
        raise InputRejected("point_time_invalid", f"time field {field!r} has non-finite values")
    low, high = float(values.min()), float(values.max())
    # The readings that keep every point within the span; of several (a clock near 0 s, where absolute seconds
    # look like offsets), the one whose first or last point is nearest the stamp (drivers stamp a sweep's start
    # or end), the type's likelier reading on a tie.
    fitting = []
    for rank, (reading_unit, reading_relative) in enumerate(readings):
        first, last = _stamps(np.array([low, high]), reading_unit, reading_relative, stamp)
        if first >= stamp - span_ns and last <= stamp + span_ns:
            fitting.append((min(abs(first - stamp), abs(last - stamp)), rank, reading_unit, reading_relative))
    if fitting:
        _, _, reading_unit, reading_relative = min(fitting)
        stamps = np.rint(_stamps(values, reading_unit, False, stamp)).astype(np.int64)  # offsets exact in int64
        return (stamps + stamp if reading_relative else stamps), PointTimeFormat(field, reading_unit, reading_relative)
    tried = " or ".join(PointTimeFormat(field, u, r).describe() for u, r in readings)
    raise InputRejected(
        "point_time_units",
        f"time field {field!r} ({cloud.dtype[field]}) spans {low:.9g} .. {high:.9g}: read as {tried}, it puts points "
        f"more than {span_ns / 1e9:g} s from the scan stamp {stamp / 1e9:.9f} s (wrong unit? see point_time_unit, "
        "point_time_relative, point_time_span)")


def _voxel_keys(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """One int64 key per point (N, 3) packing its voxel index, 21 bits per axis."""
    cells = np.floor(points / voxel_size)
    if cells.size and np.any(np.abs(cells) >= _VOXEL_LIMIT):
        raise PointCloudFormatError(
            f"points span more than {_VOXEL_LIMIT} voxels of {voxel_size} m from the origin; use a larger voxel")
    cells = cells.astype(np.int64) + _VOXEL_LIMIT
    return (cells[:, 0] << (2 * _VOXEL_BITS)) | (cells[:, 1] << _VOXEL_BITS) | cells[:, 2]


def _first_per_key(keys: np.ndarray) -> np.ndarray:
    """Ascending indices of the first occurrence of each distinct key.

    One stable sort (timsort: fast when ``keys`` is a few presorted runs, as the integrator supplies) and a
    comparison of neighbours; stability makes the first of equal keys the earliest.
    """
    if keys.shape[0] == 0:
        return np.zeros(0, dtype=np.intp)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    first = np.empty(sorted_keys.shape[0], dtype=bool)
    first[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
    return np.sort(order[first])


def voxel_representatives(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Indices (ascending) of the first point (in input order) of each occupied voxel of ``points`` (N, 3).

    The first occurrence wins, so the caller orders points by priority (the integrator puts the newest scan
    first).  Labels and colours are therefore real measurements, never averages.
    """
    if not voxel_size > 0.0:
        raise ConfigError(f"voxel_size must be positive, got {voxel_size}")
    return _first_per_key(_voxel_keys(np.asarray(points, dtype=np.float64), voxel_size))


class ScanIntegrator:
    """Ring buffer of levelled scans placed in odom; crops/concatenates them around the current pose.

    ``add(cloud_fp, stamp_ns, T_odom_fp)`` = :meth:`insert` then :meth:`integrated` at the same pose/stamp
    (the report of the insert is kept in ``last_report``).  Poses are 4x4 ``T_odom_footprint``; with planar
    odometry (x, y, yaw) that is the odometry pose of base_link itself.
    """

    def __init__(self, config: IntegratorConfig) -> None:
        if not isinstance(config, IntegratorConfig):
            raise TypeError("ScanIntegrator takes an IntegratorConfig")
        self.config = config
        self._scans: list[_Scan] = []  # oldest first
        self._dtype: np.dtype | None = None
        self._next_id = 0  # point_id of the next point added (uint32, wrapping)
        self.last_report: AddReport | None = None
        self.stats: dict[str, int] = {"added": 0, "not moved": 0, "empty": 0, "cleared": 0, "evicted": 0,
                                      "layout changes": 0}

    def __len__(self) -> int:
        return len(self._scans)

    @property
    def point_count(self) -> int:
        return sum(scan.size for scan in self._scans)

    @property
    def stamps(self) -> tuple[int, ...]:
        """Stamps of the buffered scans, oldest first."""
        return tuple(scan.stamp_ns for scan in self._scans)

    def clear(self) -> None:
        """Empty the buffer (the field layout is forgotten too)."""
        self._scans.clear()
        self._dtype = None

    # -- adding ---------------------------------------------------------------------------------------------
    def _moved(self, pose: np.ndarray) -> bool:
        config = self.config
        if not self._scans or (config.min_move_distance <= 0.0 and config.min_move_angle <= 0.0):
            return True
        last = self._scans[-1].pose
        if config.min_move_distance > 0.0 and np.linalg.norm(pose[:3, 3] - last[:3, 3]) >= config.min_move_distance:
            return True
        return config.min_move_angle > 0.0 and rotation_angle(last[:3, :3].T @ pose[:3, :3]) >= config.min_move_angle

    def _evict(self, reference_ns: int) -> int:
        """Drop scans beyond ``max_scans`` and those older than ``decay_time`` before ``reference_ns``."""
        before = len(self._scans)
        if self.config.decay_time > 0.0:
            cutoff = reference_ns - int(round(self.config.decay_time * 1e9))
            self._scans = [scan for scan in self._scans if scan.stamp_ns >= cutoff]
        if len(self._scans) > self.config.max_scans:
            del self._scans[: len(self._scans) - self.config.max_scans]
        evicted = before - len(self._scans)
        self.stats["evicted"] += evicted
        return evicted

    @staticmethod
    def _placed(local: np.ndarray, stamp: int, pose: np.ndarray, times: np.ndarray | None,
                history: PoseHistory | None) -> np.ndarray:
        """Points ``local`` (N, 3, base_footprint) in odom: each at its own time's pose (anchored to ``pose``,
        see :meth:`insert`) when both ``times`` and ``history`` are given, else all at ``pose``."""
        if times is None or history is None:
            return cloudlib.transform_points(pose, local)
        anchor = pose @ invert_transform(history.at(stamp))
        brackets = history.brackets(times)
        return interpolate_points(brackets.start, brackets.end, brackets.pair, brackets.alpha, local, anchor)

    def insert(
        self,
        cloud_fp: np.ndarray,
        stamp_ns: int,
        T_odom_fp: np.ndarray,
        point_times: np.ndarray | None = None,
        history: PoseHistory | None = None,
    ) -> AddReport:
        """Place one scan (base_footprint, flat or organized) in odom and buffer it; see :class:`AddReport`.

        ``point_times``: per-point absolute stamps (int64 ns, one per point, see :func:`resolve_point_stamps`).  With a
        ``history`` each point is placed with the pose interpolated at its own time, anchored to ``T_odom_fp``
        (``T_odom_fp @ H(stamp)^-1 @ H(t_i)``), which removes the motion during a sweep; without one the times
        only set the points' ages.  A :class:`PoseUnavailableError` from the history propagates (nothing is
        added).  A stamp older than the newest buffered scan is a clock jump, and a scan with other fields
        than the buffered ones (a driver restarted with another point type) starts a new layout: either way
        the buffer is cleared first.  Scans beyond ``decay_time`` are evicted before the "only add when
        moved" test, so a standing robot always keeps its newest scan.
        """
        stamp = _as_stamp(stamp_ns)
        pose = check_transform(T_odom_fp)
        if pose.shape != (4, 4):
            raise StampError(f"T_odom_fp must be one 4x4 pose, got shape {pose.shape}")
        if not isinstance(cloud_fp, np.ndarray) or cloud_fp.dtype.names is None:
            raise PointCloudFormatError("insert() takes a structured numpy array with fields x, y, z")
        cloudlib.require_xyz(cloud_fp)
        cleared = False
        if self._scans and stamp <= self._scans[-1].stamp_ns:
            if stamp == self._scans[-1].stamp_ns:
                raise StampError(f"scan stamp {stamp} equals the newest buffered scan's")
            self.clear()
            self.stats["cleared"] += 1
            cleared = True
        flat = cloud_fp.reshape(-1)
        times = None
        if point_times is not None:
            times = np.asarray(point_times)
            if times.dtype.kind not in "iu" or times.size != flat.size:
                raise StampError(f"point_times must be {flat.size} integer ns stamps, got {times.dtype} x {times.size}")
            times = times.reshape(-1).astype(np.int64)
        layout_changed = self._dtype is not None and flat.dtype != self._dtype
        if layout_changed:
            self.clear()
            self.stats["layout changes"] += 1
            cleared = True
        evicted = self._evict(stamp)
        if not self._moved(pose):
            self.stats["not moved"] += 1
            self.last_report = AddReport(False, "not moved", cleared, evicted, len(self._scans), self.point_count,
                                         layout_changed)
            return self.last_report

        finite = cloudlib.finite_mask(flat)
        if not np.any(finite):  # an empty or all-NaN scan (a blinded lidar) must not push a good scan out
            self.stats["empty"] += 1
            self.last_report = AddReport(False, "empty", cleared, evicted, len(self._scans), self.point_count,
                                         layout_changed)
            return self.last_report
        fields = flat[finite]
        local = cloudlib.xyz(fields)
        if times is not None:
            times = times[finite]
        points = self._placed(local, stamp, pose, times, history)
        rows = np.ascontiguousarray(points.T)  # (3, N): a reduction along rows is many times faster than axis 0
        lower = rows.min(axis=1) if points.shape[0] else np.zeros(3)
        upper = rows.max(axis=1) if points.shape[0] else np.zeros(3)
        self._dtype = flat.dtype
        extras = self._extras(fields)
        keys = order = None
        if self.config.voxel_size > 0.0:
            keys = _voxel_keys(points, self.config.voxel_size)
            order = np.argsort(keys, kind="stable")
        count = rows.shape[1]
        ids = ((self._next_id + np.arange(count, dtype=np.uint64)) % (1 << 32)).astype(np.uint32)
        self._next_id = (self._next_id + count) % (1 << 32)
        self._scans.append(_Scan(stamp, pose, rows, extras, times, keys, order, ids, lower, upper))
        evicted += self._evict(stamp)
        self.stats["added"] += 1
        self.last_report = AddReport(True, "added", cleared, evicted, len(self._scans), self.point_count,
                                     layout_changed)
        return self.last_report

    def add(
        self,
        cloud_fp: np.ndarray,
        stamp_ns: int,
        T_odom_fp: np.ndarray,
        point_times: np.ndarray | None = None,
        history: PoseHistory | None = None,
    ) -> np.ndarray:
        """:meth:`insert` the scan, then return :meth:`integrated` at its pose and stamp."""
        self.insert(cloud_fp, stamp_ns, T_odom_fp, point_times, history)
        return self.integrated(T_odom_fp, stamp_ns)

    # -- querying -------------------------------------------------------------------------------------------
    def _output_dtype(self) -> np.dtype:
        """Packed output dtype: x, y, z (input types; float32 for integer ones: odom coordinates are never
        truncated), the other fields in input order, float32 ``age``, uint32 ``point_id``."""
        dtype = self._dtype if self._dtype is not None else np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
        coordinates = [(n, dtype[n] if dtype[n].kind == "f" else np.dtype("<f4")) for n in cloudlib.XYZ]
        names = [n for n in dtype.names if n not in cloudlib.XYZ and n not in _GENERATED_FIELDS]
        return np.dtype(coordinates + [(n, dtype.fields[n][0]) for n in names]
                        + [(AGE_FIELD, np.float32), (POINT_ID_FIELD, np.uint32)])

    def _extras(self, fields: np.ndarray) -> np.ndarray:
        """The non-xyz fields of ``fields`` packed into one void item per point (copied once, at insert)."""
        names = [n for n in fields.dtype.names if n not in cloudlib.XYZ and n not in _GENERATED_FIELDS]
        packed = np.empty(fields.shape[0], dtype=np.dtype([(n, fields.dtype.fields[n][0]) for n in names]))
        for name in names:
            packed[name] = fields[name]
        return packed.view(np.dtype((np.void, packed.dtype.itemsize))) if names else np.zeros(fields.shape[0], "V0")

    def integrated(self, T_odom_fp_now: np.ndarray, stamp_ns_now: int) -> np.ndarray:
        """Buffered points (odom frame) inside the crop window around ``T_odom_fp_now``, newest scan first.

        Scans older than ``decay_time`` before ``stamp_ns_now`` are evicted first.  Fields: every input field
        plus float32 ``age`` (s) and uint32 ``point_id``.  With ``voxel_size`` > 0 one point per voxel (the newest) is kept.  An empty
        buffer gives an empty cloud (x, y, z, age if no scan was ever seen).
        """
        now = _as_stamp(stamp_ns_now, "stamp_ns_now")
        pose = check_transform(T_odom_fp_now)
        self._evict(now)
        out_dtype = self._output_dtype()
        config = self.config
        to_fp = invert_transform(pose)
        lo = np.array([config.x_min, config.y_min, config.z_min])
        hi = np.array([config.x_max, config.y_max, config.z_max])
        axes = 3 if config.crop_z else 2
        # Axis-aligned box (odom) around the window, to skip scans entirely outside it.
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in ((lo[2], hi[2]) if config.crop_z else (0.0,))])
        corners_odom = cloudlib.transform_points(pose, corners)
        box_lo, box_hi = corners_odom.min(axis=0), corners_odom.max(axis=0)
        # Without a z crop the window is a vertical prism, whose odom x-y extent is that box only for a level pose.
        boxed = config.crop_z or abs(pose[2, 0]) + abs(pose[2, 1]) < 1e-9
        chunks = []
        for scan in reversed(self._scans):  # newest first: voxel downsampling keeps the newest point
            if boxed and (np.any(scan.upper[:2] < box_lo[:2]) or np.any(scan.lower[:2] > box_hi[:2])):
                continue
            mask = None
            for axis in range(axes):
                coordinate = to_fp[axis, 0] * scan.points[0] + to_fp[axis, 1] * scan.points[1]
                coordinate += to_fp[axis, 2] * scan.points[2] + to_fp[axis, 3]
                inside = (coordinate >= lo[axis]) & (coordinate <= hi[axis])
                mask = inside if mask is None else mask & inside
            # With voxels, take the kept points in key order: the chunks then form presorted runs.
            index = np.flatnonzero(mask) if scan.voxel_order is None else scan.voxel_order[mask[scan.voxel_order]]
            if index.size:
                chunks.append((scan, index))
        total = sum(index.size for _, index in chunks)
        out = np.empty(total, dtype=out_dtype)
        extra_bytes = out_dtype.itemsize - sum(out_dtype.fields[n][0].itemsize for n in (*cloudlib.XYZ, *_GENERATED_FIELDS))
        extra_view = None
        if extra_bytes:
            offset = out_dtype.fields[out_dtype.names[3]][1]
            extra_view = out.view(np.dtype({"names": ["extra"], "formats": [np.dtype((np.void, extra_bytes))],
                                             "offsets": [offset], "itemsize": out_dtype.itemsize}))["extra"]
        start = 0
        keys = [] if config.voxel_size > 0.0 else None
        for scan, index in chunks:
            end = start + index.size
            for axis, name in enumerate(cloudlib.XYZ):
                out[name][start:end] = scan.points[axis][index]
            if extra_view is not None:
                extra_view[start:end] = scan.extras[index]
            if scan.point_stamps is None:
                out[AGE_FIELD][start:end] = np.float32((now - scan.stamp_ns) * 1e-9)
            else:
                out[AGE_FIELD][start:end] = ((now - scan.point_stamps[index]) * 1e-9).astype(np.float32)
            out[POINT_ID_FIELD][start:end] = scan.ids[index]
            if keys is not None:
                keys.append(scan.voxel_keys[index])
            start = end
        if keys:
            out = out[_first_per_key(np.concatenate(keys))]
        return out
