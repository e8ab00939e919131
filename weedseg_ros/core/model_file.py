"""The safe model file: one ``.npz`` of plain numeric arrays plus embedded UTF-8 JSON, never pickle.

Pickle/joblib model files execute code when loaded; a robot must be able to load a model handed to it without
trusting its author.  So the file holds only numeric arrays, read with ``np.load(allow_pickle=False)``, and
one ``uint8`` array ``__meta__`` with the UTF-8 JSON header::

    {"format": "weedseg_ros.model", "format_version": 1, "kind": "svm"|"gmm"|"kmeans",
     "feature_names": [...in column order...], "class_codes": [...], "class_names": [...],
     "feature_config": {...FeatureConfig fields...}, "has_colour_reference": bool,
     "arrays": [names of the classifier arrays], "metadata": {library versions, training summary, ...}}

Classifier arrays are stored as ``clf/<name>``, the colour histogram reference as ``colour_reference``.
Anything unexpected -- truncated or corrupt zip, bad JSON, unknown format version, missing arrays,
inconsistent shapes, object or string arrays -- raises :class:`ModelFileError` naming the problem.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import zipfile
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from weedseg_ros.core.classifier import CLASSIFIER_KINDS, Classifier, classifier_from_arrays
from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, feature_config_from_dict, upgrade_feature_dict
from weedseg_ros.core.labels import CLASS_NAMES
from weedseg_ros.errors import ConfigError, ModelFileError

__all__ = [
    "TrainedModel", "save_model", "load_model", "check_features", "library_versions", "FORMAT_VERSION",
    "feature_fingerprint", "check_fingerprint", "check_colour_reference", "reference_digest", "model_feature_config",
]

FORMAT_NAME = "weedseg_ros.model"
FORMAT_VERSION = 1
_META_KEY = "__meta__"
_CLF_PREFIX = "clf/"
_COLOUR_KEY = "colour_reference"
# Array kinds a model file may hold: booleans, integers, unsigned, floats (no objects, strings, void, ...).
_ALLOWED_KINDS = frozenset("biuf")


@dataclasses.dataclass(frozen=True)
class TrainedModel:
    """A classifier with everything needed to use it: feature order, feature config, colour reference.

    ``feature_config`` is the :class:`~weedseg_ros.core.features.FeatureConfig` as a plain dict (so a node
    rebuilds exactly the extractor the model was trained with); ``colour_reference`` the (3, 256) histogram
    the images are matched to, or None; ``metadata`` free JSON (training summary, library versions, ...).
    """

    classifier: Classifier
    feature_names: tuple[str, ...]
    feature_config: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    colour_reference: np.ndarray | None = None
    metadata: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "feature_names", tuple(str(n) for n in self.feature_names))
        if len(set(self.feature_names)) != len(self.feature_names):
            raise ModelFileError("feature_names holds duplicates")
        if len(self.feature_names) != self.classifier.n_features:
            raise ModelFileError(
                f"{len(self.feature_names)} feature names for a classifier of {self.classifier.n_features} features"
            )
        if self.colour_reference is not None:
            ref = np.asarray(self.colour_reference, dtype=np.float64)
            if ref.shape != (3, 256) or not np.all(np.isfinite(ref)) or np.any(ref < 0):
                raise ModelFileError(f"colour_reference must be a finite non-negative (3, 256) array, got {ref.shape}")
            object.__setattr__(self, "colour_reference", ref)

    @property
    def kind(self) -> str:
        return self.classifier.kind

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(CLASS_NAMES[int(c)] for c in self.classifier.classes)


def library_versions() -> dict[str, str]:
    """Versions of the libraries that shaped a model (recorded in its metadata for provenance)."""
    versions = {"python": platform.python_version(), "numpy": np.__version__}
    for module in ("scipy", "sklearn", "cv2"):
        try:
            versions[module] = __import__(module).__version__
        except ImportError:
            continue
    try:
        from weedseg_ros import __version__ as ours

        versions["weedseg_ros"] = ours
    except ImportError:
        pass
    return versions


def _jsonable(value: Any, where: str) -> Any:
    """``value`` converted to plain JSON types (numpy scalars/arrays to numbers/lists), or ModelFileError."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, where) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), where)
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise ModelFileError(f"metadata {where} of type {type(value).__name__} cannot be stored as JSON")


