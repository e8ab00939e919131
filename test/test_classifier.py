"""Parity of the numpy classifiers with scikit-learn, plus their input checks and confidence semantics."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import KMeans
from sklearn.mixture import GaussianMixture
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from weedseg_ros.core.classifier import (
    GmmClassifier,
    KMeansClassifier,
    SvmClassifier,
    classifier_from_arrays,
)
from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN, WEED
from weedseg_ros.errors import ConfigError, ModelFileError

CODES = np.array([SOIL, CROP, WEED], np.uint8)


def _three_class_data(rng: np.random.Generator, n: int, n_features: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping classes, so there are many support vectors and points near the boundaries."""
    X = rng.normal(size=(n, n_features))
    y = np.argmax(X[:, :3] + 0.6 * rng.normal(size=(n, 3)), axis=1)
    X[:, 3:] *= 5.0  # unscaled columns: the stored scaler must matter
    return X, y


def _export_svc(svc: SVC, scaler: StandardScaler, codes: np.ndarray) -> SvmClassifier:
    dual, intercept = svc.dual_coef_, svc.intercept_
    if len(svc.classes_) == 2:  # scikit-learn publishes binary SVMs negated w.r.t. libsvm
        dual, intercept = -dual, -intercept
    return SvmClassifier(
        svc.support_vectors_, dual, intercept, svc.n_support_, svc._gamma, codes[svc.classes_],
        scaler.mean_, scaler.scale_,
    )


@pytest.fixture(scope="module")
def svm_setup():
    rng = np.random.default_rng(1)
    X, y = _three_class_data(rng, 3000)
    scaler = StandardScaler().fit(X)
    svc = SVC(C=2.0, gamma=0.3, kernel="rbf", decision_function_shape="ovo").fit(scaler.transform(X), y)
    X_test, _ = _three_class_data(rng, 6000)
    return svc, scaler, X_test


def test_svm_matches_sklearn_labels_three_classes(svm_setup):
    svc, scaler, X_test = svm_setup
    model = _export_svc(svc, scaler, CODES)
    labels, confidence = model.predict(X_test.astype(np.float32))
    expected = CODES[svc.predict(scaler.transform(X_test))]
    assert X_test.shape[0] >= 5000
    assert np.mean(labels == expected) >= 0.999
    assert labels.dtype == np.uint8 and confidence.dtype == np.float32
    assert np.all((confidence >= 0) & (confidence <= 1))


def test_svm_decision_values_match_sklearn_ovo(svm_setup):
    svc, scaler, X_test = svm_setup
    model = _export_svc(svc, scaler, CODES)
    ours = model.decision_function(X_test[:2000].astype(np.float32))
    theirs = svc.decision_function(scaler.transform(X_test[:2000]))
    np.testing.assert_allclose(ours, theirs, atol=2e-3)


def test_svm_chunking_does_not_change_results(svm_setup):
    svc, scaler, X_test = svm_setup
    small = _export_svc(svc, scaler, CODES)
    small.chunk_size = 7
    big = _export_svc(svc, scaler, CODES)
    a = small.predict(X_test[:500].astype(np.float32))
    b = big.predict(X_test[:500].astype(np.float32))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_allclose(a[1], b[1], atol=2e-4)  # float32 BLAS sums differ slightly per block size


def test_svm_binary_matches_sklearn():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(1500, 4))
    y = (X[:, 0] + 0.5 * rng.normal(size=1500) > 0).astype(int)
    scaler = StandardScaler().fit(X)
    svc = SVC(C=1.0, gamma=0.5).fit(scaler.transform(X), y)
    codes = np.array([SOIL, CROP], np.uint8)
    model = _export_svc(svc, scaler, codes)
    X_test = rng.normal(size=(5000, 4))
    labels, _ = model.predict(X_test.astype(np.float32))
    assert np.mean(labels == codes[svc.predict(scaler.transform(X_test))]) >= 0.999


def _hand_svm(intercepts: list[float]) -> SvmClassifier:
    """Three classes, one support vector each, zero dual coefficients: votes are set by the intercepts."""
    return SvmClassifier(
        support_vectors=np.eye(3), dual_coef=np.zeros((2, 3)), intercept=np.array(intercepts),
        n_support=np.array([1, 1, 1]), gamma=1.0, classes=CODES,
    )


def test_svm_vote_order_and_tie_breaking_by_hand():
    X = np.zeros((1, 3), np.float32)
    # pairs (0,1), (0,2), (1,2): positive -> first class of the pair.
    assert _hand_svm([1.0, 1.0, 1.0]).predict(X)[0][0] == SOIL  # class 0 wins twice
    assert _hand_svm([-1.0, 1.0, 1.0]).predict(X)[0][0] == CROP  # 1 beats 0 and 2
    assert _hand_svm([1.0, -1.0, -1.0]).predict(X)[0][0] == WEED  # 2 beats 0 and 1 -> two votes
    # A 3-cycle (0>1, 2>0, 1>2): one vote each; libsvm gives the lowest index.
    assert _hand_svm([1.0, -1.0, 1.0]).predict(X)[0][0] == SOIL
    # A decision value of exactly 0 votes for the second class of the pair.
    assert _hand_svm([0.0, 0.0, 0.0]).predict(X)[0][0] == WEED


