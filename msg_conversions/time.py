"""``builtin_interfaces/Time`` <-> integer nanoseconds."""

from __future__ import annotations

from typing import Any

from msg_conversions.errors import ConversionError
from msg_conversions.types import MessageTypes

NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp: Any) -> int:
    """``Time`` (rclpy or rosbags) -> nanoseconds since the epoch."""
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if not 0 <= nanosec < NS_PER_S:
        raise ConversionError(f'stamp nanosec {nanosec} outside [0, 1e9)')
    return sec * NS_PER_S + nanosec


def ns_to_stamp(stamp_ns: int, types: MessageTypes) -> Any:
    """Nanoseconds -> ``builtin_interfaces/msg/Time`` of the given backend."""
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise ConversionError(f'negative stamp {stamp_ns} ns')
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return types.make('builtin_interfaces/msg/Time', sec=sec, nanosec=nanosec)


def make_header(types: MessageTypes, stamp_ns: int, frame_id: str) -> Any:
    """``std_msgs/msg/Header`` with the stamp and frame."""
    return types.make('std_msgs/msg/Header', stamp=ns_to_stamp(stamp_ns, types),
                      frame_id=str(frame_id))
