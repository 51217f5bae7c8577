"""The slice plan of the nodes that know it (the scanner simulator, the tracker): the
``slices`` parameter, its YAML form and the ``mri/slice_plan`` topic.

ROS parameters hold no lists of mappings, so a plan of slices
(:class:`magcath_ros.imaging.slices.Slice`, SI, base frame) is, as parameters:

* ``slices`` (string array): the slices' frame_ids, in order;
* per slice ``slices.<frame_id>.origin`` (double[3], m: the centre of pixel (row 0,
  column 0)), ``.row_direction`` and ``.column_direction`` (double[3], unit vectors
  along increasing row and column index), ``.pixel_spacing`` (double[2], m: [row,
  column]) and ``.thickness`` (double, m).

A slice that the node has by default (the coronal slice) needs no per-slice
parameters; any other slice must be given all of them. In a node's YAML file the plan
is written as a list of mappings, as the issue and ``Slice.to_mapping`` write it::

    slices:
      - {frame_id: coronal, origin: [-0.13889, 0.0, 0.0], row_direction: [1.0, 0.0, 0.0], ...}

which rcl cannot read: :func:`run_node_with_slices` rewrites such a file's list into the
parameters above (a copy in a temporary directory; other files are passed as they
are), checking every slice on the way with a message naming the file, the slice and
the bad field. In-process, :func:`slice_overrides` gives the same parameters as
``parameter_overrides``.

On the wire the plan is ``mri/slice_plan`` (std_msgs/String, reliable, transient-local,
depth 1: :func:`plan_qos`), the JSON ``{"slices": [Slice.to_mapping(), ...]}``
(:func:`plan_message`, :func:`plan_from_text`). A plan changed during a run also
carries ``"from_ns"``: the acquisition time (ns, the images' stamps) from which its images
are of it (:func:`plan_update_from_text`); without it a plan holds at once. A request to
change the plan (``mri/slice_plan_request``, the slice follower's) is the same JSON.
"""

from __future__ import annotations

import json
import re
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.context import Context
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from std_msgs.msg import String

from magcath_ros.imaging.slices import CORONAL, Slice, slice_from_mapping, slices_from_mappings
from magcath_ros.nodes.common import ParameterSpec, latched_qos
from magcath_ros.nodes.process import run_node

SLICES = "slices"
_PARAMETERS_KEY = "ros__parameters"
_FRAME_ID = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")

#: The per-slice parameters: (field, type, description).
FIELDS: tuple[tuple[str, int, str], ...] = (
    ("origin", ParameterType.PARAMETER_DOUBLE_ARRAY, "m, base frame: the centre of pixel (row 0, column 0)"),
    ("row_direction", ParameterType.PARAMETER_DOUBLE_ARRAY, "unit vector, base frame: along increasing row index"),
    ("column_direction", ParameterType.PARAMETER_DOUBLE_ARRAY,
     "unit vector, base frame: along increasing column index"),
    ("pixel_spacing", ParameterType.PARAMETER_DOUBLE_ARRAY, "m: [row, column]"),
    ("thickness", ParameterType.PARAMETER_DOUBLE, "m: the slice's thickness"),
)  # fmt: skip
_TYPES = {ParameterType.PARAMETER_DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY,
          ParameterType.PARAMETER_DOUBLE: Parameter.Type.DOUBLE}  # fmt: skip

#: The ``slices`` parameter itself, for a node's parameter table (its ``--help``).
SLICES_SPEC: ParameterSpec = (
    SLICES,
    [CORONAL.frame_id],
    f"the slice plan: frame_ids, each with slices.<frame_id>.{', .'.join(f for f, *_ in FIELDS)} "
    f"(SI, base frame; {CORONAL.frame_id!r} has defaults; in YAML a list of mappings)",
    ParameterType.PARAMETER_STRING_ARRAY,
)


def check_frame_id(frame_id: Any, where: str) -> str:
    """A slice's frame_id, which names parameters: a letter, then letters, digits, ``_``."""
    if not isinstance(frame_id, str) or not _FRAME_ID.match(frame_id):
        raise ValueError(
            f"{where}: frame_id must be a name of letters, digits and '_' starting with a letter "
            f"(it names the parameters slices.<frame_id>.*), not {frame_id!r}"
        )
    return frame_id


def declare_slices(node: Node, defaults: Sequence[Slice] = (CORONAL,)) -> tuple[Slice, ...]:
    """Declare the per-slice parameters of the frame_ids in the node's ``slices``
    parameter (declared already, from :data:`SLICES_SPEC`) and return the plan.

    A slice of ``defaults`` takes its values from there unless overridden. ``ValueError``
    naming the parameter for a missing value or a bad one, and for a repeated frame_id.
    """
    known = {s.frame_id: s.to_mapping() for s in defaults}
    mappings = []
    for frame_id in node.get_parameter(SLICES).value:
        check_frame_id(frame_id, f"parameter {SLICES}")
        mapping: dict[str, Any] = {"frame_id": frame_id}
        for field, kind, description in FIELDS:
            name = f"{SLICES}.{frame_id}.{field}"
            descriptor = ParameterDescriptor(description=description, type=kind, read_only=True)
            default = known.get(frame_id, {}).get(field)
            node.declare_parameter(name, _TYPES[kind] if default is None else _typed(default, kind), descriptor)
            try:
                mapping[field] = node.get_parameter(name).value
            except ParameterUninitializedException:
                raise ValueError(
                    f"parameter {name} is not given: slice {frame_id!r} of {SLICES} needs "
                    f"{', '.join(f'{SLICES}.{frame_id}.{f}' for f, *_ in FIELDS)}"
                ) from None
        mappings.append(mapping)
    return slices_from_mappings(mappings, f"parameter {SLICES}")


