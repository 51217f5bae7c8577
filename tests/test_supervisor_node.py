"""The coil supervisor node in-process (real rclpy nodes), and a commander killed in its own process.

A probe node named like the inverse node (the default allowed commander) publishes
requests and the field; the probe records ``coil_currents_cmd`` and the diagnostics.
Times are the supervisor's own (its command stamps), never wall-clock bounds.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import signal
import subprocess
import sys
import textwrap
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, MagneticField
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from magcath_ros.control.safety import Rejection, SupervisorState
from magcath_ros.nodes import conversions
from magcath_ros.nodes.common import input_qos, latched_qos, state_qos
from magcath_ros.nodes.process import spin_until
from magcath_ros.nodes.supervisor import DIAGNOSTIC_NAME, PARAMETERS, SupervisorNode

ROOT = Path(__file__).resolve().parent.parent
FRAME = "catheter_base"
SIDE = "distal_side_x"  # 1.38 ohm: 200 mA stays within the thermal budget
AXIAL = "proximal_axial"  # 3.86 ohm: 200 mA held would not


def _params(**values: Any) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in values.items()]


class Commander:
    """The probe: a node named like the inverse node, and a recorder of the outputs."""

    def __init__(self, make_node: Callable[..., Any], name: str = "catheter_inverse") -> None:
        node = make_node(name)
        self.node = node
        self.requests = node.create_publisher(JointState, "coil_currents_request", state_qos())
        self.field = node.create_publisher(MagneticField, "magnetic_field", 10)
        self.stop = node.create_publisher(Bool, "emergency_stop", latched_qos(1))
        self.reset = node.create_client(Trigger, "/coil_supervisor/reset")
        self.commands: list[JointState] = []
        self.diagnostics: list[DiagnosticStatus] = []
        node.create_subscription(JointState, "coil_currents_cmd", self.commands.append, input_qos(1000))
        node.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 100)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.diagnostics.extend(s for s in msg.status if s.name == DIAGNOSTIC_NAME)

    def stamp(self) -> Any:
        return self.node.get_clock().now().to_msg()

    def send_field(self) -> None:
        msg = MagneticField()
        msg.header.stamp, msg.header.frame_id = self.stamp(), FRAME
        msg.magnetic_field.x = -3.0
        self.field.publish(msg)

    def request(self, currents: dict[str, float], stamp: Any = None) -> None:
        msg = JointState(name=list(currents), effort=list(currents.values()))
        msg.header.stamp = self.stamp() if stamp is None else stamp
        self.requests.publish(msg)

    def current(self, coil: str, k: int = -1) -> float:
        msg = self.commands[k]
        return msg.effort[list(msg.name).index(coil)]


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _stamp_s(msg: JointState) -> float:
    return conversions.stamp_ns(msg.header.stamp) / 1e9


def _within_rate(currents: list[float], stamps: list[float], rate: float) -> bool:
    """No change between two commands faster than ``rate`` A/s, on their stamps."""
    return all(abs(np.diff(currents)) <= rate * np.diff(stamps) + 1e-9)


@pytest.fixture
def stack(executor, make_node, spin_until) -> Callable[..., tuple[SupervisorNode, Commander]]:
    def start(**parameters: Any) -> tuple[SupervisorNode, Commander]:
        node = make_node(SupervisorNode, parameter_overrides=_params(**parameters))
        probe = Commander(make_node)
        assert spin_until(executor, lambda: probe.requests.get_subscription_count() > 0 and probe.commands, 10.0)
        return node, probe

    return start


def _drive(executor, probe: Commander, currents: dict[str, float], until: Callable[[], bool], timeout=10.0) -> bool:
    """Send the field and ``currents`` every few turns until ``until()``."""
    turns = 0

    def sent_and_done() -> bool:
        nonlocal turns
        turns += 1
        if turns % 5 == 1:
            probe.send_field()
            probe.request(currents)
        return until()

    return spin_until(executor, sent_and_done, timeout)


def test_the_allowed_commander_drives_the_coils_and_diagnostics_say_so(executor, stack) -> None:
    node, probe = stack()
    assert probe.commands[-1].effort.tolist() == [0.0] * 6  # no field yet: zero
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: probe.current(SIDE) == pytest.approx(0.1))
    assert node.last_output.state is SupervisorState.RUNNING
    assert spin_until(executor, lambda: probe.diagnostics and probe.diagnostics[-1].message == "running", 5.0)
    values = _values(probe.diagnostics[-1])
    assert values["state"] == "running" and float(values[f"{SIDE} current (A)"]) == pytest.approx(0.1)
    assert float(values[f"{SIDE} temperature rise (K)"]) > 0.0
    # The output moved no faster than the rate limit (1 A/s), on the supervisor's own clock.
    currents = [probe.current(SIDE, k) for k in range(len(probe.commands))]
    stamps = [_stamp_s(m) for m in probe.commands]
    assert _within_rate(currents, stamps, 1.0)


def test_a_rogue_commander_never_reaches_the_coils_and_is_named(executor, make_node, stack, capfd) -> None:
    node, probe = stack()
    rogue = make_node("rogue_tool")
    rogue_pub = rogue.create_publisher(JointState, "coil_currents_request", 10)
    assert spin_until(executor, lambda: rogue_pub.get_subscription_count() > 0, 10.0)

    def rogue_and_probe() -> None:
        msg = JointState(name=[SIDE], effort=[0.15])
        msg.header.stamp = probe.stamp()
        rogue_pub.publish(msg)

    turns = 0

    def both_sent() -> bool:
        nonlocal turns
        turns += 1
        if turns % 5 == 1:
            probe.send_field()
            probe.request({SIDE: 0.05})
            rogue_and_probe()
        return node.rejections[Rejection.NOT_ALLOWED] >= 10

    assert spin_until(executor, both_sent, 10.0)
    assert all(abs(probe.current(SIDE, k) - 0.15) > 1e-3 for k in range(len(probe.commands)))
    # (The allowed commander's own requests count again only once the rogue has left.)
    err = capfd.readouterr().err
    warnings = [line for line in err.splitlines() if "not an allowed commander" in line]
    assert warnings and "'/rogue_tool'" in warnings[0] and "Traceback" not in err
    # The rogue leaves: the allowed commander's requests count again.
    rogue.destroy_publisher(rogue_pub)
    assert _drive(executor, probe, {SIDE: 0.05}, lambda: probe.current(SIDE) == pytest.approx(0.05))


@pytest.mark.parametrize(
    ("currents", "stale", "kind"),
    [
        ({SIDE: math.nan}, False, Rejection.NON_FINITE),
        ({SIDE: math.inf}, False, Rejection.NON_FINITE),
        ({SIDE: 1e9}, False, Rejection.OVER_LIMIT),
        ({"coil_7": 0.1}, False, Rejection.UNKNOWN_COIL),
        ({}, False, Rejection.EMPTY),
        ({SIDE: 0.1}, True, Rejection.STALE),
    ],
    ids=["nan", "inf", "1e9", "unknown", "empty", "stale"],
)
def test_a_bad_request_is_rejected_in_one_line_and_the_supervisor_keeps_running(
    executor, stack, capfd, currents, stale, kind
) -> None:
    node, probe = stack()
    assert _drive(executor, probe, {SIDE: 0.05}, lambda: probe.current(SIDE) == pytest.approx(0.05))
    capfd.readouterr()
    old = conversions.time_msg(node.get_clock().now().nanoseconds - 10**9) if stale else None
    for _ in range(3):  # three of one kind: one warning
        probe.request(currents, stamp=old)
    assert spin_until(executor, lambda: node.rejections[kind] == 3, 10.0), node.rejections
    assert probe.current(SIDE) == pytest.approx(0.05)  # the last good command stays
    lines = [line for line in capfd.readouterr().err.splitlines() if "rejected a request" in line]
    assert len(lines) == 1 and f"({kind.value})" in lines[0], lines
    assert _drive(executor, probe, {SIDE: 0.08}, lambda: probe.current(SIDE) == pytest.approx(0.08))


def test_without_requests_the_currents_ramp_to_zero_at_the_rate(executor, stack) -> None:
    node, probe = stack(command_timeout=0.2, max_current_rate=1.0)
    assert _drive(executor, probe, {SIDE: 0.2}, lambda: probe.current(SIDE) == pytest.approx(0.2))
    start = len(probe.commands)

    def field_until_zero() -> bool:
        probe.send_field()  # the field stays; only the commander is gone
        return probe.current(SIDE) == 0.0

    assert spin_until(executor, field_until_zero, 10.0)
    last_request = node.supervisor.last_command_time  # (requests sent last in _drive arrive after it returns)
    ramp = probe.commands[start:]
    currents, stamps = [probe.current(SIDE, start + k) for k in range(len(ramp))], [_stamp_s(m) for m in ramp]
    assert all(b <= a for a, b in itertools.pairwise(currents))
    assert _within_rate(currents, stamps, 1.0)
    first_zero = next(k for k, c in enumerate(currents) if c == 0.0)
    longest_step = max(np.diff(stamps[: first_zero + 1]), default=0.0)
    assert stamps[first_zero] - last_request <= 0.2 + 0.2 / 1.0 + longest_step + 1e-6
    assert node.last_output.state is SupervisorState.RAMPING_DOWN


def test_the_emergency_stop_zeroes_at_once_and_stays_latched_until_reset(executor, stack, monkeypatch) -> None:
    node, probe = stack()
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: probe.current(SIDE) == pytest.approx(0.1))
    stops: list[Any] = []
    engage = node.supervisor.set_emergency_stop
    monkeypatch.setattr(node.supervisor, "set_emergency_stop", lambda *a: stops.append(engage(*a)) or stops[-1])
    before = len(probe.commands)
    probe.stop.publish(Bool(data=True))
    assert spin_until(executor, lambda: stops and any(_stamp_s(m) == stops[0].time for m in probe.commands), 5.0)
    # A zero command went out in the stop's own callback (stamped with it), not at the next period.
    (at_stop,) = [m for m in probe.commands if _stamp_s(m) == stops[0].time]
    assert not any(at_stop.effort) and stops[0].state is SupervisorState.STOPPED_EMERGENCY
    assert all(not any(m.effort) for m in probe.commands[before:] if _stamp_s(m) >= stops[0].time)
    # Released is not reset: still zero, requests refused.
    probe.stop.publish(Bool(data=False))
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: node.rejections[Rejection.LATCHED] >= 3)
    assert probe.current(SIDE) == 0.0 and node.last_output.state is SupervisorState.STOPPED_EMERGENCY
    future = probe.reset.call_async(Trigger.Request())
    assert spin_until(executor, future.done, 5.0) and future.result().success, future.result()
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: probe.current(SIDE) == pytest.approx(0.1))


def test_a_reset_while_the_stop_is_engaged_is_refused(executor, stack) -> None:
    node, probe = stack()
    probe.stop.publish(Bool(data=True))
    assert spin_until(executor, lambda: node.last_output.state is SupervisorState.STOPPED_EMERGENCY, 5.0)
    assert spin_until(executor, probe.reset.service_is_ready, 5.0)
    future = probe.reset.call_async(Trigger.Request())
    assert spin_until(executor, future.done, 5.0)
    assert not future.result().success and "still engaged" in future.result().message


def _fast_thermal_catheter(tmp_path: Path) -> str:
    """The prototype with its axial coils' thermal time constant 0.2 s (heats in a second)."""
    data = yaml.safe_load((ROOT / "msg_config" / "prototype.yaml").read_text())
    for coil_set in data["coil_sets"]:
        for coil in coil_set["coils"]:
            coil["thermal_time_constant"] = 0.2
    path = tmp_path / "fast_thermal.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_200_mA_held_on_an_axial_coil_is_scaled_down_and_the_estimate_stays_in_budget(
    executor, stack, tmp_path, capfd
) -> None:
    # thermal_horizon 1 s: the budget holds even if this loaded machine delays a step that long.
    node, probe = stack(catheter_file=_fast_thermal_catheter(tmp_path), command_timeout=5.0, thermal_horizon=1.0)
    i = node.supervisor.names.index(AXIAL)
    rises: list[float] = []

    def limited() -> bool:
        rises.append(float(node.last_output.temperature_rise[i]))
        return node.last_output.state is SupervisorState.LIMITED_THERMAL and rises[-1] > 1.9

    assert _drive(executor, probe, {AXIAL: 0.2}, limited, timeout=20.0)
    assert max(rises) <= 2.0
    assert probe.current(AXIAL) < 0.2
    assert spin_until(executor, lambda: probe.diagnostics[-1].message == "limited (thermal)", 5.0)
    assert all(float(_values(s)[f"{AXIAL} temperature rise (K)"]) <= 2.0 for s in probe.diagnostics)
    warnings = [line for line in capfd.readouterr().err.splitlines() if "limited (thermal)" in line]
    assert len(warnings) == 1 and AXIAL in warnings[0]


