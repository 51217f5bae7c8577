"""The slice plan as ROS parameters, in YAML and on ``mri/slice_plan`` (magcath_ros.nodes.slice_parameters)."""

from __future__ import annotations

import json

import pytest
import rclpy
import yaml
from rclpy.node import Node

from magcath_ros.imaging.slices import CORONAL, SAGITTAL, centred_slice
from magcath_ros.nodes import slice_parameters
from magcath_ros.nodes.common import declare_read_only

OBLIQUE = centred_slice("oblique", (0.0, 0.0, 1.0), (0.6, 0.8, 0.0), pixel=(1.1e-3, 1.2e-3), thickness=3e-3)


def _plan_of(context, overrides=None, args=None):
    """The plan a node declares, given parameter overrides or ROS arguments."""
    if args is not None:
        context = rclpy.Context()
        rclpy.init(args=["probe", *args], context=context)
    node = Node("probe", context=context, parameter_overrides=overrides or [])
    try:
        declare_read_only(node, (slice_parameters.SLICES_SPEC,))
        return slice_parameters.declare_slices(node)
    finally:
        node.destroy_node()
        if args is not None:
            rclpy.shutdown(context=context)


def test_the_default_plan_is_the_coronal_slice(ros_context):
    assert _plan_of(ros_context) == (CORONAL,)


def test_a_plan_of_three_slices_round_trips_through_the_parameters(ros_context):
    plan = (CORONAL, SAGITTAL, OBLIQUE)
    assert _plan_of(ros_context, slice_parameters.slice_overrides(plan)) == plan


def test_a_slice_without_defaults_must_be_given_every_field(ros_context):
    overrides = [o for o in slice_parameters.slice_overrides((SAGITTAL,)) if not o.name.endswith(".origin")]
    with pytest.raises(ValueError, match=r"slices\.sagittal\.origin is not given"):
        _plan_of(ros_context, overrides)


def test_a_bad_field_is_named(ros_context):
    overrides = slice_parameters.slice_overrides((OBLIQUE,))
    bad = [o if o.name != "slices.oblique.row_direction" else type(o)(o.name, value=[0.0, 0.0, 2.0]) for o in overrides]
    with pytest.raises(ValueError, match=r"'oblique'.*row_direction must be a unit vector"):
        _plan_of(ros_context, bad)


def test_a_frame_id_that_cannot_name_parameters_is_refused(ros_context):
    with pytest.raises(ValueError, match="frame_id must be a name of letters"):
        _plan_of(ros_context, [rclpy.parameter.Parameter("slices", value=["mri/coronal"])])


def _write_params(path, slices):
    path.write_text(yaml.safe_dump({"probe": {"ros__parameters": {"slices": slices}}}, sort_keys=False))
    return path


def test_the_yaml_list_of_mappings_becomes_the_parameters(tmp_path):
    mappings = [CORONAL.to_mapping(), {**OBLIQUE.to_mapping(), "thickness": 3e-3}]
    mappings[1]["origin"] = [0, 0, 0]  # integers in YAML are doubles of the plan
    source = _write_params(tmp_path / "probe.yaml", mappings)
    out = tmp_path / "expanded"
    out.mkdir()
    args = slice_parameters.expand_ros_args(["--ros-args", "--params-file", str(source)], out)
    assert args[2] != str(source)  # a copy, the file itself untouched
    assert yaml.safe_load(source.read_text())["probe"]["ros__parameters"]["slices"] == mappings
    plan = _plan_of(None, args=args)
    assert [s.frame_id for s in plan] == ["coronal", "oblique"]
    assert plan[0] == CORONAL and plan[1].origin == (0.0, 0.0, 0.0) and plan[1].pixel_spacing == (1.1e-3, 1.2e-3)


def test_a_file_without_a_list_of_mappings_is_passed_as_it_is(tmp_path):
    source = tmp_path / "plain.yaml"
    source.write_text(yaml.safe_dump({"probe": {"ros__parameters": {"slices": ["coronal"]}}}))
    args = slice_parameters.expand_ros_args(["--ros-args", "--params-file", str(source)], tmp_path)
    assert args[2] == str(source)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"thickness": -1.0}, r"slices\[1\] \(oblique\).*thickness must be > 0"),
        ({"pixel_spacing": [1e-3]}, r"slices\[1\] \(oblique\).*pixel_spacing must have 2"),
        ({"frame_id": "coronal"}, r"frame_id 'coronal' is used by an earlier slice"),
        ({"spacing": 1.0}, r"slices\[1\] \(oblique\).*unknown field"),
    ],
)
def test_a_bad_slice_in_yaml_names_the_file_the_slice_and_the_field(tmp_path, change, message):
    source = _write_params(tmp_path / "bad.yaml", [CORONAL.to_mapping(), {**OBLIQUE.to_mapping(), **change}])
    with pytest.raises(ValueError, match=message) as error:
        slice_parameters.expand_ros_args(["--ros-args", "--params-file", str(source)], tmp_path)
    assert str(source) in str(error.value)


def test_the_plan_on_the_wire_is_the_contract_json():
    msg = slice_parameters.plan_message((CORONAL, SAGITTAL))
    data = json.loads(msg.data)
    assert data == {"slices": [CORONAL.to_mapping(), SAGITTAL.to_mapping()]}
    assert slice_parameters.plan_from_text(msg.data) == (CORONAL, SAGITTAL)
    with pytest.raises(ValueError, match="not JSON"):
        slice_parameters.plan_from_text("{")
    with pytest.raises(ValueError, match=r"slice plan\[0\]: missing field"):
        slice_parameters.plan_from_text(json.dumps({"slices": [{"frame_id": "x"}]}))
