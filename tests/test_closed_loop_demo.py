"""``magcath demo --closed-loop`` end to end (shortened: two targets, a faster simulator), and its outputs."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from magcath_ros import closed_loop_demo
from magcath_ros.control.targets import load_targets, targets_from_dict

ROOT = Path(__file__).resolve().parents[1]


def test_the_demo_targets_are_valid() -> None:
    targets = load_targets(ROOT / "msg_config" / "closed_loop_targets.yaml")
    assert len(targets.steps) == 3 and targets.duration == 9.0


def test_closed_loop_demo_records_both_phases_and_settles(tmp_path: Path, capsys) -> None:
    full = load_targets(ROOT / "msg_config" / "closed_loop_targets.yaml")
    targets = targets_from_dict({"targets": [{"position": s.position.tolist(), "dwell": 2.4} for s in full.steps[:2]]})
    args = argparse.Namespace(out_dir=tmp_path, timeout=60.0)
    (tmp_path / "closed_loop.mcap").write_bytes(b"an earlier run")  # the demo replaces its own output, and says so
    code = closed_loop_demo.run(args, [], sim_parameters={"segments": 40, "frame_rate": 10.0}, targets=targets)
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
    with AnyReader([mcap]) as reader:  # the independent reader
        topics = {c.topic: c for c in reader.connections}
        wanted = [topics["/catheter/target_tip"], topics["/catheter/true_tip"]]
        messages = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages(connections=wanted)]
    assert {"/catheter/measured_tip", "/coil_currents_cmd", "/coil_currents", "/catheter/tip"} <= set(topics)
    sent = [m for topic, m in messages if topic == "/catheter/target_tip"]
    assert len(sent) == 4  # two targets, two phases
    assert np.allclose([sent[0].pose.position.x, sent[0].pose.position.z], targets.steps[0].position[[0, 2]])
    assert sum(topic == "/catheter/true_tip" for topic, _ in messages) >= 2 * 2 * 10
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_step_response_picture_from_the_shipped_traces(tmp_path: Path) -> None:
    """The demo's second picture: the package data's traces (ours and PyElastica's), with their provenance."""
    import json

    data = json.loads((ROOT / closed_loop_demo.STEP_TRACES).read_text())
    assert "bench/dynamics.py" in data["provenance"]
    assert {t["code"] for t in data["traces"]} == {"ours", "pyelastica"}
    closed_loop_demo.plot_step_response(ROOT / closed_loop_demo.STEP_TRACES, tmp_path / "step.png")
    assert (tmp_path / "step.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
