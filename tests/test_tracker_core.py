"""The tracker's core (magcath_ros.imaging.tracker) on rendered images of the as-built catheter."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from magcath_ros.imaging import tracker as tracker_module
from magcath_ros.imaging import uncertainty
from magcath_ros.imaging.render import render, scene_from_solution
from magcath_ros.imaging.shape_model import ParametricShape
from magcath_ros.imaging.slices import CORONAL, DEFAULT_SHAPE, SAGITTAL
from magcath_ros.imaging.tracker import Tracker, TrackerSettings
from magcath_ros.imaging.uncertainty import slab_variance
from magcath_ros.model import DeflectionModel, Solution, load_catheter
from magcath_ros.model.discretisation import layout_loads

CONFIG = Path(__file__).resolve().parent.parent / "msg_config"
FIELD = (-3.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def as_built() -> DeflectionModel:
    return DeflectionModel(load_catheter(CONFIG / "prototype_as_built.yaml"), segments=100)


@pytest.fixture(scope="module")
def nominal() -> DeflectionModel:
    return DeflectionModel(load_catheter(CONFIG / "prototype.yaml"), segments=27)


def _shape(model: DeflectionModel, level: float, rng: np.random.Generator) -> Solution:
    currents = np.zeros(6)
    currents[3] = level * rng.choice([-1.0, 1.0])  # the distal axial coil at the level
    currents[0] = rng.uniform(-level, level)
    currents[[1, 2, 4, 5]] = rng.uniform(-level / 4, level / 4, size=4)
    solution = model.solve(currents, FIELD)
    assert solution.converged
    return solution


@pytest.mark.parametrize("level", [0.0, 0.1, 0.2])
def test_the_tracker_finds_the_tip_within_the_target(
    as_built: DeflectionModel, nominal: DeflectionModel, level: float
) -> None:
    """At 2.19 mm and SNR 20, the tracked tip (nominal model) of the as-built catheter:
    each within 1 mm in the plane (the p95 target), their median within 0.5 mm; the
    out-of-plane sigma larger than the in-plane one (one slice)."""
    rng = np.random.default_rng(round(level * 1000))
    errors = []
    for _ in range(4):
        truth = _shape(as_built, level, rng)
        image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(as_built, truth), rng)
        result = Tracker(nominal, [CORONAL]).track({"coronal": image}, truth.currents, FIELD)
        assert result.ok, result.reason
        error = result.tip - truth.tip_position
        errors.append(math.hypot(error[0], error[2]))
        sigma = np.sqrt(np.diag(result.tip_covariance))
        assert sigma[1] > sigma[0] and sigma[1] > sigma[2]
        assert result.path.shape == (28, 3) and np.allclose(result.path[-1], result.tip)
        assert 0.0 < result.confidence <= 1.0 and math.isfinite(result.residual)
        expected_voids = 0 if level == 0.0 else 2
        assert len(result.features["coronal"]["voids"]) == expected_voids
    assert max(errors) <= 1.0e-3, errors
    assert float(np.median(errors)) <= 0.5e-3, errors


def test_the_tracker_keeps_the_catheters_parameters_from_image_to_image(
    as_built: DeflectionModel, nominal: DeflectionModel
) -> None:
    """A second image starts from the first's fit and gives the same tip, an image of
    zeros in between refused; after ``reset`` the fit from the prior's mean agrees."""
    rng = np.random.default_rng(9)
    truth = _shape(as_built, 0.1, rng)
    image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(as_built, truth), rng)
    tracker = Tracker(nominal, [CORONAL])
    first = tracker.track({"coronal": image}, truth.currents, FIELD)
    refused = tracker.track({"coronal": np.zeros(DEFAULT_SHAPE)}, truth.currents, FIELD)
    second = tracker.track({"coronal": image}, truth.currents, FIELD)
    assert first.ok and second.ok and not refused.ok
    assert np.linalg.norm(second.tip - first.tip) < 0.1e-3
    assert first.parameters["stiffness_scale"] != 1.0
    tracker.reset()
    third = tracker.track({"coronal": image}, truth.currents, FIELD)
    assert third.ok and np.linalg.norm(third.tip - first.tip) < 0.1e-3


