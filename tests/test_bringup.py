"""``magcath bringup`` end to end, as separate processes (localhost discovery, a random domain).

With ``--sim`` the stack closes the loop on a target given with ``magcath target`` and
records it; one SIGINT stops every node and closes the recording; a node that dies stops
the others and makes bringup exit non-zero.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosbags.highlevel import AnyReader

from magcath_ros.bringup import NodeProcess, Stack, add_arguments, plan
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.nodes.conversions import stamp_ns
from magcath_ros.nodes.process import spin_until

ROOT = Path(__file__).resolve().parents[1]


class Bringup:
    """A ``magcath bringup`` process and the lines it printed."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.lines: list[str] = []
        self.process = subprocess.Popen(
            [sys.executable, "-m", "magcath_ros.cli", "bringup", *args], stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT,
        )  # fmt: skip
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, predicate: Callable[[str], bool], timeout: float) -> str:
        """The first line for which ``predicate`` holds, waiting up to ``timeout`` s."""
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            for line in self.lines[seen:]:
                if predicate(line):
                    return line
            seen = len(self.lines)
            if self.process.poll() is not None and seen == len(self.lines):
                break
            time.sleep(0.05)
        raise AssertionError(f"no such line within {timeout} s; output:\n" + "\n".join(self.lines))

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        code = self.process.wait(timeout=30)
        self._reader.join(timeout=5)
        return code


def _env(domain: int) -> dict[str, str]:
    return {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(domain)}


def _params_dir(tmp_path: Path) -> Path:
    """The installed parameter files, with a faster simulator (N = 40, 10 Hz)."""
    directory = tmp_path / "params"
    directory.mkdir()
    for name in ("supervisor.yaml", "model_node.yaml", "inverse_node.yaml", "feedback_node.yaml", "scanner_sim.yaml"):
        shutil.copy(ROOT / "msg_config" / name, directory / name)
    sim = yaml.safe_load((directory / "scanner_sim.yaml").read_text())
    # The quasi-static simulator: today's controller does not settle the swinging catheter (issue 19, section 4).
    sim["catheter_scanner_sim"]["ros__parameters"].update(segments=40, frame_rate=10.0, dynamics=False)
    (directory / "scanner_sim.yaml").write_text(yaml.safe_dump(sim))
    return directory


@contextlib.contextmanager
def _joined(env: dict[str, str]) -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """A probe node in the stack's domain, spun by its own executor. The conftest turns
    discovery off for in-process tests; rcl reads the range when a context is initialised."""
    saved = os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    context = Context()
    try:
        rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]))
    finally:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = saved
    probe = Node("probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    try:
        yield probe, executor
    finally:
        executor.shutdown(timeout_sec=1.0)
        probe.destroy_node()
        rclpy.shutdown(context=context)


def _position(msg: PoseStamped) -> np.ndarray:
    return np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])


