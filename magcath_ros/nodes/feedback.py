"""The inverse node's closed loop: its parameters and the adapter to :class:`~magcath_ros.control.FeedbackController`.

With the inverse node's parameter ``feedback`` true, :class:`FeedbackPort` takes over the
node's solving: it subscribes to the measured tip (``measured_tip_topic``,
geometry_msgs/PoseStamped in the base frame, stamped with the image time), hands each
one to the controller, steps the controller on the node's timer (``solve_period``) and
publishes what it commands. No control logic here: that is :mod:`magcath_ros.control.feedback`.

What changes on the node's outputs with feedback on:

* ``coil_currents_cmd`` carries every rate-limited step (``max_current_rate``, A/s),
  stamped with the time it was commanded; for an out-of-reach target the currents of the
  closest tip found are commanded (``publish_closest`` does not apply).
* ``catheter/target_tip_reached`` is the measured tip (stamped with its image time) of
  each measurement used: the tip as reached, not as predicted.
* ``diagnostics`` (after every measurement, every change of status, and once a second)
  carry the loop's ``status`` (settling, settled, not settling, out of reach, no
  measurement, failed, no target), ``measured_error`` (m, the last measured tip to the
  target), ``mean_measured_error`` (m, over the last ``settle_frames``),
  ``frames_since_target``, the model error estimate, the filter's gain and the
  counts of measurements used and ignored. OK while settling or settled, WARN for out
  of reach, not settling, no measurement or an ignored measurement (stale, a jump, another
  frame), ERROR when the inverse failed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterType
from sensor_msgs.msg import JointState

from magcath_ros.control import FeedbackConfig, FeedbackController, LoopState, TipMeasurement, Verdict
from magcath_ros.control import feedback as loop
from magcath_ros.nodes import conversions
from magcath_ros.nodes.common import ParameterSpec, ReasonThrottle, input_qos

if TYPE_CHECKING:
    from magcath_ros.nodes.inverse_node import InverseNode

_DOUBLE, _INTEGER = ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER
_DEFAULTS = FeedbackConfig()

#: The inverse node's feedback parameters (read-only); the defaults are the controller's.
FEEDBACK_PARAMETERS: tuple[ParameterSpec, ...] = (
    ("feedback", False, "close the loop on the measured tip (false: open loop, the model's currents)",
     ParameterType.PARAMETER_BOOL),
    ("measured_tip_topic", "catheter/measured_tip", "input geometry_msgs/PoseStamped: the tracked tip (m)",
     ParameterType.PARAMETER_STRING),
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
)  # fmt: skip

_CONFIG_FIELDS = ("max_current_rate", "stale_after", "max_jump", "resync_after", "tracking_noise", "model_error",
                  "model_error_length", "model_error_drift", "max_gain", "max_offset", "settle_tolerance",
                  "settle_frames", "settle_timeout_frames")  # fmt: skip

_LEVELS = {
    loop.SETTLING: DiagnosticStatus.OK,
    loop.SETTLED: DiagnosticStatus.OK,
    loop.NO_TARGET: DiagnosticStatus.OK,
    loop.NOT_SETTLING: DiagnosticStatus.WARN,
    loop.OUT_OF_REACH: DiagnosticStatus.WARN,
    loop.NO_MEASUREMENT: DiagnosticStatus.WARN,
    loop.RECOVERING: DiagnosticStatus.WARN,
    loop.FAILED: DiagnosticStatus.ERROR,
}
_DIAGNOSTICS_PERIOD_S = 1.0


def feedback_config(node: InverseNode, base_frame: str) -> FeedbackConfig:
    """The controller's settings from the node's parameters; ``ValueError`` naming a bad one."""
    values = {name: node.get_parameter(name).value for name in _CONFIG_FIELDS}
    return FeedbackConfig(feedback=True, base_frame=base_frame, **values)


class FeedbackPort:
    """Runs :class:`~magcath_ros.control.FeedbackController` for an inverse node (module docstring)."""

    def __init__(
        self,
        node: InverseNode,
        config: FeedbackConfig,
        *,
        diagnostic_name: str,
        qos_depth: int,
        warn_throttle: ReasonThrottle,
    ) -> None:
        self.node = node
        self.controller = FeedbackController(node.inverse, config)
        self._diagnostic_name = diagnostic_name
        self._warn_throttle = warn_throttle
        self._status = ""
        self._last_diagnostics = -np.inf
        self._last_rejection = ""
        self._subscription = node.create_subscription(
            PoseStamped, node.get_parameter("measured_tip_topic").value, self._on_measured, input_qos(qos_depth)
        )

    def _now(self) -> float:
        return self.node.get_clock().now().nanoseconds / 1e9

    # -- inputs, from the node's callbacks

    def set_target(self, position: np.ndarray, direction: np.ndarray | None) -> None:
        self.controller.set_target(position, direction, self._now())
        self.node.get_logger().info(f"new target {np.round(position * 1e3, 2).tolist()} mm: closing the loop")

    def set_field(self, field: np.ndarray) -> None:
        self.controller.set_field(field)

    def _on_measured(self, msg: PoseStamped) -> None:
        positions, _ = conversions.pose_arrays(msg)
        stamp = conversions.stamp_ns(msg.header.stamp) / 1e9
        now = self._now()
        verdict = self.controller.add_measurement(TipMeasurement(positions[0], stamp, msg.header.frame_id), now)
        if verdict.accepted:
            self.node.reached_publisher.publish(msg)
        elif verdict.warn:
            self._last_rejection = f"{verdict.kind}: {verdict.message}"
            self._warn(verdict.kind, f"ignored a measured tip on {self._subscription.topic_name}: {verdict.message}")
        self._publish_diagnostics(self.controller.state(now), verdict)

    def _warn(self, kind: str, message: str) -> None:
        """A warning, at most one per ``warn_throttle_period`` of each kind (the node's throttle)."""
        if self._warn_throttle.due("measured tip", kind):
            self.node.get_logger().warning(message)

    # -- the node's timer

    def tick(self) -> None:
        """Step the controller: publish its next command, and the status when it changes."""
        now = self._now()
        command = self.controller.step(now)
        if command is not None:
            msg = JointState(name=list(self.node.model.coil_names), effort=[float(c) for c in command])
            msg.header.stamp = conversions.time_msg(round(now * 1e9))
            msg.header.frame_id = self.controller.config.base_frame
            self.node.command_publisher.publish(msg)
            self.node.stats.commands += 1
        state = self.controller.state(now)
        if state.status != self._status or now - self._last_diagnostics >= _DIAGNOSTICS_PERIOD_S:
            if state.status != self._status:
                self._log_status(state)
            self._publish_diagnostics(state, None)

    def _log_status(self, state: LoopState) -> None:
        self._status = state.status
        logger = self.node.get_logger()
        if _LEVELS[state.status] == DiagnosticStatus.OK:
            logger.info(f"{state.status}: {state.reason}")
        else:
            self._warn(state.status, f"{state.status}: {state.reason}")

    def _publish_diagnostics(self, state: LoopState, verdict: Verdict | None) -> None:
        level = _LEVELS[state.status]
        message = f"{state.status}: {state.reason}"
        if verdict is not None and verdict.warn:
            level = DiagnosticStatus.WARN if level == DiagnosticStatus.OK else level
            message = f"measured tip ignored ({verdict.kind}: {verdict.message}); {message}"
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
            "last_rejection": self._last_rejection,
        }
        now = self._now()
        stamp = conversions.time_msg(round(now * 1e9))
        array = conversions.diagnostics(level, self._diagnostic_name, message, self.controller.config.base_frame,
                                        values, stamp)  # fmt: skip
        self.node.diagnostics_publisher.publish(array)
        self.node.stats.diagnostics += 1
        self._last_diagnostics = now

    @property
    def state(self) -> LoopState:
        return self.controller.state(self._now())

    @property
    def last_command(self) -> np.ndarray | None:
        """The last commanded currents (A, coil order), ``None`` before the first command."""
        return self.controller.commanded if self.controller.commands else None


def _metres(value: Any) -> str:
    return "nan" if value is None else f"{float(value):.6e}"
