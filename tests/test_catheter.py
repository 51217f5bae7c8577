"""Loading and validating catheter descriptions (issue 2, section 1)."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from magcath_ros.model import DeflectionModel, catheter_from_dict, load_catheter
from magcath_ros.model.catheter import catheter_to_dict
from magcath_ros.model.discretisation import node_arc_lengths

PROTOTYPE = Path(__file__).resolve().parent.parent / "msg_config" / "prototype.yaml"


@pytest.fixture(scope="module")
def prototype_dict() -> dict:
    return catheter_to_dict(load_catheter(PROTOTYPE))


def test_prototype_loads_with_the_papers_values() -> None:
    cat = load_catheter(PROTOTYPE)
    assert cat.tube.length == pytest.approx(0.158)
    assert cat.tube.youngs_modulus == pytest.approx(10.15e6)  # "10.15e6" is a float, not a string
    assert cat.tube.shear_modulus == pytest.approx(10.15e6 / (2 * 1.47))
    assert cat.tube.polar_moment == pytest.approx(2 * cat.tube.second_moment)
    assert len(cat.coil_sets) == 2
    assert all(len(s.coils) == 3 for s in cat.coil_sets)
    assert [c.turns for c in cat.coil_sets[1].coils] == [130, 30, 30]
    # Net weight per length: (1120 - 1000) kg/m^3 * wall area * g, along +z.
    wall = math.pi / 4 * (3.18e-3**2 - 1.98e-3**2)
    assert cat.distributed_load == pytest.approx([0.0, 0.0, 120.0 * wall * 9.81])


def test_round_trip_through_dict(prototype_dict: dict) -> None:
    assert catheter_from_dict(prototype_dict) == load_catheter(PROTOTYPE)


def test_a_non_unit_axis_is_normalised(prototype_dict: dict) -> None:
    d = copy.deepcopy(prototype_dict)
    d["coil_sets"][0]["coils"][0]["axis"] = [0.0, 0.0, 5.0]
    assert catheter_from_dict(d).coil_sets[0].coils[0].axis == (0.0, 0.0, 1.0)


def test_no_coil_sets_and_no_external_loads_are_allowed(prototype_dict: dict) -> None:
    d = copy.deepcopy(prototype_dict)
    d["coil_sets"] = []
    del d["external_loads"]
    cat = catheter_from_dict(d)
    assert cat.coil_names == ()
    assert cat.tip_force == (0.0, 0.0, 0.0)


def _edit(d: dict, path: tuple, value: object) -> dict:
    d = copy.deepcopy(d)
    target = d
    for key in path[:-1]:
        target = target[key]
    if value is _DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return d


_DELETE = object()

BAD = [
    (("catheter", "colour"), "red", r"catheter: unknown key"),
    (("catheter", "length"), _DELETE, r"catheter: missing key\(s\) \['length'\]"),
    (("surprise",), {}, r"top level: unknown key"),
    (("catheter", "length"), -0.1, r"catheter\.length: must be positive"),
    (("catheter", "length"), float("nan"), r"catheter\.length: must be finite"),
    (("catheter", "length"), "long", r"catheter\.length: expected a number"),
    (("catheter", "youngs_modulus"), 0.0, r"catheter\.youngs_modulus: must be positive"),
    (("catheter", "youngs_modulus"), float("inf"), r"catheter\.youngs_modulus: must be finite"),
    (("catheter", "outer_diameter"), 0.0, r"catheter\.outer_diameter: must be positive"),
    (("catheter", "inner_diameter"), 3.5e-3, r"catheter\.inner_diameter: must be below outer_diameter"),
    (("catheter", "poisson_ratio"), 0.5, r"catheter\.poisson_ratio: must lie in \(-1, 0\.5\)"),
    (("catheter", "poisson_ratio"), -1.0, r"catheter\.poisson_ratio: must lie in \(-1, 0\.5\)"),
    (("environment", "gravity"), [0.0, 9.81], r"environment\.gravity: expected a list of 3 numbers"),
    (("coil_sets", 0, "position"), 0.2, r"coil_sets\[0\]\.position: must lie in \[0, length"),
    (("coil_sets", 0, "position"), -0.01, r"coil_sets\[0\]\.position: must lie in \[0, length"),
    (("coil_sets", 1, "coils", 0, "name"), "proximal_axial", r"coil_sets\[1\]\.coils\[0\]\.name: duplicate coil name"),
    (("coil_sets", 0, "coils", 1, "axis"), [0.0, 0.0, 0.0], r"coil_sets\[0\]\.coils\[1\]\.axis: must not be the zero"),
    (("coil_sets", 0, "coils", 0, "max_current"), 0.0, r"coils\[0\]\.max_current: must be positive"),
    (("coil_sets", 0, "coils", 0, "turns"), -3, r"coils\[0\]\.turns: must be positive"),
    (("coil_sets", 0, "mass"), -1e-4, r"coil_sets\[0\]\.mass: must not be negative"),
    (("coil_sets", 0, "coils", 0, "wire"), "copper", r"coil_sets\[0\]\.coils\[0\]: unknown key"),
    (("external_loads", "tip_torque"), [0, 0, 0], r"external_loads: unknown key"),
    # Coil sections and rest curvature (issue 13).
    (("coil_sets", 0, "length"), 0.2, r"coil_sets\[0\]\.length: the section .* reaches past the clamp"),
    (("coil_sets", 0, "length"), -0.01, r"coil_sets\[0\]\.length: must not be negative"),
    (("coil_sets", 1, "length"), 0.07, r"coil_sets\[1\]\.length: section 'distal' .* overlaps coil set 'proximal'"),
    (("coil_sets", 0, "stiffness_factor"), 0.0, r"coil_sets\[0\]\.stiffness_factor: must be positive"),
    (("coil_sets", 0, "stiffness_factor"), "stiff", r"coil_sets\[0\]\.stiffness_factor: expected a number"),
    (("catheter", "rest_curvature"), [1.0, 2.0], r"catheter\.rest_curvature: expected 3 numbers"),
    (("catheter", "rest_curvature"), "bent", r"catheter\.rest_curvature: expected 3 numbers"),
    (
        ("catheter", "rest_curvature"),
        [{"from": 0.1, "to": 0.2, "curvature": [0, 1, 0]}],
        r"catheter\.rest_curvature\[0\]: must satisfy 0 <= from < to <= length",
    ),
    (
        ("catheter", "rest_curvature"),
        [{"from": 0.0, "to": 0.1, "curvature": [0, 1, 0]}, {"from": 0.05, "to": 0.15, "curvature": [0, 0, 1]}],
        r"catheter\.rest_curvature: pieces .* overlap",
    ),
    (
        ("catheter", "rest_curvature"),
        [{"from": 0.0, "to": 0.1, "kappa": [0, 1, 0]}],
        r"catheter\.rest_curvature\[0\]: unknown key",
    ),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD, ids=[m for _, _, m in BAD])
def test_validation_names_the_file_and_the_field(
    tmp_path: Path, prototype_dict: dict, path: tuple, value: object, message: str
) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(_edit(prototype_dict, path, value)))
    with pytest.raises(ValueError, match=message) as info:
        load_catheter(f)
    assert str(f) in str(info.value)


def test_unreadable_and_invalid_yaml(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot read"):
        load_catheter(tmp_path / "missing.yaml")
    f = tmp_path / "broken.yaml"
    f.write_text("catheter: [1, 2\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_catheter(f)


@pytest.mark.parametrize("segments", [4, 5, 8, 27, 100, 201])
def test_segment_boundaries_fall_on_every_coil_set_and_section_end(segments: int) -> None:
    cat = load_catheter(PROTOTYPE)
    assert all(s.length > 0.0 for s in cat.coil_sets)  # the prototype's sets are sections
    s = node_arc_lengths(cat, segments)
    assert len(s) == segments + 1
    assert s[0] == 0.0 and s[-1] == cat.tube.length
    assert np.all(np.diff(s) > 0)
    for coil_set in cat.coil_sets:
        assert coil_set.position in s  # exactly a node, not snapped
        assert coil_set.start in s


def test_segment_boundaries_fall_on_every_rest_curvature_piece(prototype_dict: dict) -> None:
    d = copy.deepcopy(prototype_dict)
    d["catheter"]["rest_curvature"] = [
        {"from": 0.0, "to": 0.031, "curvature": [0.0, 1.0, 0.0]},
        {"from": 0.05, "to": 0.0777, "curvature": [0.5, 0.0, 0.1]},
    ]
    cat = catheter_from_dict(d)
    s = node_arc_lengths(cat, 27)
    for x in (0.031, 0.05, 0.0777):
        assert np.any(s == x)
    model = DeflectionModel(cat, 27)
    inside = (s[:-1] >= 0.05) & (s[1:] <= 0.0777)
    np.testing.assert_allclose(model.rod.rest_angles[inside], np.diff(s)[inside, None] * [0.5, 0.0, 0.1])
    between = (s[:-1] >= 0.031) & (s[1:] <= 0.05)
    assert np.all(model.rod.rest_angles[between] == 0.0)  # straight between the pieces


def test_a_uniform_rest_curvature_and_its_round_trip(prototype_dict: dict) -> None:
    d = copy.deepcopy(prototype_dict)
    d["catheter"]["rest_curvature"] = [0.0, 0.6, 0.0]
    cat = catheter_from_dict(d)
    assert len(cat.rest_curvature) == 1
    piece = cat.rest_curvature[0]
    assert (piece.start, piece.end, piece.curvature) == (0.0, cat.tube.length, (0.0, 0.6, 0.0))
    assert catheter_from_dict(catheter_to_dict(cat)) == cat


def test_point_sets_and_no_curvature_are_the_default(prototype_dict: dict) -> None:
    """Files without the new keys describe point sets (the paper's model) on a straight tube."""
    d = copy.deepcopy(prototype_dict)
    for s in d["coil_sets"]:
        s.pop("length", None)
        s.pop("stiffness_factor", None)
    cat = catheter_from_dict(d)
    assert all(s.length == 0.0 and s.stiffness_factor == 1.0 for s in cat.coil_sets)
    assert cat.rest_curvature == ()
    assert set(node_arc_lengths(cat, 27)) >= {0.1, 0.158}
    assert len(node_arc_lengths(cat, 2)) == 3  # two intervals only


def test_too_few_segments_for_the_coil_sets_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="segments=1 is too few"):
        DeflectionModel(load_catheter(PROTOTYPE), segments=1)


@pytest.mark.parametrize("set_length", [0.0, 0.019])
def test_a_coil_set_moved_past_the_tip_in_code_is_a_clear_error(set_length: float) -> None:
    """The loader refuses a set past the tip; a catheter built in code is refused by the model,
    which would otherwise drop the torque of the part past the tip (a point set failed an
    internal assertion instead)."""
    catheter = load_catheter(PROTOTYPE)
    tip = catheter.tube.length
    distal = dataclasses.replace(catheter.coil_sets[-1], position=tip + 2e-3, length=set_length)
    moved = dataclasses.replace(catheter, coil_sets=(*catheter.coil_sets[:-1], distal))
    with pytest.raises(ValueError, match=r"coil set 'distal': \[.*\] m does not lie on the tube \[0, 0.158\] m"):
        DeflectionModel(moved, segments=27)
