"""The paper's fit on sessions we did not make with our model (issue 22): its 95 % intervals
hold the truth, its scatter test (exit 3) stays quiet on data the model describes and
fires on data it does not.

The sessions come from the independent Kirchhoff rod of ``bench/independent.py`` (a
secret E and tip force per session); ``bench/fit_coverage.py`` runs the same at every
setting with 100 trials. The 100-trial coverage here is marked ``slow`` (deselected by
``pytest.ini``; ``python -m pytest -m slow tests/test_fit_coverage.py`` runs it).
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from bench import independent
from bench.fit_coverage import SEGMENTS, one_fit, point_coils, reason
from bench.model_truths import model_truths
from magcath_ros.model import fit_problem, fit_uncertainty, load_catheter
from magcath_ros.model.calibration import fit
from magcath_ros.model.catheter import Catheter
from magcath_ros.model.fit_parameters import Parameterisation
from magcath_ros.model.fit_problem import FitProblem, shape_residuals
from magcath_ros.model.fit_uncertainty import family_thresholds

NOISE = 0.5e-3  # m, on x and z of every pick


@pytest.fixture(scope="module")
def catheter() -> Catheter:
    return load_catheter(independent.CONFIG)


@pytest.fixture(scope="module")
def truths() -> dict:
    return independent.truths()


def trials(catheter: Catheter, truths: dict, count: int, picks: int, seed: int) -> dict:
    """``count`` fits of fresh picks: per parameter the share covered, the exit codes and the
    causes of exit 3 (:func:`bench.fit_coverage.reason`)."""
    truth = independent.true_values()
    covered: dict[str, list[bool]] = {"youngs_modulus": [], "tip_force_x": [], "tip_force_z": []}
    codes, causes = [], []
    for t in range(count):
        sessions = independent.measure(truths, catheter.coil_names, picks=picks, noise=NOISE, noisy_clamp=True,
                                       seed=[seed, t])  # fmt: skip
        result, check, code = one_fit(catheter, sessions)
        assert result.success, result.message
        codes.append(code)
        if code == 3:
            causes.append(reason(result, check))
        for p in result.parameters:
            key = p.name.split("[")[0]
            if key in covered:
                covered[key].append(p.low <= truth[p.name] <= p.high)
    return {"covered": {k: float(np.mean(v)) for k, v in covered.items()}, "codes": codes, "causes": causes}


@pytest.fixture(scope="module")
def quick(catheter: Catheter, truths: dict) -> dict:
    return trials(catheter, truths, 24, 19, 2201)


def test_pick_maps_are_the_derivative_of_the_residuals(catheter: Catheter, truths: dict) -> None:
    # Picks on a bent shape: a pick's error moves its own residual across the shape only,
    # the tip's in full; the maps say so to first order in the error times the curvature.
    sessions = independent.measure(truths, catheter.coil_names, picks=19, noise=0.0, noisy_clamp=False, seed=[1])
    parameters = Parameterisation(catheter, [s.name for s in sessions], force_axes="xz")
    used = {s.name: tuple(o.index for o in s.steps) for s in sessions}
    problem = FitProblem(parameters, sessions, used, SEGMENTS, "midpoint", 1.0, (0, 2))
    truth = independent.true_values()
    x = np.array([spec.variable(truth[spec.name]) for spec in parameters.specs])
    problem.residuals(x)  # solves the steps at the truth
    clean = problem.noise_free_picks(x)
    step = len(clean) - 1  # the largest excitation of the last session
    M = problem.pick_maps(clean)[step]
    solution = problem.cache[sessions[-1].name][-1]
    curve = problem.centreline(solution)
    # Picking errors of 0.5 mm through the residuals themselves (nearest points on the
    # model's centreline), against the maps: within a few per cent of the errors' size.
    rng = np.random.default_rng(7)
    errors = 0.5 * rng.standard_normal((200, *clean[step].shape))
    errors[:, 0] = 0.0  # the clamp is no residual
    exact = np.array([shape_residuals(clean[step] + e, curve, 1.0) - shape_residuals(clean[step], curve, 1.0)
                      for e in errors])  # fmt: skip
    linear = errors[:, 1:].reshape(len(errors), -1) @ M.T
    assert np.sqrt(np.mean((exact - linear) ** 2)) < 0.02 * 0.5, np.sqrt(np.mean((exact - linear) ** 2))
    # Across the shape only: each inner pick's block has the tangent in its null space.
    assert np.all(np.abs(np.linalg.det(M[:2, :2])) < 1e-9)
    assert np.abs(M[2:-4, :2]).max() == 0.0 and np.abs(M[-4:, -2:] - np.vstack([np.eye(2)] * 2)).max() == 0.0


def test_family_thresholds_hold_the_family_wise_rate() -> None:
    # Data that are one more draw of the null, 4000 times, each with its own 199 draws of 8
    # statistics: the exact Monte Carlo rule flags at most 5 % of them. Quantiles of the
    # draws alone (the rule before) flag about 8 % here.
    rng = np.random.default_rng(5)
    tested = np.array([True] * 7 + [False])
    trials = rng.chisquare(3, size=(4000, 200, 8))
    fired, limits = [], []
    for x in trials:
        threshold = family_thresholds(x[1:], x[0], tested)
        limits.append(threshold)
        fired.append(bool(np.any(x[0, :7] > threshold[:7])))
    assert np.all(np.isinf(np.array(limits)[:, 7]))
    # Binomial 99 % band of 4000 fits at 5 %: 4.1 %-5.9 %; the rule's own ties make it a little lower.
    assert 0.035 <= np.mean(fired) <= 0.059, np.mean(fired)
    # Each statistic alone near 1 % (chi-square 3: 11.3), far from 5 % (7.8).
    assert np.median(np.array(limits)[:, :7]) > 9.5


def test_each_data_set_draws_its_own_null(catheter: Catheter, truths: dict) -> None:
    one, other = (independent.measure(truths, catheter.coil_names, picks=19, noise=NOISE, noisy_clamp=True,
                                      seed=[2205, t]) for t in (0, 1))  # fmt: skip

    def seed(sessions) -> int:
        parameters = Parameterisation(catheter, [s.name for s in sessions])
        used = {s.name: tuple(o.index for o in s.steps) for s in sessions}
        return fit_uncertainty.data_seed(FitProblem(parameters, sessions, used, 4, "midpoint", 1.0, (0, 2)))

    assert seed(one) == seed(one)
    assert seed(one) != seed(other)


def test_noise_estimate_on_the_models_own_data(catheter: Catheter, monkeypatch: pytest.MonkeyPatch) -> None:
    # Data our model describes exactly (its shapes at 2N, as r_sys assumes), picks 3.2 mm
    # apart with 1 mm of noise: under the paper's chord-length matching, linearised at the
    # noisy picks, sigma came out at two thirds of the truth and the scatter test fired in
    # about 1 fit in 6 (bench/results/fit_alarm_diagnosis.md); from each pick's offset
    # across the centreline it is within a tenth.
    seen = []
    original = fit_uncertainty.covariances

    def record(*args):
        seen.append(original(*args))
        return seen[-1]

    monkeypatch.setattr(fit_uncertainty, "covariances", record)
    sessions = independent.measure(model_truths(catheter, 2 * SEGMENTS), catheter.coil_names, picks=50,
                                   noise=1e-3, noisy_clamp=False, seed=[2204])  # fmt: skip
    result, _, _ = one_fit(catheter, sessions)
    assert result.success, result.message
    assert 0.9 <= seen[-1].sigma <= 1.1, seen[-1].sigma  # mm


def test_intervals_hold_on_sessions_from_the_independent_rod(quick: dict) -> None:
    covered = quick["covered"]
    assert covered["youngs_modulus"] >= 21 / 24, covered
    assert covered["tip_force_x"] >= 0.85, covered
    assert covered["tip_force_z"] >= 0.85, covered


def test_no_false_alarms_on_data_the_model_describes(quick: dict) -> None:
    codes = quick["codes"]
    assert sum(c == 3 for c in codes) <= 2, codes
    assert all(c in (0, 3) for c in codes), codes


def flagged(catheter: Catheter, truths: dict, model: Catheter, count: int = 3) -> list[str]:
    out = []
    for t in range(count):
        sessions = independent.measure(truths, catheter.coil_names, picks=50, noise=NOISE, noisy_clamp=True,
                                       seed=[2202, t])  # fmt: skip
        result, check, code = one_fit(model, sessions)
        out.append(reason(result, check) if code == 3 else "quiet")
    return out


@pytest.fixture(scope="module")
def moduli_apart() -> dict:
    """The rod's sessions with E 10 % apart between them (8.6 MPa times 0.9, 1, 1.1)."""
    return independent.truths(modulus_spread=0.10)


