"""``magcath bringup --sim --images``: the simulator with images, the tracker, the slice follower, the feedback."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import yaml

from magcath_ros import cli
from magcath_ros.bringup import add_arguments, plan
from magcath_ros.imaging.slices import CORONAL, SAGITTAL
from magcath_ros.nodes.slice_parameters import slice_parameters

ROOT = Path(__file__).resolve().parents[1]


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_images_start_the_tracker_and_switch_the_simulators_images_on(tmp_path: Path) -> None:
    directory = tmp_path / "params"
    shutil.copytree(ROOT / "msg_config", directory)
    nodes = {n.name: n for n in plan(_parse("--sim", "--images", "--params-dir", str(directory)), [])}
    assert list(nodes) == ["sim", "tracker", "follower", "supervisor", "model", "feedback"]
    assert nodes["sim"].argv[-4:] == ["-p", "images:=true", "-p", "dynamics:=false"]
    assert nodes["tracker"].argv[3:5] == ["magcath_ros.cli", "tracker"]
    assert str(directory / "tracker_node.yaml") in nodes["tracker"].argv
    assert nodes["follower"].argv[3:5] == ["magcath_ros.cli", "slice-follower"]
    assert str(directory / "slice_follower.yaml") in nodes["follower"].argv
    assert nodes["feedback"].argv[-2:] == ["-p", "stale_after:=1.0"]
    assert "images:=true" not in " ".join(plan(_parse("--sim", "--params-dir", str(directory)), [])[0].argv)


def test_images_without_the_simulator_is_a_usage_error(capsys) -> None:
    assert cli.main(["bringup", "--images"]) == 2
    assert "--images needs --sim" in capsys.readouterr().err
    assert cli.main(["bringup", "--sim", "--sagittal"]) == 2
    assert "--sagittal needs --images" in capsys.readouterr().err
    assert cli.main(["bringup", "--sim", "--void-pattern"]) == 2
    assert "--void-pattern needs --images" in capsys.readouterr().err


def test_void_pattern_reaches_the_tracker_alone() -> None:
    nodes = {n.name: n for n in plan(_parse("--sim", "--images", "--void-pattern"), [])}
    for name, node in nodes.items():
        assert ("void_pattern:=true" in node.argv) == (name == "tracker"), name
    assert "void_pattern:=true" not in plan(_parse("--sim", "--images"), [])[1].argv


def test_sagittal_gives_the_simulator_and_the_tracker_alone_the_two_slice_plan() -> None:
    nodes = {n.name: n for n in plan(_parse("--sim", "--images", "--sagittal"), [])}
    expected = slice_parameters((CORONAL, SAGITTAL))
    for name, node in nodes.items():
        overrides = dict(a.split(":=", 1) for a in node.argv if a.startswith("slices"))
        assert bool(overrides) == (name in ("sim", "tracker")), name  # the others refuse undeclared parameters
        if overrides:
            assert overrides["slices"] == "[coronal, sagittal]"
            assert set(overrides) == set(expected)
            for key, value in expected.items():
                if key != "slices":
                    assert yaml.safe_load(overrides[key]) == value, key
