"""The target input (nodes/target_input.py) of the nodes that act on targets: a latched target
reaches a node that matched its publisher only after the write, a default-QoS publisher still
reaches it, a target that comes on both subscriptions is handled once and in order, and a latched
target sent before max_target_age (a writer's history) is refused."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.parameter import Parameter

from magcath_ros.nodes import conversions
from magcath_ros.nodes.common import input_qos, latched_qos
from magcath_ros.nodes.inverse_node import InverseNode
from magcath_ros.nodes.target_input import TargetInput

FRAME = "catheter_base"
TOPIC = "catheter/target_tip"


class _Receiver:
    """A node with a target input that lists what it hands on."""

    def __init__(self, make_node, max_age: float = 10.0) -> None:
        self.node = make_node("receiver")
        self.targets: list[PoseStamped] = []
        self.stale: list[float] = []
        self.input = TargetInput(
            self.node, TOPIC, self.targets.append, 10, max_age, lambda _m, age: self.stale.append(age)
        )


def _target(node, x: float, seconds_ago: float = 0.0) -> PoseStamped:
    stamp = (node.get_clock().now() - Duration(seconds=seconds_ago)).to_msg()
    return conversions.pose_stamped(np.array([x, 0.0, 0.15]), np.eye(3), FRAME, stamp)


def test_a_latched_target_reaches_a_node_that_matched_its_publisher_after_the_write(executor, make_node, spin_until):
    probe = make_node("probe")
    publisher = probe.create_publisher(PoseStamped, TOPIC, latched_qos(1))
    publisher.publish(_target(probe, 0.01))  # before any reader: a volatile one would never get it
    receiver = _Receiver(make_node)
    assert spin_until(executor, lambda: len(receiver.targets) == 1, 5.0)
    assert receiver.targets[0].pose.position.x == pytest.approx(0.01)
    publisher.publish(_target(probe, 0.02))  # live now: on both subscriptions, handed on once
    assert spin_until(executor, lambda: len(receiver.targets) == 2, 5.0)
    spin_until(executor, lambda: False, 0.3)
    assert [t.pose.position.x for t in receiver.targets] == pytest.approx([0.01, 0.02])


def test_a_default_qos_publisher_still_reaches_it_and_a_burst_comes_in_order_once(executor, make_node, spin_until):
    receiver = _Receiver(make_node)
    probe = make_node("probe")
    volatile = probe.create_publisher(PoseStamped, TOPIC, input_qos(10))
    latched = probe.create_publisher(PoseStamped, TOPIC, latched_qos(10))
    assert spin_until(executor, lambda: volatile.get_subscription_count() == 1, 5.0)  # the volatile reader only
    volatile.publish(_target(probe, 0.01))
    assert spin_until(executor, lambda: len(receiver.targets) == 1, 5.0)
    assert spin_until(executor, lambda: latched.get_subscription_count() == 2, 5.0)
    for x in (0.02, 0.03, 0.04):  # a burst, on both subscriptions
        latched.publish(_target(probe, x))
    assert spin_until(executor, lambda: len(receiver.targets) == 4, 5.0)
    spin_until(executor, lambda: False, 0.3)
    assert [t.pose.position.x for t in receiver.targets] == pytest.approx([0.01, 0.02, 0.03, 0.04])
    unstamped = _target(probe, 0.05)
    unstamped.header.stamp.sec = unstamped.header.stamp.nanosec = 0
    volatile.publish(unstamped)  # the header's stamp plays no part
    assert spin_until(executor, lambda: receiver.targets[-1].pose.position.x == pytest.approx(0.05), 5.0)


def test_a_latched_target_sent_before_max_age_is_refused_and_a_node_says_why(executor, make_node, spin_until):
    probe = make_node("probe")
    latched = probe.create_publisher(PoseStamped, TOPIC, latched_qos(1))
    latched.publish(_target(probe, 0.01))  # held by the writer: the history of a node that starts later
    spin_until(executor, lambda: False, 0.6)
    receiver = _Receiver(make_node, max_age=0.3)
    assert spin_until(executor, lambda: receiver.stale, 5.0)
    spin_until(executor, lambda: False, 0.3)
    assert receiver.targets == [] and len(receiver.stale) == 1 and receiver.stale[0] > 0.5
    latched.publish(_target(probe, 0.02, seconds_ago=60.0))  # sent now: its header's stamp is the publisher's
    assert spin_until(executor, lambda: len(receiver.targets) == 1, 5.0)
    with pytest.raises(ValueError, match="max_target_age must be >= 0 s"):
        TargetInput(make_node("other"), TOPIC, print, 10, -1.0, print)
    # A node refuses it as a bad input: counted, and said in its log and diagnostics.
    spin_until(executor, lambda: False, 0.6)
    inverse = make_node(InverseNode, parameter_overrides=[Parameter("max_target_age", value=0.3)])
    assert spin_until(executor, lambda: inverse.stats.rejected == 1, 10.0)
    assert inverse.stats.targets == 0
