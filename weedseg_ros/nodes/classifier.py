"""classifier node: feature cloud -> classified cloud (label, confidence, class colour) and an overlay image.

At start-up loads the safe model file ``model_path`` (``core.model_file.load_model``) and checks that the
features configured here (the ``FeatureConfig`` fields, as for the feature extractor) are the model's, in
order; a missing/corrupt file or a mismatch ends the node with exit code 1 and one clear message.

Subscribes ``/weedseg/features`` (PointCloud2) and, for the overlay, ``/weedseg/coloured/image`` (the camera
image restamped with the cloud's stamp).  Publishes

* ``/weedseg/classified`` (PointCloud2, RELIABLE): x, y, z, ``rgb`` (class colour, or the point's own colour
  with ``colour_mode: original``), ``label`` UINT8 (``core/labels.py``), ``confidence`` FLOAT32, and every
  other input field except the feature fields (kept with ``keep_features``);
* ``/weedseg/overlay`` (Image rgb8): classified points with a pixel (``u``, ``v``) drawn in class colours into
  the same-stamp camera image.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any

import numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2

from weedseg_ros.core.cloud import drop_fields, with_fields
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, features_from_cloud
from weedseg_ros.core.labels import CLASS_COLOURS, NO_LABEL
from weedseg_ros.core.model_file import check_features, load_model
from weedseg_ros.errors import ConfigError
from weedseg_ros.msgs.image import array_to_image, image_to_rgb
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array, pack_rgb
from weedseg_ros.nodes.base import ExactStampPairs, InputRejected, WeedsegNode, declare_config, header_stamp_ns, run_node

LABELS, IMAGE = 0, 1


@dataclasses.dataclass(frozen=True)
class ClassifierNodeConfig:
    """Parameters of the classifier node."""

    model_path: str = param("", "model file written by the training tool (.npz, required)")
    colour_mode: str = param("class", "rgb of the classified cloud: 'class' colours or the 'original' colour", choices=("class", "original"))
    unknown_below: float = param(0.0, "predictions less confident than this become UNKNOWN", min=0.0, max=1.0)
    keep_features: bool = param(False, "keep the feature fields in /weedseg/classified")
    publish_overlay: bool = param(True, "publish /weedseg/overlay (needs /weedseg/coloured/image)")
    overlay_radius: int = param(1, "half-width of the square drawn per point in the overlay [px]", min=0, max=20)
    pairing_capacity: int = param(5, "classified clouds/images kept while waiting for the same-stamp partner", min=1, max=100)

    def __post_init__(self) -> None:
        validate(self)
        if not self.model_path.strip():
            raise ConfigError("ClassifierNodeConfig.model_path is empty: give the model file to use")


def _class_colour_table() -> np.ndarray:
    """(256, 3) uint8 RGB per class code (unknown codes: the NO_LABEL colour)."""
    table = np.empty((256, 3), np.uint8)
    fallback = CLASS_COLOURS[NO_LABEL]
    table[:] = [(fallback >> 16) & 0xFF, (fallback >> 8) & 0xFF, fallback & 0xFF]
    for code, colour in CLASS_COLOURS.items():
        table[code] = [(colour >> 16) & 0xFF, (colour >> 8) & 0xFF, colour & 0xFF]
    return table


class ClassifierNode(WeedsegNode):
    """Labels every point crop / weed / soil / unknown with the trained model."""

    def __init__(self, *, node_name: str = "classifier", **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = declare_config(self, ClassifierNodeConfig)
        self.feature_config = declare_config(self, FeatureConfig)
        self.model = load_model(self.config.model_path)
        check_features(self.model, FeatureExtractor(self.feature_config).feature_names)
        self.feature_names = tuple(self.model.feature_names)
        self.colours = _class_colour_table()
        self.pairs = ExactStampPairs(self.config.pairing_capacity)
        # The classified cloud is RELIABLE whatever qos.output_reliability says (the evaluation must see every cloud).
        reliable = QoSProfile(depth=self.qos_config.depth, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_classified = self.create_publisher(PointCloud2, "/weedseg/classified", reliable)
        self.create_subscription(PointCloud2, "/weedseg/features", self.guarded("/weedseg/features", self.on_features), self.output_qos())
        self.diagnostics.expect_input("/weedseg/features")
        if self.config.publish_overlay:
            self.pub_overlay = self.create_publisher(Image, "/weedseg/overlay", self.output_qos())
            self.create_subscription(Image, "/weedseg/coloured/image", self.guarded("/weedseg/coloured/image", self.on_image), self.output_qos())
        self.get_logger().info(
            f"model {self.config.model_path}: {self.model.kind}, classes {list(self.model.class_names)}, "
            f"{len(self.feature_names)} features"
        )

    def on_features(self, msg: PointCloud2) -> None:
        stamp_ns = header_stamp_ns(msg, "feature cloud")
        cloud = cloud_to_array(msg, keep_organized=True)
        missing = [n for n in self.feature_names if n not in (cloud.dtype.names or ())]
        if missing:
            raise InputRejected("missing_features", f"feature cloud lacks {len(missing)} model feature(s), e.g. {missing[:3]}")
        labels, confidence = self.model.classifier.predict(
            features_from_cloud(cloud, self.feature_names), unknown_below=self.config.unknown_below
        )
        flat = cloud.reshape(-1)
        if self.config.colour_mode == "original":
            if "rgb" not in (flat.dtype.names or ()):
                raise InputRejected("no_rgb_field", "colour_mode 'original' needs an rgb field in the feature cloud")
            rgb = np.asarray(flat["rgb"], np.float32)
        else:
            rgb = pack_rgb(self.colours[labels])
        base = flat if self.config.keep_features else drop_fields(flat, self.feature_names)
        if "rgb" in (base.dtype.names or ()) and base.dtype["rgb"] != np.float32:
            base = drop_fields(base, ["rgb"])
        classified = with_fields(base, {"rgb": rgb, "label": labels.astype(np.uint8), "confidence": confidence.astype(np.float32)})
        if cloud.ndim == 2:
            classified = classified.reshape(cloud.shape)
        self.publish(self.pub_classified, array_to_cloud(classified, msg.header.frame_id, stamp_ns))
        if self.config.publish_overlay:
            names = flat.dtype.names or ()
            if "u" not in names or "v" not in names:
                self.diagnostics.drop("overlay_no_pixels", "feature cloud has no u, v fields: no overlay")
                return
            visible = np.asarray(flat["visible"]) != 0 if "visible" in names else np.ones(flat.shape[0], bool)
            entry = (np.asarray(flat["u"], np.float64), np.asarray(flat["v"], np.float64), visible, labels)
            self._pair(LABELS, stamp_ns, entry)

    def on_image(self, msg: Image) -> None:
        self._pair(IMAGE, header_stamp_ns(msg, "coloured image"), msg)

    def _pair(self, index: int, stamp_ns: int, item: Any) -> None:
        pair, evicted = self.pairs.add(index, stamp_ns, item)
        for _ in range(evicted):
            self.diagnostics.drop("overlay_unpaired", "a classified cloud or image never got its same-stamp partner")
        if pair is not None:
            (u, v, visible, labels), image_msg = pair
            overlay = self.draw_overlay(image_to_rgb(image_msg), u, v, visible, labels)
            self.publish(self.pub_overlay, array_to_image(overlay, "rgb8", image_msg.header.frame_id, stamp_ns))

    def draw_overlay(self, image: np.ndarray, u: np.ndarray, v: np.ndarray, visible: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """``image`` with a (2r+1)-pixel square per visible point in its class colour (pixel centres at integers)."""
        out = np.array(image, copy=True)
        height, width = out.shape[:2]
        ok = visible & np.isfinite(u) & np.isfinite(v)
        cols = np.floor(u[ok] + 0.5).astype(np.int64)
        rows = np.floor(v[ok] + 0.5).astype(np.int64)
        colours = self.colours[labels[ok]]
        r = self.config.overlay_radius
        offsets = np.arange(-r, r + 1)
        rows = (rows[:, None, None] + offsets[None, :, None]).repeat(offsets.size, axis=2).reshape(rows.size, -1)
        cols = (cols[:, None, None] + offsets[None, None, :]).repeat(offsets.size, axis=1).reshape(cols.size, -1)
        inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
        point = np.nonzero(inside)[0]
        out[rows[inside], cols[inside]] = colours[point]
        return out


def main(args: list[str] | None = None) -> int:
    """Console script ``classifier``."""
    return run_node(ClassifierNode, args)


if __name__ == "__main__":
    sys.exit(main())
