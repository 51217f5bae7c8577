"""Tests of the independent dynamics references in bench/reference/: the modal analysis against closed forms."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.special import jn_zeros

from bench.reference.modal import (
    Beam,
    PointMass,
    beam_from_catheter,
    cantilever_beta_l,
    catheter_frequencies,
    modal_analysis,
    tip_mass_beta_l,
)
from magcath_ros.model.catheter import load_catheter

ROOT = Path(__file__).resolve().parents[1]
PROTOTYPE = ROOT / "msg_config" / "prototype.yaml"
AS_BUILT = ROOT / "msg_config" / "prototype_as_built.yaml"


def _beta_l(beam: Beam, count: int, elements: int = 60) -> np.ndarray:
    """(beta L) of the FE modes: omega = (beta L)^2 sqrt(EI / (m L^4))."""
    omega = 2 * math.pi * modal_analysis(beam, count, elements).frequencies
    return np.sqrt(omega * math.sqrt(beam.mass_per_length * beam.length**4 / beam.bending_stiffness))


def test_closed_form_roots():
    assert cantilever_beta_l(1) == pytest.approx(1.875104, abs=1e-6)
    assert cantilever_beta_l(2) == pytest.approx(4.694091, abs=1e-6)
    for n, mass_ratio in ((1, 0.5), (2, 0.5), (1, 3.0)):
        x = tip_mass_beta_l(n, mass_ratio)
        residual = (
            1 + math.cos(x) * math.cosh(x) + mass_ratio * x * (math.cos(x) * math.sinh(x) - math.sin(x) * math.cosh(x))
        )
        assert abs(residual) < 1e-9 * math.cosh(x)
    assert tip_mass_beta_l(1, 3.0) < tip_mass_beta_l(1, 0.5) < cantilever_beta_l(1)


@pytest.mark.parametrize("length, ei, m", [(1.0, 1.0, 1.0), (0.158, 4.33e-5, 16.5e-3)])
def test_uniform_cantilever_against_closed_form(length, ei, m):
    beta_l = _beta_l(Beam(length, ei, m), 2)
    assert beta_l == pytest.approx([1.8751041, 4.6940911], rel=1e-3)
    assert beta_l == pytest.approx([1.8751041, 4.6940911], rel=1e-5)  # far inside the brief's 0.1 %


@pytest.mark.parametrize("mass_ratio", [0.2, 1.0, 5.0])
def test_cantilever_with_tip_mass_against_transcendental_equation(mass_ratio):
    beam = Beam(0.158, 4.33e-5, 16.5e-3, point_masses=(PointMass(0.158, mass_ratio * 16.5e-3 * 0.158),))
    expected = [tip_mass_beta_l(1, mass_ratio), tip_mass_beta_l(2, mass_ratio)]
    assert _beta_l(beam, 2) == pytest.approx(expected, rel=1e-4)


def test_geometric_stiffness_against_hanging_chain():
    """A heavy string (EI -> 0) hanging under its weight: omega_n = (j_0,n / 2) sqrt(g / L)."""
    g, length = 9.81, 1.0
    beam = Beam(length, 1e-8, 1.0, weight_per_length=1.0 * g)
    omega = 2 * math.pi * modal_analysis(beam, 2, elements=400).frequencies
    assert omega / math.sqrt(g / length) == pytest.approx(jn_zeros(0, 2) / 2, rel=1e-3)


def test_geometric_stiffness_of_a_point_weight_against_the_pendulum():
    """A tip mass on a nearly massless, nearly limp string: omega = sqrt(g / L)."""
    g, length = 9.81, 1.0
    beam = Beam(length, 1e-8, 1e-6, weight_per_length=1e-6 * g, point_masses=(PointMass(length, 1.0, 1.0 * g),))
    omega = 2 * math.pi * modal_analysis(beam, 1, elements=400).frequencies[0]
    assert omega == pytest.approx(math.sqrt(g / length), rel=1e-3)


def test_tension_stiffens_and_added_mass_slows():
    catheter = load_catheter(PROTOTYPE)
    f = {
        (water, gravity): modal_analysis(beam_from_catheter(catheter, water=water, gravity=gravity), 1).frequencies[0]
        for water in (True, False)
        for gravity in (True, False)
    }
    assert f[True, True] > f[True, False]  # the weight's tension stiffens
    assert f[False, False] > f[True, False]  # the water's mass slows
    heavier = modal_analysis(beam_from_catheter(catheter, added_mass_coefficient=2.0), 1).frequencies[0]
    assert heavier < f[True, True]


def test_mesh_converged_on_the_prototype():
    coarse = catheter_frequencies(PROTOTYPE, 2, elements=30)
    fine = catheter_frequencies(PROTOTYPE, 2, elements=60)
    assert np.abs(coarse / fine - 1).max() < 1e-6


@pytest.mark.parametrize(
    "path, options, expected",
    [
        # The figures of /work/shared/reference/ENVIRONMENT.md (sets lumped at their centres), to their digits.
        (PROTOTYPE, {}, (1.29, 6.4)),
        (PROTOTYPE, {"gravity": False}, (0.95, None)),
        (PROTOTYPE, {"gravity": False, "water": False}, (1.28, None)),
        (AS_BUILT, {}, (1.36, None)),
        (AS_BUILT, {"gravity": False}, (1.03, None)),
    ],
)
def test_prototype_frequencies_as_measured_before(path, options, expected):
    f = catheter_frequencies(path, 2, sets="lumped", **options)
    assert round(f[0], 2) == expected[0]
    if expected[1] is not None:
        assert round(f[1], 1) == expected[1]


def test_spread_sets_change_the_first_mode_little():
    lumped = catheter_frequencies(PROTOTYPE, 2, sets="lumped")
    spread = catheter_frequencies(PROTOTYPE, 2, sets="spread")
    at_end = catheter_frequencies(PROTOTYPE, 2, sets="end")
    assert abs(spread[0] / lumped[0] - 1) < 0.005
    assert at_end[0] < spread[0]  # the mass further out lowers the mode


def test_gravity_across_the_catheter_is_refused():
    catheter = load_catheter(PROTOTYPE)
    with pytest.raises(ValueError, match="not along the catheter"):
        beam_from_catheter(replace(catheter, gravity=(9.81, 0.0, 0.0)))


@pytest.mark.slow
def test_pyelastica_free_vibration_converges_to_the_modal_reference():
    """PyElastica's catheter (drag off, a small current step) swings at the FE reference's first mode:
    its first-order error in 1/n extrapolated away from n = 20 and 40."""
    pytest.importorskip("elastica")
    from bench.dynamics import fit_damped_sine
    from bench.reference.elastica_catheter import step_response

    catheter = load_catheter(PROTOTYPE)
    currents = {"proximal_axial": 0.002, "distal_axial": 0.002}
    frequencies = {}
    for n in (20, 40):
        run = step_response(catheter, currents, [-3.0, 0.0, 0.0], duration=2.0, elements=n, drag=False)
        assert run.finite, run.message
        keep = run.times >= 0.2
        frequencies[n] = fit_damped_sine(run.times[keep], run.tip[keep, 0]).frequency
    reference = catheter_frequencies(PROTOTYPE, 1)[0]
    assert frequencies[40] == pytest.approx(reference, rel=0.05)
    assert 2 * frequencies[40] - frequencies[20] == pytest.approx(reference, rel=0.01)


@pytest.mark.parametrize("water, gravity", [(False, False), (True, False), (True, True)])
def test_the_dynamic_models_modes_match_the_modal_reference(water, gravity):
    """Issue 19: the first two bending frequencies of CatheterDynamics at N = 27 within 2 % of the
    independent reference, in vacuum, in water, and hanging in water."""
    from bench.dynamics import FIELD, bending_frequencies, environment_catheter, zero_currents
    from magcath_ros.model.dynamics import CatheterDynamics
    from magcath_ros.model.solver import DeflectionModel

    catheter = environment_catheter(load_catheter(PROTOTYPE), water, gravity)
    reference = modal_analysis(
        beam_from_catheter(catheter, added_mass_coefficient=catheter.fluid.added_mass_coefficient), 2
    )
    modes = CatheterDynamics(DeflectionModel(catheter, 27)).modes(zero_currents(catheter), FIELD, 12)
    assert bending_frequencies(modes, 2) == pytest.approx(reference.frequencies, rel=0.02)