def test_noise_alone_gives_no_measurement(nominal: DeflectionModel) -> None:
    rng = np.random.default_rng(5)
    noise = np.hypot(*rng.normal(0.0, 0.05, size=(2, *DEFAULT_SHAPE))).astype(np.float32)
    result = Tracker(nominal, [CORONAL]).track({"coronal": noise}, np.zeros(6), FIELD)
    assert not result.ok
    assert "noise alone" in result.reason and "SNR" in result.reason
    assert result.tip is None and result.tip_covariance is None


def test_water_without_a_catheter_gives_no_measurement(nominal: DeflectionModel) -> None:
    rng = np.random.default_rng(6)
    water = np.hypot(1.0 + rng.normal(0.0, 0.05, size=DEFAULT_SHAPE), rng.normal(0.0, 0.05, size=DEFAULT_SHAPE))
    result = Tracker(nominal, [CORONAL]).track({"coronal": water}, np.zeros(6), FIELD)
    assert not result.ok
    assert "nothing found" in result.reason
    assert result.tip is None


def test_an_image_of_an_unplanned_slice_is_refused_by_name(nominal: DeflectionModel) -> None:
    result = Tracker(nominal, [CORONAL]).track({"axial": np.ones(DEFAULT_SHAPE)}, np.zeros(6), FIELD)
    assert not result.ok and "'axial'" in result.reason and "coronal" in result.reason


def test_a_second_slice_narrows_the_out_of_plane_uncertainty(
    as_built: DeflectionModel, nominal: DeflectionModel
) -> None:
    """At rest the catheter lies in both the coronal and the sagittal slice: the sagittal
    one sees y as the coronal one sees x."""
    rng = np.random.default_rng(7)
    truth = as_built.solve(np.zeros(6), FIELD)
    scene = scene_from_solution(as_built, truth)
    images = {p.frame_id: render(p, DEFAULT_SHAPE, scene, rng) for p in (CORONAL, SAGITTAL)}
    one = Tracker(nominal, [CORONAL]).track({"coronal": images["coronal"]}, truth.currents, FIELD)
    two = Tracker(nominal, [CORONAL, SAGITTAL]).track(images, truth.currents, FIELD)
    assert one.ok and two.ok, (one.reason, two.reason)
    assert math.sqrt(two.tip_covariance[1, 1]) < 0.5 * math.sqrt(one.tip_covariance[1, 1])
    assert abs(two.tip[1] - truth.tip_position[1]) < 1e-3


def test_the_slab_bounds_the_out_of_plane_uncertainty(as_built: DeflectionModel, nominal: DeflectionModel) -> None:
    """One coronal slice that shows the tube to the tip: the tip is within half the slab
    and the tube's radius of the plane, the uniform bound's sigma h / sqrt(3); a tracker
    that took no notice of the slab would give the prior's several mm."""
    rng = np.random.default_rng(8)
    truth = as_built.solve(np.zeros(6), FIELD)
    image = {"coronal": render(CORONAL, DEFAULT_SHAPE, scene_from_solution(as_built, truth), rng)}
    bounded = Tracker(nominal, [CORONAL]).track(image, truth.currents, FIELD)
    unbounded = Tracker(nominal, [CORONAL], TrackerSettings(slab_pixels=10**6)).track(image, truth.currents, FIELD)
    assert bounded.ok and unbounded.ok
    half = CORONAL.thickness / 2.0 + nominal.catheter.tube.outer_diameter / 2.0
    assert math.sqrt(bounded.tip_covariance[1, 1]) <= half / math.sqrt(3.0)
    assert math.sqrt(unbounded.tip_covariance[1, 1]) > 2.0 * half / math.sqrt(3.0)
    assert np.allclose(bounded.tip, unbounded.tip)  # the bound narrows the covariance, not the estimate


