"""Benchmark of on-robot inference and feature extraction (core/classifier.py, core/features.py).

1. ``SvmClassifier.predict`` against scikit-learn's ``SVC.predict`` (libsvm, float64 kernel) on 30k points
   with the same model: an RBF SVM trained on an overlapping 3-class problem with the full feature vector
   (46 features) so that it keeps thousands of support vectors.  Prints both times, the ratio
   (target >= 20x) and the label agreement.
2. GMM / K-means inference against ``GaussianMixture.predict`` / ``KMeans.predict`` (ratios).
3. Feature extraction on a 30k-point cloud + 640x480 image: time per group, and the whole-image texture
   filtering against the baseline of per-point windows in Python (gray mean/variance + orientation
   histogram cut out and computed per point), measured on a subset and scaled to 30k points.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_classifier.py [--points 30000] [--train 8000]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from weedseg_ros.core.classifier import GmmClassifier, KMeansClassifier
from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, colour_histogram
from weedseg_ros.core.labels import CROP, SOIL, WEED
from weedseg_ros.core.colour import pack_rgb_float
from weedseg_ros.tools.training import export_svm

from _timing import best_cpu_s, best_wall_s
from _record import recorded  # noqa: E402


def _problem(rng: np.random.Generator, n: int, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping classes: three informative directions plus noise features (many support vectors)."""
    X = rng.normal(size=(n, n_features))
    y = np.array([SOIL, CROP, WEED])[np.argmax(X[:, :3] * 2.5 + rng.normal(size=(n, 3)), axis=1)]
    return X, y


def bench_svm(rng: np.random.Generator, n_points: int, n_train: int) -> None:
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    n_features = 46
    X, y = _problem(rng, n_train, n_features)
    scaler = StandardScaler().fit(X)
    start = time.perf_counter()
    svc = SVC(C=10.0, gamma=1.0 / n_features, decision_function_shape="ovo", class_weight="balanced",
              cache_size=500).fit(scaler.transform(X), y)
    fit_s = time.perf_counter() - start
    ours = export_svm(scaler, svc)
    X_test, _ = _problem(rng, n_points, n_features)
    X_test32 = X_test.astype(np.float32)
    ours.predict(X_test32[:1000])  # warm-up
    expected = svc.predict(scaler.transform(X_test))
    t_sklearn = best_wall_s(lambda: svc.predict(scaler.transform(X_test)), repeats=2)
    cpu_sklearn = best_cpu_s(lambda: svc.predict(scaler.transform(X_test)), repeats=1)
    print(f"SVM: {n_points} points x {n_features} features, {ours.n_support_vectors} support vectors "
          f"({ours.n_support_vectors / n_train:.1%} of {n_train} training points, fit {fit_s:.1f} s)")
    print(f"  sklearn SVC.predict (libsvm, 1 thread)  wall {t_sklearn * 1e3:9.1f} ms   cpu {cpu_sklearn * 1e3:9.1f} ms")
    from threadpoolctl import threadpool_limits

    for label, limit in (("default BLAS threads", None), ("BLAS limited to 1 thread", 1)):
        with threadpool_limits(limits=limit, user_api="blas"):
            t_ours = best_wall_s(lambda: ours.predict(X_test32))
            cpu_ours = best_cpu_s(lambda: ours.predict(X_test32))
            agree = np.mean(ours.predict(X_test32)[0] == expected)
        print(f"  SvmClassifier.predict, {label:25s} wall {t_ours * 1e3:7.1f} ms   cpu {cpu_ours * 1e3:7.1f} ms   "
              f"ratio wall {t_sklearn / t_ours:5.1f}x  cpu {cpu_sklearn / cpu_ours:5.1f}x  (target >= 20x)  "
              f"identical labels {agree:.4%}")


def bench_gmm_kmeans(rng: np.random.Generator, n_points: int) -> None:
    from sklearn.cluster import KMeans
    from sklearn.mixture import GaussianMixture

    X, _ = _problem(rng, 5000, 10)
    X_test, _ = _problem(rng, n_points, 10)
    X32 = X_test.astype(np.float32)
    gmm = GaussianMixture(6, covariance_type="full", random_state=0).fit(X)
    ours_gmm = GmmClassifier(gmm.weights_, gmm.means_, gmm.precisions_cholesky_, "full",
                             np.array([SOIL, CROP, WEED, SOIL, CROP, WEED], np.uint8))
    km = KMeans(6, n_init=2, random_state=0).fit(X)
    ours_km = KMeansClassifier(km.cluster_centers_, np.array([SOIL, CROP, WEED, SOIL, CROP, WEED], np.uint8))
    for name, theirs, ours in (("GMM (6 full)", lambda: gmm.predict(X_test), lambda: ours_gmm.predict(X32)),
                               ("K-means (6)", lambda: km.predict(X_test), lambda: ours_km.predict(X32))):
        t_theirs, t_ours = best_wall_s(theirs), best_wall_s(ours)
        print(f"{name:13s} sklearn {t_theirs * 1e3:7.1f} ms   ours {t_ours * 1e3:7.1f} ms   "
              f"ratio {t_theirs / t_ours:5.2f}x (ours also computes a confidence)")


