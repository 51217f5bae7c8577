"""One line on stderr while the compiled kernels are being compiled.

The kernels (numba, ``cache=True``) compile once, on the first use after an
install or an upgrade (how long, and how long a cached load takes:
``bench/results/compile_time.md``); every later process loads them from the cache. So that the
first run does not look hung, the first compilation in a process prints one
line saying so and where the cache goes: ``__pycache__`` beside the sources
when that is writable, otherwise numba's per-user cache directory (for a
read-only install such as a ROS install under /opt); ``NUMBA_CACHE_DIR``
overrides both.
"""

from __future__ import annotations

import sys

from numba.core import event


class _CompileNotice(event.Listener):
    """Prints the notice at the first compilation it sees, then stays quiet."""

    def __init__(self) -> None:
        self.told = False

    def on_start(self, ev: event.Event) -> None:
        dispatcher = ev.data.get("dispatcher")
        module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
        if self.told or not module.startswith("magcath_ros."):
            return  # another package's numba code (e.g. a peer solver's) is none of ours
        self.told = True
        cache = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
        where = f" in {cache}" if cache else ""
        print(
            "magcath_ros: compiling the model's kernels, once (minutes; magcath compile does it ahead of time); "
            f"later runs load them from the cache{where}",
            file=sys.stderr,
            flush=True,
        )

    def on_end(self, ev: event.Event) -> None:
        pass


NOTICE = _CompileNotice()
"""The listener; a process that compiles for another one (``magcath compile``'s second
process) sets ``NOTICE.told`` so that the user sees the notice once."""
event.register("numba:compile", NOTICE)