def test_a_set_offset_moves_the_set_in_the_model() -> None:
    """The tracker's shape model with the as-built file's three departures (E x 1.2, a rest
    force of 0.3 mN in x, the proximal set 3 mm distal) is the as-built catheter: at N = 100
    its tip is within 0.02 mm of the as-built model's, on the nominal nodes. With the set's
    offset moving only its void, as before, the tips were 0.3-0.9 mm apart."""
    nominal_fine = DeflectionModel(load_catheter(CONFIG / "prototype.yaml"), segments=100)
    as_built_fine = DeflectionModel(load_catheter(CONFIG / "prototype_as_built.yaml"), segments=100)
    shape = ParametricShape(nominal_fine)
    departures = np.array([math.log(1.2), 3e-4, 0.0, 3e-3, 0.0])
    unmoved = departures * np.array([1.0, 1.0, 1.0, 0.0, 0.0])
    for currents in ([0.1, 0.02, -0.01, -0.15, 0.03, 0.0], [0.2, 0.0, 0.0, 0.0, 0.0, 0.0]):
        c = np.array(currents)
        truth = as_built_fine.solve(c, FIELD).tip_position
        moved = shape.solve(departures, c, np.array(FIELD), None).tip_position
        assert np.linalg.norm(moved - truth) < 0.02e-3
        assert np.linalg.norm(shape.solve(unmoved, c, np.array(FIELD), None).tip_position - truth) > 0.3e-3


def test_moved_sections_are_the_layout_of_the_moved_catheter() -> None:
    """The shape model's moved coil loads are the model's own layout of a catheter with the
    sets moved (one rule, :func:`~magcath_ros.model.discretisation.section_loads`), on the
    nominal nodes; an offset past the tip keeps the set at the tip."""
    catheter = load_catheter(CONFIG / "prototype.yaml")
    model = DeflectionModel(catheter, segments=27)
    shape = ParametricShape(model)
    for offsets in ((1.3e-3, -2.0e-3), (-4.0e-3, 5.0e-3)):
        length = catheter.tube.length
        sets = tuple(
            dataclasses.replace(s, position=min(length, s.position + o))
            for s, o in zip(catheter.coil_sets, offsets, strict=True)
        )
        layout = layout_loads(dataclasses.replace(catheter, coil_sets=sets), model.arc_lengths)
        rod = shape.variant(np.array([0.0, 0.0, 0.0, *offsets])).rod
        assert np.allclose(rod.segment_moment_per_ampere, layout.segment_moment_per_ampere, rtol=0.0, atol=1e-15)
        assert np.allclose(rod.segment_weight, layout.segment_weight, rtol=0.0, atol=1e-15)


def test_the_tracker_finds_a_coil_set_off_its_place(as_built: DeflectionModel, nominal: DeflectionModel) -> None:
    """The as-built catheter's proximal set sits 3 mm distal of its nominal place, the
    distal one where it should: the fitted offsets recover 3 mm and 0 (the median over
    shapes at 100 mA, each from a cold start)."""
    rng = np.random.default_rng(3)
    proximal, distal = [], []
    for _ in range(4):
        truth = _shape(as_built, 0.1, rng)
        image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(as_built, truth), rng)
        result = Tracker(nominal, [CORONAL]).track({"coronal": image}, truth.currents, FIELD)
        assert result.ok, result.reason
        proximal.append(result.parameters["set_offset_proximal"])
        distal.append(result.parameters["set_offset_distal"])
    assert abs(np.median(proximal) - 3e-3) < 0.5e-3, proximal
    assert abs(np.median(distal)) < 1e-3, distal


