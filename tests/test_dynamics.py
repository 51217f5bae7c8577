"""The dynamic model (magcath_ros.model.dynamics): rest, free vibration against the
Euler-Bernoulli cantilever, energy against the scheme's stated numerical damping,
failures reported, the environment's keys."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from bench.dynamics import elastic
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.catheter import FluidEnvironment, catheter_from_dict, catheter_to_dict
from magcath_ros.model.dynamics import CatheterDynamics, energy_ratio_per_step, numerical_damping_ratio

ROOT = Path(__file__).resolve().parents[1]
FIELD = (-3.0, 0.0, 0.0)
NO_DRAG = FluidEnvironment(normal_drag_coefficient=0.0, viscous_drag_coefficient=0.0, tangential_drag_coefficient=0.0)


@pytest.fixture(scope="module")
def prototype():
    return load_catheter(ROOT / "msg_config" / "prototype.yaml")


def _bare_in_vacuum(catheter):
    """The tube alone, no coil masses, no fluid, no gravity: the Euler-Bernoulli cantilever."""
    sets = tuple(dataclasses.replace(s, mass=0.0) for s in catheter.coil_sets)
    return dataclasses.replace(catheter, coil_sets=sets, fluid_density=0.0, gravity=(0.0, 0.0, 0.0))


def _cantilever_frequencies(catheter) -> np.ndarray:
    """f_i = (beta_i L)^2 / (2 pi L^2) sqrt(E I / (rho A)), beta L = 1.8751, 4.6941."""
    tube = catheter.tube
    per_length = tube.density * tube.wall_area
    beta_l = np.array([1.875104, 4.694091])
    return beta_l**2 / (2.0 * math.pi * tube.length**2) * math.sqrt(tube.bending_stiffness / per_length)


def test_rest_is_the_static_equilibrium_and_stays_there(prototype) -> None:
    model = DeflectionModel(prototype, 27)
    dynamics = CatheterDynamics(model)
    currents = np.array([0.0, 0.05, 0.0, 0.1, 0.0, 0.0])
    static = model.solve(currents, FIELD)
    rest = dynamics.rest(currents, FIELD)
    assert rest.converged and np.abs(rest.positions - static.positions).max() < 1e-6 * prototype.tube.length
    assert np.abs(static.tip_position - static.positions[0]).max() > 0.01  # really deflected
    later = dynamics.simulate(rest, currents, FIELD, 0.3, 0.01)
    assert later.converged
    assert np.abs(later.states[-1].positions - static.positions).max() < 1e-6 * prototype.tube.length


def test_free_vibration_at_n27_matches_the_euler_bernoulli_cantilever(prototype) -> None:
    catheter = _bare_in_vacuum(prototype)
    model = DeflectionModel(catheter, 27)
    dynamics = CatheterDynamics(model)
    expected = _cantilever_frequencies(catheter)
    zero = np.zeros(6)
    modes = dynamics.modes(zero, FIELD, count=4)
    bending = modes.frequencies[::2]  # each bending mode twice: in x-z and in y-z
    assert modes.frequencies[1::2] == pytest.approx(bending, rel=1e-6)
    assert bending[0] == pytest.approx(expected[0], rel=0.01)
    assert bending[1] == pytest.approx(expected[1], rel=0.02)
    # In time: release the first mode's shape and count its periods on the tip.
    shape = modes.shapes[0]
    start = dynamics.at_rest(0.01 * shape)
    trajectory = dynamics.simulate(start, zero, FIELD, 5.0 / expected[0], 0.002)
    assert trajectory.converged
    lateral = trajectory.tips[:, np.argmax(np.abs(trajectory.tips[0, :2]))]
    crossings = trajectory.times[1:][np.diff(np.sign(lateral)) != 0]
    period = 2.0 * np.mean(np.diff(crossings))
    assert 1.0 / period == pytest.approx(expected[0], rel=0.02)


def test_the_modes_without_shapes_are_the_modes_with_them(prototype) -> None:
    """The shaper's path (eigenvalues of the standard form) gives the generalized problem's spectrum."""
    dynamics = CatheterDynamics(DeflectionModel(prototype, 27))
    currents = np.array([0.05, 0.03, -0.04, 0.05, 0.03, -0.05])  # a deflected, asymmetric shape
    full = dynamics.modes(currents, FIELD, count=3)
    fast = dynamics.modes(currents, FIELD, count=3, shapes=False)
    assert fast.shapes.shape == (0, 27, 3) and full.shapes.shape == (3, 27, 3)
    # To rounding, amplified by the problem's spread: the tube's internal damping puts entries of
    # about 1e7 1/s into M^-1 C (the short segments' fast modes) beside the first mode's 8 rad/s.
    assert fast.frequencies == pytest.approx(full.frequencies, rel=1e-6)
    assert fast.damping_ratios == pytest.approx(full.damping_ratios, rel=1e-6)
    assert fast.damped_frequencies == pytest.approx(full.damped_frequencies, rel=1e-6)
    assert np.all(np.diff(fast.frequencies) > 0.0)


def test_the_hanging_catheter_in_water_is_stiffened_by_its_weight_as_the_modal_analysis_says(prototype) -> None:
    dynamics = CatheterDynamics(DeflectionModel(prototype, 27))
    hanging = dynamics.modes(np.zeros(6), FIELD, count=1).frequencies[0]
    weightless = CatheterDynamics(DeflectionModel(dataclasses.replace(prototype, gravity=(0.0, 0.0, 0.0)), 27))
    floating = weightless.modes(np.zeros(6), FIELD, count=1).frequencies[0]
    vacuum = dataclasses.replace(prototype, gravity=(0.0, 0.0, 0.0), fluid_density=0.0)
    bare = CatheterDynamics(DeflectionModel(vacuum, 27)).modes(np.zeros(6), FIELD, count=1).frequencies[0]
    # The independent modal analysis (ENVIRONMENT.md): 1.29 Hz hanging in water, 0.95 Hz without
    # gravity, 1.28 Hz in vacuum without gravity.
    assert hanging == pytest.approx(1.29, rel=0.02)
    assert floating == pytest.approx(0.95, rel=0.02)
    assert bare == pytest.approx(1.28, rel=0.02)


@pytest.mark.parametrize("alpha", [0.01, 0.05])
def test_energy_without_drag_decays_only_as_the_scheme_says(prototype, alpha: float) -> None:
    # in vacuum, hanging: weight, no drag, no internal damping
    catheter = dataclasses.replace(elastic(prototype), fluid_density=0.0)
    dynamics = CatheterDynamics(DeflectionModel(catheter, 27), NO_DRAG, numerical_damping=alpha)
    zero = np.zeros(6)
    rest = dynamics.rest(zero, FIELD)
    modes = dynamics.modes(zero, FIELD, count=1)
    assert modes.damping_ratios[0] == pytest.approx(0.0, abs=1e-9)
    omega, dt = 2.0 * math.pi * modes.frequencies[0], 0.01
    start = dynamics.at_rest(rest.q + 0.02 * modes.shapes[0])
    floor = dynamics.energy(rest, zero, FIELD)
    periods = 10
    trajectory = dynamics.simulate(start, zero, FIELD, periods * 2.0 * math.pi / omega, dt)
    assert trajectory.converged
    energies = np.array([dynamics.energy(s, zero, FIELD) - floor for s in trajectory.states])
    steps = len(trajectory.states) - 1
    predicted = energy_ratio_per_step(omega, dt, alpha) ** steps
    measured = energies[-1] / energies[0]
    assert numerical_damping_ratio(omega, dt, alpha) == pytest.approx(alpha * omega * dt / 2.0, rel=0.05)
    assert predicted < 0.95  # a decay the test can tell from none
    assert measured == pytest.approx(predicted, abs=0.01)
    assert energies.max() < energies[0] * (1.0 + 0.01)


def test_internal_damping_damps_each_mode_as_a_kelvin_voigt_beam(prototype) -> None:
    """Without fluid, gravity or current, the stiffness is the tube's alone and the damping
    tau K: each mode's damping ratio is omega tau / 2 (closed form), and tau = 0 gives none."""
    catheter = _bare_in_vacuum(prototype)
    tau = catheter.tube.retardation_time
    assert tau > 0.0  # the prototype's stated assumption
    modes = CatheterDynamics(DeflectionModel(catheter, 27)).modes(np.zeros(6), FIELD, count=4)
    assert modes.damping_ratios == pytest.approx(math.pi * modes.frequencies * tau, rel=1e-6)
    undamped = CatheterDynamics(DeflectionModel(elastic(catheter), 27)).modes(np.zeros(6), FIELD, count=4)
    assert undamped.damping_ratios == pytest.approx(0.0, abs=1e-9)
    assert undamped.frequencies == pytest.approx(modes.frequencies, rel=1e-9)  # undamped natural: K and M alone


