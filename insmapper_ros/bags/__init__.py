"""rosbag2 (MCAP) bags: reading, writing, the topic layout and camera sets.

- :mod:`.reader`: messages in log-time order, deserialised or raw (for a player), topic lists;
- :mod:`.writer`: :class:`BagWriter`, which records each topic's offered QoS;
- :mod:`.frames`: calibration, ground truth and camera sets read back for training and evaluation;
- :mod:`.frame_cache`: those camera sets decoded once for a model input (imports torch, so it
  is not re-exported here);
- :mod:`.layout`: the topics a converted dataset bag carries.

The common names are re-exported here.
"""

from insmapper_ros.bags.frames import (
    BagFrame,
    expand_bags,
    read_frames,
    read_ground_truth,
    read_map_elements,
    read_rig,
)
from insmapper_ros.bags.reader import (
    BagMessage,
    TopicInfo,
    bag_topics,
    iter_messages,
    iter_serialized,
)
from insmapper_ros.bags.writer import QOS_PROFILES, BagWriter

__all__ = [
    'QOS_PROFILES', 'BagFrame', 'BagMessage', 'BagWriter', 'TopicInfo', 'bag_topics',
    'expand_bags', 'iter_messages', 'iter_serialized', 'read_frames', 'read_ground_truth',
    'read_map_elements', 'read_rig',
]
