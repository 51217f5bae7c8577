"""``magcath targets FILE.yaml``: play a list of tip targets, each held for its dwell time.

:class:`TargetPlayer` publishes geometry_msgs/PoseStamped targets on
``catheter/target_tip``, the k-th one when the dwell times of those before it have passed.
Playback starts once a subscriber has matched (the inverse node), and a running recorder
too when the graph shows one within ``DISCOVERY_SETTLE_S`` (it then gets
``RECORDER_WAIT_S`` to subscribe). Discovery between two processes takes 0.5-3 s about one
time in three, so a recorder may show later: the targets are published reliable and
transient-local (latched; :mod:`.target_input` takes them on both durabilities), a recorder that
subscribes late still gets them all, and the command exits only once a recorder that shows
within ``RECORDER_DISCOVERY_S`` of the first match has subscribed (or had
``RECORDER_WAIT_S``) and every subscriber has acknowledged. A recorder that discovery
shows later than that misses them: with ``--wait-for-recorder`` (a recorder is known to
run, as under ``magcath bringup --record``) the command starts and exits only once it has
subscribed. Discovery is waited for, never slept through. With ``--timeout`` s and still
no subscriber, the command fails. A target with a direction is published with an
orientation whose z axis is that direction (the inverse node uses it with
``use_target_orientation``). The file's format is :mod:`magcath_ros.control.targets`.

    magcath targets FILE.yaml [--topic catheter/target_tip] [--timeout 30] [--wait-for-recorder]

Exit status 0 when every target was published and acknowledged, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.executors import Executor
from rclpy.node import Node

from magcath_ros.control.targets import TargetList, load_targets
from magcath_ros.names import TARGETS_NODE
from magcath_ros.nodes import conversions
from magcath_ros.nodes.common import latched_qos
from magcath_ros.nodes.process import console_main, run_node, spin_until
from magcath_ros.nodes.recorder import NODE_NAME as RECORDER_NODE

NODE_NAME = TARGETS_NODE
TARGET_TOPIC = "catheter/target_tip"
DISCOVERY_SETTLE_S = 0.5  # s after the first match for a recorder's node to show before the first target
RECORDER_DISCOVERY_S = 3.0  # s after the first match for a recorder's node to show before the command exits
RECORDER_WAIT_S = 10.0  # s a discovered recorder gets to subscribe after the first subscriber matched
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # the graph's node name of an endpoint whose node it has not learnt yet


def rotation_with_axis(direction: np.ndarray | None) -> np.ndarray:
    """A rotation (3, 3) whose z axis is the unit ``direction`` (identity for ``None``)."""
    if direction is None:
        return np.eye(3)
    z = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


class TargetPlayer(Node):
    """Publishes a :class:`~magcath_ros.control.targets.TargetList` on a timer, once started."""

    def __init__(
        self, targets: TargetList, topic: str = TARGET_TOPIC, wait_for_recorder: bool = False, **node_kwargs: Any
    ) -> None:
        """``wait_for_recorder``: a recorder is known to run; start and exit only once it has
        subscribed (no discovery window to give up after)."""
        super().__init__(NODE_NAME, **node_kwargs)
        self.targets = targets
        self.wait_for_recorder = wait_for_recorder
        self.publisher = self.create_publisher(PoseStamped, topic, latched_qos(len(targets.steps)))
        self.published = 0
        self.on_publish: Callable[[int, PoseStamped], None] = lambda _k, _msg: None
        self._start_ns: int | None = None
        self._first_match_ns: int | None = None
        self._ends_ns = np.cumsum([0.0, *(s.dwell for s in targets.steps)]) * 1e9
        self._timer = self.create_timer(0.01, self._on_timer)

    @property
    def matched(self) -> bool:
        """A subscriber other than a recorder (the inverse node) has matched, and so has a
        running recorder.

        The command waits for the inverse node's subscription to match before the first
        target; the node's own side of the match may come later, and its input still takes
        the latched target then (:mod:`.target_input`). A recorder subscribes to a topic
        once it discovers its publisher; waiting for it
        keeps the targets' log times in the recording. Other participants are discovered
        in no fixed order, so the graph gets ``DISCOVERY_SETTLE_S`` after the first match
        to show a recorder's node; one that shows gets up to ``RECORDER_WAIT_S`` to
        subscribe (it may record other topics only).
        """
        all_matched, recorder, others = self._subscribers()
        if not (others and all_matched):
            return False
        self._first_match_ns = self._first_match_ns or self.get_clock().now().nanoseconds
        return recorder or (not self.wait_for_recorder and self._recorder_given_up(DISCOVERY_SETTLE_S))

    @property
    def recorded(self) -> bool:
        """Whether the command may exit as far as a recorder goes: one has matched (the
        latched targets reach it), or none showed within ``RECORDER_DISCOVERY_S`` of the
        first match, or the one that showed has had ``RECORDER_WAIT_S``."""
        all_matched, recorder, _others = self._subscribers()
        given_up = not self.wait_for_recorder and self._recorder_given_up(RECORDER_DISCOVERY_S)
        return (recorder and all_matched) or given_up

    def _subscribers(self) -> tuple[bool, bool, bool]:
        """Whether every subscriber the graph shows has matched and is known by its node,
        whether a recorder is one of them, and whether another node is.

        Discovery shows a subscription before the node that owns it (its node name is then
        ``_NODE_NAME_UNKNOWN_``), and the publisher's match count does not say whose: a
        recorder that matched first, with the inverse node not yet discovered, would
        otherwise pass for the inverse node, which would then miss the target.
        """
        shown = [info.node_name for info in self.get_subscriptions_info_by_topic(self.publisher.topic_name)]
        known = bool(shown) and UNKNOWN_NODE not in shown
        all_matched = known and self.publisher.get_subscription_count() >= len(shown)
        return all_matched, RECORDER_NODE in shown, any(name != RECORDER_NODE for name in shown)

    def _recorder_given_up(self, discovery_s: float) -> bool:
        """No recorder's node showed within ``discovery_s`` of the first match, or the one
        that showed has had ``RECORDER_WAIT_S`` to subscribe."""
        waited_s = (self.get_clock().now().nanoseconds - (self._first_match_ns or 0)) * 1e-9
        if RECORDER_NODE in self.get_node_names():
            return waited_s > RECORDER_WAIT_S
        return waited_s > discovery_s

    def start(self) -> None:
        """Publish the first target now, the others after the dwell times."""
        self._start_ns = self.get_clock().now().nanoseconds
        self._on_timer()

    @property
    def finished(self) -> bool:
        """Every target published and the last one's dwell over."""
        if self._start_ns is None or self.published < len(self.targets.steps):
            return False
        return self.get_clock().now().nanoseconds - self._start_ns >= self._ends_ns[-1]

    def _on_timer(self) -> None:
        if self._start_ns is None:
            return
        elapsed = self.get_clock().now().nanoseconds - self._start_ns
        while self.published < len(self.targets.steps) and elapsed >= self._ends_ns[self.published]:
            self.publish_next()

    def publish_next(self) -> None:
        """Publish the next target now, stamped now. :meth:`start` schedules them by their dwell
        times; a caller that holds each target on a condition of its own calls this instead."""
        step = self.targets.steps[self.published]
        stamp = self.get_clock().now().to_msg()
        msg = conversions.pose_stamped(step.position, rotation_with_axis(step.direction), self.targets.frame, stamp)
        self.publisher.publish(msg)
        self.on_publish(self.published, msg)
        self.published += 1

    def play(self, executor: Executor, timeout: float) -> None:
        """Wait for a subscriber, play every target, wait for a recorder and the
        acknowledgements; ``ValueError`` on a timeout."""
        topic = self.publisher.topic_name
        no_recorder = f"no recorder ({RECORDER_NODE}) subscribed to {topic} within {timeout:g} s"
        if not spin_until(executor, lambda: self.matched, timeout):
            if self._first_match_ns is not None:  # the inverse node matched: wait_for_recorder
                raise ValueError(no_recorder)
            raise ValueError(f"no subscriber on {topic} after {timeout:g} s: is the inverse node running?")
        self.start()
        spin_until(executor, lambda: self.finished, math.inf)
        # Without wait_for_recorder, bounded by RECORDER_WAIT_S; with it, by the timeout (a recorder that left).
        if not spin_until(executor, lambda: self.recorded, timeout if self.wait_for_recorder else math.inf):
            raise ValueError(no_recorder)
        if not self.publisher.wait_for_all_acked(Duration(seconds=timeout)):
            raise ValueError(f"the targets on {topic} were not acknowledged within {timeout:g} s")


