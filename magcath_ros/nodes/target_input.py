"""The target input of the nodes that act on targets (feedback, inverse, slice follower).

One topic, two subscriptions, both reliable:

* **transient-local** (keep-last ``depth``), which a latched target publisher matches
  (``magcath target`` and ``magcath targets``, :mod:`.targets`). A reader that matches
  such a writer only after its write still gets the target. With a volatile reader alone
  that was lost: a fresh ``magcath target`` process, its writer matched by the node's
  reader first, published, saw its target acknowledged and exited, while the node's
  reader, matching the writer later (discovery under load), acknowledged the sample
  without receiving it, as a volatile reader does. Seen twice in two runs of the stack
  with images on the moving catheter (a scratch variant of ``bringup --sim --images
  --sagittal``, every node busy): the feedback node kept its last target, "settled".
* **volatile** (keep-last ``depth``), which a publisher with the default QoS matches
  too (RViz's goal tool, a navigation stack): a transient-local reader does not match a
  volatile writer. Such a publisher's node logs once that the transient-local
  subscription requests an incompatible QoS; its targets come through the volatile one.
  ``magcath target`` and ``magcath targets`` publish latched; the IGTL bridge, which
  lives for the session and publishes each target long after discovery, volatile (a node
  restarted beside it does not pick up the last target).

A target that comes on both is handled once: the two copies of one sample have the same
source timestamp and sequence number (DDS's, not the message's stamp, which publishers
fill as they please), and each subscription delivers in order, so the targets are handled
in the order they were sent, each once. A sample sent more than ``max_age`` s before it
arrived is the history of a latched writer that this node matched late, set before the
node started (a node restarted beside a ``magcath targets`` still playing); it is refused
through ``on_stale``, and the node does not act on it.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable

from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from magcath_ros.nodes.common import ParameterSpec, input_qos, latched_qos

#: The parameter of every node with a target input.
MAX_TARGET_AGE: ParameterSpec = (
    "max_target_age", 10.0, "s: a latched target sent longer before it arrives was set before this node matched "
    "its publisher, and is refused; 0: no limit", ParameterType.PARAMETER_DOUBLE,
)  # fmt: skip


def stale_error(age: float, max_age: float) -> ValueError:
    """What a node says of a stale target (it refuses it as it refuses a bad one)."""
    return ValueError(
        f"a latched target sent {age:.1f} s before it arrived (max_target_age {max_age:g} s): set before this "
        "node matched its publisher; not acted on"
    )


class TargetInput:
    """The two subscriptions on ``topic`` of ``node`` (module docstring), handing each new target to
    ``on_target``; ``max_age`` (s, 0: none) and ``on_stale(msg, age_s)`` for a latched target sent longer
    before it arrived."""

    def __init__(
        self,
        node: Node,
        topic: str,
        on_target: Callable[[PoseStamped], None],
        depth: int,
        max_age: float,
        on_stale: Callable[[PoseStamped, float], None],
    ) -> None:
        if not (math.isfinite(max_age) and max_age >= 0.0):
            raise ValueError(f"max_target_age must be >= 0 s (0: no age limit), got {max_age!r}")
        self._on_target, self._on_stale, self.max_age = on_target, on_stale, float(max_age)
        # The samples handled, to know a copy from the other subscription: more than both depths hold.
        self._recent: deque[tuple] = deque(maxlen=2 * depth + 2)
        # A volatile publisher does not match this one (the other takes it): no warning of ours about that.
        quiet = SubscriptionEventCallbacks(incompatible_qos=lambda _status: None)
        self._latched = node.create_subscription(PoseStamped, topic, self._handle, latched_qos(depth),
                                                 event_callbacks=quiet)  # fmt: skip
        self._live = node.create_subscription(PoseStamped, topic, self._handle, input_qos(depth))

    @property
    def topic_name(self) -> str:
        return self._live.topic_name

    def _handle(self, msg: PoseStamped, info: dict) -> None:
        """``on_target`` for a sample not handled already and not sent more than ``max_age`` before it
        arrived (``on_stale``; module docstring)."""
        sent = info.get("source_timestamp")
        if sent:  # the middleware gives it (rmw_fastrtps does); without, each copy is handed on
            key = (sent, info.get("publication_sequence_number"))
            if key in self._recent:
                return
            self._recent.append(key)
            age = (time.time_ns() - sent) * 1e-9
            if self.max_age > 0.0 and age > self.max_age:
                self._on_stale(msg, age)
                return
        self._on_target(msg)
