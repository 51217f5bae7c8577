"""The fit beyond the paper (issue 13): coil sections and rest curvature, model comparison,
intervals that cover the truth."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.synthetic import FIELD_T, case_steps, measured_sessions
from magcath_ros import cli
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.calibration import Observation, SessionData, fit
from magcath_ros.model.catheter import Catheter, CurvaturePiece, catheter_to_dict
from magcath_ros.model.fit_comparison import compare
from magcath_ros.model.fit_parameters import point_sets
from magcath_ros.model.fit_report import read_report, report_document

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "msg_config" / "prototype.yaml"
BAGS = ROOT / "bags"
STEPS = {"own_1": case_steps("case_1c"), "own_2": case_steps("case_2a")}  # the sample sessions' excitations
TRUE_E = 12.3e6
TRUE_FACTOR = 3.0
TRUE_CURVATURE = {"own_1": 0.6, "own_2": -0.4}  # 1/m, about body y
OURS = ("modulus", "sections", "rest-curvature")


@pytest.fixture(scope="module")
def catheter() -> Catheter:
    return load_catheter(CONFIG)


def truth(base: Catheter, curvature: float, modulus: float = TRUE_E) -> Catheter:
    """``base`` with the true modulus, section stiffness and a uniform rest curvature."""
    sets = tuple(dataclasses.replace(s, stiffness_factor=TRUE_FACTOR) if s.length > 0 else s for s in base.coil_sets)
    tube = dataclasses.replace(base.tube, youngs_modulus=modulus)
    rest = (CurvaturePiece(0.0, tube.length, (0.0, curvature, 0.0)),)
    return dataclasses.replace(base, tube=tube, coil_sets=sets, rest_curvature=rest)


def centrelines(base: Catheter, segments: int, curvature=TRUE_CURVATURE, modulus: float = TRUE_E) -> dict:
    """Session -> [(currents, true centreline: arc lengths -> positions)] from our own model."""
    out = {}
    for name, steps in STEPS.items():
        model = DeflectionModel(truth(base, curvature[name], modulus), segments)
        shapes, last = [], None
        for currents in steps:
            last = model.solve(currents, FIELD_T, initial=last)
            assert last.converged

            def centreline(s, positions=last.positions, arcs=model.arc_lengths):
                return np.column_stack([np.interp(s, arcs, positions[:, j]) for j in range(3)])

            shapes.append((currents, centreline))
        out[name] = shapes
    return out


def exact_sessions(base: Catheter, segments: int) -> list[SessionData]:
    """Noise-free sessions: the end points of the true model's segments."""
    out = []
    arcs = DeflectionModel(base, segments).arc_lengths
    for name, shapes in centrelines(base, segments).items():
        steps = []
        for k, (currents, centreline) in enumerate(shapes):
            c = np.array([currents.get(n, 0.0) for n in base.coil_names])
            picks = centreline(arcs)
            steps.append(Observation(k, c, np.asarray(FIELD_T), picks, not currents))
        out.append(SessionData(name, tuple(steps)))
    return out


def test_fit_recovers_sections_and_rest_curvature_of_noise_free_sessions(catheter) -> None:
    sessions = exact_sessions(catheter, 12)
    result = fit(catheter, sessions, steps=2, segments=12, groups=OURS)
    assert result.success, result.message
    values = {p.name: p.value for p in result.parameters}
    assert values["youngs_modulus"] == pytest.approx(TRUE_E, rel=1e-4)
    assert values["stiffness_factor"] == pytest.approx(TRUE_FACTOR, rel=1e-2)
    for name, kappa in TRUE_CURVATURE.items():
        assert values[f"rest_curvature_y[{name}]"] == pytest.approx(kappa, abs=1e-4)
        assert result.catheters[name].rest_curvature[0].curvature[1] == pytest.approx(kappa, abs=1e-4)
    # What is left: matching by fractions of the polyline through the end points, not of the arc.
    assert max(e.rms_error for errs in result.errors.values() for e in errs.values()) < 1e-4
    assert not [w for w in result.warnings if "determine" in w], result.warnings
    # The report rebuilds each session's catheter as the fit left it.
    report = read_report_via_yaml(result)
    for name in STEPS:
        rebuilt = report.catheter(catheter, name)
        assert rebuilt.tube.youngs_modulus == pytest.approx(values["youngs_modulus"])
        assert [s.stiffness_factor for s in rebuilt.coil_sets] == pytest.approx([values["stiffness_factor"]] * 2)
        assert rebuilt.rest_curvature == result.catheters[name].rest_curvature


def read_report_via_yaml(result, tmp: Path | None = None):
    import tempfile

    import yaml

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "report.yaml"
        path.write_text(yaml.safe_dump(report_document(result), sort_keys=False))
        return read_report(path)


def test_comparison_prefers_the_true_model(catheter) -> None:
    # Noisy like the sample sessions (19 picks, 2.19 mm pixels), made by our model with sections and rest curvature.
    sessions = measured_sessions(centrelines(catheter, 40), catheter.coil_names, catheter.tube.length, [5, 0])

    def fit_variant(base, groups):
        return fit(base, sessions, steps=2, segments=16, groups=groups)

    scores = {s.variant.name: s for s in compare(catheter, fit_variant)}
    assert scores["sections+rest-curvature"].delta_bic == 0.0
    assert scores["sections+forces"].delta_bic > 0.0
    assert scores["paper"].delta_bic > 10.0 + scores["sections+forces"].delta_bic
    assert scores["sections+rest-curvature"].parameters == scores["sections+forces"].parameters == 4
    assert scores["paper"].held_out.max_tip > scores["sections+rest-curvature"].held_out.max_tip


