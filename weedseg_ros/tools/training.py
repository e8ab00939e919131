"""Offline training helpers (scikit-learn) over feature tables, exporting to the numpy classifiers.

Everything here works on a :class:`FeatureTable` -- the per-point features of one or more recordings with
their ground truth, positions, frame index and colours -- so training, evaluation and feature selection are
testable on synthetic tables and independent of how the table was made (the offline runner
``weedseg_ros.tools.runner.load_feature_table`` builds it from bags).

* :func:`train_svm` -- ``StandardScaler`` + ``SVC(kernel="rbf", decision_function_shape="ovo",
  class_weight="balanced")`` with ``GridSearchCV`` over C and gamma (stratified folds); reports the
  support-vector fraction, paper 000's estimate of the expected error.
* :func:`train_gmm`, :func:`train_kmeans` -- unsupervised fits on the standardised features, each component /
  centre mapped to the majority label of the training points it takes (responsibility-weighted for the GMM).
* :func:`fit_auto_labels` -- paper 001's labels: GMM + mini-batch K-means on (TGI, VARI), combined by
  ``core.autolabel``.
Rows whose label is not one of the trained ``classes`` (SOIL / CROP / WEED by default; ``TRAINED_ALSO`` adds
UNKNOWN -- withered foliage, straw, debris -- for annotations that mark it as a class of its own) or whose features
hold a NaN are never trained on; NO_LABEL never is.  Training points are subsampled per class (stratified) to
``max_points``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from weedseg_ros.core.autolabel import GMM_PROBABILITY_THRESHOLD, auto_labels
from weedseg_ros.core.classifier import Classifier, GmmClassifier, KMeansClassifier, SvmClassifier
from weedseg_ros.core.features import (
    ALL_GROUPS,
    FeatureConfig,
    colour_features,
    feature_config_from_dict,
    feature_config_to_dict,
    feature_group,
)
from weedseg_ros.core.labels import CLASS_CODES, CLASS_NAMES, CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.core.model_file import TrainedModel, library_versions
from weedseg_ros.errors import ConfigError, TrainingDataError

__all__ = [
    "FeatureTable",
    "TRAINABLE_CLASSES",
    "TRAINED_ALSO",
    "parse_classes",
    "DEFAULT_GRID",
    "trainable_mask",
    "check_classes",
    "stratified_subsample",
    "parse_grid",
    "train_svm",
    "export_svm",
    "train_gmm",
    "train_kmeans",
    "fit_auto_labels",
    "table_auto_labels",
    "resolve_labels",
    "train_model",
    "TrainingResult",
]

TRAINABLE_CLASSES = (SOIL, CROP, WEED)
#: classes a model may also be trained on when asked (``classes=``): UNKNOWN, the "not a plant" class of debris
TRAINED_ALSO = (UNKNOWN,)
# C values, and gamma as multiples of 1/n_features (the 'scale' value for standardised features).
DEFAULT_GRID: dict[str, tuple[float, ...]] = {"C": (1.0, 10.0, 100.0), "gamma_factor": (0.3, 1.0, 3.0)}
# How far the edge-aware grid may grow: C, and gamma as multiples of 1/n_features (large C makes fits slow).
GRID_C_BOUNDS = (1e-3, 1e3)
GRID_GAMMA_FACTOR_BOUNDS = (1e-3, 30.0)


@dataclasses.dataclass
class FeatureTable:
    """Per-point training / evaluation data.

    X             float32 (N, F) features (NaN = not computable), columns named by ``feature_names``
    feature_names tuple of F names ``f_<group>_<name>``
    gt_label      uint8 (N,) ground-truth class codes (NO_LABEL where there is none)
    xyz           float32 (N, 3) positions (odom) for top-view plots
    frame         int32 (N,) index of the frame (synchronised cloud + image) the point came from
    rgb           uint8 (N, 3) the point's colour from the cloud's ``rgb`` field (as colourised, before
                  colour normalisation), for automatic labels; None if unknown
    rgb_valid     bool (N,) where ``rgb`` is meaningful; None = everywhere
    colour_reference (3, 256) histogram the extractor matched images to, or None
    feature_config the FeatureConfig the features were computed with, or None
    """

    X: np.ndarray
    feature_names: tuple[str, ...]
    gt_label: np.ndarray
    xyz: np.ndarray
    frame: np.ndarray
    rgb: np.ndarray | None = None
    rgb_valid: np.ndarray | None = None
    colour_reference: np.ndarray | None = None
    feature_config: FeatureConfig | None = None

    def __post_init__(self) -> None:
        self.X = np.asarray(self.X, dtype=np.float32)
        self.feature_names = tuple(str(n) for n in self.feature_names)
        if self.X.ndim != 2 or self.X.shape[1] != len(self.feature_names):
            raise TrainingDataError(f"X of shape {self.X.shape} does not fit {len(self.feature_names)} feature names")
        n = self.X.shape[0]
        self.gt_label = np.asarray(self.gt_label).astype(np.uint8)
        self.xyz = np.asarray(self.xyz, dtype=np.float32)
        self.frame = np.asarray(self.frame).astype(np.int32)
        if self.gt_label.shape != (n,) or self.xyz.shape != (n, 3) or self.frame.shape != (n,):
            raise TrainingDataError(
                f"inconsistent table: X {self.X.shape}, gt_label {self.gt_label.shape}, xyz {self.xyz.shape}, "
                f"frame {self.frame.shape}"
            )
        if self.rgb is not None:
            self.rgb = np.asarray(self.rgb)
            if self.rgb.shape != (n, 3):
                raise TrainingDataError(f"rgb of shape {self.rgb.shape} for {n} points")
            self.rgb = self.rgb.astype(np.uint8)
        if self.rgb_valid is not None:
            self.rgb_valid = np.asarray(self.rgb_valid, dtype=bool)
            if self.rgb_valid.shape != (n,):
                raise TrainingDataError(f"rgb_valid of shape {self.rgb_valid.shape} for {n} points")

    @property
    def n_points(self) -> int:
        return int(self.X.shape[0])

    def subset(self, rows: np.ndarray) -> "FeatureTable":
        """The rows selected by a boolean mask or an index array."""
        return dataclasses.replace(
            self,
            X=self.X[rows],
            gt_label=self.gt_label[rows],
            xyz=self.xyz[rows],
            frame=self.frame[rows],
            rgb=None if self.rgb is None else self.rgb[rows],
            rgb_valid=None if self.rgb_valid is None else self.rgb_valid[rows],
        )

    def columns(self, names: Sequence[str]) -> "FeatureTable":
        """The table restricted to the feature columns ``names`` (in that order)."""
        missing = [n for n in names if n not in self.feature_names]
        if missing:
            raise TrainingDataError(f"table has no feature column(s) {missing}")
        index = [self.feature_names.index(n) for n in names]
        config = self.feature_config
        if config is not None and names:
            config = dataclasses.replace(config, groups=feature_groups(names))
        return dataclasses.replace(self, X=self.X[:, index], feature_names=tuple(names), feature_config=config)

    def group_names(self, groups: Sequence[str]) -> tuple[str, ...]:
        """Feature names of the given groups (``range``, ``colour``, ``gray``, ...), in table order."""
        wanted = set(groups)
        return tuple(n for n in self.feature_names if feature_group(n) in wanted)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the table as a plain ``.npz`` (no pickle) -- e.g. to train repeatedly without re-running bags."""
        path = Path(path)
        arrays: dict[str, Any] = {
            "X": self.X, "gt_label": self.gt_label, "xyz": self.xyz, "frame": self.frame,
            "feature_names": np.array(self.feature_names, dtype=str),
        }
        for name in ("rgb", "rgb_valid", "colour_reference"):
            value = getattr(self, name)
            if value is not None:
                arrays[name] = value
        if self.feature_config is not None:
            arrays["feature_config"] = np.frombuffer(
                json.dumps(feature_config_to_dict(self.feature_config)).encode(), np.uint8
            )
        with open(path, "wb") as handle:
            np.savez_compressed(handle, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "FeatureTable":
        """Read a table written by :meth:`save`; :class:`TrainingDataError` if it is not one."""
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
            names = tuple(str(n) for n in arrays["feature_names"].reshape(-1))
            config = None
            if "feature_config" in arrays:
                config = feature_config_from_dict(json.loads(arrays["feature_config"].tobytes().decode()))
        except (OSError, ValueError, KeyError, EOFError) as err:
            raise TrainingDataError(f"{path} is not a readable feature table: {err}") from err
        return cls(
            X=arrays["X"], feature_names=names, gt_label=arrays["gt_label"], xyz=arrays["xyz"],
            frame=arrays["frame"], rgb=arrays.get("rgb"), rgb_valid=arrays.get("rgb_valid"),
            colour_reference=arrays.get("colour_reference"), feature_config=config,
        )

    @classmethod
    def concatenate(cls, tables: Sequence["FeatureTable"]) -> "FeatureTable":
        """Stack tables with identical feature names; frame indices are offset so they stay distinct."""
        if not tables:
            raise TrainingDataError("no tables to concatenate")
        names = tables[0].feature_names
        if any(t.feature_names != names for t in tables):
            raise TrainingDataError("tables with different feature columns cannot be concatenated")
        offsets = np.cumsum([0] + [int(t.frame.max()) + 1 if t.n_points else 0 for t in tables[:-1]])
        with_rgb = all(t.rgb is not None for t in tables)
        return cls(
            X=np.vstack([t.X for t in tables]),
            feature_names=names,
            gt_label=np.concatenate([t.gt_label for t in tables]),
            xyz=np.vstack([t.xyz for t in tables]),
            frame=np.concatenate([t.frame + o for t, o in zip(tables, offsets)]),
            rgb=np.vstack([t.rgb for t in tables]) if with_rgb else None,
            rgb_valid=np.concatenate(
                [t.rgb_valid if t.rgb_valid is not None else np.ones(t.n_points, bool) for t in tables]
            ) if with_rgb else None,
            colour_reference=tables[0].colour_reference,
            feature_config=tables[0].feature_config,
        )


@dataclasses.dataclass(frozen=True)
class TrainingResult:
    """A trained classifier and what training found (JSON-ready, stored in the model file)."""

    classifier: Classifier
    summary: dict[str, Any]


# --------------------------------------------------------------------------------------------- data prep


def trainable_mask(X: np.ndarray, y: np.ndarray, classes: Sequence[int] = TRAINABLE_CLASSES) -> np.ndarray:
    """Rows usable for training: label one of ``classes`` (:func:`check_classes`) and every feature finite."""
    X = np.asarray(X)
    y = np.asarray(y)
    if X.ndim != 2 or y.shape != (X.shape[0],):
        raise TrainingDataError(f"X {X.shape} and labels {y.shape} do not match")
    return np.isin(y, check_classes(classes)) & np.all(np.isfinite(X), axis=1)


def check_classes(classes: Sequence[int]) -> tuple[int, ...]:
    """``classes`` as a sorted tuple of codes: SOIL / CROP / WEED and optionally ``TRAINED_ALSO``, at least two
    (ConfigError otherwise)."""
    codes = tuple(sorted({int(c) for c in classes}))
    allowed = TRAINABLE_CLASSES + TRAINED_ALSO
    if len(codes) < 2 or any(c not in allowed for c in codes):
        raise ConfigError(f"trained classes {list(classes)}: at least two of {[CLASS_NAMES[c] for c in allowed]}")
    return codes


def parse_classes(text: str) -> tuple[int, ...]:
    """``"soil,crop,weed,unknown"`` -> class codes (:func:`check_classes`; ConfigError for an unknown name)."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in CLASS_CODES]
    if unknown:
        raise ConfigError(f"classes {unknown}: not one of {sorted(CLASS_CODES)}")
    return check_classes([CLASS_CODES[name] for name in names])


def stratified_subsample(y: np.ndarray, max_points: int | None, random_state: int = 0) -> np.ndarray:
    """Sorted row indices: all rows if ``max_points`` is None or not exceeded, else a per-class proportional
    random sample (every class keeps at least min(its count, 2) rows, so no class vanishes)."""
    y = np.asarray(y)
    n = y.shape[0]
    if max_points is None or n <= max_points:
        return np.arange(n)
    if max_points < 1:
        raise ConfigError(f"max_points={max_points} must be >= 1")
    rng = np.random.default_rng(random_state)
    classes, counts = np.unique(y, return_counts=True)
    quota = np.maximum(np.minimum(counts, 2), np.floor(counts * max_points / n).astype(int))
    picked = [rng.choice(np.flatnonzero(y == c), size=int(q), replace=False) for c, q in zip(classes, quota)]
    return np.sort(np.concatenate(picked))


def _training_data(
    X: np.ndarray, y: np.ndarray, max_points: int | None, random_state: int, groups: np.ndarray | None = None,
    classes: Sequence[int] = TRAINABLE_CLASSES,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict[str, Any]]:
    """(X, y, groups, info) of the trainable rows (labels in ``classes``), subsampled per class to ``max_points``."""
    mask = trainable_mask(X, y, classes)
    X_ok, y_ok = np.asarray(X, np.float64)[mask], np.asarray(y)[mask].astype(np.uint8)
    if X_ok.shape[0] == 0:
        names = "/".join(CLASS_NAMES[c].upper() for c in check_classes(classes))
        raise TrainingDataError(f"no trainable rows (labels {names} with finite features)")
    rows = stratified_subsample(y_ok, max_points, random_state)
    X_ok, y_ok = X_ok[rows], y_ok[rows]
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape != (np.asarray(y).shape[0],):
            raise TrainingDataError(f"groups must hold one value per row, got shape {groups.shape}")
        groups = groups[mask][rows]
    classes, counts = np.unique(y_ok, return_counts=True)
    if classes.size < 2:
        raise TrainingDataError(f"training needs at least two classes, got only {[CLASS_NAMES[int(c)] for c in classes]}")
    info = {
        "n_rows": int(np.asarray(y).shape[0]),
        "n_trainable": int(mask.sum()),
        "n_train": int(y_ok.shape[0]),
        "class_counts": {CLASS_NAMES[int(c)]: int(k) for c, k in zip(classes, counts)},
    }
    return X_ok, y_ok, groups, info


def track_blocks(xyz: np.ndarray, block: float) -> np.ndarray:
    """Cross-validation groups: blocks of ``block`` metres along the track.

    Each lidar point is in ~10 consecutive integrated clouds and a plant spans many points: folds split by row
    would validate on copies of training points.  Blocks along the drive keep a point's copies and (for blocks
    wider than a plant) most of a plant together.  "Along the track" is the main direction of the points in
    the odom x-y plane (a drive along y, or odom aligned to the compass, works too).  Rows of several drives in
    one block share a group, which only makes the groups coarser.
    """
    if not block > 0.0:
        raise ConfigError(f"cross-validation block {block!r} must be a positive length in metres")
    xy = np.asarray(xyz, np.float64)[:, :2]
    finite = np.all(np.isfinite(xy), axis=1)
    along = np.zeros(xy.shape[0])
    if np.count_nonzero(finite) >= 2:
        centred = xy[finite] - xy[finite].mean(axis=0)
        axis = np.linalg.eigh(centred.T @ centred)[1][:, -1]  # the direction of the largest spread
        along[finite] = centred @ axis
    return np.floor(along / block).astype(np.int64)


def feature_groups(names: Sequence[str]) -> tuple[str, ...]:
    """The groups of feature names ``f_<group>_<name>``, in the canonical order of ``ALL_GROUPS``."""
    present = {feature_group(n) for n in names}
    return tuple(g for g in ALL_GROUPS if g in present)


CV_GROUPINGS = ("track", "image")


def cv_groups(table: FeatureTable, labels: np.ndarray, folds: int, block: float,
              by: str = "track", classes: Sequence[int] = TRAINABLE_CLASSES) -> tuple[np.ndarray | None, str]:
    """Groups for the SVM's cross-validation and how they were made.

    ``by="track"`` (clouds): ``track`` blocks (see :func:`track_blocks`) when every class lies in at least
    ``folds`` of them, else blocks of 20 frames (twice an integrated cloud's length).  ``by="image"`` (image
    datasets, one frame per image, no track): each image is a group.  Else none ("rows": the folds then split
    rows and the CV score is optimistic)."""
    if by not in CV_GROUPINGS:
        raise ConfigError(f"cross-validation grouping {by!r} is not one of {CV_GROUPINGS}")
    trainable = trainable_mask(table.X, labels, classes)
    y = np.asarray(labels)[trainable]
    candidates = ((("image", np.asarray(table.frame)),) if by == "image" else
                  (("track", track_blocks(table.xyz, block)), ("frames", np.asarray(table.frame) // 20)))
    for how, groups in candidates:
        kept = groups[trainable]
        if y.size and all(np.unique(kept[y == c]).size >= folds for c in np.unique(y)):
            return groups, how
    return None, "rows"


def parse_grid(text: str | None) -> dict[str, tuple[float, ...]]:
    """Parse ``"C=1,10,100;gamma=0.01,0.1"`` (or ``gamma_factor=`` multiples of 1/F); None/"" = default grid."""
    if text is None or not text.strip():
        return dict(DEFAULT_GRID)
    grid: dict[str, tuple[float, ...]] = {}
    for part in text.replace(" ", "").split(";"):
        if not part:
            continue
        key, sep, values = part.partition("=")
        if not sep or key not in ("C", "gamma", "gamma_factor"):
            raise ConfigError(f"grid entry {part!r} is not C=..., gamma=... or gamma_factor=...")
        try:
            numbers = tuple(float(v) for v in values.split(",") if v)
        except ValueError as err:
            raise ConfigError(f"grid entry {part!r} holds a non-number") from err
        if not numbers or any(not np.isfinite(v) or v <= 0 for v in numbers):
            raise ConfigError(f"grid entry {part!r} needs positive numbers")
        grid[key] = numbers
    if "gamma" in grid and "gamma_factor" in grid:
        raise ConfigError("give either gamma or gamma_factor, not both")
    grid.setdefault("C", DEFAULT_GRID["C"])
    if "gamma" not in grid:
        grid.setdefault("gamma_factor", DEFAULT_GRID["gamma_factor"])
    return grid


# -------------------------------------------------------------------------------------------------- SVM


def export_svm(scaler: Any, svc: Any) -> SvmClassifier:
    """A fitted ``StandardScaler`` + ``SVC`` (rbf, numeric gamma) as an :class:`SvmClassifier`.

    scikit-learn publishes ``dual_coef_``/``intercept_`` of binary SVMs negated w.r.t. libsvm; undone here.
    """
    dual, intercept = np.asarray(svc.dual_coef_), np.asarray(svc.intercept_)
    if len(svc.classes_) == 2:
        dual, intercept = -dual, -intercept
    gamma = svc.get_params()["gamma"]
    if isinstance(gamma, str):  # 'scale' / 'auto': the value libsvm used
        gamma = svc._gamma
    return SvmClassifier(
        svc.support_vectors_, dual, intercept, svc.n_support_, float(gamma),
        np.asarray(svc.classes_).astype(np.uint8), scaler.mean_, scaler.scale_,
    )


def parse_class_weight(text: str | None) -> str | dict[int, float]:
    """``"balanced"`` or ``"soil=1,crop=5,weed=1"`` -> what :func:`train_svm` takes (ConfigError otherwise)."""
    if text is None or text.strip() == "balanced":
        return "balanced"
    weights: dict[int, float] = {}
    for item in text.split(","):
        name, _, value = item.partition("=")
        code = CLASS_CODES.get(name.strip())
        try:
            weight = float(value)
        except ValueError:
            weight = float("nan")
        if code is None or not weight > 0 or not np.isfinite(weight):
            raise ConfigError(f"class weight {item!r}: want <class>=<positive number>, classes {sorted(CLASS_CODES)}")
        weights[code] = weight
    return weights


def _class_weight(value: str | Mapping[int, float]) -> str | dict[int, float]:
    return value if isinstance(value, str) else {int(k): float(v) for k, v in value.items()}


def _best_point(scores: Mapping[tuple[float, float], float]) -> tuple[tuple[float, float], float]:
    """The (C, gamma) of the highest finite score (ties: the smallest C, then gamma) and that score (NaN if none)."""
    finite = {k: v for k, v in scores.items() if np.isfinite(v)}
    if not finite:
        return min(scores), float("nan")
    top = max(finite.values())
    point = min(k for k, v in finite.items() if v == top)
    return point, top


def _beyond_edge(axis: Sequence[float], value: float, score_at: Any, bounds: tuple[float, float]) -> float | None:
    """The next value beyond ``axis``'s edge (geometric step of the last two, kept within ``bounds``) if
    ``value`` is on that edge and scores strictly better than its inner neighbour (``score_at(v)``: the score
    at axis value v, the other parameter held), else None: a plateau reaching the edge is not followed."""
    if len(axis) < 2 or value not in (axis[0], axis[-1]):
        return None
    edge, inner = (axis[0], axis[1]) if value == axis[0] else (axis[-1], axis[-2])
    if not score_at(edge) > score_at(inner):
        return None
    beyond = float(np.clip(edge * edge / inner, *bounds))
    return None if beyond == edge else beyond


def train_svm(
    X: np.ndarray,
    y: np.ndarray,
    grid: Mapping[str, Sequence[float]] | None = None,
    cv: int = 3,
    random_state: int = 0,
    *,
    max_points: int | None = 20000,
    scoring: str = "balanced_accuracy",
    n_jobs: int | None = None,
    class_weight: str | Mapping[int, float] = "balanced",
    groups: np.ndarray | None = None,
    grid_extensions: int = 0,
    classes: Sequence[int] = TRAINABLE_CLASSES,
) -> TrainingResult:
    """RBF SVM with grid search over C and gamma on the rows labelled one of ``classes``; ``cv < 2`` or a
    one-point grid fits the first setting.

    Edge-aware grid: while the best point lies on an edge of an axis of two or more values, that axis grows by
    one value beyond the edge (the edge times the ratio of its last step, within ``GRID_C_BOUNDS`` and
    ``GRID_GAMMA_FACTOR_BOUNDS``), at most ``grid_extensions`` times (:func:`train_model`: 2 by default);
    ``summary['grid']`` is the grid searched in the end, ``summary['best_on_edge']`` the axes it would still have
    grown along when ``grid_extensions`` ran out (empty: the best point is inside, on a plateau or at a bound).

    ``class_weight``: ``"balanced"`` (inverse class frequency) or per-class-code weights, e.g. a heavier CROP
    weight makes calling crop weed costlier (paper 000's asymmetric cost: the manipulator must not treat crop).
    ``groups`` (one per row, e.g. :func:`track_blocks`): folds never split a group, so a point's copies in
    consecutive clouds are not validated against themselves; without them the folds split rows and the CV
    score is optimistic (``summary['cv_grouped']`` says which).
    """
    from sklearn.model_selection import GridSearchCV, StratifiedGroupKFold, StratifiedKFold
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    started = time.perf_counter()
    X_train, y_train, groups_train, info = _training_data(X, y, max_points, random_state, groups, classes)
    grid = dict(parse_grid(None) if grid is None else grid)
    n_features = X_train.shape[1]
    gammas = tuple(grid["gamma"]) if "gamma" in grid else tuple(f / n_features for f in grid["gamma_factor"])
    c_values = tuple(grid["C"])
    pipeline = Pipeline([
        ("scale", StandardScaler()),
        ("svc", SVC(kernel="rbf", decision_function_shape="ovo", class_weight=_class_weight(class_weight),
                    cache_size=500, random_state=random_state)),
    ])
    smallest_class = min(info["class_counts"].values())
    folds = min(int(cv), smallest_class)
    grouped = groups_train is not None
    if grouped:
        folds = min(folds, int(np.unique(groups_train).size))
    cv_score = None
    on_edge: list[str] = []
    extensions = 0
    if folds >= 2 and len(gammas) * len(c_values) > 1:
        splitter = (StratifiedGroupKFold(folds, shuffle=True, random_state=random_state) if grouped
                    else StratifiedKFold(folds, shuffle=True, random_state=random_state))

        def search(points: Sequence[tuple[float, float]]) -> dict[tuple[float, float], float]:
            fitted_search = GridSearchCV(
                pipeline, [{"svc__C": [c], "svc__gamma": [g]} for c, g in points], scoring=scoring,
                cv=splitter, n_jobs=n_jobs, refit=False,
            ).fit(X_train, y_train, groups=groups_train)
            results = fitted_search.cv_results_
            return {(float(p["svc__C"]), float(p["svc__gamma"])): float(v)
                    for p, v in zip(results["params"], results["mean_test_score"])}

        c_axis, gamma_axis = sorted(set(c_values)), sorted(set(gammas))
        scores = search([(c, g) for c in c_axis for g in gamma_axis])
        while True:
            (best_c, best_gamma), cv_score = _best_point(scores)
            grown = {"C": _beyond_edge(c_axis, best_c, lambda c: scores[(c, best_gamma)], GRID_C_BOUNDS),
                     "gamma": _beyond_edge(gamma_axis, best_gamma, lambda g: scores[(best_c, g)],
                                           tuple(f / n_features for f in GRID_GAMMA_FACTOR_BOUNDS))}
            on_edge = [name for name, value in grown.items() if value is not None]
            if not on_edge or extensions >= grid_extensions:
                break
            extensions += 1
            for name, value in grown.items():
                if value is not None:
                    axis = c_axis if name == "C" else gamma_axis
                    axis.append(value)
                    axis.sort()
            scores.update(search([(c, g) for c in c_axis for g in gamma_axis if (c, g) not in scores]))
        if not np.isfinite(cv_score):
            raise TrainingDataError("the grid search's cross-validation gave no score (a class was missing from a "
                                    "validation fold): use fewer folds (--cv) or smaller blocks (--cv-block)")
        c_values, gammas = tuple(c_axis), tuple(gamma_axis)
        best = {"C": best_c, "gamma": best_gamma}
    else:
        best = {"C": float(c_values[0]), "gamma": float(gammas[0])}
    fitted = pipeline.set_params(svc__C=best["C"], svc__gamma=best["gamma"]).fit(X_train, y_train)
    scaler, svc = fitted.named_steps["scale"], fitted.named_steps["svc"]
    classifier = export_svm(scaler, svc)
    n_sv = int(svc.n_support_.sum())
    train_labels, _ = classifier.predict(X_train.astype(np.float32))
    summary = {
        "kind": "svm",
        **info,
        "best_params": best,
        "grid": {"C": list(c_values), "gamma": list(gammas)},
        "grid_extensions": extensions,
        "best_on_edge": on_edge,
        "cv_folds": folds if cv_score is not None else 0,
        "cv_scoring": scoring,
        "class_weight": class_weight if isinstance(class_weight, str) else {CLASS_NAMES[int(k)]: float(v) for k, v in class_weight.items()},
        "cv_score": cv_score,
        "cv_grouped": bool(grouped and cv_score is not None),
        "n_support_vectors": n_sv,
        "support_vector_fraction": n_sv / info["n_train"],
        "training_accuracy": float(np.mean(train_labels == y_train)),
        "random_state": int(random_state),
        "seconds": time.perf_counter() - started,
    }
    return TrainingResult(classifier, summary)


# -------------------------------------------------------------------------------------- GMM and K-means


def _majority_classes(weights: np.ndarray, y: np.ndarray, classes: np.ndarray, fallback: int) -> np.ndarray:
    """Class of each component/centre: argmax over classes of the summed (soft) memberships of its points."""
    votes = np.stack([weights[y == c].sum(axis=0) for c in classes], axis=1)  # (K, n_classes)
    mapped = classes[np.argmax(votes, axis=1)]
    mapped[votes.sum(axis=1) == 0] = fallback
    return mapped.astype(np.uint8)


@dataclasses.dataclass(frozen=True)
class _Unsupervised:
    """What the GMM and K-means fits share: the training rows, their classes, k and the standardised features."""

    X_train: np.ndarray
    y_train: np.ndarray
    info: dict[str, Any]
    classes: np.ndarray
    majority: int  # the most frequent class: the label of a component/centre that takes no training point
    k: int
    scaler: Any  # fitted sklearn StandardScaler
    Z: np.ndarray  # scaler.transform(X_train)
    random_state: int
    started: float  # time.perf_counter() at the start

    @classmethod
    def prepare(
        cls, X: np.ndarray, y: np.ndarray, k: int | None, k_name: str, max_points: int | None, random_state: int,
        classes: Sequence[int] = TRAINABLE_CLASSES,
    ) -> "_Unsupervised":
        """Training rows of ``X``/``y`` (labels in ``classes``), ``k`` (default: the number of classes, checked
        against the rows)."""
        from sklearn.preprocessing import StandardScaler

        started = time.perf_counter()
        X_train, y_train, _, info = _training_data(X, y, max_points, random_state, classes=classes)
        present, counts = np.unique(y_train, return_counts=True)
        k = int(k) if k is not None else present.size
        if k < 1 or k > X_train.shape[0]:
            raise ConfigError(f"{k_name}={k} is not in 1..{X_train.shape[0]}")
        scaler = StandardScaler().fit(X_train)
        return cls(X_train, y_train, info, present, int(present[np.argmax(counts)]), k, scaler,
                   scaler.transform(X_train), int(random_state), started)

    def majority_classes(self, weights: np.ndarray) -> np.ndarray:
        """Class of each component/centre from the (soft) memberships ``weights`` (N, k) of the training rows."""
        return _majority_classes(weights, self.y_train, self.classes, self.majority)

    def result(self, classifier: Classifier, kind: str, details: dict[str, Any]) -> TrainingResult:
        """The fitted classifier with its summary (kind, data counts, ``details``, training accuracy, time)."""
        train_labels, _ = classifier.predict(self.X_train.astype(np.float32))
        summary = {
            "kind": kind, **self.info, **details,
            "training_accuracy": float(np.mean(train_labels == self.y_train)), "random_state": self.random_state,
            "seconds": time.perf_counter() - self.started,
        }
        return TrainingResult(classifier, summary)


def train_gmm(
    X: np.ndarray,
    y: np.ndarray,
    n_components: int | None = None,
    covariance_type: str = "full",
    random_state: int = 0,
    *,
    max_points: int | None = 50000,
    classes: Sequence[int] = TRAINABLE_CLASSES,
) -> TrainingResult:
    """Gaussian mixture on standardised features (rows labelled one of ``classes``), components mapped to the
    majority label (soft counts)."""
    from sklearn.mixture import GaussianMixture

    if covariance_type not in ("full", "diag"):
        raise ConfigError(f"covariance_type={covariance_type!r} is not 'full' or 'diag'")
    data = _Unsupervised.prepare(X, y, n_components, "n_components", max_points, random_state, classes)
    gmm = GaussianMixture(data.k, covariance_type=covariance_type, random_state=random_state,
                          reg_covar=1e-5).fit(data.Z)
    mapping = data.majority_classes(gmm.predict_proba(data.Z))
    classifier = GmmClassifier(gmm.weights_, gmm.means_, gmm.precisions_cholesky_, covariance_type, mapping,
                               data.scaler.mean_, data.scaler.scale_)
    return data.result(classifier, "gmm", {
        "n_components": data.k, "covariance_type": covariance_type,
        "component_classes": [CLASS_NAMES[int(c)] for c in mapping], "converged": bool(gmm.converged_),
    })


def train_kmeans(
    X: np.ndarray,
    y: np.ndarray,
    n_clusters: int | None = None,
    random_state: int = 0,
    *,
    max_points: int | None = 50000,
    classes: Sequence[int] = TRAINABLE_CLASSES,
) -> TrainingResult:
    """K-means on standardised features (rows labelled one of ``classes``), centres mapped to the majority label
    of their points."""
    from sklearn.cluster import KMeans

    data = _Unsupervised.prepare(X, y, n_clusters, "n_clusters", max_points, random_state, classes)
    km = KMeans(data.k, n_init=4, random_state=random_state).fit(data.Z)
    mapping = data.majority_classes(np.eye(data.k)[km.labels_])
    classifier = KMeansClassifier(km.cluster_centers_, mapping, data.scaler.mean_, data.scaler.scale_)
    return data.result(classifier, "kmeans", {
        "n_clusters": data.k, "centre_classes": [CLASS_NAMES[int(c)] for c in mapping],
    })


# ------------------------------------------------------------------------------------------- auto labels


def fit_auto_labels(
    tgi: np.ndarray,
    vari: np.ndarray,
    random_state: int = 0,
    *,
    threshold: float = GMM_PROBABILITY_THRESHOLD,
    batch_size: int = 1024,
) -> np.ndarray:
    """Paper 001's plant / soil labels for points with colour indices (TGI, VARI): uint8 CROP / SOIL codes.

    A 2-component GMM (full covariance, k-means initialised) and a 2-cluster mini-batch K-means on the
    standardised indices, combined by :func:`weedseg_ros.core.autolabel.auto_labels`.  Rows with a non-finite
    index get NO_LABEL.
    """
    from sklearn.cluster import MiniBatchKMeans
    from sklearn.mixture import GaussianMixture

    tgi = np.asarray(tgi, np.float64)
    vari = np.asarray(vari, np.float64)
    if tgi.shape != vari.shape or tgi.ndim != 1:
        raise TrainingDataError(f"tgi {tgi.shape} and vari {vari.shape} must be equal-length vectors")
    ok = np.isfinite(tgi) & np.isfinite(vari)
    labels = np.full(tgi.shape, NO_LABEL, np.uint8)
    if ok.sum() < 10:
        raise TrainingDataError(f"only {int(ok.sum())} points with colour: too few for automatic labels")
    Z = np.column_stack([tgi[ok], vari[ok]])
    Z = (Z - Z.mean(axis=0)) / np.maximum(Z.std(axis=0), 1e-12)
    gmm = GaussianMixture(2, covariance_type="full", init_params="kmeans", random_state=random_state).fit(Z)
    proba = gmm.predict_proba(Z)
    gmm_clusters = np.argmax(proba, axis=1)
    kmeans = MiniBatchKMeans(2, batch_size=batch_size, n_init=3, random_state=random_state).fit(Z)
    labels[ok] = auto_labels(gmm_clusters, kmeans.labels_, proba.max(axis=1), tgi[ok], threshold=threshold)
    return labels


def table_auto_labels(table: FeatureTable, random_state: int = 0, *, per_frame: bool = False) -> np.ndarray:
    """Automatic labels for a table: TGI/VARI from its point colours (else its colour feature columns).

    ``per_frame`` clusters each frame on its own (adapts to illumination changes between frames).
    """
    if table.rgb is not None:
        indices = colour_features(table.rgb, vari_min_denominator=0.02, vari_limit=5.0)
        tgi, vari = indices[:, 4].astype(np.float64), indices[:, 5].astype(np.float64)
        if table.rgb_valid is not None:
            tgi[~table.rgb_valid] = np.nan
            vari[~table.rgb_valid] = np.nan
    elif {"f_colour_tgi", "f_colour_vari"} <= set(table.feature_names):
        tgi = table.X[:, table.feature_names.index("f_colour_tgi")].astype(np.float64)
        vari = table.X[:, table.feature_names.index("f_colour_vari")].astype(np.float64)
    else:
        raise TrainingDataError("automatic labels need point colours (table.rgb) or the TGI/VARI colour features")
    if not per_frame:
        return fit_auto_labels(tgi, vari, random_state)
    labels = np.full(table.n_points, NO_LABEL, np.uint8)
    for frame in np.unique(table.frame):  # a loop over frames, each clustered as a whole
        rows = table.frame == frame
        labels[rows] = fit_auto_labels(tgi[rows], vari[rows], random_state)
    return labels


def resolve_labels(table: FeatureTable, source: str, random_state: int = 0) -> np.ndarray:
    """Training labels: ``gt`` (the table's ground truth), ``auto`` (paper 001) or a ``.npy`` of uint8 codes,
    one per table row (read without pickle)."""
    if source == "gt":
        return table.gt_label.copy()
    if source == "auto":
        return table_auto_labels(table, random_state)
    path = Path(source)
    try:
        labels = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise TrainingDataError(f"labels {source!r} are neither gt, auto nor a readable .npy file: {err}") from err
    if labels.shape != (table.n_points,) or not np.issubdtype(labels.dtype, np.integer):
        raise TrainingDataError(f"labels file {path} holds {labels.shape} {labels.dtype}, need ({table.n_points},) ints")
    unknown = set(np.unique(labels).tolist()) - set(CLASS_NAMES) - {NO_LABEL}
    if unknown:
        raise TrainingDataError(f"labels file {path} holds unknown class codes {sorted(unknown)}")
    return labels.astype(np.uint8)


def train_model(
    table: FeatureTable,
    labels: np.ndarray,
    kind: str = "svm",
    *,
    grid: Mapping[str, Sequence[float]] | None = None,
    cv: int = 3,
    random_state: int = 0,
    max_points: int | None = 20000,
    label_source: str = "gt",
    feature_config: FeatureConfig | None = None,
    n_jobs: int | None = None,
    class_weight: str | Mapping[int, float] = "balanced",
    cv_block: float = 1.0,
    cv_grouping: str = "track",
    grid_extensions: int = 2,
    classes: Sequence[int] = TRAINABLE_CLASSES,
) -> TrainedModel:
    """Train ``kind`` (svm | gmm | kmeans) on the table's rows labelled one of ``classes`` (:func:`check_classes`)
    and bundle it with its feature list and reference.

    The SVM's grid search validates on blocks of ``cv_block`` metres along the track (see :func:`track_blocks`),
    or with ``cv_grouping="image"`` on whole frames (images).  The stored feature configuration's groups are
    those of the table's feature columns.
    """
    if kind == "svm":
        groups, grouping = cv_groups(table, labels, max(int(cv), 2), cv_block, by=cv_grouping, classes=classes)
        result = train_svm(table.X, labels, grid, cv, random_state, max_points=max_points, n_jobs=n_jobs,
                           class_weight=class_weight, groups=groups, grid_extensions=grid_extensions, classes=classes)
        result.summary["cv_grouping"] = grouping
    elif kind == "gmm":
        result = train_gmm(table.X, labels, random_state=random_state, max_points=max_points, classes=classes)
    elif kind == "kmeans":
        result = train_kmeans(table.X, labels, random_state=random_state, max_points=max_points, classes=classes)
    else:
        raise ConfigError(f"model kind {kind!r} is not svm, gmm or kmeans")
    config = feature_config if feature_config is not None else table.feature_config
    if config is not None and table.feature_names:
        config = dataclasses.replace(config, groups=feature_groups(table.feature_names))
    summary = dict(result.summary, label_source=label_source, n_frames=int(np.unique(table.frame).size))
    return TrainedModel(
        classifier=result.classifier,
        feature_names=table.feature_names,
        feature_config=feature_config_to_dict(config) if config is not None else {},
        colour_reference=table.colour_reference,
        metadata={"training": summary, "library_versions": library_versions(),
                  "created_unix": time.time()},
    )