def _scene(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    dtype = np.dtype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("rgb", "f4"),
                      ("u", "f4"), ("v", "f4")])
    cloud = np.zeros(n, dtype)
    cloud["x"], cloud["y"] = rng.uniform(0, 3, n), rng.uniform(0, 2, n)
    cloud["z"] = np.maximum(0.0, 0.15 * np.sin(cloud["x"] * 4) * np.cos(cloud["y"] * 5)) + rng.normal(0, 0.005, n)
    cloud["intensity"] = rng.uniform(0, 100, n)
    cloud["u"], cloud["v"] = rng.uniform(0, 639, n), rng.uniform(0, 479, n)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (480, 640, 3)).astype(np.float32), (0, 0), 2.0)
    image = np.clip(128 + 60 * noise / noise.std(), 0, 255).astype(np.uint8)
    rows, cols = np.floor(cloud["v"] + 0.5).astype(int), np.floor(cloud["u"] + 0.5).astype(int)
    cloud["rgb"] = pack_rgb_float(image[rows, cols])
    return cloud, image


def _per_point_windows(gray: np.ndarray, rows: np.ndarray, cols: np.ndarray, window: int, bins: int) -> np.ndarray:
    """Baseline: the textbook loop cutting a window per point (gray mean/var + orientation histogram)."""
    half = window // 2
    padded = np.pad(gray, half + 1, mode="reflect")
    out = np.empty((rows.size, 2 + bins), np.float32)
    for i, (r, c) in enumerate(zip(rows, cols)):
        patch = padded[r : r + window + 2, c : c + window + 2]
        gx = (patch[1:-1, 2:] - patch[1:-1, :-2])
        gy = (patch[2:, 1:-1] - patch[:-2, 1:-1])
        angle = np.mod(np.arctan2(gy, gx), np.pi)
        hist = np.bincount(np.minimum((angle / np.pi * bins).astype(int), bins - 1).ravel(),
                           weights=np.hypot(gx, gy).ravel(), minlength=bins)
        inner = patch[1:-1, 1:-1]
        out[i] = np.concatenate([[inner.mean(), inner.var()], hist / (np.linalg.norm(hist) + 1e-3)])
    return out


def bench_features(rng: np.random.Generator, n_points: int) -> None:
    cloud, image = _scene(rng, n_points)
    reference = colour_histogram([image])
    print(f"Features: {n_points} points, 640x480 image")
    total = 0.0
    for group in ("range", "colour", "gray", "hog", "fourier", "laws", "lbp"):
        extractor = FeatureExtractor(FeatureConfig(groups=(group,)), reference)
        t = best_wall_s(lambda: extractor.extract(cloud, image))
        total += t
        print(f"  {group:8s} {len(extractor.feature_names):3d} features  {t * 1e3:7.1f} ms")
    full = FeatureExtractor(FeatureConfig(), reference)
    t_full = best_wall_s(lambda: full.extract(cloud, image))
    print(f"  all      {len(full.feature_names):3d} features  {t_full * 1e3:7.1f} ms (groups separately: "
          f"{total * 1e3:.1f} ms)")
    import cv2

    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    subset = 2000
    rows = np.floor(cloud["v"][:subset] + 0.5).astype(int)
    cols = np.floor(cloud["u"][:subset] + 0.5).astype(int)
    t_loop = best_wall_s(lambda: _per_point_windows(gray, rows, cols, 15, 8), repeats=1) * n_points / subset
    ours = FeatureExtractor(FeatureConfig(groups=("gray", "hog")), reference)
    t_ours = best_wall_s(lambda: ours.extract(cloud, image))
    print(f"  gray+hog per-point Python windows (scaled from {subset}) {t_loop * 1e3:8.1f} ms   "
          f"whole-image filtering {t_ours * 1e3:6.1f} ms   ratio {t_loop / t_ours:5.1f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=30000)
    parser.add_argument("--train", type=int, default=8000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (other jobs disturb the timings)")
    bench_svm(rng, args.points, args.train)
    bench_gmm_kmeans(rng, args.points)
    bench_features(rng, args.points)


if __name__ == "__main__":
    with recorded(__file__):
        main()