def save_model(path: str | os.PathLike, model: TrainedModel, metadata: Mapping[str, Any] | None = None) -> Path:
    """Write ``model`` (plus ``metadata`` merged over ``model.metadata``) to ``path`` atomically; return the path.

    Library versions are added under ``metadata["library_versions"]`` unless given.
    """
    if not isinstance(model, TrainedModel):
        raise ModelFileError(f"save_model expects a TrainedModel, got {type(model).__name__}")
    path = Path(path)
    arrays = {f"{_CLF_PREFIX}{k}": np.asarray(v) for k, v in model.classifier.to_arrays().items()}
    # The covariance type of a GMM is a string: store it in the JSON, not as a (unicode) array.
    covariance_type = arrays.pop(f"{_CLF_PREFIX}covariance_type", None)
    merged = dict(model.metadata)
    merged.update(metadata or {})
    merged.setdefault("library_versions", library_versions())
    header = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "kind": model.kind,
        "feature_names": list(model.feature_names),
        "class_codes": [int(c) for c in model.classifier.classes],
        "class_names": list(model.class_names),
        "feature_config": _jsonable(dict(model.feature_config), "feature_config"),
        "has_colour_reference": model.colour_reference is not None,
        "arrays": sorted(k[len(_CLF_PREFIX) :] for k in arrays),
        "covariance_type": None if covariance_type is None else str(covariance_type),
        "metadata": _jsonable(merged, "metadata"),
    }
    if model.colour_reference is not None:
        arrays[_COLOUR_KEY] = model.colour_reference
    for name, array in arrays.items():
        if array.dtype.kind not in _ALLOWED_KINDS:
            raise ModelFileError(f"array {name!r} has dtype {array.dtype}; only numeric arrays are stored")
    arrays[_META_KEY] = np.frombuffer(json.dumps(header, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, **arrays)
        os.replace(tmp, path)
    except OSError as err:
        raise ModelFileError(f"cannot write model file {path}: {err}") from err
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


#: Limits on what a model file may unpack to (a trained SVM of 5k support vectors x 46 features is ~1 MB): a
#: deflated member of zeros grows ~1000-fold, so the sizes are checked before anything is inflated.
MAX_MEMBERS = 64
MAX_MEMBER_BYTES = 256 * 1024 * 1024
MAX_TOTAL_BYTES = 512 * 1024 * 1024


def _check_members(archive: zipfile.ZipFile, path: Path) -> None:
    """Refuse archives whose member count or uncompressed sizes exceed the limits, or non-array members."""
    members = archive.infolist()
    if len(members) > MAX_MEMBERS:
        raise ModelFileError(f"model file {path} has {len(members)} members (at most {MAX_MEMBERS})")
    total = 0
    for member in members:
        if not member.filename.endswith(".npy"):
            raise ModelFileError(f"model file {path}: member {member.filename!r} is not a .npy array")
        if member.file_size > MAX_MEMBER_BYTES:
            raise ModelFileError(f"model file {path}: member {member.filename!r} unpacks to {member.file_size} bytes "
                                 f"(at most {MAX_MEMBER_BYTES})")
        total += member.file_size
    if total > MAX_TOTAL_BYTES:
        raise ModelFileError(f"model file {path} unpacks to {total} bytes (at most {MAX_TOTAL_BYTES})")


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    """All arrays of the npz (pickle refused, sizes bounded), or ModelFileError for unreadable/corrupt files."""
    if not path.is_file():
        raise ModelFileError(f"model file {path} does not exist")
    try:
        with zipfile.ZipFile(path) as archive:  # np.load reads members without checking their CRC
            _check_members(archive, path)
            damaged = archive.testzip()
        if damaged is not None:
            raise ModelFileError(f"model file {path}: member {damaged!r} fails its CRC check (corrupt)")
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
        raw = [name for name, value in arrays.items() if not isinstance(value, np.ndarray)]
        if raw:
            raise ModelFileError(f"model file {path}: member(s) {raw} are not .npy arrays")
        return arrays
    except ModelFileError:
        raise
    except ValueError as err:  # object arrays need pickle -> refused; or a damaged .npy header
        raise ModelFileError(f"model file {path} holds an unreadable or object (pickled) array, refused: {err}") from err
    except (zipfile.BadZipFile, EOFError, OSError, KeyError, zipfile.LargeZipFile) as err:
        raise ModelFileError(f"model file {path} is corrupt or truncated: {err}") from err
    except Exception as err:  # zlib.error and friends from a damaged member
        raise ModelFileError(f"model file {path} cannot be read: {type(err).__name__}: {err}") from err


def _parse_header(raw: np.ndarray | None, path: Path) -> dict[str, Any]:
    if raw is None:
        raise ModelFileError(f"model file {path} has no {_META_KEY} header (not a weedseg_ros model)")
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise ModelFileError(f"model file {path}: header must be a 1-D uint8 array")
    try:
        header = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ModelFileError(f"model file {path}: header JSON is corrupt: {err}") from err
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise ModelFileError(f"model file {path} is not a {FORMAT_NAME} file")
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise ModelFileError(f"model file {path} has format version {version!r}; this build reads {FORMAT_VERSION}")
    for key, kind in (("kind", str), ("feature_names", list), ("class_codes", list), ("arrays", list)):
        if not isinstance(header.get(key), kind):
            raise ModelFileError(f"model file {path}: header field {key!r} is missing or not a {kind.__name__}")
    if header["kind"] not in CLASSIFIER_KINDS:
        raise ModelFileError(f"model file {path}: unknown classifier kind {header['kind']!r}")
    if not all(isinstance(c, int) and not isinstance(c, bool) for c in header["class_codes"]):
        raise ModelFileError(f"model file {path}: header class_codes {header['class_codes']!r} must be integers")
    if not all(isinstance(n, str) for n in header["feature_names"] + header["arrays"]):
        raise ModelFileError(f"model file {path}: header feature_names / arrays must be strings")
    return header


def load_model(path: str | os.PathLike) -> TrainedModel:
    """Read and fully validate a model file written by :func:`save_model`; :class:`ModelFileError` otherwise."""
    path = Path(path)
    arrays = _read_arrays(path)
    header = _parse_header(arrays.pop(_META_KEY, None), path)
    expected = {f"{_CLF_PREFIX}{name}" for name in header["arrays"]} | {_COLOUR_KEY}
    unexpected = sorted(set(arrays) - expected)
    if unexpected:
        raise ModelFileError(f"model file {path}: unexpected member(s) {unexpected} (not named by its header)")
    for name, array in arrays.items():
        if array.dtype.kind not in _ALLOWED_KINDS:
            raise ModelFileError(f"model file {path}: array {name!r} has non-numeric dtype {array.dtype}")
    clf_arrays: dict[str, Any] = {}
    for name in header["arrays"]:
        key = f"{_CLF_PREFIX}{name}"
        if key not in arrays:
            raise ModelFileError(f"model file {path}: classifier array {name!r} is missing")
        clf_arrays[name] = arrays[key]
    if header.get("covariance_type") is not None:
        clf_arrays["covariance_type"] = header["covariance_type"]
    classifier = classifier_from_arrays(header["kind"], clf_arrays)
    stored_codes = [int(c) for c in classifier.classes]
    if stored_codes != [int(c) for c in header["class_codes"]]:
        raise ModelFileError(f"model file {path}: header class codes {header['class_codes']} != arrays {stored_codes}")
    colour_reference = None
    if header.get("has_colour_reference"):
        if _COLOUR_KEY not in arrays:
            raise ModelFileError(f"model file {path}: colour_reference array is missing")
        colour_reference = arrays[_COLOUR_KEY]
    feature_config = header.get("feature_config") or {}
    metadata = header.get("metadata") or {}
    if not isinstance(feature_config, dict) or not isinstance(metadata, dict):
        raise ModelFileError(f"model file {path}: feature_config/metadata must be JSON objects")
    return TrainedModel(
        classifier=classifier,
        feature_names=tuple(header["feature_names"]),
        feature_config=upgrade_feature_dict(feature_config) if feature_config else {},
        colour_reference=colour_reference,
        metadata=metadata,
    )


def _config_dict(config: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    if isinstance(config, Mapping):
        return upgrade_feature_dict(config)
    raise ModelFileError(f"feature_config must be a FeatureConfig or a mapping, got {type(config).__name__}")


def _same_value(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return float(a) == float(b)
    return a == b


def check_features(
    model: TrainedModel, configured_names: Sequence[str], *, feature_config: Any = None
) -> None:
    """Raise :class:`ModelFileError` unless the extractor's feature names equal the model's, in order.

    With ``feature_config`` (a FeatureConfig or its dict), its parameters must also equal those the model was
    trained with (same names computed with another window size would silently be different features);
    ``groups`` is left to the name check, and fields the model does not record are not compared.
    """
    expected, given = list(model.feature_names), list(configured_names)
    if expected != given:
        missing = [n for n in expected if n not in given]
        extra = [n for n in given if n not in expected]
        parts = []
        if missing:
            parts.append(f"missing {missing}")
        if extra:
            parts.append(f"unexpected {extra}")
        if not parts:
            first = next(i for i, (a, b) in enumerate(zip(expected, given)) if a != b)
            parts.append(
                f"order differs from position {first} ({given[first]!r} where the model has {expected[first]!r})"
            )
        raise ModelFileError(f"configured features do not match the model: {'; '.join(parts)}")
    if feature_config is None or not model.feature_config:
        return
    configured = _config_dict(feature_config)
    differing = [
        f"{key}={configured[key]!r} (model: {value!r})"
        for key, value in _config_dict(model.feature_config).items()
        if key != "groups" and key in configured and not _same_value(configured[key], value)
    ]
    if differing:
        raise ModelFileError(f"feature parameters differ from the model's: {', '.join(differing)}")


def model_feature_config(model: TrainedModel) -> FeatureConfig:
    """The :class:`FeatureConfig` ``model`` was trained with: the feature settings a
    node computes its features with.  :class:`ModelFileError` when the file records none, or settings that are
    no FeatureConfig or do not give the model's feature names in order."""
    if not model.feature_config:
        raise ModelFileError("the model file records no feature settings (feature_config): train it again with the "
                             "training tool, which stores them")
    try:
        config = feature_config_from_dict(model.feature_config)
    except ConfigError as err:
        raise ModelFileError(f"the model file's feature settings are no FeatureConfig: {err}") from err
    check_features(model, FeatureExtractor(config).feature_names)
    return config


# -- what the feature extractor computes, announced to the classifier -------------------------------------------
FINGERPRINT_FORMAT = "weedseg_ros.features/1"


def reference_digest(colour_reference: np.ndarray | None) -> str | None:
    """SHA-1 of a colour reference (histogram) as float64 bytes; None for none."""
    if colour_reference is None:
        return None
    return hashlib.sha1(np.ascontiguousarray(colour_reference, dtype=np.float64).tobytes()).hexdigest()


def feature_fingerprint(feature_names: Sequence[str], feature_config: Any,
                        colour_reference: np.ndarray | None) -> dict[str, Any]:
    """JSON-able description of the features an extractor computes: names, parameters, colour reference digest.

    The feature extractor node publishes it (latched) so that the classifier can check it against its model:
    the same feature names computed with other parameters or from differently matched images are other features.
    """
    return {
        "format": FINGERPRINT_FORMAT,
        "feature_names": [str(n) for n in feature_names],
        "feature_config": {k: list(v) if isinstance(v, tuple) else v for k, v in _config_dict(feature_config).items()},
        "colour_reference_sha1": reference_digest(colour_reference),
    }


def check_colour_reference(model: TrainedModel, feature_names: Sequence[str], feature_config: Any,
                           digest: str | None) -> None:
    """Raise :class:`ModelFileError` unless features were computed from images matched as the model's were.

    ``digest``: :func:`reference_digest` of the colour reference the features were computed with (None: none).
    It matters only when there are image features (colour, texture) and a colour normalisation is on.
    """
    image_features = any(not str(n).startswith("f_range_") for n in feature_names)
    matching = _config_dict(feature_config).get("normalisation") != "none" if feature_config is not None else True
    if image_features and matching and digest != reference_digest(model.colour_reference):
        raise ModelFileError("the features' colour reference (colour normalisation) is not the model's: colour and "
                             "texture features are then not what the model was trained on (give the same model_path)")


def check_fingerprint(model: TrainedModel, fingerprint: Any) -> None:
    """Raise :class:`ModelFileError` unless the announced features are the ones ``model`` was trained on."""
    if not isinstance(fingerprint, Mapping) or fingerprint.get("format") != FINGERPRINT_FORMAT:
        raise ModelFileError(f"not a {FINGERPRINT_FORMAT} feature description: {str(fingerprint)[:200]}")
    names, config = fingerprint.get("feature_names"), fingerprint.get("feature_config")
    if not isinstance(names, list) or not isinstance(config, Mapping):
        raise ModelFileError("feature description lacks feature_names / feature_config")
    check_features(model, names, feature_config=dict(config))
    check_colour_reference(model, names, dict(config), fingerprint.get("colour_reference_sha1"))
