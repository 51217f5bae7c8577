"""Node processes and nodes tell the truth (issue 10): bad parameters are one line and
exit 1 (item 7), warnings are throttled per reason and out-of-reach targets are logged
(item 9), the README's record-and-replay example loses nothing (item 3), the demo runs
on a case session (item 11), and a fit that leaves a force axis out says so (item 6)."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Log
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState, MagneticField

from bench.record_replay_loss import private_ros_env, record_replay_once
from magcath_ros.cli import main as magcath
from magcath_ros.demo import Recording, Step, plot
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.catheter import catheter_to_dict
from magcath_ros.nodes import conversions
from magcath_ros.nodes.common import latched_qos
from magcath_ros.nodes.inverse_node import InverseNode
from magcath_ros.nodes.model_node import ModelNode
from magcath_ros.sessions import StepRecord, write_session

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "msg_config" / "prototype.yaml"
FRAME = "catheter_base"


# --------------------------------------------------------------------------- item 7


@pytest.mark.parametrize(
    ("ros_args", "words"),
    [
        (["-p", "segments:=forty"], "parameter 'segments' must be an integer, not a string ('forty')"),
        (["-p", "segments:=40.0"], "parameter 'segments' must be an integer, not a floating-point number"),
        (["--params-file", "missing.yaml"], "--params-file missing.yaml: no such file"),
        (["-p", "segmnts:=40"], "unknown parameter 'segmnts' (did you mean 'segments'?) for node /catheter_model"),
        (["--params-file", "other_node.yaml"], "other_node.yaml: no section for this node /catheter_model"),
        (["--params-file", "broken.yaml"], "Couldn't parse params file"),
    ],
    ids=["string", "double", "missing-file", "misspelled", "other-node", "broken-yaml"],
)
def test_bad_node_parameters_are_one_line_and_exit_1(tmp_path, monkeypatch, capsys, ros_args, words) -> None:
    monkeypatch.chdir(tmp_path)
    Path("other_node.yaml").write_text("catheter_modell:\n  ros__parameters:\n    segments: 30\n")
    Path("broken.yaml").write_text("catheter_model:\n  ros__parameters:\n    segments: [30\n")
    assert magcath(["model-node", "--ros-args", *ros_args]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("magcath model-node: error: ") and words in line, line


def test_a_recorder_with_an_unknown_parameter_writes_no_file(tmp_path, capsys) -> None:
    out = tmp_path / "never.mcap"
    assert magcath(["record", "-o", str(out), "--ros-args", "-p", "queue_dept:=5"]) == 1
    assert "unknown parameter 'queue_dept' (did you mean 'queue_depth'?)" in capsys.readouterr().err
    assert not out.exists()


# --------------------------------------------------------------------------- item 9


def warnings_of(logs: list[Log], node: str) -> list[str]:
    return [m.msg for m in logs if m.name == node and m.level == Log.WARN]


def rosout_probe(make_node) -> tuple[Node, list[Log]]:
    """A probe node and the log records it hears on /rosout."""
    probe = make_node("probe")
    logs: list[Log] = []
    probe.create_subscription(Log, "/rosout", logs.append, QoSProfile(depth=100))
    return probe, logs


def test_rejections_are_throttled_per_reason(executor, make_node, spin_until) -> None:
    probe, logs = rosout_probe(make_node)
    node = make_node(ModelNode, parameter_overrides=[Parameter("warn_throttle_period", value=60.0)])
    currents = probe.create_publisher(JointState, "coil_currents", 10)
    assert spin_until(executor, lambda: currents.get_subscription_count() > 0)
    for msg in (
        JointState(name=["no_such_coil"], effort=[0.1]),
        JointState(name=["distal_axial"], effort=[0.5]),  # over its 0.2 A limit
        JointState(name=["another_coil"], effort=[0.1]),  # unknown again, within the period: not logged
        JointState(name=["distal_axial"], effort=[0.1, 0.2]),  # a third kind, logged
    ):
        currents.publish(msg)
    assert spin_until(executor, lambda: node.stats.rejected == 4)
    assert spin_until(executor, lambda: len(warnings_of(logs, "catheter_model")) >= 3)
    texts = warnings_of(logs, "catheter_model")
    assert len(texts) == 3, texts
    assert "unknown coil" in texts[0] and "exceeds its limit" in texts[1] and "efforts" in texts[2]


def test_an_out_of_reach_target_is_logged(executor, make_node, spin_until) -> None:
    probe, logs = rosout_probe(make_node)
    node = make_node(InverseNode, parameter_overrides=[Parameter("segments", value=6)])
    field = probe.create_publisher(MagneticField, "magnetic_field", 10)
    targets = probe.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
    assert spin_until(executor, lambda: field.get_subscription_count() > 0 and targets.get_subscription_count() > 0)
    msg = MagneticField()
    msg.header.frame_id = FRAME
    msg.magnetic_field.x = -3.0
    field.publish(msg)
    assert spin_until(executor, lambda: node.has_field)
    targets.publish(conversions.pose_stamped(np.array([0.2, 0.0, 0.05]), np.eye(3), FRAME, conversions.time_msg(1)))
    assert spin_until(executor, lambda: warnings_of(logs, "catheter_inverse"), timeout=20)
    (text,) = warnings_of(logs, "catheter_inverse")
    assert "target out of reach, last command kept" in text and "[0.2, 0.0, 0.05]" in text


# --------------------------------------------------------------------------- item 3


def test_the_readme_record_and_replay_example_records_every_message(tmp_path, localhost_domain: int) -> None:
    """`magcath record -o s.mcap`, then `magcath replay bags/demo_case_1a.mcap`, as two processes
    (bench/record_replay_loss.py repeats it 20 times)."""
    assert record_replay_once(tmp_path, private_ros_env(localhost_domain), rate=10.0) == 54


# --------------------------------------------------------------------------- item 11


def test_the_demo_runs_on_a_case_session_with_its_measured_shapes(tmp_path, capsys) -> None:
    for name in ("demo.mcap", "demo.png"):  # an earlier run's outputs: the demo may replace them, and says so
        (tmp_path / name).write_bytes(b"earlier")
    session = str(ROOT / "bags" / "case_2b.mcap")
    assert magcath(["demo", "--session", session, "--rate", "50", "--out-dir", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert f"replacing {tmp_path / 'demo.mcap'} and {tmp_path / 'demo.png'} of an earlier run" in printed
    assert "verified:" in printed and "every input and measured shape recorded" in printed
    assert "3.00 T along -x" in printed and "tip error to measured (mm)" in printed
    with AnyReader([tmp_path / "demo.mcap"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/catheter/measured_path"] == 7 and counts["/coil_currents"] == 14
    assert png_size(tmp_path / "demo.png")[0] > 500


def png_size(path: Path) -> tuple[int, int]:
    return struct.unpack(">II", path.read_bytes()[16:24])


def test_the_demo_picture_adds_a_y_z_view_when_the_shape_leaves_the_x_z_plane(tmp_path) -> None:
    model = DeflectionModel(load_catheter(CONFIG), 10)
    pictures = {}
    for name, currents in (("planar", {"distal_axial": 0.2}), ("3d", {"distal_axial": 0.2, "distal_side_y": 0.2})):
        sol = model.solve(currents, (-3.0, 0.0, 0.0))
        step = Step(currents=dict.fromkeys(model.coil_names, 0.0) | currents, start_ns=0,
                    field_t=np.array([-3.0, 0.0, 0.0]), paths=[sol.positions], measured=[sol.positions])  # fmt: skip
        pictures[name] = tmp_path / f"{name}.png"
        plot(Recording(counts={}, steps=[step]), pictures[name], name)
    planar, spatial = png_size(pictures["planar"]), png_size(pictures["3d"])
    assert spatial[0] >= 1.9 * planar[0] and spatial[1] == planar[1]  # a second view beside the first


# --------------------------------------------------------------------------- item 6


def test_a_fit_that_leaves_out_a_force_axis_says_so(tmp_path, capsys) -> None:
    # The paper's point sets: evenly spaced nodes, as the noise estimate assumes of picked points.
    prototype = load_catheter(CONFIG)
    catheter = dataclasses.replace(
        prototype, coil_sets=tuple(dataclasses.replace(c, length=0.0) for c in prototype.coil_sets)
    )
    config = tmp_path / "points.yaml"
    config.write_text(yaml.safe_dump(catheter_to_dict(catheter)))
    truth = dataclasses.replace(catheter, tube=dataclasses.replace(catheter.tube, youngs_modulus=12.3e6),
                                tip_force=(0.3e-3, 0.0, 0.5e-3))  # fmt: skip
    model = DeflectionModel(truth, 10)
    records, last = [], None
    steps = ({}, {"proximal_axial": 0.1}, {"proximal_axial": 0.2}, {"proximal_axial": 0.2, "distal_axial": -0.2})
    for currents in steps:
        last = model.solve(currents, (-3.0, 0.0, 0.0), initial=last)
        records.append(StepRecord(currents, (-3.0, 0.0, 0.0), last.positions))
    session = write_session(tmp_path / "own.mcap", records, catheter.coil_names)
    fit = ["fit", str(session), "--config", str(config), "--segments", "10", "--steps", "3", "--quiet"]
    assert magcath([*fit, "-o", str(tmp_path / "x.yaml")]) == 3
    out = capsys.readouterr().out
    assert "FAR ABOVE the picking noise" in out
    assert "the rest force's z component was left out (--force-axes x)" in out and "--force-axes xz" in out
    assert magcath([*fit, "--force-axes", "xz", "-o", str(tmp_path / "xz.yaml")]) == 0
    assert "explained by the picking noise" in capsys.readouterr().out