def test_without_the_field_the_currents_go_to_zero(executor, stack) -> None:
    node, probe = stack(field_timeout=0.3, command_timeout=10.0)
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: probe.current(SIDE) == pytest.approx(0.1))
    start = len(probe.commands)

    def requests_only() -> bool:
        probe.request({SIDE: 0.1})
        return node.last_output.state is SupervisorState.STOPPED_NO_FIELD and probe.current(SIDE) == 0.0

    assert spin_until(executor, requests_only, 10.0)
    first_zero = next(k for k in range(start, len(probe.commands)) if probe.current(SIDE, k) == 0.0)
    assert all(probe.current(SIDE, k) == pytest.approx(0.1) for k in range(start, first_zero))  # no ramp


def test_bad_parameters_are_named(make_node) -> None:
    with pytest.raises(ValueError, match=r"^command_timeout must be"):
        make_node(SupervisorNode, parameter_overrides=_params(command_timeout=0.0))
    with pytest.raises(ValueError, match=r"^diagnostics_period must be at most 1 s"):
        make_node(SupervisorNode, parameter_overrides=_params(diagnostics_period=2.0))


def test_params_file_matches_declared_defaults() -> None:
    data = yaml.safe_load((ROOT / "msg_config" / "supervisor.yaml").read_text())
    params = data["coil_supervisor"]["ros__parameters"]
    assert set(params) == {name for name, *_ in PARAMETERS}
    for name, default, *_ in PARAMETERS:
        assert params[name] == default, name


