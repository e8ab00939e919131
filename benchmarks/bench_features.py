"""Benchmark of the k-NN shape features (core/features.range_shape_features) and of a frame's feature matrix.

1. On one synthetic integrated field cloud (noisy ground plane plus plant blobs, ~30k points, in odom away
   from the origin) and k = 16: ours, the previous implementation (cKDTree, gather, np.linalg.eigh; kept in
   test/test_features.py as the reference) and Open3D's ``PointCloud.estimate_covariances(KDTreeSearchParamKNN(16))``
   (its own k-d tree build included, as ours), interleaved medians of wall time; ratios.  Then the query
   subset API: the features of 3k points among the 30k, in microseconds per queried point, which is a frame
   of the graph (the points an image observes, the buffer as neighbourhood), against Open3D on the buffer.
2. ``FeatureExtractor.feature_matrix`` for the default config on a 640x480 image and a 12k-point coloured
   cloud, split by group (range / canopy / colour / texture / blob), against the previous defaults (range,
   colour, texture: no plant-scale groups, all five texture groups), and its cost for 10 % of the rows.
3. The texture groups (gray, hog, fourier, laws, lbp at the default windows) on a 640x480 image for 1.5k and
   12k distinct sampled pixels: ours (histograms and spectra per sampled pixel, work arrays kept between
   calls as the extractor keeps them) vs the previous whole-image filtering (kept in test/test_features.py as
   the references), then the texture-only feature_matrix with each; interleaved runs, ratios, and the
   largest difference.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_features.py [--points 30000] [--repeat 9] [--only texture]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from typing import Iterator

import cv2
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "test"))

from _record import recorded  # noqa: E402
from _timing import interleaved_median_ms, interleaved_wall_cpu_ms  # noqa: E402
from test_features import (  # noqa: E402
    _reference_fourier,
    _reference_gray,
    _reference_hog,
    _reference_laws,
    _reference_lbp,
    _reference_shape_features,
)

from weedseg_ros.core import features, texture  # noqa: E402
from weedseg_ros.core.colour import pack_rgb_float  # noqa: E402
from weedseg_ros.core.features import (  # noqa: E402
    FeatureConfig,
    FeatureExtractor,
    colour_histogram,
    range_shape_features,
)

K = 16


def previous_shape_features(points: np.ndarray, k: int, radius: float) -> np.ndarray:
    """The implementation this one replaces (baseline; kept in the tests as the reference)."""
    return _reference_shape_features(points, k, radius)[0]


def field_cloud(n: int, seed: int = 0) -> np.ndarray:
    """~n points: 80 % a 4 m x 2 m ground strip (5 mm noise), 20 % in 40 plant blobs; odom offset (12, -4)."""
    rng = np.random.default_rng(seed)
    n_ground = int(0.8 * n)
    ground = np.column_stack(
        [rng.uniform(0, 4, n_ground), rng.uniform(-1, 1, n_ground), rng.normal(0, 0.005, n_ground)]
    )
    centres = rng.uniform([0, -1], [4, 1], (40, 2))
    xy = centres[rng.integers(0, 40, n - n_ground)] + rng.normal(0, 0.04, (n - n_ground, 2))
    plants = np.column_stack([xy, np.abs(rng.normal(0.05, 0.04, n - n_ground))])
    return rng.permutation(np.vstack([ground, plants])) + [12.0, -4.0, 0.0]


def shape_benchmark(n: int, repeat: int) -> None:
    points = field_cloud(n)
    print(f"shape features: {n} points (ground + plant blobs), k = {K}, radius 0; median of {repeat} interleaved runs")
    functions = {
        "ours": lambda: range_shape_features(points, K, 0.0),
        "previous (cKDTree + eigh)": lambda: previous_shape_features(points, K, 0.0),
    }
    try:
        import open3d as o3d

        def open3d_covariances() -> object:
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
            cloud.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(K))
            return cloud

        functions["Open3D estimate_covariances"] = open3d_covariances
    except ImportError as err:
        print(f"  (Open3D not importable: {err}; its row is skipped)")
    ours, previous = range_shape_features(points, K, 0.0), previous_shape_features(points, K, 0.0)
    differs = ~np.isclose(ours, previous, rtol=1e-4, atol=1e-4, equal_nan=True)
    print(f"  ours vs previous: {int(np.sum(np.any(differs[:, [0, 2]], axis=1)))} rows differ in z std/curvature, "
          f"{int(np.sum(differs[:, 1]))} in |n_z| (where l0 ~ l1 the normal is undefined)")
    times = interleaved_median_ms(functions, repeat)
    for name, ms in times.items():
        print(f"  {name:<30} {ms:8.1f} ms   ours x{ms / times['ours']:5.2f} faster")

    rng = np.random.default_rng(1)
    query = rng.choice(n, n // 10, replace=False)
    subset = interleaved_median_ms(
        {"subset": lambda: range_shape_features(points, K, 0.0, query=query), "full": functions["ours"]}, repeat
    )
    print(f"  subset: {query.size} queried of {n}: {subset['subset']:.1f} ms = "
          f"{1e3 * subset['subset'] / query.size:.2f} us per queried point (full cloud {subset['full']:.1f} ms = "
          f"{1e3 * subset['full'] / n:.2f} us per point)")
    if "Open3D estimate_covariances" in times:
        # A frame of the graph needs the covariances of the points its image observes (about a tenth of the
        # buffer), with the whole buffer as neighbourhood; Open3D has no subset: it estimates the whole buffer.
        print(f"  per frame ({query.size} new points in a {n}-point buffer): ours {subset['subset']:.1f} ms, Open3D "
              f"(whole buffer) {times['Open3D estimate_covariances']:.1f} ms: ours "
              f"x{times['Open3D estimate_covariances'] / subset['subset']:.2f} faster")


def frame_benchmark(repeat: int) -> None:
    rng = np.random.default_rng(2)
    height, width, n = 480, 640, 12000
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    points = field_cloud(n, seed=3)
    dtype = np.dtype([(name, "f4") for name in ("x", "y", "z", "intensity", "rgb", "u", "v")])
    cloud = np.zeros(n, dtype)
    cloud["x"], cloud["y"], cloud["z"] = points.T
    cloud["intensity"] = rng.uniform(0, 100, n)
    cloud["u"], cloud["v"] = rng.uniform(-20, width + 20, n), rng.uniform(-20, height + 20, n)
    cloud["rgb"] = pack_rgb_float(rng.integers(0, 256, (n, 3)))
    reference = colour_histogram([image])
    full = FeatureExtractor(FeatureConfig(), colour_reference=reference)
    groups = {
        "previous defaults (range, colour, texture)": ("range", "colour", "texture"),
        "range": ("range",), "canopy": ("canopy",), "colour": ("colour",),
        "texture (gray, hog, fourier, laws, lbp)": ("texture",), "blob": ("blob",),
    }
    functions = {"all groups (default config)": lambda: full.feature_matrix(cloud, image)}
    for label, selected in groups.items():
        extractor = FeatureExtractor(FeatureConfig(groups=selected), colour_reference=reference)
        functions[label] = lambda e=extractor: e.feature_matrix(cloud, image)
    rows = rng.choice(n, n // 10, replace=False)
    functions[f"all groups, {rows.size} rows"] = lambda: full.feature_matrix(cloud, image, rows=rows)
    for group in ("gray", "hog", "fourier", "laws", "lbp"):
        extractor = FeatureExtractor(FeatureConfig(groups=(group,)), colour_reference=reference)
        functions[f"  texture: {group}"] = lambda e=extractor: e.feature_matrix(cloud, image)
    print(f"\nfeature_matrix: {width}x{height} image, {n}-point coloured cloud, {len(full.feature_names)} features; "
          f"median of {repeat} interleaved runs")
    times = interleaved_median_ms(functions, repeat)
    total = times["all groups (default config)"]
    for name, ms in times.items():
        print(f"  {name:<42} {ms:8.1f} ms  ({100 * ms / total:5.1f} % of all groups)")


def texture_benchmark(repeat: int, sample_counts: tuple[int, ...] = (1500, 12000)) -> None:
    cfg = FeatureConfig()
    parameters = {
        "gray": (cfg.gray_window,),
        "hog": (cfg.hog_window, cfg.hog_bins),
        "fourier": (cfg.fourier_window, cfg.fourier_bins),
        "laws": (cfg.laws_window, cfg.laws_masks),
        "lbp": (cfg.lbp_window, cfg.lbp_radius, cfg.lbp_points),
    }
    references = {"gray": _reference_gray, "hog": _reference_hog, "fourier": _reference_fourier,
                  "laws": _reference_laws, "lbp": _reference_lbp}
    rng = np.random.default_rng(4)
    height, width = 480, 640
    image = cv2.GaussianBlur(rng.integers(0, 256, (height, width, 3), dtype=np.uint8), (0, 0), 1.0)
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    every = rng.choice(height * width, max(sample_counts), replace=False)  # distinct pixels
    cloud = np.zeros(every.size, np.dtype([(name, "f4") for name in ("x", "y", "z", "intensity", "u", "v")]))
    cloud["u"], cloud["v"] = every % width, every // width
    extractor = FeatureExtractor(FeatureConfig(groups=("texture",)))
    work = texture.Workspace().start(gray.shape)  # ours as in the extractor: work arrays kept between calls
    print(f"\ntexture groups on a {width}x{height} image, default windows; {repeat} interleaved runs: median wall ms "
          "and least process CPU ms (the work itself on a loaded machine; OpenCV's threads all charged);\n"
          "  extract = FeatureExtractor(groups=('texture',)).feature_matrix(cloud, image, rows=the first N of 12k "
          "points), gray conversion included")
    for count in sample_counts:
        pixel = np.sort(every[:count])
        rows, cols = pixel // width, pixel % width
        functions = {}
        for group, params in parameters.items():
            ours = getattr(texture, f"{group}_features")
            functions[(group, "ours")] = lambda f=ours, p=params: f(gray, *p, rows, cols, work)
            functions[(group, "previous")] = lambda f=references[group], p=params: f(gray, *p, rows, cols)
        selected = np.arange(count)
        functions[("extractor", "ours")] = lambda: extractor.feature_matrix(cloud, image, rows=selected)

        def previous_extractor() -> np.ndarray:
            previous = {f"{group}_features": lambda *args, f=function: f(*args[:-1])  # (no work arrays)
                        for group, function in references.items()}
            with _module_functions(previous):
                return extractor.feature_matrix(cloud, image, rows=selected)

        functions[("extractor", "previous")] = previous_extractor
        times = interleaved_wall_cpu_ms(functions, repeat)
        print(f"  {count} sampled pixels   ours wall / cpu   previous wall / cpu   ours x faster (wall / cpu)"
              "   max |ours - previous|")
        totals = np.zeros((2, 2))
        for group in (*parameters, "extractor"):
            difference = np.nanmax(np.abs(functions[(group, "ours")]() - functions[(group, "previous")]()))
            ours, previous = np.array(times[(group, "ours")]), np.array(times[(group, "previous")])
            if group == "extractor":
                (ours_wall, ours_cpu), (previous_wall, previous_cpu) = totals
                print(f"    {'all five':<8} {ours_wall:12.1f} / {ours_cpu:5.1f} ms {previous_wall:10.1f} / "
                      f"{previous_cpu:5.1f} ms {previous_wall / ours_wall:12.1f} / {previous_cpu / ours_cpu:4.1f}")
                group = "extract"
            totals += [ours, previous]
            print(f"    {group:<8} {ours[0]:12.1f} / {ours[1]:5.1f} ms {previous[0]:10.1f} / {previous[1]:5.1f} ms"
                  f" {previous[0] / ours[0]:12.1f} / {previous[1] / ours[1]:4.1f} {difference:18.1e}")


@contextlib.contextmanager
def _module_functions(replacements: dict[str, object]) -> Iterator[None]:
    """The texture functions ``replacements`` swapped in where the extractor calls them, for the duration."""
    saved = {name: getattr(features, name) for name in replacements}
    try:
        for name, function in replacements.items():
            setattr(features, name, function)
        yield
    finally:
        for name, function in saved.items():
            setattr(features, name, function)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=30000)
    parser.add_argument("--repeat", type=int, default=9)
    parser.add_argument("--only", choices=("shape", "frame", "texture"), help="run one part only")
    args = parser.parse_args()
    if args.only in (None, "shape"):
        shape_benchmark(args.points, args.repeat)
    if args.only in (None, "frame"):
        frame_benchmark(max(3, args.repeat // 2))
    if args.only in (None, "texture"):
        texture_benchmark(args.repeat)


if __name__ == "__main__":
    with recorded(__file__):
        main()
