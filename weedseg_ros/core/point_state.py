"""Per-point state across frames: which points an image observes, and each point's fused label.

A lidar return stays in the integration buffer for up to ``max_scans`` frames, so it is in ten consecutive
integrated clouds.  The scan integrator gives each return a ``point_id`` (UINT32, unique while it lives in the
buffer); with it the graph does per-point work once per *observation* instead of once per frame:

* :class:`ObservationTracker` (feature extractor) decides which points of a coloured buffer this image
  observes: a visible point whose pixel lies at least ``min_margin`` px inside the image (default 0: at
  first sight) is observed the first time it is seen so, and, with ``better_margin`` > 0 (default 0: off),
  once more when a later image has it at least that far inside (a better view, e.g. with whole texture
  windows).  So a point is observed once (at most twice), and each frame costs its newly seen points.  The
  feature extractor computes features for those rows only (its neighbourhoods still use the whole buffer)
  and publishes them; the classifier classifies those rows only.
* :class:`LabelFusion` (classifier) keeps, per point, the confidence-weighted votes of its observations:
  evidence ``e_c = sum of the confidences of the observations labelled c`` for c in SOIL, CROP, WEED.  The
  fused label is ``argmax e_c`` (the lower class code wins a tie: SOIL before CROP before WEED, as the
  classifiers break ties), its ``confidence`` is ``e_label / n_obs`` (the mean over all observations of
  the confidence given to that label: agreeing observations keep the classifier's confidence, a
  disagreeing one lowers it) and ``n_obs`` is how many observations gave a class.  A point never observed,
  or whose observations all failed (non-finite features), is UNKNOWN with confidence 0 and ``n_obs`` 0.

:class:`SeenPoints` (colouriser) keeps the buffer's points that some image has seen, so the coloured cloud,
and with it the classified cloud, holds every point the camera has seen while it is in the buffer, each
with its label, not only the points of the current image.

All three keep state only for the points of the newest buffer: a point that left the buffer is forgotten with
the next frame, and ``reset()`` (a clock jump: the integrator restarts and its ids with it) forgets all.
Everything is vectorised over sorted id arrays (no per-point Python).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from weedseg_ros.core.config import param, validate
from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN, WEED
from weedseg_ros.errors import ConfigError, PointCloudFormatError

__all__ = [
    "POINT_ID_FIELD",
    "N_OBS_FIELD",
    "ObservationConfig",
    "ObservationTracker",
    "SeenPoints",
    "LabelFusion",
    "pixel_margin",
    "lookup_ids",
    "point_ids",
]

#: UINT32 identity of a lidar return while it lives in the integration buffer (scan integrator).
POINT_ID_FIELD = "point_id"
#: UINT16 in the classified cloud: observations the fused label rests on.
N_OBS_FIELD = "n_obs"

#: The classes that observations vote for, in tie-breaking order.
FUSED_CLASSES = np.array([SOIL, CROP, WEED], np.uint8)
_N_OBS_MAX = np.iinfo(np.uint16).max


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    """When an image observes a point (see the module docstring)."""

    min_margin: float = param(
        0.0, "a visible point is observed once its pixel lies this far inside the image [px] (0: at first sight; "
        "a point never seen so far inside stays unclassified)", min=0.0, max=10000.0, advanced=True)
    better_margin: float = param(
        0.0, "observed once more when a later image has it this far inside [px] (e.g. 16: a view with whole "
        "texture windows; costs about a fifth more work per frame); 0 = the first view only", min=0.0, max=10000.0, advanced=True)

    def __post_init__(self) -> None:
        validate(self)
        if 0.0 < self.better_margin <= self.min_margin:
            raise ConfigError(f"ObservationConfig.better_margin={self.better_margin} must exceed min_margin="
                              f"{self.min_margin} (or be 0: first view only)")


def point_ids(cloud: np.ndarray) -> np.ndarray | None:
    """The flat ``point_id`` column as uint32, or None when the cloud has no such field."""
    flat = cloud.reshape(-1)
    if POINT_ID_FIELD not in (flat.dtype.names or ()):
        return None
    ids = np.asarray(flat[POINT_ID_FIELD])
    if ids.dtype.kind not in "iu":
        raise PointCloudFormatError(f"'{POINT_ID_FIELD}' must be an integer field, got {ids.dtype}")
    return ids.astype(np.uint32, copy=False)


def pixel_margin(u: np.ndarray, v: np.ndarray, visible: np.ndarray, width: int, height: int) -> np.ndarray:
    """Distance [px] of each visible point's pixel to the nearest image border (NaN where not visible)."""
    u = np.asarray(u, np.float32)
    v = np.asarray(v, np.float32)
    with np.errstate(invalid="ignore"):
        margin = np.minimum(np.minimum(u, np.float32(width - 1) - u), np.minimum(v, np.float32(height - 1) - v))
    return np.where(np.asarray(visible, bool) & np.isfinite(margin), margin, np.float32(np.nan)).astype(np.float32)


