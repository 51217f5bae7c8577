"""``magcath track``: the sample session with MR images tracked, read back independently, then fitted.

The round trip of issue 20: bags/images_case_1a.mcap (the simulated scanner's images of
the as-built catheter, E = 12.18 MPa) -> magcath track -> magcath fit, which must recover
E within 2 % of the simulator's truth without a point picked by hand.
"""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from magcath_ros.model import load_catheter
from magcath_ros.model.catheter import catheter_to_dict

ROOT = Path(__file__).resolve().parents[1]
SESSION = ROOT / "bags" / "images_case_1a.mcap"
TRUTH = yaml.safe_load((ROOT / "bags" / "images_case_1a_truth.yaml").read_text())
E_TOLERANCE = 0.02  # the calibration target, relative


def _magcath(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "magcath_ros.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=1800)  # fmt: skip


@pytest.fixture(scope="module")
def tracked(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("track") / "tracked.mcap"
    result = _magcath("track", str(SESSION), "-o", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"tracked {len(TRUTH['steps'])} acquisition(s), could not track 0" in result.stdout, result.stdout
    return out


def _positions(msg) -> np.ndarray:
    poses = getattr(msg, "poses", None)
    points = [p.pose.position for p in poses] if poses is not None else [msg.pose.position]
    return np.array([[p.x, p.y, p.z] for p in points])


def test_the_sample_session_is_small_and_has_images_but_no_measured_shape():
    assert SESSION.stat().st_size <= 2 * 1024 * 1024
    with AnyReader([SESSION]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
    assert topics["/mri/image"] == "sensor_msgs/msg/Image" and topics["/mri/slice_plan"] == "std_msgs/msg/String"
    assert not any(t.startswith("/catheter/measured") for t in topics)


def test_track_writes_one_measured_shape_per_image_near_the_truth(tracked: Path):
    with AnyReader([tracked]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        messages = {
            topic: [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=[c])]
            for c in reader.connections
            for topic in [c.topic]
        }
    assert "/mri/image" not in topics  # the images are not copied
    assert topics["/catheter/measured_path"] == "nav_msgs/msg/Path"
    assert topics["/catheter/measured_tip_cov"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    tips, paths = messages["/catheter/measured_tip"], messages["/catheter/measured_path"]
    true_tips = messages["/catheter/true_tip"]
    assert len(tips) == len(paths) == len(true_tips) == len(TRUTH["steps"])
    for tip, path, truth in zip(tips, paths, true_tips, strict=True):
        assert (tip.header.stamp.sec, tip.header.stamp.nanosec) == (truth.header.stamp.sec, truth.header.stamp.nanosec)
        error = _positions(tip)[0] - _positions(truth)[0]
        assert np.hypot(error[0], error[2]) < 1.0e-3, error  # in the coronal plane
        assert np.allclose(_positions(path)[-1], _positions(tip)[0], atol=1e-9)  # the path ends at the tip


def test_track_never_replaces_an_output_without_overwrite(tracked: Path, tmp_path: Path):
    out = tmp_path / "taken.mcap"
    out.write_bytes(b"earlier")
    refused = _magcath("track", str(SESSION), "-o", str(out))
    assert refused.returncode == 1 and "--overwrite" in refused.stderr and out.read_bytes() == b"earlier"
    no_images = _magcath("track", str(ROOT / "bags" / "case_1a.mcap"), "-o", str(tmp_path / "none.mcap"))
    assert no_images.returncode == 1 and "no images" in no_images.stderr
    assert not (tmp_path / "none.mcap").exists()


def test_fit_on_the_tracked_session_recovers_the_modulus(tracked: Path, tmp_path: Path):
    """Start from the as-built catheter with the nominal modulus and no rest force: fit E and the force."""
    as_built = load_catheter(ROOT / TRUTH["catheter_file"])
    nominal = load_catheter(ROOT / "msg_config" / "prototype.yaml")
    start = dataclasses.replace(
        as_built, tube=dataclasses.replace(as_built.tube, youngs_modulus=nominal.tube.youngs_modulus),
        tip_force=(0.0, 0.0, 0.0),
    )  # fmt: skip
    config = tmp_path / "start.yaml"
    config.write_text(yaml.safe_dump(catheter_to_dict(start), sort_keys=False))
    fitted = tmp_path / "fitted.yaml"
    steps = str(len(TRUTH["steps"]) - 1)
    result = _magcath("fit", str(tracked), "--config", str(config), "--steps", steps, "-o", str(fitted))
    assert result.returncode in (0, 3), result.stdout + result.stderr
    modulus = yaml.safe_load(fitted.read_text())["catheter"]["youngs_modulus"]
    truth = TRUTH["youngs_modulus"]
    relative = modulus / truth - 1.0
    reported = re.findall(r".*youngs_modulus.*", result.stdout)
    assert abs(relative) <= E_TOLERANCE, (
        f"fit on the tracked session reached E = {modulus / 1e6:.3f} MPa, {100 * relative:+.2f} % from the "
        f"simulator's {truth / 1e6:.3f} MPa (target within {100 * E_TOLERANCE:g} %): {reported}"
    )
