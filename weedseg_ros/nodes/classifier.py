"""classifier node: feature cloud -> classified cloud (label, confidence, class colour) and an overlay image.

At start-up loads the safe model file ``model_path`` (``core.model_file.load_model``); a missing or corrupt
file ends the node with exit code 1 and one clear message.  The model file owns the feature settings.

Inputs and outputs: ``weedseg_ros.graph`` (node ``classifier``).  Subscribes the feature cloud (PointCloud2:
the points the frame's image observed, with their features), the coloured cloud (the frame's whole coloured
buffer, paired by exact stamp with its features) and, for the overlay, the coloured image (the camera image
restamped with the cloud's stamp).  Each
observation is classified once and fused into its point's label (``core.point_state.LabelFusion``); the
classified cloud is the whole buffer.  A feature cloud without ``point_id`` is classified on its own.  The extractor's latched feature description is checked
against the model too: while it announces other features (parameters, colour reference) than the model was
trained on, feature clouds are dropped (``feature_mismatch``) and the mismatch is logged.  Publishes

* ``classified`` (PointCloud2, reliable unless ``qos.output_reliability`` says otherwise): x, y, z,
  ``rgb`` (class colour, or the point's own colour with ``colour_mode: original``), ``label`` UINT8
  (``core/labels.py``), ``confidence`` FLOAT32, ``n_obs`` UINT16 (observations fused), ``point_id`` UINT32
  and every other field of the coloured buffer (the feature fields of this frame's observations with
  ``keep_features``);
* ``overlay`` (Image rgb8): classified points with a pixel (``u``, ``v``) drawn in class colours into
  the same-stamp camera image, while someone subscribes to it (drawing costs the classifier a fifth of its time).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any

import numpy as np
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String

from weedseg_ros import graph
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.features import FeatureConfig
from weedseg_ros.core.model_file import check_fingerprint, load_model
from weedseg_ros.core.point_state import point_ids
from weedseg_ros.core.stages.classification import ClassificationStage
from weedseg_ros.core.stages.colourisation import CLOUD, IMAGE
from weedseg_ros.core.stages.pairing import ExactStampPairs
from weedseg_ros.core.stages.reports import drop_reason
from weedseg_ros.errors import ConfigError, InputRejected, ModelFileError, WeedsegError
from weedseg_ros.msgs.image import array_to_image, image_to_rgb
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.nodes import ports
from weedseg_ros.nodes.node import WeedsegNode, header_stamp_ns
from weedseg_ros.nodes.run import run_node

#: streams of the pairing of a frame's features with its coloured buffer
FEATURES, BUFFER = 0, 1


@dataclasses.dataclass(frozen=True)
class ClassifierNodeConfig:
    """Parameters of the classifier node (what the classified cloud holds: ``ClassificationConfig``)."""

    model_path: str = param("", "model file written by the training tool (.npz, required)")
    publish_overlay: bool = param(
        True, f"publish {graph.absolute('overlay')} (needs {graph.absolute('coloured_image')})")
    pairing_capacity: int = param(
        30, "classified clouds/images kept while waiting for the same-stamp partner (the images wait out the "
        "feature extractor: 3 s at 10 Hz)", min=1, max=100, advanced=True)

    def __post_init__(self) -> None:
        validate(self)
        if not self.model_path.strip():
            raise ConfigError("ClassifierNodeConfig.model_path is empty: give the model file to use")


class ClassifierNode(WeedsegNode):
    """Labels every point crop / weed / soil / unknown with the trained model."""

    spec = graph.node("classifier")
    #: the feature settings are the model file's: given as parameters they are for the training tools only
    TRAINING_ONLY = frozenset(f.name for f in dataclasses.fields(FeatureConfig))

    def __init__(self, *, node_name: str = spec.name, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        configs = ports.declare_configs(self)
        self.config, self.classification_config = configs["node"], configs["classification"]
        self.model = load_model(self.config.model_path)
        self.stage = ClassificationStage(self.model, self.classification_config, configs["smoothing"],
                                         on_warning=self.diagnostics.event)
        self.pairs = ExactStampPairs(self.config.pairing_capacity)
        self.buffers = ExactStampPairs(self.config.pairing_capacity)
        # Reliable by default (the manipulator must see every cloud); qos.output_reliability overrides it, as
        # for every output (e.g. best effort for a monitor over a radio link).
        self.pub_classified = ports.publisher(self, "classified")
        ports.subscribe(self, "features", self.on_features)
        ports.subscribe(self, "coloured", self.on_buffer)
        #: why the extractor's features are not the model's (None: they are, or no description came yet)
        self.feature_mismatch: str | None = None
        ports.subscribe(self, "feature_description", self.on_feature_description)
        if self.config.publish_overlay:
            self.pub_overlay = ports.publisher(self, "overlay")
            ports.subscribe(self, "coloured_image", self.on_image)
        self.get_logger().info(
            f"model {self.config.model_path}: {self.model.kind}, classes {list(self.model.class_names)}, "
            f"{len(self.model.feature_names)} features"
        )

    def queue_lengths(self) -> dict[str, int]:
        return {**super().queue_lengths(), **{"overlay_pairs": len(self.pairs), "buffer_pairs": len(self.buffers)}}

    def on_feature_description(self, msg: String) -> None:
        """The extractor's announced features: refuse its clouds while they are not what the model expects."""
        try:
            check_fingerprint(self.model, json.loads(msg.data))
        except json.JSONDecodeError as err:
            raise InputRejected("bad_feature_description", f"feature description is not JSON: {err}") from err
        except ModelFileError as err:
            self.feature_mismatch = str(err)
            self.get_logger().error(f"the feature extractor computes other features than the model's: {err}")
            return
        self.feature_mismatch = None

    def on_features(self, msg: PointCloud2) -> None:
        if self.feature_mismatch is not None:
            raise InputRejected("feature_mismatch", f"features are not the model's: {self.feature_mismatch}")
        stamp_ns = header_stamp_ns(msg, "feature cloud")
        features = cloud_to_array(msg, keep_organized=True)
        if point_ids(features) is None:  # no point identity: this frame on its own
            self._classify(stamp_ns, features, None, msg.header.frame_id)
            return
        self._pair_buffer(FEATURES, stamp_ns, (features, msg.header.frame_id))

    def on_buffer(self, msg: PointCloud2) -> None:
        self._pair_buffer(BUFFER, header_stamp_ns(msg, "coloured cloud"), msg)

    def _pair_buffer(self, index: int, stamp_ns: int, item: Any) -> None:
        pair, (features_evicted, buffers_evicted) = self.buffers.add(index, stamp_ns, item)
        for evicted_ns, (features, _) in features_evicted:  # no cloud to publish them in: their labels are kept
            self._fuse_unpaired(evicted_ns, features)
        for _ in buffers_evicted:  # the extractor counts the frames it skipped; nothing of them came here
            self.diagnostics.unmatched("coloured_without_features", "a coloured cloud whose frame was not featured")
        if pair is not None:
            (features, frame_id), buffer_msg = pair
            self._classify(stamp_ns, features, cloud_to_array(buffer_msg, keep_organized=True), frame_id)

    def _fuse_unpaired(self, stamp_ns: int, features: Any) -> None:
        """A frame's features whose coloured cloud never came: fused into the next classified clouds."""
        try:
            fused = self.stage.add_observations(features, stamp_ns)
        except WeedsegError as err:
            self.diagnostics.drop(drop_reason(err), f"features of frame {stamp_ns} without their coloured cloud: {err}")
            return
        self.diagnostics.event("features_unpaired", f"a frame's features never got its coloured cloud: its {fused} "
                                                    "observations are published with the next one")

    def _classify(self, stamp_ns: int, features: Any, buffer: Any, frame_id: str) -> None:
        classified, _ = self.stage.classify(features, buffer, stamp_ns)
        self.publish(self.pub_classified, array_to_cloud(classified, frame_id, stamp_ns))
        if self.config.publish_overlay and self.pub_overlay.get_subscription_count() > 0:  # drawn when watched
            self._pair(CLOUD, stamp_ns, classified)

    def on_image(self, msg: Image) -> None:
        stamp_ns = header_stamp_ns(msg, "coloured image")
        if self.pub_overlay.get_subscription_count() == 0:  # nobody watches: no image is held for an overlay
            self.pairs.clear()
            return
        self._pair(IMAGE, stamp_ns, msg)

    def _pair(self, index: int, stamp_ns: int, item: Any) -> None:
        pair, (clouds_evicted, images_evicted) = self.pairs.add(index, stamp_ns, item)
        for _ in clouds_evicted:
            self.diagnostics.drop("overlay_unpaired", "a classified cloud's image never came: no overlay for it")
        for _ in images_evicted:  # the colouriser sends every frame's image; the extractor may skip frames
            self.diagnostics.unmatched("overlay_image_unused", "an image whose cloud was not classified")
        if pair is None:
            return
        classified, image_msg = pair
        try:
            overlay = self.stage.overlay(classified, image_to_rgb(image_msg))
        except WeedsegError as err:  # the classified cloud was published already: only the overlay is lost
            self.diagnostics.drop(drop_reason(err), f"overlay of cloud {stamp_ns}: {err}")
            return
        self.publish(self.pub_overlay, array_to_image(overlay, "rgb8", image_msg.header.frame_id, stamp_ns))


def main(args: list[str] | None = None) -> int:
    """Console script ``classifier``."""
    return run_node(ClassifierNode, args)


if __name__ == "__main__":
    sys.exit(main())
