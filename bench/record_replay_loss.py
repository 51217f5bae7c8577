"""Does the README's record-and-replay example record every message? Counts over repeated runs.

Each run does what the README shows, as two separate processes on a private ROS domain
(localhost discovery): ``magcath record -o s.mcap`` and, once the recorder says it is
recording (plus ``--delay`` s), ``magcath replay bags/demo_case_1a.mcap --rate 2``;
then SIGINT to the recorder, and the recorded messages are counted with an independent
reader (rosbags). The bundled session has 54 messages. ``--replay-args`` passes extra
options to the replay (e.g. ``--no-wait-for-subscribers`` to see what the wait saves).

Usage::

    PYTHONPATH=. python bench/record_replay_loss.py [--runs 20] [--rate 2] [--delay 0]
        [--replay-args=--no-wait-for-subscribers]

Prints one line per run and a markdown summary.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SESSION = ROOT / "bags" / "demo_case_1a.mcap"
MAGCATH = (sys.executable, "-m", "magcath_ros.cli")


def private_ros_env(domain: int | None = None) -> dict[str, str]:
    """This process's environment on a random (or given) ROS domain, localhost discovery only."""
    env = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    env["ROS_DOMAIN_ID"] = str(domain if domain is not None else random.randint(30, 99))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    return env


def count_messages(path: Path) -> int:
    """Messages in an MCAP session, read with rosbags (not this package's reader)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return sum(1 for _ in reader.messages())


def record_replay_once(
    workdir: Path,
    env: Mapping[str, str],
    rate: float = 2.0,
    replay_args: Sequence[str] = (),
    delay: float = 0.0,
    timeout: float = 60.0,
) -> int:
    """One run of the README example in ``workdir``; the number of messages recorded."""
    out, log = workdir / "s.mcap", workdir / "record.log"
    with open(log, "w") as stderr:
        recorder = subprocess.Popen([*MAGCATH, "record", "-o", str(out)], env=dict(env), stderr=stderr)
    try:
        deadline = time.monotonic() + timeout
        while "recording to" not in log.read_text():
            if recorder.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the recorder did not start: {log.read_text()}")
            time.sleep(0.01)  # polling the recorder's log for its start line
        time.sleep(delay)
        subprocess.run(
            [*MAGCATH, "replay", str(SESSION), "--rate", str(rate), *replay_args],
            env=dict(env), check=True, timeout=timeout, capture_output=True,
        )  # fmt: skip
        recorder.send_signal(signal.SIGINT)
        if recorder.wait(timeout=timeout) != 0:
            raise RuntimeError(f"the recorder failed: {log.read_text()}")
    finally:
        if recorder.poll() is None:
            recorder.kill()
    return count_messages(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--rate", type=float, default=2.0)
    parser.add_argument("--delay", type=float, default=0.0, help="s between the recorder's start and the replay")
    parser.add_argument("--replay-args", default="", help="extra replay options, space separated")
    args = parser.parse_args()
    env = private_ros_env()
    extra = args.replay_args.split()
    counts = []
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as tmp:
            start = time.monotonic()
            counts.append(record_replay_once(Path(tmp), env, args.rate, extra, args.delay))
            print(f"run {run + 1}: {counts[-1]} of 54 messages recorded ({time.monotonic() - start:.1f} s)", flush=True)
    complete = sum(c == 54 for c in counts)
    shown = " ".join(extra) or "(none)"
    print()
    print("| replay options | runs | all 54 recorded | fewest recorded | counts |")
    print("|---|---:|---:|---:|---|")
    print(f"| {shown} | {len(counts)} | {complete} | {min(counts)} | {' '.join(map(str, counts))} |")


if __name__ == "__main__":
    main()
