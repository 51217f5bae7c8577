"""Node ``catheter_inverse``: coil currents that put the catheter's tip on a target.

Adapts :class:`magcath_ros.model.InverseSolver` (damped least squares on the
forward model, Liu et al. 2017) to ROS topics; no solver logic here.

Subscribes:
    ``catheter/target_tip`` (geometry_msgs/PoseStamped): the target tip (m) in the base
    frame. Its orientation's z axis is the target direction of the tip axis only when
    the parameter ``use_target_orientation`` is true; otherwise it is ignored.
    ``magnetic_field`` (sensor_msgs/MagneticField): the field in tesla, in the base
    frame. A new field re-solves the last target.

Publishes (stamped with the target's stamp, frame = base frame):
    ``coil_currents_request`` (sensor_msgs/JointState): ``name`` = the coil names,
    ``effort`` = currents in amperes: the request to the coil supervisor
    (:mod:`magcath_ros.nodes.supervisor`), which alone commands the amplifiers on
    ``coil_currents_cmd``. Re-sent, stamped now, every ``command_refresh_period`` while held
    (:mod:`magcath_ros.nodes.refresh`): the supervisor's dead-man timeout then means that
    this node is gone. Reliable, transient-local, depth 1: the last good command is the
    state, and a late subscriber gets it.
    ``catheter/target_tip_reached`` (geometry_msgs/PoseStamped): the tip those currents
    give (a forward solve from the equilibrium of the last command, as the model node
    computes it). Same QoS.
    ``catheter/target_markers`` (visualization_msgs/MarkerArray): after every solve, the
    target and the tip the command reaches (or, uncommanded, the nearest tip found) as
    spheres coloured by status: green reached, orange closest, red failed
    (:class:`~magcath_ros.nodes.markers.TargetMarkers`); a DELETEALL when the node starts.
    Same QoS as the command.
    ``diagnostics`` (diagnostic_msgs/DiagnosticArray): status, position error,
    iterations, forward solves, solve time; OK reached, WARN closest (out of reach),
    ERROR failed or rejected input, with the reason. Reliable, volatile, keep-last.

Inputs (reliable, volatile, keep-last ``qos_depth``) are only stored by their
callbacks; a timer (``solve_period``) solves the newest pending target, so a burst
of targets is solved once (newest wins). Each solve warm-starts from the
equilibrium of the last command and uses the last command as the reference
currents, so a moving target gives smoothly moving currents.

Rejected input (a target in another frame, non-finite values, a target at or
behind the clamp, a field in another frame), a target out of reach (unless
``publish_closest``) and a failed solve publish no command: the last good command
stays, and an ERROR (WARN for out of reach) diagnostic says why.

``max_current_step`` (A, 0 = off) limits how much any current changes per command;
when it limits, the command and the reached tip are those of the limited currents.

This node is open loop: the model's currents. The closed loop on the measured tip is
another node, ``catheter_feedback`` (:mod:`magcath_ros.nodes.feedback`); run one of the two.

Run with ``magcath inverse-node``, ``inverse_node`` or
``python -m magcath_ros.nodes.inverse_node``, parameters from
``--ros-args --params-file msg_config/inverse_node.yaml``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from sensor_msgs.msg import JointState, MagneticField
from visualization_msgs.msg import MarkerArray

from magcath_ros.model import InverseResult, InverseSolver, Solution
from magcath_ros.names import INVERSE_NODE
from magcath_ros.nodes import conversions, markers
from magcath_ros.nodes.common import (
    COMMANDER_PARAMETERS,
    MODEL_PARAMETERS,
    ParameterSpec,
    ReasonThrottle,
    declare_read_only,
    input_qos,
    load_model,
    node_help,
    reason_of,
    state_qos,
)
from magcath_ros.nodes.process import console_main, run_node
from magcath_ros.nodes.refresh import RefreshingPublisher
from magcath_ros.nodes.target_input import MAX_TARGET_AGE, TargetInput, stale_error

NODE_NAME = INVERSE_NODE
DIAGNOSTIC_NAME = "catheter_inverse: damped least squares inverse"

#: The inverse node's parameters (read-only): the shared model parameters and its own.
PARAMETERS: tuple[ParameterSpec, ...] = (
    *MODEL_PARAMETERS,
    *COMMANDER_PARAMETERS,
    ("target_topic", "catheter/target_tip", "input geometry_msgs/PoseStamped (m)", ParameterType.PARAMETER_STRING),
    MAX_TARGET_AGE,
    ("command_topic", "coil_currents_request", "output sensor_msgs/JointState (effort = A): to the supervisor",
     ParameterType.PARAMETER_STRING),
    ("command_refresh_period", 0.1, "s between two re-sends of the held command, stamped now, for the "
     "supervisor's dead-man timeout (0: never)", ParameterType.PARAMETER_DOUBLE),
    ("reached_topic", "catheter/target_tip_reached", "output geometry_msgs/PoseStamped: the tip the command gives",
     ParameterType.PARAMETER_STRING),
    ("markers_topic", "catheter/target_markers", "output visualization_msgs/MarkerArray: target and reached tip",
     ParameterType.PARAMETER_STRING),
    ("use_target_orientation", False, "use the target pose's z axis as the target direction of the tip axis",
     ParameterType.PARAMETER_BOOL),
    ("direction_weight", 0.01, "m/rad: weight of the tip axis error against the position error",
     ParameterType.PARAMETER_DOUBLE),
    ("tolerance", 1e-5, "m: position error at which a target counts as reached", ParameterType.PARAMETER_DOUBLE),
    ("direction_tolerance", 1e-3, "rad: the same for the tip axis", ParameterType.PARAMETER_DOUBLE),
    ("max_iterations", 60, "damped least squares steps allowed per target", ParameterType.PARAMETER_INTEGER),
    ("max_current_step", 0.0, "A: largest change of any current per command (0: no limit)",
     ParameterType.PARAMETER_DOUBLE),
    ("publish_closest", False, "command the nearest reachable tip's currents for an unreachable target",
     ParameterType.PARAMETER_BOOL),
    ("solve_period", 0.01, "s: period of the timer that solves the newest pending target",
     ParameterType.PARAMETER_DOUBLE),
    ("model_max_iterations", 200, "Newton iterations allowed per forward solve", ParameterType.PARAMETER_INTEGER),
)  # fmt: skip

_LEVELS = {"reached": DiagnosticStatus.OK, "closest": DiagnosticStatus.WARN, "failed": DiagnosticStatus.ERROR}


@dataclass
class InverseStats:
    """Counters of the node's work (tests and benchmarks read them)."""

    targets: int = 0  # accepted target messages
    rejected: int = 0
    solves: int = 0
    coalesced: int = 0  # accepted targets that never got their own solve (a newer one won)
    commands: int = 0
    limited: int = 0  # commands cut by max_current_step
    not_commanded: int = 0  # solves that published no command (out of reach, failed)
    diagnostics: int = 0
    markers: int = 0  # target MarkerArrays published
    solve_seconds: float = 0.0


