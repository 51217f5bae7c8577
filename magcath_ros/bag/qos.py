"""The rosbag2 ``offered_qos_profiles`` YAML of an MCAP channel, without rclpy.

An MCAP channel written by rosbag2 carries, in its metadata key ``offered_qos_profiles``,
a YAML list with one complete profile per publisher seen while recording. The layout
is rosbag2's bag version 9 (Jazzy): policies as strings, durations as ``sec``/``nsec``::

    - history: keep_last
      depth: 10
      reliability: reliable
      durability: volatile
      deadline: {sec: 0, nsec: 0}
      lifespan: {sec: 0, nsec: 0}
      liveliness: system_default
      liveliness_lease_duration: {sec: 0, nsec: 0}
      avoid_ros_namespace_conventions: false

This module reads and writes that text as plain mappings; :mod:`magcath_ros.nodes.qos`
turns the mappings into rclpy ``QoSProfile`` objects and back, and holds the rosbag2
rules for matching recorded and live publishers.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import yaml

QOS_METADATA_KEY = "offered_qos_profiles"
DEFAULT_DEPTH = 10


def default_profile(depth: int = DEFAULT_DEPTH) -> dict[str, Any]:
    """The mapping of rclpy's default publisher profile ``QoSProfile(depth=depth)``:
    reliable, volatile, keep-last, every duration and liveliness left to the RMW."""
    zero = {"sec": 0, "nsec": 0}
    return {
        "history": "keep_last",
        "depth": int(depth),
        "reliability": "reliable",
        "durability": "volatile",
        "deadline": dict(zero),
        "lifespan": dict(zero),
        "liveliness": "system_default",
        "liveliness_lease_duration": dict(zero),
        "avoid_ros_namespace_conventions": False,
    }


def dump_profiles(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The ``offered_qos_profiles`` YAML of a list of profile mappings."""
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False, sort_keys=False)


def load_profiles(text: str) -> list[dict[str, Any]]:
    """The profile mappings of an ``offered_qos_profiles`` YAML ("" gives an empty list).

    Raises:
        ValueError: the text is not a YAML list of mappings.
    """
    if not text.strip():
        return []
    try:
        nodes = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"offered_qos_profiles is not YAML: {exc}") from exc
    if not isinstance(nodes, list) or not all(isinstance(n, dict) for n in nodes):
        raise ValueError(f"offered_qos_profiles is not a YAML list of profiles: {text!r}")
    return nodes


def default_offered_yaml(depth: int = DEFAULT_DEPTH) -> str:
    """``offered_qos_profiles`` of one default publisher (reliable, volatile, keep-last)."""
    return dump_profiles([default_profile(depth)])
