"""Automatic plant / non-plant labels from two clusterings (paper 001, section IV-D1), as pure functions.

Paper 001 builds its "ground truth" without hand labels: a Gaussian mixture and K-means each split the
points into two clusters on the colour indices TGI and VARI; each clustering is mapped so that *plant* is the
cluster with the higher mean TGI; where both agree the label is kept, where they disagree the GMM label wins
if its probability exceeds 0.88, otherwise the K-means label is taken.  The scikit-learn fitting lives in
``tools/training.py``; this module only combines the results, so the rule is testable by hand.
"""

from __future__ import annotations

import numpy as np

from weedseg_ros.core.labels import CLASS_NAMES, CROP, SOIL
from weedseg_ros.errors import ConfigError, TrainingDataError

__all__ = ["plant_clusters_by_tgi", "agreement_rule", "auto_labels", "GMM_PROBABILITY_THRESHOLD"]

GMM_PROBABILITY_THRESHOLD = 0.88  # paper 001


def _int_vector(values: object, name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.ndim != 1 or not (np.issubdtype(array.dtype, np.integer) or array.dtype == bool):
        raise ConfigError(f"{name} must be a 1-D integer (or bool) array, got {array.shape} {array.dtype}")
    return array


def plant_clusters_by_tgi(cluster_ids: np.ndarray, tgi: np.ndarray) -> np.ndarray:
    """Boolean plant mask: points of the cluster with the highest mean TGI (every other cluster is non-plant).

    Non-finite TGI values are ignored when ranking the clusters.
    """
    ids = _int_vector(cluster_ids, "cluster_ids")
    tgi = np.asarray(tgi, np.float64)
    if tgi.shape != ids.shape:
        raise ConfigError(f"tgi {tgi.shape} and cluster_ids {ids.shape} differ in length")
    finite = np.isfinite(tgi)
    clusters = np.unique(ids[finite])
    if clusters.size == 0:
        return np.zeros(ids.shape, bool)
    if clusters.size == 1:  # "the greener cluster" means nothing: every point would be called plant
        raise TrainingDataError("the clustering found one colour cluster only: automatic labels need plants and "
                                "soil in view (or hand / ground-truth labels)")
    means = np.array([tgi[finite & (ids == c)].mean() for c in clusters])  # a loop over clusters (2), not points
    return ids == clusters[int(np.argmax(means))]


def agreement_rule(
    gmm_plant: np.ndarray,
    kmeans_plant: np.ndarray,
    gmm_probability: np.ndarray,
    threshold: float = GMM_PROBABILITY_THRESHOLD,
) -> np.ndarray:
    """Combined plant mask: agreement -> that label; disagreement -> GMM if its probability > threshold else K-means.

    ``gmm_probability`` is the GMM's posterior probability of the cluster it assigned (its confidence).
    """
    gmm = _int_vector(gmm_plant, "gmm_plant").astype(bool)
    kmeans = _int_vector(kmeans_plant, "kmeans_plant").astype(bool)
    probability = np.asarray(gmm_probability, np.float64)
    if not (gmm.shape == kmeans.shape == probability.shape):
        raise ConfigError(f"label arrays differ in length: {gmm.shape}, {kmeans.shape}, {probability.shape}")
    if not 0.0 <= threshold <= 1.0:
        raise ConfigError(f"threshold={threshold!r} must be in [0, 1]")
    trust_gmm = probability > threshold  # NaN probability -> K-means
    return np.where(gmm == kmeans, gmm, np.where(trust_gmm, gmm, kmeans))


def auto_labels(
    gmm_clusters: np.ndarray,
    kmeans_clusters: np.ndarray,
    gmm_probability: np.ndarray,
    tgi: np.ndarray,
    *,
    threshold: float = GMM_PROBABILITY_THRESHOLD,
    plant_code: int = CROP,
    non_plant_code: int = SOIL,
) -> np.ndarray:
    """uint8 class codes from raw cluster ids of both clusterings (mapped by TGI, then the agreement rule).

    With colour indices alone crop and weed cannot be told apart, so plants get ``plant_code`` (CROP by
    default: a model trained on these labels is a plant / soil classifier, as in paper 001).
    """
    for code, name in ((plant_code, "plant_code"), (non_plant_code, "non_plant_code")):
        if code not in CLASS_NAMES:
            raise ConfigError(f"{name}={code!r} is not a class code of core/labels.py")
    gmm_plant = plant_clusters_by_tgi(gmm_clusters, tgi)
    kmeans_plant = plant_clusters_by_tgi(kmeans_clusters, tgi)
    plant = agreement_rule(gmm_plant, kmeans_plant, gmm_probability, threshold)
    return np.where(plant, plant_code, non_plant_code).astype(np.uint8)
