"""Active damping of the swing (:mod:`magcath_ros.control.active_damping`): the modes' coordinates
and inputs against the static model, the damped model's swing against the free one, and the loop
on the moving catheter with and without it."""

from __future__ import annotations

import numpy as np
import pytest

from bench.closed_loop import AS_BUILT, FIELD, NOMINAL
from bench.closed_loop_dynamic import AFTER
from magcath_ros.control import FeedbackConfig, FeedbackController, ScannerConfig, ScannerSim, TargetStep
from magcath_ros.control.active_damping import ModalDamping
from magcath_ros.control.loop import run_loop, settle_frame
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
from magcath_ros.model.dynamics import CatheterDynamics

N = 27
B = np.array(FIELD)
CURRENTS = np.array([0.15, 0.02, -0.01, 0.1, 0.0, 0.01])


@pytest.fixture(scope="module")
def nominal() -> DeflectionModel:
    return DeflectionModel(load_catheter(NOMINAL), N)


def test_the_modal_inputs_give_the_static_response_of_each_mode(nominal: DeflectionModel) -> None:
    """eta_j'' + omega_j^2 eta_j = h_j . di at rest is omega_j^2 eta_j = h_j . di: the static model's
    change of angles for a small current change, projected, equals h_j . di / omega_j^2; and the
    frequencies are those of the lowest modes (:meth:`CatheterDynamics.modes`, lightly damped)."""
    dynamics = CatheterDynamics(nominal)
    base = nominal.solve(CURRENTS, B)
    inputs = dynamics.modal_inputs(base, 2)
    lowest = dynamics.modes(CURRENTS, B, 2, shapes=False).frequencies
    assert np.allclose(inputs.frequencies / (2.0 * np.pi), lowest, rtol=0.02), (inputs.frequencies, lowest)
    rng = np.random.default_rng(0)
    for _ in range(3):
        change = rng.uniform(-1e-4, 1e-4, 6)  # A
        moved = nominal.solve(CURRENTS + change, B, initial=base)
        eta = inputs.projection @ (moved.angles - base.angles).reshape(-1)
        assert np.allclose(eta, inputs.inputs @ change / inputs.frequencies**2, rtol=2e-3), eta


def _swing(nominal: DeflectionModel, damping: ModalDamping | None) -> tuple[float, float]:
    """The model released from the equilibrium of no current into ``CURRENTS``: the tip's largest
    distance (m) from the new equilibrium over 1-2 s, and the largest damping current (A)."""
    dynamics = CatheterDynamics(nominal)
    destination = nominal.solve(CURRENTS, B)
    if damping is not None:
        damping.design_at(destination)
    state = dynamics.rest(np.zeros(6), B)
    largest_current, late = 0.0, 0.0
    for k in range(200):  # 10 ms steps
        extra = np.zeros(6) if damping is None else damping.currents(state.q_dot)
        largest_current = max(largest_current, float(np.abs(extra).max()))
        state = dynamics.simulate(state, CURRENTS + extra, B, (k + 1) * 0.01, 0.01).states[-1]
        assert state.converged, state.message
        if k >= 100:
            late = max(late, float(np.linalg.norm(state.tip - destination.tip_position)))
    return late, largest_current


def test_damping_the_lowest_modes_shortens_the_models_swing(nominal: DeflectionModel) -> None:
    """A step of the currents: the model's swing over its second second falls to under a fifth with
    the damping ratio 0.3 added to its two lowest modes, each coil's damping current within its limit."""
    free, _ = _swing(nominal, None)
    damping = ModalDamping(CatheterDynamics(nominal), 2, 0.3, 0.02)
    damped, largest = _swing(nominal, damping)
    assert free > 1e-3 and damped < 0.2 * free, (free, damped)
    assert 0.0 < largest <= 0.02
    assert "damping ratio 0.3 added at" in damping.message


def test_rates_that_are_not_finite_damp_nothing_and_say_so(nominal: DeflectionModel) -> None:
    damping = ModalDamping(CatheterDynamics(nominal), 2, 0.3, 0.02)
    damping.design_at(nominal.solve(CURRENTS, B))
    rates = np.zeros((N, 3))
    assert np.array_equal(damping.currents(rates), np.zeros(6))
    rates[3, 1] = np.nan
    assert damping.currents(rates) is None
    assert "not finite" in damping.message


def test_a_design_that_fails_damps_nothing_and_says_why(nominal: DeflectionModel) -> None:
    damping = ModalDamping(CatheterDynamics(nominal), 2, 0.3, 0.02)
    unsolved = nominal.solve(CURRENTS, B)
    damping.design_at(type(unsolved)(**{**unsolved.__dict__, "converged": False, "message": "no"}))
    assert damping.currents(np.ones((N, 3))) is None
    assert "failed" in damping.message and "no damping" in damping.message


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"damp_modes": 2}, "damp_modes needs observe_motion"),
        ({"damp_modes": -1, "observe_motion": True}, "damp_modes must be an integer >= 0"),
        ({"damp_modes": 2, "observe_motion": True, "damp_ratio": 0.0}, "damp_ratio must be a positive number"),
        ({"damp_modes": 2, "observe_motion": True, "damp_current": float("nan")}, "damp_current must be"),
    ],
)
def test_bad_damping_settings_are_refused_by_name(settings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        FeedbackConfig(**settings)


def test_the_loop_on_the_moving_catheter_reaches_the_target_sooner_damping_the_swing(
    nominal: DeflectionModel,
) -> None:
    """The dynamic bench's after controller on two targets of the moving as-built catheter, its
    shaping replaced by the damping: each target within 1 mm of the true tip (from then on) in fewer
    frames than with the shaping, within 10; the commands within the coils' limits."""
    as_built = DeflectionModel(load_catheter(AS_BUILT), N)
    targets = [
        TargetStep(as_built.solve(np.array(c), FIELD).tip_position.copy(), 25 / 5.0)
        for c in ([0.05, 0.03, -0.04, 0.05, 0.03, -0.05], [-0.04, -0.05, 0.03, -0.05, 0.0, 0.04])
    ]
    frames = {}
    for name, settings in (("shaped", AFTER), ("damped", {**AFTER, "shaping": "none", "damp_modes": 2})):
        sim = ScannerSim(as_built, ScannerConfig(field=FIELD, seed=3, dynamics=True))
        controller = FeedbackController(
            InverseSolver(nominal), FeedbackConfig(stale_after=0.5, **settings), CatheterDynamics(nominal)
        )
        runs = run_loop(sim, controller, targets)
        frames[name] = [settle_frame(run.true_errors, 1e-3) for run in runs]
        assert all(f is not None for f in frames[name]), frames
        assert controller.observer.failures == 0 and sim.moving.failed_steps == 0
        assert all(np.all(np.abs(r.frame.currents) <= nominal.max_currents + 1e-12) for run in runs for r in run.frames)
        if name == "damped":
            assert "damping ratio 0.3 added at" in controller.state(0.0).damping
    assert all(d + 1 <= 10 and d < s for d, s in zip(frames["damped"], frames["shaped"], strict=True)), frames
