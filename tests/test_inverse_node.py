"""The inverse node in-process, closing the loop through the real model node.

target -> catheter_inverse -> coil_currents_request (remapped to the model node's
coil_currents) -> catheter_model -> catheter/tip: the model node's tip lands on
the target.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, MagneticField

from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.nodes import conversions
from magcath_ros.nodes.common import latched_qos
from magcath_ros.nodes.inverse_node import DIAGNOSTIC_NAME, PARAMETERS, InverseNode
from magcath_ros.nodes.model_node import ModelNode

ROOT = Path(__file__).resolve().parents[1]
FIELD = (-3.0, 0.0, 0.0)
FRAME = "catheter_base"


@pytest.fixture(scope="module")
def model() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), segments=27)


def target_msg(stamp_s: int, position: Any, frame: str = FRAME, rotation: np.ndarray | None = None) -> PoseStamped:
    return conversions.pose_stamped(
        np.asarray(position, dtype=float), np.eye(3) if rotation is None else rotation, frame,
        conversions.time_msg(stamp_s * 10**9),
    )  # fmt: skip


def field_msg(field: tuple[float, float, float] = FIELD, frame: str = FRAME) -> MagneticField:
    msg = MagneticField()
    msg.header.frame_id = frame
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = field
    return msg


class Loop:
    """The inverse node, the real model node on its command, and a probe."""

    def __init__(self, executor: Any, make_node: Callable[..., Any], spin_until: Callable[..., bool],
                 overrides: dict[str, Any] | None = None, with_model: bool = True) -> None:  # fmt: skip
        self.executor, self.spin_until = executor, spin_until
        # No re-sends of a held command (command_refresh_period 0): the tests count the commands.
        params = [Parameter(k, value=v) for k, v in {"command_refresh_period": 0.0, **(overrides or {})}.items()]
        self.node: InverseNode = make_node(InverseNode, parameter_overrides=params)
        self.model_node: ModelNode | None = None
        if with_model:
            remap = ["--ros-args", "-r", "coil_currents:=coil_currents_request"]
            self.model_node = make_node(ModelNode, cli_args=remap)
        probe = make_node("probe")
        self.targets = probe.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
        self.field = probe.create_publisher(MagneticField, "magnetic_field", 10)
        self.commands: list[JointState] = []
        self.reached: list[PoseStamped] = []
        self.tips: list[PoseStamped] = []
        self.diagnostics: list[DiagnosticStatus] = []
        probe.create_subscription(JointState, "coil_currents_request", self.commands.append, 10)
        probe.create_subscription(PoseStamped, "catheter/target_tip_reached", self.reached.append, 10)
        probe.create_subscription(PoseStamped, "catheter/tip", self.tips.append, 10)
        probe.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 10)
        assert self.wait(
            lambda: (
                self.targets.get_subscription_count() > 0
                and self.field.get_subscription_count() >= (2 if with_model else 1)
                and self.node.command_publisher.get_subscription_count() >= (2 if with_model else 1)
                and self.node.reached_publisher.get_subscription_count() > 0
                and self.node.diagnostics_publisher.get_subscription_count() > 0
            )
        ), "discovery"

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.diagnostics.extend(s for s in msg.status if s.name == DIAGNOSTIC_NAME)

    def wait(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        return self.spin_until(self.executor, predicate, timeout)

    def settle(self) -> None:
        """Wait until every diagnostic the inverse node published has arrived."""
        assert self.wait(lambda: len(self.diagnostics) == self.node.stats.diagnostics), self.diagnostics

    def send_field(self) -> None:
        self.field.publish(field_msg())

    def wait_diagnostics(self, count: int) -> DiagnosticStatus:
        assert self.wait(lambda: len(self.diagnostics) >= count), self.diagnostics
        return self.diagnostics[count - 1]


@pytest.fixture
def loop(executor, make_node, spin_until) -> Loop:
    rig = Loop(executor, make_node, spin_until)
    rig.send_field()
    assert rig.wait(lambda: rig.node.has_field)
    return rig


def _tip(msg: PoseStamped) -> np.ndarray:
    return conversions.pose_arrays(msg)[0][0]


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_loop_closes_through_the_model_node(loop: Loop, model: DeflectionModel) -> None:
    """A target in, a command out; the real model node's tip lands on the target (cold, then warm)."""
    first = model.solve({"distal_axial": 0.08, "proximal_axial": 0.03, "distal_side_y": 0.05}, FIELD).tip_position
    targets = [first, first + np.array([0.0007, -0.0005, 0.0005])]  # the second ~1 mm away
    for k, target in enumerate(targets, start=1):
        loop.targets.publish(target_msg(10 + k, target))
        assert loop.wait(lambda k=k: len(loop.commands) >= k and len(loop.reached) >= k), loop.diagnostics
        command = loop.commands[-1]
        assert list(command.name) == list(model.coil_names)
        assert conversions.stamp_ns(command.header.stamp) == (10 + k) * 10**9
        assert np.all(np.abs(command.effort) <= model.max_currents)
        # The model node solves the command; its tip (stamped with the command's stamp) is on the target.
        assert loop.wait(
            lambda k=k: any(conversions.stamp_ns(t.header.stamp) == (10 + k) * 10**9 for t in loop.tips)
        ), loop.tips
        tip = _tip(loop.tips[-1])
        assert np.linalg.norm(tip - target) <= 1e-4, (k, np.linalg.norm(tip - target))
        # What the inverse node says the command gives is what the model node computes.
        np.testing.assert_allclose(_tip(loop.reached[-1]), tip, atol=1e-9)
        loop.settle()
        status = loop.diagnostics[-1]
        assert status.level == DiagnosticStatus.OK, status.message
        values = _values(status)
        assert values["status"] == "reached" and float(values["position_error"]) <= 1e-5
        assert int(values["iterations"]) >= 0 and float(values["solve_time"]) > 0.0


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("frame", "frame"),
        ("nan", "finite"),
        ("behind", "behind the clamp"),
    ],
)
def test_bad_target_gets_error_and_no_command(loop: Loop, model: DeflectionModel, case: str, match: str) -> None:
    good = model.solve({"distal_axial": 0.05}, FIELD).tip_position
    loop.targets.publish(target_msg(1, good))
    assert loop.wait(lambda: len(loop.commands) == 1)
    loop.settle()
    diagnostics = len(loop.diagnostics)
    bad = {
        "frame": target_msg(2, good, frame="world"),
        "nan": target_msg(2, (np.nan, 0.0, 0.1)),
        "behind": target_msg(2, (0.01, 0.0, -0.02)),
    }[case]
    loop.targets.publish(bad)
    status = loop.wait_diagnostics(diagnostics + 1)
    assert status.level == DiagnosticStatus.ERROR
    assert match in status.message, status.message
    assert _values(status)["status"] == "rejected"
    # Nothing new is commanded, and the node keeps serving.
    for _ in range(20):
        loop.executor.spin_once(timeout_sec=0.01)
    assert len(loop.commands) == 1 and loop.node.stats.rejected == 1
    np.testing.assert_allclose(loop.node.last_command, loop.commands[0].effort)
    loop.targets.publish(target_msg(3, good + np.array([0.0, 0.0005, 0.0])))
    assert loop.wait(lambda: len(loop.commands) == 2)