def test_parameters_carried_from_a_bad_image_do_not_lock_the_tracker_out(as_built: DeflectionModel) -> None:
    """The parameters carried from the last good image can put the model's shape beyond every
    gate: these are what an image taken during a fast swing left, with the currents and the
    followed slices of the images that came after it (bench/results/closed_loop_images.md, the
    damped images' row, target 8: 27 images refused "nothing found" in a row). The tracker fits
    them again from the prior instead of refusing (and refused them before)."""
    nominal = DeflectionModel(load_catheter(CONFIG / "prototype.yaml"), 27)
    currents = np.array([-69.0, 53.4, -169.1, -83.9, 131.0, -102.2]) * 1e-3
    truth = as_built.solve(currents, FIELD)
    coronal = dataclasses.replace(CORONAL, origin=(CORONAL.origin[0], -14.5e-3, CORONAL.origin[2]))
    sagittal = dataclasses.replace(SAGITTAL, origin=(58.5e-3, SAGITTAL.origin[1], SAGITTAL.origin[2]))
    rng = np.random.default_rng(8)
    scene = scene_from_solution(as_built, truth)
    images = {s.frame_id: render(s, DEFAULT_SHAPE, scene, rng) for s in (coronal, sagittal)}
    tracker = Tracker(nominal, [coronal, sagittal])
    tracker._z = np.array([0.18, -1.84, 1.61, 0.19, -0.35])  # the state the swing's image left
    result = tracker.track(images, currents, FIELD)
    assert result.ok, result.reason
    assert np.linalg.norm(result.tip - truth.tip_position) < 1e-3


def test_the_slab_variance_of_a_tube_that_runs_on_or_leaves() -> None:
    """The slab's bound at the most distal node the image shows: the uniform h^2 / 3 when
    the tube runs on in the slab, as far as the image can tell; when the estimate puts a
    node beyond it (past one node's grace) in the slab where the image shows no tube, the
    tube left the slab in between, and the offset at the seen node is near the bound on a
    side the image cannot tell: h^2 (1 + r + r^2) / 3 with r the ratio of the two nodes'
    sensitivities (h^2 when they grow alike)."""
    half = 3.5e-3
    normal = np.array([0.0, 1.0, 0.0])
    shapes = np.zeros((10, 3, 2))
    shapes[:, 1, 1] = np.arange(10) * 1e-3  # the offsets' sensitivity grows along the tube
    g = normal @ shapes[6]
    assert slab_variance(half, g, normal, shapes, np.arange(10), seen=9) == pytest.approx(half**2 / 3.0)
    assert slab_variance(half, g, normal, shapes, np.arange(8), seen=6) == pytest.approx(half**2 / 3.0)  # grace
    r = 6.0 / 8.0  # node 8 is the first beyond the grace
    leaving = slab_variance(half, g, normal, shapes, np.arange(10), seen=6)
    assert leaving == pytest.approx(half**2 * (1.0 + r + r * r) / 3.0)
    assert half**2 / 3.0 < leaving < half**2


def test_a_tube_that_leaves_the_slab_gets_the_leaving_variance(
    nominal: DeflectionModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """At rest with a rest force across the plane (0.5 mN in y, the prior's sigma) the tube
    leaves the coronal slab before the tip: the tracker takes the leaving variance there,
    and its 95 % interval of y holds the truth."""
    catheter = dataclasses.replace(load_catheter(CONFIG / "prototype.yaml"), tip_force=(0.0, 5e-4, 0.0))
    truth_model = DeflectionModel(catheter, segments=100)
    truth = truth_model.solve(np.zeros(6), FIELD)
    assert truth.converged and abs(truth.tip_position[1]) > 5e-3
    image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(truth_model, truth), np.random.default_rng(4))
    taken = []

    def spy(half, *args, **kwargs):
        taken.append((half, slab_variance(half, *args, **kwargs)))
        return taken[-1][1]

    monkeypatch.setattr(uncertainty, "slab_variance", spy)
    result = Tracker(nominal, [CORONAL]).track({"coronal": image}, truth.currents, FIELD)
    assert result.ok, result.reason
    assert taken and all(variance > 1.5 * half**2 / 3.0 for half, variance in taken), taken
    error_y = result.tip[1] - truth.tip_position[1]
    assert abs(error_y) <= 1.96 * math.sqrt(result.tip_covariance[1, 1])


