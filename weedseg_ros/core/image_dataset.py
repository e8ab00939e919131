"""Annotated image folders in the common public crop / weed layout, and pixel-level helpers over them.

Layout of a dataset folder::

    images/NNN_image.png            RGB image
    annotations/NNN_annotation.png  colour code: crop (0, 255, 0), weed (255, 0, 0), soil / background black
                                    (any other colour: no label); or an index PNG (one channel): 0 soil,
                                    1 crop, 2 weed, anything else no label
    masks/NNN_mask.png              optional: vegetation 0, soil 255
    train_test_split.yaml           optional: ``train: [ids]`` and ``test: [ids]``
    camera.yaml                     optional: ``camera_height_m`` (distance from the camera to the ground along
                                    its axis) and ``focal_length_px``: the pixel size on the ground
    returns/NNN_returns.npz         optional: lidar returns seen in the image (``weedseg_ros export-returns``):
                                    float32 ``u`` (column), ``v`` (row) of each return's pixel (centres at
                                    integers), uint8 ``gt_label`` (the truth of the 3-D return); optionally the
                                    graph's prediction of each return, uint8 ``graph_label`` and float32
                                    ``graph_confidence``

``NNN`` is the image id (any text without ``_``; ids in the split file may be numbers, matched by value, so
``1`` finds ``001_image.png``).  Images are read with OpenCV and handed on as RGB.
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from weedseg_ros.core.labels import CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.errors import ConfigError, ImageFormatError, TrainingDataError

__all__ = [
    "ANNOTATION_COLOURS",
    "SPLIT_FILE",
    "CAMERA_FILE",
    "UNKNOWN_COLOUR",
    "NO_LABEL_COLOUR",
    "ImageDataset",
    "decode_annotation",
    "encode_annotation",
    "encode_prediction",
    "read_rgb",
    "write_rgb",
    "write_gray",
    "write_sample",
    "RETURN_FIELDS",
    "write_returns",
    "pixel_cloud",
    "sample_pixels",
    "component_vote_image",
]

#: The annotation colour code (RGB) of each class.
ANNOTATION_COLOURS = {SOIL: (0, 0, 0), CROP: (0, 255, 0), WEED: (255, 0, 0)}
#: What UNKNOWN (a prediction) and NO_LABEL (ground truth: the pixel sees nothing) are drawn as in pictures:
#: colours outside the public code, read back as no label (prediction files use :func:`encode_prediction`).
UNKNOWN_COLOUR = (128, 128, 128)
NO_LABEL_COLOUR = (255, 255, 255)
_IMAGE = re.compile(r"^(?P<id>[^_]+)_image\.png$")
SPLIT_FILE = "train_test_split.yaml"
CAMERA_FILE = "camera.yaml"
CAMERA_KEYS = ("camera_height_m", "focal_length_px")
#: The arrays of a returns file and their dtypes (the last two optional).
RETURN_FIELDS = {"u": np.float32, "v": np.float32, "gt_label": np.uint8, "graph_label": np.uint8,
                 "graph_confidence": np.float32}
_REQUIRED_RETURN_FIELDS = ("u", "v", "gt_label")


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour image file (gray images are repeated to three channels)."""
    array = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if array is None:
        raise ImageFormatError(f"{path} is not a readable image")
    return np.ascontiguousarray(array[..., ::-1])


