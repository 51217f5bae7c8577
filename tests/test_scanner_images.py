"""The simulated scanner's MR images: the images switch of catheter_scanner_sim and control/scanner_images.py."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import String

from magcath_ros.control.scanner import ScannerConfig, ScannerSim
from magcath_ros.control.scanner_images import ImagingConfig, ScannerImages
from magcath_ros.control.slice_follower import slice_through
from magcath_ros.imaging.slices import CORONAL, SAGITTAL
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.nodes import conversions, slice_parameters
from magcath_ros.nodes.images import image_array
from magcath_ros.nodes.scanner_sim import PARAMETERS, ScannerSimNode

ROOT = Path(__file__).resolve().parents[1]


def _params(**values: Any) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in values.items()]


def test_the_simulator_publishes_an_image_per_slice_and_its_plan_instead_of_the_ideal_tip(
    executor, make_node, spin_until
) -> None:
    plan = (CORONAL, SAGITTAL)
    overrides = [
        *_params(segments=30, frame_rate=10.0, images=True, dynamics=False),
        *slice_parameters.slice_overrides(plan),
    ]
    sim = make_node(ScannerSimNode, parameter_overrides=overrides)
    probe = make_node("probe")
    images: list[Image] = []
    plans: list[String] = []
    tips: list[PoseStamped] = []
    true_tips: list[PoseStamped] = []
    paths: list[PathMsg] = []
    probe.create_subscription(Image, "mri/image", images.append, 100)
    probe.create_subscription(String, "mri/slice_plan", plans.append, slice_parameters.plan_qos())
    probe.create_subscription(PoseStamped, "catheter/measured_tip", tips.append, 10)
    probe.create_subscription(PathMsg, "catheter/measured_path", paths.append, 10)
    probe.create_subscription(PoseStamped, "catheter/true_tip", true_tips.append, 100)

    def frame_ids_by_stamp() -> dict[int, list[str]]:
        out: dict[int, list[str]] = {}
        for msg in images:
            out.setdefault(conversions.stamp_ns(msg.header.stamp), []).append(msg.header.frame_id)
        return out

    def imaged_frames() -> list[list[str]]:
        true_stamps = {conversions.stamp_ns(m.header.stamp) for m in true_tips}
        return [sorted(ids) for stamp, ids in frame_ids_by_stamp().items() if stamp in true_stamps]

    ok = spin_until(executor, lambda: plans and sum(f == ["coronal", "sagittal"] for f in imaged_frames()) >= 2, 20.0)
    assert ok, (imaged_frames(), frame_ids_by_stamp(), len(true_tips), len(plans))
    assert slice_parameters.plan_from_text(plans[0].data) == plan  # latched: heard though it came first
    assert all(len(set(ids)) == len(ids) <= 2 for ids in frame_ids_by_stamp().values())  # one image per slice
    for msg in images:
        pixels = image_array(msg)
        assert pixels.shape == (128, 128) and msg.encoding == "32FC1"
        assert 0.8 < float(np.median(pixels)) < 1.2  # water, at SNR 20
    assert not tips and not paths and sim.tip_publisher is None and sim.path_publisher is None  # no ideal sensor


def test_the_images_are_rendered_from_the_frame_and_repeat_with_the_seed() -> None:
    model = DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), 30)
    sim = ScannerSim(model, ScannerConfig(frame_rate=10.0, latency_frames=0))
    sim.command([0.2, 0.0, 0.0, 0.0, 0.0, 0.0], 0.0)
    (frame,) = sim.advance(0.5)[-1:]
    assert frame.solution is not None and np.allclose(frame.solution.currents, frame.currents)
    imager = ScannerImages(model, ImagingConfig(seed=3))
    first, again = imager.images(frame)["coronal"], imager.images(frame)["coronal"]
    # The same seed, the same noise: bit for bit.
    np.testing.assert_array_equal(first, again)
    other = ScannerImages(model, ImagingConfig(seed=4)).images(frame)["coronal"]
    assert np.max(np.abs(first - other)) > 0.1
    # The proximal set at 0.2 A: a void (well below the water's 1) around the set's place in the image.
    proximal = frame.solution.positions[np.searchsorted(model.arc_lengths, 0.103) - 1]
    r, c, _ = CORONAL.base_to_pixel(proximal)
    window = first[int(r) - 2 : int(r) + 3, int(c) - 2 : int(c) + 3]
    assert float(window.mean()) < 0.3, window


@pytest.mark.parametrize(
    ("change", "message"),
    [({"echo_time": 0.0}, "echo_time"), ({"snr": -1.0}, "snr"), ({"shape": (4, 128)}, "image_shape"),
     ({"slices": ()}, "slices")],
)  # fmt: skip
def test_a_bad_imaging_setting_is_named(change, message) -> None:
    with pytest.raises(ValueError, match=message):
        ImagingConfig(**change)


def test_the_simulator_params_file_lists_the_declared_parameters() -> None:
    params = yaml.safe_load((ROOT / "msg_config" / "scanner_sim.yaml").read_text())["catheter_scanner_sim"][
        "ros__parameters"
    ]
    assert set(params) == {name for name, *_ in PARAMETERS}
    for name, default, *_ in PARAMETERS:
        if name != slice_parameters.SLICES:
            assert params[name] == default, name
    (coronal,) = slice_parameters.slices_from_mappings(params["slices"])
    assert np.allclose(coronal.origin, CORONAL.origin, atol=1e-9) and coronal.thickness == CORONAL.thickness


def test_a_plan_request_moves_the_slices_for_the_images_acquired_after_it(executor, make_node, spin_until) -> None:
    sim = make_node(ScannerSimNode, parameter_overrides=_params(segments=30, frame_rate=10.0, images=True,
                                                                dynamics=False))  # fmt: skip
    probe = make_node("probe")
    images: list[Image] = []
    plans: list[String] = []
    probe.create_subscription(Image, "mri/image", images.append, 100)
    probe.create_subscription(String, "mri/slice_plan", plans.append, slice_parameters.plan_qos())
    request = probe.create_publisher(String, "mri/slice_plan_request", 10)
    assert spin_until(executor, lambda: plans and len(images) >= 2 and request.get_subscription_count() > 0, 20.0)
    moved = slice_through(CORONAL, (0.0, 0.03, 0.0))  # 30 mm from the catheter, which hangs in y = 0
    request.publish(slice_parameters.plan_message((moved,)))
    assert spin_until(executor, lambda: len(plans) == 2, 10.0)
    plan, from_ns = slice_parameters.plan_update_from_text(plans[1].data)
    assert plan == (moved,) and from_ns is not None and sim.plan_changes == 1
    assert spin_until(executor, lambda: sum(conversions.stamp_ns(m.header.stamp) >= from_ns for m in images) >= 2, 20)
    darkest = {conversions.stamp_ns(m.header.stamp): float(image_array(m).min()) for m in images}
    assert all(v < 0.5 for t, v in darkest.items() if t < from_ns)  # the tube displaces the slab's water
    assert all(v > 0.5 for t, v in darkest.items() if t >= from_ns)  # the moved slab holds water only
    # A bad request is refused and the plan holds; the same plan again changes nothing.
    request.publish(String(data='{"slices": [{"frame_id": "coronal"}]}'))
    request.publish(slice_parameters.plan_message((moved,)))
    assert spin_until(executor, lambda: len(images) >= 2 + len(darkest), 20.0)
    assert len(plans) == 2 and sim.plan_changes == 1 and sim.imager.plan == (moved,)
