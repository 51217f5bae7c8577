"""The README's main command, ``magcath demo``, end to end, and its outputs."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from magcath_ros.cli import main
from magcath_ros.demo import default_session
from magcath_ros.model import DeflectionModel

ROOT = Path(__file__).resolve().parents[1]
STEPS = 9
TOPICS = {
    "/coil_currents": "sensor_msgs/msg/JointState",
    "/magnetic_field": "sensor_msgs/msg/MagneticField",
    "/catheter/path": "nav_msgs/msg/Path",
    "/catheter/tip": "geometry_msgs/msg/PoseStamped",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}


def test_bundled_session_is_small_and_found() -> None:
    session = default_session()
    assert session.is_file()
    assert session.stat().st_size < 100_000


def test_demo_writes_and_verifies_its_outputs(tmp_path: Path, capsys) -> None:
    assert main(["demo", "--out-dir", str(tmp_path), "--rate", "4"]) == 0
    printed = capsys.readouterr().out
    assert "verified:" in printed and "rejected inputs: none" in printed

    mcap, png = tmp_path / "demo.mcap", tmp_path / "demo.png"
    with AnyReader([mcap]) as reader:  # the independent reader
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        decoded: dict[str, list] = {t: [] for t in TOPICS}
        for connection, _, raw in reader.messages():
            decoded[connection.topic].append(reader.deserialize(raw, connection.msgtype))
    assert len(decoded["/coil_currents"]) == len(decoded["/magnetic_field"]) == 3 * STEPS

    def stamp(msg) -> int:
        return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec

    # Each step (a new current level) gets a Path and a tip stamped with one of its inputs.
    step_stamps = []
    previous = None
    for msg in decoded["/coil_currents"]:
        if previous is None or list(msg.effort) != previous:
            step_stamps.append(stamp(msg))
        previous = list(msg.effort)
    assert len(step_stamps) == STEPS
    edges = [*step_stamps, 2**63]
    for topic in ("/catheter/path", "/catheter/tip"):
        stamps = [stamp(m) for m in decoded[topic]]
        for k in range(STEPS):
            assert any(edges[k] <= s < edges[k + 1] for s in stamps), (topic, k)
    paths = decoded["/catheter/path"]
    assert all(len(p.poses) == 28 and p.header.frame_id == "catheter_base" for p in paths)
    last = paths[-1].poses[-1].pose.position
    assert np.hypot(last.x, last.z) > 0.1 and last.x < -0.05  # bent towards -x at the last step

    assert png.is_file() and png.stat().st_size > 20_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_timeout_starts_after_the_kernels_are_loaded(tmp_path: Path, monkeypatch, capsys) -> None:
    """A first run compiles the kernels (40-60 s) while the model node starts; the replay's
    timeout must not count it. Here loading takes 6 s against a 5 s timeout: the timeout
    leaves the replay itself room on a loaded machine, the loading does not fit in it."""
    load = DeflectionModel.load_kernels

    def slow_load(self: DeflectionModel, sensitivities: bool = False) -> None:
        time.sleep(6.0)  # stands for a first run's compilation
        load(self, sensitivities)

    monkeypatch.setattr(DeflectionModel, "load_kernels", slow_load)
    assert main(["demo", "--out-dir", str(tmp_path), "--rate", "4", "--timeout", "5"]) == 0
    assert "verified:" in capsys.readouterr().out
