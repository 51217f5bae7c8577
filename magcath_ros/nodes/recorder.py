"""Node ``magcath_recorder``: record topics into an MCAP session (``magcath record``).

Subscriptions are raw (the CDR bytes are stored as received). A timer polls the ROS
graph: a wanted topic is subscribed once it has a publisher, with its type learnt
from discovery and a QoS that matches every publisher's offer (rosbag2's rule, see
:mod:`.qos`); the publishers' offered profiles go into the channel metadata, so a
replay offers the same QoS. Topics that appear later are picked up by the same
timer. The timer also closes the open chunk about once a second, so a recorder
killed hard loses about the last second (``magcath bag recover`` rescues the rest).
A message is logged at the time the middleware received it, and closing first writes
what the subscriptions received but no callback took yet (a recorder that fell behind,
or one stopped while messages were queued, loses none of them).

Usage::

    magcath record -o SESSION.mcap [TOPIC ...] [--all] [--split-size MB] [--split-duration S] [--overwrite]

With no topics, every topic of this package is recorded (:data:`DEFAULT_TOPICS`).
The output is ``SESSION.mcap``, or with splitting ``SESSION_0.mcap``,
``SESSION_1.mcap``, ... beside it; an existing output (any of those) is refused at
start unless ``--overwrite``. SIGINT and SIGTERM close the file properly. A replay
started after the recorder loses nothing: ``magcath replay`` waits for its
subscribers by default (see :mod:`.replay`). In-process use (tests, demo)::

    recorder = Recorder("session.mcap", ["coil_currents"], context=context)
    executor.add_node(recorder)
    ...  # spin
    recorder.close()  # or recorder.destroy_node()

Parameters: ``output`` (string), ``overwrite`` (bool), ``topics`` (string array),
``all_topics`` (bool), ``discovery_period`` (s), ``split_size_mb``, ``split_duration``
(s, 0 = no split), ``queue_depth`` (subscription history depth).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile

from magcath_ros.bag import msgdefs
from magcath_ros.bag.mcap_io import SessionWriter
from magcath_ros.names import RECORDER_NODE
from magcath_ros.nodes import qos as qos_yaml
from magcath_ros.nodes.parameter_checks import check_declared
from magcath_ros.nodes.process import console_main, run_node

NODE_NAME = RECORDER_NODE

# Closing drains the queues until nothing has arrived for this long (s): a loaded machine
# can hand the middleware's last samples to the subscriptions after several empty executor
# turns, so a count of empty turns ended the drain before them. At most this many turns.
_DRAIN_QUIET_S = 0.25
_MAX_DRAIN_TURNS = 100_000

#: Every topic of this package, relative (resolved in the recorder's namespace).
DEFAULT_TOPICS: tuple[str, ...] = (
    "coil_currents",  # sensor_msgs/msg/JointState
    "magnetic_field",  # sensor_msgs/msg/MagneticField
    "catheter/path",  # nav_msgs/msg/Path
    "catheter/tip",  # geometry_msgs/msg/PoseStamped
    "diagnostics",  # diagnostic_msgs/msg/DiagnosticArray
    "catheter/target_tip",  # geometry_msgs/msg/PoseStamped
    "catheter/target_tip_reached",  # geometry_msgs/msg/PoseStamped
    "coil_currents_cmd",  # sensor_msgs/msg/JointState
    "coil_currents_request",  # sensor_msgs/msg/JointState (to the coil supervisor)
    "emergency_stop",  # std_msgs/msg/Bool
    "catheter/measured_path",  # nav_msgs/msg/Path
    "catheter/markers",  # visualization_msgs/msg/MarkerArray
    "catheter/target_markers",  # visualization_msgs/msg/MarkerArray
    "catheter/measured_markers",  # visualization_msgs/msg/MarkerArray
    "catheter/measured_tip",  # geometry_msgs/msg/PoseStamped
    "catheter/true_tip",  # geometry_msgs/msg/PoseStamped (the scanner simulator's ground truth)
    "catheter/measured_tip_cov",  # geometry_msgs/msg/PoseWithCovarianceStamped (the tracker's)
    "mri/image",  # sensor_msgs/msg/Image (32FC1: the scanner's MR images)
    "mri/slice_plan",  # std_msgs/msg/String (latched: the slice plan, JSON)
)

#: Graph topics never recorded with ``all_topics``.
_INFRASTRUCTURE_TOPICS = frozenset({"/rosout", "/parameter_events"})


def _descriptor(description: str, kind: int) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, type=kind)


class Recorder(Node):
    """Records wanted topics, subscribing as their publishers are discovered.

    ``strict_parameters`` (as ``magcath record`` runs it): a parameter given for this
    node that it does not declare is a ``ValueError`` before the output file is created.
    """

    def __init__(
        self,
        output: str = "",
        topics: Sequence[str] | None = None,
        *,
        all_topics: bool = False,
        split_size_mb: float = 0.0,
        split_duration: float = 0.0,
        overwrite: bool = False,
        strict_parameters: bool = False,
        **node_kwargs: Any,
    ) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self._declare(output, topics, all_topics, split_size_mb, split_duration, overwrite)
        if strict_parameters:  # a parameter given for this node that it does not have: an error, before the file
            check_declared(self)
        output = self.get_parameter("output").value
        if not output:
            raise ValueError("no output file: give -o SESSION.mcap (parameter 'output')")
        self._all_topics: bool = self.get_parameter("all_topics").value
        wanted = self.get_parameter("topics").value or list(DEFAULT_TOPICS)
        self._wanted = {self.resolve_topic_name(t) for t in wanted}
        self._depth: int = self.get_parameter("queue_depth").value
        split_mb = float(self.get_parameter("split_size_mb").value)
        split_s = float(self.get_parameter("split_duration").value)
        self.writer = SessionWriter(
            output,
            split_size_bytes=int(split_mb * 1e6) or None,
            split_duration_ns=int(split_s * 1e9) or None,
            overwrite=bool(self.get_parameter("overwrite").value),
        )
        self._raw_subscriptions: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._held: list[tuple[int, int, str, bytes]] | None = None  # while draining (close)
        try:
            self._timer = self.create_timer(self.get_parameter("discovery_period").value, self._on_timer)
            self._discover()
            self.get_logger().info(f"recording to {self.writer.paths[0]}: {self._describe_wanted()}")
        except BaseException:  # e.g. a signal shut the context down: leave a valid file
            self.writer.close()
            raise

    # -- setup

    def _declare(
        self,
        output: str,
        topics: Sequence[str] | None,
        all_topics: bool,
        split_size_mb: float,
        split_duration: float,
        overwrite: bool,
    ) -> None:
        string, array = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_STRING_ARRAY
        double, boolean = ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_BOOL
        self.declare_parameter("output", output, _descriptor("MCAP file to write", string))
        self.declare_parameter("overwrite", overwrite, _descriptor("replace an existing output file", boolean))
        self.declare_parameter(
            "topics",
            list(topics or []),
            _descriptor("topics to record (empty: every topic of magcath_ros)", array),
        )
        self.declare_parameter("all_topics", all_topics, _descriptor("record every topic discovered", boolean))
        self.declare_parameter(
            "discovery_period", 0.1, _descriptor("s between polls of the ROS graph (and chunk flushes)", double)
        )
        self.declare_parameter("split_size_mb", float(split_size_mb), _descriptor("split at MB (0: off)", double))
        self.declare_parameter("split_duration", float(split_duration), _descriptor("split every s (0: off)", double))
        self.declare_parameter(
            "queue_depth", 100,
            _descriptor("keep-last depth of each subscription", ParameterType.PARAMETER_INTEGER),
        )  # fmt: skip

    def _describe_wanted(self) -> str:
        return "every topic" if self._all_topics else ", ".join(sorted(self._wanted))

    # -- discovery

    def _on_timer(self) -> None:
        self._discover()
        self.writer.maybe_flush()

    def _is_wanted(self, topic: str) -> bool:
        if self._all_topics:
            return topic not in _INFRASTRUCTURE_TOPICS
        return topic in self._wanted

    def _discover(self) -> None:
        """Subscribe to every wanted topic that now has a publisher."""
        if self.writer.closed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._raw_subscriptions or topic in self._skipped or not self._is_wanted(topic):
                continue
            offers = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
            if offers:
                self._subscribe(topic, types, offers)

    def _subscribe(self, topic: str, types: list[str], offers: list[QoSProfile]) -> None:
        if len(types) != 1:
            self.get_logger().warning(f"{topic} has several types {types}: not recorded")
            self._skipped.add(topic)
            return
        type_name = types[0]
        try:
            msg_type = msgdefs.message_class(type_name)
            self.writer.add_topic(topic, type_name, qos_yaml.profiles_to_yaml(offers))
        except (ValueError, LookupError) as exc:
            self.get_logger().warning(f"{topic} ({type_name}) not recorded: {exc}")
            self._skipped.add(topic)
            return
        request = qos_yaml.request_for_offers(offers, depth=self._depth)
        self._raw_subscriptions[topic] = self.create_subscription(
            msg_type, topic, self._make_callback(topic), request, raw=True
        )
        self.get_logger().info(f"recording {topic} ({type_name})")

    def _make_callback(self, topic: str) -> Callable[[bytes, dict[str, Any]], None]:
        def on_message(data: bytes, info: dict[str, Any]) -> None:
            if self._held is not None:  # draining: written in the order received, below
                self._held.append((*self._times(info), topic, data))
            elif not self.writer.closed:
                self.writer.write(topic, data, *self._times(info))

        return on_message

    def _times(self, info: dict[str, Any]) -> tuple[int, int]:
        """A message's log and publish times (ns): the log time is when the middleware
        received it, so a recorder whose callbacks run late still logs the true order
        (under sim time, the ROS clock when it is written); the publish time is the
        publisher's stamp."""
        received = int(info.get("received_timestamp") or 0)
        clock = self.get_clock()
        log_time = received if received and not clock.ros_time_is_active else clock.now().nanoseconds
        return log_time, int(info.get("source_timestamp") or log_time)

    def _drain(self) -> None:
        """Write every message the subscriptions received but no callback took yet.

        A stop, or a recorder whose callbacks fell behind, would otherwise lose them: up to
        ``queue_depth`` per topic. A private executor takes them through the callbacks,
        which hold them, until nothing has arrived for ``_DRAIN_QUIET_S``; they are then
        written in the order they were received. Nothing is left to take once the context is shut
        down (the middleware's queues go with it).
        """
        if not self.context.ok():
            return
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)  # leaves the executor it was spun by, if any
        self._held = []
        try:
            quiet_since, turns = time.monotonic(), 0
            while time.monotonic() - quiet_since < _DRAIN_QUIET_S and turns < _MAX_DRAIN_TURNS:
                before = len(self._held)
                executor.spin_once(timeout_sec=_DRAIN_QUIET_S / 5)
                if len(self._held) != before:
                    quiet_since = time.monotonic()
                turns += 1
            for log_time, publish_time, topic, data in sorted(self._held, key=lambda item: item[0]):
                self.writer.write(topic, data, log_time, publish_time)
        finally:
            self._held = None
            executor.remove_node(self)
            executor.shutdown(timeout_sec=0.0)

    # -- state

    @property
    def recorded_topics(self) -> dict[str, str]:
        """Topic -> type of the topics subscribed so far."""
        return {t: self.writer.topics[t] for t in self._raw_subscriptions}

    @property
    def message_count(self) -> int:
        return self.writer.message_count

    def close(self) -> None:
        """Write what the subscriptions still hold, stop recording and close the session file (idempotent)."""
        try:
            if not self.writer.closed:
                self._drain()
        finally:
            for subscription in self._raw_subscriptions.values():
                self.destroy_subscription(subscription)
            self._raw_subscriptions.clear()
            self.writer.close()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``magcath record``."""
    parser.epilog = (
        "Output: -o SESSION.mcap, or SESSION_0.mcap, SESSION_1.mcap ... beside it when splitting; refused at "
        "start if it exists, unless --overwrite. SIGINT/SIGTERM close it. Exit codes: 0 recorded and closed, "
        "1 error (one line on stderr), 2 usage error."
    )
    parser.add_argument("-o", "--output", required=True, help="the MCAP file to write (must not exist)")
    parser.add_argument("--overwrite", action="store_true", help="replace the output file(s) if they exist")
    parser.add_argument("topics", nargs="*", help="topics to record (default: every topic of magcath_ros)")
    parser.add_argument("-a", "--all", action="store_true", help="record every topic discovered")
    parser.add_argument("--split-size", type=float, default=0.0, metavar="MB", help="start a new file every MB")
    parser.add_argument("--split-duration", type=float, default=0.0, metavar="S", help="start a new file every S s")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Record until SIGINT/SIGTERM, then close the file."""

    def make(context: Context) -> Recorder:
        return Recorder(
            args.output, args.topics, all_topics=args.all, split_size_mb=args.split_size,
            split_duration=args.split_duration, overwrite=args.overwrite, strict_parameters=True, context=context,
        )  # fmt: skip

    def close(recorder: Recorder) -> None:
        recorder.close()
        paths = ", ".join(str(p) for p in recorder.writer.paths)
        print(f"magcath record: wrote {recorder.message_count} messages to {paths}", file=sys.stderr)

    return run_node("record", "magcath_record", ros_args, make, on_exit=close)


def main() -> None:
    """Console script ``recorder``."""
    console_main("recorder", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
