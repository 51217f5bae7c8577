"""The ``magcath`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module, imported only when it runs, so that
``magcath solve`` never imports rclpy. A subcommand module provides
``add_arguments(parser)`` and ``run(args, ros_args) -> int``; ``ros_args`` are
the ``--ros-args ...`` tokens, passed on to ``rclpy.init`` by the nodes.

Exit codes, the same for every subcommand: :mod:`magcath_ros.exit_codes`.
"""

from __future__ import annotations

import importlib
import os
import sys

from magcath_ros.arguments import HelpFormatter, Parser, join_negative_values, split_ros_args, subcommand_parser
from magcath_ros.exit_codes import EXIT_CODES, EXIT_ERROR, EXIT_OK, EXIT_USAGE
from magcath_ros.version import package_version

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "compile": ("magcath_ros.commands.compile", "compile the model's kernels into numba's cache (after an install)"),
    "solve": ("magcath_ros.commands.solve", "solve the deflection model once and print the shape"),
    "inverse": ("magcath_ros.commands.inverse", "coil currents that put the tip on a target"),
    "model-node": ("magcath_ros.nodes.model_node", "run the model node"),
    "inverse-node": ("magcath_ros.nodes.inverse_node", "run the inverse node"),
    "feedback": ("magcath_ros.nodes.feedback", "run the feedback node (the closed loop on the measured tip)"),
    "record": ("magcath_ros.nodes.recorder", "record topics into an MCAP session"),
    "replay": ("magcath_ros.nodes.replay", "play an MCAP session back"),
    "bag": ("magcath_ros.bag.cli", "inspect and recover MCAP sessions"),
    "demo": ("magcath_ros.demo", "replay the bundled session through the model node"),
    "evaluate": ("magcath_ros.commands.evaluate", "compare the model with a session's measured shapes"),
    "fit": ("magcath_ros.commands.fit", "fit the modulus, rest forces or curvature, section stiffness to sessions"),
    "scanner-sim": ("magcath_ros.nodes.scanner_sim", "run the scanner simulator (the catheter as built, tracked)"),
    "tracker": ("magcath_ros.nodes.tracker", "run the catheter tracker (the tip and centreline found in MR images)"),
    "slice-follower": (
        "magcath_ros.nodes.slice_follower",
        "run the slice follower (the scanner's slices moved through each new target)",
    ),
    "track": ("magcath_ros.commands.track", "track every MR image of a session: its measured path and tip, for fit"),
    "bringup": ("magcath_ros.bringup", "start the model, inverse (and simulator, recorder) nodes as processes"),
    "target": ("magcath_ros.nodes.target", "publish one tip target to the inverse node"),
    "targets": ("magcath_ros.nodes.targets", "play a list of tip targets with dwell times"),
    "supervisor": ("magcath_ros.nodes.supervisor", "run the coil supervisor, the only publisher of the coils' command"),
    "stop": ("magcath_ros.nodes.stop", "engage (or --release) the emergency stop of the coil currents"),
    "reset": ("magcath_ros.nodes.reset", "reset the coil supervisor after a released emergency stop"),
    "igtl": ("magcath_ros.nodes.igtl_bridge", "run the OpenIGTLink bridge (3D Slicer, scanners): targets, images in"),
    "foxglove": ("magcath_ros.nodes.foxglove_bridge", "stream the package's topics to Foxglove (WebSocket, view only)"),
}

#: Libraries of an extra, not of the base install: a missing one gets one line naming what to install.
OPTIONAL_MODULES = {"pyigtl": "magcath_ros[bridges]", "foxglove": "magcath_ros[bridges]"}


def build_parser() -> Parser:
    parser = Parser(
        prog="magcath",
        description="MRI-actuated steerable catheter: model, nodes and sessions.",
        epilog=EXIT_CODES,
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (_module, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    own, ros_args = split_ros_args(argv)
    if not own or own[0] not in SUBCOMMANDS:
        build_parser().parse_args(own)  # prints usage, help or the version and exits
        return EXIT_USAGE
    name = own[0]
    try:
        module = importlib.import_module(SUBCOMMANDS[name][0])
    except ModuleNotFoundError as exc:
        if exc.name not in OPTIONAL_MODULES:
            raise
        print(f"magcath {name}: error: {exc}: pip install '{OPTIONAL_MODULES[exc.name]}'", file=sys.stderr)
        return EXIT_ERROR
    parser = subcommand_parser(f"magcath {name}", SUBCOMMANDS[name][1], module.add_arguments)
    args = parser.parse_args(join_negative_values(own[1:]))
    try:
        return int(module.run(args, ros_args) or 0)
    except BrokenPipeError:  # stdout closed early (e.g. `| head`): not an error of ours
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - replaces the closed stream until exit
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