def test_alarm_when_the_modulus_differs_between_sessions(catheter: Catheter, moduli_apart: dict) -> None:
    # Its power at 0.5 mm is about 3 in 4 (bench/results/fit_coverage_exact_matching.md),
    # so 2 of 3 fits flagged, which sound fits (5 % each) give in under 1 % of runs.
    reasons = flagged(catheter, moduli_apart, catheter)
    assert reasons.count("quiet") <= 1, reasons


def test_sessions_warning_names_each_sessions_modulus(catheter: Catheter, moduli_apart: dict) -> None:
    # At 0.2 mm of noise the sessions' disagreement is plain; the warning gives what each
    # session alone would fit, in MPa, near its own truth (it once scaled the moves by 1 / sigma).
    sessions = independent.measure(moduli_apart, catheter.coil_names, picks=50, noise=0.2e-3, noisy_clamp=True,
                                   seed=[5, 0])  # fmt: skip
    result, _, code = one_fit(catheter, sessions)
    warning = next((w for w in result.warnings if "sessions disagree" in w), None)
    assert code == 3 and warning is not None, result.warnings
    found = re.search(r"youngs_modulus ([\d.]+), ([\d.]+), ([\d.]+) MPa", warning)
    assert found, warning
    truths = [independent.YOUNGS_MODULUS * 1e-6 * f for f in (0.9, 1.0, 1.1)]
    np.testing.assert_allclose([float(v) for v in found.groups()], truths, rtol=0.05)


