"""What the model node and the inverse node share: the catheter-model
parameters, their declaration, and the QoS of inputs and of state outputs."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.resources import default_catheter_path

ParameterSpec = tuple[str, Any, str, int]  # (name, default, description, type)

#: Parameters of both nodes; all read-only (changing them needs a restart).
MODEL_PARAMETERS: tuple[ParameterSpec, ...] = (
    ("catheter_file", "", "catheter description YAML (empty: the installed prototype.yaml)",
     ParameterType.PARAMETER_STRING),
    ("segments", 27, "number of segments N of the discretised catheter", ParameterType.PARAMETER_INTEGER),
    ("scheme", "midpoint", "discretisation scheme: 'midpoint' or 'paper'", ParameterType.PARAMETER_STRING),
    ("base_frame", "catheter_base", "frame of the clamp: inputs must be in it, outputs use it",
     ParameterType.PARAMETER_STRING),
    ("field_topic", "magnetic_field", "input sensor_msgs/MagneticField (T)", ParameterType.PARAMETER_STRING),
    ("diagnostics_topic", "diagnostics", "output diagnostic_msgs/DiagnosticArray", ParameterType.PARAMETER_STRING),
    ("qos_depth", 10, "keep-last depth of the inputs and of diagnostics", ParameterType.PARAMETER_INTEGER),
    ("rtol", 1e-10, "forward solver residual tolerance, relative to the largest moment",
     ParameterType.PARAMETER_DOUBLE),
    ("warn_throttle_period", 1.0, "s between two warnings about rejected input", ParameterType.PARAMETER_DOUBLE),
)  # fmt: skip


def declare_read_only(node: Node, specs: tuple[ParameterSpec, ...]) -> None:
    """Declare each parameter with a descriptor (description, type, read-only)."""
    for name, default, description, kind in specs:
        node.declare_parameter(name, default, ParameterDescriptor(description=description, type=kind, read_only=True))


def load_model(node: Node, max_iterations: int) -> DeflectionModel:
    """The catheter model the node's parameters describe; ``ValueError`` naming a bad one."""
    value = node.get_parameter
    if value("qos_depth").value < 1:
        raise ValueError(f"qos_depth must be at least 1, not {value('qos_depth').value}")
    catheter_file = value("catheter_file").value or str(default_catheter_path())
    return DeflectionModel(
        load_catheter(catheter_file),
        int(value("segments").value),
        str(value("scheme").value),
        rtol=float(value("rtol").value),
        max_iterations=max_iterations,
    )


def input_qos(depth: int) -> QoSProfile:
    """Inputs: reliable, volatile, keep-last ``depth`` (every subset update arrives)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def state_qos() -> QoSProfile:
    """State outputs: reliable, transient-local, keep-last 1: the latest one is the state."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