def test_help_comes_from_the_parameter_specs() -> None:
    done = subprocess.run([sys.executable, "-m", "magcath_ros.cli", "supervisor", "--help"], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    flat = " ".join(done.stdout.split())
    for name, _default, description, _kind in PARAMETERS:
        assert f"{name} (" in flat and " ".join(description.split()) in flat, name


# --------------------------------------------------------------------------- processes

_COMMANDER = textwrap.dedent("""
    import sys, time
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState, MagneticField
    from rclpy.qos import DurabilityPolicy, QoSProfile
    rclpy.init()
    node = Node("catheter_inverse")
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    requests = node.create_publisher(JointState, "coil_currents_request", latched)
    field = node.create_publisher(MagneticField, "magnetic_field", 10)
    start = time.monotonic()
    while True:  # a ramp at 0.25 A/s to 0.2 A, with the field, every 20 ms, until killed
        now = node.get_clock().now().to_msg()
        current = min(0.25 * (time.monotonic() - start), 0.2)
        msg = JointState(name=["SIDE"], effort=[current])
        msg.header.stamp = now
        requests.publish(msg)
        b = MagneticField()
        b.header.stamp, b.header.frame_id = now, "catheter_base"
        b.magnetic_field.x = -3.0
        field.publish(b)
        time.sleep(0.02)
""").replace("SIDE", SIDE)


@contextlib.contextmanager
def _localhost_domain(domain: int) -> Iterator[tuple[Context, SingleThreadedExecutor, dict[str, str]]]:
    """A context on ``domain`` (the ``localhost_domain`` fixture) with localhost discovery (the conftest turns it off;
    rcl reads the range when a context is initialised), and the environment for a child."""
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(domain)}
    saved = os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = Context()
    try:
        rclpy.init(context=context, domain_id=domain)
    finally:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = saved
    executor = SingleThreadedExecutor(context=context)
    try:
        yield context, executor, env
    finally:
        executor.shutdown(timeout_sec=1.0)
        rclpy.shutdown(context=context)