def write_rgb(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB array as PNG (directories created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(np.asarray(rgb, np.uint8)[..., ::-1])):
        raise ImageFormatError(f"cannot write {path}")
    return path


def write_gray(path: str | os.PathLike, gray: np.ndarray) -> Path:
    """Write an (H, W) array of 0..255 as a one-channel uint8 PNG (directories created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(np.asarray(gray), np.uint8)):
        raise ImageFormatError(f"cannot write {path}")
    return path


def decode_annotation(array: np.ndarray) -> np.ndarray:
    """(H, W) uint8 class codes of an annotation: RGB colour code or a one-channel index image."""
    array = np.asarray(array)
    if array.ndim == 2:
        codes = array.astype(np.int64)
        return np.where(np.isin(codes, (SOIL, CROP, WEED)), codes, NO_LABEL).astype(np.uint8)
    if array.ndim != 3 or array.shape[2] != 3:
        raise ImageFormatError(f"an annotation is (H, W) class codes or (H, W, 3) RGB, got {array.shape}")
    red, green, blue = (array[..., c] >= 128 for c in range(3))
    dark = (array.astype(np.int64).sum(axis=2) <= 3 * 40)
    out = np.full(array.shape[:2], NO_LABEL, np.uint8)
    out[dark] = SOIL
    out[green & ~red & ~blue] = CROP
    out[red & ~green & ~blue] = WEED
    return out


def encode_annotation(labels: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB colour code of class codes (UNKNOWN gray, NO_LABEL white, other codes black)."""
    labels = np.asarray(labels)
    palette = np.zeros((256, 3), np.uint8)
    for code, colour in ANNOTATION_COLOURS.items():
        palette[code] = colour
    palette[UNKNOWN] = UNKNOWN_COLOUR
    palette[NO_LABEL] = NO_LABEL_COLOUR
    return palette[labels.astype(np.uint8)]


def encode_prediction(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rgb, unknown) of predicted class codes for a scorer of the public layout: ``rgb`` holds only the public
    code -- crop green, weed red, everything else (SOIL, UNKNOWN) black, the background -- and ``unknown`` is
    the (H, W) bool mask of the UNKNOWN pixels written as background."""
    labels = np.asarray(labels)
    unknown = ~np.isin(labels, (SOIL, CROP, WEED))
    return encode_annotation(np.where(unknown, SOIL, labels)), unknown


def _read_annotation(path: Path) -> np.ndarray:
    array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise ImageFormatError(f"{path} is not a readable annotation image")
    if array.ndim == 3:
        array = array[..., 2::-1] if array.shape[2] >= 3 else array[..., 0]
    return decode_annotation(array)


@dataclasses.dataclass(frozen=True)
class ImageDataset:
    """A folder of the layout above: its ids (sorted) and the optional split."""

    root: Path
    ids: tuple[str, ...]
    split: dict[str, tuple[str, ...]] | None
    camera: dict[str, float] | None = None  # camera.yaml's camera_height_m and focal_length_px

    @classmethod
    def open(cls, root: str | os.PathLike) -> "ImageDataset":
        """Scan ``root``; :class:`TrainingDataError` if it has no ``images/NNN_image.png`` with an annotation."""
        root = Path(root)
        images = root / "images"
        if not images.is_dir():
            raise TrainingDataError(f"{root} has no images/ folder (layout: images/NNN_image.png, "
                                    "annotations/NNN_annotation.png)")
        ids = sorted(m.group("id") for p in images.iterdir() if (m := _IMAGE.match(p.name)))
        missing = [i for i in ids if not (root / "annotations" / f"{i}_annotation.png").is_file()]
        if missing:
            raise TrainingDataError(f"{root}: images without annotations/NNN_annotation.png: {missing[:5]}")
        if not ids:
            raise TrainingDataError(f"{root}/images holds no NNN_image.png")
        return cls(root, tuple(ids), _read_split(root / SPLIT_FILE, ids), _read_camera(root / CAMERA_FILE))

    def select(self, part: str | None = None, ids: Sequence[str] | None = None) -> tuple[str, ...]:
        """The ids to use: ``ids`` if given (matched by value), else the split's ``part`` (train / test), else all."""
        if ids:
            return tuple(_match_ids(ids, self.ids, "--ids"))
        if part is not None and self.split is not None and part in self.split:
            return self.split[part]
        return self.ids

    def image(self, image_id: str) -> np.ndarray:
        return read_rgb(self.root / "images" / f"{image_id}_image.png")

    def annotation(self, image_id: str) -> np.ndarray:
        """(H, W) uint8 class codes of image ``image_id``."""
        return _read_annotation(self.root / "annotations" / f"{image_id}_annotation.png")

    def mask(self, image_id: str) -> np.ndarray | None:
        """(H, W) bool vegetation of ``masks/NNN_mask.png`` (vegetation 0, soil 255), or None without one."""
        path = self.root / "masks" / f"{image_id}_mask.png"
        if not path.is_file():
            return None
        array = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if array is None:
            raise ImageFormatError(f"{path} is not a readable mask image")
        return array < 128

    def returns(self, image_id: str) -> dict[str, np.ndarray] | None:
        """The arrays of ``returns/NNN_returns.npz`` (:data:`RETURN_FIELDS`, equal lengths), or None without one;
        :class:`TrainingDataError` for a file that lacks ``u``, ``v``, ``gt_label`` or whose lengths differ."""
        path = self.root / "returns" / f"{image_id}_returns.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as content:
                arrays = {k: np.asarray(content[k], dtype) for k, dtype in RETURN_FIELDS.items() if k in content.files}
        except (OSError, ValueError) as err:
            raise TrainingDataError(f"{path} is not a readable returns file: {err}") from err
        lengths = {k: a.shape for k, a in arrays.items()}
        if any(k not in arrays for k in _REQUIRED_RETURN_FIELDS) or len(set(lengths.values())) != 1 \
                or arrays["u"].ndim != 1:
            raise TrainingDataError(f"{path} needs equally long 1-D arrays {list(_REQUIRED_RETURN_FIELDS)} "
                                    f"(optional graph_label, graph_confidence), got {lengths}")
        return arrays

    def sample(self, image_id: str) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, labels) of one image; ImageFormatError when their sizes differ.  With a mask, annotated soil
        pixels the mask calls vegetation (and the reverse) are left unlabelled."""
        rgb, labels = self.image(image_id), self.annotation(image_id)
        if rgb.shape[:2] != labels.shape:
            raise ImageFormatError(f"image {image_id}: image {rgb.shape[:2]} and annotation {labels.shape} differ")
        mask = self.mask(image_id)
        if mask is not None and mask.shape == labels.shape:
            disagree = ((labels == SOIL) & mask) | (np.isin(labels, (CROP, WEED)) & ~mask)
            labels = np.where(disagree, NO_LABEL, labels).astype(np.uint8)
        return rgb, labels


def _match_ids(wanted: Sequence[object], ids: Sequence[str], where: str) -> list[str]:
    by_value = {}
    for i in ids:
        by_value[i] = i
        if i.isdigit():
            by_value[str(int(i))] = i
    out, unknown = [], []
    for w in wanted:
        key = str(w).strip()
        key = str(int(key)) if key.isdigit() and key not in by_value else key
        if key in by_value:
            out.append(by_value[key])
        else:
            unknown.append(w)
    if unknown:
        raise TrainingDataError(f"{where}: ids {unknown[:5]} are not in the dataset")
    return out


def _read_yaml_mapping(path: Path) -> dict:
    import yaml

    try:
        content = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as err:
        raise TrainingDataError(f"{path} is not readable YAML: {err}") from err
    if not isinstance(content, dict):
        raise TrainingDataError(f"{path} must be a mapping")
    return content


def _read_camera(path: Path) -> dict[str, float] | None:
    if not path.is_file():
        return None
    content = _read_yaml_mapping(path)
    try:
        camera = {key: float(content[key]) for key in CAMERA_KEYS}
    except (KeyError, TypeError, ValueError) as err:
        raise TrainingDataError(f"{path} needs numbers {list(CAMERA_KEYS)}: {err}") from err
    if not all(np.isfinite(v) and v > 0 for v in camera.values()):
        raise TrainingDataError(f"{path}: {camera} must be positive")
    return camera


def _read_split(path: Path, ids: Sequence[str]) -> dict[str, tuple[str, ...]] | None:
    if not path.is_file():
        return None
    content = _read_yaml_mapping(path)
    split = {}
    for part in ("train", "test"):
        values = content.get(part)
        if values is None:
            continue
        if not isinstance(values, list):
            raise TrainingDataError(f"{path}: {part} must be a list of ids")
        split[part] = tuple(_match_ids(values, ids, str(path)))
    return split


def write_sample(root: str | os.PathLike, image_id: str, rgb: np.ndarray, labels: np.ndarray) -> None:
    """Write one image, its colour-coded annotation and its mask (vegetation 0, soil 255) into ``root``."""
    root = Path(root)
    write_rgb(root / "images" / f"{image_id}_image.png", rgb)
    write_rgb(root / "annotations" / f"{image_id}_annotation.png", encode_annotation(labels))
    write_gray(root / "masks" / f"{image_id}_mask.png", np.where(np.isin(labels, (CROP, WEED)), 0, 255))


def write_returns(root: str | os.PathLike, image_id: str, **arrays: np.ndarray) -> Path:
    """Write ``returns/NNN_returns.npz`` of image ``image_id`` (the arrays of :data:`RETURN_FIELDS`)."""
    unknown = sorted(set(arrays) - set(RETURN_FIELDS))
    if unknown or any(k not in arrays for k in _REQUIRED_RETURN_FIELDS):
        raise ConfigError(f"a returns file holds {list(RETURN_FIELDS)} (u, v, gt_label required), got {sorted(arrays)}")
    path = Path(root) / "returns" / f"{image_id}_returns.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{k: np.asarray(v, RETURN_FIELDS[k]).reshape(-1) for k, v in arrays.items()})
    return path


def pixel_cloud(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """A structured array with float32 ``u`` (column), ``v`` (row): the pixels as points for the extractor."""
    cloud = np.empty(np.asarray(rows).shape[0], dtype=[("u", np.float32), ("v", np.float32)])
    cloud["u"], cloud["v"] = cols, rows
    return cloud


def sample_pixels(labels: np.ndarray, per_class: int, rng: np.random.Generator) -> np.ndarray:
    """Flat pixel indices: up to ``per_class`` random pixels of each of SOIL, CROP, WEED (sorted)."""
    if per_class < 1:
        raise ConfigError(f"per_class={per_class} must be >= 1")
    flat = np.asarray(labels).reshape(-1)
    picked = []
    for code in (SOIL, CROP, WEED):
        where = np.flatnonzero(flat == code)
        if where.size:
            picked.append(rng.choice(where, size=min(per_class, where.size), replace=False))
    return np.sort(np.concatenate(picked)) if picked else np.empty(0, np.int64)


def component_vote_image(labels: np.ndarray, confidence: np.ndarray, weed_share: float = 0.5,
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Plant-object vote in image space: 8-connected CROP/WEED pixels form one object, which becomes WEED when
    WEED holds at least ``weed_share`` of its confidence, else CROP (as :func:`weedseg_ros.core.smoothing.
    component_vote` over clouds).  Returns ``(labels, confidence)``; other pixels and objects of zero
    confidence are unchanged."""
    labels = np.asarray(labels, np.uint8)
    confidence = np.asarray(confidence, np.float32)
    if labels.ndim != 2 or confidence.shape != labels.shape:
        raise ImageFormatError(f"labels {labels.shape} and confidence {confidence.shape} must be one (H, W) image")
    plant = np.isin(labels, (CROP, WEED))
    n_objects, objects = cv2.connectedComponents(plant.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    obj = objects[plant]
    weight = np.clip(np.nan_to_num(confidence[plant]), 0.0, 1.0).astype(np.float64)
    weed = np.bincount(obj, weights=weight * (labels[plant] == WEED), minlength=n_objects)
    total = np.bincount(obj, weights=weight, minlength=n_objects)
    share = np.divide(weed, total, out=np.zeros(n_objects), where=total > 0)
    decided = total[obj] > 0
    object_label = np.where(share >= weed_share, WEED, CROP).astype(np.uint8)
    out_labels, out_conf = labels.copy(), confidence.copy()
    rows, cols = np.nonzero(plant)
    rows, cols, obj = rows[decided], cols[decided], obj[decided]
    out_labels[rows, cols] = object_label[obj]
    out_conf[rows, cols] = np.where(object_label[obj] == WEED, share[obj], 1.0 - share[obj]).astype(np.float32)
    return out_labels, out_conf