def test_unreachable_target_warns_and_keeps_command(loop: Loop, model: DeflectionModel) -> None:
    good = model.solve({"distal_axial": 0.05}, FIELD).tip_position
    loop.targets.publish(target_msg(1, good))
    assert loop.wait(lambda: len(loop.commands) == 1)
    loop.settle()
    kept = loop.node.inverse.last_solution
    diagnostics = len(loop.diagnostics)
    loop.targets.publish(target_msg(2, (0.2, 0.0, 0.05)))  # beyond the catheter's length
    status = loop.wait_diagnostics(diagnostics + 1)
    assert status.level == DiagnosticStatus.WARN
    assert "out of reach" in status.message and _values(status)["status"] == "closest"
    assert len(loop.commands) == 1
    assert loop.node.inverse.last_solution is kept  # the warm state is the commanded equilibrium


def test_max_current_step_limits_the_command(executor, make_node, spin_until, model: DeflectionModel) -> None:
    step = 0.01
    loop = Loop(executor, make_node, spin_until, overrides={"max_current_step": step})
    loop.send_field()
    target = model.solve({"distal_axial": 0.08, "proximal_axial": 0.03, "distal_side_y": 0.05}, FIELD).tip_position
    loop.targets.publish(target_msg(1, target))
    assert loop.wait(lambda: len(loop.commands) == 1 and len(loop.reached) == 1)
    loop.settle()
    command = np.array(loop.commands[0].effort)
    assert np.max(np.abs(command)) <= step + 1e-12  # from 0 A
    status = loop.diagnostics[-1]
    assert _values(status)["limited"] == "True" and "limited" in status.message
    # The reached tip is that of the limited currents, as the model node computes it.
    expected = model.solve(command, FIELD).tip_position
    np.testing.assert_allclose(_tip(loop.reached[0]), expected, atol=1e-9)
    assert loop.wait(lambda: any(conversions.stamp_ns(t.header.stamp) == 10**9 for t in loop.tips))
    np.testing.assert_allclose(_tip(loop.tips[-1]), expected, atol=1e-9)


