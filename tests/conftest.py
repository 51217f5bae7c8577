"""Shared pytest fixtures for ROS 2 tests, isolated and without fixed sleeps.

Importing this conftest sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` before rclpy is
imported, so only nodes of the same process (same context) discover each other: a
test never sees another test run's or a developer's nodes.

Fixtures:

``ros_context``
    A fresh ``rclpy.Context``, initialised for the test and shut down after it.
    Create nodes with ``context=ros_context``.
``executor``
    A ``SingleThreadedExecutor`` on ``ros_context``; shut down after the test.
``make_node``
    ``make_node(name)`` -> a plain ``rclpy.node.Node`` in the context, already added
    to ``executor`` and destroyed after the test (a probe publisher/subscriber).
    ``make_node(cls, *args, **kwargs)`` builds ``cls(..., context=ros_context)`` instead.
``localhost_domain``
    A ROS domain id for a test whose nodes run in other processes (localhost discovery):
    random in 30-99, from this pytest-xdist worker's own share of that range, so that two
    tests running at once on two workers never share a domain.
``spin_until``
    The helper :func:`spin_until` below: ``spin_until(executor, predicate, timeout=5.0)``
    spins ``executor`` until ``predicate()`` is true and returns ``True``, or returns
    ``False`` after ``timeout`` seconds. Use it for every wait (discovery, delivery):
    ``assert spin_until(executor, lambda: len(received) == 3), received``.

Under pytest-xdist (the README's test command, ``-n auto --dist loadgroup``), every test
of a module that uses rclpy or starts nodes (its globals come from ``rclpy``,
``magcath_ros.nodes``, the demos or ``bringup``) is in the group
``ros``, which one worker runs in turn: the node tests, timed on the wall clock, never share
the machine with each other, only with the pure computations that the other workers run.

Example::

    def test_echo(executor, make_node, spin_until):
        probe = make_node("probe")
        pub = probe.create_publisher(JointState, "coil_currents", 10)
        node = make_node(ModelNode)          # built with context=ros_context
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0)
"""

from __future__ import annotations

import os
import random

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"

from collections.abc import Callable, Iterator
from types import ModuleType
from typing import Any

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node

from magcath_ros.nodes.process import spin_until

#: Where a test module's globals come from when it runs nodes (a prefix of their module).
_NODE_CODE = ("rclpy", "magcath_ros.nodes", "magcath_ros.demo", "magcath_ros.closed_loop_demo", "magcath_ros.bringup")


def _runs_nodes(module: ModuleType) -> bool:
    for value in vars(module).values():
        name = value.__name__ if isinstance(value, ModuleType) else getattr(value, "__module__", None)
        if isinstance(name, str) and name.startswith(_NODE_CODE):
            return True
    return False


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return  # one process: no groups
    for item in items:
        module = getattr(item, "module", None)
        if module is not None and _runs_nodes(module):
            item.add_marker(pytest.mark.xdist_group("ros"))


@pytest.fixture
def ros_context() -> Iterator[Context]:
    """A fresh, initialised rclpy context, shut down after the test."""
    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


@pytest.fixture
def executor(ros_context: Context) -> Iterator[SingleThreadedExecutor]:
    """A single-threaded executor on ``ros_context``."""
    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        ex.shutdown(timeout_sec=1.0)


@pytest.fixture
def make_node(ros_context: Context, executor: SingleThreadedExecutor) -> Iterator[Callable[..., Any]]:
    """Factory of nodes in ``ros_context``, added to ``executor``, destroyed after the test."""
    nodes: list[Node] = []

    def factory(name_or_class: str | type[Node], *args: Any, **kwargs: Any) -> Any:
        if isinstance(name_or_class, str):
            node = Node(name_or_class, *args, context=ros_context, **kwargs)
        else:
            node = name_or_class(*args, context=ros_context, **kwargs)
        executor.add_node(node)
        nodes.append(node)
        return node

    yield factory
    for node in reversed(nodes):
        executor.remove_node(node)
        node.destroy_node()


@pytest.fixture
def localhost_domain() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")  # gw0, gw1, ...: set by pytest-xdist
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    return random.SystemRandom().choice(range(30 + int(worker.removeprefix("gw")), 100, workers))


@pytest.fixture(name="spin_until")
def spin_until_fixture() -> Callable[[Executor, Callable[[], bool], float], bool]:
    """The :func:`spin_until` helper, as a fixture."""
    return spin_until