def test_alarm_when_a_rest_curvature_is_not_fitted(catheter: Catheter) -> None:
    reasons = flagged(catheter, independent.truths(rest_curvature=3.0), catheter)
    assert "quiet" not in reasons, reasons


def test_alarm_when_point_coils_are_fitted_to_section_data(catheter: Catheter, truths: dict) -> None:
    reasons = flagged(catheter, truths, point_coils(catheter))
    assert "quiet" not in reasons, reasons


def test_clean_sessions_fit_the_secret(catheter: Catheter, truths: dict) -> None:
    # Noise-free picks of the independent rod: what is left of E is the model's
    # discretisation, of second order (a quarter with twice the segments: -0.31 %, -0.07 %),
    # and the interval's bias term, from the shapes solved twice as finely and extrapolated
    # (Richardson), is that error (without the extrapolation it was a fifth short).
    sessions = independent.measure(truths, catheter.coil_names, picks=50, noise=0.0, noisy_clamp=False, seed=[0])
    errors = []
    for segments in (SEGMENTS, 2 * SEGMENTS):
        result = fit(catheter, sessions, force_axes="xz", segments=segments)
        assert result.success, result.message
        e = result.youngs_modulus
        errors.append(e.value / independent.YOUNGS_MODULUS - 1.0)
        assert e.low <= independent.YOUNGS_MODULUS <= e.high, (segments, e)
        if segments == SEGMENTS:
            assert e.bias / independent.YOUNGS_MODULUS == pytest.approx(errors[0], rel=0.12), (e.bias, errors)
    assert abs(errors[0]) < 0.005 and abs(errors[1]) < abs(errors[0]) / 3, errors


def test_noisy_fits_are_corrected_for_the_discretisation(catheter: Catheter, truths: dict) -> None:
    # Picks of the rod with a little noise (0.02 mm): the fit at N = 27 is 0.3 % low, its
    # discretisation; corrected by the extrapolated bias the estimate is within a third of that.
    sessions = independent.measure(truths, catheter.coil_names, picks=50, noise=0.02e-3, noisy_clamp=True, seed=[9])
    result, _, _ = one_fit(catheter, sessions)
    e = result.youngs_modulus
    corrected, uncorrected = e.value - independent.YOUNGS_MODULUS, e.value + e.bias - independent.YOUNGS_MODULUS
    assert abs(uncorrected) > 0.002 * independent.YOUNGS_MODULUS, (corrected, uncorrected)
    assert abs(corrected) < abs(uncorrected) / 3, (corrected, uncorrected)
    assert e.low <= independent.YOUNGS_MODULUS <= e.high, e


def test_no_correction_from_a_finer_solve_that_failed(
    catheter: Catheter, truths: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The same data as above, with every solve at twice the segments reported unconverged:
    # the bias is not known, so the value is the fit's own, and the fit says why (exit 3).
    sessions = independent.measure(truths, catheter.coil_names, picks=50, noise=0.02e-3, noisy_clamp=True, seed=[9])
    sound, _, _ = one_fit(catheter, sessions)
    original = fit_problem.predict

    def failing(model, steps, initial=None):
        sols = original(model, steps, initial)
        if model.segments == 2 * SEGMENTS:
            return [dataclasses.replace(s, converged=False, message="forced") for s in sols]
        return sols

    monkeypatch.setattr(fit_problem, "predict", failing)
    result, _, code = one_fit(catheter, sessions)
    assert code == 3 and any("did not converge" in w for w in result.warnings), result.warnings
    e, s = result.youngs_modulus, sound.youngs_modulus
    # value + bias is the uncorrected fit to first order in the bias (E is fitted as ln E).
    assert e.value == pytest.approx(s.value + s.bias, rel=1e-4), (e.value, s.value, s.bias)
    assert abs(e.value - s.value) > 1e-3 * s.value


@pytest.mark.slow
def test_coverage_at_19_picks_over_100_trials(catheter: Catheter, truths: dict) -> None:
    out = trials(catheter, truths, 100, 19, 2203)
    for name, share in out["covered"].items():
        assert 0.90 <= share <= 0.98, (name, share)
    assert all(c in (0, 3) for c in out["codes"]), out["codes"]
    # The scatter test's family at 5 %: more than 10 of 100 happens in 1.1 % of such populations.
    assert sum(c in ("scatter", "sessions") for c in out["causes"]) <= 10, out["causes"]