def test_the_step_across_the_twist_fold_converges_with_internal_damping() -> None:
    """bench/dynamics_twist_fold.py's step (the closed loop's lost target): the new currents
    leave the old shape unstable in twist. The tube's internal damping takes the fast twist
    that follows; without it the step failed at 40 ms (dynamics_twist_fold.md)."""
    from bench import dynamics_twist_fold as fold

    dynamics = CatheterDynamics(DeflectionModel(load_catheter(fold.AS_BUILT), fold.SEGMENTS))
    trajectory = dynamics.simulate(dynamics.rest(fold.FROM, fold.FIELD), fold.TO, fold.FIELD, 1.0, fold.DT)
    assert trajectory.converged, trajectory.message
    settled = dynamics.model.solve(fold.TO, fold.FIELD).tip_position
    away = np.linalg.norm(trajectory.tips - settled, axis=1)
    assert away[-1] < 0.1 * away[0]  # swinging in to TO's rest (69 mm away at the start), not elsewhere


def test_an_unconverged_step_is_reported_not_returned_as_good(prototype) -> None:
    dynamics = CatheterDynamics(DeflectionModel(prototype, 27), max_iterations=1)
    rest = dynamics.rest(np.zeros(6), FIELD)
    kick = np.array([0.0, 0.0, 0.0, 0.2, 0.2, 0.0])
    state = dynamics.step(rest, kick, FIELD, 0.05)
    assert not state.converged
    assert "did not converge" in state.message and "t = 0.05 s" in state.message
    assert np.array_equal(state.positions, rest.positions)  # the last good shape, marked as not converged
    trajectory = dynamics.simulate(rest, kick, FIELD, 0.5, 0.05)
    assert not trajectory.converged and len(trajectory.states) == 2 and trajectory.message == state.message
    with pytest.raises(ValueError, match="did not converge"):
        dynamics.step(state, kick, FIELD, 0.05)