def _typed(value: Any, kind: int) -> Any:
    """A YAML number or list of numbers as the parameter's double or double array."""
    if kind == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return [float(v) for v in value]
    return float(value)


def slice_parameters(slices: Sequence[Slice]) -> dict[str, Any]:
    """The parameters (name -> value) of a plan: ``slices`` and each ``slices.<id>.<field>``."""
    out: dict[str, Any] = {SLICES: [s.frame_id for s in slices]}
    for s in slices:
        check_frame_id(s.frame_id, f"slice {s.frame_id!r}")
        mapping = s.to_mapping()
        for field, kind, _ in FIELDS:
            out[f"{SLICES}.{s.frame_id}.{field}"] = _typed(mapping[field], kind)
    return out


def slice_overrides(slices: Sequence[Slice]) -> list[Parameter]:
    """The plan as ``parameter_overrides`` of a node built in-process."""
    return [Parameter(name, value=value) for name, value in slice_parameters(slices).items()]


# -- the YAML form: a list of mappings


def _expand_section(parameters: dict[str, Any], where: str) -> bool:
    """Replace a ``slices`` list of mappings by the parameters; whether there was one."""
    items = parameters.get(SLICES)
    if not isinstance(items, list) or not any(isinstance(item, Mapping) for item in items):
        return False
    plan = []
    for i, item in enumerate(items):
        here = f"{where}: {SLICES}[{i}]"
        if not isinstance(item, Mapping):
            raise ValueError(f"{here}: expected a mapping {{frame_id, {', '.join(f for f, *_ in FIELDS)}}}, "
                             f"not {item!r}")  # fmt: skip
        check_frame_id(item.get("frame_id"), here)
        plan.append(slice_from_mapping(item, f"{here} ({item['frame_id']})"))
    slices_from_mappings([s.to_mapping() for s in plan], f"{where}: {SLICES}")
    del parameters[SLICES]
    parameters.update(slice_parameters(plan))
    return True


def _expand_tree(node: Any, where: str) -> bool:
    if not isinstance(node, dict):
        return False
    changed = False
    for key, value in node.items():
        if key == _PARAMETERS_KEY and isinstance(value, dict):
            changed |= _expand_section(value, f"{where}{_PARAMETERS_KEY}")
        else:
            changed |= _expand_tree(value, f"{where}{key}: ")
    return changed


def expand_params_file(path: Path, directory: Path) -> Path:
    """``path`` itself, or (when it writes ``slices`` as a list of mappings) its copy in
    ``directory`` with the plan as parameters. ``ValueError`` naming the file, the slice
    and the bad field."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return path  # rcl reports it, in its words
    if not _expand_tree(data, f"--params-file {path}: "):
        return path
    copy = directory / f"{len(list(directory.iterdir()))}_{path.name}"
    copy.write_text(yaml.safe_dump(data, sort_keys=False))
    return copy


def expand_ros_args(ros_args: Sequence[str], directory: Path) -> list[str]:
    """``ros_args`` with every ``--params-file`` that writes the plan as a list of
    mappings replaced by its expanded copy in ``directory``."""
    out = list(ros_args)
    for i in range(len(out) - 1):
        if out[i] == "--params-file" and Path(out[i + 1]).is_file():
            out[i + 1] = str(expand_params_file(Path(out[i + 1]), directory))
    return out


def run_node_with_slices(
    command: str, node_name: str, ros_args: list[str], make_node: Callable[[Context], Node]
) -> int:
    """:func:`magcath_ros.nodes.process.run_node` on the expanded ``ros_args``; a bad
    slice in a params file is one line on stderr and exit code 1, as a bad parameter is."""
    with tempfile.TemporaryDirectory(prefix="magcath_slices_") as tmp:
        try:
            expanded = expand_ros_args(ros_args, Path(tmp))
        except ValueError as exc:
            print(f"magcath {command}: error: {exc}", file=sys.stderr)
            return 1
        return run_node(command, node_name, expanded, make_node)


# -- the wire: mri/slice_plan


def plan_qos() -> QoSProfile:
    """``mri/slice_plan``: reliable, transient-local, depth 1 (a late subscriber gets the plan)."""
    return latched_qos(1)


FROM_NS = "from_ns"


def plan_message(slices: Sequence[Slice], from_ns: int | None = None) -> String:
    """The plan as ``mri/slice_plan`` carries it; with ``from_ns``, for the images stamped
    at or after it (ns)."""
    data: dict[str, Any] = {"slices": [s.to_mapping() for s in slices]}
    if from_ns is not None:
        data[FROM_NS] = int(from_ns)
    return String(data=json.dumps(data))


def plan_from_text(text: str) -> tuple[Slice, ...]:
    """The slices of an ``mri/slice_plan`` message's data; ``ValueError`` naming what is wrong."""
    return plan_update_from_text(text)[0]


def plan_update_from_text(text: str) -> tuple[tuple[Slice, ...], int | None]:
    """The slices of an ``mri/slice_plan`` message's data and its ``from_ns`` (``None``:
    at once); ``ValueError`` naming what is wrong."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"slice plan is not JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("slices"), list):
        raise ValueError('slice plan must be a JSON object {"slices": [slice, ...]}')
    for i, item in enumerate(data["slices"]):
        check_frame_id(item.get("frame_id") if isinstance(item, dict) else None, f"slice plan: slices[{i}]")
    from_ns = data.get(FROM_NS)
    if from_ns is not None and (isinstance(from_ns, bool) or not isinstance(from_ns, int) or from_ns < 0):
        raise ValueError(f"slice plan: {FROM_NS} must be an integer time >= 0 (ns), not {from_ns!r}")
    return slices_from_mappings(data["slices"], "slice plan"), from_ns
