"""Where a command's outputs go, and the rule that nothing is overwritten by accident.

The rule, for every command that writes files:

* a name the user gave (``-o``, ``--report``, ``--plot-dir``) is used as given, and an
  existing file there is refused with one line, unless ``--overwrite`` is given;
* a default name never replaces anything: if it is taken, the first free numbered
  variant (``out/fitted_2.yaml``, ``out/evaluate_2/``) is used, and the command prints
  where its outputs went.

All outputs of a run are settled before the work starts, so a long fit never fails
at the end over its output file.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from magcath_ros.bag.mcap_io import refuse_existing


def claim(paths: Sequence[Path], overwrite: bool) -> None:
    """Check the outputs the user named: ``FileExistsError`` (naming ``--overwrite``)
    for the existing ones, unless ``overwrite``."""
    if not overwrite:
        refuse_existing([p for p in paths if p.exists()])


def numbered(path: Path, n: int) -> Path:
    """``out/fitted.yaml`` -> ``out/fitted_2.yaml`` (n = 2), ``out/evaluate`` -> ``out/evaluate_2``;
    n = 1 is ``path`` itself."""
    if n == 1:
        return path
    suffix = "".join(path.suffixes) if path.suffix else ""
    stem = path.name[: len(path.name) - len(suffix)] if suffix else path.name
    return path.with_name(f"{stem}_{n}{suffix}")


def fresh(outputs_for: Callable[[int], Sequence[Path]], limit: int = 10_000) -> int:
    """The first n >= 1 for which none of ``outputs_for(n)`` exists (a non-empty
    directory counts as existing; an empty one does not)."""

    def taken(p: Path) -> bool:
        return p.exists() and not (p.is_dir() and not any(p.iterdir()))

    for n in range(1, limit + 1):
        if not any(taken(p) for p in outputs_for(n)):
            return n
    raise FileExistsError(f"no free output name after {limit} tries: {outputs_for(limit)[0]}")
