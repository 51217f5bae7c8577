"""The feedback weighed by the tracker's covariance (``use_covariance``): the core and the node.

An axis the images do not measure (a huge variance) keeps its model-error estimate: the
tracker's noise there moves neither the estimate nor the correction, while the measured
axes converge as before; the settle test judges only the measured directions and says so;
the node reads ``catheter/measured_tip_cov`` in place of ``catheter/measured_tip``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import MagneticField

from magcath_ros.control import FeedbackConfig, FeedbackController, TipMeasurement
from magcath_ros.control.mode import Facts, Mode, decide
from magcath_ros.control.model_error import ModelErrorFilter
from magcath_ros.control.settling import Settling
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
from magcath_ros.nodes import conversions
from magcath_ros.nodes.feedback import FeedbackNode
from magcath_ros.nodes.tracker import pose_with_covariance

ROOT = Path(__file__).resolve().parents[1]
FIELD = (-3.0, 0.0, 0.0)
FRAME = "catheter_base"
MODEL_ERROR = np.array([1.5e-3, 0.0, -1.0e-3])  # m: where the "catheter" puts the tip off the model's
IN_PLANE_SIGMA = 2e-4  # m: x and z, as the tracker measures them in a coronal slice
UNMEASURED = np.diag([IN_PLANE_SIGMA**2, 0.05**2, IN_PLANE_SIGMA**2])  # m^2: y not measured at all


@pytest.fixture(scope="module")
def nominal() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), segments=27)


def _loop(model: DeflectionModel, use_covariance: bool, y_seed: int, frames: int = 12) -> FeedbackController:
    """The controller on a virtual catheter (the model's tip for the command in force, plus
    MODEL_ERROR), its x and z measured with the same small noise, its y with 3 mm of noise
    drawn from ``y_seed``; each measurement carries the covariance UNMEASURED."""
    controller = FeedbackController(InverseSolver(model, seeds=0), FeedbackConfig(use_covariance=use_covariance))
    controller.set_field(FIELD)
    target = model.solve([0.02, 0.0, 0.0, 0.03, -0.01, 0.01], FIELD).tip_position
    controller.set_target(target, None, 0.0)
    in_plane = np.random.default_rng(1).normal(0.0, IN_PLANE_SIGMA, (frames, 3))
    out_of_plane = np.random.default_rng(y_seed).normal(0.0, 3e-3, frames)
    t = 0.0
    for k in range(frames):
        for _ in range(20):  # 5 Hz frames, the controller stepped every 10 ms
            controller.step(t)
            t = round(t + 0.01, 6)
        tip = model.solve(controller.commanded, FIELD).tip_position + MODEL_ERROR
        noise = np.array([in_plane[k, 0], out_of_plane[k], in_plane[k, 2]])
        verdict = controller.add_measurement(TipMeasurement(tip + noise, t, FRAME, UNMEASURED), t + 0.005)
        assert verdict.accepted, verdict
    for _ in range(20):
        controller.step(t)
        t = round(t + 0.01, 6)
    return controller


def test_an_unmeasured_axis_noise_moves_neither_the_estimate_nor_the_correction(nominal: DeflectionModel) -> None:
    first, second = _loop(nominal, True, y_seed=2), _loop(nominal, True, y_seed=3)
    for controller in (first, second):
        offset = controller.state(10.0).offset
        assert np.abs(offset[[0, 2]] - MODEL_ERROR[[0, 2]]).max() < 3e-4, offset  # the measured axes converge
        assert abs(offset[1]) < 1e-4, offset  # y keeps its prior: 0
    # The corrections of the two runs differ only by what 3 mm of y noise moved: nothing.
    tips = [nominal.solve(c.planner.desired, FIELD).tip_position for c in (first, second)]
    assert np.linalg.norm(tips[0] - tips[1]) < 1e-4, tips
    # Without the covariance the same y noise does move the estimate (the test can fail).
    plain = [_loop(nominal, False, y_seed=seed).state(10.0).offset[1] for seed in (2, 3)]
    assert min(abs(y) for y in plain) > 3e-4, plain  # 0.4 and 0.6 mm, against < 0.1 mm weighed


def test_the_weighted_filter_equals_the_isotropic_one_for_an_isotropic_covariance() -> None:
    """With C = tracking_noise^2 I the matrix gain is the scalar one: same estimate and gain."""
    config = FeedbackConfig()
    isotropic, weighted = ModelErrorFilter(config), ModelErrorFilter(config)
    destination = np.array([0.0, 0.0, 0.15])
    rng = np.random.default_rng(5)
    for k in range(30):
        innovation = np.array([2e-3, -1e-3, 0.5e-3]) + rng.normal(0.0, config.tracking_noise, 3) - isotropic.offset
        moved = destination + np.array([0.01 * (k % 7 == 0), 0.0, 0.0])
        isotropic.update(innovation, moved, moved)
        weighted.update_weighted(innovation, moved, moved, config.tracking_noise**2 * np.eye(3))
        assert weighted.offset == pytest.approx(isotropic.offset, abs=1e-12)
        assert weighted.gain == pytest.approx(isotropic.gain, rel=1e-9)
        assert weighted.covariance == pytest.approx(isotropic.variance * np.eye(3), rel=1e-9, abs=1e-18)


def test_settling_judges_only_the_measured_directions_and_says_so() -> None:
    """5 mm off in y, which the images do not measure, and on the target in x-z: with the
    covariance the loop is settled in the measured directions, and its reason says that y is
    not judged; without it (or with y measured) the same errors are not settled."""
    error = np.array([0.2e-3, 5e-3, -0.1e-3])
    measured_y = np.diag([IN_PLANE_SIGMA**2, IN_PLANE_SIGMA**2, IN_PLANE_SIGMA**2])
    weighted, plain, measured = Settling(1e-3, 3, 5e-4), Settling(1e-3, 3, 5e-4), Settling(1e-3, 3, 5e-4)
    for k in range(3):
        weighted.add(error, 0.2 * k, UNMEASURED)
        plain.add(error, 0.2 * k)
        measured.add(error, 0.2 * k, measured_y)
    assert weighted.settled and weighted.mean_error == pytest.approx(np.hypot(0.2e-3, 0.1e-3))
    assert weighted.unmeasured_sigma == pytest.approx(0.05)
    assert not plain.settled and not measured.settled and measured.unmeasured_sigma == 0.0
    controller_facts = dict(has_target=True, failure="", gave_up="", recovering="", since_accepted=0.1,
                            settled=True, out_of_reach=False, aim_error=0.0, mean_error=weighted.mean_error,
                            frames_since_target=3, feedback=True, stale_after=0.5, settle_tolerance=1e-3,
                            settle_timeout_frames=20)  # fmt: skip
    mode, reason = decide(Facts(**controller_facts, unmeasured_sigma=weighted.unmeasured_sigma))
    assert mode is Mode.SETTLED and "in the measured directions" in reason and "50.0 mm" in reason
    mode, reason = decide(Facts(**controller_facts))
    assert mode is Mode.SETTLED and "measured directions" not in reason


def test_a_bad_covariance_is_not_used(nominal: DeflectionModel) -> None:
    controller = FeedbackController(InverseSolver(nominal, seeds=0), FeedbackConfig(use_covariance=True))
    controller.set_field(FIELD)
    rest = nominal.solve(np.zeros(6), FIELD).tip_position
    bad = np.diag([1e-6, -1e-6, 1e-6])  # not positive semidefinite
    verdict = controller.add_measurement(TipMeasurement(rest, 1.0, FRAME, bad), 1.01)
    assert verdict.kind == "not finite" and "covariance" in verdict.message and verdict.warn
    verdict = controller.add_measurement(TipMeasurement(rest, 1.0, FRAME, np.full((3, 3), np.nan)), 1.01)
    assert verdict.kind == "not finite"
    assert controller.add_measurement(TipMeasurement(rest, 1.0, FRAME, UNMEASURED), 1.01).accepted


# --------------------------------------------------------------------------- the node


def _params(**values: Any) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in values.items()]


def test_the_node_reads_the_tracker_covariance_topic(executor, make_node, spin_until) -> None:
    """With use_covariance the node listens to catheter/measured_tip_cov (not measured_tip): a
    tip 2 mm off in x and 6 mm off in an unmeasured y moves the estimate in x only."""
    feedback = make_node(FeedbackNode, parameter_overrides=_params(use_covariance=True))
    probe = make_node("probe")
    field = probe.create_publisher(MagneticField, "magnetic_field", 10)
    tips = probe.create_publisher(PoseWithCovarianceStamped, "catheter/measured_tip_cov", 10)
    plain = probe.create_publisher(PoseStamped, "catheter/measured_tip", 10)
    reached: list[PoseStamped] = []
    probe.create_subscription(PoseStamped, "catheter/target_tip_reached", reached.append, 10)
    assert spin_until(executor, lambda: field.get_subscription_count() > 0, 10.0)
    msg = MagneticField()
    msg.header.frame_id = FRAME
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = FIELD
    field.publish(msg)
    assert spin_until(executor, lambda: feedback.has_field and tips.get_subscription_count() > 0, 10.0)
    assert plain.get_subscription_count() == 0  # measured_tip is not read with use_covariance
    rest = feedback.model.solve(np.zeros(6), FIELD).tip_position  # the prediction: nothing commanded yet
    stamp = conversions.time_msg(probe.get_clock().now().nanoseconds)
    tips.publish(pose_with_covariance(rest + np.array([2e-3, 6e-3, 0.0]), UNMEASURED, FRAME, stamp))
    assert spin_until(executor, lambda: sum(feedback.state.counts.values()) == 1, 10.0)
    state = feedback.state
    assert state.counts == {"accepted": 1}
    assert state.offset[0] > 1.5e-3 and abs(state.offset[1]) < 1e-4, state.offset  # x learnt, y not (< 2 %)
    assert feedback.controller.filter.covariance[1, 1] > 0.5 * feedback.controller.config.model_error**2
    assert spin_until(executor, lambda: len(reached) == 1, 5.0)  # the reached tip, as a PoseStamped
    assert np.allclose(conversions.pose_arrays(reached[0])[0][0], rest + np.array([2e-3, 6e-3, 0.0]))
