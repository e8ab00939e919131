"""The graph's processing stages: everything a node does between decoding a message and publishing.

A node (``weedseg_ros/nodes``) only converts messages, calls a stage and publishes what it returns; the
offline runner (``weedseg_ros/tools/runner.py``) feeds the same stages from a recording in timestamp
order.  So waiting for odometry, approximate-time matching, clock-jump handling, the camera pose at the
image stamp and the classified cloud are written once, and offline results equal online ones.  One module
per stage, each with its config:

* :mod:`.pose` -- :class:`~.pose.PoseStage` (the pose corrector over a stream of scans);
* :mod:`.integration` -- :class:`~.integration.IntegrationStage` (scans placed in odom at their own stamp);
* :mod:`.colourisation` -- :class:`~.colourisation.ColourisationStage` (cloud, image, camera info matched;
  colours at the image stamp);
* :mod:`.features` -- :class:`~.features.FeatureStage` (features of the points an image observes);
* :mod:`.classification` -- :class:`~.classification.ClassificationStage` (labels fused per point, the
  classified cloud; the overlay drawn by :mod:`.overlay`);
* shared: :mod:`.reports` (callbacks, the error-to-counter table), :mod:`.odometry` (a stage's odometry
  input and its one wait queue), :mod:`.pairing` (exact-stamp pairs); every input's ordering and clock
  jumps follow :class:`weedseg_ros.core.clock.StreamClock`.

Stages never see ROS messages.  Inputs that a stage may hold for a while (a cloud waiting for odometry, an
image waiting for its cloud) are passed as opaque ``item`` objects with a ``decode`` callable given at
construction, so a node can hold the message and decode it only when it is used.  Inputs a stage refuses
raise :class:`~weedseg_ros.errors.InputRejected` (or another :class:`~weedseg_ros.errors.WeedsegError`);
inputs it discards later are reported through ``on_drop(reason, detail)``, warnings through
``on_warning(reason, text)`` (reason: a short counter name such as ``clock_jump``), and inputs left unused by
design (an image the approximate-time policy passed over for a better one) through ``on_unmatched``.
"""