def test_field_in_another_frame_is_rejected(executor, make_node, spin_until) -> None:
    loop = Loop(executor, make_node, spin_until, with_model=False)
    loop.field.publish(field_msg(frame="world"))
    status = loop.wait_diagnostics(1)
    assert status.level == DiagnosticStatus.ERROR and "frame" in status.message
    loop.targets.publish(target_msg(1, (0.0, 0.0, 0.15)))
    for _ in range(20):
        executor.spin_once(timeout_sec=0.01)
    assert loop.commands == []  # no field yet: nothing solved


def test_burst_is_solved_for_the_newest_target(loop: Loop, model: DeflectionModel) -> None:
    base = model.solve({"distal_axial": 0.05, "distal_side_y": 0.05}, FIELD).tip_position
    targets = [base + np.array([0.0, 0.0002 * k, 0.0]) for k in range(6)]
    for k, target in enumerate(targets, start=1):
        loop.targets.publish(target_msg(k, target))
    assert loop.wait(lambda: loop.node.stats.targets == 6 and loop.node.pending == 0 and loop.commands)
    assert loop.wait(
        lambda: loop.reached and all(conversions.stamp_ns(m[-1].header.stamp) == 6 * 10**9
                                     for m in (loop.commands, loop.reached))
    )  # fmt: skip
    assert loop.node.stats.solves + loop.node.stats.coalesced == 6
    assert np.linalg.norm(_tip(loop.reached[-1]) - targets[-1]) <= 1e-4


def test_the_inverse_plans_within_the_thermal_budget_unless_told_not_to(make_node) -> None:
    """By default each coil's limit is what it can hold within the supervisor's 2 K budget;
    max_temperature_rise 0 gives the coils' own limits."""
    own = np.array([c.max_current for c in load_catheter(ROOT / "msg_config" / "prototype.yaml").coils])
    budget = make_node(InverseNode)
    assert np.all(budget.model.max_currents <= own) and np.any(budget.model.max_currents < own)
    plain = make_node(InverseNode, parameter_overrides=[Parameter("max_temperature_rise", value=0.0)])
    assert np.array_equal(plain.model.max_currents, own)


def test_params_file_matches_declared_defaults() -> None:
    """msg_config/inverse_node.yaml lists exactly the declared parameters, with their defaults."""
    data = yaml.safe_load((ROOT / "msg_config" / "inverse_node.yaml").read_text())
    params = data["catheter_inverse"]["ros__parameters"]
    assert set(params) == {name for name, *_ in PARAMETERS}
    for name, default, *_ in PARAMETERS:
        assert params[name] == default, name


def test_params_file_loads(make_node) -> None:
    node = make_node(
        InverseNode, cli_args=["--ros-args", "--params-file", str(ROOT / "msg_config" / "inverse_node.yaml")]
    )
    assert node.get_parameter("use_target_orientation").value is False
    assert node.get_parameter("max_current_step").value == 0.0
    assert node.get_name() == "catheter_inverse"