def test_svm_confidence_modes_and_unknown_threshold():
    X = np.zeros((1, 3), np.float32)
    clear = _hand_svm([3.0, 3.0, 0.5])
    labels, conf = clear.predict(X)
    # min over the winner's pairs (0,1)=3 and (0,2)=3 of sigmoid(2 d)
    assert conf[0] == pytest.approx(1.0 / (1.0 + np.exp(-6.0)), rel=1e-5)
    cycle = _hand_svm([1.0, -1.0, 1.0])
    assert cycle.predict(X)[1][0] < 0.5  # the winner lost one of its pairs
    votes = SvmClassifier(np.eye(3), np.zeros((2, 3)), np.array([1.0, -1.0, 1.0]), np.array([1, 1, 1]), 1.0, CODES,
                          confidence="votes")
    assert votes.predict(X)[1][0] == pytest.approx(0.5)
    labels, conf = cycle.predict(X, unknown_below=0.6)
    assert labels[0] == UNKNOWN and conf[0] < 0.6


def test_non_finite_rows_become_unknown(svm_setup):
    svc, scaler, X_test = svm_setup
    model = _export_svc(svc, scaler, CODES)
    X = X_test[:10].astype(np.float32)
    X[3, 2] = np.nan
    X[5, 0] = np.inf
    labels, conf = model.predict(X)
    assert labels[3] == UNKNOWN and labels[5] == UNKNOWN and conf[3] == 0 and conf[5] == 0
    assert np.all(labels[[0, 1, 2, 4]] != UNKNOWN)


def test_bad_inputs_raise_typed_errors():
    model = _hand_svm([1.0, 1.0, 1.0])
    with pytest.raises(ConfigError):
        model.predict(np.zeros((4, 5), np.float32))
    with pytest.raises(ConfigError):
        model.predict(np.zeros(3, np.float32))
    with pytest.raises(ConfigError):
        model.predict(np.zeros((1, 3)), unknown_below=1.5)
    with pytest.raises(ModelFileError):
        SvmClassifier(np.eye(3), np.zeros((2, 4)), np.zeros(3), np.array([1, 1, 1]), 1.0, CODES)
    with pytest.raises(ModelFileError):
        SvmClassifier(np.eye(3), np.zeros((2, 3)), np.zeros(3), np.array([1, 1, 1]), -1.0, CODES)
    with pytest.raises(ModelFileError):
        SvmClassifier(np.eye(3), np.zeros((2, 3)), np.zeros(3), np.array([1, 1, 1]), 1.0, np.array([0, 1, 77]))
    with pytest.raises(ModelFileError):
        classifier_from_arrays("svm", {"support_vectors": np.eye(3)})
    with pytest.raises(ModelFileError):
        classifier_from_arrays("forest", {})


@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_gmm_matches_sklearn(covariance_type):
    rng = np.random.default_rng(3)
    X, _ = _three_class_data(rng, 4000, n_features=4)
    scaler = StandardScaler().fit(X)
    gmm = GaussianMixture(n_components=5, covariance_type=covariance_type, random_state=0).fit(scaler.transform(X))
    component_classes = np.array([SOIL, CROP, WEED, CROP, SOIL], np.uint8)
    model = GmmClassifier(gmm.weights_, gmm.means_, gmm.precisions_cholesky_, covariance_type, component_classes,
                          scaler.mean_, scaler.scale_)
    X_test, _ = _three_class_data(rng, 5000, n_features=4)
    labels, confidence = model.predict(X_test.astype(np.float32))
    resp = gmm.predict_proba(scaler.transform(X_test))
    expected = component_classes[np.argmax(resp, axis=1)]
    assert np.mean(labels == expected) >= 0.999
    class_posterior = np.stack([resp[:, component_classes == c].sum(axis=1) for c in model.classes], axis=1)
    np.testing.assert_allclose(model.predict_proba(X_test.astype(np.float32)), class_posterior, atol=1e-3)
    picked = class_posterior[np.arange(len(labels)), np.searchsorted(model.classes, labels)]
    np.testing.assert_allclose(confidence, picked, atol=1e-3)


