"""``magcath demo --closed-loop`` end to end (shortened: two targets, a faster simulator), and its outputs.

Each target is held for its dwell and until the simulator has delivered as many images since
it as the dwell holds, so that a loaded machine lengthens the run instead of cutting a
target's images short; the counts below follow from that.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from magcath_ros import closed_loop_demo
from magcath_ros.control.targets import TargetList, load_targets, targets_from_dict

ROOT = Path(__file__).resolve().parents[1]
FRAME_RATE, DWELL = 10.0, 2.4  # Hz, s
IMAGES = math.ceil(FRAME_RATE * DWELL)  # per target


@pytest.fixture
def two_targets() -> TargetList:
    full = load_targets(ROOT / "msg_config" / "closed_loop_targets.yaml")
    return targets_from_dict({"targets": [{"position": s.position.tolist(), "dwell": DWELL} for s in full.steps[:2]]})


def stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def recorded(mcap: Path, topics: list[str]) -> tuple[set[str], list[tuple[str, object]]]:
    """The recording's topics, and the messages of ``topics`` in log order (the independent reader)."""
    with AnyReader([mcap]) as reader:
        connections = {c.topic: c for c in reader.connections}
        wanted = [connections[t] for t in topics]
        messages = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages(connections=wanted)]
    return set(connections), messages


def test_the_demo_targets_are_valid() -> None:
    targets = load_targets(ROOT / "msg_config" / "closed_loop_targets.yaml")
    assert len(targets.steps) == 3 and targets.duration == 18.0  # 30 frames each, as the dynamic sweep's


