"""The classifier's stage: a frame's observations labelled, fused per point and smoothed; the classified cloud."""

from __future__ import annotations

import dataclasses

import numpy as np

from weedseg_ros import graph
from weedseg_ros.core.clock import StreamClock
from weedseg_ros.core.cloud import drop_fields, with_fields, xyz
from weedseg_ros.core.colour import pack_rgb_float, unpack_rgb
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.features import features_from_cloud
from weedseg_ros.core.model_file import TrainedModel
from weedseg_ros.core.point_state import N_OBS_FIELD, LabelFusion, lookup_ids, point_ids
from weedseg_ros.core.smoothing import SmoothingConfig, smooth_labels
from weedseg_ros.core.stages.overlay import class_colour_table, draw_overlay
from weedseg_ros.core.stages.reports import WarningCallback, ignore_warning
from weedseg_ros.errors import InputRejected

__all__ = ["ClassificationConfig", "ClassificationStage"]


@dataclasses.dataclass(frozen=True)
class ClassificationConfig:
    """What the classified cloud holds."""

    colour_mode: str = param("class", "rgb of the classified cloud: 'class' colours or the 'original' colour", choices=("class", "original"))
    unknown_below: float = param(0.0, "predictions less confident than this become UNKNOWN", min=0.0, max=1.0)
    keep_features: bool = param(False, f"keep the feature fields in {graph.absolute('classified')}")
    overlay_radius: int = param(1, "half-width of the square drawn per point in the overlay [px]", min=0, max=20, advanced=True)

    def __post_init__(self) -> None:
        validate(self)


