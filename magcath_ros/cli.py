"""The ``magcath`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module, imported only when it runs, so that
``magcath solve`` never imports rclpy. A subcommand module provides
``add_arguments(parser)`` and ``run(args, ros_args) -> int``; ``ros_args`` are
the ``--ros-args ...`` tokens, passed on to ``rclpy.init`` by the nodes.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "solve": ("magcath_ros.commands.solve", "solve the deflection model once and print the shape"),
    "inverse": ("magcath_ros.commands.inverse", "coil currents that put the tip on a target"),
    "model-node": ("magcath_ros.nodes.model_node", "run the model node"),
    "inverse-node": ("magcath_ros.nodes.inverse_node", "run the inverse node"),
    "record": ("magcath_ros.nodes.recorder", "record topics into an MCAP session"),
    "replay": ("magcath_ros.nodes.replay", "play an MCAP session back"),
    "bag": ("magcath_ros.bag.cli", "inspect and recover MCAP sessions"),
    "demo": ("magcath_ros.demo", "replay the bundled session through the model node"),
    "evaluate": ("magcath_ros.commands.evaluate", "compare the model with a session's measured shapes"),
    "fit": ("magcath_ros.commands.fit", "fit Young's modulus and rest-shape forces to sessions"),
    "scanner-sim": ("magcath_ros.nodes.scanner_sim", "run the scanner simulator (the catheter as built, tracked)"),
    "bringup": ("magcath_ros.bringup", "start the model, inverse (and simulator, recorder) nodes as processes"),
    "target": ("magcath_ros.nodes.target", "publish one tip target to the inverse node"),
    "targets": ("magcath_ros.nodes.targets", "play a list of tip targets with dwell times"),
}


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` at ``--ros-args``: (our arguments, ROS arguments)."""
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


_NEGATIVE_VALUE = re.compile(r"^-[0-9.]")


def join_negative_values(argv: list[str]) -> list[str]:
    """``--field -3,0,0`` -> ``--field=-3,0,0``: argparse would take a value
    like ``-3,0,0`` for an option."""
    out: list[str] = []
    for token in argv:
        if out and _NEGATIVE_VALUE.match(token) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="magcath", description="MRI-actuated steerable catheter: model, nodes and sessions."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (_module, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    own, ros_args = split_ros_args(argv)
    if not own or own[0] not in SUBCOMMANDS:
        build_parser().parse_args(own)  # prints usage / help and exits
        return 2
    name = own[0]
    module = importlib.import_module(SUBCOMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"magcath {name}", description=SUBCOMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(join_negative_values(own[1:]))
    return int(module.run(args, ros_args) or 0)


if __name__ == "__main__":
    sys.exit(main())
