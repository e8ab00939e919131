"""The fused field map, its plants and the weed targets a manipulator acts on (numpy/scipy only).

Input: classified clouds in ``odom`` (``/weedseg/classified``): float ``x, y, z``, ``label`` (unsigned integer,
``core/labels.py``), ``confidence`` (float in [0, 1]) and optionally ``rgb`` (packed), ``point_id`` (unique
per lidar return while it lives in the integration buffer), ``n_obs`` (camera observations its label rests
on; 0 = never observed) and ``visible``.

**Voxel map.** Every observed point (``n_obs > 0`` when the field exists, else ``visible != 0`` when that
exists, else every point; finite coordinates and confidence; label SOIL/CROP/WEED/UNKNOWN) adds the evidence
``max(confidence, 0.01)`` to its class in the voxel (edge ``voxel_size``) that contains it, plus its colour and
``n_obs`` (1 without the field).  A voxel's label is the class of most evidence (a tie goes to the lower code:
crop before weed), its confidence that class's share of the evidence, its ``n_obs`` the sum over its points,
its colour the mean of their ``rgb`` (the camera colour when the classifier publishes ``colour_mode:
original``, the class colours otherwise).  With ``point_id`` a return's contribution is *replaced* when it
comes again in a later cloud (it counts once, with its newest label); a return absent from a cloud has left
the buffer and its last contribution stays.  Without ``point_id`` every cloud adds its points again, so a
return that sits in ten consecutive clouds counts ten times (labels are then a vote over the clouds).
Memory is bounded: voxels farther than ``window_radius`` (ground plane) from the newest cloud's centre, or
not updated for ``forget_after`` seconds, are forgotten, and at most ``max_voxels`` (the most recently
updated) are kept.

**Plants.** The CROP and WEED voxels are clustered in the ground plane: columns (voxels of one x, y cell) whose
centres are at most ``link_distance`` apart are linked, connected components with at least ``min_plant_voxels``
voxels are plants (no height gate: the lidar sees plants from above, one surface per column).  Crop and weed
voxels cluster together and the plant's class is the vote of its voxels' crop vs weed evidence (ties: crop),
its confidence the winning share -- so weed-looking foliage on a crop plant makes it no weed target, and a weed
touching a crop plant becomes part of that crop plant.  Every voxel keeps the sums of its returns' positions
(and of ``x^2 + y^2``), so a plant is measured from its returns, not from the voxel grid; a return's position
is weighted by its age, halving every ``position_half_life`` after it was last in a cloud: the newest views of
a plant are the nearest and steepest (a far, shallow view sees its near side), and the odometry has drifted
least since them.  Per weed plant: ``x, y`` its stem, the mean position of the returns (each return once) in
its voxels at most ``stem_height_fraction`` of its height above its lowest voxel -- a plant meets the ground at
its stem, and a return that range noise pulls towards a forward-looking sensor along its tilted ray is also
pulled up; ``radius`` the radius of the disc with the same second moment of all its returns about their mean
(``sqrt(2 E[r^2])``, exact for a uniform disc: a few returns scattered off by range noise widen it little).
Per crop plant, whose disc is what crop protection keeps clear: ``x, y`` and ``radius`` the smallest circle
enclosing its CROP voxels (their returns' mean positions) plus half a voxel -- all of what was seen of the
crop, sparse leaf tips included, however unevenly its faces were sampled, but not a weed touching it (that weed
is part of the crop plant, so never a target, and does not widen the disc that keeps the weeds around it from
being targets).  Per plant: ``z`` its lowest voxel's floor, ``height`` its vertical extent, ``n_points`` the
returns in its voxels, ``last_seen`` the newest evidence in it.

**Ids.** Plants are associated with the previous update's tracks by position (optimal assignment, centres
at most ``association_distance`` or the smaller of the two radii apart: a plant coming into view moves its
centre by up to its radius); an unmatched plant gets a new id (increasing from 1, never reused), a track
unmatched for ``track_timeout`` seconds is closed.  ``first_seen`` is the stamp the id was created.  A plant
is reported once its track was found in ``confirm_updates`` updates, so a fragment seen once never gets a
reported id; every plant, confirmed or not, protects (a new crop plant makes the weeds near it no targets).

**Crop-row prior** (``row_prior: auto``; ``off``, the default, skips it; the row geometry is
:mod:`weedseg_ros.core.crop_rows`).  Crops grow in straight rows along
the driving direction; a plant called crop off every row is a weed.  The driving direction is the chord of the
map's centre (the newest cloud's, recorded when it moved a voxel) over the last ``row_heading_distance`` of
travel; until the robot has driven that far, or while fewer than ``row_min_voxels`` crop voxels lie within
``row_radius`` of the newest centre, the rows are unknown and nothing changes.  Near the robot (``row_radius``:
odometry drifts, rows are straight only locally) the rows' direction is the one within ``row_max_angle`` of the
driving direction across which the crop plants' centres (weighted by their returns) are most concentrated, and
the row lines go through them: the band of width 2 ``row_tolerance`` holding the crop plants with the most
returns is a row (at their returns-weighted mean offset) if those plants span at least ``row_min_length`` along
it and hold ``row_min_share`` of the first row's returns; then the next band, away from the rows found.  A crop
plant within ``row_radius`` whose disc (centre and radius) is farther than ``row_tolerance`` from every row line
-- a large crop plant seen in part has its centre off its row, its disc is not -- and whose centre lies beyond
the outermost rows only up to ``row_outside`` from them (farther, a row not seen yet may lie) becomes a WEED
(its confidence, the share of its winning class's evidence, is kept; the target rule below applies as to any
weed); plants on a row keep their class.  The verdict stays with the plant's track while the plant is outside
``row_radius``.  The voxel map's labels are not changed.

**Weed targets.** A weed plant is ``treatable`` when its confidence is at least ``min_target_confidence``
and its centre lies at least ``crop_protection_radius`` + its own radius from every crop plant's extent (a
disc of the crop's radius around its centre); ``distance_to_crop`` is that centre-to-extent distance of the
nearest crop plant (+inf without any).

Stamps are int nanoseconds, in the order of :class:`~weedseg_ros.core.clock.StreamClock`: a cloud not newer
than the previous one used is refused (``out_of_order``) unless it jumped (a clock jump either way: the map
restarts, reported through ``on_warning``).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from weedseg_ros.core.clock import StreamClock
from weedseg_ros.core.cloud import require_xyz
from weedseg_ros.core.crop_rows import (CropRows, advance_path, apply_row_prior, driving_direction, row_direction,
                                        row_lines)
from weedseg_ros.core.colour import pack_rgb_float, unpack_rgb
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.labels import CROP, UNKNOWN, WEED
from weedseg_ros.core.point_state import lookup_ids
from weedseg_ros.errors import ConfigError, InputRejected, PointCloudFormatError

__all__ = ["PlantMapConfig", "PlantMap", "PLANT_DTYPE", "VOXEL_DTYPE", "plants_cloud", "treatable_weeds",
           "protection"]

ROW_PRIOR_MODES = ("auto", "off")
N_CLASSES = UNKNOWN + 1  # evidence columns: SOIL, CROP, WEED, UNKNOWN
_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1
_MIN_WEIGHT = 0.01
_FAINTEST = 1e-100  # the smallest age weight of a voxel's return positions
_NS = 1_000_000_000

#: One plant (core form: stamps int ns).
PLANT_DTYPE = np.dtype([
    ("id", np.uint32), ("x", np.float64), ("y", np.float64), ("z", np.float64), ("radius", np.float32),
    ("height", np.float32), ("label", np.uint8), ("confidence", np.float32), ("n_points", np.uint32),
    ("first_seen", np.int64), ("last_seen", np.int64), ("treatable", np.uint8), ("distance_to_crop", np.float32),
])
#: One voxel of the map as published: centre, label, confidence, n_obs, mean colour (packed FLOAT32 rgb).
VOXEL_DTYPE = np.dtype([("x", np.float32), ("y", np.float32), ("z", np.float32), ("rgb", np.float32),
                        ("label", np.uint8), ("confidence", np.float32), ("n_obs", np.uint32)])
#: One plant as published (``/weedseg/plants``): stamps as FLOAT64 seconds (PointCloud2 has no INT64).
PLANT_CLOUD_DTYPE = np.dtype([
    ("x", np.float32), ("y", np.float32), ("z", np.float32), ("radius", np.float32), ("height", np.float32),
    ("label", np.uint8), ("confidence", np.float32), ("id", np.uint32), ("n_points", np.uint32),
    ("first_seen", np.float64), ("last_seen", np.float64), ("treatable", np.uint8), ("distance_to_crop", np.float32),
])


@dataclasses.dataclass(frozen=True)
class PlantMapConfig:
    """The fused voxel map, plant clustering, ids and crop protection of the plant mapper."""

    voxel_size: float = param(0.015, "edge of the map's voxels [m]", min=0.005, max=0.1)
    update_period: float = param(
        0.2, "a classified cloud stamped less than this after the last one used is passed over: its points come "
        "again in the next clouds with their newest labels (a point stays in the buffer ~1 s) [s]; 0 = every cloud",
        min=0.0, max=10.0, advanced=True)
    window_radius: float = param(
        4.0, "voxels farther than this from the newest cloud's centre (ground plane) are forgotten [m]", min=0.2, max=1000.0)
    position_half_life: float = param(
        0.5, "a return's position counts half as much in its plant's centre and extent after this long [s] (the "
        "newest views of a plant are the nearest and steepest; odometry drifts); 0 = all returns alike",
        min=0.0, max=3600.0, advanced=True)
    forget_after: float = param(60.0, "voxels without new evidence for this long are forgotten [s]", min=0.1, max=86400.0)
    max_voxels: int = param(400_000, "at most this many voxels are kept (the most recently updated)", min=100, max=50_000_000, advanced=True)
    link_distance: float = param(
        0.03, "plant columns whose centres are at most this far apart belong to one plant [m]", min=0.005, max=0.5, advanced=True)
    min_plant_voxels: int = param(3, "fewer crop/weed voxels than this are not a plant", min=1, max=100_000, advanced=True)
    association_distance: float = param(
        0.05, "a plant keeps the id of the previous update's plant whose centre is at most this far [m]", min=0.001, max=1.0, advanced=True)
    track_timeout: float = param(2.0, "an id not matched for this long is closed [s]", min=0.0, max=3600.0, advanced=True)
    confirm_updates: int = param(
        4, "a plant is reported once it was found in this many updates (one plant per update; its id from the "
        "first); fragments seen once never are; 1 = at once", min=1, max=1000, advanced=True)
    stem_height_fraction: float = param(
        0.5, "a weed's centre (its stem) is the mean of its returns in its voxels at most this fraction of its height "
        "above its lowest one (a plant meets the ground at its stem; 1 = all its returns)", min=0.0, max=1.0,
        advanced=True)
    crop_protection_radius: float = param(
        0.05, "a weed is treatable only if its centre is this far plus its own radius from every crop plant's "
        "extent [m]", min=0.0, max=2.0)
    min_target_confidence: float = param(0.6, "weed plants less confident than this are never treatable", min=0.0, max=1.0)
    row_prior: str = param(
        "off", "crop-row prior: 'auto' estimates the crop rows from the map's crop plants and makes a crop plant "
        "off every row a weed; 'off' keeps the classes as voted", choices=ROW_PRIOR_MODES)
    row_tolerance: float = param(
        0.08, "with the row prior, a crop plant whose disc is farther than this from every crop row is a weed [m]",
        min=0.005, max=2.0, advanced=True)
    row_min_voxels: int = param(
        20, "the rows are estimated once this many crop voxels are within row_radius", min=1, max=10_000_000,
        advanced=True)
    row_min_share: float = param(
        0.05, "a crop row needs this share of the strongest row's crop returns (a few weeds called crop make no row)",
        min=0.0, max=1.0, advanced=True)
    row_outside: float = param(
        0.3, "beyond the outermost rows a crop plant is judged only up to this far from them (farther, a row not "
        "seen yet may be there) [m]", min=0.0, max=100.0, advanced=True)
    row_min_length: float = param(
        0.4, "a crop row's plants span at least this along the rows (a small plant or two in line are no row) [m]",
        min=0.0, max=100.0, advanced=True)
    row_max_angle: float = param(
        20.0, "the rows run within this angle of the driving direction [deg]", min=0.0, max=90.0, advanced=True)
    row_radius: float = param(
        1.5, "rows are fitted to the crop voxels within this distance of the newest cloud's centre (ground plane) and "
        "judge only the plants within it (odometry drifts: rows are straight only locally) [m]", min=0.1, max=1000.0,
        advanced=True)
    row_heading_distance: float = param(
        0.5, "the driving direction (the rows' direction) is the chord of the map's centre over its last this "
        "much travel; rows are unknown before [m]", min=0.05, max=100.0, advanced=True)

    def __post_init__(self) -> None:
        validate(self)
        if self.link_distance < self.voxel_size:
            raise ConfigError(f"PlantMapConfig.link_distance={self.link_distance} must be at least voxel_size "
                              f"{self.voxel_size} (neighbouring columns would not link)")


WarningCallback = Callable[[str, str], None]


def _ignore_warning(reason: str, text: str) -> None:
    """Default ``on_warning``."""


def _pack(cells: np.ndarray) -> np.ndarray:
    """(N, 3) int64 voxel indices -> int64 keys (21 bits per axis, offset binary)."""
    c = cells + _OFFSET
    return (c[:, 0] << (2 * _BITS)) | (c[:, 1] << _BITS) | c[:, 2]


def _unpack(keys: np.ndarray) -> np.ndarray:
    """int64 keys -> (N, 3) int64 voxel indices."""
    out = np.empty((keys.shape[0], 3), np.int64)
    out[:, 0] = (keys >> (2 * _BITS)) - _OFFSET
    out[:, 1] = ((keys >> _BITS) & _MASK) - _OFFSET
    out[:, 2] = (keys & _MASK) - _OFFSET
    return out


@dataclasses.dataclass
class _Contributions:
    """Per-point contributions of one cloud (only the points that count), sorted by point id when given."""

    keys: np.ndarray  # int64
    cls: np.ndarray  # int64 class code
    weight: np.ndarray  # float64
    rgb: np.ndarray  # (n, 3) float64
    xyz: np.ndarray  # (n, 4) float64: the return's x, y, z and x^2 + y^2
    n_obs: np.ndarray  # int64
    point_id: np.ndarray | None  # uint32 or None
    age_weight: np.ndarray  # float64: the weight of the return's position now (1 when it came, halving with age)

    def take(self, rows: np.ndarray) -> _Contributions:
        return _Contributions(self.keys[rows], self.cls[rows], self.weight[rows], self.rgb[rows], self.xyz[rows],
                              self.n_obs[rows], None if self.point_id is None else self.point_id[rows],
                              self.age_weight[rows])

    @staticmethod
    def empty() -> _Contributions:
        return _Contributions(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)),
                              np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, np.uint32), np.zeros(0))


def _field(flat: np.ndarray, name: str, kinds: str, what: str) -> np.ndarray | None:
    names = flat.dtype.names or ()
    if name not in names:
        return None
    dtype = flat.dtype[name]
    if dtype.shape != () or dtype.kind not in kinds:
        raise PointCloudFormatError(f"field {name!r} must be one {what} per point, got {dtype}")
    return np.asarray(flat[name])


class PlantMap:
    """The voxel map in odom, its plants with stable ids and the weed targets (see the module docstring).

    :meth:`update` adds one classified cloud and returns the plants (``PLANT_DTYPE``, ordered by id);
    :meth:`voxels` is the map (``VOXEL_DTYPE``).  Not thread-safe.
    """

    def __init__(self, config: PlantMapConfig | None = None, *, on_warning: WarningCallback = _ignore_warning) -> None:
        self.config = config if config is not None else PlantMapConfig()
        self.on_warning = on_warning
        self._next_id = 1
        self.reset()

    def reset(self) -> None:
        """Forget the map, the tracks and the point records (ids keep increasing)."""
        self._keys = np.zeros(0, np.int64)
        self._evidence = np.zeros((0, N_CLASSES))
        self._rgb = np.zeros((0, 3))
        self._xyz = np.zeros((0, 4))  # age-weighted sums over the voxel's returns: x, y, z, x^2 + y^2
        self._age_weight = np.zeros(0)  # the sum of those weights
        self._count = np.zeros(0, np.int64)
        self._n_obs = np.zeros(0, np.int64)
        self._last = np.zeros(0, np.int64)
        self._records = _Contributions.empty()
        self._tracks = np.zeros(0, PLANT_DTYPE)  # last position of every open id; last_seen = last matched
        self._hits = np.zeros(0, np.int64)  # updates each open id was found in
        self._off_row = np.zeros(0, bool)  # each open id's last row verdict: a crop plant off every row
        self.clock = StreamClock("classified cloud")
        self.updated = False  # whether the last update() used its cloud
        self._path = np.zeros((0, 2))  # the map's centre per update (moved at least a voxel), oldest first
        self.rows: CropRows | None = None  # the crop rows of the last update (None: not known)
        self.plants = np.zeros(0, PLANT_DTYPE)

    @property
    def n_voxels(self) -> int:
        return int(self._keys.shape[0])

    @property
    def n_records(self) -> int:
        """Point contributions remembered for replacement (the returns of the newest cloud with ``point_id``)."""
        return int(self._records.keys.shape[0])

    # -- input ------------------------------------------------------------------------------------------------
    def _contributions(self, cloud: np.ndarray) -> _Contributions:
        if not isinstance(cloud, np.ndarray) or cloud.dtype.names is None:
            raise PointCloudFormatError("a classified cloud must be a structured array")
        require_xyz(cloud)
        flat = cloud.reshape(-1)
        label = _field(flat, "label", "u", "unsigned integer")
        confidence = _field(flat, "confidence", "f", "float")
        if label is None or confidence is None:
            raise PointCloudFormatError(f"a classified cloud needs fields label and confidence (fields: {list(flat.dtype.names)})")
        n_obs = _field(flat, "n_obs", "ui", "integer")
        point_id = _field(flat, "point_id", "ui", "integer")
        visible = _field(flat, "visible", "uib", "integer")
        points = np.column_stack([np.asarray(flat[n], np.float64) for n in ("x", "y", "z")])
        keep = np.isfinite(points).all(axis=1) & np.isfinite(confidence) & (label < N_CLASSES)
        if n_obs is not None:
            keep &= n_obs > 0
        elif visible is not None:
            keep &= visible != 0
        cells = np.floor(points[keep] / self.config.voxel_size).astype(np.int64)
        if cells.size and np.abs(cells).max() >= _OFFSET:
            raise InputRejected("out_of_map_range", f"points farther than {_OFFSET * self.config.voxel_size:.0f} m "
                                "from the odom origin cannot be mapped at this voxel size")
        rgb = np.zeros((cells.shape[0], 3))
        if "rgb" in flat.dtype.names:
            rgb = unpack_rgb(np.asarray(flat["rgb"])[keep]).astype(np.float64)
        ids = None
        if point_id is not None:
            ids = point_id.astype(np.uint32)
            if np.unique(ids).size != ids.size:
                raise PointCloudFormatError("point_id repeats within one cloud (it must be unique per return)")
            ids = ids[keep]
        contributions = _Contributions(
            keys=_pack(cells), cls=label[keep].astype(np.int64),
            weight=np.maximum(np.clip(confidence[keep].astype(np.float64), 0.0, 1.0), _MIN_WEIGHT),
            rgb=rgb, xyz=np.column_stack([points[keep], (points[keep, :2] ** 2).sum(axis=1)]),
            n_obs=np.ones(cells.shape[0], np.int64) if n_obs is None else n_obs[keep].astype(np.int64),
            point_id=ids, age_weight=np.ones(cells.shape[0]))
        if ids is not None:
            contributions = contributions.take(np.argsort(ids, kind="stable"))
        return contributions

    @property
    def newest_ns(self) -> int | None:
        """The stamp of the newest cloud used (None before the first, and after a restart)."""
        return self.clock.newest_ns

    def _check_stamp(self, stamp_ns: int) -> None:
        if (jump := self.clock.admit(stamp_ns)) is not None:
            self.on_warning("clock_jump", f"classified clouds' clock jumped {jump} (bag loop / simulator reset / "
                            "another clock): map restarts")
            self.reset()

    def update(self, cloud: np.ndarray, stamp_ns: int) -> np.ndarray:
        """Add one classified cloud (odom) stamped ``stamp_ns``; the plants after it.  A cloud within
        ``update_period`` of the last one used is passed over (``updated`` False; the plants are unchanged).

        Raises :class:`PointCloudFormatError` for a cloud without coordinates, ``label`` or ``confidence`` (or
        with repeated ``point_id``), :class:`InputRejected` for an out-of-order stamp or unmappable points; the
        map is unchanged then.
        """
        stamp_ns = int(stamp_ns)
        self._check_stamp(stamp_ns)
        period_ns = int(round(self.config.update_period * 1e9))
        if self.newest_ns is not None and stamp_ns - self.newest_ns < period_ns:
            self.updated = False
            return self.plants
        new = self._contributions(cloud)
        self.updated = True
        self._age(stamp_ns)
        old = _Contributions.empty()
        if new.point_id is not None:
            # ``cloud`` may hold ids that do not count now (unobserved): their earlier contribution goes as well
            all_ids = np.asarray(cloud.reshape(-1)["point_id"]).astype(np.uint32)
            found, position = lookup_ids(self._records.point_id, all_ids)
            old = self._records.take(position[found])
            self._records = new
        elif self._records.keys.size:
            self._records = _Contributions.empty()  # a cloud without ids: nothing is replaced any more
        self._apply(new, old, stamp_ns)
        self.clock.observe(stamp_ns)
        centre = _unpack(new.keys)[:, :2].mean(axis=0) * self.config.voxel_size if new.keys.size else None
        self._forget(stamp_ns, centre)
        plants = self._extract()
        judged = np.zeros(plants.size, bool)
        self.rows = None
        if self.config.row_prior == "auto":
            if centre is not None:
                self._path = advance_path(self._path, centre, self.config.voxel_size, self.config.row_heading_distance)
            direction = driving_direction(self._path, self.config.row_heading_distance)
            if direction is not None:
                self.rows = self._estimate_rows(plants, direction, self._path[-1])
                if self.rows is not None and self.rows.offsets.size:
                    here = self._path[-1]
                    judged = np.hypot(plants["x"] - here[0], plants["y"] - here[1]) <= self.config.row_radius
        self.plants = self._track(plants, stamp_ns, judged)
        return self.plants

    def _age(self, stamp_ns: int) -> None:
        """Halve the weight of every stored return position per ``position_half_life`` since the last update."""
        half_life = self.config.position_half_life
        if half_life <= 0 or self.newest_ns is None or stamp_ns <= self.newest_ns:
            return
        factor = 0.5 ** ((stamp_ns - self.newest_ns) / (half_life * _NS))
        weight = self._age_weight * factor
        faint = weight < _FAINTEST  # long unseen: held at the faintest weight with its own mean, never 0
        faint_mean = self._xyz[faint] / self._age_weight[faint, None]
        self._xyz *= factor
        self._xyz[faint] = faint_mean * _FAINTEST
        self._age_weight = np.where(faint, _FAINTEST, weight)
        self._records.age_weight = self._records.age_weight * factor

    def _apply(self, new: _Contributions, old: _Contributions, stamp_ns: int) -> None:
        """Add ``new`` and subtract ``old`` contributions, voxel by voxel."""
        if new.keys.size == 0 and old.keys.size == 0:
            return
        keys = np.concatenate([new.keys, old.keys])
        sign = np.concatenate([np.ones(new.keys.size), -np.ones(old.keys.size)])
        cls = np.concatenate([new.cls, old.cls])
        weight = np.concatenate([new.weight, old.weight]) * sign
        rgb = np.concatenate([new.rgb, old.rgb]) * sign[:, None]
        age_weight = np.concatenate([new.age_weight, old.age_weight]) * sign
        xyz = np.concatenate([new.xyz, old.xyz]) * age_weight[:, None]
        n_obs = np.concatenate([new.n_obs, old.n_obs]) * sign
        unique, inverse = np.unique(keys, return_inverse=True)
        n = unique.size
        evidence = np.bincount(inverse * N_CLASSES + cls, weights=weight, minlength=n * N_CLASSES).reshape(n, N_CLASSES)
        rgb_sum = np.column_stack([np.bincount(inverse, weights=rgb[:, c], minlength=n) for c in range(3)])
        xyz_sum = np.column_stack([np.bincount(inverse, weights=xyz[:, c], minlength=n) for c in range(4)])
        age_sum = np.bincount(inverse, weights=age_weight, minlength=n)
        count = np.rint(np.bincount(inverse, weights=sign, minlength=n)).astype(np.int64)
        obs = np.rint(np.bincount(inverse, weights=n_obs, minlength=n)).astype(np.int64)
        touched = np.bincount(inverse[: new.keys.size], minlength=n) > 0
        pos = np.searchsorted(self._keys, unique)
        pos_c = np.minimum(pos, max(self._keys.size - 1, 0))
        exists = (pos < self._keys.size) & (self._keys[pos_c] == unique) if self._keys.size else np.zeros(n, bool)
        rows = pos_c[exists]
        self._evidence[rows] += evidence[exists]
        self._rgb[rows] += rgb_sum[exists]
        self._xyz[rows] += xyz_sum[exists]
        self._age_weight[rows] += age_sum[exists]
        self._count[rows] += count[exists]
        self._n_obs[rows] += obs[exists]
        self._last[rows[touched[exists]]] = stamp_ns
        fresh = ~exists
        if fresh.any():
            self._keys = np.concatenate([self._keys, unique[fresh]])
            self._evidence = np.concatenate([self._evidence, evidence[fresh]])
            self._rgb = np.concatenate([self._rgb, rgb_sum[fresh]])
            self._xyz = np.concatenate([self._xyz, xyz_sum[fresh]])
            self._age_weight = np.concatenate([self._age_weight, age_sum[fresh]])
            self._count = np.concatenate([self._count, count[fresh]])
            self._n_obs = np.concatenate([self._n_obs, obs[fresh]])
            self._last = np.concatenate([self._last, np.full(int(fresh.sum()), stamp_ns, np.int64)])
            self._select(np.argsort(self._keys, kind="stable"))
        np.maximum(self._evidence, 0.0, out=self._evidence)  # rounding after a replacement

    def _select(self, rows: np.ndarray) -> None:
        self._keys, self._evidence = self._keys[rows], self._evidence[rows]
        self._rgb, self._xyz, self._age_weight = self._rgb[rows], self._xyz[rows], self._age_weight[rows]
        self._count, self._n_obs, self._last = self._count[rows], self._n_obs[rows], self._last[rows]

    def _forget(self, stamp_ns: int, centre: np.ndarray | None) -> None:
        config = self.config
        keep = (self._count > 0) & (self._evidence.sum(axis=1) > 0)
        keep &= stamp_ns - self._last <= int(config.forget_after * _NS)
        if centre is not None:
            xy = (_unpack(self._keys)[:, :2] + 0.5) * config.voxel_size
            keep &= ((xy - centre) ** 2).sum(axis=1) <= config.window_radius**2
        rows = np.flatnonzero(keep)
        if rows.size > config.max_voxels:  # the most recently updated; ties by key order (deterministic)
            newest = np.argsort(-self._last[rows], kind="stable")[: config.max_voxels]
            rows = np.sort(rows[newest])
        if rows.size != self._keys.size:
            self._select(rows)
            if self._records.keys.size:  # a forgotten voxel's returns come again as new ones
                pos = np.minimum(np.searchsorted(self._keys, self._records.keys), max(self._keys.size - 1, 0))
                alive = (self._keys[pos] == self._records.keys) if self._keys.size else np.zeros(self._records.keys.size, bool)
                self._records = self._records.take(np.flatnonzero(alive))

    # -- output -----------------------------------------------------------------------------------------------
    def _labels(self) -> tuple[np.ndarray, np.ndarray]:
        total = self._evidence.sum(axis=1)
        label = np.argmax(self._evidence, axis=1)
        best = self._evidence[np.arange(label.size), label]
        return label.astype(np.uint8), np.where(total > 0, best / np.maximum(total, 1e-300), 0.0)

    def voxels(self) -> np.ndarray:
        """The map: one ``VOXEL_DTYPE`` row per voxel (centre, label, confidence, n_obs, mean colour), by key."""
        out = np.zeros(self._keys.size, VOXEL_DTYPE)
        centre = (_unpack(self._keys) + 0.5) * self.config.voxel_size
        for i, name in enumerate(("x", "y", "z")):
            out[name] = centre[:, i]
        out["label"], out["confidence"] = self._labels()
        out["n_obs"] = np.clip(self._n_obs, 0, np.iinfo(np.uint32).max)
        mean = self._rgb / np.maximum(self._count, 1)[:, None]
        out["rgb"] = pack_rgb_float(np.clip(np.rint(mean), 0, 255).astype(np.uint8))
        return out

    def _mean_xy(self, rows: np.ndarray) -> np.ndarray:
        """(n, 2) the age-weighted mean ground-plane position of the returns in the voxels ``rows``."""
        return self._xyz[rows, :2] / np.maximum(self._age_weight[rows], 1e-300)[:, None]

    def _estimate_rows(self, plants: np.ndarray, direction: np.ndarray, centre: np.ndarray) -> CropRows | None:
        """The crop rows of the map near ``centre`` (``row_radius``) through its crop plants; None below
        ``row_min_voxels`` crop voxels (their returns' mean positions) there."""
        config = self.config
        label, _ = self._labels()
        crop = np.flatnonzero(label == CROP)
        xy = self._mean_xy(crop)
        xy = xy[np.isfinite(xy).all(axis=1) & (((xy - centre) ** 2).sum(axis=1) <= config.row_radius**2)]
        if xy.shape[0] < config.row_min_voxels:
            return None
        near = plants[(np.hypot(plants["x"] - centre[0], plants["y"] - centre[1]) <= config.row_radius)
                      & (plants["label"] == CROP)]
        direction = row_direction(np.column_stack([near["x"], near["y"]]), near["n_points"], direction,
                                  config.row_tolerance, np.deg2rad(config.row_max_angle))
        return row_lines(near, direction, config.row_tolerance, config.row_min_share, config.row_min_length)

    def _extract(self) -> np.ndarray:
        """The plants of the current map (ids unset), see the module docstring."""
        config = self.config
        label, _ = self._labels()
        plant = np.flatnonzero((label == CROP) | (label == WEED))
        if plant.size == 0:
            return np.zeros(0, PLANT_DTYPE)
        cells = _unpack(self._keys[plant])
        col_keys = _pack(np.column_stack([cells[:, 0], cells[:, 1], np.zeros(plant.size, np.int64)]))
        columns, col_of = np.unique(col_keys, return_inverse=True)
        i, j = _column_links(columns, int(np.floor(config.link_distance / config.voxel_size + 1e-9)))
        n_comp, comp_of_col = connected_components(
            coo_matrix((np.ones(i.size, np.int8), (i, j)), shape=(columns.size, columns.size)), directed=False)
        comp = comp_of_col[col_of]  # per plant voxel
        n_vox = np.bincount(comp, minlength=n_comp)
        ok = n_vox >= config.min_plant_voxels
        if not ok.any():
            return np.zeros(0, PLANT_DTYPE)
        vs = config.voxel_size
        crop_ev = np.bincount(comp, weights=self._evidence[plant, CROP], minlength=n_comp)
        weed_ev = np.bincount(comp, weights=self._evidence[plant, WEED], minlength=n_comp)
        is_crop = crop_ev >= weed_ev
        n_returns = np.bincount(comp, weights=self._count[plant], minlength=n_comp)
        weight = self._age_weight[plant]  # > 0: empty voxels are forgotten before this
        total = np.maximum(np.bincount(comp, weights=weight, minlength=n_comp), 1e-300)
        cx = np.bincount(comp, weights=self._xyz[plant, 0], minlength=n_comp) / total
        cy = np.bincount(comp, weights=self._xyz[plant, 1], minlength=n_comp) / total
        # a weed: the disc of its returns' second moment about their mean (E[r^2] = R^2 / 2 for a uniform disc)
        moment = np.bincount(comp, weights=self._xyz[plant, 3], minlength=n_comp) / total - cx**2 - cy**2
        radius = np.sqrt(2 * np.maximum(moment, 0.0))
        z_low = np.full(n_comp, np.inf)
        np.minimum.at(z_low, comp, cells[:, 2])
        z_high = np.full(n_comp, -np.inf)
        np.maximum.at(z_high, comp, cells[:, 2])
        # ... and its stem the mean of the returns in its lower voxels (at most stem_height_fraction of its height up)
        low = cells[:, 2] <= z_low[comp] + config.stem_height_fraction * (z_high[comp] - z_low[comp])
        n_low = np.bincount(comp, weights=np.where(low, weight, 0.0), minlength=n_comp)
        weeds = ~is_crop & (n_low > 0)
        for c, axis in ((cx, 0), (cy, 1)):
            low_sum = np.bincount(comp, weights=np.where(low, self._xyz[plant, axis], 0.0), minlength=n_comp)
            c[weeds] = low_sum[weeds] / n_low[weeds]
        # a crop plant: the smallest disc enclosing its crop voxels (their mean return positions) plus half a voxel
        mean_xy = self._mean_xy(plant)
        crops = np.flatnonzero(is_crop & ok)
        discs = _enclosing_discs(mean_xy, comp, label[plant] == CROP, crops, n_comp)
        cx[crops], cy[crops], radius[crops] = discs[crops, 0], discs[crops, 1], discs[crops, 2] + vs / 2
        last = np.zeros(n_comp, np.int64)
        np.maximum.at(last, comp, self._last[plant])
        out = np.zeros(int(ok.sum()), PLANT_DTYPE)
        out["x"], out["y"] = cx[ok], cy[ok]
        out["z"] = z_low[ok] * vs
        out["radius"] = radius[ok]
        out["height"] = (z_high[ok] - z_low[ok] + 1) * vs
        out["label"] = np.where(is_crop[ok], CROP, WEED)
        evidence = np.maximum(crop_ev[ok] + weed_ev[ok], 1e-300)
        out["confidence"] = np.where(is_crop[ok], crop_ev[ok], weed_ev[ok]) / evidence
        out["n_points"] = np.clip(np.rint(n_returns[ok]), 0, np.iinfo(np.uint32).max)
        out["last_seen"] = last[ok]
        return out

    def _track(self, plants: np.ndarray, stamp_ns: int, judged: np.ndarray) -> np.ndarray:
        """Give ``plants`` the ids of the tracks they continue, new ids to the others; apply the row prior (to
        the ``judged`` plants by ``rows``, to the others by their track's last verdict); update the tracks."""
        config = self.config
        alive = stamp_ns - self._tracks["last_seen"] <= int(config.track_timeout * _NS)
        tracks, hits, off_row = self._tracks[alive], self._hits[alive], self._off_row[alive]
        matched_track = np.full(plants.size, -1, np.int64)
        if plants.size and tracks.size:
            dist = np.hypot(plants["x"][:, None] - tracks["x"][None, :], plants["y"][:, None] - tracks["y"][None, :])
            # a plant growing into view moves its centre by up to its radius: the gate is at least the smaller radius
            gate = np.maximum(config.association_distance, np.minimum(plants["radius"][:, None], tracks["radius"][None, :]))
            cost = np.where(dist <= gate, dist, 1e6)
            rows, cols = linear_sum_assignment(cost)
            good = dist[rows, cols] <= gate[rows, cols]
            matched_track[rows[good]] = cols[good]
        new = matched_track < 0
        has = ~new
        plants["id"][has] = tracks["id"][matched_track[has]]
        plants["first_seen"][has] = tracks["first_seen"][matched_track[has]]
        plants["id"][new] = np.arange(self._next_id, self._next_id + int(new.sum()), dtype=np.uint32)
        plants["first_seen"][new] = stamp_ns
        self._next_id += int(new.sum())
        kept = np.ones(tracks.size, bool)
        kept[matched_track[has]] = False
        off = np.zeros(plants.size, bool)
        if judged.any():
            verdict = apply_row_prior(plants[judged], self.rows, config.row_tolerance, config.row_outside)
            off[judged] = verdict["label"] != plants["label"][judged]
        inherit = has & ~judged
        off[inherit] = off_row[matched_track[inherit]] & (plants["label"][inherit] == CROP)
        plants["label"][off] = WEED
        current = plants.copy()
        current["last_seen"] = stamp_ns  # a track's last_seen: its last match
        current_hits = np.ones(plants.size, np.int64)
        current_hits[has] += hits[matched_track[has]]
        self._tracks = np.concatenate([tracks[kept], current])
        self._hits = np.concatenate([hits[kept], current_hits])
        self._off_row = np.concatenate([off_row[kept], off])
        order = np.argsort(plants["id"], kind="stable")
        # every plant protects (an unconfirmed crop plant too); only confirmed ones are reported
        plants = treatable_weeds(plants[order], config.crop_protection_radius, config.min_target_confidence)
        return plants[current_hits[order] >= config.confirm_updates]


def _column_links(columns: np.ndarray, reach: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) into the sorted column keys ``columns`` of the columns at most ``reach`` cells apart
    (ground plane; each pair once)."""
    col_cells = _unpack(columns)[:, :2]
    d = np.arange(-reach, reach + 1)
    dx, dy = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
    half = ((dx > 0) | ((dx == 0) & (dy > 0))) & (dx * dx + dy * dy <= reach * reach)
    rows, cols = [], []
    for ox, oy in zip(dx[half], dy[half]):
        target = _pack(np.column_stack([col_cells[:, 0] + ox, col_cells[:, 1] + oy, np.zeros(columns.size, np.int64)]))
        pos = np.minimum(np.searchsorted(columns, target), columns.size - 1)
        hit = columns[pos] == target
        rows.append(np.flatnonzero(hit))
        cols.append(pos[hit])
    i = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    j = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    return i, j


def _enclosing_discs(xy: np.ndarray, group: np.ndarray, use: np.ndarray, groups: np.ndarray, n_groups: int) -> np.ndarray:
    """(n_groups, 3): x, y and radius of the smallest circle enclosing the points ``xy[use]`` of each group in
    ``groups`` (all the group's points where none of them is ``use``); the other groups' rows are NaN."""
    out = np.full((n_groups, 3), np.nan)
    members = np.argsort(group, kind="stable")
    bounds = np.searchsorted(group[members], np.arange(n_groups + 1))
    for g in np.asarray(groups).tolist():  # one call per group
        rows = members[bounds[g]:bounds[g + 1]]
        chosen = rows[use[rows]]
        points = xy[chosen if chosen.size else rows]
        origin = points.mean(axis=0)
        (dx, dy), r = cv2.minEnclosingCircle((points - origin).astype(np.float32))
        out[g] = origin[0] + dx, origin[1] + dy, r
    return out


def protection(plants: np.ndarray) -> np.ndarray:
    """Distance of every plant's centre to the nearest crop plant's extent (centre distance minus the crop's
    radius; +inf without a crop plant; a crop plant's own extent is left out)."""
    crop = plants[plants["label"] == CROP]
    if crop.size == 0 or plants.size == 0:
        return np.full(plants.size, np.inf)
    d = np.hypot(plants["x"][:, None] - crop["x"][None, :], plants["y"][:, None] - crop["y"][None, :])
    d = d - crop["radius"][None, :].astype(np.float64)
    d[plants["id"][:, None] == crop["id"][None, :]] = np.inf
    return d.min(axis=1)


def treatable_weeds(plants: np.ndarray, crop_protection_radius: float, min_target_confidence: float) -> np.ndarray:
    """``plants`` with ``distance_to_crop`` and ``treatable`` set (the crop-protection rule of the module docstring)."""
    out = plants.copy()
    out["distance_to_crop"] = protection(out)
    weed = out["label"] == WEED
    clear = out["distance_to_crop"].astype(np.float64) >= crop_protection_radius + out["radius"].astype(np.float64)
    out["treatable"] = (weed & clear & (out["confidence"] >= min_target_confidence)).astype(np.uint8)
    return out


def plants_cloud(plants: np.ndarray) -> np.ndarray:
    """Plants (``PLANT_DTYPE``) as the ``/weedseg/plants`` cloud rows (``PLANT_CLOUD_DTYPE``, seconds)."""
    out = np.zeros(plants.size, PLANT_CLOUD_DTYPE)
    for name in PLANT_CLOUD_DTYPE.names:
        if name in ("first_seen", "last_seen"):
            out[name] = plants[name] / 1e9
        else:
            out[name] = plants[name]
    return out
