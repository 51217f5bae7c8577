"""The commands tell the truth (issue 10): nothing is overwritten without --overwrite
(items 1, 2), unsound results say so in text, JSON and exit code (item 5), bad input
gets one line (item 8), and --version / the nodes' --help (item 10)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from magcath_ros.bag import mcap_io
from magcath_ros.cli import main as magcath
from magcath_ros.commands.inverse import format_result, result_exit_code
from magcath_ros.commands.solve import solution_exit_code, solution_status
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
from magcath_ros.nodes import feedback, inverse_node, model_node, scanner_sim, tracker
from magcath_ros.nodes.recorder import Recorder
from magcath_ros.version import package_version

ROOT = Path(__file__).resolve().parents[1]
BAGS = ROOT / "bags"
UNSTABLE = ["--current", "distal_axial=0.2", "--field", "3e-6,0,-3"]  # an axial coil anti-aligned with the field


# --------------------------------------------------------------------------- item 5


def test_solve_says_unstable_in_text_json_and_exit_code(capsys) -> None:
    assert magcath(["solve", "--segments", "8", *UNSTABLE]) == 3
    status = capsys.readouterr().out.splitlines()[0]
    assert "UNSTABLE" in status and "unstable equilibrium" in status, status
    assert magcath(["solve", "--segments", "8", *UNSTABLE, "--json"]) == 3
    data = json.loads(capsys.readouterr().out)
    assert data["converged"] is True and data["stable"] is False and "unstable" in data["message"]
    assert data["units"]["positions"].startswith("m") and data["units"]["residual"] == "N m"
    assert magcath(["solve", "--segments", "8", "--current", "distal_axial=0.1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["stable"] is True
    # Not converged is 4, and the status line says so.
    model = DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), 8, max_iterations=1)
    sol = model.solve({"distal_axial": 0.2}, (-3.0, 0.0, 0.0))
    assert not sol.converged and solution_exit_code(sol) == 4 and "NOT converged" in solution_status(sol)


def test_inverse_says_out_of_reach_in_text_json_and_exit_code(capsys) -> None:
    inverse = InverseSolver(DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), 6))
    result = inverse.solve((-0.3, 0.0, 0.1), (-3.0, 0.0, 0.0))  # far beyond the 158 mm catheter
    assert result.status == "closest" and result_exit_code(result) == 3
    assert "out of reach" in format_result(result)
    data = json.loads(json.dumps(result.to_dict()))
    assert data["stable"] is True and data["units"]["currents"] == "A" and data["units"]["position_error"] == "m"
    assert magcath(["inverse", "--segments", "6", "--target=0,0,-0.1"]) == 1  # behind the clamp: one line
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("magcath inverse: error: ")


def test_help_states_the_exit_codes(capsys) -> None:
    for command in ("solve", "inverse"):
        with pytest.raises(SystemExit):
            magcath([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert "3 converged but unstable" in text and "4 not converged" in text and "1 error" in text


# --------------------------------------------------------------------------- items 1, 2


def test_record_never_overwrites_without_the_flag(tmp_path, make_node) -> None:
    out = tmp_path / "kept.mcap"
    mcap_io.write_messages(out, [])
    size = out.stat().st_size
    with pytest.raises(FileExistsError, match=r"kept\.mcap already exists: not replaced without --overwrite"):
        make_node(Recorder, str(out))
    assert out.stat().st_size == size
    split = tmp_path / "split.mcap"
    (tmp_path / "split_1.mcap").write_bytes(b"a split file of an earlier session")
    with pytest.raises(FileExistsError, match=r"split_1\.mcap"):
        make_node(Recorder, str(split), split_duration=1.0)
    recorder = make_node(Recorder, str(out), overwrite=True)
    recorder.close()
    assert mcap_io.info(out).message_count == 0


def test_evaluate_and_fit_refuse_named_outputs_and_number_default_ones(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    session = str(BAGS / "case_2b.mcap")
    quick = ["--segments", "5", "--quiet"]
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"an earlier evaluation")
    assert magcath(["evaluate", session, "-o", str(taken), *quick]) == 1
    assert "--overwrite" in capsys.readouterr().err and taken.read_bytes() == b"an earlier evaluation"
    assert magcath(["evaluate", session, "-o", str(taken), "--overwrite", *quick]) == 0
    assert mcap_io.info(taken).message_count > 0 and (tmp_path / "case_2b.png").is_file()
    # Default picture directories: out/evaluate, then out/evaluate_2; never replaced.
    assert magcath(["evaluate", session, *quick]) == 0
    assert magcath(["evaluate", session, *quick]) == 0
    assert (tmp_path / "out/evaluate/case_2b.png").is_file() and (tmp_path / "out/evaluate_2/case_2b.png").is_file()
    capsys.readouterr()

    fit = ["fit", session, "--steps", "1", "--segments", "10", "--force-axes", "xz", "--quiet"]
    (tmp_path / "out/fitted.yaml").write_text("# an earlier fit\n")
    assert magcath(fit) == 3  # a force along the hanging catheter from two steps: not determined, and it says so
    assert "wrote out/fitted_2.yaml and out/fitted_2.sessions.yaml" in capsys.readouterr().out
    assert (tmp_path / "out/fitted.yaml").read_text() == "# an earlier fit\n"
    assert magcath([*fit, "-o", "out/fitted.yaml"]) == 1  # refused before the fit runs
    assert "out/fitted.yaml" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        magcath(["fit", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "out/fitted.yaml" in text and "--overwrite" in text and "out/fitted_<n>.yaml" in text


# --------------------------------------------------------------------------- item 8


def test_bad_input_gets_one_line_naming_the_file(tmp_path, capsys) -> None:
    def one_line(argv: list[str], code: int = 1) -> str:
        assert magcath(argv) == code
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1, lines
        return lines[0]

    line = one_line(["solve", "--config", str(BAGS / "case_1a.mcap")])
    assert "case_1a.mcap: not a catheter YAML: it is an MCAP session" in line
    config = tmp_path / "no_modulus.yaml"
    config.write_text("\n".join(x for x in (ROOT / "msg_config/prototype.yaml").read_text().splitlines()
                                if "youngs_modulus" not in x))  # fmt: skip
    assert "no_modulus.yaml" in one_line(["solve", "--config", str(config)])
    fitted = tmp_path / "fitted.yaml"
    fitted.write_text((ROOT / "msg_config/prototype.yaml").read_text())
    (tmp_path / "fitted.sessions.yaml").write_text("youngs_modulus: {value: 1.0e7}\nsessions: {}\n")
    line = one_line(["evaluate", str(BAGS / "case_1a.mcap"), "--fit-report", str(fitted), "--no-plot"])
    assert "not a fit report" in line and "fitted.sessions.yaml" in line
    with pytest.raises(SystemExit) as exit_info:
        magcath(["solve", "--field", "3,0"])
    assert exit_info.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--field: expected x,y,z, got '3,0'" in line


# --------------------------------------------------------------------------- item 10


def test_version_and_node_help_from_the_parameter_specs(capsys) -> None:
    with pytest.raises(SystemExit):
        magcath(["--version"])
    assert capsys.readouterr().out.strip() == f"magcath {package_version()}"
    nodes = (("model-node", model_node), ("inverse-node", inverse_node), ("feedback", feedback),
             ("scanner-sim", scanner_sim), ("tracker", tracker))  # fmt: skip
    for command, node in nodes:
        with pytest.raises(SystemExit):
            magcath([command, "--help"])
        text = capsys.readouterr().out
        flat = " ".join(text.split())
        for name, default, description, _ in node.PARAMETERS:
            shown = (
                str(default).lower()
                if isinstance(default, bool)
                else repr(default)
                if isinstance(default, str)
                else str(default)
            )
            entry = (
                rf"{re.escape(name)} \(\w+, default {re.escape(shown)}\): {re.escape(' '.join(description.split()))}"
            )
            assert re.search(entry, flat), (name, shown)
            if name.endswith("_topic"):
                message_type = description.split()[1].rstrip(":")
                assert any(default in x and message_type in x for x in text.splitlines()), (name, message_type)
