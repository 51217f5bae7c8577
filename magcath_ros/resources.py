"""Where the package's data files are: the source tree, or the installed share directory."""

from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "magcath_ros"
_SOURCE_ROOT = Path(__file__).resolve().parent.parent


def share_path(relative: str) -> Path:
    """``relative`` (e.g. ``msg_config/prototype.yaml``) in the source tree when
    running from a checkout, else in ``share/magcath_ros`` of the ament index
    (a colcon or apt install) or of this Python's prefix (a pip install)."""
    candidates = [_SOURCE_ROOT]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)))
    except (LookupError, OSError, ImportError):  # not in an ament index (a plain venv)
        pass
    candidates.append(Path(sys.prefix) / "share" / PACKAGE)
    for base in candidates:
        if (base / relative).exists():
            return base / relative
    return _SOURCE_ROOT / relative


def default_catheter_path() -> Path:
    """The prototype's catheter description."""
    return share_path("msg_config/prototype.yaml")
