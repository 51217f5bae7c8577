"""Where the package's data files are: installed share directory or source tree."""

from __future__ import annotations

from pathlib import Path

PACKAGE = "magcath_ros"
_SOURCE_ROOT = Path(__file__).resolve().parent.parent


def share_path(relative: str) -> Path:
    """``relative`` (e.g. ``msg_config/prototype.yaml``) in the source tree when
    running from a checkout, else in the installed ``share/magcath_ros``."""
    source = _SOURCE_ROOT / relative
    if source.exists():
        return source
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return source
    try:
        return Path(get_package_share_directory(PACKAGE)) / relative
    except PackageNotFoundError:
        return source


def default_catheter_path() -> Path:
    """The prototype's catheter description."""
    return share_path("msg_config/prototype.yaml")
