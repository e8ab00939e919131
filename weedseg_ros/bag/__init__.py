"""rosbag2 recordings (sqlite3 and mcap) read and written with ``rosbags``, (de)serialised with rclpy.

Messages are stored as the raw CDR bytes that rclpy produces (``serialize_message``) and are handed back
unchanged (``BagMessage.raw``), so a recording round-trips bit-exactly and replay can publish the stored
bytes without re-encoding.  The metadata follows ``ros2 bag record`` for Jazzy (rosbag2 metadata version 9):
each topic carries its offered QoS profiles as the ROS graph reports them (history ``unknown``, depth 0,
infinite deadline/lifespan/lease), which is what replay needs to offer the same reliability/durability.
Recordings made by ``ros2 bag record`` with metadata versions 4-9 are read as well.

* :mod:`.reader` -- :class:`~.reader.BagReader`, :class:`~.reader.BagMessage`;
* :mod:`.writer` -- :class:`~.writer.BagWriter`, ``STORAGES``, ``METADATA_VERSION``;
* :mod:`.types` -- message classes by type name, and the definitions and hashes a recording stores;
* :mod:`.qos` -- offered QoS as the graph reports it, presets, the profile to replay a topic with, and the
  rclpy <-> rosbags conversion;
* :mod:`.storage` -- what reader and writer share (the storage plugins, the errors of damaged files).

Every failure on bad input (missing or foreign directory, corrupt metadata/storage, unknown message type,
absent topics) raises :class:`weedseg_ros.errors.BagError` with a message saying what and where.  The
package needs ``rosbags``; without it, importing any of its modules raises
:class:`weedseg_ros.errors.MissingDependencyError` saying how to install it.
"""

from weedseg_ros.errors import MissingDependencyError

try:
    import rosbags  # noqa: F401 - the one check that the bag tools can run
except ModuleNotFoundError as err:  # not on the robot unless installed: it has no rosdep key
    raise MissingDependencyError(
        f"the bag tools need rosbags ({err}): python3 -m pip install --user --break-system-packages rosbags==0.11.9"
    ) from err
