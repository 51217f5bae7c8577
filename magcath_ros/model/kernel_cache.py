"""Numba's cache of the kernels, invalidated by a change to any of them.

Numba keys a cached kernel on the source of the file that defines it only, but
a kernel here carries the code of the kernels it calls from other files (the
Newton iteration in ``newton.py`` holds the recursion of ``equilibrium.py``).
After an edit or a ``git pull`` that changes ``equilibrium.py`` alone, numba
would load the Newton iteration with the old physics in it. So the kernels of
this package are keyed on one digest of all its kernel sources: a change to any
of them compiles them all again, once.

The cache stays where numba puts it (``NUMBA_CACHE_DIR``, else ``__pycache__``
beside the sources, else the per-user cache directory); only the key changes.
This uses numba's cache locators (``numba.core.caching``), which numba keeps as
an extension point: a locator class ahead of numba's own for the files of this
package.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from numba.core import caching

MODEL_PACKAGE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=1)
def sources_digest() -> bytes:
    """One digest of the model package's kernel sources (names and contents of the files
    that compile anything with numba): editing the fit or the inverse compiles nothing."""
    digest = hashlib.sha256()
    for path in sorted(MODEL_PACKAGE.glob("*.py")):
        content = path.read_bytes()
        if b"@njit" in content:
            digest.update(path.name.encode())
            digest.update(content)
    return digest.digest()


class _WholePackageStamp:
    """A locator mixin: for this package's files, the stamp is :func:`sources_digest`."""

    @classmethod
    def from_function(cls, py_func, py_file):  # type: ignore[no-untyped-def]
        if Path(py_file).resolve().parent != MODEL_PACKAGE:
            return None  # another package's kernel: numba's own locators
        return super().from_function(py_func, py_file)  # type: ignore[misc]

    def get_source_stamp(self) -> bytes:
        return sources_digest()


def _numba_locators() -> list[type]:
    """Numba's locators, in its order of preference (names of numba >= 0.61, with underscores before)."""
    names = ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")
    return [getattr(caching, name, None) or getattr(caching, f"_{name}") for name in names]


_IMPL = getattr(caching, "CacheImpl", None) or caching._CacheImpl
_OURS = [type(f"WholePackage{c.__name__}", (_WholePackageStamp, c), {}) for c in _numba_locators()]
if not any(issubclass(c, _WholePackageStamp) for c in _IMPL._locator_classes):
    _IMPL._locator_classes[:0] = _OURS
