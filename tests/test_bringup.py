"""``magcath bringup`` end to end, as separate processes (localhost discovery, a random domain).

With ``--sim`` the stack closes the loop on a target given with ``magcath target`` and
records it; one SIGINT stops every node and closes the recording; a node that dies stops
the others and makes bringup exit non-zero.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml
from rosbags.highlevel import AnyReader

from magcath_ros.model import DeflectionModel, load_catheter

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


def _env() -> dict[str, str]:
    domain = random.SystemRandom().randint(30, 99)
    return {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(domain)}


def _params_dir(tmp_path: Path) -> Path:
    """The installed parameter files, with a faster simulator (N = 40, 10 Hz)."""
    directory = tmp_path / "params"
    directory.mkdir()
    for name in ("model_node.yaml", "inverse_node.yaml", "scanner_sim.yaml"):
        shutil.copy(ROOT / "msg_config" / name, directory / name)
    sim = yaml.safe_load((directory / "scanner_sim.yaml").read_text())
    sim["catheter_scanner_sim"]["ros__parameters"].update(segments=40, frame_rate=10.0)
    (directory / "scanner_sim.yaml").write_text(yaml.safe_dump(sim))
    return directory


def test_bringup_closes_the_loop_records_and_stops_cleanly(tmp_path: Path) -> None:
    env, recording = _env(), tmp_path / "session.mcap"
    stack = Bringup(["--sim", "--record", str(recording), "--params-dir", str(_params_dir(tmp_path))], env)
    try:
        stack.wait_for(lambda line: line.startswith("[inverse]") and "feedback on" in line, 30.0)
        as_built = DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), 40)
        target = as_built.solve([0.03, 0.0, 0.0, 0.05, -0.02, 0.02], (-3.0, 0.0, 0.0)).tip_position  # away from folds
        sent = subprocess.run(
            [sys.executable, "-m", "magcath_ros.cli", "target", ",".join(f"{v:.6f}" for v in target)],
            env=env, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert sent.returncode == 0 and "target 1/1" in sent.stdout, sent.stdout + sent.stderr
        stack.wait_for(lambda line: line.startswith("[inverse]") and "settled: within 1 mm" in line, 30.0)
    finally:
        code = stack.stop()
    assert code == 0, "\n".join(stack.lines)
    assert any(line == "[bringup] exit codes: inverse 0, model 0, sim 0, record 0" for line in stack.lines)
    with AnyReader([recording]) as reader:  # closed properly: the independent reader opens it
        topics = {c.topic for c in reader.connections}
        connections = [c for c in reader.connections if c.topic == "/catheter/true_tip"]
        true_tips = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=connections)]
    assert {"/catheter/measured_tip", "/catheter/true_tip", "/coil_currents_cmd", "/catheter/target_tip",
            "/coil_currents", "/magnetic_field", "/catheter/tip", "/diagnostics"} <= topics  # fmt: skip
    errors = [np.linalg.norm(np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z]) - target)
              for m in true_tips[-5:]]  # fmt: skip
    assert np.median(errors) < 1.5e-3, errors  # settled: the true tip on the target, to the tracking noise


def test_a_node_that_dies_stops_the_others_and_bringup_fails(tmp_path: Path) -> None:
    stack = Bringup(["--params-dir", str(_params_dir(tmp_path))], _env())
    try:
        started = stack.wait_for(lambda line: line.startswith("[bringup] started inverse"), 30.0)
        pids = {m[0]: int(m[1]) for m in re.findall(r"started (\w+) \(pid (\d+)\)", "\n".join(stack.lines))}
        assert set(pids) == {"model", "inverse"}, started
        stack.wait_for(lambda line: line.startswith("[inverse]") and "feedback off" in line, 30.0)
        stack.wait_for(lambda line: line.startswith("[model]") and "coils, N=" in line, 30.0)  # both up
        os.kill(pids["inverse"], signal.SIGKILL)
        code = stack.process.wait(timeout=30)
    finally:
        stack.stop()
    assert code == 1, "\n".join(stack.lines)
    assert "[bringup] inverse exited with code -9: stopping the others" in stack.lines
    assert any(line.startswith("[bringup] exit codes: inverse -9, model 0") for line in stack.lines)
    for pid in pids.values():  # none left running
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
