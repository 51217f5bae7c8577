"""The MR image model (magcath_ros.imaging): the slice geometry and the rendered images."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from magcath_ros.imaging.render import render, scene_from_solution
from magcath_ros.imaging.slices import (
    CORONAL,
    DEFAULT_SHAPE,
    SAGITTAL,
    Slice,
    slice_from_mapping,
    slices_from_mappings,
)
from magcath_ros.model import DeflectionModel, Solution, load_catheter

CONFIG = Path(__file__).resolve().parent.parent / "msg_config"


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


# -- the rendered images -------------------------------------------------------------------

FIELD = (-3.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def as_built() -> DeflectionModel:
    return DeflectionModel(load_catheter(CONFIG / "prototype_as_built.yaml"), segments=100)


@pytest.fixture(scope="module")
def rest(as_built: DeflectionModel) -> Solution:
    solution = as_built.solve(np.zeros(len(as_built.coil_names)), FIELD)
    assert solution.converged
    return solution


def _held(model: DeflectionModel, rest: Solution, coil: str, current: float) -> Solution:
    """The rest shape with ``current`` in ``coil``: the image model alone, the shape held."""
    return dataclasses.replace(rest, currents=model.currents_vector({coil: current}))


def test_the_tube_displaces_its_volume_of_water(as_built: DeflectionModel, rest: Solution) -> None:
    """Partial volume: the signal lost at zero current is the volume of the tube (and the
    windings) inside the slab, the catheter lying in the plane (a straight tube at x=4 mm)."""
    image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(as_built, rest))
    lost = float(np.sum(1.0 - image)) * CORONAL.pixel_spacing[0] * CORONAL.pixel_spacing[1] * CORONAL.thickness
    catheter = as_built.catheter
    tube = math.pi * (catheter.tube.outer_diameter / 2) ** 2
    windings = sum(s.length for s in catheter.coil_sets)
    winding_area = math.pi * (4.45e-3 / 2) ** 2  # the axial coil's turn
    expected = tube * (catheter.tube.length - windings) + winding_area * windings
    # The round ends: a half ball at the clamp and at the tip, and where a winding meets the tube.
    r_tube, r_winding = catheter.tube.outer_diameter / 2, 4.45e-3 / 2
    half_ball = 2.0 / 3.0 * math.pi * r_winding**3
    expected += 2.0 / 3.0 * math.pi * r_tube**3 + half_ball + 3 * (half_ball - tube * r_winding)
    assert abs(np.max(np.abs(rest.positions[:, 1]))) < 1e-9
    assert lost == pytest.approx(expected, rel=0.03)


def test_voids_grow_with_the_current_as_the_dipole_model_says(as_built: DeflectionModel, rest: Solution) -> None:
    """The void of the distal axial coil (the shape held straight): its area grows with the
    current; where the void is large against the voxel, its size goes as I^(1/4) (the
    dipole's phase gradient, I / r^4, reaching the dephasing limit); at the full 0.2 A it is
    about 30 mm across."""
    clean = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(as_built, rest))
    sizes, widths = [], []
    for current in (0.025, 0.05, 0.1, 0.2):
        image = render(
            CORONAL, DEFAULT_SHAPE, scene_from_solution(as_built, _held(as_built, rest, "distal_axial", current))
        )
        lost = (clean - image) > 0.5
        _, columns = np.nonzero(lost)
        sizes.append(2.0 * math.sqrt(lost.sum() / math.pi) * CORONAL.pixel_spacing[0])
        widths.append((columns.max() - columns.min() + 1) * CORONAL.pixel_spacing[1])
    assert np.all(np.diff(sizes) > 0.0), sizes
    assert sizes[3] / sizes[2] == pytest.approx(2.0**0.25, rel=0.05), sizes
    assert 0.025 <= widths[3] <= 0.040, widths


def test_rician_noise_at_the_stated_snr(as_built: DeflectionModel, rest: Solution) -> None:
    scene = dataclasses.replace(scene_from_solution(as_built, rest), snr=20.0)
    image = render(CORONAL, DEFAULT_SHAPE, scene, np.random.default_rng(3))
    clean = render(CORONAL, DEFAULT_SHAPE, scene)
    assert image.dtype == np.float32 and image.shape == DEFAULT_SHAPE
    water = clean > 0.999
    assert water.sum() > 10000
    assert np.std(image[water] - clean[water]) == pytest.approx(1.0 / 20.0, rel=0.05)
    # Rician in a void: the magnitude of noise alone, of mean sigma sqrt(pi / 2).
    energised = scene_from_solution(as_built, _held(as_built, rest, "distal_axial", 0.2))
    void = render(CORONAL, DEFAULT_SHAPE, energised) < 0.01
    assert void.sum() > 50
    noisy = render(CORONAL, DEFAULT_SHAPE, dataclasses.replace(energised, snr=20.0), np.random.default_rng(4))
    assert np.mean(noisy[void]) == pytest.approx(math.sqrt(math.pi / 2.0) / 20.0, rel=0.15)


def test_the_default_integration_is_within_the_noise_of_a_finer_one(as_built: DeflectionModel, rest: Solution) -> None:
    """Twice the sub-boxes per axis change no pixel by as much as the noise of SNR 20."""
    scene = scene_from_solution(as_built, _held(as_built, rest, "distal_axial", 0.2))
    default = render(CORONAL, DEFAULT_SHAPE, scene)
    finer = render(CORONAL, DEFAULT_SHAPE, scene, fine_samples=(8, 8, 12), phase_step=0.75)
    assert float(np.max(np.abs(default - finer))) < 1.0 / 20.0
    assert float(np.sqrt(np.mean((default - finer) ** 2))) < 0.1 / 20.0
