"""The online calibration (magcath_ros.control.online_calibration): E and a rest tip force refitted
to the tips the loop measured at rest, against the as-built catheter's own departures, and the
feedback that uses the calibrated catheter from the next target on."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from magcath_ros.control import FeedbackConfig, FeedbackController, ScannerConfig, ScannerSim, TargetStep
from magcath_ros.control.loop import run_loop
from magcath_ros.control.online_calibration import OnlineCalibration, calibrated
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter

ROOT = Path(__file__).resolve().parents[1]
FIELD = np.array([-3.0, 0.0, 0.0])
NOISE = 5e-4  # m per axis
#: Currents (A) within 70 % of the limits: five rest shapes across the workspace.
CURRENTS = (
    [0.05, 0.03, -0.04, 0.05, 0.03, -0.05],
    [-0.04, -0.05, 0.03, -0.05, 0.0, 0.04],
    [0.12, 0.0, 0.02, -0.08, 0.05, 0.0],
    [-0.1, 0.06, 0.0, 0.1, -0.04, 0.03],
    [0.0, -0.1, 0.08, 0.0, 0.1, -0.06],
)


@pytest.fixture(scope="module")
def nominal() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), 27)


@pytest.fixture(scope="module")
def as_built() -> DeflectionModel:
    """The as-built catheter at twice the resolution: E x 1.2, a rest tip force of 0.3 mN along x,
    and the proximal set 3 mm distal (which the calibration cannot express)."""
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), 54)


def test_the_calibration_recovers_the_as_built_modulus_and_rest_force(nominal, as_built) -> None:
    calibration = OnlineCalibration(nominal, NOISE)
    rng = np.random.default_rng(4)
    tips = []
    for currents in CURRENTS:
        tip = as_built.solve(np.array(currents), FIELD).tip_position
        tips.append(tip)
        for _ in range(10):  # ten settled images of noise 0.5 mm per axis
            calibration.add(np.array(currents), FIELD, tip + rng.normal(0.0, NOISE, 3))
        calibration.close()
    model = calibration.refit()
    assert model is not None and calibration.message.startswith("calibrated on 5 settled targets (50 images)")
    log_stiffness, force_x, force_y = calibration.theta
    assert math.exp(log_stiffness) == pytest.approx(1.2, abs=0.04)
    assert force_x == pytest.approx(3e-4, abs=6e-5) and force_y == pytest.approx(0.0, abs=6e-5)
    assert model.catheter.tube.youngs_modulus == pytest.approx(nominal.catheter.tube.youngs_modulus * 1.2, rel=0.04)
    pairs = list(zip(CURRENTS, tips, strict=True))
    before = [np.linalg.norm(nominal.solve(np.array(c), FIELD).tip_position - t) for c, t in pairs]
    after = [np.linalg.norm(model.solve(np.array(c), FIELD).tip_position - t) for c, t in pairs]
    # millimetres of model error cut to a fifth; the rest is mostly the proximal set's 3 mm, which theta
    # cannot express (the model-error filter's part)
    assert max(before) > 5e-3 and max(after) < 1.5e-3
    assert np.sqrt(np.mean(np.square(after))) < 0.2 * np.sqrt(np.mean(np.square(before)))
    assert calibration.refit() is None  # no new sample: no new fit


def test_a_direction_the_images_do_not_measure_does_not_pull_the_fit(nominal, as_built) -> None:
    """Tips whose y is a guess 3 mm off (one coronal slice), with the tracker's covariance saying so
    (sigma_y 10 mm), move the fit from the true tips' a fifth as much as the same guesses weighed
    as if y were measured, which pull the rest force's y by 0.3 mN and more."""
    guessed, true, isotropic = (OnlineCalibration(nominal, NOISE) for _ in range(3))
    covariance = np.diag([NOISE**2, 1e-4, NOISE**2])
    for currents in CURRENTS:
        tip = as_built.solve(np.array(currents), FIELD).tip_position
        guess = tip + np.array([0.0, 3e-3, 0.0])
        for _ in range(10):
            guessed.add(np.array(currents), FIELD, guess, covariance)
            true.add(np.array(currents), FIELD, tip, covariance)
            isotropic.add(np.array(currents), FIELD, guess)
        for calibration in (guessed, true, isotropic):
            calibration.close()
    assert all(c.refit() is not None for c in (guessed, true, isotropic))
    weighed_shift, isotropic_shift = np.abs(guessed.theta - true.theta), np.abs(isotropic.theta - true.theta)
    assert isotropic_shift[2] > 3e-4  # 0.3 mN of rest force in y from a guess
    assert np.all(weighed_shift[[0, 2]] < 0.25 * isotropic_shift[[0, 2]])  # E and force_y


