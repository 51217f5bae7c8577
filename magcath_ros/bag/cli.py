"""``magcath bag``: inspect and recover MCAP sessions.

``magcath bag info SESSION.mcap [MORE.mcap ...]`` prints topics, types, counts,
start and duration (the files of a split session can be given together);
``magcath bag recover BROKEN.mcap FIXED.mcap`` rewrites every complete message of a
truncated session (e.g. a recorder killed with SIGKILL) into a valid file.
"""

from __future__ import annotations

import argparse
import sys

from . import mcap_io


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``info`` and ``recover`` actions."""
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    info = actions.add_parser("info", help="topics, types, message counts, start and duration")
    info.add_argument("session", nargs="+", help="the .mcap file(s) of one session")
    recover = actions.add_parser("recover", help="rescue the complete messages of a truncated session")
    recover.add_argument("broken", help="the truncated .mcap file")
    recover.add_argument("fixed", help="the .mcap file to write")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Run the chosen action; errors about files go to stderr with exit status 1."""
    del ros_args  # no node here
    try:
        if args.action == "info":
            print(mcap_io.info(args.session).format())
        else:
            print(mcap_io.recover(args.broken, args.fixed).format())
    except (ValueError, OSError) as exc:
        print(f"magcath bag {args.action}: error: {exc}", file=sys.stderr)
        return 1
    return 0
