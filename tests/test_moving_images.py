"""MR images of the moving catheter (the simulator's ``dynamics`` with ``images``): each image
is rendered from the catheter's state at its acquisition instant, the quasi-static images as
before, and the simulator node with both publishes images that the tracker node tracks."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, JointState

from magcath_ros.control import ScannerConfig, ScannerSim
from magcath_ros.control.moving_catheter import MovingCatheter
from magcath_ros.control.scanner import TrackingFrame
from magcath_ros.control.scanner_images import ImagingConfig, ScannerImages
from magcath_ros.imaging.render import render, scene_from_pose, scene_from_solution
from magcath_ros.imaging.slices import CORONAL, SAGITTAL
from magcath_ros.imaging.tracker import Tracker
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.nodes import conversions
from magcath_ros.nodes.scanner_sim import ScannerSimNode
from magcath_ros.nodes.tracker import TrackerNode

ROOT = Path(__file__).resolve().parents[1]
FIELD = np.array([-3.0, 0.0, 0.0])
CURRENTS = np.array([0.1, 0.0, 0.0, 0.15, 0.0, 0.0])  # A: both sets' axial coils, a bend in the coronal plane
PLAN = (CORONAL, SAGITTAL)


def _params(**values: Any) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in values.items()]


@pytest.fixture(scope="module")
def as_built() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), segments=27)


def _frame(index: int, shape, currents: np.ndarray) -> TrackingFrame:
    return TrackingFrame(index=index, image_time=0.0, delivery_time=0.0, true_tip=shape.tip,
                         measured_tip=shape.tip, measured_path=None, true_positions=shape.positions,
                         currents=currents, converged=shape.converged, true_rotations=shape.rotations)  # fmt: skip


def test_the_moving_catheter_at_rest_is_imaged_as_its_static_equilibrium(as_built) -> None:
    # The moving catheter starts at rest in the equilibrium of the currents at its start: its image
    # (from its state's shape and frames) is the static Solution's, noise and all.
    moving = MovingCatheter(as_built, FIELD, lambda t: CURRENTS, step=0.01)
    at_rest = moving.shape(0.0)
    assert at_rest.converged and at_rest.rotations is not None
    imager = ScannerImages(as_built, ImagingConfig(slices=PLAN, seed=2))
    dynamic = imager.images(_frame(5, at_rest, CURRENTS), FIELD)
    static = imager.images_of(as_built.solve(CURRENTS, FIELD), 5, PLAN)
    unloaded = imager.images_of(as_built.solve(np.zeros(6), FIELD), 5, PLAN)
    for frame_id in ("coronal", "sagittal"):
        np.testing.assert_allclose(dynamic[frame_id], static[frame_id], atol=1e-5)
        # ... and the currents' voids are in it: not the image of the unloaded catheter.
        assert np.max(np.abs(dynamic[frame_id] - unloaded[frame_id])) > 0.5


def test_a_swinging_catheter_is_imaged_where_it_is_not_at_its_equilibrium(as_built) -> None:
    sim = ScannerSim(as_built, ScannerConfig(frame_rate=10.0, latency_frames=0, dynamics=True))
    sim.command(CURRENTS, 0.0)
    equilibrium = as_built.solve(CURRENTS, FIELD).tip_position
    imager = ScannerImages(as_built, ImagingConfig(slices=PLAN, seed=1))
    tracker = Tracker(DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), 27), PLAN)
    checked = 0
    for k in range(1, 8):
        for frame in sim.advance(0.1 * k):
            assert frame.converged and frame.solution is None and frame.true_rotations is not None
            result = tracker.track(imager.images(frame, FIELD), frame.currents, FIELD)
            off_equilibrium = np.linalg.norm(frame.true_tip - equilibrium)
            # Past the first fast swing (the tracker fits the model's shape near the equilibrium, which
            # the first 0.3 s of the step are far from), images where the tip is mm away from its
            # equilibrium: the tracker finds it where it moved to, not at the equilibrium.
            if frame.image_time >= 0.35 and off_equilibrium > 3e-3:
                assert result.ok, result.reason
                assert np.linalg.norm(np.asarray(result.tip) - frame.true_tip) < 1e-3, frame.index
                checked += 1
    assert checked >= 2


def test_the_quasi_static_images_are_those_of_the_equilibrium_bit_for_bit(as_built) -> None:
    sim = ScannerSim(as_built, ScannerConfig(frame_rate=10.0, latency_frames=0))
    sim.command(CURRENTS, 0.0)
    (frame,) = sim.advance(0.3)[-1:]
    solution = frame.solution
    assert solution is not None and frame.converged
    # The pose path builds the very scene of the solution path from the same arrays ...
    by_solution = scene_from_solution(as_built, solution)
    by_pose = scene_from_pose(as_built, solution.positions, solution.rotations, solution.currents, solution.field)
    for name in ("centreline", "radii", "dipole_positions", "dipole_moments", "field"):
        np.testing.assert_array_equal(getattr(by_pose, name), getattr(by_solution, name))
    # ... and a quasi-static frame is rendered from its equilibrium, whatever field is passed beside it.
    config = ImagingConfig(slices=PLAN, seed=2)
    images = ScannerImages(as_built, config).images(frame, -FIELD)
    for j, plane in enumerate(PLAN):
        rng = np.random.default_rng([config.seed, frame.index, 2, j])
        np.testing.assert_array_equal(images[plane.frame_id], render(plane, config.shape, by_solution, rng))


def test_an_image_averaged_over_an_acquisition_window_is_refused(as_built, make_node) -> None:
    sim = ScannerSim(as_built, ScannerConfig(frame_rate=10.0, latency_frames=0, dynamics=True, acquisition_time=0.05))
    sim.command(CURRENTS, 0.0)
    (frame,) = sim.advance(0.2)[-1:]
    assert frame.true_rotations is None  # a mean shape has no frames
    with pytest.raises(ValueError, match="acquisition window"):
        ScannerImages(as_built).images(frame, FIELD)
    with pytest.raises(ValueError, match="acquisition_time: 0"):
        make_node(ScannerSimNode, parameter_overrides=_params(segments=27, images=True, dynamics=True,
                                                              acquisition_time=0.05))  # fmt: skip


def test_the_simulator_images_the_moving_catheter_and_the_tracker_tracks_it(executor, make_node, spin_until) -> None:
    sim = make_node(ScannerSimNode, parameter_overrides=_params(segments=27, frame_rate=5.0, seed=3, images=True,
                                                                dynamics=True))  # fmt: skip
    assert sim.sim.moving is not None
    tracker = make_node(TrackerNode)
    probe = make_node("probe")
    commands = probe.create_publisher(JointState, "coil_currents_cmd", 10)
    images: list[Image] = []
    tracked: list[PoseStamped] = []
    true_tips: dict[int, np.ndarray] = {}
    probe.create_subscription(Image, "mri/image", images.append, 10)
    probe.create_subscription(PoseStamped, "catheter/measured_tip", tracked.append, 100)
    probe.create_subscription(
        PoseStamped, "catheter/true_tip",
        lambda m: true_tips.__setitem__(conversions.stamp_ns(m.header.stamp), conversions.pose_arrays(m)[0][0]), 500,
    )  # fmt: skip
    assert spin_until(executor, lambda: tracked and commands.get_subscription_count() > 0, 30.0), tracker.stats
    rest = sim.sim.moving.state.tip.copy()
    commands.publish(JointState(name=list(sim.sim.coil_names), effort=[float(c) for c in CURRENTS]))
    since = len(tracked)

    def compared() -> list[tuple[np.ndarray, np.ndarray]]:
        """(tracked, true) tips of the images after the command, the true tip at the image's instant."""
        pairs = [(conversions.pose_arrays(m)[0][0], true_tips.get(conversions.stamp_ns(m.header.stamp)))
                 for m in tracked[since:]]  # fmt: skip
        return [(a, b) for a, b in pairs if b is not None]

    # The step swings the tip tens of mm; after the first fast swing (about 0.5 s, 3 images) the tracked
    # tip of every image is the moving tip at that image's instant.
    assert spin_until(executor, lambda: len(compared()) >= 8, 60.0), (len(tracked), len(true_tips), tracker.stats)
    pairs = compared()
    assert np.linalg.norm(pairs[-1][1] - rest) > 0.02  # it moved
    errors = [float(np.linalg.norm(a - b)) for a, b in pairs[3:]]
    assert max(errors) < 1e-3, np.round(1e3 * np.array(errors), 2)
    publishers = probe.get_publishers_info_by_topic("/catheter/measured_tip")
    assert [p.node_name for p in publishers] == [tracker.get_name()]  # the images' tip, no ideal sensor