@dataclass(frozen=True)
class _Target:
    position: np.ndarray  # m, base frame
    direction: np.ndarray | None  # unit, base frame
    stamp: Time


class InverseNode(Node):
    """Adapts :class:`magcath_ros.model.InverseSolver` to ROS topics."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        declare_read_only(self, PARAMETERS)
        self._read_parameters()
        self.model = load_model(
            self, int(self._value("model_max_iterations")), float(self._value("max_temperature_rise"))
        )
        self.inverse = InverseSolver(
            self.model, tolerance=self._tolerance, direction_tolerance=self._direction_tolerance,
            direction_weight=self._direction_weight, max_iterations=self._max_iterations,
        )  # fmt: skip
        self.stats = InverseStats()
        self._init_state()
        self._create_interfaces()
        self.get_logger().info(
            f"{len(self.model.coil_names)} coils, N={self.model.segments} ({self.model.scheme}), "
            f"catheter {self.model.catheter.source}, base frame {self._base_frame!r}, "
            f"target orientation {'used' if self._use_orientation else 'ignored'}, "
            f"max current step {self._max_step or 'off'}"
        )

    # -- setup

    def _read_parameters(self) -> None:
        value = self._value
        self._base_frame = str(value("base_frame"))
        self._qos_depth = int(value("qos_depth"))
        self._use_orientation = bool(value("use_target_orientation"))
        self._direction_weight = float(value("direction_weight"))
        self._tolerance = float(value("tolerance"))
        self._direction_tolerance = float(value("direction_tolerance"))
        self._max_iterations = int(value("max_iterations"))
        self._max_step = float(value("max_current_step"))
        if not (np.isfinite(self._max_step) and self._max_step >= 0.0):
            raise ValueError(f"max_current_step must be >= 0 A (0: off), not {self._max_step}")
        self._publish_closest = bool(value("publish_closest"))
        self._solve_period = float(value("solve_period"))
        if not (np.isfinite(self._solve_period) and self._solve_period > 0.0):
            raise ValueError(f"solve_period must be > 0 s, not {self._solve_period}")
        self._warn_throttle = ReasonThrottle(float(value("warn_throttle_period")))

    def _value(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _init_state(self) -> None:
        self._field: np.ndarray | None = None
        self._target: _Target | None = None  # the newest accepted target
        self._pending = 0  # accepted inputs since the last solve
        # The last command (A): what the model node commanded by us holds (0 A before any).
        self._command = np.zeros(len(self.model.coil_names))
        self._commanded = False
        self._last_result: InverseResult | None = None
        self._last_rejection = ""

    def _create_interfaces(self) -> None:
        depth = self._qos_depth
        self.command_publisher = RefreshingPublisher(
            self, JointState, self._value("command_topic"), state_qos(), float(self._value("command_refresh_period"))
        )
        self.reached_publisher = self.create_publisher(PoseStamped, self._value("reached_topic"), state_qos())
        self.markers_publisher = self.create_publisher(MarkerArray, self._value("markers_topic"), state_qos())
        self._markers = markers.TargetMarkers(self._base_frame)
        self.markers_publisher.publish(markers.delete_all(self._base_frame, self.get_clock().now().to_msg()))
        self.diagnostics_publisher = self.create_publisher(
            DiagnosticArray, self._value("diagnostics_topic"), input_qos(depth)
        )
        self._target_sub = TargetInput(self, self._value("target_topic"), self._on_target, depth,
                                       float(self._value("max_target_age")), self._on_stale_target)  # fmt: skip
        self._field_sub = self.create_subscription(
            MagneticField, self._value("field_topic"), self._on_field, input_qos(depth)
        )
        self._solve_timer = self.create_timer(self._solve_period, self._process_pending)

    # -- input callbacks: check, store, mark pending

    def _on_target(self, msg: PoseStamped) -> None:
        try:
            target = self._target_of(msg)
        except ValueError as exc:
            self._reject(self._target_sub.topic_name, exc, msg.header.stamp)
            return
        self._target = target
        self.stats.targets += 1
        self._pending += 1

    def _on_stale_target(self, msg: PoseStamped, age: float) -> None:
        self._reject(self._target_sub.topic_name, stale_error(age, self._target_sub.max_age), msg.header.stamp)

    def _target_of(self, msg: PoseStamped) -> _Target:
        """The target of a PoseStamped, or ``ValueError`` saying what is wrong with it."""
        if msg.header.frame_id != self._base_frame:
            raise ValueError(f"target in frame {msg.header.frame_id!r}, expected the base frame {self._base_frame!r}")
        positions, rotations = conversions.pose_arrays(msg)
        direction = None
        if self._use_orientation:
            direction = rotations[0][:, 2]
            if not np.all(np.isfinite(direction)):
                raise ValueError("target orientation is not a valid quaternion (use_target_orientation is true)")
        position, direction = self.inverse.check_target(positions[0], direction)
        return _Target(position, direction, msg.header.stamp)

    def _on_field(self, msg: MagneticField) -> None:
        try:
            field = conversions.field_vector(msg, self._base_frame)
        except ValueError as exc:
            self._reject(self._field_sub.topic_name, exc, msg.header.stamp)
            return
        changed = self._field is None or not np.array_equal(field, self._field)
        self._field = field
        if changed and self._target is not None:
            self._pending += 1  # the same target in another field: solve it again

    def _reject(self, topic: str, error: ValueError, stamp: Time) -> None:
        self.stats.rejected += 1
        self._last_rejection = f"{topic}: {error}"
        if self._warn_throttle.due(topic, reason_of(error)):  # throttled per kind of rejection
            self.get_logger().warning(f"rejected a message on {topic}: {error}; the last good command stays")
        self._publish_diagnostics(DiagnosticStatus.ERROR, f"rejected input on {topic}: {error}", stamp, None)

    # -- solving, from the timer

    def _process_pending(self) -> None:
        if not self._pending or self._target is None or self._field is None:
            return  # nothing new, or no target / field yet
        self.stats.coalesced += self._pending - 1
        self._pending = 0
        target, field = self._target, self._field
        initial = self._command if self._commanded else None
        try:
            # The warm state stays the equilibrium of what is commanded: committed below if the result is.
            result = self.inverse.solve(target.position, field, target.direction, initial=initial, commit=False)
        except Exception as exc:  # the solver raises only for bad input, checked above; keep serving
            self.get_logger().error(f"the inverse raised for target {target.position.tolist()} m: {exc!r}")
            self._publish_diagnostics(DiagnosticStatus.ERROR, f"inverse raised: {exc!r}", target.stamp, None)
            self._publish_markers(target, None, "failed", "the inverse raised")
            return
        self.stats.solves += 1
        self.stats.solve_seconds += result.solve_time
        self._last_result = result
        level = _LEVELS[result.status]
        if result.status == "failed" or (result.status == "closest" and not self._publish_closest):
            # The last good command stays, and so does the equilibrium it gives (not committed).
            self.stats.not_commanded += 1
            what = "solve failed" if result.status == "failed" else "target out of reach"
            message = (
                f"{what}, last command kept: {result.reason}; nearest tip {result.position_error * 1e3:.3f} mm away"
            )
            if self._warn_throttle.due(result.status):
                self.get_logger().warning(f"target {target.position.tolist()} m: {message}")
            self._publish_diagnostics(level, message, target.stamp, result)
            nearest = result.tip_position if result.status == "closest" else None
            self._publish_markers(target, nearest, result.status, f"{what}, {result.position_error * 1e3:.3f} mm")
            return
        currents, solution, limited = self._limited(result, field)
        if solution is None:
            self.stats.not_commanded += 1
            message = "the forward model did not converge for the rate-limited currents; last command kept"
            self._publish_diagnostics(DiagnosticStatus.ERROR, message, target.stamp, result)
            self._publish_markers(target, None, "failed", "rate-limited currents did not converge")
            return
        self._publish_command(currents, solution, target.stamp)
        error = float(np.linalg.norm(solution.tip_position - target.position))
        if limited:
            message = (
                f"{result.status}; currents limited to {self._max_step:g} A per command, {error * 1e3:.3f} mm to go"
            )
        elif result.status == "reached":
            message = "reached"
        else:
            message = result.reason
        if result.status == "closest" and self._warn_throttle.due(result.status):
            self.get_logger().warning(
                f"target {target.position.tolist()} m out of reach: commanding the closest tip, {error * 1e3:.3f} mm "
                f"away ({result.reason})"
            )
        self._publish_diagnostics(level, message, target.stamp, result, limited=limited, error=error)
        note = f"{error * 1e3:.3f} mm" + (", currents rate-limited" if limited else "")
        self._publish_markers(target, solution.tip_position, result.status, note)

    def _limited(self, result: InverseResult, field: np.ndarray) -> tuple[np.ndarray, Solution | None, bool]:
        """The currents to command, their solution and whether ``max_current_step`` cut them;
        the inverse's warm state becomes the equilibrium of what is commanded."""
        currents = result.current_vector
        step = np.clip(currents - self._command, -self._max_step, self._max_step)
        if self._max_step <= 0.0 or np.array_equal(step, currents - self._command):
            self.inverse.commit(result)
            return currents, result.solution, False
        self.stats.limited += 1
        limited = np.clip(self._command + step, -self.model.max_currents, self.model.max_currents)
        # The tip of the limited currents, from the equilibrium of the last command (apply commits it).
        solution = self.inverse.apply(limited, field)
        return limited, solution if solution.converged else None, True

    # -- publishing

    def _publish_command(self, currents: np.ndarray, solution: Solution, stamp: Time) -> None:
        msg = JointState(name=list(self.model.coil_names), effort=[float(c) for c in currents])
        msg.header.stamp = stamp
        msg.header.frame_id = self._base_frame
        self.command_publisher.publish(msg)
        self.reached_publisher.publish(
            conversions.pose_stamped(solution.tip_position, solution.tip_rotation, self._base_frame, stamp)
        )
        self._command = np.array(currents, dtype=float)
        self._commanded = True
        self.stats.commands += 1

    def _publish_markers(self, target: _Target, reached: np.ndarray | None, status: str, note: str) -> None:
        msg = self._markers.fill(target.position, reached, status, target.stamp, note)
        self.markers_publisher.publish(msg)  # serialised here: the buffer may be refilled afterwards
        self.stats.markers += 1

    def _publish_diagnostics(
        self,
        level: bytes,
        message: str,
        stamp: Time,
        result: InverseResult | None,
        limited: bool = False,
        error: float | None = None,
    ) -> None:
        values = {
            "status": result.status if result is not None else "rejected",
            "reason": result.reason if result is not None else message,
            "position_error": f"{(error if error is not None else result.position_error):.6e}"
            if result is not None
            else "nan",
            "direction_error": f"{result.direction_error:.6e}"
            if result is not None and result.direction_error is not None
            else "",
            "iterations": str(result.iterations if result is not None else 0),
            "forward_solves": str(result.forward_solves if result is not None else 0),
            "solve_time": f"{result.solve_time:.6f}" if result is not None else "nan",
            "limited": str(limited),
            "commanded": str(self._commanded),
            "rejected": str(self.stats.rejected),
            "last_rejection": self._last_rejection,
            "solves": str(self.stats.solves),
            "coalesced": str(self.stats.coalesced),
        }
        array = conversions.diagnostics(level, DIAGNOSTIC_NAME, message, self._base_frame, values, stamp)
        self.diagnostics_publisher.publish(array)
        self.stats.diagnostics += 1

    # -- state for callers

    @property
    def pending(self) -> int:
        """Accepted inputs not solved yet (0 once the node has caught up)."""
        return self._pending

    @property
    def has_field(self) -> bool:
        """Whether a valid field has arrived (targets are solved only then)."""
        return self._field is not None

    @property
    def last_command(self) -> np.ndarray | None:
        """The last commanded currents (A, coil order), ``None`` before the first command."""
        return self._command.copy() if self._commanded else None

    @property
    def last_result(self) -> InverseResult | None:
        return self._last_result


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``magcath inverse-node`` takes only ROS arguments (``--ros-args --params-file F``)."""
    parser.epilog = node_help(NODE_NAME, PARAMETERS, "msg_config/inverse_node.yaml")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Spin the inverse node until Ctrl-C or shutdown."""
    del args
    return run_node("inverse-node", NODE_NAME, ros_args, lambda context: InverseNode(context=context))


def main() -> None:
    """Console script ``inverse_node``."""
    console_main("inverse_node", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
