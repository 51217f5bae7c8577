"""Node ``catheter_feedback``: closed-loop tip control on the MRI-tracked tip.

Adapts :class:`magcath_ros.control.FeedbackController` (the model's inverse corrected by
a filtered estimate of the model's tip error) to ROS topics; no control logic here: that
is :mod:`magcath_ros.control.feedback`. The node owns its own model and inverse (the
open-loop inverse node, ``catheter_inverse``, is another node; run one of the two).

Subscribes (reliable, volatile, keep-last ``qos_depth``):
    ``catheter/target_tip`` (geometry_msgs/PoseStamped): the target tip (m) in the base
    frame; its orientation's z axis is the target direction of the tip axis only when
    ``use_target_orientation`` is true.
    ``magnetic_field`` (sensor_msgs/MagneticField): the field (T) in the base frame.
    ``catheter/measured_tip`` (geometry_msgs/PoseStamped): the tracked tip (m) in the
    base frame, stamped with the image time.
    ``catheter/measured_tip_cov`` (geometry_msgs/PoseWithCovarianceStamped) in its place
    when ``use_covariance`` is true: the tracker's tip with its covariance (the position
    block, m^2), which weighs the model-error update and the settle test per direction
    (:mod:`magcath_ros.control.model_error`, :mod:`magcath_ros.control.settling`).

Publishes:
    ``coil_currents_request`` (sensor_msgs/JointState, ``effort`` = A; reliable,
    transient-local, depth 1), to the coil supervisor, which alone commands the
    amplifiers: every rate-limited step (``max_current_rate``, A/s), stamped with the
    time it was commanded; for an out-of-reach target the currents of the closest tip
    found. Re-sent, stamped now, every ``command_refresh_period`` while held
    (:mod:`magcath_ros.nodes.refresh`), so that the supervisor's dead-man timeout means
    that this node is gone or stuck.
    ``catheter/target_tip_reached`` (geometry_msgs/PoseStamped, same QoS): the measured
    tip (stamped with its image time) of each measurement used: the tip as reached, not
    as predicted.
    ``diagnostics`` (diagnostic_msgs/DiagnosticArray; reliable, volatile), after every
    measurement, every change of status, every rejected input and once a second: the
    loop's ``status`` (settling, settled, not settling, out of reach, recovering, no
    measurement, failed, no target), ``measured_error`` (m, the last measured tip to the
    target), ``mean_measured_error`` (m, over the last ``settle_frames``),
    ``frames_since_target``, the model error estimate, the filter's gain and the counts
    of measurements used and ignored. OK while settling or settled, WARN for out of
    reach, not settling, recovering, no measurement or an ignored measurement (stale, a
    jump, another frame), ERROR when the inverse failed or an input was rejected.

Inputs are handed to the controller by their callbacks; a timer (``control_period``)
steps it and publishes what it commands. A rejected target or field (another frame,
not finite, a target at or behind the clamp) changes nothing: the loop goes on with
the last good one, and an ERROR diagnostic says why.

Run with ``magcath feedback``, ``feedback_node`` or ``python -m magcath_ros.nodes.feedback``,
parameters from ``--ros-args --params-file msg_config/feedback_node.yaml``;
``magcath bringup --sim`` (or ``--feedback``) starts it in place of the inverse node.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from sensor_msgs.msg import JointState, MagneticField
from threadpoolctl import threadpool_limits

from magcath_ros.control import FeedbackConfig, FeedbackController, LoopState, TipMeasurement, Verdict
from magcath_ros.control.mode import Mode
from magcath_ros.model import InverseSolver
from magcath_ros.model.dynamics import CatheterDynamics
from magcath_ros.names import FEEDBACK_NODE
from magcath_ros.nodes import conversions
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

NODE_NAME = FEEDBACK_NODE
DIAGNOSTIC_NAME = "catheter_feedback: closed loop on the measured tip"

_DOUBLE, _INTEGER = ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER
_STRING, _BOOL = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_BOOL
_DEFAULTS = FeedbackConfig()

#: The controller's settings as parameters (read-only); the defaults are the controller's.
LOOP_PARAMETERS: tuple[ParameterSpec, ...] = (
    ("max_current_rate", _DEFAULTS.max_current_rate, "A/s: the largest rate of change of any current", _DOUBLE),
    ("stale_after", _DEFAULTS.stale_after, "s: a measured tip older than this is ignored (above the latency)",
     _DOUBLE),
    ("max_jump", _DEFAULTS.max_jump, "m: a measured tip farther than this from the prediction is rejected",
     _DOUBLE),
    ("resync_after", _DEFAULTS.resync_after, "rejected jumps in a row before returning to rest to resynchronise",
     _INTEGER),
    ("tracking_noise", _DEFAULTS.tracking_noise, "m per axis: the tracking noise the filter assumes", _DOUBLE),
    ("model_error", _DEFAULTS.model_error, "m: typical size of the model error per axis", _DOUBLE),
    ("model_error_length", _DEFAULTS.model_error_length, "m: tip motion over which the model error changes by its size",
     _DOUBLE),
    ("model_error_drift", _DEFAULTS.model_error_drift, "m per frame: drift of the model error, tip still", _DOUBLE),
    ("max_gain", _DEFAULTS.max_gain, "the filter's largest gain, in (0, 1] (the stability margin)", _DOUBLE),
    ("max_offset", _DEFAULTS.max_offset, "m: the largest model error believed", _DOUBLE),
    ("settle_tolerance", _DEFAULTS.settle_tolerance, "m: the mean measured error of a settled loop", _DOUBLE),
    ("settle_frames", _DEFAULTS.settle_frames, "frames averaged for settled", _INTEGER),
    ("settle_timeout_frames", _DEFAULTS.settle_timeout_frames, "frames after a target before 'not settling'",
     _INTEGER),
    ("reference_weight", _DEFAULTS.reference_weight,
     "a correction's pull towards the target's inverse currents, relative to |J|", _DOUBLE),
    ("shaping", _DEFAULTS.shaping, "input shaping at the destination's modes: none, zv or zvd", _STRING),
    ("shaping_modes", _DEFAULTS.shaping_modes, "modes of the dynamic model at the destination to shape", _INTEGER),
    ("shape_moves", _DEFAULTS.shape_moves, "shape the ramp to a new target too, not only the corrections", _BOOL),
    ("settle_wait", _DEFAULTS.settle_wait, "s: an image this soon after a command moved the tip corrects nothing",
     _DOUBLE),
    ("settle_motion", _DEFAULTS.settle_motion, "m: the model's tip motion within settle_wait that counts as moving",
     _DOUBLE),
    ("observe_motion", _DEFAULTS.observe_motion, "compare each image with the dynamic model's moving tip", _BOOL),
    ("observe_step", _DEFAULTS.observe_step, "s: the moving tip's integration step, a fixed grid (the control "
     "period)", _DOUBLE),
    ("damp_modes", _DEFAULTS.damp_modes, "lowest modes damped through the currents by the dynamic model's "
     "velocities (needs observe_motion; 0: off)", _INTEGER),
    ("damp_ratio", _DEFAULTS.damp_ratio, "the damping ratio added to each of those modes", _DOUBLE),
    ("damp_current", _DEFAULTS.damp_current, "A: the largest current the damping adds to a coil's", _DOUBLE),
    ("calibrate_online", _DEFAULTS.calibrate_online, "refit E and a rest tip force to the tips measured at "
     "rest at each new target, and use that catheter", _BOOL),
    ("settle_swing", _DEFAULTS.settle_swing, "m: settled also needs the swing the dynamic model predicts within "
     "this (needs observe_motion; 0: off)", _DOUBLE),
    ("use_covariance", _DEFAULTS.use_covariance, "read measured_tip_cov_topic in place of measured_tip_topic and "
     "weigh each update and the settle test per direction by the tracker's covariance", _BOOL),
)  # fmt: skip

#: The feedback node's parameters (read-only): the shared model parameters, its topics and solver, the loop's.
PARAMETERS: tuple[ParameterSpec, ...] = (
    *MODEL_PARAMETERS,
    *COMMANDER_PARAMETERS,
    ("target_topic", "catheter/target_tip", "input geometry_msgs/PoseStamped (m)", _STRING),
    MAX_TARGET_AGE,
    ("measured_tip_topic", "catheter/measured_tip", "input geometry_msgs/PoseStamped: the tracked tip (m)", _STRING),
    ("measured_tip_cov_topic", "catheter/measured_tip_cov", "input geometry_msgs/PoseWithCovarianceStamped: the "
     "tracked tip (m) and its covariance (m^2), read in place of measured_tip_topic with use_covariance", _STRING),
    ("command_topic", "coil_currents_request", "output sensor_msgs/JointState (effort = A): to the supervisor",
     _STRING),
    ("command_refresh_period", 0.1, "s between two re-sends of the held command, stamped now, for the "
     "supervisor's dead-man timeout (0: never)", _DOUBLE),
    ("reached_topic", "catheter/target_tip_reached", "output geometry_msgs/PoseStamped: each measured tip used",
     _STRING),
    ("use_target_orientation", False, "use the target pose's z axis as the target direction of the tip axis", _BOOL),
    ("direction_weight", 0.01, "m/rad: weight of the tip axis error against the position error", _DOUBLE),
    ("tolerance", 1e-5, "m: position error at which the inverse counts a target as reached", _DOUBLE),
    ("direction_tolerance", 1e-3, "rad: the same for the tip axis", _DOUBLE),
    ("max_iterations", 60, "damped least squares steps allowed per full inverse", _INTEGER),
    ("control_period", 0.01, "s: period of the timer that steps the controller", _DOUBLE),
    ("model_max_iterations", 200, "Newton iterations allowed per forward solve", _INTEGER),
    *LOOP_PARAMETERS,
)  # fmt: skip

_LEVELS = {
    Mode.SETTLING.value: DiagnosticStatus.OK,
    Mode.SETTLED.value: DiagnosticStatus.OK,
    Mode.NO_TARGET.value: DiagnosticStatus.OK,
    Mode.NOT_SETTLING.value: DiagnosticStatus.WARN,
    Mode.OUT_OF_REACH.value: DiagnosticStatus.WARN,
    Mode.NO_MEASUREMENT.value: DiagnosticStatus.WARN,
    Mode.RECOVERING.value: DiagnosticStatus.WARN,
    Mode.FAILED.value: DiagnosticStatus.ERROR,
}
_DIAGNOSTICS_PERIOD_S = 1.0


@dataclass
class FeedbackStats:
    """Counters of the node's work (tests and benchmarks read them)."""

    targets: int = 0  # accepted target messages
    rejected: int = 0  # rejected targets and fields
    measurements: int = 0  # measured tips received (used or not)
    commands: int = 0
    diagnostics: int = 0


