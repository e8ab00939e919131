"""weedseg_all: the five weedseg nodes in one process on a MultiThreadedExecutor.

    weedseg_all --ros-args --params-file config/weedseg.yaml
        -p feature_extractor:model_path:=model.npz -p classifier:model_path:=model.npz   (one line)

(or ``ros2 run weedseg_ros weedseg_all --ros-args --params-file ...``).  Each node keeps its own name, so the
parameter file's sections (``pose_corrector: ros__parameters: ...``) apply exactly as with five processes,
and the topics are the same DDS topics.  Callback groups: every node's subscriptions share that node's
default mutually exclusive group (its core objects are not thread-safe, and messages stay in order), while
different nodes run in parallel threads; each node's diagnostics timer has a group of its own.  If any node
fails to start (bad parameter, bad model file) nothing is spun and the exit code is 1.
"""

from __future__ import annotations

import sys
from typing import Any, Callable

from rclpy.executors import MultiThreadedExecutor

from weedseg_ros.nodes.base import WeedsegNode, run_nodes
from weedseg_ros.nodes.classifier import ClassifierNode
from weedseg_ros.nodes.colouriser import ColouriserNode
from weedseg_ros.nodes.feature_extractor import FeatureExtractorNode
from weedseg_ros.nodes.pose_corrector import PoseCorrectorNode
from weedseg_ros.nodes.scan_integrator import ScanIntegratorNode

#: The pipeline in data-flow order.
NODE_CLASSES: tuple[type[WeedsegNode], ...] = (
    PoseCorrectorNode,
    ScanIntegratorNode,
    ColouriserNode,
    FeatureExtractorNode,
    ClassifierNode,
)


def node_factories(**node_kwargs: Any) -> list[Callable[[], WeedsegNode]]:
    """One factory per pipeline node, each passing ``node_kwargs`` (``context``, ``cli_args``...)."""
    return [lambda cls=cls: cls(**node_kwargs) for cls in NODE_CLASSES]


def main(args: list[str] | None = None) -> int:
    """Console script ``weedseg_all``."""
    return run_nodes(node_factories(), args, executor_factory=MultiThreadedExecutor, program="weedseg_all", description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
