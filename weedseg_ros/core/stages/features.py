"""The feature extractor's stage: features of the points each coloured frame observes."""

from __future__ import annotations

import numpy as np

from weedseg_ros.core.clock import StreamClock
from weedseg_ros.core.cloud import visible_mask
from weedseg_ros.core.features import FeatureExtractor
from weedseg_ros.core.point_state import ObservationConfig, ObservationTracker, pixel_margin, point_ids
from weedseg_ros.core.stages.reports import WarningCallback, ignore_warning

__all__ = ["FeatureStage"]


class FeatureStage:
    """Features of the points each coloured frame observes (:class:`ObservationTracker`, by ``point_id``).

    :meth:`process` returns the feature cloud: the observed rows of the coloured buffer, every field kept,
    plus the feature fields.  The k-NN neighbourhoods use the whole buffer, so each frame costs the points its
    image observes, not the buffer.  A frame this stage never sees (skipped while busy) observes nothing: its
    points are observed by the next frame that sees them.  A cloud without ``point_id`` is featured whole
    (every frame independent).  A clock jump of the frames either way (:mod:`weedseg_ros.core.clock`) resets
    the observations (``on_warning`` ``clock_jump``): the integrator restarted, and its point ids with it.
    """

    def __init__(self, extractor: FeatureExtractor, observation: ObservationConfig | None = None, *,
                 on_warning: WarningCallback = ignore_warning) -> None:
        self.extractor = extractor
        self.observations = ObservationTracker(observation)
        self.on_warning = on_warning
        self.clock = StreamClock("coloured frame")

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        return {"observed_points": len(self.observations)}

    @property
    def needs_image(self) -> bool:
        """Whether :meth:`process` needs the frame's image (:attr:`FeatureExtractor.needs_image`).  Without one, a
        point's first visible view is the view it is observed by."""
        return self.extractor.needs_image

    def process(self, coloured: np.ndarray, rgb_image: np.ndarray | None, stamp_ns: int | None = None) -> np.ndarray:
        """The feature cloud of one coloured frame (flat when ``point_id`` is present); give ``rgb_image``
        exactly when :attr:`needs_image` (the view rule then measures the pixel margin)."""
        flat = coloured.reshape(-1)
        ids = point_ids(flat)
        if ids is None:
            return self.extractor.extract(coloured, rgb_image)
        if stamp_ns is not None and (jump := self.clock.admit(stamp_ns)) is not None:
            self.on_warning("clock_jump", f"coloured frames' clock jumped {jump}: observations reset")
            self.observations.reset()
        visible = visible_mask(flat)
        names = flat.dtype.names or ()
        if rgb_image is not None and "u" in names and "v" in names:
            height, width = np.asarray(rgb_image).shape[:2]
            margin = pixel_margin(flat["u"], flat["v"], visible, width, height)
        else:  # no image to measure a view by: the first visible view is the one
            margin = np.where(visible, np.float32(np.inf), np.float32(np.nan))
        rows = np.flatnonzero(self.observations.select(ids, margin))
        if stamp_ns is not None:
            self.clock.observe(stamp_ns)
        return self.extractor.extract(flat, rgb_image, rows=rows)