class FeedbackNode(Node):
    """Adapts :class:`magcath_ros.control.FeedbackController` to ROS topics (module docstring)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        declare_read_only(self, PARAMETERS)
        value = self._value
        self._base_frame = str(value("base_frame"))
        self._use_orientation = bool(value("use_target_orientation"))
        period = float(value("control_period"))
        if not (np.isfinite(period) and period > 0.0):
            raise ValueError(f"control_period must be > 0 s, not {period}")
        self._warn_throttle = ReasonThrottle(float(value("warn_throttle_period")))
        config = FeedbackConfig(
            feedback=True, base_frame=self._base_frame, **{name: value(name) for name, *_ in LOOP_PARAMETERS}
        )
        self.model = load_model(self, int(value("model_max_iterations")), float(value("max_temperature_rise")))
        inverse = InverseSolver(
            self.model, tolerance=float(value("tolerance")), direction_tolerance=float(value("direction_tolerance")),
            direction_weight=float(value("direction_weight")), max_iterations=int(value("max_iterations")),
        )  # fmt: skip
        dynamics = None
        if config.shaping != "none" or config.observe_motion:
            dynamics = CatheterDynamics(self.model)  # the catheter YAML's fluid
            # BLAS to one thread, in this process: the modes' eigenproblem at each destination is small
            # (6N), and on a shared 2-core machine a second BLAS thread only waits for a busy core (ten
            # times the single-threaded time, measured: docs/dynamics.md), holding up the executor.
            threadpool_limits(limits=1, user_api="blas")
        self.controller = FeedbackController(inverse, config, dynamics)
        self.stats = FeedbackStats()
        self._has_field = False
        self._status = ""
        self._last_diagnostics = -np.inf
        self._last_rejection = ""
        depth = int(value("qos_depth"))
        self.command_publisher = RefreshingPublisher(
            self, JointState, value("command_topic"), state_qos(), float(value("command_refresh_period"))
        )
        self.reached_publisher = self.create_publisher(PoseStamped, value("reached_topic"), state_qos())
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, value("diagnostics_topic"),
                                                           input_qos(depth))  # fmt: skip
        self._target_sub = TargetInput(self, value("target_topic"), self._on_target, depth,
                                       float(value("max_target_age")), self._on_stale_target)  # fmt: skip
        self._field_sub = self.create_subscription(MagneticField, value("field_topic"), self._on_field,
                                                   input_qos(depth))  # fmt: skip
        if config.use_covariance:
            self._measured_sub = self.create_subscription(
                PoseWithCovarianceStamped, value("measured_tip_cov_topic"), self._on_measured_cov, input_qos(depth)
            )
        else:
            self._measured_sub = self.create_subscription(
                PoseStamped, value("measured_tip_topic"), self._on_measured, input_qos(depth)
            )
        self._timer = self.create_timer(period, self._tick)
        self.get_logger().info(
            f"{len(self.model.coil_names)} coils, N={self.model.segments} ({self.model.scheme}), "
            f"catheter {self.model.catheter.source}, base frame {self._base_frame!r}, "
            f"closing the loop on {self._measured_sub.topic_name}"
            f"{' (weighed by its covariance)' if config.use_covariance else ''}, "
            f"max current rate {config.max_current_rate:g} A/s"
        )

    def _value(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds / 1e9

    # -- input callbacks: check, hand to the controller

    def _on_target(self, msg: PoseStamped) -> None:
        try:
            if msg.header.frame_id != self._base_frame:
                raise ValueError(
                    f"target in frame {msg.header.frame_id!r}, expected the base frame {self._base_frame!r}"
                )
            positions, rotations = conversions.pose_arrays(msg)
            direction = None
            if self._use_orientation:
                direction = rotations[0][:, 2]
                if not np.all(np.isfinite(direction)):
                    raise ValueError("target orientation is not a valid quaternion (use_target_orientation is true)")
            self.controller.set_target(positions[0], direction, self._now())
        except ValueError as exc:
            self._reject(self._target_sub.topic_name, exc, msg.header.stamp)
            return
        self.stats.targets += 1
        self.get_logger().info(f"new target {np.round(positions[0] * 1e3, 2).tolist()} mm: closing the loop")

    def _on_stale_target(self, msg: PoseStamped, age: float) -> None:
        self._reject(self._target_sub.topic_name, stale_error(age, self._target_sub.max_age), msg.header.stamp)

    def _on_field(self, msg: MagneticField) -> None:
        try:
            self.controller.set_field(conversions.field_vector(msg, self._base_frame))
        except ValueError as exc:
            self._reject(self._field_sub.topic_name, exc, msg.header.stamp)
            return
        self._has_field = True

    def _on_measured_cov(self, msg: PoseWithCovarianceStamped) -> None:
        """The tracker's tip with its covariance: the position block of the 6x6 (row-major) matrix."""
        pose = PoseStamped(header=msg.header, pose=msg.pose.pose)
        self._on_measured(pose, np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)[:3, :3])

    def _on_measured(self, msg: PoseStamped, covariance: np.ndarray | None = None) -> None:
        self.stats.measurements += 1
        positions, _ = conversions.pose_arrays(msg)
        stamp = conversions.stamp_ns(msg.header.stamp) / 1e9
        now = self._now()
        measurement = TipMeasurement(positions[0], stamp, msg.header.frame_id, covariance)
        verdict = self.controller.add_measurement(measurement, now)
        if verdict.accepted:
            self.reached_publisher.publish(msg)
        elif verdict.warn:
            self._last_rejection = f"{verdict.kind}: {verdict.message}"
            self._warn(verdict.kind, f"ignored a measured tip on {self._measured_sub.topic_name}: {verdict.message}")
        self._publish_diagnostics(self.controller.state(now), verdict)

    def _reject(self, topic: str, error: ValueError, stamp: Time) -> None:
        self.stats.rejected += 1
        self._last_rejection = f"{topic}: {error}"
        if self._warn_throttle.due(topic, reason_of(error)):  # throttled per kind of rejection
            self.get_logger().warning(f"rejected a message on {topic}: {error}; the loop keeps the last good one")
        self._publish_diagnostics(self.controller.state(self._now()), None, f"rejected input on {topic}: {error}")

    def _warn(self, kind: str, message: str) -> None:
        """A warning, at most one per ``warn_throttle_period`` of each kind."""
        if self._warn_throttle.due("measured tip", kind):
            self.get_logger().warning(message)

    # -- the timer

    def _tick(self) -> None:
        """Step the controller: publish its next command, and the status when it changes."""
        now = self._now()
        command = self.controller.step(now)
        if command is not None:
            msg = JointState(name=list(self.model.coil_names), effort=[float(c) for c in command])
            msg.header.stamp = conversions.time_msg(round(now * 1e9))
            msg.header.frame_id = self._base_frame
            self.command_publisher.publish(msg)
            self.stats.commands += 1
        state = self.controller.state(now)
        if state.status != self._status or now - self._last_diagnostics >= _DIAGNOSTICS_PERIOD_S:
            if state.status != self._status:
                self._log_status(state)
            self._publish_diagnostics(state, None)

    def _log_status(self, state: LoopState) -> None:
        self._status = state.status
        if _LEVELS[state.status] == DiagnosticStatus.OK:
            self.get_logger().info(f"{state.status}: {state.reason}")
        else:
            self._warn(state.status, f"{state.status}: {state.reason}")

    def _publish_diagnostics(self, state: LoopState, verdict: Verdict | None, rejection: str = "") -> None:
        level = _LEVELS[state.status]
        message = f"{state.status}: {state.reason}"
        if verdict is not None and verdict.warn:
            level = DiagnosticStatus.WARN if level == DiagnosticStatus.OK else level
            message = f"measured tip ignored ({verdict.kind}: {verdict.message}); {message}"
        if rejection:
            level, message = DiagnosticStatus.ERROR, f"{rejection}; {message}"
        result = self.controller.last_result
        values = {
            "status": state.status,
            "reason": state.reason,
            "measured_error": _metres(state.measured_error),
            "mean_measured_error": _metres(state.mean_error),
            "frames_since_target": str(state.frames_since_target),
            "model_error": " ".join(f"{v:.6e}" for v in state.offset),
            "gain": f"{state.gain:.3f}",
            "rate_limited": str(state.rate_limited),
            "at_current_limit": str(state.at_limit),
            "inverse_status": state.inverse_status,
            "iterations": str(result.iterations if result is not None else 0),
            "solve_time": f"{result.solve_time:.6f}" if result is not None else "nan",
            "commanded": " ".join(f"{c:.6f}" for c in state.commanded),
            "measurements": " ".join(f"{kind}={n}" for kind, n in sorted(state.counts.items())),
            "shaping": state.shaping,
            "damping": state.damping,
            "calibration": state.calibration,
            "rejected": str(self.stats.rejected),
            "last_rejection": self._last_rejection,
        }
        now = self._now()
        stamp = conversions.time_msg(round(now * 1e9))
        array = conversions.diagnostics(level, DIAGNOSTIC_NAME, message, self._base_frame, values, stamp)
        self.diagnostics_publisher.publish(array)
        self.stats.diagnostics += 1
        self._last_diagnostics = now

    # -- state for callers

    @property
    def state(self) -> LoopState:
        """The loop's state now."""
        return self.controller.state(self._now())

    @property
    def has_field(self) -> bool:
        """Whether a valid field has arrived (targets are solved only then)."""
        return self._has_field

    @property
    def last_command(self) -> np.ndarray | None:
        """The last commanded currents (A, coil order), ``None`` before the first command."""
        return self.controller.commanded if self.controller.commands else None


def _metres(value: Any) -> str:
    return "nan" if value is None else f"{float(value):.6e}"


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``magcath feedback`` takes only ROS arguments (``--ros-args --params-file F``)."""
    parser.epilog = node_help(NODE_NAME, PARAMETERS, "msg_config/feedback_node.yaml")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Spin the feedback node until Ctrl-C or shutdown."""
    del args
    return run_node("feedback", NODE_NAME, ros_args, lambda context: FeedbackNode(context=context))


def main() -> None:
    """Console script ``feedback_node``."""
    console_main("feedback_node", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