def test_interval_covers_the_bias_of_sampling_clean_shapes(catheter) -> None:
    # The paper's point model, its true shapes solved at N = 200 and sampled at 50 points, fitted at N = 10:
    # no noise at all, but the fit's discretisation and the sampling bias E. The naive interval misses.
    points = point_sets(catheter)
    sessions = []
    for name, shapes in centrelines(points, 200, {n: 0.0 for n in STEPS}).items():
        steps = []
        for k, (currents, centreline) in enumerate(shapes):
            c = np.array([currents.get(n, 0.0) for n in points.coil_names])
            picks = centreline(np.linspace(0.0, points.tube.length, 50))
            steps.append(Observation(k, c, np.asarray(FIELD_T), picks, not currents))
        sessions.append(SessionData(name, tuple(steps)))
    e = fit(point_sets(truth(catheter, 0.0)), sessions, steps=2, segments=10).youngs_modulus
    assert e.low <= TRUE_E <= e.high, (e.low, e.high)
    assert abs(e.value - TRUE_E) > 1.96 * e.std_plain  # the naive interval would miss


def test_95_percent_intervals_cover_the_truth_in_noisy_trials(catheter) -> None:
    # 20 trials with picking noise like the sample sessions' (8 picks per step, N = 20): the
    # fit's interval of E must cover the truth in at least 16 (it covers 20), and its std
    # must be the spread of E over the trials (0.95 of it); the naive std is a third too
    # narrow (the spread is 1.6 times it), so the test can tell the two apart.
    fitted = truth(catheter, 0.0, modulus=catheter.tube.youngs_modulus)  # the section stiffness known
    shapes = centrelines(catheter, 40)
    covered, values, stds, plain = 0, [], [], []
    for trial in range(20):
        sessions = measured_sessions(shapes, catheter.coil_names, catheter.tube.length, [77, trial], picks=8)
        e = fit(fitted, sessions, steps=2, segments=20, groups=("modulus", "rest-curvature")).youngs_modulus
        covered += e.low <= TRUE_E <= e.high
        values.append(e.value)
        stds.append(e.std)
        plain.append(e.std_plain)
    spread = float(np.std(values, ddof=1))
    assert covered >= 16, covered
    assert 0.7 <= spread / np.mean(stds) <= 1.4, (spread, np.mean(stds))
    assert spread / np.mean(plain) > 1.3, (spread, np.mean(plain))


def test_fit_validation_errors(catheter, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sessions = exact_sessions(catheter, 6)
    with pytest.raises(ValueError, match="cannot fit sections: every coil set is a point"):
        fit(point_sets(catheter), sessions, groups=OURS)
    with pytest.raises(ValueError, match="unknown parameter group"):
        fit(catheter, sessions, groups="modulus,stiffness")
    with pytest.raises(ValueError, match="rest_pieces"):
        fit(catheter, sessions, groups=OURS, rest_pieces=0)
    with pytest.raises(ValueError, match="curvature_axes"):
        fit(catheter, sessions, groups=OURS, curvature_axes="w")
    point_file = tmp_path / "points.yaml"
    point_file.write_text(yaml.safe_dump(catheter_to_dict(point_sets(catheter))))
    args = [str(BAGS / "case_1a.mcap"), "--config", str(point_file), "--quiet", "-o", str(tmp_path / "x.yaml")]
    assert cli.main(["fit", *args, "--fit", "modulus,sections"]) == 1  # an error: one line, exit 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot fit sections" in err[0] and "points.yaml" in err[0], err
    assert not (tmp_path / "x.yaml").exists()
    with pytest.raises(SystemExit):
        cli.main(["fit", str(BAGS / "case_1a.mcap"), "--fit", "bogus"])
    assert "unknown parameter group" in capsys.readouterr().err


def test_fit_command_with_sections_rest_curvature_and_comparison(tmp_path: Path, capsys) -> None:
    out = tmp_path / "fitted.yaml"
    sessions = [str(BAGS / "case_1a.mcap"), str(BAGS / "case_2b.mcap")]
    args = ["--segments", "10", "--steps", "2", "--quiet", "-o", str(out)]
    # Two steps per session at N = 10 hardly determine the stiffness factor: said, and exit code 3.
    assert cli.main(["fit", *sessions, *args, "--fit", "modulus,sections,rest-curvature", "--compare"]) == 3
    text = capsys.readouterr().out
    assert "warning: the data hardly determine stiffness_factor" in text
    assert "stiffness_factor" in text and "rest_curvature_y[case_1a]" in text
    for variant in ("paper", "sections+forces", "sections+rest-curvature"):
        assert f"\n{variant} " in text
    report = out.with_name("fitted.sessions.yaml")
    fitted = load_catheter(out)
    assert all(s.stiffness_factor != 1.0 for s in fitted.coil_sets)
    evaluate = ["evaluate", *sessions, "--segments", "10", "--fit-report", str(report), "--no-plot", "--quiet"]
    assert cli.main(evaluate) == 0
    assert "case_2b" in capsys.readouterr().out