def test_bringup_closes_the_loop_records_and_stops_cleanly(tmp_path: Path, localhost_domain: int) -> None:
    """The true tip, as a probe of our own receives it, holds on the target once the feedback
    node says settled; the recording holds every true tip the probe received, and the target."""
    env, recording = _env(localhost_domain), tmp_path / "session.mcap"
    stack = Bringup(["--sim", "--record", str(recording), "--params-dir", str(_params_dir(tmp_path))], env)
    with _joined(env) as (probe, executor):
        received: list[PoseStamped] = []
        subscription = probe.create_subscription(PoseStamped, "catheter/true_tip", received.append, 200)
        try:
            stack.wait_for(lambda line: line.startswith("[feedback]") and "closing the loop on" in line, 30.0)
            assert spin_until(executor, lambda: subscription.get_publisher_count() > 0, 30.0), "no true tip"
            as_built = DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), 40)
            target = as_built.solve([0.03, 0.0, 0.0, 0.05, -0.02, 0.02], (-3.0, 0.0, 0.0)).tip_position  # off folds
            sent = subprocess.run(
                [sys.executable, "-m", "magcath_ros.cli", "target", ",".join(f"{v:.6f}" for v in target),
                 "--wait-for-recorder"],
                env=env, capture_output=True, text=True, timeout=60,
            )  # fmt: skip
            assert sent.returncode == 0 and "target 1/1" in sent.stdout, sent.stdout + sent.stderr
            line = stack.wait_for(lambda line: line.startswith("[feedback]") and "settled: within 1 mm" in line, 30.0)
            settled_ns = int(float(re.search(r"\[(\d+\.\d+)\]", line)[1]) * 1e9)  # its log time (system clock)

            def images_after_settling() -> list[PoseStamped]:
                return [m for m in received if stamp_ns(m.header.stamp) > settled_ns]

            assert spin_until(executor, lambda: len(images_after_settling()) >= 5, 10.0), "no images after settling"
        finally:
            code = stack.stop()
    assert code == 0, "\n".join(stack.lines)
    codes = "[bringup] exit codes: feedback 0, model 0, supervisor 0, sim 0, record 0"
    assert any(line == codes for line in stack.lines)
    errors = [np.linalg.norm(_position(m) - target) for m in images_after_settling()[:5]]
    assert np.median(errors) < 1.5e-3, errors  # settled: the true tip on the target, to the tracking noise
    with AnyReader([recording]) as reader:  # closed properly: the independent reader opens it
        topics = {c.topic for c in reader.connections}
        recorded = {
            c.topic: [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=[c])]
            for c in reader.connections
            if c.topic in ("/catheter/true_tip", "/catheter/target_tip")
        }
    assert {"/catheter/measured_tip", "/catheter/true_tip", "/coil_currents_cmd", "/coil_currents_request",
            "/catheter/target_tip", "/coil_currents", "/magnetic_field", "/catheter/tip",
            "/diagnostics"} <= topics  # fmt: skip
    assert len(recorded["/catheter/target_tip"]) == 1
    assert np.allclose(_position(recorded["/catheter/target_tip"][0]), target, atol=1e-6)
    stamps = {stamp_ns(m.header.stamp) for m in recorded["/catheter/true_tip"]}
    since = [stamp_ns(m.header.stamp) for m in received if stamp_ns(m.header.stamp) >= min(stamps)]
    missing = sorted(set(since) - stamps)  # from the recorder's first true tip on (both discover the sim)
    where = [since.index(stamp) for stamp in missing]  # a loss at the end is the recorder's stop, else the middleware
    assert not missing, f"{len(missing)} of the {len(since)} true tips the probe received were not recorded: at {where}"


def test_the_plan_starts_the_feedback_node_in_place_of_the_inverse_node(tmp_path: Path) -> None:
    """Open loop: model and inverse; --sim or --feedback: the feedback node instead, with its own file
    (with --sim and the installed files, the settings for the swinging catheter); the supervisor always."""
    directory = _params_dir(tmp_path)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    cases = (
        ([], ["supervisor", "model", "inverse"]),
        (["--feedback"], ["supervisor", "model", "feedback"]),
        (["--sim", "--record", "x.mcap"], ["record", "sim", "supervisor", "model", "feedback"]),
    )
    for argv, names in cases:
        nodes = plan(parser.parse_args([*argv, "--params-dir", str(directory)]), [])
        assert [n.name for n in nodes] == names, argv
        if "feedback" in names:
            (node,) = [n for n in nodes if n.name == "feedback"]
            assert node.argv[3:5] == ["magcath_ros.cli", "feedback"]
            assert str(directory / "feedback_node.yaml") in node.argv
            assert "calibrate_online:=true" not in node.argv  # a params dir says what the feedback does
    (feedback,) = [n for n in plan(parser.parse_args(["--sim"]), []) if n.name == "feedback"]
    overrides = [feedback.argv[k + 1] for k, a in enumerate(feedback.argv) if a == "-p"]
    assert overrides == ["shaping:=zvd", "shape_moves:=false", "observe_motion:=true", "settle_swing:=0.0003",
                         "calibrate_online:=true", "settle_timeout_frames:=30"]  # fmt: skip
    (sim,) = [n for n in plan(parser.parse_args(["--sim"]), []) if n.name == "sim"]
    assert sim.argv[-2:] == ["-p", "segments:=40"]  # the demo's: its real-time dynamics keep up
    (feedback,) = [n for n in plan(parser.parse_args(["--sim", "--images"]), []) if n.name == "feedback"]
    assert "calibrate_online:=true" not in feedback.argv  # the quasi-static simulator renders the images
    (directory / "feedback_node.yaml").unlink()
    with pytest.raises(FileNotFoundError, match=r"feedback_node\.yaml"):
        plan(parser.parse_args(["--sim", "--params-dir", str(directory)]), [])


