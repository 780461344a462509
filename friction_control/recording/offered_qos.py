"""The offered-QoS YAML of a channel's ``offered_qos_profiles`` metadata, as rosbag2 writes it.

Imports no rclpy: a profile holds the rmw strings rosbag2 records (``history``, ``reliability``,
...), and :func:`qos_profiles_to_yaml` gives the block-style YAML list rosbag2 stores per
channel. :func:`dump_yaml` is the YAML style of rosbag2's other records too.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import yaml

__all__ = [
    'INFINITE_DURATION',
    'OfferedQos',
    'dump_yaml',
    'qos_profiles_to_yaml',
]

#: rmw's infinite duration split as rosbag2 writes it: (sec, nsec).
INFINITE_DURATION = (9223372036, 854775807)

# libyaml's emitter when PyYAML has it: the same text, in half the time (the bag writer dumps
# its metadata at every flush of a bag directory).
_SAFE_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


@dataclasses.dataclass(frozen=True)
class OfferedQos:
    """One publisher's offered QoS, in rosbag2's field order with rmw strings as values.

    Durations are ``(sec, nsec)``; publishers seen through discovery report ``history`` as
    ``unknown`` and ``depth`` 0, which rosbag2 records as they are.
    """

    history: str = 'unknown'
    depth: int = 0
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline: tuple[int, int] = INFINITE_DURATION
    lifespan: tuple[int, int] = INFINITE_DURATION
    liveliness: str = 'automatic'
    liveliness_lease_duration: tuple[int, int] = INFINITE_DURATION
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Return the mapping rosbag2 serializes, keys in rosbag2's order."""
        def duration(value: tuple[int, int]) -> dict[str, int]:
            return {'sec': int(value[0]), 'nsec': int(value[1])}

        return {
            'history': self.history,
            'depth': int(self.depth),
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': duration(self.deadline),
            'lifespan': duration(self.lifespan),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': duration(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(self.avoid_ros_namespace_conventions),
        }


def dump_yaml(data: Any) -> str:
    """Block-style YAML with keys in insertion order (as yaml-cpp emits rosbag2's nodes)."""
    return yaml.dump(data, Dumper=_SAFE_DUMPER, sort_keys=False, default_flow_style=False)


def qos_profiles_to_yaml(profiles: Sequence[OfferedQos]) -> str:
    """Serialize offered QoS profiles as the ``offered_qos_profiles`` channel metadata value.

    :param profiles: One entry per publisher.
    :returns: A YAML block list (``[]`` when empty), without a trailing newline.
    """
    if not profiles:
        return '[]'
    return dump_yaml([profile.to_dict() for profile in profiles]).rstrip('\n')
