"""Experiment sessions, the Section IV-D metrics and the Section V-B fit (issue 6)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from magcath_ros import cli
from magcath_ros.bag.mcap_io import read_messages, write_messages
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.calibration import fit
from magcath_ros.model.evaluation import ErrorSummary, deflection, step_errors
from magcath_ros.sessions import StepRecord, read_session, read_sessions, session_data, write_session

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "msg_config" / "prototype.yaml"
BAGS = ROOT / "bags"
CASES = ("case_1a", "case_1b", "case_1c", "case_1d", "case_2a", "case_2b")
FIELD = (-3.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def catheter():
    return load_catheter(CONFIG)


# -- metrics ------------------------------------------------------------------------


def test_metrics_on_a_hand_computed_example() -> None:
    # Picks (x, z): (0,0) (0,2) (2,2): polyline length 4; y is off the image plane and ignored.
    measured = np.array([[0.0, 0.0, 0.0], [0.0, 7.0, 2.0], [2.0, 0.0, 2.0]])
    predicted = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 6.0]])
    # Equal segments: node 1 at half the polyline, (0, 2): 1 from (0, 1); tip (2, 2) vs (-1, 6): 5.
    e = step_errors(measured, predicted, np.array([0.0, 1.0, 2.0]))
    assert e.point_errors == pytest.approx([1.0, 5.0])
    assert e.tip_error == pytest.approx(5.0)
    assert e.rms_error == pytest.approx(math.sqrt(13.0))
    assert e.max_error == pytest.approx(5.0) and e.max_index == 2
    # Node 1 at a quarter of the arc: a quarter of the polyline, (0, 1): no error there.
    e = step_errors(measured, predicted, np.array([0.0, 1.0, 4.0]))
    assert e.point_errors == pytest.approx([0.0, 5.0])
    assert e.rms_error == pytest.approx(math.sqrt(12.5))
    rest = np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, -2.0]])
    assert deflection(measured, rest) == pytest.approx(5.0)
    s = ErrorSummary.of([e, step_errors(measured, predicted, np.array([0.0, 1.0, 2.0]))])
    assert (s.max_tip, s.mean_tip, s.max_point) == pytest.approx((5.0, 5.0, 5.0))
    assert s.max_rms == pytest.approx(math.sqrt(13.0))
    with pytest.raises(ValueError, match="at least 2 points"):
        step_errors(measured[:1], predicted, np.array([0.0, 1.0, 2.0]))


# -- reading: clear errors ----------------------------------------------------------


def _record(catheter, path: Path, names=None) -> Path:
    steps = [
        StepRecord({}, FIELD, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.158]])),
        StepRecord({"distal_axial": 0.1}, FIELD, np.array([[0.0, 0.0, 0.0], [-0.05, 0.0, 0.15]])),
    ]
    return write_session(path, steps, names or catheter.coil_names)


def test_reads_steps(catheter, tmp_path: Path) -> None:
    session = read_session(_record(catheter, tmp_path / "two.mcap"), catheter.coil_names)
    assert session.name == "two" and len(session.steps) == 2 and session.rest_index == 0
    assert session.steps[1].currents["distal_axial"] == pytest.approx(0.1)
    assert session.steps[1].field == pytest.approx(FIELD)
    assert session.steps[1].measured[-1] == pytest.approx([-0.05, 0.0, 0.15])


def test_truncated_file(catheter, tmp_path: Path) -> None:
    data = _record(catheter, tmp_path / "whole.mcap").read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"broken\.mcap: truncated"):
        read_session(broken, catheter.coil_names)


def test_foreign_file(catheter, tmp_path: Path) -> None:
    foreign = tmp_path / "notes.mcap"
    foreign.write_text("not a session\n")
    with pytest.raises(ValueError, match=r"notes\.mcap: not an MCAP file"):
        read_session(foreign, catheter.coil_names)


def test_session_without_measured_shape(catheter) -> None:
    with pytest.raises(ValueError, match=r"demo_case_1a\.mcap: no measured shape"):
        read_session(BAGS / "demo_case_1a.mcap", catheter.coil_names)


def test_unknown_coil_names(catheter, tmp_path: Path) -> None:
    names = ["bogus_coil", *catheter.coil_names[1:]]
    path = _record(catheter, tmp_path / "bogus.mcap", names)
    with pytest.raises(ValueError, match=r"bogus\.mcap: /coil_currents .*unknown coil name\(s\) \['bogus_coil'\]"):
        read_session(path, catheter.coil_names)


def test_measured_shape_before_inputs(catheter, tmp_path: Path) -> None:
    from nav_msgs.msg import Path as PathMsg

    msg = PathMsg()
    msg.header.frame_id = "catheter_base"
    path = tmp_path / "early.mcap"
    write_messages(path, [("catheter/measured_path", msg, 1), ("coil_currents", _joint(catheter), 2)])
    with pytest.raises(ValueError, match=r"early\.mcap: .*no magnetic_field input|before any coil_currents"):
        read_session(path, catheter.coil_names)


def _joint(catheter):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.name = list(catheter.coil_names)
    msg.effort = [0.0] * len(catheter.coil_names)
    return msg


# -- the fit ---------------------------------------------------------------------------

SYNTH_STEPS = {
    "own_1": [{}, {"proximal_axial": 0.1}, {"proximal_axial": 0.2}, {"proximal_axial": 0.2, "distal_axial": -0.1},
              {"proximal_axial": 0.2, "distal_axial": -0.2}],
    "own_2": [{}, {"distal_axial": 0.1}, {"distal_axial": 0.2}, {"distal_axial": 0.2, "distal_side_x": 0.1},
              {"distal_axial": 0.2, "distal_side_x": 0.2}],
}  # fmt: skip
SYNTH_E = 12.3e6
SYNTH_F = {"own_1": 0.3e-3, "own_2": -0.2e-3}


def test_fit_recovers_own_model(catheter, tmp_path: Path) -> None:
    segments = 10
    paths = []
    for name, steps in SYNTH_STEPS.items():
        truth = dataclasses.replace(
            catheter,
            tube=dataclasses.replace(catheter.tube, youngs_modulus=SYNTH_E),
            tip_force=(SYNTH_F[name], 0.0, 0.0),
        )
        model = DeflectionModel(truth, segments)
        records, last = [], None
        for currents in steps:
            last = model.solve(currents, FIELD, initial=last)
            assert last.converged
            records.append(StepRecord(currents, FIELD, last.positions))
        paths.append(write_session(tmp_path / f"{name}.mcap", records, catheter.coil_names))
    data = [session_data(s, catheter.coil_names) for s in read_sessions(paths, catheter.coil_names)]
    result = fit(catheter, data, steps=2, segments=segments)
    assert result.success, result.message
    assert result.youngs_modulus.value == pytest.approx(SYNTH_E, rel=0.01)
    for name, force in SYNTH_F.items():
        assert result.tip_forces[name][0] == pytest.approx(force, rel=0.05)
    assert result.used["own_1"] == (0, 1, 4) and result.held_out["own_1"] == (2, 3)
    assert max(e.rms_error for errs in result.errors.values() for e in errs.values()) < 1e-4
    assert not result.warnings


def test_fit_says_when_the_data_cannot_determine_the_modulus(catheter, tmp_path: Path) -> None:
    # The rest shape alone, picked with 1 mm noise: the tip force and the stiffness trade off (only the
    # catheter's weight tells them apart, far below the noise).
    truth = dataclasses.replace(catheter, tip_force=(0.3e-3, 0.0, 0.0))
    sol = DeflectionModel(truth, 10).solve({}, FIELD)
    picks = sol.positions + np.random.default_rng(6).normal(0.0, 1e-3, sol.positions.shape) * [1, 0, 1]
    path = write_session(tmp_path / "rest_only.mcap", [StepRecord({}, FIELD, picks)], catheter.coil_names)
    data = [session_data(read_session(path, catheter.coil_names), catheter.coil_names)]
    result = fit(catheter, data, steps=4, segments=10)
    assert not result.youngs_modulus.identifiable
    assert any("youngs_modulus" in w or "Young's modulus" in w for w in result.warnings), result.warnings


def test_fit_on_noisy_sample_sessions_brackets_the_true_modulus(catheter) -> None:
    truth = yaml.safe_load((BAGS / "sessions_truth.yaml").read_text())
    sessions = read_sessions([BAGS / f"{c}.mcap" for c in CASES], catheter.coil_names)
    result = fit(catheter, [session_data(s, catheter.coil_names) for s in sessions], steps=4, segments=27)
    e = result.youngs_modulus
    assert result.success and e.identifiable
    assert e.low <= truth["youngs_modulus"] <= e.high, (e.low, e.high)
    assert 1e6 <= e.low < e.high <= 50e6 + 1e6


# -- the commands ----------------------------------------------------------------------


def test_sample_sessions_are_small_and_complete(catheter) -> None:
    for case in CASES:
        path = BAGS / f"{case}.mcap"
        assert path.stat().st_size < 100_000
        session = read_session(path, catheter.coil_names)
        assert session.rest_index == 0 and len(session.steps) >= 7


def test_evaluate_and_fit_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fitted = tmp_path / "fitted.yaml"
    args = ["--segments", "10", "--quiet"]
    sessions = [str(BAGS / "case_1a.mcap"), str(BAGS / "case_2b.mcap")]
    # Two steps per session disagree about the modulus more than picking noise explains: said, exit 3.
    assert cli.main(["fit", *sessions, "--steps", "2", "-o", str(fitted), *args]) == 3
    out = capsys.readouterr().out
    assert "youngs_modulus" in out and "held-out steps" in out and "warning: the steps disagree" in out
    assert load_catheter(fitted).tube.youngs_modulus > 1e6
    report = tmp_path / "fitted.sessions.yaml"
    assert cli.main(["evaluate", *sessions, "--fit-report", str(report), "-o", str(tmp_path / "ev.mcap"), *args]) == 0
    out = capsys.readouterr().out
    assert "case_1a" in out and "max RMS" in out and out.rstrip().splitlines()[-1].startswith("all")
    predicted = [m for m in read_messages(tmp_path / "ev_case_1a.mcap") if m.topic == "/catheter/path"]
    assert len(predicted) == 9
    assert (tmp_path / "case_2b.png").stat().st_size > 1000
    assert cli.main(["evaluate", str(BAGS / "demo_case_1a.mcap"), "--no-plot", "--quiet"]) == 1
    assert "no measured shape" in capsys.readouterr().err