# A stand-in node: on SIGINT it takes ``delay`` s to stop, and writes when it got the signal and when it exited.
_STAND_IN = """
import signal, sys, time
out, delay = sys.argv[1], float(sys.argv[2])
def stop(*_):
    received = time.monotonic()
    time.sleep(delay)  # the node's own shutdown work
    with open(out, "w") as f:
        f.write(f"{received} {time.monotonic()}")
    sys.exit(0)
signal.signal(signal.SIGINT, stop)
print("ready", flush=True)
while True:
    signal.pause()
"""


def test_the_recorder_is_stopped_only_after_the_others_have_exited(tmp_path: Path) -> None:
    out = io.StringIO()
    names = ("record", "sim", "inverse")  # the recorder starts first
    nodes = [NodeProcess(n, [sys.executable, "-c", _STAND_IN, str(tmp_path / n), "0.3"]) for n in names]
    stack = Stack(nodes, out)
    stack.start()
    deadline = time.monotonic() + 30.0
    while out.getvalue().count("] ready") < len(names):  # every signal handler installed
        assert time.monotonic() < deadline and all(n.process.poll() is None for n in nodes), out.getvalue()
        time.sleep(0.05)
    assert stack.stop(timeout=10.0) == {"inverse": 0, "sim": 0, "record": 0}
    times = {n: [float(v) for v in (tmp_path / n).read_text().split()] for n in names}
    last_exit = max(times["sim"][1], times["inverse"][1])
    assert times["record"][0] >= last_exit, times  # signalled once the others had exited


_SIGNALLED_SPIN = """
import signal, sys
from magcath_ros.nodes import process
class Executor:  # a spin that never has work
    def spin_once(self, timeout_sec):
        pass
with process._stop_on_signals():
    signal.raise_signal(signal.SIGINT)  # handled between two turns: spin_until raises
    try:
        process.spin_until(Executor(), lambda: False, 10.0)
    except KeyboardInterrupt:
        print("stopped between two turns", flush=True)
    signal.raise_signal(signal.SIGTERM)  # a second signal while stopping: exit at once
    print("not reached", flush=True)
"""


def test_a_node_process_stops_between_callbacks_and_a_second_signal_ends_it() -> None:
    done = subprocess.run([sys.executable, "-c", _SIGNALLED_SPIN], capture_output=True, text=True, timeout=60,
                          cwd=ROOT)  # fmt: skip
    assert done.stdout == "stopped between two turns\n", done.stdout + done.stderr
    assert done.returncode == 128 + signal.SIGTERM


def test_a_node_that_dies_stops_the_others_and_bringup_fails(tmp_path: Path, localhost_domain: int) -> None:
    stack = Bringup(["--params-dir", str(_params_dir(tmp_path))], _env(localhost_domain))
    try:
        started = stack.wait_for(lambda line: line.startswith("[bringup] started inverse"), 30.0)
        pids = {m[0]: int(m[1]) for m in re.findall(r"started (\w+) \(pid (\d+)\)", "\n".join(stack.lines))}
        assert set(pids) == {"supervisor", "model", "inverse"}, started
        stack.wait_for(lambda line: line.startswith("[inverse]") and "coils, N=" in line, 30.0)
        stack.wait_for(lambda line: line.startswith("[model]") and "coils, N=" in line, 30.0)  # both up
        os.kill(pids["inverse"], signal.SIGKILL)
        code = stack.process.wait(timeout=30)
    finally:
        stack.stop()
    assert code == 1, "\n".join(stack.lines)
    assert "[bringup] inverse exited with code -9: stopping the others" in stack.lines
    assert any(line.startswith("[bringup] exit codes: inverse -9, model 0, supervisor 0") for line in stack.lines)
    for pid in pids.values():  # none left running
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