def lookup_ids(known_ids: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(found, position)``: whether each of ``ids`` is in the sorted ``known_ids`` and where (``position`` is
    only meaningful where ``found``)."""
    if known_ids.size == 0:
        return np.zeros(ids.shape[0], bool), np.zeros(ids.shape[0], np.intp)
    position = np.searchsorted(known_ids, ids)
    clipped = np.minimum(position, known_ids.size - 1)
    return known_ids[clipped] == ids, clipped


class SeenPoints:
    """The points of the integration buffer that some camera image has seen (colouriser).

    :meth:`update` takes the whole buffer's ids and this image's visibility and returns the rows seen now or
    by an earlier image; the state then holds exactly the seen points of that buffer (a point that left the
    buffer is forgotten).
    """

    def __init__(self) -> None:
        self._ids = np.zeros(0, np.uint32)

    def __len__(self) -> int:
        return int(self._ids.size)

    def reset(self) -> None:
        """Forget every point (a clock jump)."""
        self._ids = np.zeros(0, np.uint32)

    def update(self, ids: np.ndarray, visible: np.ndarray) -> np.ndarray:
        """Boolean mask of the rows of ``ids`` that are ``visible`` now or were seen before."""
        ids = np.asarray(ids, np.uint32).reshape(-1)
        visible = np.asarray(visible, bool).reshape(-1)
        if visible.shape != ids.shape:
            raise PointCloudFormatError(f"{ids.size} point ids but {visible.size} visibility flags")
        found, _ = lookup_ids(self._ids, ids)
        seen = found | visible
        self._ids = np.unique(ids[seen])
        return seen


class ObservationTracker:
    """Which points of each coloured buffer an image observes (state: the best margin seen per point)."""

    def __init__(self, config: ObservationConfig | None = None) -> None:
        self.config = config if config is not None else ObservationConfig()
        self._ids = np.zeros(0, np.uint32)
        self._best = np.zeros(0, np.float32)  # best margin at which the point was observed (NaN: never)

    def __len__(self) -> int:
        return int(self._ids.size)

    def reset(self) -> None:
        """Forget every point (a clock jump: the integrator restarts, and its ids with it)."""
        self._ids = np.zeros(0, np.uint32)
        self._best = np.zeros(0, np.float32)

    def select(self, ids: np.ndarray, margin: np.ndarray) -> np.ndarray:
        """Boolean mask of the rows this image observes; the state then holds exactly the points of ``ids``.

        ``ids`` (N,) the buffer's point ids, ``margin`` (N,) from :func:`pixel_margin` (NaN = not visible).
        """
        ids = np.asarray(ids, np.uint32).reshape(-1)
        margin = np.asarray(margin, np.float32).reshape(-1)
        if margin.shape != ids.shape:
            raise PointCloudFormatError(f"{ids.size} point ids but {margin.size} margins")
        cfg = self.config
        found, position = lookup_ids(self._ids, ids)
        best = np.full(ids.size, np.nan, np.float32)
        best[found] = self._best[position[found]]
        with np.errstate(invalid="ignore"):
            usable = margin >= cfg.min_margin  # False for NaN
            first = usable & np.isnan(best)
            better = (usable & (margin >= cfg.better_margin) & (best < cfg.better_margin)) if cfg.better_margin > 0 \
                else np.zeros(ids.size, bool)
        observed = first | better
        best = np.where(observed, margin, best)
        unique, inverse = np.unique(ids, return_inverse=True)  # a repeated id has one entry
        inverse = inverse.reshape(-1)
        kept = np.full(unique.size, np.nan, np.float32)
        with np.errstate(invalid="ignore"):  # a repeated id keeps its best margin
            np.fmax.at(kept, inverse, best)
        self._ids, self._best = unique, kept
        return observed


class LabelFusion:
    """Confidence-weighted votes of every point's observations (see the module docstring)."""

    def __init__(self) -> None:
        self._ids = np.zeros(0, np.uint32)
        self._evidence = np.zeros((0, FUSED_CLASSES.size), np.float32)
        self._n_obs = np.zeros(0, np.uint16)

    def __len__(self) -> int:
        return int(self._ids.size)

    def reset(self) -> None:
        """Forget every point."""
        self.__init__()

    def add(self, ids: np.ndarray, labels: np.ndarray, confidence: np.ndarray) -> None:
        """Add observations: one row per observed point (its class code and confidence in [0, 1]).

        Rows labelled other than SOIL/CROP/WEED (UNKNOWN: features not finite) add nothing.
        """
        ids = np.asarray(ids, np.uint32).reshape(-1)
        labels = np.asarray(labels).reshape(-1)
        confidence = np.asarray(confidence, np.float32).reshape(-1)
        if not (ids.shape == labels.shape == confidence.shape):
            raise PointCloudFormatError(f"{ids.size} ids, {labels.size} labels, {confidence.size} confidences")
        column = np.searchsorted(FUSED_CLASSES, labels)
        voting = (column < FUSED_CLASSES.size) & (FUSED_CLASSES[np.minimum(column, FUSED_CLASSES.size - 1)] == labels)
        if not np.any(voting):
            return
        ids, column, confidence = ids[voting], column[voting], np.clip(confidence[voting], 0.0, 1.0)
        new_ids = np.setdiff1d(ids, self._ids, assume_unique=False)
        if new_ids.size:
            merged = np.concatenate([self._ids, new_ids])
            order = np.argsort(merged, kind="stable")
            self._ids = merged[order]
            self._evidence = np.concatenate([self._evidence, np.zeros((new_ids.size, FUSED_CLASSES.size), np.float32)])[order]
            self._n_obs = np.concatenate([self._n_obs, np.zeros(new_ids.size, np.uint16)])[order]
        _, position = lookup_ids(self._ids, ids)
        np.add.at(self._evidence, (position, column), confidence)
        counts = np.bincount(position, minlength=self._ids.size)
        self._n_obs = np.minimum(self._n_obs.astype(np.int64) + counts, _N_OBS_MAX).astype(np.uint16)

    def fused(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(labels uint8, confidence float32, n_obs uint16)`` for the buffer's ``ids``; the state then holds
        only the points of ``ids`` (the others left the buffer)."""
        ids = np.asarray(ids, np.uint32).reshape(-1)
        found, position = lookup_ids(self._ids, ids)
        n = ids.size
        labels = np.full(n, UNKNOWN, np.uint8)
        confidence = np.zeros(n, np.float32)
        n_obs = np.zeros(n, np.uint16)
        rows = np.flatnonzero(found)
        if rows.size:
            evidence = self._evidence[position[rows]]
            count = self._n_obs[position[rows]]
            best = np.argmax(evidence, axis=1)  # first maximum: the lower class code wins a tie
            labels[rows] = FUSED_CLASSES[best]
            confidence[rows] = evidence[np.arange(rows.size), best] / np.maximum(count, 1)
            n_obs[rows] = count
        keep = np.zeros(self._ids.size, bool)
        keep[position[rows]] = True
        self._ids, self._evidence, self._n_obs = self._ids[keep], self._evidence[keep], self._n_obs[keep]
        return labels, confidence, n_obs