def test_a_step_that_fails_at_dt_is_taken_in_halves_and_lands_on_the_finer_trajectory(prototype) -> None:
    # A current step with a Newton budget of 6 iterations: the first step of 40 ms fails, its halves converge.
    model = DeflectionModel(prototype, 27)
    currents, dt = np.array([0.0, 0.15, 0.0, 0.2, 0.0, 0.0]), 0.04
    rest = CatheterDynamics(model).rest(np.zeros(6), FIELD)
    whole = CatheterDynamics(model, max_iterations=6, max_halvings=0).simulate(rest, currents, FIELD, 1.0, dt)
    assert not whole.converged and len(whole.states) == 2  # without halving it gives up at the first step
    halved = CatheterDynamics(model, max_iterations=6).simulate(rest, currents, FIELD, 1.0, dt)
    assert halved.converged, halved.message
    assert halved.states[1].substeps > 1 and halved.states[-1].substeps == 1  # halved only where it failed
    assert np.allclose(halved.times, np.arange(26) * dt, atol=1e-12)  # on the grid of dt
    half = CatheterDynamics(model).simulate(rest, currents, FIELD, 1.0, dt / 2)
    fine = CatheterDynamics(model).simulate(rest, currents, FIELD, 1.0, dt / 16)
    assert half.converged and fine.converged

    def distance(tips: np.ndarray) -> float:
        return float(np.linalg.norm(tips - fine.tips[::16], axis=1).max())

    # To the scheme's accuracy: at least as close to the fine run (dt / 16) as the run at dt / 2 is.
    assert distance(halved.tips) <= distance(half.tips[::2])
    assert distance(half.tips[::2]) < 0.1 * np.ptp(fine.tips, axis=0).max()  # the motion is large beside it


def test_a_step_that_fails_in_every_halving_says_so(prototype) -> None:
    dynamics = CatheterDynamics(DeflectionModel(prototype, 27), max_iterations=1, max_halvings=2)
    rest = dynamics.rest(np.zeros(6), FIELD)
    state = dynamics.step(rest, np.array([0.0, 0.0, 0.0, 0.2, 0.2, 0.0]), FIELD, 0.05)
    assert not state.converged and state.t == pytest.approx(0.05)
    assert "the step to t = 0.05 s failed, also halved 2 times" in state.message
    with pytest.raises(ValueError, match="max_halvings"):
        CatheterDynamics(DeflectionModel(prototype, 27), max_halvings=-1)


def test_environment_keys_are_optional_and_validated(prototype) -> None:
    assert prototype.fluid == FluidEnvironment()  # prototype.yaml states the defaults
    data = catheter_to_dict(prototype)
    old = {**data, "environment": {"fluid_density": 1000.0, "gravity": [0.0, 0.0, 9.81]}}
    assert catheter_from_dict(old).fluid == FluidEnvironment()  # a file without the new keys loads
    assert catheter_from_dict(data) == prototype
    bad = {**data, "environment": {**data["environment"], "normal_drag_coefficient": -1.0}}
    with pytest.raises(ValueError, match=r"environment\.normal_drag_coefficient: must not be negative"):
        catheter_from_dict(bad)


def test_the_retardation_time_is_optional_and_validated(prototype) -> None:
    data = catheter_to_dict(prototype)
    assert data["catheter"]["retardation_time"] == prototype.tube.retardation_time > 0.0  # written back
    without = {**data, "catheter": {k: v for k, v in data["catheter"].items() if k != "retardation_time"}}
    assert catheter_from_dict(without).tube.retardation_time == 0.0  # a file without it: elastic
    bad = {**data, "catheter": {**data["catheter"], "retardation_time": -1e-3}}
    with pytest.raises(ValueError, match=r"catheter\.retardation_time: must not be negative"):
        catheter_from_dict(bad)