def test_a_rest_force_out_of_the_plane_is_seen_by_the_sagittal_slice(
    as_built: DeflectionModel, nominal: DeflectionModel
) -> None:
    """A catheter bent 3 mm out of the coronal plane at rest: the sagittal slice's tube
    gives the tracker its y."""
    bent = DeflectionModel(
        dataclasses.replace(as_built.catheter, tip_force=(3e-4, 2e-4, 0.0)), segments=as_built.segments
    )
    truth = bent.solve(np.zeros(6), FIELD)
    assert 2e-3 < truth.tip_position[1] < 5e-3
    rng = np.random.default_rng(8)
    scene = scene_from_solution(bent, truth)
    images = {p.frame_id: render(p, DEFAULT_SHAPE, scene, rng) for p in (CORONAL, SAGITTAL)}
    result = Tracker(nominal, [CORONAL, SAGITTAL]).track(images, truth.currents, FIELD)
    assert result.ok, result.reason
    assert np.linalg.norm(result.tip - truth.tip_position) < 1e-3


def test_a_void_does_not_show_the_tube_in_the_slab(nominal: DeflectionModel) -> None:
    """A catheter with a rest force across the plane (0.8 mN in y) leaves the coronal slab
    before its energised distal coil set, whose void still shows: the dark pixels beside the
    void are its dephasing, not the tube, so the slab's bound must not be put at the tip.
    The 95 % interval of y holds the truth, which is centimetres out of the plane."""
    catheter = dataclasses.replace(load_catheter(CONFIG / "prototype.yaml"), tip_force=(0.0, 8e-4, 0.0))
    truth_model = DeflectionModel(catheter, segments=100)
    rng = np.random.default_rng(4)
    for currents in ([0.0, 0.0, 0.0, 0.1, 0.0, 0.0], [0.05, 0.0, 0.0, -0.1, 0.0, 0.0]):
        truth = truth_model.solve(currents, FIELD)
        assert truth.converged and abs(truth.tip_position[1]) > 5e-3  # well out of the 5 mm slab
        image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(truth_model, truth), rng)
        result = Tracker(nominal, [CORONAL]).track({"coronal": image}, truth.currents, FIELD)
        assert result.ok, result.reason
        error_y = result.tip[1] - truth.tip_position[1]
        assert abs(error_y) <= 1.96 * math.sqrt(result.tip_covariance[1, 1]), (error_y, result.tip_covariance[1, 1])


def test_a_tip_out_of_the_plane_widens_the_in_plane_region(nominal: DeflectionModel) -> None:
    """A rest force across the plane (0.8 mN in y) holds the tip 13 mm out of the coronal
    slice at rest: its projection is foreshortened whichever way it left, which the tip's
    linear sensitivity misses (chi^2 about 41 without the second-order part). The in-plane
    95 % region (chi^2, 2 degrees of freedom) holds the truth."""
    catheter = dataclasses.replace(load_catheter(CONFIG / "prototype.yaml"), tip_force=(0.0, 8e-4, 0.0))
    truth_model = DeflectionModel(catheter, segments=100)
    truth = truth_model.solve(np.zeros(6), FIELD)
    assert truth.converged and abs(truth.tip_position[1]) > 10e-3
    image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(truth_model, truth), np.random.default_rng(4))
    result = Tracker(nominal, [CORONAL]).track({"coronal": image}, truth.currents, FIELD)
    assert result.ok, result.reason
    error = (result.tip - truth.tip_position)[[0, 2]]
    covariance = result.tip_covariance[np.ix_([0, 2], [0, 2])]
    assert error @ np.linalg.solve(covariance, error) <= 5.991


