"""Paper 001's GMM / K-means agreement rule, checked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from weedseg_ros.core.autolabel import agreement_rule, auto_labels, plant_clusters_by_tgi
from weedseg_ros.core.labels import CROP, SOIL, WEED
from weedseg_ros.errors import ConfigError, TrainingDataError


def test_plant_is_the_cluster_with_the_higher_mean_tgi():
    ids = np.array([0, 0, 1, 1, 1])
    tgi = np.array([0.30, 0.20, -0.10, 0.00, np.nan])
    np.testing.assert_array_equal(plant_clusters_by_tgi(ids, tgi), [True, True, False, False, False])
    # the cluster numbering does not matter
    np.testing.assert_array_equal(plant_clusters_by_tgi(1 - ids, tgi), [True, True, False, False, False])
    assert not plant_clusters_by_tgi(ids, np.full(5, np.nan)).any()
    with pytest.raises(TrainingDataError, match="one colour cluster"):  # all one colour: no "greener" cluster
        plant_clusters_by_tgi(np.zeros(5, int), tgi)


def test_agreement_rule_by_hand():
    gmm = np.array([1, 0, 1, 1, 0, 0], bool)
    kmeans = np.array([1, 0, 0, 0, 1, 1], bool)
    probability = np.array([0.5, 0.5, 0.95, 0.88, 0.90, 0.10])
    # agree, agree, disagree & p>0.88 -> GMM, p == 0.88 is not > -> K-means, p>0.88 -> GMM, p low -> K-means
    expected = np.array([1, 0, 1, 0, 0, 1], bool)
    np.testing.assert_array_equal(agreement_rule(gmm, kmeans, probability), expected)
    # a different threshold changes only the disagreeing points
    np.testing.assert_array_equal(agreement_rule(gmm, kmeans, probability, threshold=0.05), [1, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(agreement_rule(gmm, kmeans, probability, threshold=1.0), [1, 0, 0, 0, 1, 1])


def test_auto_labels_combines_mapping_and_rule():
    tgi = np.array([0.4, 0.3, -0.2, -0.1, 0.2, -0.3])
    gmm_clusters = np.array([2, 2, 5, 5, 2, 5])  # plant = 2 (higher TGI)
    kmeans_clusters = np.array([0, 0, 1, 1, 1, 1])  # plant = 0
    probability = np.array([0.99, 0.99, 0.99, 0.99, 0.70, 0.99])
    labels = auto_labels(gmm_clusters, kmeans_clusters, probability, tgi)
    # point 4: GMM says plant with p 0.70 <= 0.88, K-means says non-plant -> non-plant
    np.testing.assert_array_equal(labels, [CROP, CROP, SOIL, SOIL, SOIL, SOIL])
    assert labels.dtype == np.uint8
    assert auto_labels(gmm_clusters, kmeans_clusters, probability, tgi, plant_code=WEED)[0] == WEED


def test_bad_inputs_raise_config_error():
    with pytest.raises(ConfigError):
        agreement_rule(np.ones(3, bool), np.ones(2, bool), np.ones(3))
    with pytest.raises(ConfigError):
        agreement_rule(np.ones(3, bool), np.ones(3, bool), np.ones(3), threshold=2.0)
    with pytest.raises(ConfigError):
        plant_clusters_by_tgi(np.array([0.5, 1.5]), np.array([0.1, 0.2]))
    with pytest.raises(ConfigError):
        auto_labels(np.zeros(2, int), np.zeros(2, int), np.ones(2), np.ones(2), plant_code=42)