def test_kmeans_matches_sklearn_and_confidence_by_hand():
    rng = np.random.default_rng(4)
    X, _ = _three_class_data(rng, 3000, n_features=3)
    km = KMeans(n_clusters=4, n_init=3, random_state=0).fit(X)
    centre_classes = np.array([SOIL, CROP, WEED, CROP], np.uint8)
    model = KMeansClassifier(km.cluster_centers_, centre_classes)
    X_test, _ = _three_class_data(rng, 5000, n_features=3)
    labels, _ = model.predict(X_test.astype(np.float32))
    assert np.mean(labels == centre_classes[km.predict(X_test)]) >= 0.999
    hand = KMeansClassifier(np.array([[0.0], [4.0]]), np.array([SOIL, CROP], np.uint8))
    labels, conf = hand.predict(np.array([[1.0], [2.0], [4.0]], np.float32))
    np.testing.assert_array_equal(labels[[0, 2]], [SOIL, CROP])
    np.testing.assert_allclose(conf, [3.0 / 4.0, 0.5, 1.0], rtol=1e-6)


def test_arrays_round_trip_for_every_kind(svm_setup):
    svc, scaler, X_test = svm_setup
    X = X_test[:300].astype(np.float32)
    models = [
        _export_svc(svc, scaler, CODES),
        KMeansClassifier(np.array([[0.0] * 6, [1.0] * 6]), np.array([SOIL, WEED], np.uint8)),
        GmmClassifier(np.array([0.5, 0.5]), np.zeros((2, 6)) + [[0.0], [1.0]], np.ones((2, 6)), "diag",
                      np.array([SOIL, CROP], np.uint8)),
    ]
    for model in models:
        rebuilt = classifier_from_arrays(model.kind, model.to_arrays())
        np.testing.assert_array_equal(rebuilt.predict(X)[0], model.predict(X)[0])


def test_svm_pair_order_with_many_classes_matches_sklearn():
    """Four classes (six pairs) exercise libsvm's pair order beyond the three-class case; codes are mapped."""
    rng = np.random.default_rng(5)
    X = rng.normal(size=(2000, 5))
    y = np.argmax(X[:, :4] + 0.8 * rng.normal(size=(2000, 4)), axis=1)
    scaler = StandardScaler().fit(X)
    svc = SVC(C=3.0, gamma=0.3, decision_function_shape="ovo").fit(scaler.transform(X), y)
    codes = np.array([SOIL, CROP, WEED, UNKNOWN], np.uint8)
    model = _export_svc(svc, scaler, codes)
    X_test = rng.normal(size=(5000, 5))
    np.testing.assert_allclose(model.decision_function(X_test.astype(np.float32)),
                               svc.decision_function(scaler.transform(X_test)), atol=2e-3)
    labels, _ = model.predict(X_test.astype(np.float32))
    assert np.mean(labels == codes[svc.predict(scaler.transform(X_test))]) >= 0.999


def test_gmm_unknown_threshold_uses_the_class_posterior():
    model = GmmClassifier(np.array([0.5, 0.5]), np.array([[-1.0], [1.0]]), np.ones((2, 1)), "diag",
                          np.array([SOIL, CROP], np.uint8))
    labels, conf = model.predict(np.array([[-3.0], [0.0], [3.0]], np.float32), unknown_below=0.9)
    np.testing.assert_array_equal(labels, [SOIL, UNKNOWN, CROP])
    assert conf[1] == pytest.approx(0.5, abs=1e-6)
    assert conf[0] == pytest.approx(1.0 / (1.0 + np.exp(-6.0)), rel=1e-5)  # log-odds 2 * 3 * 1 for unit vars


def test_svm_decision_values_match_sklearn_where_large_c_terms_cancel():
    """C = 100 with a small gamma: kernel values ~1 and thousands of +-C dual terms; the sums must not drift."""
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    from weedseg_ros.tools.training import export_svm

    rng = np.random.default_rng(1)
    features, n = 46, 3000
    y = rng.integers(0, 3, n)
    X = rng.normal(size=(n, features))
    X[:, :4] += 0.5 * y[:, None]
    scaler = StandardScaler().fit(X)
    svc = SVC(kernel="rbf", C=100.0, gamma=0.3 / features, decision_function_shape="ovo").fit(scaler.transform(X), y)
    ours = export_svm(scaler, svc)
    test = rng.normal(size=(10000, features))
    test[:, :4] += 0.5 * rng.integers(0, 3, 10000)[:, None]
    test = test.astype(np.float32)
    reference = svc.decision_function(scaler.transform(test.astype(np.float64)))
    decisions = ours.decision_function(test)
    assert np.max(np.abs(decisions - reference)) < 1e-2  # float32 sums away from the boundaries
    assert np.count_nonzero(np.sign(decisions) != np.sign(reference)) == 0  # float32 sums alone: 9 sign flips
    labels, _ = ours.predict(test)
    assert np.count_nonzero(labels != svc.predict(scaler.transform(test.astype(np.float64)))) == 0  # alone: 7