class ClassificationStage:
    """Labels a frame's observations with a trained model, fuses them per point, smooths the labels over the
    plants (``smoothing``) and builds the classified cloud and the overlay.

    :meth:`classify` takes the feature cloud (the rows the colouriser marked ``observed``, with their
    ``point_id`` and feature fields) and the frame's whole coloured buffer.  Each observation is classified
    once and added to :class:`~weedseg_ros.core.point_state.LabelFusion`; the classified cloud is the buffer,
    every point with its fused label, ``confidence`` and ``n_obs``.  A feature cloud without ``point_id``, or
    no buffer, is classified on its own (each frame independent; the classified cloud is the feature cloud).
    A clock jump of the frames either way (:mod:`weedseg_ros.core.clock`) resets the fusion (``on_warning``
    ``clock_jump``): the integrator restarted, and its point ids with it.
    """

    def __init__(self, model: TrainedModel, config: ClassificationConfig, smoothing: SmoothingConfig | None = None,
                 *, on_warning: WarningCallback = ignore_warning) -> None:
        self.model = model
        self.config = config
        self.smoothing = smoothing if smoothing is not None else SmoothingConfig()
        self.feature_names = tuple(model.feature_names)
        self.colours = class_colour_table()
        self.fusion = LabelFusion()
        self.on_warning = on_warning
        self.clock = StreamClock("classified frame")

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        return {"fused_points": len(self.fusion)}

    def _predict(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        names = features.dtype.names or ()
        missing = [n for n in self.feature_names if n not in names]
        if missing:
            raise InputRejected("missing_features", f"feature cloud lacks {len(missing)} model feature(s), e.g. {missing[:3]}")
        return self.model.classifier.predict(features_from_cloud(features.reshape(-1), self.feature_names),
                                             unknown_below=self.config.unknown_below)

    def classify(self, features: np.ndarray, buffer: np.ndarray | None = None,
                 stamp_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(classified_cloud, labels)``: x, y, z, ``rgb``, ``label`` UINT8, ``confidence`` FLOAT32, ``n_obs``
        UINT16 (fused path) + pass-through fields.

        The feature fields are dropped unless ``keep_features`` (fused path: the features of this frame's
        observations, NaN for the other points); an organized input stays organized.
        """
        labels, confidence = self._predict(features)
        observation_ids = point_ids(features)
        if buffer is None or observation_ids is None:
            out_shape, base = features.shape, features.reshape(-1)
            n_obs = None
            extra = {}
        else:
            self._check_clock(stamp_ns)
            buffer_ids = point_ids(buffer)
            if buffer_ids is None:
                raise InputRejected("no_point_ids", "the coloured cloud has no point_id field: observations cannot be fused")
            self.fusion.add(observation_ids, labels, confidence)
            labels, confidence, n_obs = self.fusion.fused(buffer_ids)
            out_shape, base = buffer.shape, buffer.reshape(-1)
            extra = self._observed_features(features, observation_ids, buffer_ids) if self.config.keep_features else {}
        flat = base
        names = flat.dtype.names or ()
        labels, confidence = smooth_labels(xyz(flat), labels, confidence, self.smoothing)
        if self.config.colour_mode == "original":
            if "rgb" not in names:
                raise InputRejected("no_rgb_field", "colour_mode 'original' needs an rgb field in the feature cloud")
            rgb = pack_rgb_float(unpack_rgb(flat["rgb"]))  # FLOAT32 0x00RRGGBB from any packed form (bits, not values)
        else:
            rgb = pack_rgb_float(self.colours[labels])
        base = flat if self.config.keep_features else drop_fields(flat, [n for n in self.feature_names if n in names])
        if "rgb" in (base.dtype.names or ()) and base.dtype["rgb"] != np.float32:
            base = drop_fields(base, ["rgb"])
        added = {"rgb": rgb, "label": labels.astype(np.uint8), "confidence": confidence.astype(np.float32)}
        if n_obs is not None:
            added[N_OBS_FIELD] = n_obs
        classified = with_fields(base, {**added, **extra})
        if len(out_shape) == 2:
            classified = classified.reshape(out_shape)
        return classified, labels

    def add_observations(self, features: np.ndarray, stamp_ns: int) -> int:
        """Fuse the observations of a frame whose coloured buffer never came (the feature cloud, with
        ``point_id``): the points keep the labels in the classified clouds after it, as if it had been
        classified (the feature extractor does not observe them again).  The number of observations fused.

        Raises :class:`InputRejected` (``stale_features``) for a frame from before a clock jump of the
        classified frames (its point ids are of the integrator's previous run), and as :meth:`classify` does
        for features that are not the model's or have no ``point_id``.
        """
        ids = point_ids(features)
        if ids is None:
            raise InputRejected("no_point_ids", "an unpaired feature cloud without point_id cannot be fused")
        if (jump := self.clock.jump(int(stamp_ns))) is not None:
            raise InputRejected("stale_features", f"an unpaired feature cloud from before the clock jumped {jump}")
        labels, confidence = self._predict(features)
        self.fusion.add(ids, labels, confidence)
        return int(ids.size)

    def _check_clock(self, stamp_ns: int | None) -> None:
        if stamp_ns is None:
            return
        if (jump := self.clock.admit(stamp_ns)) is not None:
            self.on_warning("clock_jump", f"classified frames' clock jumped {jump}: fused labels reset")
            self.fusion.reset()
        self.clock.observe(stamp_ns)

    def _observed_features(self, features: np.ndarray, observation_ids: np.ndarray,
                           buffer_ids: np.ndarray) -> dict[str, np.ndarray]:
        """The observations' feature columns on the buffer's rows (NaN for points not observed now)."""
        order = np.argsort(observation_ids, kind="stable")
        found, position = lookup_ids(observation_ids[order], buffer_ids)
        flat = features.reshape(-1)
        out = {}
        for name in self.feature_names:
            column = np.full(buffer_ids.size, np.nan, np.float32)
            column[found] = np.asarray(flat[name], np.float32)[order[position[found]]]
            out[name] = column
        return out

    def overlay(self, classified: np.ndarray, rgb_image: np.ndarray) -> np.ndarray:
        """The camera image with the classified points drawn in class colours (needs ``u``, ``v``)."""
        flat = classified.reshape(-1)
        names = flat.dtype.names or ()
        if "u" not in names or "v" not in names:
            raise InputRejected("overlay_no_pixels", "classified cloud has no u, v fields: no overlay")
        visible = np.asarray(flat["visible"]) != 0 if "visible" in names else np.ones(flat.shape[0], bool)
        return draw_overlay(rgb_image, np.asarray(flat["u"], np.float64), np.asarray(flat["v"], np.float64),
                            visible, np.asarray(flat["label"]), self.config.overlay_radius, self.colours)
