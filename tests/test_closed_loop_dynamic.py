"""The closed loop on a catheter that swings (issue 19, section 4): it settles, in frames.

The simulated scanner with its catheter moving (``ScannerConfig(dynamics=True)``), the as-built
catheter at N = 27 to keep the test short; the controller is the closed-loop benchmark's "after"
(:data:`bench.closed_loop_dynamic.AFTER`).
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.closed_loop import AS_BUILT, DEFAULT, FIELD, NOMINAL, SIM_SEGMENTS, workspace_targets
from bench.closed_loop_dynamic import AFTER, SWEEP_CONTROLLERS, SWING_LIMIT, run_dynamic
from magcath_ros.control import FeedbackConfig, FeedbackController, ScannerConfig, ScannerSim, TargetStep
from magcath_ros.control.feedback import SETTLED
from magcath_ros.control.loop import run_loop, settle_frame
from magcath_ros.control.observer import MotionObserver
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
from magcath_ros.model.dynamics import CatheterDynamics

N = 27


@pytest.fixture(scope="module")
def nominal() -> DeflectionModel:
    return DeflectionModel(load_catheter(NOMINAL), N)


def test_the_loop_settles_a_swinging_catheter_on_two_targets(nominal: DeflectionModel) -> None:
    as_built = DeflectionModel(load_catheter(AS_BUILT), N)
    targets = []
    for currents in (
        np.array([0.05, 0.03, -0.04, 0.05, 0.03, -0.05]),
        np.array([-0.04, -0.05, 0.03, -0.05, 0.0, 0.04]),
    ):
        targets.append(TargetStep(as_built.solve(np.array(currents), FIELD).tip_position.copy(), 25 / 5.0))
    sim = ScannerSim(as_built, ScannerConfig(field=FIELD, seed=3, dynamics=True))
    config = FeedbackConfig(stale_after=0.5, **AFTER)
    controller = FeedbackController(InverseSolver(nominal), config, CatheterDynamics(nominal))
    runs = run_loop(sim, controller, targets)
    for run in runs:
        frames = settle_frame(run.true_errors, 1e-3)
        assert frames is not None and frames + 1 <= 20, (run.true_errors * 1e3).round(2)
        assert run.final.status == SETTLED, run.final.reason
        assert run.steady_error() < 1e-3
    assert "zvd at" in controller.state(0.0).shaping
    assert controller.observer.failures == 0 and sim.moving.failed_steps == 0
    # the move swings: the catheter was not at the static equilibrium of the currents in every image
    first = runs[0].frames[3].frame
    assert np.linalg.norm(first.true_tip - as_built.solve(first.currents, FIELD).tip_position) > 1e-3


def test_settled_is_said_once_the_true_swing_has_died_down(monkeypatch: pytest.MonkeyPatch) -> None:
    """``settle_swing``: the status waits for the swing the controller's model predicts, and then the
    true catheter's swing (50 Hz, from its own equilibrium) is within the target; without it the
    status says settled while the true tip swings beyond it. The commands are the same (without the
    calibration, whose samples are the settled images)."""
    as_built = DeflectionModel(load_catheter(AS_BUILT), SIM_SEGMENTS)
    targets = workspace_targets(as_built, 3, 30, DEFAULT.frame_rate)  # the dynamic sweep's first three
    judging = {**AFTER, "calibrate_online": False}
    without = {key: value for key, value in judging.items() if key != "settle_swing"}
    monkeypatch.setitem(SWEEP_CONTROLLERS, "after, swing judged", judging)
    monkeypatch.setitem(SWEEP_CONTROLLERS, "after, swing not judged", without)
    judged = run_dynamic(DEFAULT, targets, "after, swing judged", 0, N)
    plain = run_dynamic(DEFAULT, targets, "after, swing not judged", 0, N)
    for a, b in zip(judged, plain, strict=True):
        assert not a.void and np.array_equal(a.tips, b.tips)  # the status only
        assert a.settled_from is not None and b.settled_from is not None and a.settled_from > b.settled_from
        assert a.settled_swing < SWING_LIMIT, a.settled_swing
    assert max(b.settled_swing for b in plain) > SWING_LIMIT


def test_the_observer_follows_the_models_motion(nominal: DeflectionModel) -> None:
    dynamics = CatheterDynamics(nominal)
    observer = MotionObserver(CatheterDynamics(nominal), keep_for=1.0, step=0.01)
    zero, step = np.zeros(6), np.array([0.1, 0.0, 0.0, 0.1, 0.0, 0.0])
    observer.set_field(np.array(FIELD), zero)
    observer.advance(0.0, step)  # the step from t = 0
    for k in range(1, 31):
        observer.advance(0.01 * k, step)
    state = dynamics.rest(zero, FIELD)
    for _ in range(30):
        state = dynamics.step(state, step, FIELD, 0.01)
    assert np.allclose(observer.tip_at(0.3), state.tip, atol=1e-9)
    assert observer.tip_at(0.4) is None  # not integrated that far
    # on its way, far from the equilibrium of the currents in force
    assert np.linalg.norm(observer.tip_at(0.1) - nominal.solve(step, FIELD).tip_position) > 5e-3


def test_late_controller_steps_give_the_observer_the_same_trajectory(nominal: DeflectionModel) -> None:
    """The observer's fixed grid: steps called late and irregularly (a loaded node's timer) integrate
    the same steps as on-time ones, under the same held currents; a command takes effect at the grid
    point after it."""
    zero, step = np.zeros(6), np.array([0.1, 0.0, 0.0, 0.1, 0.0, 0.0])
    on_time = MotionObserver(CatheterDynamics(nominal), keep_for=1.0, step=0.01)
    late = MotionObserver(CatheterDynamics(nominal), keep_for=1.0, step=0.01)
    for observer in (on_time, late):
        observer.set_field(np.array(FIELD), zero)
        observer.advance(0.0, step)  # the step from t = 0
    for k in range(1, 31):
        on_time.advance(0.01 * k, step)
    for t in (0.013, 0.047, 0.048, 0.139, 0.2, 0.2999999999):  # late, irregular, off the grid
        late.advance(t, step)
    assert late.tip_at(0.30) is None  # the grid point at 0.30 s is not due before 0.30 s
    late.advance(0.305, step)
    for t in np.arange(0.0, 0.301, 0.01):
        assert np.array_equal(late.tip_at(t), on_time.tip_at(t)), t
    assert late.tip_at(0.303) is None  # beyond the last grid point reached
    with pytest.raises(ValueError, match="step"):
        MotionObserver(CatheterDynamics(nominal), keep_for=1.0, step=0.0)


def test_a_late_commands_jump_is_integrated_as_the_rate_limits_ramp(nominal: DeflectionModel) -> None:
    """With max_rate, a change sent at once moves the model's currents as on-time commands ramping
    at that rate would; without, it is a jump (another trajectory)."""
    zero, step = np.zeros(6), np.array([0.1, 0.0, 0.0, 0.1, 0.0, -0.05])
    rate, period = 0.5, 0.01  # A/s, s: 5 mA per step, the jump reached in 20 steps
    limited = MotionObserver(CatheterDynamics(nominal), keep_for=1.0, step=period, max_rate=rate)
    ramped = MotionObserver(CatheterDynamics(nominal), keep_for=1.0, step=period)
    jumped = MotionObserver(CatheterDynamics(nominal), keep_for=1.0, step=period)
    for observer in (limited, ramped, jumped):
        observer.set_field(np.array(FIELD), zero)
    limited.advance(0.0, step)  # the whole change at once, then late
    jumped.advance(0.0, step)
    for k in range(31):
        ramped.advance(period * k, step * min(1.0, (k + 1) * rate * period / 0.1))
    limited.advance(0.3, step)
    jumped.advance(0.3, step)
    for t in (0.05, 0.15, 0.3):
        assert np.allclose(limited.tip_at(t), ramped.tip_at(t), rtol=0.0, atol=1e-9), t
    assert np.linalg.norm(jumped.tip_at(0.15) - ramped.tip_at(0.15)) > 1e-4
    with pytest.raises(ValueError, match="max_rate"):
        MotionObserver(CatheterDynamics(nominal), keep_for=1.0, step=period, max_rate=0.0)


def test_shaping_needs_the_dynamics(nominal: DeflectionModel) -> None:
    with pytest.raises(ValueError, match="dynamic model"):
        FeedbackController(InverseSolver(nominal), FeedbackConfig(shaping="zvd"))
    with pytest.raises(ValueError, match="shaping"):
        FeedbackConfig(shaping="ei")
