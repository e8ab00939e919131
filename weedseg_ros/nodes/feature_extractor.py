"""feature_extractor node: coloured cloud + its image -> the observed points with one FLOAT32 field per feature.

Inputs and outputs: ``weedseg_ros.graph`` (node ``feature_extractor``).  Subscribes the coloured cloud
(PointCloud2) and the coloured image (Image, restamped by the colouriser with the cloud's stamp) and pairs them
by exact stamp in a small keyed buffer (``pairing_capacity`` per stream).  The model file ``model_path``
(required) owns the feature settings: the features are computed by ``core.features.FeatureExtractor`` with the
``FeatureConfig`` and colour reference (colour normalisation) the model was trained with, so they are the model's
by construction; a model file that records no feature settings ends the node at start-up.  When the model's
groups need no image (``range`` only, or ``colour`` from the cloud's rgb with ``normalisation`` none) the image
is not subscribed at all.  Publishes the feature cloud (same frame and stamp as the input cloud) and,
latched, the feature description (std_msgs/String, JSON: feature names, parameters and colour reference
digest), which the classifier checks against its model.  Only the points this frame's image
observes (``core.stages.FeatureStage``, ``core.point_state.ObservationTracker``: parameters
``observation.*``) are featured and published, every field kept: each frame costs the points its image
observes, while the k-NN neighbourhoods use the whole coloured buffer.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any

from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String

from weedseg_ros import graph
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.features import FeatureConfig, FeatureExtractor
from weedseg_ros.core.model_file import feature_fingerprint, load_model, model_feature_config
from weedseg_ros.core.stages.colourisation import CLOUD, IMAGE
from weedseg_ros.core.stages.features import FeatureStage
from weedseg_ros.core.stages.pairing import ExactStampPairs
from weedseg_ros.errors import ConfigError
from weedseg_ros.msgs.image import image_to_rgb
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.nodes import ports
from weedseg_ros.nodes.node import WeedsegNode, header_stamp_ns
from weedseg_ros.nodes.run import run_node


@dataclasses.dataclass(frozen=True)
class FeatureExtractorNodeConfig:
    """Parameters of the node (the feature settings are the model file's)."""

    model_path: str = param("", "model file (.npz) written by the training tool: its feature settings and colour "
                            "reference are used (required; give the classifier's)")
    pairing_capacity: int = param(5, "clouds/images kept per stream while waiting for the same-stamp partner", min=1,
                                  max=100, advanced=True)

    def __post_init__(self) -> None:
        validate(self)
        if not self.model_path.strip():
            raise ConfigError("FeatureExtractorNodeConfig.model_path is empty: give the model file to use")


class FeatureExtractorNode(WeedsegNode):
    """Computes per-point range, colour and texture features."""

    spec = graph.node("feature_extractor")
    #: the feature settings are the model file's: given as parameters they are for the training tools only
    TRAINING_ONLY = frozenset(f.name for f in dataclasses.fields(FeatureConfig))

    def __init__(self, *, node_name: str = spec.name, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        configs = ports.declare_configs(self)
        self.config = configs["node"]
        model = load_model(self.config.model_path)
        self.feature_config = model_feature_config(model)
        colour_reference = model.colour_reference
        self.extractor = FeatureExtractor(self.feature_config, colour_reference)
        self.stage = FeatureStage(self.extractor, configs["observation"], on_warning=self.diagnostics.event)
        self.needs_image = self.stage.needs_image
        self.pairs = ExactStampPairs(self.config.pairing_capacity)
        self.pub_features = ports.publisher(self, "features")
        # What these features are (names, parameters, colour reference), latched for the classifier to check.
        self.pub_description = ports.publisher(self, "feature_description")
        description = feature_fingerprint(self.extractor.feature_names, self.feature_config, colour_reference)
        self.pub_description.publish(String(data=json.dumps(description, sort_keys=True)))
        ports.subscribe(self, "coloured", self.on_cloud)
        if self.needs_image:
            ports.subscribe(self, "coloured_image", self.on_image)
        self.get_logger().info(f"{len(self.extractor.feature_names)} features: groups {list(self.extractor.groups)}")

    def queue_lengths(self) -> dict[str, int]:
        return {**super().queue_lengths(), **{"pairs": len(self.pairs)}}

    def on_cloud(self, msg: PointCloud2) -> None:
        stamp_ns = header_stamp_ns(msg, "coloured cloud")
        if not self.needs_image:
            self._extract(msg, None)
            return
        self._pair(CLOUD, stamp_ns, msg)

    def on_image(self, msg: Image) -> None:
        self._pair(IMAGE, header_stamp_ns(msg, "coloured image"), msg)

    def _pair(self, index: int, stamp_ns: int, msg: Any) -> None:
        pair, evicted = self.pairs.add(index, stamp_ns, msg)
        for _ in range(sum(map(len, evicted))):  # the colouriser publishes both for every frame: one was lost
            self.diagnostics.drop("unpaired", "a cloud or image never got its same-stamp partner")
        if pair is not None:
            self._extract(*pair)

    def _extract(self, cloud_msg: PointCloud2, image_msg: Image | None) -> None:
        stamp_ns = header_stamp_ns(cloud_msg, "coloured cloud")
        rgb = None if image_msg is None else image_to_rgb(image_msg)
        cloud = cloud_to_array(cloud_msg, keep_organized=True)
        features = self.stage.process(cloud, rgb, stamp_ns)
        self.publish(self.pub_features, array_to_cloud(features, cloud_msg.header.frame_id, stamp_ns))


def main(args: list[str] | None = None) -> int:
    """Console script ``feature_extractor``."""
    return run_node(FeatureExtractorNode, args)


if __name__ == "__main__":
    sys.exit(main())