def test_only_settled_images_in_one_field_make_a_sample(nominal) -> None:
    calibration = OnlineCalibration(nominal, NOISE)
    tip = nominal.solve(np.zeros(6), FIELD).tip_position
    calibration.close()  # a target never settled
    calibration.add(np.zeros(6), FIELD, tip)
    calibration.discard()  # it left settled: those images do not show it at rest
    calibration.close()
    calibration.add(np.zeros(6), FIELD, tip)
    calibration.add(np.zeros(6), 2.0 * FIELD, tip)  # the field changed at the target
    calibration.close()
    assert calibration.samples == [] and calibration.refit() is None
    assert calibration.message == "not calibrated: no settled target yet"


def test_a_fit_that_cannot_solve_keeps_the_last_catheter_and_says_why(nominal) -> None:
    calibration = OnlineCalibration(nominal, NOISE)
    tip = nominal.solve(np.zeros(6), FIELD).tip_position
    calibration.add(np.full(6, 0.2), np.array([-1e5, 3e4, 0.0]), tip)  # 100 kT: the model does not converge
    calibration.close()
    assert calibration.refit() is None and np.array_equal(calibration.theta, np.zeros(3))
    assert calibration.message.startswith("the calibration failed (the model under theta")
    assert "does not solve: iteration budget exhausted" in calibration.message
    assert calibration.message.endswith("the last catheter stays")


def test_calibrated_applies_the_parameters_to_the_catheter(nominal) -> None:
    catheter = calibrated(nominal.catheter, np.array([math.log(1.5), 1e-4, -2e-4]))
    assert catheter.tube.youngs_modulus == pytest.approx(1.5 * nominal.catheter.tube.youngs_modulus)
    assert catheter.tip_force == pytest.approx((1e-4, -2e-4, 0.0))
    assert catheter.coil_sets == nominal.catheter.coil_sets and catheter.fluid == nominal.catheter.fluid


def test_the_loop_uses_the_calibrated_catheter_from_the_next_target(nominal, as_built) -> None:
    """On the quasi-static simulator: with calibrate_online the controller's catheter becomes the
    fitted one, and at the last target its model error estimate is a fraction of the nominal's."""
    targets = [TargetStep(as_built.solve(np.array(c), FIELD).tip_position.copy(), 3.0) for c in CURRENTS]
    ends = {}
    for calibrate in (False, True):
        sim = ScannerSim(as_built, ScannerConfig(field=tuple(FIELD), seed=2))
        controller = FeedbackController(InverseSolver(nominal), FeedbackConfig(calibrate_online=calibrate))
        runs = run_loop(sim, controller, targets)
        assert all(run.final.status == "settled" for run in runs), [run.final.reason for run in runs]
        ends[calibrate] = controller
    plain, calibrated_loop = ends[False], ends[True]
    assert plain.model is nominal and plain.state(0.0).calibration == ""
    assert calibrated_loop.model is not nominal
    assert calibrated_loop.state(0.0).calibration.startswith("calibrated on 4 settled targets")
    E = calibrated_loop.model.catheter.tube.youngs_modulus / nominal.catheter.tube.youngs_modulus
    assert E == pytest.approx(1.2, abs=0.06)
    assert np.linalg.norm(calibrated_loop.filter.offset) < 0.5 * np.linalg.norm(plain.filter.offset)
    # the inverse, the predictions and the corrections all use the calibrated catheter
    assert calibrated_loop.planner.inverse.model is calibrated_loop.model
    assert calibrated_loop.history.model is calibrated_loop.model
    assert calibrated_loop.planner.corrector.model is calibrated_loop.model
