"""Spatial post-processing of per-point labels: plants are contiguous objects (numpy/scipy only).

The per-point classifier decides every point on its own features.  Its costly error, a crop point called
weed (paper 000: the manipulator treats a region larger than the weed, so such a call damages the crop), is
mostly made on the low outer foliage of a crop plant -- points that look like weed on their own but are
connected to a tall crop plant.  Two optional steps over one cloud (one integrated frame) correct that:

1. **k-NN vote** (``knn_neighbours > 0``): every point takes the confidence-weighted majority label of its
   ``knn_neighbours`` nearest neighbours (itself included, within ``knn_radius``).  Removes isolated
   mislabels; a genuine cluster holding most of a point's neighbourhood keeps its label.
2. **plant-component vote** (``component_radius > 0``): points labelled CROP or WEED that are linked by
   chains of steps no longer than ``component_radius`` form one plant object; the whole object becomes WEED
   when WEED holds at least ``weed_share`` of its confidence-weighted votes, else CROP.  A weed growing apart
   from the crop plants (separated by soil) stays its own object and keeps its label; weed-looking foliage
   attached to a crop plant becomes crop.  (A weed touching a crop plant becomes crop too -- which is what
   the cost-sensitive goal asks: it cannot be treated without treating the crop.)

Votes: SOIL, CROP and WEED points vote with weight ``confidence`` (in [0, 1]); UNKNOWN / NO_LABEL points and
points with non-finite coordinates neither vote nor change.  The returned confidence of a changed label is
the winning share of the vote weight (k-NN: among the neighbours; component: within the object).
Both steps are vectorised with :class:`scipy.spatial.cKDTree` (``query`` / ``query_pairs``) and
:func:`scipy.sparse.csgraph.connected_components`; chunks bound the memory of the k-NN step.

Defaults (component vote only, ``component_radius`` 0.03 m, ``weed_share`` 0.5) are the setting measured on
two simulated boxwood validation drives with an SVM trained with class weights soil 1 / crop 5 / weed 1:
crop -> weed 0.02-0.04 % at accuracy 97.9-98.4 %; ~5 ms per integrated cloud of ~12k points.  The k-NN
vote did not help on top of it (it lowered weed recall and, on one drive, accuracy), so it is off.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from weedseg_ros.core.config import param, validate
from weedseg_ros.core.labels import CROP, SOIL, WEED
from weedseg_ros.errors import ConfigError

__all__ = ["SmoothingConfig", "smooth_labels", "knn_vote", "component_vote", "VOTING_CLASSES"]

#: The classes that vote (and can be given by a vote); every other code is left as it is.
VOTING_CLASSES = (SOIL, CROP, WEED)
# Neighbour slots (points x k) per k-NN chunk: bounds the (chunk, k) index / weight arrays.
_KNN_CHUNK_SLOTS = 1 << 20


@dataclasses.dataclass(frozen=True)
class SmoothingConfig:
    """Spatial smoothing of the classified cloud (both steps off = labels unchanged)."""

    knn_neighbours: int = param(
        0, "k of the confidence-weighted k-NN majority vote (the point itself included); 0 = off", min=0, max=256, advanced=True
    )
    knn_radius: float = param(0.05, "neighbours farther than this do not vote in the k-NN step [m]; 0 = no limit",
                              min=0.0, max=5.0, advanced=True)
    component_radius: float = param(
        0.03, "CROP/WEED points closer than this belong to one plant object [m]; 0 = no component vote",
        min=0.0, max=1.0, advanced=True
    )
    weed_share: float = param(
        0.5, "a plant object is WEED only if WEED holds at least this share of its confidence-weighted votes",
        min=0.0, max=1.0, advanced=True
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.component_radius > 0 and self.weed_share <= 0.0:
            raise ConfigError("SmoothingConfig.weed_share must be > 0 (0 would turn every plant object into weed)")

    @property
    def active(self) -> bool:
        """Whether :func:`smooth_labels` changes anything."""
        return self.knn_neighbours > 0 or self.component_radius > 0


def _check_inputs(xyz: np.ndarray, labels: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points = np.asarray(xyz, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ConfigError(f"xyz must be an (N, 3) array, got {points.shape}")
    labels = np.asarray(labels)
    confidence = np.asarray(confidence, dtype=np.float64)
    if labels.shape != (points.shape[0],) or confidence.shape != (points.shape[0],):
        raise ConfigError(f"labels {labels.shape} / confidence {confidence.shape} do not fit {points.shape[0]} points")
    if not np.issubdtype(labels.dtype, np.integer):
        raise ConfigError(f"labels must be integer class codes, got {labels.dtype}")
    weight = np.where(np.isfinite(confidence), np.clip(confidence, 0.0, 1.0), 0.0)
    return points, labels.astype(np.uint8), weight


def knn_vote(xyz: np.ndarray, labels: np.ndarray, confidence: np.ndarray, k: int,
             radius: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Confidence-weighted majority of SOIL / CROP / WEED among each point's ``k`` nearest neighbours.

    Returns ``(labels uint8, confidence float32)``.  Only voting points (finite xyz, a voting class) are
    relabelled; a point whose neighbours cast no weight keeps its label and confidence.
    """
    points, labels, weight = _check_inputs(xyz, labels, confidence)
    out_labels = labels.copy()
    out_conf = np.asarray(confidence, np.float32).copy()
    if k < 1:
        raise ConfigError(f"k={k} must be >= 1")
    voter = np.isin(labels, VOTING_CLASSES) & np.all(np.isfinite(points), axis=1)
    rows = np.flatnonzero(voter)
    if rows.size == 0:
        return out_labels, out_conf
    k = min(int(k), rows.size)
    tree = cKDTree(points[rows])
    # Padded by one "no neighbour" slot (index rows.size from cKDTree) that has weight 0.
    neighbour_label = np.append(labels[rows], np.uint8(255))
    neighbour_weight = np.append(weight[rows], 0.0)
    bound = radius if radius > 0 else np.inf
    chunk = max(1, _KNN_CHUNK_SLOTS // k)
    for start in range(0, rows.size, chunk):
        stop = min(rows.size, start + chunk)
        _, index = tree.query(points[rows[start:stop]], k=k, distance_upper_bound=bound)
        index = np.asarray(index).reshape(stop - start, k)
        slot_label, slot_weight = neighbour_label[index], neighbour_weight[index]
        votes = np.stack([np.sum(slot_weight * (slot_label == c), axis=1) for c in VOTING_CLASSES], axis=1)
        total = votes.sum(axis=1)
        winner = np.argmax(votes, axis=1)
        decided = total > 0
        target = rows[start:stop][decided]
        out_labels[target] = np.asarray(VOTING_CLASSES, np.uint8)[winner[decided]]
        out_conf[target] = (votes[decided, winner[decided]] / total[decided]).astype(np.float32)
    return out_labels, out_conf


def component_vote(xyz: np.ndarray, labels: np.ndarray, confidence: np.ndarray, radius: float,
                   weed_share: float) -> tuple[np.ndarray, np.ndarray]:
    """One label per plant object: CROP/WEED points linked within ``radius`` share the object's vote.

    The object is WEED if WEED holds at least ``weed_share`` of the confidence of its points, else CROP.
    Returns ``(labels uint8, confidence float32)``; objects whose points all have confidence 0 are unchanged.
    """
    points, labels, weight = _check_inputs(xyz, labels, confidence)
    out_labels = labels.copy()
    out_conf = np.asarray(confidence, np.float32).copy()
    if radius <= 0:
        raise ConfigError(f"radius={radius} must be > 0")
    plant = np.flatnonzero(np.isin(labels, (CROP, WEED)) & np.all(np.isfinite(points), axis=1))
    if plant.size == 0:
        return out_labels, out_conf
    pairs = cKDTree(points[plant]).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(pairs.shape[0], np.int8), (pairs[:, 0], pairs[:, 1])), shape=(plant.size, plant.size))
    n_objects, obj = connected_components(graph, directed=False)
    w, is_weed = weight[plant], labels[plant] == WEED
    weed_votes = np.bincount(obj, weights=w * is_weed, minlength=n_objects)
    total = np.bincount(obj, weights=w, minlength=n_objects)
    share = np.divide(weed_votes, total, out=np.zeros(n_objects), where=total > 0)
    object_label = np.where(share >= weed_share, WEED, CROP).astype(np.uint8)
    object_conf = np.where(object_label == WEED, share, 1.0 - share)
    decided = total[obj] > 0
    out_labels[plant[decided]] = object_label[obj[decided]]
    out_conf[plant[decided]] = object_conf[obj[decided]].astype(np.float32)
    return out_labels, out_conf


def smooth_labels(xyz: np.ndarray, labels: np.ndarray, confidence: np.ndarray,
                  config: SmoothingConfig) -> tuple[np.ndarray, np.ndarray]:
    """The configured steps (k-NN vote, then plant-component vote) over one cloud's points.

    ``xyz`` (N, 3) positions of one cloud (e.g. one integrated frame in odom), ``labels`` (N,) class codes
    and ``confidence`` (N,) in [0, 1] as the classifier gave them.  Returns new ``(labels uint8,
    confidence float32)``; the inputs are not modified.
    """
    points, codes, _ = _check_inputs(xyz, labels, confidence)
    out_labels, out_conf = codes.copy(), np.asarray(confidence, np.float32).copy()
    if config.knn_neighbours > 0:
        out_labels, out_conf = knn_vote(points, out_labels, out_conf, config.knn_neighbours, config.knn_radius)
    if config.component_radius > 0:
        out_labels, out_conf = component_vote(points, out_labels, out_conf, config.component_radius,
                                              config.weed_share)
    return out_labels, out_conf
