"""Training and evaluation on annotated image folders (``core.image_dataset`` layout): the shared machinery of
``weedseg_ros train-images`` and ``weedseg_ros evaluate-images``.

* :func:`image_table` -- features of sampled pixels of some images as a :class:`FeatureTable` (frame = image,
  xyz = (column, row, 0)), so the cloud tools' trainer, model file and metrics apply unchanged;
* :func:`select_settings` -- the colour normalisation and texture window chosen by cross-validation grouped by
  image (a coordinate search: the normalisation at the middle window first, then the windows);
* :func:`predict_image` -- every pixel (or every ``stride``-th, repeated) of one image classified;
* :func:`region_metrics` -- plant-region figures: each annotated plant (8-connected CROP/WEED pixels, its
  class the majority of its pixels) scored by the majority of what was predicted on it;
* :func:`predict_at_returns` / :func:`returns_metrics` -- the image tools at the pixels of the lidar returns
  the graph observed (``returns/`` of the folder), beside the graph's own predictions of those returns.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Sequence

import cv2
import numpy as np

from weedseg_ros.core.features import NORMALISATION_CHOICES, TEXTURE_GROUPS, FeatureConfig, FeatureExtractor
from weedseg_ros.core.image_dataset import ImageDataset, pixel_cloud, sample_pixels
from weedseg_ros.core.labels import CROP, SOIL, WEED
from weedseg_ros.core.model_file import TrainedModel
from weedseg_ros.errors import ConfigError

__all__ = [
    "NORMALISATION_CHOICES",
    "DEFAULT_WINDOWS_PX",
    "DEFAULT_WINDOWS_MM",
    "ground_pixel_mm",
    "windows_from_mm",
    "with_window",
    "with_normalisation",
    "image_table",
    "Candidate",
    "select_settings",
    "ranked",
    "predict_image",
    "region_metrics",
    "vegetation_metrics",
    "EDGE_PX",
    "predict_at_returns",
    "returns_metrics",
]

DEFAULT_WINDOWS_PX = (15, 31, 61)
DEFAULT_WINDOWS_MM = (30.0, 60.0, 120.0)
_MIN_WINDOW, _MAX_WINDOW = 5, 127  # FeatureConfig's window limits (Laws' masks are 5 px)


def ground_pixel_mm(camera_height_m: float, focal_px: float) -> float:
    """Size of one pixel on the ground [mm] for a camera looking straight down from ``camera_height_m``."""
    if not camera_height_m > 0 or not focal_px > 0:
        raise ConfigError(f"camera height {camera_height_m} m and focal length {focal_px} px must be positive")
    return 1000.0 * camera_height_m / focal_px


def windows_from_mm(windows_mm: Sequence[float], pixel_mm: float) -> tuple[int, ...]:
    """Odd window sizes [px] (5..127) covering ``windows_mm`` on the ground at ``pixel_mm`` per pixel."""
    out = []
    for mm in windows_mm:
        px = int(np.clip(int(round(mm / pixel_mm)) | 1, _MIN_WINDOW, _MAX_WINDOW))  # an even size goes one up
        if px not in out:
            out.append(px)
    return tuple(out)


def with_window(config: FeatureConfig, window: int) -> FeatureConfig:
    """``config`` with every texture window (and the Fourier patch) set to ``window`` px."""
    if window % 2 == 0 or not _MIN_WINDOW <= window <= _MAX_WINDOW:
        raise ConfigError(f"texture window {window} must be odd and in {_MIN_WINDOW}..{_MAX_WINDOW}")
    return dataclasses.replace(config, gray_window=window, hog_window=window, laws_window=window,
                               lbp_window=window, fourier_window=window)


def with_normalisation(config: FeatureConfig, normalisation: str) -> FeatureConfig:
    """``config`` with ``normalisation`` (one of :data:`NORMALISATION_CHOICES`)."""
    if normalisation not in NORMALISATION_CHOICES:
        raise ConfigError(f"normalisation {normalisation!r} is not one of {NORMALISATION_CHOICES}")
    return dataclasses.replace(config, normalisation=normalisation)


def _pixel_features(extractor: FeatureExtractor, rgb: np.ndarray, flat: np.ndarray) -> np.ndarray:
    width = rgb.shape[1]
    return extractor.feature_matrix(pixel_cloud(flat // width, flat % width), rgb)


def image_table(samples: Sequence[tuple[np.ndarray, np.ndarray]], config: FeatureConfig, per_class: int,
                random_state: int = 0, colour_reference: np.ndarray | None = None):
    """(FeatureTable, seconds of feature work per image) of up to ``per_class`` pixels per class and image.

    With normalisation on and no ``colour_reference``, the reference is computed from the samples' images.
    """
    from weedseg_ros.tools.training import FeatureTable

    if "range" in config.resolved_groups:
        raise ConfigError("images have no range features: use the colour and texture groups")
    if colour_reference is None and config.normalisation != "none":
        colour_reference = FeatureExtractor.compute_colour_reference((rgb for rgb, _ in samples), config.normalisation)
    extractor = FeatureExtractor(config, colour_reference)
    rng = np.random.default_rng(random_state)
    parts: dict[str, list[np.ndarray]] = {"X": [], "y": [], "xyz": [], "frame": [], "rgb": []}
    started = time.perf_counter()
    for index, (rgb, labels) in enumerate(samples):
        flat = sample_pixels(labels, per_class, rng)
        width = rgb.shape[1]
        parts["X"].append(_pixel_features(extractor, rgb, flat))
        parts["y"].append(labels.reshape(-1)[flat])
        parts["xyz"].append(np.column_stack([flat % width, flat // width, np.zeros(flat.size)]))
        parts["frame"].append(np.full(flat.size, index))
        parts["rgb"].append(rgb.reshape(-1, 3)[flat])
    seconds = (time.perf_counter() - started) / max(len(samples), 1)
    table = FeatureTable(
        X=np.vstack(parts["X"]), feature_names=extractor.feature_names, gt_label=np.concatenate(parts["y"]),
        xyz=np.vstack(parts["xyz"]), frame=np.concatenate(parts["frame"]), rgb=np.vstack(parts["rgb"]),
        colour_reference=extractor.colour_reference if extractor.matching_active else None, feature_config=config,
    )
    return table, seconds


@dataclasses.dataclass
class Candidate:
    """One feature setting tried by :func:`select_settings` and what cross-validation made of it."""

    normalisation: str
    window: int
    cv_score: float
    feature_seconds_per_image: float
    svm_seconds: float
    model: TrainedModel

    def row(self) -> dict[str, Any]:
        return {"normalisation": self.normalisation, "window": self.window, "cv_score": self.cv_score,
                "feature_seconds_per_image": self.feature_seconds_per_image, "svm_seconds": self.svm_seconds}


def select_settings(samples: Sequence[tuple[np.ndarray, np.ndarray]], base: FeatureConfig,
                    normalisations: Sequence[str], windows: Sequence[int], *, per_class: int, train: Any,
                    random_state: int = 0, log: Any = None) -> tuple[Candidate, list[Candidate]]:
    """The best (normalisation, window) by grouped CV and every candidate tried.

    ``train(table) -> TrainedModel`` fits one candidate (its summary's ``cv_score`` decides).  With texture
    groups the normalisations are compared at the middle window, then the windows with the best normalisation;
    without texture only the normalisations are.
    """
    has_texture = any(g in TEXTURE_GROUPS for g in base.resolved_groups)
    windows = tuple(windows) if has_texture else (base.gray_window,)
    tried: dict[tuple[str, int], Candidate] = {}

    def attempt(normalisation: str, window: int) -> Candidate:
        key = (normalisation, window)
        if key not in tried:
            config = with_normalisation(with_window(base, window) if has_texture else base, normalisation)
            table, feature_seconds = image_table(samples, config, per_class, random_state)
            started = time.perf_counter()
            model = train(table)
            score = model.metadata["training"].get("cv_score")
            tried[key] = Candidate(normalisation, window, float("nan") if score is None else float(score),
                                   feature_seconds, time.perf_counter() - started, model)
            if log is not None:
                log(f"  normalisation {normalisation:<14} window {window:>3} px: CV {tried[key].cv_score:.4f}  "
                    f"(features {feature_seconds:.3f} s/image, SVM {tried[key].svm_seconds:.1f} s)")
        return tried[key]

    middle = windows[len(windows) // 2]
    best = max((attempt(n, middle) for n in normalisations), key=_score)
    best = max((attempt(best.normalisation, w) for w in windows), key=_score)
    return best, list(tried.values())


def _score(candidate: Candidate) -> float:
    return candidate.cv_score if np.isfinite(candidate.cv_score) else -np.inf


def ranked(candidates: Sequence[Candidate]) -> list[Candidate]:
    """The candidates best first (a missing CV score last)."""
    return sorted(candidates, key=_score, reverse=True)


def predict_image(model: TrainedModel, extractor: FeatureExtractor, rgb: np.ndarray, stride: int = 1,
                  unknown_below: float = 0.0) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """(labels (H, W) uint8, confidence (H, W) float32, seconds {features, classifier}) of one image.

    With ``stride`` > 1 every ``stride``-th pixel of every ``stride``-th row is classified and its label
    stands for the stride x stride block it starts."""
    if stride < 1:
        raise ConfigError(f"stride {stride} must be >= 1")
    height, width = rgb.shape[:2]
    rows, cols = np.meshgrid(np.arange(0, height, stride), np.arange(0, width, stride), indexing="ij")
    started = time.perf_counter()
    X = extractor.feature_matrix(pixel_cloud(rows.reshape(-1), cols.reshape(-1)), rgb)
    featured = time.perf_counter()
    labels, confidence = model.classifier.predict(X, unknown_below=unknown_below)
    classified = time.perf_counter()
    shape = rows.shape
    labels = np.repeat(np.repeat(labels.reshape(shape), stride, 0), stride, 1)[:height, :width]
    confidence = np.repeat(np.repeat(confidence.reshape(shape), stride, 0), stride, 1)[:height, :width]
    return (np.ascontiguousarray(labels), np.ascontiguousarray(confidence, np.float32),
            {"features": featured - started, "classifier": classified - featured})


def vegetation_metrics(truth: np.ndarray, predicted: np.ndarray) -> dict[str, Any]:
    """Vegetation vs soil accuracy (over SOIL/CROP/WEED truth) and crop vs weed accuracy over the true
    vegetation pixels (a plant pixel predicted soil counts as wrong), with the counts behind them."""
    truth, predicted = np.asarray(truth).reshape(-1), np.asarray(predicted).reshape(-1)
    scored = np.isin(truth, (SOIL, CROP, WEED))
    plant_true, plant_pred = np.isin(truth, (CROP, WEED)), np.isin(predicted, (CROP, WEED))
    vegetation = plant_true & scored
    n_crop, n_weed = int(np.sum(truth == CROP)), int(np.sum(truth == WEED))
    return {
        "vegetation_soil_accuracy": float(np.mean(plant_true[scored] == plant_pred[scored])) if scored.any() else None,
        "crop_weed_accuracy": float(np.mean(predicted[vegetation] == truth[vegetation])) if vegetation.any() else None,
        "all_weed_baseline": n_weed / (n_crop + n_weed) if n_crop + n_weed else None,
        "vegetation_pixels": n_crop + n_weed,
    }


def region_metrics(truth_images: Sequence[np.ndarray], predicted_images: Sequence[np.ndarray]) -> dict[str, Any]:
    """Plant-region figures over images: each annotated plant is an 8-connected component of CROP/WEED truth
    pixels with the majority class of its pixels; it is called by the majority of its predicted pixels
    (SOIL, CROP or WEED; ties: the lower code)."""
    counts = np.zeros((2, 3), np.int64)  # rows true crop / weed, columns called soil / crop / weed
    for truth, predicted in zip(truth_images, predicted_images):
        plant = np.isin(truth, (CROP, WEED))
        n, components = cv2.connectedComponents(plant.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
        if n <= 1:
            continue
        obj = components[plant]
        votes = np.zeros((n, 3), np.int64)
        true_votes = np.zeros((n, 2), np.int64)
        for k, code in enumerate((SOIL, CROP, WEED)):
            votes[:, k] = np.bincount(obj, weights=predicted[plant] == code, minlength=n)
        for k, code in enumerate((CROP, WEED)):
            true_votes[:, k] = np.bincount(obj, weights=truth[plant] == code, minlength=n)
        true_class, called = np.argmax(true_votes[1:], axis=1), np.argmax(votes[1:], axis=1)
        np.add.at(counts, (true_class, called), 1)
    n_crop, n_weed = int(counts[0].sum()), int(counts[1].sum())
    total = n_crop + n_weed
    return {
        "crop_regions": n_crop, "weed_regions": n_weed,
        "region_accuracy": float((counts[0, 1] + counts[1, 2]) / total) if total else None,
        "crop_regions_called_weed": int(counts[0, 2]), "weed_regions_called_crop": int(counts[1, 1]),
        "regions_called_soil": int(counts[:, 0].sum()),
        "confusion": {"rows": ["crop", "weed"], "columns": ["soil", "crop", "weed"], "counts": counts.tolist()},
    }


#: A return whose pixel lies within this many pixels of another annotated class is an edge return.
EDGE_PX = 2


def _edge_pixels(truth: np.ndarray, distance: int = EDGE_PX) -> np.ndarray:
    """(H, W) bool: pixels with another annotation value within ``distance`` px (chessboard distance)."""
    kernel = np.ones((2 * distance + 1, 2 * distance + 1), np.uint8)
    truth = np.ascontiguousarray(truth, np.uint8)
    return cv2.dilate(truth, kernel) != cv2.erode(truth, kernel)


def predict_at_returns(model: TrainedModel, extractor: FeatureExtractor, rgb: np.ndarray, truth: np.ndarray,
                       returns: dict[str, np.ndarray], unknown_below: float = 0.0) -> dict[str, np.ndarray]:
    """The image tools' predictions at the pixels of one image's lidar returns (``ImageDataset.returns``).

    A return's pixel is its ``u, v`` rounded as the feature extractor rounds them (``floor(x + 0.5)``); returns
    outside the image are left out.  Returns per return in the image: ``predicted``, ``gt_label`` (the 3-D
    truth), ``annotation`` (the annotated class of its pixel), ``edge`` (within :data:`EDGE_PX` px of another
    annotated class) and, when the file has it, ``graph_label``."""
    height, width = rgb.shape[:2]
    u, v = (np.asarray(returns[k], np.float64) for k in ("u", "v"))
    ok = np.isfinite(u) & np.isfinite(v)
    col = np.floor(np.where(ok, u, -1.0) + 0.5).astype(np.int64)
    row = np.floor(np.where(ok, v, -1.0) + 0.5).astype(np.int64)
    inside = ok & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    row, col = row[inside], col[inside]
    X = extractor.feature_matrix(pixel_cloud(row, col), rgb)
    predicted, _ = model.classifier.predict(X, unknown_below=unknown_below)
    out = {"predicted": np.asarray(predicted, np.uint8), "gt_label": returns["gt_label"][inside],
           "annotation": truth[row, col], "edge": _edge_pixels(truth)[row, col]}
    if "graph_label" in returns:
        out["graph_label"] = returns["graph_label"][inside]
    return out


def _figures(truth: np.ndarray, predicted: np.ndarray) -> dict[str, Any] | None:
    from weedseg_ros.tools.metrics import classification_metrics

    if not np.isin(truth, (SOIL, CROP, WEED)).any():
        return None
    return {**classification_metrics(truth, predicted), **vegetation_metrics(truth, predicted)}


def returns_metrics(at_returns: Sequence[dict[str, np.ndarray]]) -> dict[str, Any]:
    """Figures at the returns of several images (:func:`predict_at_returns`), each against the 3-D truth:

    ``image_tools`` (the image tools' predictions), ``graph`` (the graph's, when the returns carry them),
    ``image_tools_vs_annotation`` (the same predictions against the pixels' annotation), ``annotation`` (the
    annotation itself as a prediction of the 3-D truth: where the two truths differ), each also split into
    ``edge`` and ``interior`` returns; ``labels_equal_graph``: the share of returns both call the same."""
    merged = {k: np.concatenate([a[k] for a in at_returns]) for k in at_returns[0]} if at_returns else {}
    if not merged or merged["gt_label"].size == 0:
        return {"returns": 0}
    gt, predicted, annotation, edge = (merged[k] for k in ("gt_label", "predicted", "annotation", "edge"))
    graph = merged.get("graph_label")
    out: dict[str, Any] = {
        "returns": int(gt.size), "edge_px": EDGE_PX, "edge_share": float(edge.mean()),
        "on_unlabelled_pixels": float(np.mean(~np.isin(annotation, (SOIL, CROP, WEED)))),
        "labels_equal_graph": None if graph is None else float(np.mean(graph == predicted)),
    }
    series = {"image_tools": predicted, "annotation": annotation}
    if graph is not None:
        series["graph"] = graph
    for name, values in series.items():
        out[name] = _figures(gt, values)
        for part, where in (("edge", edge), ("interior", ~edge)):
            out[f"{name}_{part}"] = _figures(gt[where], values[where])
    out["image_tools_vs_annotation"] = _figures(annotation, predicted)
    return out