def test_a_commander_killed_mid_ramp_leaves_the_currents_at_zero_within_the_timeout_and_ramp(
    localhost_domain: int,
) -> None:
    with _localhost_domain(localhost_domain) as (context, executor, env):
        node = SupervisorNode(context=context)
        probe = Node("probe", context=context)
        commands: list[JointState] = []
        probe.create_subscription(JointState, "coil_currents_cmd", commands.append, input_qos(1000))
        executor.add_node(node)
        executor.add_node(probe)
        commander = subprocess.Popen([sys.executable, "-c", _COMMANDER], env=env, cwd=ROOT,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
        try:
            side = node.supervisor.names.index(SIDE)
            mid_ramp = spin_until(executor, lambda: node.last_output.currents[side] > 0.08, 60.0)
            assert mid_ramp, commander.stderr.read() if commander.poll() is not None else "no ramp"
            commander.send_signal(signal.SIGKILL)
            commander.wait(timeout=10)
            start = len(commands)
            assert spin_until(executor, lambda: node.last_output.currents[side] == 0.0, 10.0)
            assert spin_until(executor, lambda: commands and commands[-1].effort[side] == 0.0, 5.0)
        finally:
            if commander.poll() is None:
                commander.kill()
            commander.wait(timeout=10)
            node.destroy_node()
            probe.destroy_node()
        config = node.supervisor.config
        ramp = commands[start:]
        stamps = [_stamp_s(m) for m in ramp]
        first_zero = next(k for k, m in enumerate(ramp) if m.effort[side] == 0.0)
        longest_step = max(np.diff(stamps[: first_zero + 1]), default=0.0)
        last_request = node.supervisor.last_command_time
        largest = max(m.effort[side] for m in ramp)  # |I| when the ramp down began
        bound = config.command_timeout + largest / config.max_current_rate + longest_step + 1e-6
        assert stamps[first_zero] - last_request <= bound
        assert node.last_output.state is SupervisorState.RAMPING_DOWN


def test_magcath_stop_and_reset_engage_release_and_reset_the_supervisor(executor, stack, make_node, capsys) -> None:
    from magcath_ros.nodes.reset import ResetClient
    from magcath_ros.nodes.stop import StopPublisher

    node, probe = stack()
    make_node(StopPublisher, True).send(executor, 10.0)
    assert spin_until(executor, lambda: node.last_output.state is SupervisorState.STOPPED_EMERGENCY, 5.0)
    with pytest.raises(ValueError, match="refused: the emergency stop is still engaged"):
        make_node(ResetClient).call(executor, 10.0)
    make_node(StopPublisher, False).send(executor, 10.0)
    assert spin_until(executor, lambda: "released but latched" in node.last_output.reason, 5.0)
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: node.rejections[Rejection.LATCHED] >= 1)
    make_node(ResetClient).call(executor, 10.0)
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: probe.current(SIDE) == pytest.approx(0.1))
    out = capsys.readouterr().out
    assert "emergency stop engaged: acknowledged by coil_supervisor" in out
    assert "emergency stop released" in out and "/coil_supervisor/reset: emergency stop reset" in out


