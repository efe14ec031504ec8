"""File names, formats and storage constants of episode bags and runs.

One rosbag2 bag per episode, and the run index beside them. Layout of a run::

    <bags_root>/<run_id>/index.json          the run index (RunIndex), rewritten atomically
    <bags_root>/<run_id>/00000/metadata.yaml  rosbag2 metadata, version 9, written atomically
    <bags_root>/<run_id>/00000/00000_0.mcap   MCAP storage (profile ros2, chunked, indexed)
    <bags_root>/<run_id>/00001/...
"""

from __future__ import annotations

from idrrl_interfaces import arm as interfaces

ROSBAG2_VERSION = 9
STORAGE_IDENTIFIER = 'mcap'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
MCAP_PROFILE = 'ros2'
LIBRARY = 'idrrl_bags (mcap python writer)'
METADATA_NAME = 'metadata.yaml'
INDEX_NAME = 'index.json'
RUN_INDEX_FORMAT = 'idrrl-run-index'
RUN_INDEX_VERSION = 1
EPISODE_DIR_DIGITS = 5

END_REASON_NO_END_EVENT = 'no_end_event'
END_REASON_RECORDING_STOPPED = 'recording_stopped'

DEFAULT_GRACE_NS = 500_000_000
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
# Stamped, though its first field is no Header: the stamp of its first marker.
MARKER_ARRAY_TYPE = 'visualization_msgs/msg/MarkerArray'
# The contract's stamped topics of one step (/clock carries the same time but no header).
DEFAULT_STATE_TOPICS = (interfaces.JOINT_STATES, interfaces.BALL_ODOM, interfaces.REWARD)
# The contract's topic without a stamp that an episode's end waits for (rule 4).
DEFAULT_SOURCE_TOPICS = (interfaces.COMMANDS,)

MCAP_MAGIC = b'\x89MCAP0\r\n'
# rmw's "infinite" duration, as rosbag2 writes it into offered_qos_profiles.
_MAX_STAMP_NS = 2**64 - 1
_INF = 2**127  # larger than any stamp, source timestamp or arrival time