@pytest.mark.parametrize(
    ("currents", "seed"),
    [([-0.053, 0.011, -0.011, -0.043, 0.0, 0.011], 1), ([0.073, -0.015, 0.015, 0.058, 0.0, 0.015], 5)],
)
def test_the_voids_pixels_find_the_tip_across_one_slice(nominal: DeflectionModel, currents, seed: int) -> None:
    """A catheter bent across the coronal plane at rest (a rest force of 0.4 mN along y) and by its
    side coils, in one coronal slice: the features' fit puts the tip on the wrong side, several
    millimetres off (one slice shows no sign of the offset); fitting the voids' pixels too finds it
    within 0.5 mm, and within 0.3 mm in the plane. Across the plane its covariance is the features'
    fit's, not narrower (the tracker's module docstring, step 5)."""
    bent = DeflectionModel(
        dataclasses.replace(load_catheter(CONFIG / "prototype_as_built.yaml"), tip_force=(3e-4, 4e-4, 0.0)),
        segments=100,
    )
    truth = bent.solve(currents, FIELD)
    assert truth.converged and truth.tip_position[1] > 2e-3
    image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(bent, truth), np.random.default_rng(seed))
    features, pixels = (
        Tracker(nominal, [CORONAL], TrackerSettings(void_pattern=on)).track({"coronal": image}, currents, FIELD)
        for on in (False, True)
    )
    assert features.ok and pixels.ok, (features.reason, pixels.reason)
    assert abs(features.tip[1] - truth.tip_position[1]) > 2e-3
    error = pixels.tip - truth.tip_position
    assert abs(error[1]) < 0.5e-3 and math.hypot(error[0], error[2]) < 0.3e-3, error
    assert pixels.tip_covariance[1, 1] >= features.tip_covariance[1, 1] * (1.0 - 1e-9)
    assert abs(error[1]) <= 1.96 * math.sqrt(pixels.tip_covariance[1, 1])
    assert pixels.features["coronal"]["void_pixels"] > 0 and "void_pixels" not in features.features["coronal"]


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"pixel_noise_scale": 0.0}, "pixel_noise_scale must be > 0"),
        ({"across_span": math.nan}, "across_span must be > 0"),
        ({"across_points": 0}, "across_points must be an integer >= 1"),
        ({"max_starts": 1.5}, "max_starts must be an integer >= 1"),
        ({"pixel_iterations": True}, "pixel_iterations must be an integer >= 1"),
    ],
)
def test_bad_pixel_settings_are_refused_by_name(settings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TrackerSettings(**settings)


def test_a_pixels_round_that_fails_leaves_the_features_fit(as_built: DeflectionModel, nominal: DeflectionModel) -> None:
    """No start of the voids' pixels' round solves: the image is tracked as without the pixels,
    not refused."""

    class Failing(Tracker):
        def _pixel_round(self, *args):
            raise tracker_module._Refusal("the model does not solve near the fitted shape")

    truth = _shape(as_built, 0.1, np.random.default_rng(3))
    image = render(CORONAL, DEFAULT_SHAPE, scene_from_solution(as_built, truth), np.random.default_rng(4))
    plain = Tracker(nominal, [CORONAL]).track({"coronal": image}, truth.currents, FIELD)
    failed = Failing(nominal, [CORONAL], TrackerSettings(void_pattern=True)).track(
        {"coronal": image}, truth.currents, FIELD
    )
    assert plain.ok and failed.ok, (plain.reason, failed.reason)
    np.testing.assert_array_equal(failed.tip, plain.tip)
    np.testing.assert_array_equal(failed.tip_covariance, plain.tip_covariance)
    assert "void_pixels" not in failed.features["coronal"]