def test_the_simulator_zeroes_while_a_second_publisher_commands_the_amplifiers(
    executor, make_node, stack, capfd
) -> None:
    from magcath_ros.nodes.scanner_sim import ScannerSimNode

    sim = make_node(ScannerSimNode, parameter_overrides=_params(segments=20, frame_rate=5.0))
    _supervisor, probe = stack()
    side = sim.sim.coil_names.index(SIDE)

    def commanded() -> float:
        return float(sim.sim.amplifiers.commanded[side])

    assert _drive(executor, probe, {SIDE: 0.1}, lambda: commanded() == pytest.approx(0.1), timeout=30.0)
    second = make_node("second_commander")
    publisher = second.create_publisher(JointState, "coil_currents_cmd", state_qos())
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: commanded() == 0.0)
    assert "2 publishers on /coil_currents_cmd" in capfd.readouterr().err
    second.destroy_publisher(publisher)
    assert _drive(executor, probe, {SIDE: 0.1}, lambda: commanded() == pytest.approx(0.1))


def test_bringup_always_starts_the_supervisor_and_keeps_discovery_on_this_machine() -> None:
    import io

    from magcath_ros import bringup
    from magcath_ros.cli import subcommand_parser

    parser = subcommand_parser("magcath bringup", "", bringup.add_arguments)
    args = parser.parse_args([])
    assert [n.name for n in bringup.plan(args, [])] == ["supervisor", "model", "inverse"]
    assert bringup.discovery_environment(args) == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    remote = parser.parse_args(["--discovery-range", "SUBNET", "--static-peers", "scanner;10.0.0.2"])
    assert bringup.discovery_environment(remote) == {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "scanner;10.0.0.2",
    }  # fmt: skip
    # The nodes get it in their environment.
    show = "import os; print(os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'], os.environ.get('ROS_STATIC_PEERS'))"
    out = io.StringIO()
    stack = bringup.Stack([bringup.NodeProcess("n", [sys.executable, "-c", show])], out,
                          env=bringup.discovery_environment(remote))  # fmt: skip
    stack.start()
    assert stack.nodes[0].process.wait(timeout=60) == 0
    stack.stop(timeout=30.0)
    assert "[n] SUBNET scanner;10.0.0.2" in out.getvalue().splitlines()
