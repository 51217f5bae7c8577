"""rclpy QoS profiles <-> the rosbag2 ``offered_qos_profiles`` mappings, and the rosbag2 QoS rules.

The YAML text itself (bag version 9, Jazzy) is read and written by
:mod:`magcath_ros.bag.qos`, which needs no rclpy; this module converts its mappings
to and from ``QoSProfile``. Reading also accepts the integer policies of older bags
(version 8 and before) and the Foxy-era "infinite" durations. The recorder requests
what all publishers offer (:func:`request_for_offers`), the replay offers what was
recorded (:func:`offer_for_recorded`), as rosbag2 does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rclpy.duration import Duration, Infinite
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from magcath_ros.bag.qos import DEFAULT_DEPTH, dump_profiles, load_profiles

INT64_MAX = 2**63 - 1
# Durations at or above this many seconds are the "infinite" values of older RMWs.
_FOXY_INFINITE_SEC = 0x7FFFFFFF

_POLICIES: dict[str, type] = {
    "history": HistoryPolicy,
    "reliability": ReliabilityPolicy,
    "durability": DurabilityPolicy,
    "liveliness": LivelinessPolicy,
}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def _policy_to_str(policy: Any) -> str:
    """``ReliabilityPolicy.BEST_EFFORT`` -> ``'best_effort'`` (rmw's string form)."""
    return policy.name.lower()


def _policy_from_yaml(enum: type, value: Any) -> Any:
    """A policy from its string (version 9) or integer (older bags) YAML form."""
    if isinstance(value, bool):
        raise ValueError(f"not a {enum.__name__}: {value!r}")
    if isinstance(value, int):
        return enum(value)
    try:
        return enum[str(value).strip().upper()]
    except KeyError:
        raise ValueError(f"not a {enum.__name__}: {value!r}") from None


def _duration_to_yaml(duration: Duration) -> dict[str, int]:
    nanoseconds = min(int(duration.nanoseconds), INT64_MAX)
    return {"sec": nanoseconds // 10**9, "nsec": nanoseconds % 10**9}


def _duration_from_yaml(node: Any) -> Duration:
    sec, nsec = int(node["sec"]), int(node["nsec"])
    if sec >= _FOXY_INFINITE_SEC or sec * 10**9 + nsec >= INT64_MAX:
        return Infinite
    return Duration(seconds=sec, nanoseconds=nsec)


def profile_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """One QoS profile as the rosbag2 (version 9) mapping."""
    return {
        "history": _policy_to_str(profile.history),
        "depth": int(profile.depth),
        "reliability": _policy_to_str(profile.reliability),
        "durability": _policy_to_str(profile.durability),
        "deadline": _duration_to_yaml(profile.deadline),
        "lifespan": _duration_to_yaml(profile.lifespan),
        "liveliness": _policy_to_str(profile.liveliness),
        "liveliness_lease_duration": _duration_to_yaml(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def profile_from_dict(node: dict[str, Any]) -> QoSProfile:
    """A QoS profile from one rosbag2 mapping (version 9 strings or older integers).

    Raises:
        ValueError: a key is missing or a value is not a valid policy.
    """
    try:
        values: dict[str, Any] = {key: _policy_from_yaml(enum, node[key]) for key, enum in _POLICIES.items()}
        values.update({key: _duration_from_yaml(node[key]) for key in _DURATIONS})
        values["depth"] = int(node["depth"])
        values["avoid_ros_namespace_conventions"] = bool(node["avoid_ros_namespace_conventions"])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"incomplete QoS profile {node!r}: {exc!r}") from exc
    return QoSProfile(**values)


def profiles_to_yaml(profiles: Sequence[QoSProfile]) -> str:
    """The ``offered_qos_profiles`` YAML of a list of profiles."""
    return dump_profiles([profile_to_dict(p) for p in profiles])


def profiles_from_yaml(text: str) -> list[QoSProfile]:
    """The profiles of an ``offered_qos_profiles`` YAML ("" gives an empty list).

    Raises:
        ValueError: the text is not a YAML list of complete profiles.
    """
    return [profile_from_dict(node) for node in load_profiles(text)]


def request_for_offers(offers: Sequence[QoSProfile], depth: int = 100) -> QoSProfile:
    """The subscription QoS that matches every offered profile (rosbag2's rule).

    Reliable only if every publisher is reliable, transient-local only if every
    publisher is; otherwise best effort / volatile, which match any publisher.
    History is keep-last ``depth``; deadline and liveliness are left unspecified.
    """
    reliable = bool(offers) and all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable or not offers else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _compatibility_key(profile: QoSProfile) -> tuple[Any, ...]:
    return (
        profile.reliability,
        profile.durability,
        profile.deadline.nanoseconds,
        profile.liveliness,
        profile.liveliness_lease_duration.nanoseconds,
    )


def offer_for_recorded(recorded: Sequence[QoSProfile], depth: int = DEFAULT_DEPTH) -> QoSProfile:
    """The publisher QoS for replaying a topic recorded with these offers (rosbag2's rule).

    If all recorded publishers agree on the policies that affect matching, offer that
    profile with keep-last ``depth`` history; otherwise (or with nothing recorded)
    the default reliable, volatile keep-last profile.
    """
    if not recorded or len({_compatibility_key(p) for p in recorded}) != 1:
        return QoSProfile(depth=depth)
    first = recorded[0]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=first.reliability,
        durability=first.durability,
        deadline=first.deadline,
        lifespan=first.lifespan,
        liveliness=first.liveliness,
        liveliness_lease_duration=first.liveliness_lease_duration,
        avoid_ros_namespace_conventions=first.avoid_ros_namespace_conventions,
    )
