"""``magcath bag``: inspect and recover MCAP sessions.

``magcath bag info SESSION.mcap [MORE.mcap ...]`` prints topics, types, counts,
start and duration (the files of a split session can be given together);
``magcath bag recover BROKEN.mcap FIXED.mcap [--overwrite]`` rewrites every readable
message of a truncated or damaged session (a recorder killed with SIGKILL, a damaged
chunk) into a valid file, and reports what it skipped by byte offset and topic. FIXED
is never replaced unless ``--overwrite`` is given. Errors are one line on stderr, exit 1.
"""

from __future__ import annotations

import argparse
import sys

from . import mcap_io


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``info`` and ``recover`` actions."""
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    parser.epilog = "Exit codes: 0 done, 1 error (one line on stderr naming the file and the problem), 2 usage error."
    info = actions.add_parser(
        "info",
        help="topics, types, message counts, start and duration",
        description="Print topics, types, message counts, start and duration (from the summary section) on stdout; "
        "writes no file.",
    )
    info.add_argument("session", nargs="+", help="the .mcap file(s) of one session")
    recover = actions.add_parser(
        "recover",
        help="rescue every readable message of a truncated or damaged session",
        description="Rewrite every readable message of BROKEN into FIXED; a damaged chunk loses only its own "
        "messages, reported with its byte offset and topics. Output: FIXED only (refused if it exists, "
        "unless --overwrite).",
    )
    recover.add_argument("broken", help="the truncated or damaged .mcap file")
    recover.add_argument("fixed", help="the .mcap file to write (must not exist, unless --overwrite)")
    recover.add_argument("--overwrite", action="store_true", help="replace FIXED if it exists")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Run the chosen action; errors about files go to stderr with exit status 1."""
    del ros_args  # no node here
    try:
        if args.action == "info":
            print(mcap_io.info(args.session).format())
        else:
            print(mcap_io.recover(args.broken, args.fixed, overwrite=args.overwrite).format())
    except (ValueError, OSError) as exc:
        print(f"magcath bag {args.action}: error: {exc}", file=sys.stderr)
        return 1
    return 0