def _announce(player: TargetPlayer) -> Callable[[int, PoseStamped], None]:
    def announce(k: int, msg: PoseStamped) -> None:
        step = player.targets.steps[k]
        where = np.round(1e3 * step.position, 3).tolist()
        axis = "" if step.direction is None else f", tip axis {np.round(step.direction, 4).tolist()}"
        hold = f", holding {step.dwell:g} s" if step.dwell > 0.0 else ""
        count = len(player.targets.steps)
        print(f"target {k + 1}/{count}: {where} mm in {msg.header.frame_id}{axis}{hold}", flush=True)

    return announce


def play_command(command: str, targets: TargetList, args: argparse.Namespace, ros_args: list[str]) -> int:
    """Run a :class:`TargetPlayer` in its own context until done: the body of ``magcath target(s)``."""
    timeout = args.timeout

    def make(context: Any) -> TargetPlayer:
        player = TargetPlayer(targets, args.topic, args.wait_for_recorder, context=context)
        player.on_publish = _announce(player)
        return player

    return run_node(command, NODE_NAME, ros_args, make, spin=lambda executor, node: node.play(executor, timeout))


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``magcath targets``."""
    parser.add_argument("file", type=Path, help="the target list (YAML: frame, targets: [{position, dwell}, ...])")
    add_player_arguments(parser)


def add_player_arguments(parser: argparse.ArgumentParser) -> None:
    """The options ``magcath target`` and ``magcath targets`` share."""
    parser.add_argument("--topic", default=TARGET_TOPIC, help=f"the target topic (default {TARGET_TOPIC})")
    parser.add_argument("--timeout", type=float, default=30.0, help="s to wait for a subscriber (default 30)")
    parser.add_argument(
        "--wait-for-recorder", action="store_true",
        help=f"a recorder runs: start and exit only once it ({RECORDER_NODE}) has subscribed (within --timeout)",
    )  # fmt: skip


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    try:
        targets = load_targets(args.file)
    except ValueError as exc:
        print(f"magcath targets: error: {exc}", file=sys.stderr)
        return 1
    return play_command("targets", targets, args, ros_args)


def main() -> None:
    """Console script entry (``python -m magcath_ros.nodes.targets``)."""
    console_main("targets", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
