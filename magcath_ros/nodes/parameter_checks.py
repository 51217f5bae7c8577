"""Checks of a node process's ROS arguments and parameters, each failure one clear line.

rclpy on its own raises an ``RCLError`` traceback for a missing or broken
``--params-file``, an ``InvalidParameterTypeException`` traceback for
``-p segments:=forty``, and silently ignores a misspelled parameter or a params file
whose top-level key names another node. :func:`magcath_ros.nodes.process.run_node`
runs these checks for every node process:

* :func:`params_files` - before ``rclpy.init``: every ``--params-file`` exists;
* :func:`rcl_error_line` / :func:`parameter_error_line` - rclpy's errors in one line;
* :func:`check_parameters` - after the node is built: no parameter given for it that
  it does not declare (naming the closest declared one), and every params file has a
  section for this node.
"""

from __future__ import annotations

import difflib
import itertools
import re
from collections.abc import Sequence
from pathlib import Path

import yaml
from rclpy.node import Node

_PARAMS_FILE_FLAGS = ("--params-file",)
_RCL_LOCATION = re.compile(r",? at /\S+:\d+")
_TYPE_ERROR = re.compile(r"Trying to set parameter '(.+?)' to '(.*)' of type '(\w+)', expecting type '(\w+)'")
_TYPE_WORDS = {
    "BOOL": "a boolean (true/false)", "INTEGER": "an integer", "DOUBLE": "a floating-point number",
    "STRING": "a string", "BYTE_ARRAY": "a byte array", "BOOL_ARRAY": "a list of booleans",
    "INTEGER_ARRAY": "a list of integers", "DOUBLE_ARRAY": "a list of floating-point numbers",
    "STRING_ARRAY": "a list of strings",
}  # fmt: skip
# Parameters ROS itself understands without a declaration (QoS overrides of publishers).
_ROS_PREFIXES = ("qos_overrides.",)


def params_files(ros_args: Sequence[str]) -> list[Path]:
    """The ``--params-file`` files of ``ros_args``; ``ValueError`` for a missing one."""
    files = []
    for flag, value in itertools.pairwise(ros_args):
        if flag in _PARAMS_FILE_FLAGS:
            path = Path(value)
            if not path.is_file():
                raise ValueError(f"--params-file {value}: no such file")
            files.append(path)
    return files


def rcl_error_line(exc: BaseException) -> str:
    """An ``RCLError`` of ``rclpy.init`` (e.g. a params file that is not valid YAML) without its C source locations."""
    return _RCL_LOCATION.sub("", str(exc)).strip()


def parameter_error_line(exc: BaseException) -> str:
    """rclpy's parameter exception in words: ``parameter 'segments' must be an integer, not the string 'forty'``."""
    match = _TYPE_ERROR.search(str(exc))
    if match is None:
        return f"bad parameter: {exc}"
    name, value, given, expected = match.groups()
    given_words = _TYPE_WORDS.get(given, given.lower()).split(" (")[0]
    return (
        f"parameter {name!r} must be {_TYPE_WORDS.get(expected, expected.lower())}, "
        f"not {given_words} ({value!r}): e.g. -p {name}:=<value> in the right type"
    )


def _key_pattern(key: str) -> re.Pattern[str]:
    """A params file's top-level key (``catheter_model``, ``/ns/node``, ``/**``, ``/**/node``) as a regex."""
    key = key if key.startswith("/") else f"/{key}"
    out = ""
    i = 0
    while i < len(key):
        if key.startswith("/**", i):
            out += "(/.*)?"
            i += 3
        elif key[i] == "*":
            out += "[^/]*"
            i += 1
        else:
            out += re.escape(key[i])
            i += 1
    return re.compile(out)


def check_parameters(node: Node, files: Sequence[Path]) -> None:
    """:func:`check_files` and :func:`check_declared`."""
    check_files(node, files)
    check_declared(node)


def check_files(node: Node, files: Sequence[Path]) -> None:
    """``ValueError`` for a params file with no section for ``node``."""
    name = node.get_fully_qualified_name()
    for path in files:
        try:
            data = yaml.safe_load(path.read_text())
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:  # rcl parsed it, so this is unexpected
            raise ValueError(f"--params-file {path}: cannot be read ({exc})") from None
        keys = [str(k) for k in data] if isinstance(data, dict) else []
        if not any(_key_pattern(k).fullmatch(name) for k in keys):
            raise ValueError(
                f"--params-file {path}: no section for this node {name} (its top-level keys: "
                f"{', '.join(keys) or 'none'}); the key must be the node's name, e.g. {node.get_name()}:"
            )


def check_declared(node: Node) -> None:
    """``ValueError`` naming each parameter given for ``node`` (``-p``, a params file,
    ``parameter_overrides``) that it does not declare, with the closest declared name.
    Call it once the node has declared its parameters."""
    declared = set(node.get_parameters_by_prefix(""))
    # The -p and params-file values for this node: rclpy keeps them here and has no public accessor.
    given = set(node._parameter_overrides)
    unknown = sorted(p for p in given - declared if not p.startswith(_ROS_PREFIXES))
    if unknown:
        hints = []
        for p in unknown:
            close = difflib.get_close_matches(p, sorted(declared), n=1)
            hints.append(f"{p!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ValueError(
            f"unknown parameter {', '.join(hints)} for node {node.get_fully_qualified_name()}; "
            f"its parameters: {', '.join(sorted(declared))}"
        )
