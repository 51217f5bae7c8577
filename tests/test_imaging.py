"""The MR image model (magcath_ros.imaging): the slice geometry and the rendered images."""

from __future__ import annotations

import json

import numpy as np
import pytest

from magcath_ros.imaging.slices import (
    CORONAL,
    DEFAULT_SHAPE,
    SAGITTAL,
    Slice,
    slice_from_mapping,
    slices_from_mappings,
)


def test_the_default_coronal_slice_is_the_papers() -> None:
    assert CORONAL.pixel_spacing == (2.19e-3, 2.19e-3)
    assert CORONAL.thickness == 5e-3
    np.testing.assert_allclose(CORONAL.normal, [0.0, 1.0, 0.0], atol=1e-15)  # the x-z plane
    rows, cols, off = CORONAL.base_to_pixel([0.0, 0.0, 0.0])  # the clamp is in the image
    assert 0 <= rows < DEFAULT_SHAPE[0] and 0 <= cols < DEFAULT_SHAPE[1] and off == 0.0
    rows, cols, _ = CORONAL.base_to_pixel([0.0, 0.0, 0.158])  # so is the straight catheter's tip
    assert 0 <= rows < DEFAULT_SHAPE[0]


@pytest.mark.parametrize("plane", [CORONAL, SAGITTAL], ids=["coronal", "sagittal"])
def test_pixel_and_base_conversions_invert(plane: Slice) -> None:
    rng = np.random.default_rng(1)
    rows, cols = rng.uniform(-5, 130, size=(2, 20))
    points = plane.pixel_to_base(rows, cols)
    assert points.shape == (20, 3)
    back_rows, back_cols, off = plane.base_to_pixel(points + 0.003 * plane.normal)
    np.testing.assert_allclose(back_rows, rows, atol=1e-9)
    np.testing.assert_allclose(back_cols, cols, atol=1e-9)
    np.testing.assert_allclose(off, 0.003, atol=1e-12)
    np.testing.assert_allclose(plane.pixel_to_base(0, 0), plane.origin)


def test_a_slice_round_trips_through_its_json_mapping() -> None:
    text = json.dumps({"slices": [CORONAL.to_mapping(), SAGITTAL.to_mapping()]})
    assert slices_from_mappings(json.loads(text)["slices"]) == (CORONAL, SAGITTAL)


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"frame_id": ""}, "frame_id"),
        ({"origin": [0.0, 0.0]}, "origin"),
        ({"origin": [0.0, "a", 0.0]}, "origin"),
        ({"row_direction": [0.0, 0.0, 2.0]}, "row_direction"),
        ({"column_direction": [0.0, 0.0, 1.0]}, "column_direction"),
        ({"pixel_spacing": [2e-3, -1e-3]}, "pixel_spacing"),
        ({"thickness": float("nan")}, "thickness"),
        ({"thickness": 0.0}, "thickness"),
        ({"pixel": 1.0}, "pixel"),
    ],
)
def test_slice_parsing_names_the_bad_field(change: dict, named: str) -> None:
    mapping = {**CORONAL.to_mapping(), **change}
    with pytest.raises(ValueError, match=named) as caught:
        slice_from_mapping(mapping, "slices[1]")
    assert "slices[1]" in str(caught.value)


def test_a_missing_field_and_a_repeated_frame_id_are_named() -> None:
    mapping = CORONAL.to_mapping()
    del mapping["thickness"]
    with pytest.raises(ValueError, match=r"slices\[0\]: missing field\(s\) \['thickness'\]"):
        slices_from_mappings([mapping])
    with pytest.raises(ValueError, match=r"slices\[1\]: frame_id 'coronal'"):
        slices_from_mappings([CORONAL.to_mapping(), CORONAL.to_mapping()])
    with pytest.raises(ValueError, match="list of slice mappings"):
        slices_from_mappings(CORONAL.to_mapping())
