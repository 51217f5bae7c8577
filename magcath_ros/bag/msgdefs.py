"""ROS 2 message definitions (``ros2msg`` schema text) and message classes by type name.

The MCAP ``ros2`` profile stores, for each channel, the full definition of its type:
the type's own ``.msg`` text, then every type it depends on (directly or not) once,
each after a line of 80 ``=`` and a line ``MSG: pkg/Type``. This is what rosbag2's
MCAP storage plugin writes and what rosbags, mcap_ros2 and Foxglove read.

The ``.msg`` files are found in ``<prefix>/share/<pkg>/msg/``. Prefixes are taken from
the ament index (``AMENT_PREFIX_PATH``, set in a sourced ROS 2 install), then from the
running interpreter's prefix and from the location of the package's Python module,
which covers a venv of PyPI ROS wheels where ``AMENT_PREFIX_PATH`` is not set.

Nothing here imports rclpy; :func:`message_class` imports only the message package.
"""

from __future__ import annotations

import importlib
import re
import sys
from functools import cache
from pathlib import Path
from typing import Any

SEPARATOR = "=" * 80

PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)  # fmt: skip

_TYPE_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:msg/)?([A-Za-z][A-Za-z0-9_]*)$")
# The field type at the start of a field line: "geometry_msgs/Pose[] poses", "string<=5 x".
_FIELD_TYPE = re.compile(r"^\s*([A-Za-z][A-Za-z0-9_/]*)")


def split_type_name(type_name: str) -> tuple[str, str]:
    """``'nav_msgs/msg/Path'`` or ``'nav_msgs/Path'`` -> ``('nav_msgs', 'Path')``.

    Raises:
        ValueError: the name is not of the form ``pkg/msg/Type`` or ``pkg/Type``.
    """
    match = _TYPE_NAME.match(type_name.strip())
    if match is None:
        raise ValueError(f"not a ROS 2 message type name: {type_name!r} (expected pkg/msg/Type)")
    return match.group(1), match.group(2)


def normalize_type_name(type_name: str) -> str:
    """The ``pkg/msg/Type`` form rosbag2 and the MCAP ros2 profile use."""
    package, name = split_type_name(type_name)
    return f"{package}/msg/{name}"


def _candidate_prefixes(package: str) -> list[Path]:
    """Install prefixes that may hold ``share/<package>``, most specific first."""
    prefixes: list[Path] = []
    try:
        from ament_index_python.search_paths import get_search_paths

        prefixes += [Path(p) for p in get_search_paths()]
    except (ImportError, OSError):  # no ament_index_python, or AMENT_PREFIX_PATH unset
        pass
    prefixes.append(Path(sys.prefix))
    try:
        module = importlib.import_module(package)
    except ImportError:
        module = None
    module_file = getattr(module, "__file__", None)
    if module_file:
        # <prefix>/lib/pythonX.Y/site-packages/<package>/__init__.py
        prefixes.append(Path(module_file).resolve().parents[4])
    return prefixes


@cache
def package_share_directory(package: str) -> Path:
    """The ``share/<package>`` directory of an installed ROS package.

    Raises:
        LookupError: the package is not installed where ament (or this interpreter) looks.
    """
    for prefix in _candidate_prefixes(package):
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
        share = prefix / "share" / package
        if marker.exists() and share.is_dir():
            return share
    raise LookupError(f"ROS package {package!r} not found in the ament index or under {sys.prefix}")


@cache
def msg_file_text(type_name: str) -> str:
    """The text of the ``.msg`` file of ``type_name``, as installed.

    Raises:
        LookupError: the package or its ``.msg`` file is not installed.
    """
    package, name = split_type_name(type_name)
    path = package_share_directory(package) / "msg" / f"{name}.msg"
    if not path.is_file():
        raise LookupError(f"no message definition {path} for {type_name!r}")
    return path.read_text(encoding="utf-8")


def msg_dependencies(text: str, package: str) -> list[str]:
    """Complex field types used in a ``.msg`` text, as ``pkg/Type``, sorted, each once.

    Comments, constants and primitive fields are skipped; a type without a package
    is taken from ``package`` (the package the text belongs to).
    """
    dependencies: set[str] = set()
    for raw_line in text.splitlines():
        line = raw_line.split("#", 1)[0].strip()
        match = _FIELD_TYPE.match(line)
        if not line or match is None:
            continue
        field_type = re.split(r"<=|\[", match.group(1))[0]
        if field_type in PRIMITIVE_TYPES:
            continue
        if "/" in field_type:
            dep_package, dep_name = split_type_name(field_type)
        else:
            dep_package, dep_name = package, field_type
        dependencies.add(f"{dep_package}/{dep_name}")
    return sorted(dependencies)


@cache
def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` schema text of ``type_name`` (e.g. ``'nav_msgs/msg/Path'``).

    The type's own ``.msg`` text, then each dependency once, depth first, each preceded
    by a line of 80 ``=`` and a line ``MSG: pkg/Type`` (the layout rosbag2 writes).

    Raises:
        ValueError: ``type_name`` is not a message type name.
        LookupError: a ``.msg`` file is not installed.
    """
    seen: set[str] = set()

    def expand(name: str) -> str:
        package, _ = split_type_name(name)
        text = msg_file_text(name)
        for dependency in msg_dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                text += f"\n{SEPARATOR}\nMSG: {dependency}\n" + expand(dependency)
        return text

    return expand(type_name)


@cache
def message_class(type_name: str) -> type[Any]:
    """The Python message class of ``type_name``, e.g. ``nav_msgs.msg.Path``.

    Raises:
        ValueError: ``type_name`` is malformed, or its package is not importable, or it
            has no such message.
    """
    package, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f"{package}.msg")
    except ImportError as exc:
        raise ValueError(f"message package of {type_name!r} is not importable: {exc}") from exc
    cls = getattr(module, name, None)
    if not isinstance(cls, type):
        raise ValueError(f"no message {name!r} in {package}.msg (for {type_name!r})")
    return cls


def type_name_of(message: Any) -> str:
    """``'nav_msgs/msg/Path'`` for a ``nav_msgs.msg.Path`` instance or class."""
    cls = message if isinstance(message, type) else type(message)
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"
