"""The package's version, from its installed distribution."""

from __future__ import annotations

DISTRIBUTION = "magcath_ros"


def package_version() -> str:
    """The installed version of magcath_ros (``"dev"`` when run from a source tree that is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        return "dev"