@pytest.mark.slow  # wall-clock heavy: .ci/run must stay under 8 min (python -m pytest -m slow)
def test_closed_loop_demo_settles_on_the_quasi_static_simulator(tmp_path: Path, capsys, two_targets) -> None:
    """The closed loop puts the tip on each target where the catheter cannot swing (``dynamics: false``)."""
    args = argparse.Namespace(out_dir=tmp_path, timeout=60.0)
    (tmp_path / "closed_loop.mcap").write_bytes(b"an earlier run")  # the demo replaces its own output, and says so
    sim = {"dynamics": False, "segments": 40, "frame_rate": FRAME_RATE}
    code = closed_loop_demo.run(args, [], sim_parameters=sim, targets=two_targets)
    printed = capsys.readouterr()
    assert code == 0, printed.out + printed.err
    assert "verified:" in printed.out
    assert f"replacing {tmp_path / 'closed_loop.mcap'} of an earlier run" in printed.out
    rows = [line for line in printed.out.splitlines() if line.startswith("| 1 |") or line.startswith("| 2 |")]
    assert len(rows) == 2
    for row in rows:  # open loop misses by millimetres at the end of its dwell, closed loop ends within 1 mm
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert float(cells[2]) > float(cells[3]) and float(cells[3]) < 1.0

    mcap, png = tmp_path / "closed_loop.mcap", tmp_path / "closed_loop.png"
    topics, messages = recorded(mcap, ["/catheter/target_tip", "/catheter/true_tip"])
    assert {"/catheter/measured_tip", "/coil_currents_cmd", "/coil_currents", "/catheter/tip"} <= topics
    sent = [m for topic, m in messages if topic == "/catheter/target_tip"]
    assert len(sent) == 4  # two targets, two phases
    assert np.allclose([sent[0].pose.position.x, sent[0].pose.position.z], two_targets.steps[0].position[[0, 2]])
    # quasi-static: one true tip per image, and each target held for the images of its dwell
    assert sum(topic == "/catheter/true_tip" for topic, _ in messages) >= 2 * 2 * IMAGES
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_closed_loop_demo_on_the_moving_catheter(tmp_path: Path, capsys, monkeypatch, two_targets) -> None:
    """The default demo: the dynamic simulator, its true tip at 50 Hz recorded and drawn as a line, the
    images as points; the verdict is the recording's (whether or not the default loop settles)."""
    drawn = {}
    draw = closed_loop_demo.plot

    def keep(traces, targets, path, moving):
        drawn.update(traces=traces, moving=moving)
        draw(traces, targets, path, moving)

    monkeypatch.setattr(closed_loop_demo, "plot", keep)
    args = argparse.Namespace(out_dir=tmp_path, timeout=60.0)
    code = closed_loop_demo.run(args, [], sim_parameters={"frame_rate": FRAME_RATE}, targets=two_targets)
    printed = capsys.readouterr()
    assert "the dynamic simulator" in printed.out, printed.out + printed.err

    topics, messages = recorded(tmp_path / "closed_loop.mcap", ["/catheter/target_tip", "/catheter/true_tip"])
    assert "/catheter/measured_tip" in topics
    sent = [stamp(m) for topic, m in messages if topic == "/catheter/target_tip"]
    assert len(sent) == 4
    true = sorted((stamp(m), np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z]))
                  for topic, m in messages if topic == "/catheter/true_tip")  # fmt: skip
    closed = [(t, p) for t, p in true if t >= sent[2]]
    spacing = np.diff([t for t, _ in closed]) / 1e9
    assert abs(np.median(spacing) - 0.02) < 1e-3  # the true tip at 50 Hz
    # most samples recorded (under load some go missing between the simulator and the recording)
    assert len(closed) >= 0.5 * 50 * 2 * DWELL

    # The table is the recording's (the closed loop's true tip at the end of each dwell), the verdict the table's.
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in printed.out.splitlines()
            if line.startswith(("| 1 |", "| 2 |"))]  # fmt: skip
    assert len(rows) == 2
    for k, cells in enumerate(rows):
        errors = [
            1e3 * np.linalg.norm(p - two_targets.steps[k].position) for t, p in closed if (t < sent[3]) == (k == 0)
        ]
        ends = errors[-1:] if k == 0 else errors[-5:]  # the last target's dwell ends with the phase, a few ms apart
        assert min(abs(float(cells[3]) - e) for e in ends) < 0.006, (cells, ends)
        assert (float(cells[3]) > 1.0) == (f"closed loop: target {k + 1} ended" in printed.err), printed.err
    late = [cells[0] for cells in rows if cells[5] == "never" or float(cells[5]) > closed_loop_demo.SETTLE_TARGET_S]
    named = [line for line in printed.out.splitlines() if line.startswith("within 1 mm later than")]
    assert named == ([f"within 1 mm later than 3 s (issue 19's target for a swinging catheter), or never: "
                      f"target {', '.join(late)}"] if late else [])  # fmt: skip
    settled = all(float(cells[3]) <= 1.0 for cells in rows)
    restarted = "failed (it restarted" in printed.err  # the simulator's moving catheter: also not verified
    assert (code == 0) == (settled and not restarted), printed.out + printed.err
    assert ("verified:" in printed.out) == (code == 0)

    # The picture's data: the true tip at 50 Hz as a line, the images at 10 Hz as points.
    assert drawn["moving"]
    for trace in drawn["traces"]:
        assert abs(np.median(np.diff(trace.time)) - 0.02) < 1e-3 and abs(trace.true_tip_rate - 50.0) < 2.0
        assert abs(np.median(np.diff(trace.image_time)) - 1.0 / FRAME_RATE) < 1e-3
        assert len(trace.image_time) >= 2 * IMAGES - 1  # the first delivery after the first target was taken before it
        assert np.mean(np.isfinite(trace.image_true_error)) >= 0.5  # a true tip sample at most images (see above)
        # between the images the 50 Hz trace shows a motion that the images alone do not: the swing
        at_images = trace.true_tip[np.searchsorted(trace.time, trace.image_time - 1e-3).clip(0, len(trace.time) - 1)]
        between = np.column_stack([np.interp(trace.time, trace.image_time, at_images[:, a]) for a in range(3)])
        assert np.max(np.linalg.norm(trace.true_tip - between, axis=1)) > 1e-3
    for name in ("closed_loop.png", "step_response.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_step_response_picture_from_the_shipped_traces(tmp_path: Path) -> None:
    """The demo's second picture: the package data's traces (ours and PyElastica's), with their provenance."""
    import json

    data = json.loads((ROOT / closed_loop_demo.STEP_TRACES).read_text())
    assert "bench/dynamics.py" in data["provenance"]
    assert {t["code"] for t in data["traces"]} == {"ours", "pyelastica"}
    closed_loop_demo.plot_step_response(ROOT / closed_loop_demo.STEP_TRACES, tmp_path / "step.png")
    assert (tmp_path / "step.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_shipped_step_traces_are_the_benchmarks() -> None:
    """The picture's traces are bench/dynamics.py's, as its results file holds them (to within 1 um, the
    reruns since the provenance's commit), ours against PyElastica at the same current step."""
    import json

    shipped = json.loads((ROOT / closed_loop_demo.STEP_TRACES).read_text())
    bench = json.loads((ROOT / "bench" / "results" / "dynamics_step.json").read_text())
    assert shipped["step_currents"] == bench["step_currents"] and shipped["field"] == bench["field"]
    runs = {run["label"]: run for run in bench["ours"] + bench["pyelastica"]}
    for trace in shipped["traces"]:
        run = runs[trace["label"]]
        assert run["code"] == trace["code"] and run["ok"]
        assert np.allclose(trace["times"], run["times"], rtol=0.0, atol=1e-6)  # (rounded to 1 us)
        assert np.max(np.abs(np.asarray(trace["tips"]) - np.asarray(run["tips"]))) < 1e-6
