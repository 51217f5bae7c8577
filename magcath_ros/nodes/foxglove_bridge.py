"""Node ``magcath_foxglove``: the package's topics live in Foxglove, without ROS on the viewer.

A foxglove-sdk WebSocket server (protocol ``foxglove.websocket.v1``) on ``host``:``port``
(default 127.0.0.1:8765). Like the recorder (:mod:`.recorder`), a timer polls the ROS
graph; each wanted topic (``topics``; empty: the recorder's topics and ``mri/image``,
``mri/slice_plan``) is subscribed raw once it has a publisher, with the type learnt from
discovery and a QoS matching every offer. Each becomes one channel with the type's
``ros2msg`` schema (:func:`magcath_ros.bag.msgdefs.message_definition`, the text the MCAP
files carry) and the CDR bytes as received, logged at their reception time. Foxglove's 3D,
Plot and Image panels decode them; ``msg_config/foxglove_layout.json`` is a layout.

Client publishing is off: the server advertises no capability (no ``clientPublish``, no
services, no parameters), so a viewer can watch and never command; targets and currents
go through the ROS nodes (``magcath target``) and the coil supervisor.

Run with ``magcath foxglove``, ``foxglove_bridge`` or ``python -m magcath_ros.nodes.foxglove_bridge``,
parameters from ``--ros-args --params-file msg_config/foxglove_bridge.yaml``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

import foxglove
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node

from magcath_ros.bag import msgdefs
from magcath_ros.names import FOXGLOVE_NODE
from magcath_ros.nodes import qos as qos_yaml
from magcath_ros.nodes.common import ParameterSpec, declare_read_only, node_help
from magcath_ros.nodes.process import console_main, run_node
from magcath_ros.nodes.recorder import DEFAULT_TOPICS

NODE_NAME = FOXGLOVE_NODE
#: Streamed by default: every topic the recorder records, and the MR images with their slice plan.
STREAMED_TOPICS: tuple[str, ...] = (*DEFAULT_TOPICS, "mri/image", "mri/slice_plan")

_STRING, _INTEGER, _DOUBLE = (ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER,
                              ParameterType.PARAMETER_DOUBLE)  # fmt: skip

#: The bridge's parameters (read-only).
PARAMETERS: tuple[ParameterSpec, ...] = (
    ("host", "127.0.0.1", "address the WebSocket server listens on", _STRING),
    ("port", 8765, "TCP port of the WebSocket server (0: any free port)", _INTEGER),
    ("topics", [""], "topics to stream ([''] or []: the package's topics)", ParameterType.PARAMETER_STRING_ARRAY),
    ("discovery_period", 0.25, "s between polls of the ROS graph for wanted topics", _DOUBLE),
    ("queue_depth", 10, "keep-last depth of each subscription", _INTEGER),
)  # fmt: skip


class FoxgloveBridge(Node):
    """Raw subscriptions -> foxglove-sdk channels (ros2msg schema, CDR)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        declare_read_only(self, PARAMETERS)
        value = self.get_parameter
        topics = [t for t in value("topics").value if t]
        self._wanted = {self.resolve_topic_name(t) for t in (topics or STREAMED_TOPICS)}
        self._depth = int(value("queue_depth").value)
        period = float(value("discovery_period").value)
        if self._depth < 1 or not period > 0.0:
            raise ValueError(f"queue_depth must be >= 1 and discovery_period > 0 s, not {self._depth}, {period}")
        self._foxglove_context = foxglove.Context()  # channels of this node only (several bridges in one process)
        self.server = foxglove.start_server(
            name=NODE_NAME,
            host=str(value("host").value),
            port=int(value("port").value),
            capabilities=[],  # no client publishing, services or parameters: a viewer only watches
            context=self._foxglove_context,
        )
        self.channels: dict[str, foxglove.Channel] = {}
        self._raw_subscriptions: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self.messages = 0  # messages handed to the server (the benchmark reads it)
        self._timer = self.create_timer(period, self._discover)
        self.get_logger().info(
            f"Foxglove WebSocket server on ws://{value('host').value}:{self.server.port} "
            f"(client publishing off), streaming {', '.join(sorted(self._wanted))} as they appear"
        )

    def destroy_node(self) -> None:
        self.server.stop()
        for channel in self.channels.values():
            channel.close()
        super().destroy_node()

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._raw_subscriptions or topic in self._skipped or topic not in self._wanted:
                continue
            offers = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
            if offers:
                self._stream(topic, types, offers)

    def _stream(self, topic: str, types: list[str], offers: list[Any]) -> None:
        if len(types) != 1:
            self.get_logger().warning(f"{topic} has several types {types}: not streamed")
            self._skipped.add(topic)
            return
        type_name = msgdefs.normalize_type_name(types[0])
        try:
            msg_type = msgdefs.message_class(type_name)
            schema = foxglove.Schema(
                name=type_name, encoding="ros2msg", data=msgdefs.message_definition(type_name).encode()
            )
        except (ValueError, LookupError) as exc:
            self.get_logger().warning(f"{topic} ({type_name}) not streamed: {exc}")
            self._skipped.add(topic)
            return
        channel = foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self._foxglove_context)
        self.channels[topic] = channel
        request = qos_yaml.request_for_offers(offers, depth=self._depth)
        self._raw_subscriptions[topic] = self.create_subscription(
            msg_type, topic, self._forward(channel), request, raw=True
        )
        self.get_logger().info(f"streaming {topic} ({type_name})")

    def _forward(self, channel: foxglove.Channel) -> Callable[[bytes, dict[str, Any]], None]:
        def on_message(data: bytes, info: dict[str, Any]) -> None:
            received = int(info.get("received_timestamp") or 0)
            channel.log(data, log_time=received or self.get_clock().now().nanoseconds)
            self.messages += 1

        return on_message


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``magcath foxglove`` takes only ROS arguments (``--ros-args --params-file F``)."""
    parser.epilog = node_help(NODE_NAME, PARAMETERS, "msg_config/foxglove_bridge.yaml")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Serve until Ctrl-C or shutdown."""
    del args
    return run_node("foxglove", NODE_NAME, ros_args, lambda context: FoxgloveBridge(context=context))


def main() -> None:
    """Console script ``foxglove_bridge``."""
    console_main("foxglove_bridge", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
