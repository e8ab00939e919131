"""On-robot inference of trained classifiers from plain arrays (numpy only, no scikit-learn).

Training happens offline with scikit-learn (``weedseg_ros.tools.training``); what it learned is exported to
the arrays these classes hold and stored in the safe model file (``core/model_file.py``).  Inference here
reproduces scikit-learn's predictions:

* :class:`SvmClassifier` -- RBF support vector machine, one-vs-one voting in libsvm's pair order and with its
  tie-breaking (the lowest class index wins a tied vote).  The kernel is evaluated with matrix products in
  float32 (``||x||^2 + ||s||^2 - 2 x.s``, clamped at 0, float32 ``exp``: float64 ``exp`` is ~10x slower on the
  target CPU) and weighted per class pair in float32; points whose decision value lies within the float32
  error bound of a boundary are summed again in float64 (with a large C the signed sums cancel).  What is left is
  the float32 kernel: labels differ from scikit-learn's only for points very near a boundary (none of 20000 at
  C <= 100 in the tests, 8 of 20000 within ~1e-3 of one at C = 1000 and a small gamma).
* :class:`GmmClassifier` -- Gaussian mixture (``full`` or ``diag`` covariances given by their precision
  Cholesky factors, as scikit-learn stores them) with a component -> class map.
* :class:`KMeansClassifier` -- nearest centre with a centre -> class map.

Every ``predict(X)`` returns ``(labels uint8, confidence float32)``: labels are class codes from
``core/labels.py``.  Rows holding a non-finite feature (a feature the extractor could not compute) get
``UNKNOWN`` with confidence 0; an optional ``unknown_below`` threshold turns low-confidence predictions into
``UNKNOWN`` as well.  Work is chunked over points so memory stays bounded for any cloud size.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Mapping

import numpy as np

from weedseg_ros.core.labels import CLASS_NAMES, UNKNOWN
from weedseg_ros.errors import ConfigError, ModelFileError

__all__ = [
    "SvmClassifier",
    "GmmClassifier",
    "KMeansClassifier",
    "Classifier",
    "classifier_from_arrays",
    "CLASSIFIER_KINDS",
]

# Points per chunk: bounds the SVM's (chunk, n_support) kernel matrix to ~chunk * n_sv * 4 bytes (and keeps
# it cache-sized); GMM / K-means hold only (chunk, n_components) arrays, so their chunks are larger.
_DEFAULT_CHUNK = 256
_MIXTURE_CHUNK = 8192
_LOG_2PI = float(np.log(2.0 * np.pi))
# Up to this many class pairs (5 classes) the per-pair decision sums are matrix-vector products.
_MAX_GEMV_PAIRS = 10


def _as_float_array(value: object, name: str, ndim: int, dtype: type = np.float64) -> np.ndarray:
    """``value`` as a finite array of ``ndim`` dimensions, or :class:`ModelFileError`."""
    try:
        array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ModelFileError(f"classifier array {name!r} is not numeric") from err
    if array.ndim != ndim:
        raise ModelFileError(f"classifier array {name!r} has {array.ndim} dimensions, expected {ndim}")
    if not np.all(np.isfinite(array)):
        raise ModelFileError(f"classifier array {name!r} holds non-finite values")
    return array


def _check_classes(classes: object, name: str = "classes") -> np.ndarray:
    array = np.asarray(classes)
    if array.ndim != 1 or array.size == 0 or not np.issubdtype(array.dtype, np.integer):
        raise ModelFileError(f"{name!r} must be a non-empty 1-D integer array of class codes")
    unknown = sorted(set(int(c) for c in array) - set(CLASS_NAMES))
    if unknown:
        raise ModelFileError(f"{name!r} holds codes {unknown} that are not classes of core/labels.py")
    return array.astype(np.uint8)


def _check_scaler(mean: object, scale: object, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """Standardisation arrays (identity when both are None)."""
    if mean is None and scale is None:
        return np.zeros(n_features, np.float32), np.ones(n_features, np.float32)
    mean_arr = _as_float_array(mean, "scaler_mean", 1)
    scale_arr = _as_float_array(scale, "scaler_scale", 1)
    if mean_arr.shape != (n_features,) or scale_arr.shape != (n_features,):
        raise ModelFileError(
            f"scaler arrays have shapes {mean_arr.shape}/{scale_arr.shape}, the model has {n_features} features"
        )
    if np.any(scale_arr <= 0):
        raise ModelFileError("scaler_scale must be > 0")
    return mean_arr.astype(np.float32), scale_arr.astype(np.float32)


def _check_chunk(chunk_size: int) -> int:
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ConfigError(f"chunk_size={chunk_size!r} must be a positive integer")
    return int(chunk_size)


class _ArrayClassifier(ABC):
    """Shared input checks, scaling, chunking and the unknown threshold."""

    kind = ""
    classes: np.ndarray
    n_features: int
    scaler_mean: np.ndarray
    scaler_scale: np.ndarray
    chunk_size: int

    def _prepare(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scaled float32 features and the mask of rows that are all finite."""
        try:
            X = np.asarray(X, dtype=np.float32)
        except (TypeError, ValueError) as err:
            raise ConfigError("features must be a numeric (N, F) array") from err
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ConfigError(f"features of shape {X.shape} given to a model of {self.n_features} features")
        finite = np.all(np.isfinite(X), axis=1)
        scaled = (X - self.scaler_mean) / self.scaler_scale
        scaled[~finite] = 0.0
        return scaled.astype(np.float32, copy=False), finite

    @abstractmethod
    def _predict_chunk(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Labels and confidences of one chunk of scaled, finite rows (each classifier's own rule)."""

    def predict(self, X: np.ndarray, *, unknown_below: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Class codes (uint8) and confidence in [0, 1] (float32) for the rows of ``X`` (N, F).

        Rows with a non-finite value get ``UNKNOWN`` and confidence 0; predictions with confidence below
        ``unknown_below`` become ``UNKNOWN`` (their confidence is kept, so callers can see how close it was).
        """
        if not 0.0 <= float(unknown_below) <= 1.0:
            raise ConfigError(f"unknown_below={unknown_below!r} must be in [0, 1]")
        scaled, finite = self._prepare(X)
        n = scaled.shape[0]
        labels = np.full(n, UNKNOWN, np.uint8)
        confidence = np.zeros(n, np.float32)
        for start in range(0, n, self.chunk_size):
            stop = min(n, start + self.chunk_size)
            index, conf = self._predict_chunk(scaled[start:stop])
            labels[start:stop] = self.classes[index]
            confidence[start:stop] = conf
        labels[~finite] = UNKNOWN
        confidence[~finite] = 0.0
        if unknown_below > 0.0:
            labels[confidence < unknown_below] = UNKNOWN
        return labels, confidence

    def _scaler_arrays(self) -> dict[str, np.ndarray]:
        return {"scaler_mean": self.scaler_mean.copy(), "scaler_scale": self.scaler_scale.copy()}


class SvmClassifier(_ArrayClassifier):
    """RBF-kernel SVM (one-vs-one) from libsvm's arrays, e.g. those of a fitted ``sklearn.svm.SVC``.

    Arrays follow libsvm (and ``SVC`` for three or more classes): ``support_vectors`` (n_sv, F) grouped by
    class in the order of ``classes``, ``n_support`` per class, ``dual_coef`` (n_classes-1, n_sv) and
    ``intercept`` (n_pairs,) for the pairs (0,1), (0,2), ..., (1,2), ...  A pair (i, j) votes for class i when
    its decision value is > 0, else for j.  NOTE: for two classes scikit-learn publishes ``dual_coef_`` and
    ``intercept_`` negated; ``tools.training.export_svm`` undoes that.

    Confidence (``confidence="margin"``, default): for the winning class, the smallest over its pairwise
    problems of ``sigmoid(2 * d)`` with ``d`` its decision value oriented towards the winner -- close to 1 only
    when every pairwise machine agrees clearly, 0.5 on a boundary.  ``confidence="votes"``: the winner's vote
    fraction ``votes / (n_classes - 1)``.
    """

    kind = "svm"

    def __init__(
        self,
        support_vectors: np.ndarray,
        dual_coef: np.ndarray,
        intercept: np.ndarray,
        n_support: np.ndarray,
        gamma: float,
        classes: np.ndarray,
        scaler_mean: np.ndarray | None = None,
        scaler_scale: np.ndarray | None = None,
        *,
        confidence: str = "margin",
        chunk_size: int = _DEFAULT_CHUNK,
    ) -> None:
        self.classes = _check_classes(classes)
        n_classes = self.classes.size
        if n_classes < 2:
            raise ModelFileError("an SVM needs at least two classes")
        sv = _as_float_array(support_vectors, "support_vectors", 2)
        coef = _as_float_array(dual_coef, "dual_coef", 2)
        icpt = _as_float_array(intercept, "intercept", 1)
        n_sup = np.asarray(n_support)
        if n_sup.shape != (n_classes,) or not np.issubdtype(n_sup.dtype, np.integer) or np.any(n_sup < 1):
            raise ModelFileError(f"n_support must hold one positive count per class ({n_classes})")
        n_sv = int(n_sup.sum())
        n_pairs = n_classes * (n_classes - 1) // 2
        if sv.shape[0] != n_sv or coef.shape != (n_classes - 1, n_sv) or icpt.shape != (n_pairs,):
            raise ModelFileError(
                f"inconsistent SVM arrays: support_vectors {sv.shape}, dual_coef {coef.shape}, intercept "
                f"{icpt.shape}, n_support sum {n_sv}, {n_classes} classes"
            )
        gamma = float(gamma)
        if not np.isfinite(gamma) or gamma <= 0:
            raise ModelFileError(f"gamma={gamma!r} must be a positive number")
        if confidence not in ("margin", "votes"):
            raise ConfigError(f"confidence={confidence!r} is not 'margin' or 'votes'")
        self.n_features = sv.shape[1]
        self.scaler_mean, self.scaler_scale = _check_scaler(scaler_mean, scaler_scale, self.n_features)
        self.support_vectors = sv
        self.dual_coef = coef
        self.intercept = icpt
        self.n_support = n_sup.astype(np.int64)
        self.gamma = gamma
        self.confidence = confidence
        self.chunk_size = _check_chunk(chunk_size)
        self._pairs = [(i, j) for i in range(n_classes) for j in range(i + 1, n_classes)]
        # One weight column per pair: decision values of a chunk are then a single matrix product K @ W.
        starts = np.concatenate([[0], np.cumsum(self.n_support)])
        weights = np.zeros((n_sv, n_pairs), np.float64)
        for p, (i, j) in enumerate(self._pairs):
            weights[starts[i] : starts[i + 1], p] = coef[j - 1, starts[i] : starts[i + 1]]
            weights[starts[j] : starts[j + 1], p] = coef[i, starts[j] : starts[j + 1]]
        self._weights64 = weights
        self._weights = weights.astype(np.float32)
        self._weights_t = np.ascontiguousarray(self._weights.T)
        self._abs_weights_t = np.abs(self._weights_t)
        # Bound on the float32 error of a row's weighted kernel sum, per unit of sum_s |w_s| K_s: unit round-off x
        # sqrt(n_sv) / 4.  Measured errors reach 3.4-5.4 x round-off x that sum for 5k-10k support vectors
        # (C = 1 .. 1000); the bound is 4-5 times that.  Rows nearer a boundary are summed again in float64.
        self._float32_margin = (np.finfo(np.float32).eps / 2) * math.sqrt(n_sv) / 4.0
        sv_sq_norms = np.einsum("ij,ij->i", sv, sv)
        self._sv_augmented_t = np.ascontiguousarray(
            np.hstack([2.0 * gamma * sv, -gamma * sv_sq_norms[:, None], np.ones((n_sv, 1))]).T.astype(np.float32)
        )
        self._pair_i = np.array([i for i, _ in self._pairs], np.intp)
        self._pair_j = np.array([j for _, j in self._pairs], np.intp)

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """One-vs-one decision values (N, n_pairs) float64 in libsvm's pair order (NaN for non-finite rows)."""
        scaled, finite = self._prepare(X)
        out = np.empty((scaled.shape[0], len(self._pairs)), np.float64)
        for start in range(0, scaled.shape[0], self.chunk_size):
            stop = min(scaled.shape[0], start + self.chunk_size)
            out[start:stop] = self._decisions(scaled[start:stop])
        out[~finite] = np.nan
        return out

    def _decisions(self, X: np.ndarray) -> np.ndarray:
        """RBF kernel against all support vectors by one float32 GEMM, then weighted sums per pair.

        The exponent ``-gamma * (||x||^2 + ||s||^2 - 2 x.s)`` comes out of a single product of augmented
        matrices ``[x, 1, -gamma ||x||^2] @ [2 gamma s, -gamma ||s||^2, 1]^T``; clamping it at <= 0 is the
        clamp of the squared distance at >= 0.  Then one in-place float32 ``exp`` and one product with the
        per-pair weights.
        """
        n = X.shape[0]
        augmented = np.empty((n, self.n_features + 2), np.float32)
        augmented[:, : self.n_features] = X
        augmented[:, self.n_features] = 1.0
        augmented[:, self.n_features + 1] = np.float32(-self.gamma) * np.einsum("ij,ij->i", X, X)
        exponent = augmented @ self._sv_augmented_t
        np.minimum(exponent, 0.0, out=exponent)
        np.exp(exponent, out=exponent)
        pairs = self._weights.shape[1]
        if pairs > _MAX_GEMV_PAIRS:
            out = (exponent @ self._weights).astype(np.float64) + self.intercept
            magnitude = exponent @ self._abs_weights_t.T
        else:
            # One matrix-vector product per pair: a (n, n_sv) @ (n_sv, 3) GEMM is a poor fit for BLAS (thread
            # start-up dominates, ~10x slower than three GEMV calls on a loaded 2-core machine).
            out = np.empty((n, pairs), np.float64)
            magnitude = np.empty((n, pairs), np.float32)
            for p in range(pairs):
                out[:, p] = exponent @ self._weights_t[p]
                magnitude[:, p] = exponent @ self._abs_weights_t[p]
            out += self.intercept
        # With a large C and a small gamma thousands of +-C terms (kernel ~ 1) cancel and the float32 sums move
        # decision values by up to ~1e-2: rows within the float32 error bound of a boundary are summed again in
        # float64, so their labels are float64's.
        near = np.flatnonzero(np.any(np.abs(out) < self._float32_margin * magnitude, axis=1))
        if near.size:
            out[near] = exponent[near].astype(np.float64) @ self._weights64 + self.intercept
        return out

    def _predict_chunk(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dec = self._decisions(X)
        n, n_classes = X.shape[0], self.classes.size
        first_wins = dec > 0
        votes = np.zeros((n, n_classes), np.int32)
        for p, (i, j) in enumerate(self._pairs):  # a loop over the few class pairs, not over points
            votes[:, i] += first_wins[:, p]
            votes[:, j] += ~first_wins[:, p]
        index = np.argmax(votes, axis=1)  # first maximum: libsvm's tie-breaking
        if self.confidence == "votes":
            conf = votes[np.arange(n), index] / float(n_classes - 1)
            return index, conf.astype(np.float32)
        # Decision value of every pair oriented towards the winner; +inf for pairs the winner is not in.
        towards = np.full(dec.shape, np.inf)
        is_i = self._pair_i[None, :] == index[:, None]
        is_j = self._pair_j[None, :] == index[:, None]
        towards[is_i] = dec[is_i]
        towards[is_j] = -dec[is_j]
        margin = np.min(towards, axis=1).astype(np.float32)
        conf = 1.0 / (1.0 + np.exp(np.clip(-2.0 * margin, -50.0, 50.0)))
        return index, conf.astype(np.float32)

    @property
    def n_support_vectors(self) -> int:
        return int(self.n_support.sum())

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays that define this model (what ``model_file.save_model`` stores)."""
        return {
            "support_vectors": self.support_vectors.copy(),
            "dual_coef": self.dual_coef.copy(),
            "intercept": self.intercept.copy(),
            "n_support": self.n_support.copy(),
            "gamma": np.array(self.gamma, np.float64),
            "classes": self.classes.copy(),
            **self._scaler_arrays(),
        }


class GmmClassifier(_ArrayClassifier):
    """Gaussian mixture inference: component log-densities via precision Cholesky factors (scikit-learn's).

    ``precisions_cholesky`` is (K, F, F) for ``covariance_type="full"`` (upper-triangular factors U with
    precision = U U^T, so ``y = (x - mu) @ U`` is whitened) or (K, F) for ``"diag"`` (1/sigma per feature).
    ``component_classes`` (K,) maps each component to a class code.  The label is the class of the most
    probable component (what ``GaussianMixture.predict`` then the map gives); the confidence is the posterior
    probability of that class, i.e. the summed responsibilities of all components mapped to it.
    """

    kind = "gmm"

    def __init__(
        self,
        weights: np.ndarray,
        means: np.ndarray,
        precisions_cholesky: np.ndarray,
        covariance_type: str,
        component_classes: np.ndarray,
        scaler_mean: np.ndarray | None = None,
        scaler_scale: np.ndarray | None = None,
        *,
        chunk_size: int = _MIXTURE_CHUNK,
    ) -> None:
        if covariance_type not in ("full", "diag"):
            raise ModelFileError(f"covariance_type={covariance_type!r} is not 'full' or 'diag'")
        w = _as_float_array(weights, "weights", 1)
        mu = _as_float_array(means, "means", 2)
        prec = _as_float_array(precisions_cholesky, "precisions_cholesky", 3 if covariance_type == "full" else 2)
        comp = _check_classes(component_classes, "component_classes")
        n_comp, n_feat = mu.shape
        expected = (n_comp, n_feat, n_feat) if covariance_type == "full" else (n_comp, n_feat)
        if w.shape != (n_comp,) or prec.shape != expected or comp.shape != (n_comp,):
            raise ModelFileError(
                f"inconsistent GMM arrays: weights {w.shape}, means {mu.shape}, precisions_cholesky {prec.shape}, "
                f"component_classes {comp.shape}"
            )
        if np.any(w <= 0):
            raise ModelFileError("GMM weights must be > 0")
        self.weights, self.means, self.precisions_cholesky = w, mu, prec
        self.covariance_type = covariance_type
        self.component_classes = comp
        self.classes = np.unique(comp)
        self._component_class_index = np.searchsorted(self.classes, comp)
        self.n_features = n_feat
        self.scaler_mean, self.scaler_scale = _check_scaler(scaler_mean, scaler_scale, n_feat)
        self.chunk_size = _check_chunk(chunk_size)
        if covariance_type == "full":
            log_det = np.sum(np.log(np.abs(np.diagonal(prec, axis1=1, axis2=2))), axis=1)
        else:
            log_det = np.sum(np.log(np.abs(prec)), axis=1)
        self._log_const = np.log(w) + log_det - 0.5 * n_feat * _LOG_2PI

    def _log_joint(self, X: np.ndarray) -> np.ndarray:
        """log(weight_k) + log N(x | k) for every row and component (float64: these are small matrices)."""
        X = X.astype(np.float64)
        if self.covariance_type == "full":
            # y[n, k, :] = (x_n - mu_k) @ U_k, computed as x @ U_k - mu_k @ U_k for BLAS-friendly products.
            xu = np.einsum("nf,kfg->nkg", X, self.precisions_cholesky, optimize=True)
            mu_u = np.einsum("kf,kfg->kg", self.means, self.precisions_cholesky)
            maha = np.sum((xu - mu_u[None]) ** 2, axis=2)
        else:
            p2 = self.precisions_cholesky**2
            maha = (X**2) @ p2.T - 2.0 * X @ (self.means * p2).T + np.sum(self.means**2 * p2, axis=1)[None, :]
        return self._log_const[None, :] - 0.5 * maha

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Class posterior probabilities (N, n_classes) in the order of ``classes`` (NaN rows for bad input)."""
        scaled, finite = self._prepare(X)
        out = np.empty((scaled.shape[0], self.classes.size))
        for start in range(0, scaled.shape[0], self.chunk_size):
            stop = min(scaled.shape[0], start + self.chunk_size)
            out[start:stop] = self._class_posteriors(self._log_joint(scaled[start:stop]))
        out[~finite] = np.nan
        return out

    def _class_posteriors(self, log_joint: np.ndarray) -> np.ndarray:
        log_norm = np.max(log_joint, axis=1, keepdims=True)
        resp = np.exp(log_joint - log_norm)
        resp /= np.sum(resp, axis=1, keepdims=True)
        post = np.zeros((log_joint.shape[0], self.classes.size))
        for c in range(self.classes.size):
            post[:, c] = np.sum(resp[:, self._component_class_index == c], axis=1)
        return post

    def _predict_chunk(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        log_joint = self._log_joint(X)
        component = np.argmax(log_joint, axis=1)
        index = self._component_class_index[component]
        post = self._class_posteriors(log_joint)
        return index, post[np.arange(X.shape[0]), index].astype(np.float32)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "weights": self.weights.copy(),
            "means": self.means.copy(),
            "precisions_cholesky": self.precisions_cholesky.copy(),
            "covariance_type": np.array(self.covariance_type),
            "component_classes": self.component_classes.copy(),
            **self._scaler_arrays(),
        }


class KMeansClassifier(_ArrayClassifier):
    """Nearest-centre inference with a centre -> class map.

    Confidence: ``d_other / (d_own + d_other)`` with ``d_own`` the distance to the nearest centre (of the
    predicted class) and ``d_other`` the distance to the nearest centre of any other class -- 0.5 on the
    boundary between classes, -> 1 at a centre; 1 when all centres map to one class.
    """

    kind = "kmeans"

    def __init__(
        self,
        centres: np.ndarray,
        centre_classes: np.ndarray,
        scaler_mean: np.ndarray | None = None,
        scaler_scale: np.ndarray | None = None,
        *,
        chunk_size: int = _MIXTURE_CHUNK,
    ) -> None:
        c = _as_float_array(centres, "centres", 2)
        cls = _check_classes(centre_classes, "centre_classes")
        if cls.shape != (c.shape[0],):
            raise ModelFileError(f"centre_classes {cls.shape} does not match centres {c.shape}")
        self.centres = c
        self.centre_classes = cls
        self.classes = np.unique(cls)
        self._centre_class_index = np.searchsorted(self.classes, cls)
        self.n_features = c.shape[1]
        self.scaler_mean, self.scaler_scale = _check_scaler(scaler_mean, scaler_scale, self.n_features)
        self.chunk_size = _check_chunk(chunk_size)

    def _distances_sq(self, X: np.ndarray) -> np.ndarray:
        X = X.astype(np.float64)
        d2 = np.sum(X**2, axis=1)[:, None] - 2.0 * X @ self.centres.T + np.sum(self.centres**2, axis=1)[None, :]
        return np.maximum(d2, 0.0)

    def _predict_chunk(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d2 = self._distances_sq(X)
        nearest = np.argmin(d2, axis=1)
        index = self._centre_class_index[nearest]
        d_own = np.sqrt(d2[np.arange(X.shape[0]), nearest])
        other = np.where(self._centre_class_index[None, :] == index[:, None], np.inf, d2)
        d_other = np.sqrt(np.min(other, axis=1))
        with np.errstate(invalid="ignore", divide="ignore"):
            conf = np.where(np.isinf(d_other), 1.0, d_other / (d_own + d_other))
        conf = np.where(np.isnan(conf), 0.5, conf)  # both distances 0: duplicate centres of two classes
        return index, conf.astype(np.float32)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"centres": self.centres.copy(), "centre_classes": self.centre_classes.copy(), **self._scaler_arrays()}


Classifier = SvmClassifier | GmmClassifier | KMeansClassifier
CLASSIFIER_KINDS = {"svm": SvmClassifier, "gmm": GmmClassifier, "kmeans": KMeansClassifier}


def classifier_from_arrays(kind: str, arrays: Mapping[str, np.ndarray]) -> Classifier:
    """Rebuild a classifier of ``kind`` from the arrays its ``to_arrays()`` gave; :class:`ModelFileError`."""
    try:
        if kind == "svm":
            return SvmClassifier(
                arrays["support_vectors"], arrays["dual_coef"], arrays["intercept"], arrays["n_support"],
                float(arrays["gamma"]), arrays["classes"], arrays.get("scaler_mean"), arrays.get("scaler_scale"),
            )
        if kind == "gmm":
            return GmmClassifier(
                arrays["weights"], arrays["means"], arrays["precisions_cholesky"], str(arrays["covariance_type"]),
                arrays["component_classes"], arrays.get("scaler_mean"), arrays.get("scaler_scale"),
            )
        if kind == "kmeans":
            return KMeansClassifier(
                arrays["centres"], arrays["centre_classes"], arrays.get("scaler_mean"), arrays.get("scaler_scale")
            )
    except KeyError as err:
        raise ModelFileError(f"{kind} model is missing array {err.args[0]!r}") from err
    except (TypeError, ValueError) as err:
        if isinstance(err, ModelFileError):
            raise
        raise ModelFileError(f"{kind} model arrays are unusable: {err}") from err
    raise ModelFileError(f"unknown classifier kind {kind!r} (expected one of {sorted(CLASSIFIER_KINDS)})")
