"""The closed-loop core without ROS: the simulated scanner, the controller's rules and its parts, target lists."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from magcath_ros.control import (
    Amplifiers,
    FeedbackConfig,
    FeedbackController,
    ScannerConfig,
    ScannerSim,
    TargetStep,
    TipMeasurement,
    load_targets,
)
from magcath_ros.control import feedback as loop
from magcath_ros.control.corrector import Corrector
from magcath_ros.control.history import CommandHistory
from magcath_ros.control.loop import run_loop, settle_frame
from magcath_ros.control.mode import Facts, Mode, decide
from magcath_ros.control.model_error import ModelErrorFilter
from magcath_ros.control.rate_limit import RateLimiter
from magcath_ros.control.recovery import Recovery
from magcath_ros.control.settling import Settling
from magcath_ros.control.targets import targets_from_dict
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
from magcath_ros.model.dynamics import CatheterDynamics

ROOT = Path(__file__).resolve().parents[1]
FIELD = (-3.0, 0.0, 0.0)
FRAME = "catheter_base"


@pytest.fixture(scope="module")
def nominal() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), segments=27)


@pytest.fixture(scope="module")
def as_built() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), segments=40)


def test_as_built_catheter_departs_from_the_nominal_as_stated() -> None:
    nominal = load_catheter(ROOT / "msg_config" / "prototype.yaml")
    built = load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml")
    assert built.tube.youngs_modulus == pytest.approx(1.2 * nominal.tube.youngs_modulus)
    assert built.tip_force == pytest.approx((3e-4, 0.0, 0.0))
    (proximal_nominal, *_), (proximal_built, *_) = nominal.coil_sets, built.coil_sets
    assert proximal_built.position == pytest.approx(proximal_nominal.position + 3e-3)
    assert built.coil_sets[1:] == nominal.coil_sets[1:] and built.coils == nominal.coils


def test_amplifiers_clip_and_lag_exactly() -> None:
    amplifiers = Amplifiers([0.2, 0.2], time_constant=0.02)
    assert amplifiers.command([0.5, -0.1], 0.0).tolist() == [0.2, -0.1]  # clipped to the limit
    for t in (0.01, 0.02, 0.1):
        expected = np.array([0.2, -0.1]) * (1.0 - math.exp(-t / 0.02))
        assert amplifiers.output(t) == pytest.approx(expected, abs=1e-15)
    amplifiers.command([0.0, 0.0], 0.02)  # from the output at 0.02 s back to zero
    start = np.array([0.2, -0.1]) * (1.0 - math.exp(-1.0))
    assert amplifiers.output(0.04) == pytest.approx(start * math.exp(-1.0), abs=1e-15)
    with pytest.raises(ValueError, match="current_time_constant"):
        Amplifiers([0.2], time_constant=-1.0)


def test_scanner_frames_are_late_stamped_noisy_and_repeatable(as_built: DeflectionModel) -> None:
    config = ScannerConfig(frame_rate=5.0, latency_frames=1, tracking_noise=5e-4, seed=7)

    def run() -> list:
        sim = ScannerSim(as_built, config)
        sim.command([0.0, 0.0, 0.0, 0.15, 0.0, 0.0], 0.05)
        frames = []
        for k in range(1, 121):
            frames += sim.advance(k * 0.01)
        return frames

    frames, again = run(), run()
    assert [f.image_time for f in frames] == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])  # image 6 not delivered
    assert all(f.delivery_time == pytest.approx(f.image_time + 0.2) for f in frames)
    assert all(np.array_equal(a.measured_tip, b.measured_tip) for a, b in zip(frames, again, strict=True))
    # Image 0 is the rest shape (before the command); the later ones follow the lagged currents.
    rest = as_built.solve(np.zeros(6), FIELD)
    assert frames[0].true_tip == pytest.approx(rest.tip_position, abs=1e-9)
    assert frames[2].currents[3] == pytest.approx(0.15 * (1.0 - math.exp(-0.35 / 0.02)))
    noise = np.array([f.measured_tip - f.true_tip for f in frames])
    assert 1e-5 < np.abs(noise).max() < 5 * 5e-4
    path = frames[-1].measured_path
    assert path.shape == (19, 3) and np.all(path[:, 1] == 0.0)
    assert np.abs(path[-1] - frames[-1].true_tip).max() < 3 * 2.19e-3  # the picked tip, within pixels


def _rest_measurement(model: DeflectionModel, offset: float, stamp: float, frame: str = FRAME) -> TipMeasurement:
    tip = model.solve(np.zeros(6), FIELD).tip_position
    return TipMeasurement(tip + np.array([offset, 0.0, 0.0]), stamp, frame)


def test_measurements_are_checked(nominal: DeflectionModel) -> None:
    controller = FeedbackController(InverseSolver(nominal, seeds=0), FeedbackConfig(stale_after=0.5, max_jump=0.02))
    controller.set_field(FIELD)
    verdicts = [
        controller.add_measurement(_rest_measurement(nominal, 0.002, 1.0, frame="map"), 1.1),
        controller.add_measurement(TipMeasurement([np.nan, 0.0, 0.1], 1.0, FRAME), 1.1),
        controller.add_measurement(_rest_measurement(nominal, 0.002, 1.0), 1.6),
        controller.add_measurement(_rest_measurement(nominal, 0.030, 2.0), 2.1),
        controller.add_measurement(_rest_measurement(nominal, 0.002, 2.2), 2.3),
        controller.add_measurement(_rest_measurement(nominal, 0.002, 2.2), 2.3),
    ]
    assert [v.kind for v in verdicts] == ["frame", "not finite", "stale", "jump", "accepted", "out of order"]
    assert [v.warn for v in verdicts] == [True, True, True, True, False, False]
    assert "another" not in verdicts[0].message and "'map'" in verdicts[0].message
    assert "30.00 mm from the prediction" in verdicts[3].message
    state = controller.state(2.3)
    assert state.offset[0] == pytest.approx(0.002 * state.gain) and state.status == loop.NO_TARGET
    assert state.counts == {"frame": 1, "not finite": 1, "stale": 1, "jump": 1, "accepted": 1, "out of order": 1}
    with pytest.raises(ValueError, match="max_gain"):
        FeedbackConfig(max_gain=1.5)
    with pytest.raises(ValueError, match="stale_after"):
        FeedbackConfig(stale_after=0.0)
    with pytest.raises(ValueError, match="reference_weight"):
        FeedbackConfig(reference_weight=-0.01)


def test_the_loop_settles_on_the_as_built_catheter_within_limits_and_rate(
    nominal: DeflectionModel, as_built: DeflectionModel
) -> None:
    """Offline, simulated time: two targets the model misses by millimetres open loop."""
    currents = ([0.05, 0.05, 0.0, 0.08, -0.03, 0.03], [-0.06, 0.0, 0.03, 0.09, 0.03, 0.0])
    targets = [TargetStep(as_built.solve(c, FIELD).tip_position.copy(), 4.0) for c in currents]
    results = {}
    for feedback in (False, True):
        sim = ScannerSim(as_built, ScannerConfig(seed=1))
        config = FeedbackConfig(feedback=feedback, settle_timeout_frames=15)
        controller = FeedbackController(InverseSolver(nominal), config)
        results[feedback] = run_loop(sim, controller, targets)
    for open_run, closed_run in zip(results[False], results[True], strict=True):
        assert open_run.steady_error() > 1.5e-3  # the model alone misses
        assert closed_run.steady_error() < 0.6e-3
        assert settle_frame(closed_run.true_errors, 1e-3) is not None
        assert closed_run.final.status == loop.SETTLED
        assert open_run.final.status == loop.NOT_SETTLING  # the open loop does not claim to be there
        assert closed_run.max_rate <= 0.5 + 1e-9
        assert all(np.all(np.abs(r.frame.currents) <= 0.2) for r in closed_run.frames)


#: The settings of a controller that damps the swing through the currents (:mod:`.active_damping`).
DAMPED = {"observe_motion": True, "shaping": "none", "damp_modes": 2}


def _on_another_equilibrium(
    nominal: DeflectionModel, settings: dict | None = None
) -> tuple[FeedbackController, float, np.ndarray]:
    """A controller (``settings`` on top of the defaults) at a target's currents whose measurements
    land 30 mm from the prediction, three in a row: recovering. Returns it, the time, and the model's
    tip at rest."""
    settings = settings or {}
    dynamics = CatheterDynamics(nominal) if settings.get("observe_motion") else None
    controller = FeedbackController(InverseSolver(nominal), FeedbackConfig(resync_after=3, **settings), dynamics)
    controller.set_field(FIELD)
    target = nominal.solve([0.0, 0.0, 0.0, 0.1, 0.0, 0.0], FIELD).tip_position
    controller.set_target(target, None, 0.0)
    t = 0.0
    for _ in range(300):  # 3 s: the command reaches the target's currents
        t += 0.01
        controller.step(t)
    for stamp in t + np.array([0.1, 0.3, 0.5]):
        verdict = controller.add_measurement(
            TipMeasurement(target + np.array([0.03, 0.0, 0.0]), stamp, FRAME), stamp + 0.01
        )
        assert verdict.kind == "jump"
    t = stamp + 0.01
    assert controller.state(t).status == loop.RECOVERING
    return controller, t, nominal.solve(np.zeros(6), FIELD).tip_position


@pytest.mark.parametrize("settings", [{}, DAMPED], ids=["plain", "damping the swing"])
def test_a_catheter_on_another_equilibrium_is_brought_back_through_rest(nominal: DeflectionModel, settings) -> None:
    """Every measurement 30 mm from the prediction: back to rest, then the target again from rest. A
    controller that damps the swing adds no damping currents on the way: the coils reach zero."""
    controller, t, rest = _on_another_equilibrium(nominal, settings)
    for _ in range(5):
        t += 0.01
        controller.step(t)
    # An image on the way to rest shows the other equilibrium: used for nothing, not even the estimate.
    on_the_way = controller.model.solve(controller.commanded, FIELD).tip_position
    if settings:  # the model still swings there: the measurement agrees with its moving tip
        on_the_way = controller.observer.tip_at(t - 0.005)
    verdict = controller.add_measurement(TipMeasurement(on_the_way, t - 0.005, FRAME), t)
    assert verdict.accepted and np.all(controller.state(t).offset == 0.0)
    assert controller.state(t).status == loop.RECOVERING
    for _ in range(1000):  # the currents ramp down at the rate limit
        if not np.any(controller.commanded):
            break
        t += 0.01
        controller.step(t)
    assert not np.any(controller.commanded), controller.commanded
    if settings:
        assert "on the way to rest (a recovery): no damping" in controller.state(t).damping
        for _ in range(300):  # the model's swing dies out at rest
            t += 0.01
            controller.step(t)
        rest = controller.observer.tip_at(t)
    # One image at rest far from the model (an outlier of the tracking) is not the verdict on the model.
    verdict = controller.add_measurement(TipMeasurement(rest + np.array([0.03, 0.0, 0.0]), t + 0.001, FRAME), t + 0.002)
    assert verdict.kind == "jump" and controller.state(t + 0.002).status == loop.RECOVERING
    verdict = controller.add_measurement(TipMeasurement(rest, t + 0.003, FRAME), t + 0.004)  # an image at rest
    assert verdict.accepted and controller.state(t + 0.004).status != loop.RECOVERING
    command = controller.step(t + 0.01)
    assert command is not None and np.any(command)  # on the way to the target again
    assert controller.state(t).recoveries == 1


def test_a_catheter_the_model_misses_at_rest_is_held_there(nominal: DeflectionModel) -> None:
    """resync_after images in a row at rest farther than max_jump: the model does not describe it."""
    controller, t, rest = _on_another_equilibrium(nominal)
    while np.any(controller.commanded):
        t += 0.01
        controller.step(t)
    for k in range(3):
        stamp = t + 0.001 + 0.2 * k
        controller.add_measurement(TipMeasurement(rest + np.array([0.03, 0.0, 0.0]), stamp, FRAME), stamp + 0.001)
        status = controller.state(stamp + 0.001)
        assert status.status == (loop.NOT_SETTLING if k == 2 else loop.RECOVERING)
    assert "at rest the measured tip is 30.0 mm" in status.reason and "3 images in a row" in status.reason
    assert controller.step(stamp + 0.1) is None and not np.any(controller.commanded)  # held at rest


def test_a_tip_held_still_does_not_chase_the_tracking_noise(nominal: DeflectionModel) -> None:
    """At rest with the configured noise the filter's model holds: the gain keeps to its floor, and
    an innovation widens the prior (raising the gain) on about 1 % of the frames, not 11 %."""
    config = FeedbackConfig()
    controller = FeedbackController(InverseSolver(nominal, seeds=0), config)
    controller.set_field(FIELD)
    rest = nominal.solve(np.zeros(6), FIELD).tip_position
    noise = np.random.default_rng(7).normal(0.0, config.tracking_noise, (1000, 3))
    gains, offsets = [], []
    for k, n in enumerate(noise):
        stamp = 0.2 * (k + 1)
        assert controller.add_measurement(TipMeasurement(rest + n, stamp, FRAME), stamp + 0.01).accepted
        state = controller.state(stamp + 0.01)
        gains.append(state.gain)
        offsets.append(state.offset)
    steady = np.array(gains[100:])
    floor = float(np.median(steady))
    assert 0.1 < floor < 0.25
    widened = np.mean(steady > 1.2 * floor)
    assert widened < 0.03, f"the gain rose above its floor on {100 * widened:.1f} % of the frames"
    # A gain K on white noise leaves sigma sqrt(K / (2 - K)) on the estimate: 0.32 sigma at K = 0.19.
    spread = float(np.sqrt(np.mean(np.square(offsets[100:]))))
    assert spread < 0.4 * config.tracking_noise


def test_a_tip_passing_through_the_target_is_not_settled(nominal: DeflectionModel) -> None:
    """6 mm short, then 1.9 and 2.1 mm beyond: the mean error vector is 0.67 mm, but the tip is
    moving through the target. Settled only once each of the last frames is within what the noise
    allows a tip within the tolerance (1 mm + 3.37 x 0.5 mm)."""
    controller = FeedbackController(InverseSolver(nominal, seeds=0), FeedbackConfig(feedback=False))
    controller.set_field(FIELD)
    rest = nominal.solve(np.zeros(6), FIELD).tip_position
    controller.set_target(rest, None, 0.0)
    statuses, means = [], []
    for k, dx in enumerate([-6.0e-3, 1.9e-3, 2.1e-3, 0.3e-3, -0.2e-3, 0.1e-3]):
        stamp = 0.2 * (k + 1)
        measured = TipMeasurement(rest + np.array([dx, 0.0, 0.0]), stamp, FRAME)
        assert controller.add_measurement(measured, stamp + 0.01).accepted
        state = controller.state(stamp + 0.01)
        statuses.append(state.status)
        means.append(state.mean_error)
    assert means[2] == pytest.approx(0.667e-3, abs=1e-6)  # within the tolerance...
    assert statuses[:4] == [loop.SETTLING] * 4  # ...but not settled while the tip passes through
    assert statuses[4:] == [loop.SETTLED] * 2  # 2.1, 0.3, -0.2 mm: within the noise's bound; then all close


def test_target_lists_are_validated(tmp_path: Path) -> None:
    path = tmp_path / "targets.yaml"
    path.write_text("targets:\n  - {position: [-0.03, 0.0, 0.15], dwell: 2}\n"
                    "  - {position: [0.02, 0.0, 0.15], dwell: 1.5, direction: [0, 0, 2]}\n")  # fmt: skip
    targets = load_targets(path)
    assert targets.frame == FRAME and targets.duration == 3.5
    assert targets.steps[1].direction.tolist() == [0.0, 0.0, 1.0]
    for data, message in (
        ({"targets": []}, "non-empty list"),
        ({"targets": [{"position": [0, 0], "dwell": 1}]}, r"targets\[0\].position"),
        ({"targets": [{"position": [0, 0, 0.1], "dwell": -1}]}, r"targets\[0\].dwell"),
        ({"targets": [{"position": [0, 0, 0.1]}]}, "missing key"),
        ({"targets": [{"position": [0, 0, 0.1], "dwell": 1, "direction": [0, 0, 0]}]}, "zero vector"),
        ({"frame": "", "targets": [{"position": [0, 0, 0.1], "dwell": 1}]}, "frame"),
    ):
        with pytest.raises(ValueError, match=message):
            targets_from_dict(data, "t.yaml")


def test_near_the_edge_of_reach_the_currents_do_not_wander_with_the_noise(nominal: DeflectionModel) -> None:
    """A tip held on a target 0.8 mm inside the reach sphere, tracked with 0.5 mm of noise (the
    catheter is the model): each correction chases the noise, in the Jacobian's weak directions
    with large current changes. The pull towards the inverse's currents halves how far they
    wander, and the tip is no farther from the target for it."""
    target = nominal.solve([0.054, 0.156, -0.156, -0.052, -0.1, -0.008], FIELD).tip_position
    assert np.linalg.norm(target) > 0.157  # L = 0.158 m
    wander, error = {}, {}
    for weight in (0.0, 0.01):
        controller = FeedbackController(InverseSolver(nominal), FeedbackConfig(reference_weight=weight))
        controller.set_field(FIELD)
        controller.set_target(target, None, 0.0)
        t = 0.0
        for _ in range(300):  # 3 s: the command reaches the target's currents
            t += 0.01
            controller.step(t)
        reference = controller.last_result.current_vector
        catheter = controller.last_result.solution
        noise = np.random.default_rng(3).normal(0.0, 5e-4, (100, 3))
        deviations, errors = [], []
        for n in noise:  # 5 Hz, no latency
            catheter = nominal.solve(controller.commanded, FIELD, initial=catheter)
            assert controller.add_measurement(TipMeasurement(catheter.tip_position + n, t, FRAME), t + 0.001).accepted
            for _ in range(20):
                t += 0.01
                controller.step(t)
            deviations.append(np.max(np.abs(controller.commanded - reference)))
            errors.append(np.linalg.norm(catheter.tip_position - target))
        assert controller.state(t).status == loop.SETTLED
        wander[weight] = float(np.sqrt(np.mean(np.square(deviations[20:]))))
        error[weight] = float(np.sqrt(np.mean(np.square(errors[20:]))))
    assert wander[0.01] < 0.7 * wander[0.0], wander
    assert error[0.01] <= 1.05 * error[0.0], error


# --------------------------------------------------------------------------- the controller's parts


def test_the_filter_trusts_a_fresh_destination_averages_a_still_one_and_stops_at_its_bound() -> None:
    config = FeedbackConfig()
    error_filter = ModelErrorFilter(config)
    destination = np.array([0.0, 0.0, 0.15])
    assert not error_filter.update(np.array([2e-3, 0.0, 0.0]), destination, destination)
    noise = config.tracking_noise**2
    prior = config.model_error**2 + config.model_error_drift**2  # a fresh destination: the prior alone
    first = prior / (prior + noise)
    assert error_filter.gain == pytest.approx(first) and first > config.max_gain
    assert error_filter.offset == pytest.approx([first * 2e-3, 0.0, 0.0])
    for _ in range(50):  # the tip held still, the innovation the noise's size: the gain falls to its floor
        error_filter.update(np.array([config.tracking_noise, 0.0, 0.0]) * 0.5, destination, destination)
    assert error_filter.gain < 0.25
    assert error_filter.update(np.array([0.1, 0.0, 0.0]), destination, destination)  # beyond max_offset
    assert np.linalg.norm(error_filter.offset) == pytest.approx(config.max_offset)
    error_filter.reset()
    assert not np.any(error_filter.offset) and error_filter.variance == config.model_error**2
    assert error_filter.correlation(config.model_error_length) == pytest.approx(math.exp(-0.5))


def test_the_history_predicts_for_the_command_in_force_once(nominal: DeflectionModel) -> None:
    history = CommandHistory(nominal, keep_for=1.5)
    field = nominal.field_vector(FIELD)
    first, second = np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0])
    history.record(1.0, first, None)
    history.record(2.0, second, None)
    assert not np.any(history.at(1.0).currents)  # strictly before: zero currents still in force at 1 s
    assert history.at(1.5).currents.tolist() == first.tolist() and history.at(9.0).currents.tolist() == second.tolist()
    command = history.at(1.5)
    predicted = history.prediction(command, field, None)
    assert predicted.converged and predicted.currents.tolist() == first.tolist()
    assert history.prediction(command, field, None) is predicted  # solved once
    known = nominal.solve(second, FIELD)
    assert history.prediction(history.at(2.5), field, known) is known  # the desired command's own equilibrium
    history.forget_solutions()
    assert history.at(1.5).solution is None
    history.record(4.0, second * 0.5, None)  # 1 s is beyond keep_for: gone, but 2 s was in force until 4 s
    assert history.at(1.5).currents.tolist() == second.tolist()


def test_the_rate_limit_moves_every_current_in_proportion_within_the_limits() -> None:
    limiter = RateLimiter(np.array([0.2, 0.2]), max_rate=0.5, max_interval=0.1)
    desired = np.array([0.2, -0.1])
    assert limiter.step(desired, 0.0) is None  # the first step has no interval to credit
    command = limiter.step(desired, 0.01)
    assert command == pytest.approx([0.005, -0.0025])  # the largest change at the rate, the other in proportion
    assert limiter.ramping(desired) and not limiter.at_limit
    command = limiter.step(desired, 5.0)  # a late timer is credited max_interval only
    assert command == pytest.approx([0.055, -0.0275])
    assert limiter.step(desired, 5.0) is None  # no time passed
    t, previous = 5.0, command
    while limiter.ramping(desired):
        t += 0.1
        command = limiter.step(desired, t)
        assert np.max(np.abs(command - previous)) <= 0.5 * 0.1 + 1e-15
        previous = command
    assert t == pytest.approx(5.3) and limiter.commanded.tolist() == desired.tolist() and limiter.at_limit
    assert limiter.step(desired, 7.0) is None  # there: no change


def test_the_corrector_step_is_the_bounded_damped_least_squares_problem() -> None:
    """The step, now the inverse's (dls on boxqp), solves the same problem scipy's bounded least
    squares did: argmin |J d - r|^2 + (c|J|)^2 |d|^2 + (w|J|)^2 |i + d - i_ref|^2 within the limits."""
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(5)
    model = DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), segments=6)
    corrector = Corrector(model, damping=0.02, steps=6, tolerance=1e-5)
    limits = corrector.max_currents
    for _ in range(50):
        jacobian = rng.normal(0.0, 0.5, (3, 6))
        residual = rng.normal(0.0, 0.02, 3)
        currents = rng.uniform(-1.0, 1.0, 6) * limits
        reference = rng.uniform(-1.0, 1.0, 6) * limits
        damping, pull = rng.choice([0.02, 0.08, 1.28]), rng.choice([0.0, 0.01, 0.1])
        scale = np.linalg.norm(jacobian)
        rows, rhs = [jacobian, damping * scale * np.eye(6)], [residual, np.zeros(6)]
        if pull > 0.0:
            rows.append(pull * scale * np.eye(6))
            rhs.append(pull * scale * (reference - currents))
        lower, upper = np.minimum(-limits - currents, 0.0), np.maximum(limits - currents, 0.0)
        expected = lsq_linear(np.vstack(rows), np.concatenate(rhs), bounds=(lower, upper), method="bvls").x
        step = corrector.step(jacobian, residual, currents, damping, pull, reference)
        assert np.all(step >= lower) and np.all(step <= upper)
        np.testing.assert_allclose(step, expected, atol=1e-10)


def test_the_corrector_brings_the_tip_to_a_nearby_aim(nominal: DeflectionModel) -> None:
    corrector = Corrector(nominal, damping=0.02, steps=6, tolerance=1e-5)
    start = nominal.solve([0.0, 0.0, 0.0, 0.1, 0.02, 0.0], FIELD)
    aim = start.tip_position + np.array([1e-3, -5e-4, 0.0])
    error = float(np.linalg.norm(aim - start.tip_position))
    solution, reached = corrector.descend(start, aim, error, nominal.field_vector(FIELD), 0.0, None)
    assert reached < 0.1 * error and reached == pytest.approx(np.linalg.norm(aim - solution.tip_position))
    assert solution.converged and solution.stable


def test_recovery_once_per_target_then_holds_at_rest() -> None:
    recovery = Recovery(resync_after=3, max_jump=0.02)
    assert [recovery.on_jump(0.03, at_rest=False) for _ in range(3)] == [False, False, True]
    recovery.start("3 jumps")
    assert recovery.active and recovery.count == 1 and not recovery.gave_up
    assert not recovery.on_agreement(at_rest=False)  # not at rest yet: still on the way
    assert recovery.on_agreement(at_rest=True) and not recovery.active
    recovery.start("again")  # the second time for one target
    assert "left the model's equilibrium again (again)" in recovery.gave_up
    recovery.new_target()
    assert recovery.count == 0 and not recovery.gave_up
    recovery.start("once more")
    assert [recovery.on_jump(0.03, at_rest=True) for _ in range(3)] == [False, False, False]
    assert "at rest the measured tip is 30.0 mm" in recovery.gave_up and "3 images in a row" in recovery.gave_up


def test_settling_needs_every_recent_frame_close_and_leaves_at_twice_the_tolerance() -> None:
    settling = Settling(tolerance=1e-3, frames=3, tracking_noise=5e-4)
    settling.new_target(1.0)
    settling.count(0.9)  # before the target: not counted
    for stamp in (1.2, 1.2, 1.4):  # the same image twice counts once
        settling.count(stamp)
    assert settling.frames_since_target == 2
    settling.add(np.array([5e-3, 0.0, 0.0]), 0.9)  # taken before the target: not its error
    assert settling.mean_error is None
    for k in range(3):
        settling.add(np.array([0.5e-3, 0.0, 0.0]), 1.2 + 0.2 * k)
    assert settling.settled and settling.mean_error == pytest.approx(0.5e-3)
    for k in range(3):  # 1.5 mm: beyond the tolerance, within twice it
        settling.add(np.array([1.5e-3, 0.0, 0.0]), 2.0 + 0.2 * k)
    assert settling.settled
    settling.add(np.array([9e-3, 0.0, 0.0]), 3.0)
    assert not settling.settled
    settling.new_target(4.0)
    assert not settling.settled and settling.mean_error is None and settling.frames_since_target == 0


def test_settling_waits_for_the_swing_the_model_predicts() -> None:
    """With a swing tolerance, errors within the tolerance are settled only while the predicted
    swing of the last frames is within it too (an unknown one never is); without, it is not judged."""
    judged, plain = Settling(1e-3, 3, 5e-4, swing_tolerance=3e-4), Settling(1e-3, 3, 5e-4)
    error = np.array([0.5e-3, 0.0, 0.0])
    for k, swing in enumerate((1e-3, 0.2e-3, 0.2e-3)):
        judged.add(error, 0.2 * k, swing=swing)
        plain.add(error, 0.2 * k, swing=swing)
    assert plain.settled and not plain.swinging
    assert not judged.settled and judged.swinging and judged.predicted_swing == pytest.approx(1e-3)
    facts = Facts(has_target=True, failure="", gave_up="", recovering="", since_accepted=0.1, settled=False,
                  out_of_reach=False, aim_error=0.0, mean_error=judged.mean_error, frames_since_target=3,
                  feedback=True, stale_after=0.5, settle_tolerance=1e-3, settle_timeout_frames=20,
                  swinging=judged.swinging, predicted_swing=judged.predicted_swing, settle_swing=3e-4)  # fmt: skip
    assert decide(facts) == (Mode.SETTLING, "3 frames since the target; measured error 0.50 mm; the model predicts "
                             "the catheter still swings by 1.00 mm (settle_swing 0.3 mm)")  # fmt: skip
    judged.add(error, 0.6, swing=0.1e-3)  # the 1 mm swing has left the last three frames
    assert judged.settled and judged.predicted_swing == pytest.approx(0.2e-3)
    judged.add(error, 0.8, swing=math.inf)  # the model's motion not known: not settled
    assert not judged.settled
    with pytest.raises(ValueError, match="settle_swing needs observe_motion"):
        FeedbackConfig(settle_swing=3e-4)
    with pytest.raises(ValueError, match="settle_swing must be >= 0"):
        FeedbackConfig(settle_swing=-1e-4, observe_motion=True)


def test_the_mode_is_decided_in_one_order() -> None:
    everything = Facts(has_target=True, failure="the inverse failed", gave_up="held at rest", recovering="3 jumps",
                       since_accepted=math.inf, settled=True, out_of_reach=True, aim_error=2e-3, mean_error=5e-4,
                       frames_since_target=30, feedback=True, stale_after=0.5, settle_tolerance=1e-3,
                       settle_timeout_frames=20)  # fmt: skip
    assert decide(dataclasses.replace(everything, has_target=False))[0] is Mode.NO_TARGET
    order = [  # each mode holds while its fact does, whatever the later ones say; then the fact goes
        ({"failure": ""}, Mode.FAILED),
        ({"gave_up": ""}, Mode.NOT_SETTLING),
        ({"recovering": ""}, Mode.RECOVERING),
        ({"since_accepted": 0.1}, Mode.NO_MEASUREMENT),
        ({"settled": False}, Mode.SETTLED),
        ({"out_of_reach": False}, Mode.OUT_OF_REACH),
        ({"frames_since_target": 20}, Mode.NOT_SETTLING),
    ]
    facts = everything
    for change, mode in order:
        assert decide(facts)[0] is mode, mode
        facts = dataclasses.replace(facts, **change)
    assert decide(facts) == (Mode.SETTLING, "20 frames since the target; measured error 0.50 mm")
    assert "none yet" in decide(dataclasses.replace(everything, failure="", gave_up="", recovering=""))[1]
    assert {m.value for m in Mode} == set(loop.STATUSES)
