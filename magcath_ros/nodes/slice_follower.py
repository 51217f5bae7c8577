"""Node ``slice_follower``: the scanner's slices moved through each new target, and back to
the catheter when the images have lost it.

Adapts :class:`magcath_ros.control.slice_follower.SliceFollower` to ROS topics; the policy
is stated there (on a new target every slice moves along its own normal through it, and
holds while the images track the catheter; after ``lost_after`` s without a tracked tip,
through the model's predicted tip; back through the target once a tracked tip is inside
its slabs). It stands beside the scanner as the interventionalist's hand on the slice
plan; with any scanner that publishes its plan and takes requests.

Subscribes (reliable, volatile, keep-last ``qos_depth``, except the plan):
    ``catheter/target_tip`` (geometry_msgs/PoseStamped, base frame, m): the targets, as
    the feedback node hears them.
    ``catheter/measured_tip`` (geometry_msgs/PoseStamped, base frame, m): the tracked tip
    (the tracker node's): each one says the images see the catheter.
    ``catheter/tip`` (geometry_msgs/PoseStamped, base frame, m): the model node's tip for
    the currents the coils carry, where a lost catheter is searched for.
    ``mri/slice_plan`` (std_msgs/String, reliable, transient-local, depth 1): the
    scanner's plan, which the follower moves.

Publishes:
    ``mri/slice_plan_request`` (std_msgs/String, reliable, volatile, keep-last
    ``qos_depth``): the plan through the target, or through the predicted tip
    (:mod:`.slice_parameters` JSON), once per change. A target that comes before any
    plan is held and followed once the plan arrives. A pose in another frame is refused
    with a warning.
    ``diagnostics`` (diagnostic_msgs/DiagnosticArray, reliable, volatile): each change of
    plan and why (OK; WARN while searching, saying for how long nothing was tracked), with
    the mode, the target, the request count and the plan.

Run with ``magcath slice-follower``, ``slice_follower`` or
``python -m magcath_ros.nodes.slice_follower``, parameters from
``--ros-args --params-file msg_config/slice_follower.yaml``.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from std_msgs.msg import String

from magcath_ros.control.slice_follower import DEFAULT_LOST_AFTER, DEFAULT_TOLERANCE, FollowMode, SliceFollower
from magcath_ros.names import SLICE_FOLLOWER_NODE
from magcath_ros.nodes import conversions, slice_parameters
from magcath_ros.nodes.common import (
    ParameterSpec,
    ReasonThrottle,
    declare_read_only,
    input_qos,
    node_help,
    reason_of,
)
from magcath_ros.nodes.process import console_main, run_node
from magcath_ros.nodes.target_input import MAX_TARGET_AGE, TargetInput, stale_error

NODE_NAME = SLICE_FOLLOWER_NODE
DIAGNOSTIC_NAME = "slice_follower: the slices through the target, or searching for the catheter"

_STRING = ParameterType.PARAMETER_STRING

#: The follower's parameters (read-only).
PARAMETERS: tuple[ParameterSpec, ...] = (
    ("base_frame", "catheter_base", "frame of the clamp: targets must be in it", _STRING),
    ("tolerance", DEFAULT_TOLERANCE, "m: a target this close to every plane asks for no change",
     ParameterType.PARAMETER_DOUBLE),
    ("lost_after", DEFAULT_LOST_AFTER, "s without a tracked tip before the slices go through the model's tip "
     "(0: never)", ParameterType.PARAMETER_DOUBLE),
    ("target_topic", "catheter/target_tip", "input geometry_msgs/PoseStamped: the target tip (m)", _STRING),
    MAX_TARGET_AGE,
    ("measured_tip_topic", "catheter/measured_tip", "input geometry_msgs/PoseStamped: the tracked tip (m)",
     _STRING),
    ("predicted_tip_topic", "catheter/tip", "input geometry_msgs/PoseStamped: the model's tip for the currents "
     "the coils carry (m)", _STRING),
    ("slice_plan_topic", "mri/slice_plan", "input std_msgs/String (latched): the scanner's slice plan (JSON)",
     _STRING),
    ("slice_plan_request_topic", "mri/slice_plan_request",
     "output std_msgs/String: the plan through the target (JSON)", _STRING),
    ("diagnostics_topic", "diagnostics", "output diagnostic_msgs/DiagnosticArray: each change of plan and why",
     _STRING),
    ("qos_depth", 10, "keep-last depth of the target input and the request output", ParameterType.PARAMETER_INTEGER),
    ("warn_throttle_period", 1.0, "s between two warnings of one kind", ParameterType.PARAMETER_DOUBLE),
)  # fmt: skip


class SliceFollowerNode(Node):
    """Adapts :class:`magcath_ros.control.slice_follower.SliceFollower` to ROS topics (module docstring)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        declare_read_only(self, PARAMETERS)
        value = self._value
        self._base_frame = str(value("base_frame"))
        self._tolerance = float(value("tolerance"))
        if not (np.isfinite(self._tolerance) and self._tolerance >= 0.0):
            raise ValueError(f"tolerance must be >= 0 m, not {self._tolerance}")
        lost_after = float(value("lost_after"))
        if not (math.isfinite(lost_after) and lost_after >= 0.0):
            raise ValueError(f"lost_after must be >= 0 s (0: never search), not {lost_after}")
        self._lost_after = lost_after if lost_after > 0.0 else math.inf
        self._warn_throttle = ReasonThrottle(float(value("warn_throttle_period")))
        self._predicted: np.ndarray | None = None  # the model's newest tip (m)
        self.follower: SliceFollower | None = None  # once the scanner's plan is known
        self._held: np.ndarray | None = None  # a target that came before the plan
        self.requests = 0
        qos = input_qos(int(value("qos_depth")))
        self.request_publisher = self.create_publisher(String, value("slice_plan_request_topic"), qos)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, value("diagnostics_topic"), qos)
        self._plan_sub = self.create_subscription(String, value("slice_plan_topic"), self._on_plan,
                                                  slice_parameters.plan_qos())  # fmt: skip
        self._target_sub = TargetInput(self, value("target_topic"), self._on_target, int(value("qos_depth")),
                                       float(value("max_target_age")), self._on_stale_target)  # fmt: skip
        self._measured_sub = self.create_subscription(PoseStamped, value("measured_tip_topic"), self._on_measured,
                                                      qos)  # fmt: skip
        self._predicted_sub = self.create_subscription(PoseStamped, value("predicted_tip_topic"), self._on_predicted,
                                                       qos)  # fmt: skip
        if math.isfinite(self._lost_after):
            self._timer = self.create_timer(self._lost_after / 5.0, self._check_lost)
        self.get_logger().info(
            f"moving the slices of {self._plan_sub.topic_name} through each target of "
            f"{self._target_sub.topic_name}, requests on {self.request_publisher.topic_name}"
        )

    def _value(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _warn(self, kind: str, message: str) -> None:
        if self._warn_throttle.due(kind, reason_of(message)):
            self.get_logger().warning(message)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _position(self, msg: PoseStamped, topic: str) -> np.ndarray | None:
        """The pose's position (m), or ``None`` (warned) for a pose in another frame."""
        if msg.header.frame_id != self._base_frame:
            self._warn(topic, f"refused a pose in frame {msg.header.frame_id!r} on {topic}: "
                              f"expected {self._base_frame!r}")  # fmt: skip
            return None
        return conversions.pose_arrays(msg)[0][0]

    def _on_plan(self, msg: String) -> None:
        try:
            plan = slice_parameters.plan_from_text(msg.data)
        except ValueError as exc:
            self._warn("plan", f"rejected the slice plan on {self._plan_sub.topic_name}: {exc}")
            return
        if self.follower is None:
            self.follower = SliceFollower(plan, self._tolerance, self._lost_after)
        else:
            self.follower.on_plan(plan)
        if self._held is not None:
            held, self._held = self._held, None
            self._follow(held)

    def _on_stale_target(self, _msg: PoseStamped, age: float) -> None:
        self._warn("target", f"refused a target on {self._target_sub.topic_name}: "
                             f"{stale_error(age, self._target_sub.max_age)}")  # fmt: skip

    def _on_target(self, msg: PoseStamped) -> None:
        position = self._position(msg, self._target_sub.topic_name)
        if position is None:
            return
        if self.follower is None:
            self._held = position
            self._warn("no plan", f"a target before any slice plan on {self._plan_sub.topic_name}: held until one")
            return
        self._follow(position)

    def _follow(self, position: np.ndarray) -> None:
        assert self.follower is not None
        try:
            plan = self.follower.on_target(position, self._now())
        except ValueError as exc:
            self._warn("target", f"refused a target on {self._target_sub.topic_name}: {exc}")
            return
        self._request(plan, f"slices through the target {np.round(position * 1e3, 2).tolist()} mm")

    def _on_measured(self, msg: PoseStamped) -> None:
        tip = self._position(msg, self._measured_sub.topic_name)
        if tip is None or self.follower is None:
            return
        try:
            plan = self.follower.on_tracked(tip, self._now())
        except ValueError as exc:
            self._warn("measured", f"refused a tracked tip on {self._measured_sub.topic_name}: {exc}")
            return
        self._request(plan, f"the catheter found again at {np.round(tip * 1e3, 1).tolist()} mm, inside the "
                            "target's slabs: slices back through the target")  # fmt: skip

    def _on_predicted(self, msg: PoseStamped) -> None:
        position = self._position(msg, self._predicted_sub.topic_name)
        if position is not None and np.all(np.isfinite(position)):
            self._predicted = position

    def _check_lost(self) -> None:
        """The timer: after ``lost_after`` without a tracked tip, the slices through the model's tip."""
        now = self._now()
        if self.follower is None or not self.follower.lost(now):
            return
        lost = f"no tracked tip on {self._measured_sub.topic_name} for {self._lost_after:g} s"
        if self._predicted is None:
            why = (f"{lost}, and no model tip on {self._predicted_sub.topic_name} to search at (is the model node "
                   "running?): the slices hold")  # fmt: skip
            self._warn("no model tip", why)
            self._report(DiagnosticStatus.WARN, why)
            return
        plan = self.follower.search(self._predicted, now)
        self._request(plan, f"{lost}: slices through the model's tip {np.round(self._predicted * 1e3, 1).tolist()} "
                            f"mm ({self._predicted_sub.topic_name}) to find the catheter")  # fmt: skip

    def _request(self, plan: tuple | None, why: str) -> None:
        """Request ``plan`` (``None``: no change) because ``why``: logged (a warning while searching) and
        reported on the diagnostics."""
        if plan is None:
            return
        assert self.follower is not None
        self.request_publisher.publish(slice_parameters.plan_message(plan))
        self.requests += 1
        message = f"{why}: {[s.frame_id for s in plan]} requested"
        if self.follower.mode is FollowMode.SEARCHING:
            self._warn("lost", message)
            self._report(DiagnosticStatus.WARN, message)
        else:
            self.get_logger().info(message)
            self._report(DiagnosticStatus.OK, message)

    def _report(self, level: bytes, message: str) -> None:
        assert self.follower is not None
        target = "none" if self.follower.target is None else str(np.round(self.follower.target * 1e3, 3).tolist())
        values = {"mode": self.follower.mode.value, "target_mm": target, "requests": str(self.requests),
                  "plan": slice_parameters.plan_message(self.follower.plan).data}  # fmt: skip
        stamp = self.get_clock().now().to_msg()
        self.diagnostics_publisher.publish(
            conversions.diagnostics(level, DIAGNOSTIC_NAME, message, self._base_frame, values, stamp)
        )


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``magcath slice-follower`` takes only ROS arguments (``--ros-args --params-file F``)."""
    parser.epilog = node_help(NODE_NAME, PARAMETERS, "msg_config/slice_follower.yaml")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Spin the follower until Ctrl-C or shutdown."""
    del args
    return run_node("slice-follower", NODE_NAME, ros_args, lambda context: SliceFollowerNode(context=context))


def main() -> None:
    """Console script ``slice_follower``."""
    console_main("slice_follower", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
